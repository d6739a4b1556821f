"""Two hands in one MuJoCo scene, and the PD replay of a bimanual reference.

:func:`build_bimanual_scene` is :func:`~v2p_envs.sim.scene.build_scene` with a right and a left
hand, attached with the prefixes ``right/`` and ``left/`` (each floating wrist at the world
origin, so each block's six wrist coordinates are its hand root's world pose) and each given the
scene's wrist gains. :func:`replay_bimanual` drives both hands with their references' PD targets
(:func:`~v2p_envs.sim.replay.reference_controls`, as the single-hand replay) and scores every
manipulated object of the task against its reference at every frame (2 cm / 30 degrees, up to
the object's symmetry): the GT feasibility check of the bimanual tasks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from dataclasses import replace as _replace

import mujoco
import numpy as np

from ..bimanual import SIDES, BimanualDemo
from ..demo import RobotDemo
from .replay import ReplayConfig, _set_friction, reference_controls, symmetric_rotation_error
from .scene import SceneConfig, _set_wrist_gains, room_spec


def build_bimanual_scene(task: object, hands: dict[str, object],
                         config: SceneConfig | None = None) -> tuple[mujoco.MjSpec, dict[str, str]]:
    """Room, table and ``task``'s objects (a ``BimanualTaskSpec`` or key) with one hand per
    side of ``hands`` ({"right": HandModel, "left": HandModel}); returns the spec and the
    prefix of each side's hand."""
    from ..bimanual_tasks import get_bimanual_task

    config = config or SceneConfig()
    spec_task = get_bimanual_task(task) if isinstance(task, str) else task
    spec, _ = room_spec(spec_task, config)
    prefixes = {}
    for side, hand in hands.items():
        if hand.side != side:
            raise ValueError(f"the {side} hand given is a {hand.side} hand model")
        prefixes[side] = hand.attach(spec, prefix=f"{side}/")
        if config.wrist_omega_rad_s is not None:
            _set_wrist_gains(spec, hand, prefixes[side], config)
    return spec, prefixes


@dataclass
class BimanualReplayResult:
    """Per manipulated object: position (m) and rotation (rad) errors per frame (T,)."""

    pos_error_m: dict[str, np.ndarray]
    rot_error_rad: dict[str, np.ndarray]
    tolerance_pos_m: float
    tolerance_rot_rad: float

    def _bad(self, name: str) -> np.ndarray:
        return ((self.pos_error_m[name] > self.tolerance_pos_m)
                | (self.rot_error_rad[name] > self.tolerance_rot_rad))

    @property
    def success(self) -> bool:
        """Every manipulated object within tolerance at every frame."""
        return not any(self._bad(n).any() for n in self.pos_error_m)

    def summary(self) -> dict[str, object]:
        out: dict[str, object] = {"success": self.success}
        for name in self.pos_error_m:
            bad = self._bad(name)
            out[name] = {"max_pos_error_m": float(self.pos_error_m[name].max()),
                         "max_rot_error_rad": float(self.rot_error_rad[name].max()),
                         "first_failure_frame": int(np.argmax(bad)) if bad.any() else None}
        return out


def replay_bimanual(pair: BimanualDemo[RobotDemo], config: ReplayConfig | None = None,
                    object_reference: np.ndarray | None = None,
                    targets: str = "qpos",
                    observe: Callable[[mujoco.MjModel, mujoco.MjData, int], None] | None = None,
                    ) -> BimanualReplayResult:
    """Replay both hands of ``pair`` in its task's scene (see :func:`~v2p_envs.sim.replay.replay`
    for ``object_reference`` and ``targets``); ``observe(model, data, t)`` runs after frame t
    (to record or render the state)."""
    from ..bimanual_tasks import get_bimanual_task
    from ..hands import load_hand
    from ..objects import get_object

    if targets not in ("qpos", "control"):
        raise ValueError(f"targets: expected 'qpos' or 'control', got {targets!r}")
    cfg = config or ReplayConfig()
    task = get_bimanual_task(pair.task)
    hands = {s: load_hand(pair.hand(s).hand, side=s) for s in SIDES}
    substeps = max(1, round(1.0 / (pair.fps * cfg.physics_dt_s)))
    scene_cfg = _replace(cfg.scene, timestep_s=1.0 / (pair.fps * substeps))
    spec, prefixes = build_bimanual_scene(task, hands, scene_cfg)
    model = spec.compile()
    objects = [o.name for o in task.objects]
    for side in SIDES:
        _set_friction(model, prefixes[side], objects, cfg)
    data = mujoco.MjData(model)
    reference = pair.object_pose if object_reference is None else np.asarray(object_reference)
    act, ctrl = [], []
    for side in SIDES:
        robot, hand, prefix = pair.hand(side), hands[side], prefixes[side]
        names = (*hand.wrist_joint_names, *robot.joint_names)
        qadr = [model.jnt_qposadr[model.joint(prefix + n).id] for n in names]
        data.qpos[qadr] = robot.qpos[0]
        ids = [model.actuator(prefix + a).id for a in (*hand.wrist_actuator_names,
                                                       *hand.actuator_names)]
        qpos = robot.control_qpos if targets == "control" else robot.qpos
        act += ids
        ctrl.append(reference_controls(model, ids, hand, qpos, pair.fps,
                                       cfg.velocity_feedforward))
    for k, name in enumerate(pair.object_names):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/free")
        if jid >= 0:
            adr = model.jnt_qposadr[jid]
            data.qpos[adr:adr + 7] = reference[0, k]
    mujoco.mj_forward(model, data)
    data.qvel[:] = 0.0
    ctrl_ref = np.concatenate(ctrl, axis=1)
    scored = [o.name for o in task.manipulated]
    bodies = [model.body(n).id for n in scored]
    sim = np.zeros((len(ctrl_ref), len(scored), 7))
    data.ctrl[act] = ctrl_ref[0]
    for t in range(len(ctrl_ref)):
        if t > 0:
            data.ctrl[act] = ctrl_ref[t]
            for _ in range(substeps):
                mujoco.mj_step(model, data)
        sim[t, :, :3], sim[t, :, 3:] = data.xpos[bodies], data.xquat[bodies]
        if observe is not None:
            observe(model, data, t)
    pos_err, rot_err = {}, {}
    for j, name in enumerate(scored):
        ref = reference[:, list(pair.object_names).index(name)]
        pos_err[name] = np.linalg.norm(sim[:, j, :3] - ref[:, :3], axis=1)
        symmetry = get_object(task.manipulated[j].object_name).symmetry
        rot_err[name] = symmetric_rotation_error(sim[:, j, 3:], ref[:, 3:], symmetry)
    return BimanualReplayResult(pos_err, rot_err, cfg.tolerance_pos_m, cfg.tolerance_rot_rad)
