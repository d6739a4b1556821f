"""C2 stability validation: does the hand hold the object at a reference frame, under gravity?

For every contact frame of a RobotDemo the hand and objects are placed at the reference state
(zero velocities), the hand's PD targets of that frame are held, and the scene (the residual-stage
environment's physics: same model, friction and wrist gains) is simulated for ``horizon_s``. The
frame is stable when the manipulated object's pose moved by at most ``tol_pos_m`` and
``tol_rot_rad`` (rotation up to the object's symmetry). All frames run as one batch in MuJoCo's
``rollout`` thread pool.

Defaults: 0.3 s horizon, 1 cm, 10 degrees. A held object that is not gripped slides or falls
centimetres within 0.3 s (free fall: 44 cm), while a holding grasp settles within a few
millimetres as the fingers press to their squeezed targets, so the split is clear; 0.3 s is ten
reference frames, longer than any grasp transient of the PD hands here.
Contact frames: at least ``min_tips`` reference fingertips within ``contact_m`` of the surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ..demo import RobotDemo
from ..sim.replay import reference_controls

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


@dataclass(frozen=True)
class StabilityConfig:
    horizon_s: float = 0.3
    tol_pos_m: float = 0.01
    tol_rot_rad: float = float(np.deg2rad(10.0))
    contact_m: float = 0.01
    min_tips: int = 2
    threads: int = 2


@dataclass
class StabilityReport:
    contact_frames: np.ndarray  # (C,) frame indices checked
    stable: np.ndarray  # (C,) bool
    drift_pos_m: np.ndarray  # (C,)
    drift_rot_rad: np.ndarray  # (C,)

    @property
    def stable_fraction(self) -> float:
        return float(self.stable.mean()) if len(self.stable) else 1.0

    @property
    def unstable_frames(self) -> np.ndarray:
        return self.contact_frames[~self.stable]

    def summary(self) -> dict[str, float | int]:
        return {"contact_frames": int(len(self.contact_frames)),
                "stable_fraction": self.stable_fraction,
                "max_drift_pos_m": float(self.drift_pos_m.max()) if len(self.stable) else 0.0,
                "median_drift_pos_m": float(np.median(self.drift_pos_m)) if len(
                    self.stable) else 0.0}


def _core(robot: RobotDemo):
    from ..envs.core import CoreConfig, TrackingCore
    from ..hands import load_hand
    from ..tasks import get_task

    hand = load_hand(robot.hand, side=robot.side)
    cfg = CoreConfig(randomization=None, velocity_feedforward=False)
    return TrackingCore(hand, [robot], get_task(robot.task), n=1, config=cfg)


def contact_frames(robot: RobotDemo, config: StabilityConfig | None = None,
                   core: object | None = None) -> np.ndarray:
    cfg = config or StabilityConfig()
    core = core or _core(robot)
    near = core.bank.tip_surface_m <= cfg.contact_m
    return np.flatnonzero(near.sum(1) >= cfg.min_tips)


def validate(robot: RobotDemo, config: StabilityConfig | None = None,
             frames: np.ndarray | None = None, core: object | None = None) -> StabilityReport:
    """Check the stability of ``frames`` (default: the contact frames) of ``robot``."""
    from mujoco import rollout

    from ..envs.core import object_rotation_error

    cfg = config or StabilityConfig()
    core = core or _core(robot)
    frames = contact_frames(robot, cfg, core) if frames is None else np.asarray(frames, int)
    if len(frames) == 0:
        empty = np.zeros(0)
        return StabilityReport(frames, np.zeros(0, bool), empty, empty)
    model, ids = core.model, core.ids
    ctrl = reference_controls(model, list(ids.act), core.hand, robot.control_qpos, robot.fps,
                              feedforward=False)
    data = mujoco.MjData(model)
    nstate = mujoco.mj_stateSize(model, _STATE)
    init = np.empty((len(frames), nstate))
    control = np.zeros((len(frames), model.nu))
    m_index = core.task_object_index
    for i, f in enumerate(frames):
        mujoco.mj_resetData(model, data)
        data.qpos[ids.qadr] = robot.qpos[f]
        for k, qadr, _ in ids.free_objects:
            data.qpos[qadr:qadr + 7] = robot.object_pose[f, k]
        data.ctrl[ids.act] = ctrl[f]
        control[i] = data.ctrl
        mujoco.mj_getState(model, data, init[i], _STATE)
    nstep = max(1, round(cfg.horizon_s / model.opt.timestep))
    datas = [mujoco.MjData(model) for _ in range(cfg.threads)]
    with rollout.Rollout(nthread=cfg.threads) as pool:
        state, _ = pool.rollout(model, datas, init, np.repeat(control[:, None], nstep, axis=1),
                                nstep=nstep)
    q0 = 1 + ids.obj_qadr  # FULLPHYSICS state: time, then qpos
    end = state[:, -1, q0:q0 + 7]
    start = robot.object_pose[frames, m_index]
    drift_pos = np.linalg.norm(end[:, :3] - start[:, :3], axis=1)
    from ..rotations import quat_to_matrix

    rot_end = np.asarray(quat_to_matrix(end[:, 3:] / np.linalg.norm(end[:, 3:], axis=1,
                                                                     keepdims=True)))
    rot_start = np.asarray(quat_to_matrix(start[:, 3:]))
    drift_rot = object_rotation_error(rot_end, rot_start, core.symmetry)
    stable = (drift_pos <= cfg.tol_pos_m) & (drift_rot <= cfg.tol_rot_rad)
    return StabilityReport(frames, stable, drift_pos, drift_rot)
