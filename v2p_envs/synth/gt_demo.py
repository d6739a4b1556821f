"""Ground-truth human demonstrations of the eight tasks: a synthesized grasp carried along the
task's scripted object path.

Timeline (phases from :mod:`v2p_envs.synth.task_motion`): during *approach* the wrist moves from
a far pre-grasp (opened hand, backed off along the approach direction) to the pre-grasp; during
*grasp* it first closes onto the grasp in ``GRASP_S`` (the wrist arrives in the first
``WRIST_LEAD`` of it, the fingers close over all of it on a path kept clear of the object by
:func:`~v2p_envs.synth.grasp.closure_path`, touching only at the end) and then holds still with
contact on for ``SQUEEZE_S`` (the squeeze phase: the replay's grip force builds up there, before
the lift); during *lift*, *task* and *place* the hand holds the grasp rigidly in the object frame;
during *retreat* it opens the fingers along the closure path backwards in half the retreat (the
wrist backing off after ``1 - WRIST_LEAD`` of the opening, or the task's ``RELEASE_LAG``) and
leaves. World frame, metres, wxyz.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..demo import HumanDemo
from ..human import FINGERS, HumanHand
from ..squeeze import min_jerk
from ..tasks import get_task
from .task_motion import GRASP_S, RELEASE_LAG, object_path

WRIST_LEAD = 0.7  # fraction of the closure in which the wrist reaches the grasp


@dataclass(frozen=True)
class SynthConfig:
    """Ground-truth synthesis settings."""

    fps: float = 30.0
    far_distance_m: float = 0.10  # extra back-off of the approach start beyond the pre-grasp
    camera: str = "static"  # camera rig recorded in the demo (see synth.camera)


def _rel_pose(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, pos
    return out


def _blend(a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Per-frame interpolation of 4x4 poses a -> b with weights s (T,): lerp + slerp."""
    rots = Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]]))
    out = np.tile(np.eye(4), (len(s), 1, 1))
    out[:, :3, :3] = Slerp([0.0, 1.0], rots)(s).as_matrix()
    out[:, :3, 3] = (1 - s)[:, None] * a[:3, 3] + s[:, None] * b[:3, 3]
    return out


def _phase_weights(phase: tuple[str, ...], name: str) -> tuple[np.ndarray, np.ndarray]:
    idx = np.array([i for i, p in enumerate(phase) if p == name], dtype=int)
    tau = (np.arange(len(idx)) + 1) / max(len(idx), 1)
    return idx, min_jerk(tau)


