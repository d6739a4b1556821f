"""The compiled scene of a tracking task: what the environments and C2's stability check share.

:class:`TrackingScene` builds the scene of one hand (and a task's objects) with the physics of
:class:`TrackingSceneConfig`, adds the tracking sites and fingertip contact sensors, sets the
friction, places the task's fixed objects where the references have them, resolves every id
the tracking code reads (:class:`SceneIds`), and holds the references as a
:class:`~v2p_envs.sim.reference_bank.ReferenceBank` with their zero-residual PD targets.
It knows nothing of rewards, observations or termination (those are :mod:`v2p_envs.envs`).

Friction follows MuJoCo's rule (the larger coefficient of two touching geoms wins): hand geoms
``hand_friction``, objects ``object_friction``, the table the scene's 0.1, so hand-object
contacts use max(hand, object), object-table the object's, hand-table the hand's.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from ..demo import RobotDemo
from .reference_bank import ReferenceBank
from .replay import reference_controls
from .scene import PHYSICS_DT_S, SceneConfig, build_scene

# Wrist action ranges: world position box (m) and Euler hinge range (rad); the fingers use their
# joint (actuator control) ranges. Wide enough for every shipped reference (tests check): z from
# -0.2 m since Shadow's wrist origin (its forearm root) goes 11 cm below the table top on Hammer.
WRIST_POS_LO = np.array([-0.7, -0.7, -0.2])
WRIST_POS_HI = np.array([0.7, 0.7, 0.9])
WRIST_ROT_LIMIT = 4.0


@dataclass(frozen=True)
class TrackingSceneConfig:
    """Physics of a tracking scene. ``physics_dt_s`` is rounded so that a control step (one
    reference frame, or ``1 / control_decimation`` of one) has whole substeps."""

    physics_dt_s: float = PHYSICS_DT_S
    control_decimation: int = 1  # control steps per reference frame (targets interpolated)
    hand_friction: float = 2.0
    object_friction: float = 2.0
    velocity_feedforward: bool = True  # lead PD targets by (damping / kp) * reference velocity
    scene: SceneConfig = field(default_factory=SceneConfig)  # its timestep is set from the above


@dataclass
class SceneIds:
    """Addresses and ids in the compiled model (hand joints in wrist-then-joint order)."""

    qadr: np.ndarray
    dadr: np.ndarray
    hinge_jnt: np.ndarray
    act: np.ndarray
    root: int
    tips: np.ndarray
    level1: np.ndarray
    level2: np.ndarray
    obj_body: int = -1
    obj_qadr: int = -1
    obj_dadr: int = -1
    free_objects: list[tuple[int, int, int]] = field(default_factory=list)  # (k, qadr, dadr)
    force_adr: np.ndarray | None = None  # (n_tips, 3) sensordata addresses
    point_sites: np.ndarray | None = None  # wrist, tips, level-1, level-2[, object] sites
    rot_bodies: np.ndarray | None = None  # wrist root[, object]
    # Robot coordinates before the hand joints in qadr / dadr / act: the six floating-wrist
    # ones, or an arm's joints.
    n_base: int = 6
    # sensordata addresses of the wrist site's world linear then angular velocity (6,): set
    # when the wrist is not a floating base whose qvel already is its velocity (an arm).
    wrist_vel_adr: np.ndarray | None = None


class TrackingScene:
    """One compiled tracking scene; see the module docstring.

    :param hand: a :class:`~v2p_envs.hands.HandModel`.
    :param references: RobotDemos of ``hand`` (one task's, or several for hand-only tracking).
    :param task: a :class:`~v2p_envs.tasks.TaskSpec`, or None for the hand alone.
    """

    def __init__(self, hand: object, references: list[RobotDemo], task: object | None,
                 config: TrackingSceneConfig | None = None) -> None:
        from ..objects import get_object

        self.cfg = config or TrackingSceneConfig()
        self.hand, self.task = hand, task
        fps = references[0].fps * self.cfg.control_decimation
        self.substeps = max(1, round(1.0 / (fps * self.cfg.physics_dt_s)))
        self.dt = 1.0 / fps
        scene_cfg = replace(self.cfg.scene, timestep_s=self.dt / self.substeps)
        spec, info = self._build_spec(task, hand, scene_cfg)
        self.prefix = info.hand_prefix or ""
        self.object_def = get_object(task.manipulated.object_name) if task is not None else None
        self._add_sensors(spec)
        self.model = spec.compile()
        self._set_friction(self.model, list(info.object_bodies))
        self._disarm_arm_stub(self.model)
        if task is not None:
            self._place_fixed_objects(references)
        self.ids = self._find_ids(references[0])
        ctrl = [self.reference_ctrl(r) for r in references]
        if self.cfg.control_decimation > 1:
            references, ctrl = _upsample(references, ctrl, self.cfg.control_decimation)
        self.bank = ReferenceBank.build(
            references, hand, ctrl, task.manipulated.name if task is not None else None,
            self.object_def)
        self.symmetry = self.object_def.symmetry if self.object_def is not None else "none"
        self.ctrl_lo, self.ctrl_hi = self._ctrl_range()

    @property
    def task_object_index(self) -> int:
        """Index of the manipulated object in the task's (and references') object list."""
        return [o.name for o in self.task.objects].index(self.task.manipulated.name)

    def reference_ctrl(self, demo: RobotDemo) -> np.ndarray:
        """(T, nu) PD targets of the zero-residual replay of ``demo``: its squeezed targets with
        an object to squeeze, its kinematic ``qpos`` in the hand-only scene (the imitator's:
        there the squeeze would only curl the fingers past the reference)."""
        qpos = demo.control_qpos if self.task is not None else demo.qpos
        return reference_controls(self.model, list(self.ids.act), self.hand, qpos,
                                  demo.fps, self.cfg.velocity_feedforward)

    # ------------------------------------------------------------------ construction
    def _build_spec(self, task: object | None, hand: object, scene_cfg: SceneConfig
                    ) -> tuple[mujoco.MjSpec, object]:
        """The scene spec and its SceneInfo: the hand on a floating wrist (arm scenes override)."""
        return build_scene(task, hand, scene_cfg)

    def _robot_names(self) -> tuple[list[str], list[str]]:
        """(joint names, actuator names) in the model: base then hand, in the bank's order."""
        p, hand = self.prefix, self.hand
        return ([p + n for n in (*hand.wrist_joint_names, *hand.joint_names)],
                [p + a for a in (*hand.wrist_actuator_names, *hand.actuator_names)])

    def _add_sensors(self, spec: mujoco.MjSpec) -> None:
        """Tracking sites at the wrist root and object origins (so every tracked point is one
        ``site_xpos`` gather) and the net contact force of each fingertip link on the object."""
        invisible = {"size": [0.001, 0.001, 0.001], "rgba": [0, 0, 0, 0], "group": 5}
        spec.body(self.prefix + self.hand.root_body).add_site(name="track/wrist", **invisible)
        if self.task is None:
            return
        spec.body(self.task.manipulated.name).add_site(name="track/object", **invisible)
        model = spec.compile()
        field_bit = 1 << int(mujoco.mjtConDataField.mjCONDATA_FORCE)
        for finger in self.hand.fingers:
            site = model.site(self.prefix + self.hand.tip_sites[finger])
            body = model.body(int(site.bodyid[0])).name
            spec.add_sensor(name=f"force_{finger}", type=mujoco.mjtSensor.mjSENS_CONTACT,
                            objtype=mujoco.mjtObj.mjOBJ_BODY, objname=body,
                            reftype=mujoco.mjtObj.mjOBJ_BODY, refname=self.task.manipulated.name,
                            intprm=[field_bit, 3, 1])  # reduce 3 = net force

    def _place_fixed_objects(self, references: list[RobotDemo]) -> None:
        """The task's fixed objects (targets and supports, no joint) where the reference has
        them (at its first frame): a reference made from an estimate has its own layout, moved
        along the camera rays by the depth error, and a scene at the task's layout would not
        support its objects. GT references carry the task layout itself (no change)."""
        ref = references[0]
        for item in self.task.objects:
            if item.free or item.name not in ref.object_names:
                continue
            k = ref.object_names.index(item.name)
            poses = {tuple(np.round(r.object_pose[0, k], 9)) for r in references
                     if item.name in r.object_names}
            if len(poses) > 1:
                raise ValueError(f"references disagree on where the fixed object {item.name!r} "
                                 "is; one environment has one layout")
            pose = np.asarray(ref.object_pose[0, k], float)
            body = self.model.body(item.name).id
            if not np.allclose(self.model.body_pos[body], pose[:3], atol=1e-9, rtol=0):
                self.model.body_pos[body] = pose[:3]
            if not np.allclose(np.abs(self.model.body_quat[body] @ pose[3:]), 1.0, atol=1e-12):
                self.model.body_quat[body] = pose[3:]

    def _set_friction(self, model: mujoco.MjModel, objects: list[str]) -> None:
        for g in range(model.ngeom):
            body = model.body(int(model.geom_bodyid[g])).name
            if body.startswith(self.prefix):
                model.geom_friction[g, 0] = self.cfg.hand_friction
            elif body in objects:
                model.geom_friction[g, 0] = self.cfg.object_friction

    def _disarm_arm_stub(self, model: mujoco.MjModel) -> None:
        """No collisions for a root body that is not the palm (Shadow's forearm): on a robot it
        is the arm's flange, and the references are retargeted for the hand alone, so the stub
        would otherwise plough through the table (measured: Shadow's forearm 2 cm in the table
        at the start of PourCup)."""
        if self.hand.root_body == self.hand.palm_body:
            return
        root = model.body(self.prefix + self.hand.root_body).id
        for g in range(model.ngeom):
            if model.geom_bodyid[g] == root:
                model.geom_contype[g] = model.geom_conaffinity[g] = 0

    def _find_ids(self, reference: RobotDemo) -> SceneIds:
        m, p, hand = self.model, self.prefix, self.hand
        joints, actuators = self._robot_names()
        jnt = [m.joint(n).id for n in joints]
        levels = [(site, lvl) for _, site, lvl in hand.keypoint_sites if lvl != "tip"]
        ids = SceneIds(
            qadr=np.array([m.jnt_qposadr[j] for j in jnt]),
            dadr=np.array([m.jnt_dofadr[j] for j in jnt]),
            hinge_jnt=np.array(jnt[3:6]),
            act=np.array([m.actuator(a).id for a in actuators]),
            root=m.body(p + hand.root_body).id,
            tips=np.array([m.site(p + hand.tip_sites[f]).id for f in hand.fingers]),
            level1=np.array([m.site(p + s).id for s, lvl in levels if lvl == "l1"]),
            level2=np.array([m.site(p + s).id for s, lvl in levels if lvl == "l2"]),
        )
        if self.task is not None:
            ids.obj_body = m.body(self.task.manipulated.name).id
            jid = m.joint(f"{self.task.manipulated.name}/free").id
            ids.obj_qadr, ids.obj_dadr = m.jnt_qposadr[jid], m.jnt_dofadr[jid]
            for k, name in enumerate(reference.object_names):
                j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/free")
                if j >= 0:
                    ids.free_objects.append((k, m.jnt_qposadr[j], m.jnt_dofadr[j]))
            ids.force_adr = np.array([m.sensor_adr[m.sensor(f"force_{f}").id]
                                      for f in hand.fingers])[:, None] + np.arange(3)
        points = [[m.site("track/wrist").id], ids.tips, ids.level1, ids.level2]
        rots = [ids.root]
        if self.task is not None:
            points.append([m.site("track/object").id])
            rots.append(ids.obj_body)
        ids.point_sites = np.concatenate(points).astype(int)
        ids.rot_bodies = np.array(rots)
        return ids

    def _ctrl_range(self) -> tuple[np.ndarray, np.ndarray]:
        lo = self.model.actuator_ctrlrange[self.ids.act, 0].copy()
        hi = self.model.actuator_ctrlrange[self.ids.act, 1].copy()
        lo[:3], hi[:3] = WRIST_POS_LO, WRIST_POS_HI
        lo[3:6], hi[3:6] = -WRIST_ROT_LIMIT, WRIST_ROT_LIMIT
        return lo, hi


def _upsample(refs: list[RobotDemo], ctrl: list[np.ndarray], k: int
              ) -> tuple[list[RobotDemo], list[np.ndarray]]:
    """Linear interpolation of each reference (and its controls) to ``k`` x its fps."""
    out_r, out_c = [], []
    for demo, c in zip(refs, ctrl, strict=True):
        t_old = np.arange(demo.n_frames)
        t_new = np.arange((demo.n_frames - 1) * k + 1) / k

        def lerp(x: np.ndarray, t_new=t_new, t_old=t_old) -> np.ndarray:
            flat = x.reshape(len(x), -1)
            res = np.stack([np.interp(t_new, t_old, col) for col in flat.T], axis=1)
            return res.reshape(len(t_new), *x.shape[1:])

        pose = lerp(demo.object_pose)
        if pose.shape[1]:
            pose[..., 3:] /= np.linalg.norm(pose[..., 3:], axis=-1, keepdims=True)
        out_r.append(demo.replace(fps=demo.fps * k, qpos=lerp(demo.qpos),
                                  target_qpos=None, tip_pos=lerp(demo.tip_pos),
                                  keypoint_pos=lerp(demo.keypoint_pos), object_pose=pose))
        out_c.append(lerp(c))
    return out_r, out_c
