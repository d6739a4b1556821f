"""PD replay of a RobotDemo in MuJoCo: does the hand move the object along the reference path?

:func:`replay` sets the hand to the reference state of frame 0 (objects at their reference
poses), then at each control step gives the position actuators the next reference frame's PD
targets (floating wrist and hand joints, :func:`reference_controls`) and runs the physics for
``substeps`` steps. It returns a :class:`ReplayResult`: per frame, the manipulated object's
simulated pose and its position (m) and rotation (rad, up to the object's symmetry) errors against
the reference; success = within ``tolerance_pos_m`` / ``tolerance_rot_rad`` (2 cm / 30 degrees)
at every frame. This is the feasibility check of synthetic ground truth and the zero-residual
baseline of the environments, which use the same :func:`reference_controls`.

Physics: the scene's (:class:`~v2p_envs.sim.scene.SceneConfig`, shared with the environments),
with hand geoms' friction ``hand_friction`` 2.0 (the residual stage's; 4.0 for the imitator
stage) and objects' ``object_friction`` 2.0, the table 0.1, combined by MuJoCo's rule (the larger
coefficient of two touching geoms wins).

Rationale: docs/simulation.md.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from dataclasses import replace as _replace

import mujoco
import numpy as np

from ..demo import RobotDemo
from ..rotations import geodesic_angle
from ..tasks import SUCCESS_POS_M, SUCCESS_ROT_RAD
from .scene import PHYSICS_DT_S, SceneConfig, build_scene


@dataclass(frozen=True)
class ReplayConfig:
    """Physics of a replay. ``physics_dt_s`` is rounded so each control step has whole substeps."""

    physics_dt_s: float = PHYSICS_DT_S
    hand_friction: float = 2.0
    object_friction: float = 2.0
    settle_steps: int = 0  # physics steps at frame 0 before the replay starts
    velocity_feedforward: bool = True  # lead targets by (damping / kp) * reference velocity
    tolerance_pos_m: float = SUCCESS_POS_M
    tolerance_rot_rad: float = SUCCESS_ROT_RAD
    scene: SceneConfig = field(default_factory=SceneConfig)  # its timestep is set per replay


@dataclass
class ReplayResult:
    """Per-frame tracking of the manipulated object (position error m, rotation error rad)."""

    object_name: str
    pos_error_m: np.ndarray
    rot_error_rad: np.ndarray
    object_pose: np.ndarray  # (T, 7) simulated
    tolerance_pos_m: float
    tolerance_rot_rad: float
    extra: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """Within tolerance at every frame (the issue's feasibility criterion)."""
        return bool((self.pos_error_m <= self.tolerance_pos_m).all()
                    and (self.rot_error_rad <= self.tolerance_rot_rad).all())

    @property
    def first_failure(self) -> int | None:
        bad = (self.pos_error_m > self.tolerance_pos_m) | (
            self.rot_error_rad > self.tolerance_rot_rad)
        return int(np.argmax(bad)) if bad.any() else None

    def summary(self) -> dict[str, float | int | bool | None]:
        return {"success": self.success, "max_pos_error_m": float(self.pos_error_m.max()),
                "max_rot_error_rad": float(self.rot_error_rad.max()),
                "mean_pos_error_m": float(self.pos_error_m.mean()),
                "first_failure_frame": self.first_failure}


def symmetric_rotation_error(quat: np.ndarray, ref: np.ndarray, symmetry: str) -> np.ndarray:
    """Rotation error (rad) up to the object's symmetry, as ADD-S is: none for a sphere, the
    angle between the symmetry axes (object z) for an axially symmetric object."""
    if symmetry == "spherical":
        return np.zeros(len(quat))
    if symmetry == "axial_z":
        from ..rotations import quat_to_matrix

        z_sim = np.asarray(quat_to_matrix(quat))[..., :, 2]
        z_ref = np.asarray(quat_to_matrix(ref))[..., :, 2]
        return np.arccos(np.clip((z_sim * z_ref).sum(-1), -1.0, 1.0))
    return np.asarray(geodesic_angle(quat, ref))


def _lag_s(model: mujoco.MjModel, actuators: list[int]) -> np.ndarray:
    """Per actuator (kv + damping of its joint) / kp, seconds (0 for tendon actuators)."""
    out = np.zeros(len(actuators))
    for i, a in enumerate(actuators):
        kp = model.actuator_gainprm[a, 0]
        damping = -model.actuator_biasprm[a, 2]
        if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
            damping += model.dof_damping[model.jnt_dofadr[model.actuator_trnid[a, 0]]]
        out[i] = damping / kp if kp > 0 else 0.0
    return out


def reference_controls(model: mujoco.MjModel, actuators: list[int], hand: object,
                       qpos: np.ndarray, fps: float, feedforward: bool = True,
                       n_base: int = 6) -> np.ndarray:
    """Actuator targets (T, len(actuators)) that make the PD hand follow the reference ``qpos``
    (``n_base`` base coordinates, the six floating-wrist ones or an arm's joints, + hand
    joints): the zero-residual base of the environments uses exactly these."""
    ctrl = np.concatenate([qpos[:, :n_base], hand.ctrl_from_joint_targets(qpos[:, n_base:])],
                          axis=1)
    if feedforward and len(qpos) > 1:
        # A position actuator pulls towards zero velocity, so it lags a moving reference by
        # (kv + joint damping) / kp times its speed; leading the target by that cancels it.
        ctrl = ctrl + _lag_s(model, actuators) * np.gradient(ctrl, 1.0 / fps, axis=0)
    return ctrl


def _set_friction(model: mujoco.MjModel, prefix: str, objects: list[str], cfg: ReplayConfig):
    for g in range(model.ngeom):
        body = model.body(model.geom_bodyid[g]).name
        if body.startswith(prefix):
            model.geom_friction[g, 0] = cfg.hand_friction
        elif any(body == name for name in objects):
            model.geom_friction[g, 0] = cfg.object_friction


def replay(robot: RobotDemo, config: ReplayConfig | None = None, hand: object | None = None,
           object_reference: np.ndarray | None = None, targets: str = "qpos") -> ReplayResult:
    """Replay ``robot`` with PD targets on its hand in the scene of its task.

    ``object_reference`` (T, n_obj, 7): where the objects really are and should go (default: the
    demo's own ``object_pose``); used for the initial object state and the scoring, so a hand
    retargeted from a noisy estimate can be replayed against the true object. ``targets``:
    ``"qpos"`` drives the kinematic reference, ``"control"`` its PD targets (``control_qpos``,
    the squeezed fingers: the environments' zero-residual base).
    """
    from ..hands import load_hand
    from ..tasks import get_task

    if targets not in ("qpos", "control"):
        raise ValueError(f"targets: expected 'qpos' or 'control', got {targets!r}")

    cfg = config or ReplayConfig()
    hand = hand or load_hand(robot.hand, side=robot.side)
    task = get_task(robot.task)
    substeps = max(1, round(1.0 / (robot.fps * cfg.physics_dt_s)))
    scene_cfg = _replace(cfg.scene, timestep_s=1.0 / (robot.fps * substeps))
    spec, info = build_scene(task, hand, scene_cfg)
    model = spec.compile()
    _set_friction(model, info.hand_prefix or "", list(info.object_bodies), cfg)
    data = mujoco.MjData(model)
    prefix = info.hand_prefix or ""
    names = (*hand.wrist_joint_names, *robot.joint_names)
    qadr = np.array([model.jnt_qposadr[model.joint(prefix + n).id] for n in names])
    dadr = np.array([model.jnt_dofadr[model.joint(prefix + n).id] for n in names])
    free = {}
    for k, name in enumerate(robot.object_names):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/free")
        if jid >= 0:
            free[k] = model.jnt_qposadr[jid]
    act = [model.actuator(prefix + a).id for a in (*hand.wrist_actuator_names,
                                                   *hand.actuator_names)]

    reference = robot.object_pose if object_reference is None else np.asarray(object_reference)
    data.qpos[qadr] = robot.qpos[0]
    for k, adr in free.items():
        data.qpos[adr : adr + 7] = reference[0, k]
    mujoco.mj_forward(model, data)
    data.qvel[dadr] = 0.0
    qpos = robot.control_qpos if targets == "control" else robot.qpos
    ctrl_ref = reference_controls(model, act, hand, qpos, robot.fps, cfg.velocity_feedforward)
    return track_object(model, data, act, ctrl_ref, substeps, task, reference, cfg,
                        robot.object_names)


def track_object(model: mujoco.MjModel, data: mujoco.MjData, act: list[int],
                 ctrl_ref: np.ndarray, substeps: int, task: object, reference: np.ndarray,
                 cfg: ReplayConfig, object_names: tuple[str, ...],
                 observe: Callable[[int], None] | None = None,
                 before: Callable[[int], None] | None = None) -> ReplayResult:
    """Run the PD targets ``ctrl_ref`` (T, len(act)) from the state in ``data`` (``substeps``
    physics steps per frame) and score the task's manipulated object against ``reference``
    (T, n_obj, 7): the measurement every replay (floating wrist or arm) shares. ``observe(t)``
    is called after frame ``t``'s physics (to record more of the state), ``before(t)`` before
    it (after its controls are set: to move a mocap target)."""
    from ..objects import get_object

    manipulated = task.manipulated.name
    m_index = list(object_names).index(manipulated)
    sim_pose = np.zeros((len(ctrl_ref), 7))
    data.ctrl[act] = ctrl_ref[0]
    for _ in range(cfg.settle_steps):
        mujoco.mj_step(model, data)
    body = model.body(manipulated).id
    for t in range(len(ctrl_ref)):
        if t > 0:
            data.ctrl[act] = ctrl_ref[t]
            if before is not None:
                before(t)
            for _ in range(substeps):
                mujoco.mj_step(model, data)
        sim_pose[t, :3] = data.xpos[body]
        sim_pose[t, 3:] = data.xquat[body]
        if observe is not None:
            observe(t)
    ref = reference[:, m_index]
    pos_err = np.linalg.norm(sim_pose[:, :3] - ref[:, :3], axis=1)
    symmetry = get_object(task.manipulated.object_name).symmetry
    rot_err = symmetric_rotation_error(sim_pose[:, 3:], ref[:, 3:], symmetry)
    return ReplayResult(manipulated, pos_err, rot_err, sim_pose, cfg.tolerance_pos_m,
                        cfg.tolerance_rot_rad, {"substeps": substeps})