def build_gt_demo(task: str, rng: np.random.Generator, grasp: object | None = None,
                  config: SynthConfig | None = None) -> HumanDemo:
    """The GT HumanDemo of ``task``: grasp synthesis (seeded by ``rng``) + scripted motion."""
    from ..hand_geometry import hinges_to_pose
    from .grasp import closure_path, pregrasp, synthesize_task_grasp

    cfg = config or SynthConfig()
    spec = get_task(task)
    path = object_path(spec, cfg.fps)
    grasp = grasp or synthesize_task_grasp(spec.name, rng)
    pre = pregrasp(grasp)
    g_rel = _rel_pose(np.asarray(grasp.wrist_rot), np.asarray(grasp.wrist_pos))
    p_rel = _rel_pose(np.asarray(pre.wrist_rot), np.asarray(pre.wrist_pos))
    back = p_rel[:3, 3] - g_rel[:3, 3]
    back = back / max(np.linalg.norm(back), 1e-9)
    far_rel = p_rel.copy()
    far_rel[:3, 3] += cfg.far_distance_m * back
    theta_g, theta_p = np.asarray(grasp.hand_pose), np.asarray(pre.hand_pose)

    n = len(path.times_s)
    rel = np.tile(g_rel, (n, 1, 1))
    theta = np.tile(theta_g, (n, 1, 1))
    idx, s = _phase_weights(path.phase, "approach")
    rel[idx], theta[idx] = _blend(far_rel, p_rel, s), theta_p
    q_pre, q_grasp = np.asarray(pre.hinges), np.asarray(grasp.hinges)

    # grasp: the wrist reaches the grasp pose first, the fingers close over the whole closure
    # on a collision-free path, then the hand holds still while the squeeze builds up
    idx = np.flatnonzero(np.array(path.phase) == "grasp")
    progress = np.clip((path.times_s[idx] - path.times_s[idx[0] - 1]) / GRASP_S, 0.0, 1.0)
    s_wrist = min_jerk(np.clip(progress / WRIST_LEAD, 0.0, 1.0))
    s_fingers = min_jerk(progress)
    rel[idx] = _blend(p_rel, g_rel, s_wrist)
    moving = progress < 1.0
    q = closure_path(grasp, rel[idx[moving]], q_pre + s_fingers[moving, None] * (q_grasp - q_pre),
                     s_fingers[moving], before=q_pre, after=q_grasp)
    theta[idx[moving]] = hinges_to_pose(q)
    closed_from = int(idx[~moving][0])

    # retreat: the closure played backwards (fingers open, the wrist backs off), then it leaves
    idx = np.flatnonzero(np.array(path.phase) == "retreat")
    tau = (np.arange(len(idx)) + 1) / len(idx)
    first = tau <= 0.5
    progress = 1.0 - 2.0 * tau[first]
    s_fingers = min_jerk(progress)
    lag = RELEASE_LAG.get(spec.name, 1.0 - WRIST_LEAD)  # the wrist waits for the fingers
    rel[idx[first]] = _blend(p_rel, g_rel, min_jerk(np.clip(progress / (1.0 - lag), 0.0, 1.0)))
    q = closure_path(grasp, rel[idx[first]], q_pre + s_fingers[:, None] * (q_grasp - q_pre),
                     s_fingers, before=q_grasp, after=q_pre)
    theta[idx[first]] = hinges_to_pose(q)
    rel[idx[~first]] = _blend(p_rel, far_rel, min_jerk(2.0 * tau[~first] - 1.0))
    theta[idx[~first]] = theta_p

    world_obj = np.tile(np.eye(4), (n, 1, 1))
    world_obj[:, :3, :3] = Rotation.from_quat(path.pose[:, [4, 5, 6, 3]]).as_matrix()
    world_obj[:, :3, 3] = path.pose[:, :3]
    wrist = world_obj @ rel
    keypoints = HumanHand(use_env=False).forward(theta, wrist_rot=wrist[:, :3, :3],
                                                 wrist_pos=wrist[:, :3, 3])
    holding = np.isin(np.array(path.phase), ("lift", "task", "place"))
    holding[closed_from:] |= np.array(path.phase[closed_from:]) == "grasp"  # the squeeze hold
    contact = np.zeros((n, 5), dtype=bool)
    for finger in grasp.contact_fingers:
        contact[holding, FINGERS.index(finger)] = True

    names = tuple(o.name for o in spec.objects)
    object_pose = np.zeros((n, len(names), 7))
    for k, obj in enumerate(spec.objects):
        if obj.role == "manipulated":
            object_pose[:, k] = path.pose
        else:
            object_pose[:, k, :3], object_pose[:, k, 3:] = obj.initial_pos, obj.initial_quat
    camera_k, extrinsics = _camera(cfg, n, rng)
    xyzw = Rotation.from_matrix(wrist[:, :3, :3]).as_quat()
    return HumanDemo(
        task=spec.name, fps=cfg.fps, wrist_pos=wrist[:, :3, 3], wrist_quat=xyzw[:, [3, 0, 1, 2]],
        keypoints=keypoints, hand_pose=theta, object_names=names, object_pose=object_pose,
        source="synthetic-gt", camera_K=camera_k, camera_extrinsics=extrinsics, contact=contact,
        history=({"stage": "synth_gt", "task": spec.name, "grasp_type": spec.grasp_type,
                  "contact_fingers": list(grasp.contact_fingers),
                  "grasp_max_penetration_mm": float(grasp.max_penetration_mm),
                  "grasp_tip_distance_mm": {k: float(v) for k, v in
                                            dict(grasp.tip_distance_mm).items()},
                  "config": {"fps": cfg.fps, "far_distance_m": cfg.far_distance_m,
                             "camera": cfg.camera}},),
    )


def _camera(cfg: SynthConfig, n: int, rng: np.random.Generator):
    """The rig's intrinsics and per-frame world-from-camera extrinsics (OpenCV convention)."""
    from .camera import camera_rig

    return camera_rig(cfg.camera, n, cfg.fps, rng)
