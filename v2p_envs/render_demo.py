"""Pictures of demonstrations: a retargeting strip (human keypoints above, robot hand below).

Both rows use the same world frame and camera, with the task's objects at their demo poses, so a
reader sees at a glance whether the robot reproduces the human grasp.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise

import numpy as np

from .demo import HumanDemo, RobotDemo
from .render import OffscreenRenderer, View, contact_sheet, free_camera

_CHAINS = ([0, 1, 2, 3, 4], [0, 5, 6, 7, 8], [0, 9, 10, 11, 12], [0, 13, 14, 15, 16],
           [0, 17, 18, 19, 20])
BONES = tuple(pair for chain in _CHAINS for pair in pairwise(chain)) + (
    (5, 9), (9, 13), (13, 17))  # the last three: the palm's knuckle line
FINGER_RGBA = ((0.9, 0.3, 0.2, 1), (0.95, 0.65, 0.1, 1), (0.3, 0.75, 0.3, 1),
               (0.2, 0.55, 0.9, 1), (0.6, 0.35, 0.85, 1))
STRIP_VIEW = View("strip", 120.0, -30.0, 0.5)


def _skeleton(points: np.ndarray):
    """A ``decorate`` callback drawing the 21 keypoints as capsules and spheres."""
    import mujoco

    def draw(scene) -> None:
        for k, (a, b) in enumerate(BONES):
            finger = min(k // 4, 4) if k < 20 else 0
            _add(scene, mujoco.mjtGeom.mjGEOM_CAPSULE, points[a], points[b], 0.004,
                 FINGER_RGBA[finger] if k < 20 else (0.8, 0.8, 0.8, 1))
        for p in points:
            _add(scene, mujoco.mjtGeom.mjGEOM_SPHERE, p, p, 0.006, (0.15, 0.15, 0.15, 1))

    return draw


def _add(scene, kind, a, b, width: float, rgba) -> None:
    import mujoco

    if scene.ngeom >= scene.maxgeom:
        return
    geom = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(geom, kind, np.full(3, width), np.asarray(a, float), np.eye(3).ravel(),
                        np.asarray(rgba, np.float32))
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        mujoco.mjv_connector(geom, kind, width, np.asarray(a, float), np.asarray(b, float))
    scene.ngeom += 1


def _set_objects(model, data, names: Sequence[str], poses: np.ndarray) -> None:
    import mujoco

    for name, pose in zip(names, poses, strict=True):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/free")
        if jid >= 0:  # fixed targets stay where the task put them
            adr = model.jnt_qposadr[jid]
            data.qpos[adr : adr + 7] = pose


def retarget_strip(human: HumanDemo, robot: RobotDemo, n_frames: int = 5,
                   size: tuple[int, int] = (360, 360)):
    """A PIL image: ``n_frames`` (>= 1) evenly spaced frames, human skeleton row above robot
    row."""
    if not (isinstance(n_frames, int | np.integer) and n_frames >= 1):
        raise ValueError(f"n_frames: expected an integer >= 1, got {n_frames!r}")
    import mujoco

    from .hands import load_hand
    from .sim.scene import SceneConfig, build_scene

    hand = load_hand(robot.hand, side=robot.side)
    task = human.task or None
    spec, info = build_scene(task=task, hand=hand, config=SceneConfig(offscreen_size=size))
    model = spec.compile()
    data = mujoco.MjData(model)
    prefix = info.hand_prefix or ""
    qadr = [model.jnt_qposadr[model.joint(prefix + j).id]
            for j in (*hand.wrist_joint_names, *robot.joint_names)]
    frames = np.linspace(0, robot.n_frames - 1, n_frames).round().astype(int)
    hidden = np.array(data.qpos)
    tiles_h, tiles_r, labels_h, labels_r = [], [], [], []
    with OffscreenRenderer(model, width=size[0], height=size[1]) as renderer:
        for t in frames:
            data.qpos[:] = hidden
            _set_objects(model, data, robot.object_names, robot.object_pose[t])
            centre = human.keypoints[t].mean(axis=0)
            cam = free_camera(centre, STRIP_VIEW, 0.3)
            data.qpos[qadr] = [0, 0, -5, 0, 0, 0, *robot.joint_qpos[t]]  # robot out of view
            mujoco.mj_forward(model, data)
            tiles_h.append(renderer.render(data, cam, decorate=_skeleton(human.keypoints[t])))
            data.qpos[qadr] = robot.qpos[t]
            mujoco.mj_forward(model, data)
            tiles_r.append(renderer.render(data, cam))
            labels_h.append(f"human, frame {t}")
            labels_r.append(f"{hand.display_name}, frame {t}")
    return contact_sheet(tiles_h + tiles_r, labels_h + labels_r, cols=len(frames),
                         title=f"retargeting {human.task or 'hand-only'} -> {hand.display_name}")
