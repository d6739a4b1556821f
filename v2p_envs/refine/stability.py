"""C2 stability validation: does the hand hold the object at a reference frame, under gravity?

:func:`validate` checks frames of a RobotDemo (default: :func:`contact_frames`, those with at
least ``min_tips`` reference fingertips within ``contact_m`` of the object's surface) and returns
a :class:`StabilityReport`: per frame, stable or not, the object's seat and hold displacements
(m, rad) and its seated pose. Each frame is placed at its reference state (zero velocities) with
its PD targets (``control_qpos``, no velocity feed-forward) held, in the residual stage's physics
(:func:`stability_scene`: a :class:`~v2p_envs.sim.tracking_scene.TrackingScene` with the
environments' model, friction and wrist gains), and simulated under gravity in two phases, all
frames as one batch in MuJoCo's ``rollout`` thread pool:

1. *seat* (``seat_s`` = 0.2 s): the fingers press to their squeezed targets and the object
   settles into the grasp; it may move by up to ``seat_pos_m`` 2 cm and ``seat_rot_rad`` 30
   degrees (the environments' success thresholds, :mod:`v2p_envs.tasks`).
2. *hold* (``horizon_s`` = 0.3 s): from the seated pose the object may drift at most
   ``tol_pos_m`` 5 mm and ``tol_rot_rad`` 5 degrees (rotation up to the object's symmetry).

A frame is stable when it passes both. With ``cache``, frames whose initial state and controls
were simulated before are not simulated again.

Rationale and measurements: docs/c2_physical.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ..demo import RobotDemo
from ..rotations import object_rotation_error
from ..sim.replay import reference_controls
from ..sim.tracking_scene import TrackingScene, TrackingSceneConfig
from ..tasks import SUCCESS_POS_M, SUCCESS_ROT_RAD

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


@dataclass(frozen=True)
class StabilityConfig:
    seat_s: float = 0.2
    seat_pos_m: float = SUCCESS_POS_M
    seat_rot_rad: float = SUCCESS_ROT_RAD
    horizon_s: float = 0.3
    tol_pos_m: float = 0.005
    tol_rot_rad: float = float(np.deg2rad(5.0))
    contact_m: float = 0.01
    min_tips: int = 2
    threads: int = 2


@dataclass
class StabilityReport:
    contact_frames: np.ndarray  # (C,) frame indices checked
    stable: np.ndarray  # (C,) bool
    drift_pos_m: np.ndarray  # (C,) hold phase: seated -> end
    drift_rot_rad: np.ndarray  # (C,)
    seat_pos_m: np.ndarray | None = None  # (C,) seat phase: reference -> seated
    seat_rot_rad: np.ndarray | None = None
    seated_pose: np.ndarray | None = None  # (C, 7) object pose after the seat phase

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
                    self.stable) else 0.0,
                "median_seat_pos_m": float(np.median(self.seat_pos_m)) if len(
                    self.stable) and self.seat_pos_m is not None else 0.0}


def stability_scene(robot: RobotDemo) -> TrackingScene:
    """The residual stage's tracking scene of ``robot`` (its physics, friction and wrist gains),
    with PD targets held without velocity feed-forward (every check starts at rest)."""
    from ..hands import load_hand
    from ..tasks import get_task

    hand = load_hand(robot.hand, side=robot.side)
    return TrackingScene(hand, [robot], get_task(robot.task),
                         TrackingSceneConfig(velocity_feedforward=False))


def contact_frames(robot: RobotDemo, config: StabilityConfig | None = None,
                   core: TrackingScene | None = None) -> np.ndarray:
    """Frames where at least ``min_tips`` reference fingertips are within ``contact_m`` of the
    object's surface."""
    cfg = config or StabilityConfig()
    core = core or stability_scene(robot)
    near = core.bank.tip_surface_m <= cfg.contact_m
    return np.flatnonzero(near.sum(1) >= cfg.min_tips)


def validate(robot: RobotDemo, config: StabilityConfig | None = None,
             frames: np.ndarray | None = None, core: TrackingScene | None = None,
             cache: dict | None = None) -> StabilityReport:
    """Check the stability of ``frames`` (default: the contact frames) of ``robot``.

    ``cache`` (a dict kept by the caller across calls on the same ``core``): a frame's result
    is a pure function of its initial state and held controls (each is its own rollout, from a
    cold warm-start), so frames whose state and controls were simulated before are not
    simulated again; C2 re-validates a demo after each change to a few of its frames."""
    from mujoco import rollout

    cfg = config or StabilityConfig()
    core = core or stability_scene(robot)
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
    n_seat = max(1, round(cfg.seat_s / model.opt.timestep))
    nstep = n_seat + max(1, round(cfg.horizon_s / model.opt.timestep))
    q0 = 1 + ids.obj_qadr  # FULLPHYSICS state: time, then qpos
    cache = {} if cache is None else cache
    keys = [init[i].tobytes() + control[i].tobytes() + repr(cfg).encode()
            for i in range(len(frames))]
    todo = [i for i, key in enumerate(keys) if key not in cache]
    if todo:
        datas = [mujoco.MjData(model) for _ in range(cfg.threads)]
        with rollout.Rollout(nthread=cfg.threads) as pool:
            state, _ = pool.rollout(model, datas, init[todo],
                                    np.repeat(control[todo, None], nstep, axis=1), nstep=nstep)
        for j, i in enumerate(todo):  # the object's pose after the seat and at the end
            cache[keys[i]] = (state[j, n_seat - 1, q0:q0 + 7].copy(),
                              state[j, -1, q0:q0 + 7].copy())
    start = robot.object_pose[frames, m_index]
    seated_pose = np.array([cache[k][0] for k in keys])
    end_pose = np.array([cache[k][1] for k in keys])
    rot_start, rot_seat, rot_end = (_rotations(x[:, 3:]) for x in (start, seated_pose, end_pose))
    seat_pos = np.linalg.norm(seated_pose[:, :3] - start[:, :3], axis=1)
    seat_rot = object_rotation_error(rot_seat, rot_start, core.symmetry)
    drift_pos = np.linalg.norm(end_pose[:, :3] - seated_pose[:, :3], axis=1)
    drift_rot = object_rotation_error(rot_end, rot_seat, core.symmetry)
    stable = ((seat_pos <= cfg.seat_pos_m) & (seat_rot <= cfg.seat_rot_rad)
              & (drift_pos <= cfg.tol_pos_m) & (drift_rot <= cfg.tol_rot_rad))
    return StabilityReport(frames, stable, drift_pos, drift_rot, seat_pos, seat_rot,
                           seated_pose)


def _rotations(quat: np.ndarray) -> np.ndarray:
    from ..rotations import quat_to_matrix

    return np.asarray(quat_to_matrix(quat / np.linalg.norm(quat, axis=1, keepdims=True)))
