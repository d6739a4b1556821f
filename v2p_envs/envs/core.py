"""The batched tracking simulation behind :class:`TrackingEnv` and :class:`TrackingVectorEnv`.

One :class:`TrackingCore` steps ``n`` copies of one scene with ``mjbatch`` (MuJoCo on a C++
thread pool, GIL released; each copy keeps its full integration state, warm-start included, so
a copy steps exactly like ``mj_step`` on its own ``MjData``: bit-identical to
:func:`v2p_envs.sim.replay.replay` and to a single environment). The batch ends every control
step with ``mj_forward`` so positions, contacts and contact sensors describe the reached state.
Everything that is not physics (action mapping, observations, rewards, termination) is numpy
over the batch's live (n, ...) views, so one copy and sixteen cost nearly the same Python time.
Domain randomisation writes per-copy model parameters (``Batch.expand``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import mujoco
import numpy as np

from ..demo import RobotDemo
from ..sim.replay import reference_controls
from ..sim.scene import SceneConfig, build_scene
from . import rewards as R
from .randomize import Randomization, apply_randomization
from .reference_bank import ReferenceBank
from .termination import GRACE_STEPS, Curriculum, exceeded, thresholds


def _clip(x: np.ndarray, lo: float | np.ndarray, hi: float | np.ndarray) -> np.ndarray:
    """np.clip without its Python dispatch (~10 us a call, four calls an env step)."""
    return np.minimum(np.maximum(x, lo), hi)


_STATE = mujoco.mjtState.mjSTATE_INTEGRATION  # mjbatch's per-copy state (warm-start included)
# Wrist action ranges: world position box (m) and Euler hinge range (rad); the fingers use their
# joint (actuator control) ranges. Wide enough for every shipped reference (tests check): z from
# -0.2 m since Shadow's wrist origin (its forearm root) goes 11 cm below the table top on Hammer.
WRIST_POS_LO = np.array([-0.7, -0.7, -0.2])
WRIST_POS_HI = np.array([0.7, 0.7, 0.9])
WRIST_ROT_LIMIT = 4.0
SHAPE_POINTS = 32
# Simulation time of reference frame 0. MuJoCo resets a diverged data to time 0, so an offset
# makes every such reset visible as time running backwards (see TrackingCore.physics).
_TIME_ORIGIN_S = 1000.0
SHAPE_RADIUS_M = 0.15


@dataclass(frozen=True)
class CoreConfig:
    """Physics and episode settings of a tracking environment (see the env docstring)."""

    residual: bool = True  # residual stage: object terms, contact reward, friction 2.0
    physics_dt_s: float = 0.002  # rounded so a control step has whole substeps
    control_decimation: int = 1  # control steps per reference frame (targets interpolated)
    hand_friction: float | None = None  # None: the paper's 2.0 (residual) / 4.0 (imitator)
    object_friction: float = 2.0
    velocity_feedforward: bool = True
    lookahead: tuple[int, ...] = (1, 2, 4)  # reference frames ahead in the observation
    curriculum: Curriculum = field(default_factory=Curriculum)
    randomization: Randomization | None = field(default_factory=Randomization)
    min_start_margin: int = 16  # RSI starts at least this many frames before the end
    n_threads: int = 2

    @property
    def friction_hand(self) -> float:
        if self.hand_friction is not None:
            return self.hand_friction
        return 2.0 if self.residual else 4.0


@dataclass
class _Ids:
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


def _rot6(rot: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6): the first two columns (a continuous rotation encoding)."""
    return rot[..., :, :2].reshape(*rot.shape[:-2], 6)


def _angle(rot_a: np.ndarray, rot_b: np.ndarray) -> np.ndarray:
    cos = 0.5 * (np.einsum("...ij,...ij->...", rot_a, rot_b) - 1.0)
    return np.arccos(_clip(cos, -1.0, 1.0))


def object_rotation_error(rot: np.ndarray, ref: np.ndarray, symmetry: str) -> np.ndarray:
    """Rotation error up to the object's symmetry (matrices), as the replay scores it."""
    if symmetry == "spherical":
        return np.zeros(rot.shape[:-2])
    if symmetry == "axial_z":
        return np.arccos(_clip((rot[..., :, 2] * ref[..., :, 2]).sum(-1), -1.0, 1.0))
    return _angle(rot, ref)


def shape_encoding(object_def: object, n: int = SHAPE_POINTS, radius: float = SHAPE_RADIUS_M
                   ) -> np.ndarray:
    """Basis-point-set encoding: distances (m) from fixed points in a ball to the surface."""
    rng = np.random.default_rng(0)  # fixed basis: the same points for every object and run
    pts = rng.normal(size=(n, 3))
    pts *= (radius * rng.uniform(size=(n, 1)) ** (1 / 3)) / np.linalg.norm(pts, axis=1,
                                                                             keepdims=True)
    return np.abs(np.asarray(object_def.signed_distance(pts), dtype=float))


class TrackingCore:
    """``n`` copies of one tracking scene; see the module docstring."""

    def __init__(self, hand: object, references: list[RobotDemo], task: object | None,
                 n: int = 1, config: CoreConfig | None = None) -> None:
        from ..objects import get_object

        self.cfg = config or CoreConfig()
        self.hand, self.task, self.n = hand, task, int(n)
        if self.n < 1:
            raise ValueError(f"need at least one environment copy, got n={n}")
        if task is None and self.cfg.residual:
            raise ValueError("the residual stage tracks an object: give a task")
        fps = references[0].fps * self.cfg.control_decimation
        self.substeps = max(1, round(1.0 / (fps * self.cfg.physics_dt_s)))
        self.dt = 1.0 / fps
        spec, info = build_scene(task, hand, SceneConfig(timestep_s=self.dt / self.substeps))
        self.prefix = info.hand_prefix or ""
        self.object_def = get_object(task.manipulated.object_name) if task is not None else None
        self._add_sensors(spec)
        self.model = spec.compile()
        self._set_friction(self.model, list(info.object_bodies))
        self._disarm_arm_stub(self.model)
        if task is not None:
            self._place_fixed_objects(references)
        self.ids = self._find_ids(references[0])
        ctrl = [self._reference_ctrl(r) for r in references]
        if self.cfg.control_decimation > 1:
            references, ctrl = self._upsample(references, ctrl)
        self.bank = ReferenceBank.build(
            references, hand, ctrl, task.manipulated.name if task is not None else None,
            self.object_def)
        self.symmetry = self.object_def.symmetry if self.object_def is not None else "none"
        self.shape = shape_encoding(self.object_def) if self.object_def is not None else None
        self._shape_rows = None if self.shape is None else np.tile(self.shape, (self.n, 1))
        self._ctrl_lo, self._ctrl_hi = self._ctrl_range()
        self._ctrl_half = 0.5 * (self._ctrl_hi - self._ctrl_lo)
        # per-step constants, made once: the state's velocity gather, the contact weights of
        # every reference frame (they depend on the reference only), each reference's last row
        gather = [self.ids.dadr]
        if task is not None:
            gather.append(self.ids.obj_dadr + np.arange(6))
        self._vel_gather = np.concatenate(gather).astype(int)
        self._omega = (R.proximity_weights(self.bank.tip_surface_m) if task is not None
                       else None)
        self._last_row = self.bank.offset + self.bank.length - 1
        self._phase_den = np.maximum(self.bank.length - 1, 1)
        n_pts = self.bank.points.shape[1]
        self._obs_points = np.r_[0, np.arange(n_pts)[self.bank.slices["tips"]],
                                 [n_pts - 1] if self.task is not None else []].astype(int)
        self._obs_ref_points = np.ascontiguousarray(self.bank.points[:, self._obs_points])
        self._obs_ref_rot2 = np.ascontiguousarray(self.bank.rots[..., :2])
        self.terms = R.terms_for(tuple(hand.fingers), self.cfg.residual)
        kernel_terms = [t for t in self.terms if t != "contact"]
        self._alpha = np.array([R.REWARD_TABLE[t].alpha for t in kernel_terms])
        self._weight = np.array([R.REWARD_TABLE[t].weight for t in kernel_terms])
        order = ["wrist_pos", "wrist_rot", *[f"tip_{f}" for f in hand.fingers], "level1",
                 "level2", "wrist_linvel", "wrist_angvel", "joint_vel"]
        if task is not None:
            order += ["object_pos", "object_rot", "object_linvel", "object_angvel"]
        if order != kernel_terms:  # the fused error matrix relies on this column order
            raise RuntimeError(f"reward term order {kernel_terms} != error columns {order}")
        self._lookahead = np.array(self.cfg.lookahead)[None]
        self.error_columns = kernel_terms
        self.error_index = {name: k for k, name in enumerate(kernel_terms)}
        self._check_cols, self._check_thr, self._check_why = thresholds(kernel_terms)
        self._fused_error_maps()
        import mjbatch

        self.batch = mjbatch.Batch(self.model, self.n, num_threads=max(1, min(
            self.cfg.n_threads, self.n)), forward=True)
        b = self.batch
        self.qpos, self.qvel, self.ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self.time, self.site_xpos = b.bind("time"), b.bind("site_xpos")
        self.xmat, self.xaxis = b.bind("xmat"), b.bind("xaxis")
        self.sensordata, self.warmstart = b.bind("sensordata"), b.bind("qacc_warmstart")
        randomized = self.cfg.randomization is not None and self.cfg.randomization.enabled
        # Under DR every copy has its own friction, masses and gravity (self.model: nominal).
        self.params = ({"geom_friction": b.expand("geom_friction"),
                        "body_mass": b.expand("body_mass"),
                        "body_inertia": b.expand("body_inertia"),
                        "gravity": b.expand("gravity")} if randomized else None)
        self._rand_ids = self._randomized_ids() if randomized else None
        self._render_data: mujoco.MjData | None = None
        self.ref = np.zeros(self.n, dtype=int)
        self.frame = np.zeros(self.n, dtype=int)
        self.steps = np.zeros(self.n, dtype=int)
        self.failed_eval = np.zeros(self.n, dtype=bool)
        self.eval_mode = np.zeros(self.n, dtype=bool)
        self.total_steps = 0
        self.factor_override: float | None = None
        self.last_action = np.zeros((self.n, self.model.nu))
        self.obs_blocks = self._block_sizes()

    # ------------------------------------------------------------------ construction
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
        # MuJoCo takes the larger friction of two touching geoms: hand-object contacts get
        # max(hand, object), object-table max(object, 0.1) = object's, hand-table the hand's.
        for g in range(model.ngeom):
            body = model.body(int(model.geom_bodyid[g])).name
            if body.startswith(self.prefix):
                model.geom_friction[g, 0] = self.cfg.friction_hand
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

    def _find_ids(self, reference: RobotDemo) -> _Ids:
        m, p, hand = self.model, self.prefix, self.hand
        names = (*hand.wrist_joint_names, *hand.joint_names)
        jnt = [m.joint(p + n).id for n in names]
        levels = [(site, lvl) for _, site, lvl in hand.keypoint_sites if lvl != "tip"]
        ids = _Ids(
            qadr=np.array([m.jnt_qposadr[j] for j in jnt]),
            dadr=np.array([m.jnt_dofadr[j] for j in jnt]),
            hinge_jnt=np.array(jnt[3:6]),
            act=np.array([m.actuator(p + a).id for a in (*hand.wrist_actuator_names,
                                                         *hand.actuator_names)]),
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

    def _reference_ctrl(self, demo: RobotDemo) -> np.ndarray:
        return reference_controls(self.model, list(self.ids.act), self.hand, demo.control_qpos,
                                  demo.fps, self.cfg.velocity_feedforward)

    def _upsample(self, refs: list[RobotDemo], ctrl: list[np.ndarray]):
        """Linear interpolation of each reference to ``control_decimation`` x its fps."""
        k = self.cfg.control_decimation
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

    def _ctrl_range(self) -> tuple[np.ndarray, np.ndarray]:
        lo = self.model.actuator_ctrlrange[self.ids.act, 0].copy()
        hi = self.model.actuator_ctrlrange[self.ids.act, 1].copy()
        lo[:3], hi[:3] = WRIST_POS_LO, WRIST_POS_HI
        lo[3:6], hi[3:6] = -WRIST_ROT_LIMIT, WRIST_ROT_LIMIT
        return lo, hi

    def _block_sizes(self) -> list[tuple[str, int]]:
        nj, nt, k = len(self.hand.joint_names), len(self.hand.fingers), len(self.cfg.lookahead)
        blocks = [("joint_pos", nj), ("joint_vel", nj), ("wrist_pos", 3), ("wrist_rot6", 6),
                  ("wrist_linvel", 3), ("wrist_angvel", 3),
                  ("ref_wrist_pos", 3 * k), ("ref_wrist_rot6", 6 * k), ("ref_tips", 3 * nt * k),
                  ("ref_joint_pos", nj * k), ("phase", 1)]
        if self.task is not None:
            blocks += [("object_pos_rel", 3), ("object_rot6", 6), ("object_linvel", 3),
                       ("object_angvel", 3), ("tip_force", nt), ("shape", SHAPE_POINTS),
                       ("ref_object_pos", 3 * k), ("ref_object_rot6", 6 * k)]
        return blocks

    @property
    def obs_dim(self) -> int:
        return sum(size for _, size in self.obs_blocks)

    @property
    def hand_obs_dim(self) -> int:
        """Length of the hand-only prefix of the observation (the imitator's observation)."""
        return sum(size for name, size in self.obs_blocks[:11])

    # ------------------------------------------------------------------ actions
    def ctrl_from_action(self, action: np.ndarray) -> np.ndarray:
        a = _clip(np.asarray(action, dtype=float), -1.0, 1.0)
        return self._ctrl_lo + (a + 1.0) * self._ctrl_half

    def action_from_ctrl(self, ctrl: np.ndarray) -> np.ndarray:
        return 2.0 * (ctrl - self._ctrl_lo) / (self._ctrl_hi - self._ctrl_lo) - 1.0

    def reference_action(self) -> np.ndarray:
        """(n, nu) actions of the zero-residual replay: the PD targets of the next frame."""
        nxt = np.minimum(self.frame + 1, self.bank.length[self.ref] - 1)
        return _clip(self.action_from_ctrl(self.bank.ctrl[self.bank.offset[self.ref] + nxt]),
                       -1.0, 1.0)

    # ------------------------------------------------------------------ reset
    def curriculum_factor(self) -> float:
        if self.factor_override is not None:
            return self.factor_override
        return self.cfg.curriculum.factor(self.total_steps)

    def reset(self, i: int, rng: np.random.Generator, eval_mode: bool,
              ref: int | None = None, start: int | None = None,
              randomize: bool | None = None) -> None:
        """Reference-state initialisation of copy ``i`` (frame 0 and no DR in eval mode;
        ``randomize`` overrides the DR choice, e.g. to evaluate robustness from frame 0)."""
        bank = self.bank
        r = int(rng.integers(bank.n_refs)) if ref is None else int(ref)
        if not 0 <= r < bank.n_refs:
            raise ValueError(f"reference index {r} out of range (0..{bank.n_refs - 1})")
        last = int(bank.length[r]) - 1
        if start is None:
            hi = max(1, last - self.cfg.min_start_margin)
            start = 0 if eval_mode else int(rng.integers(hi))
        if not 0 <= start < last:
            raise ValueError(f"start frame {start} outside 0..{last - 1}")
        if self.params is not None:
            use = (not eval_mode) if randomize is None else bool(randomize)
            rand = self.cfg.randomization if use else None
            apply_randomization({k: v[i] for k, v in self.params.items()}, self.model, rand,
                                rng, self._rand_ids)
        ids = np.array([i])
        self.batch.reset(ids)  # mj_resetData + mj_forward; the writes below land after it
        g = bank.offset[r] + start
        qpos, qvel = self.qpos[i], self.qvel[i]
        qpos[self.ids.qadr] = bank.qpos[g]
        qvel[self.ids.dadr] = bank.qvel[g]
        if self.task is not None:
            m_index = self.task_object_index
            for k, qadr, dadr in self.ids.free_objects:
                qpos[qadr:qadr + 7] = bank.object_pose[g, k]
                if k == m_index:
                    qvel[dadr:dadr + 3] = bank.object_linvel[g]
                    qvel[dadr + 3:dadr + 6] = bank.object_rot[g].T @ bank.object_angvel[g]
        self.ctrl[i, self.ids.act] = bank.ctrl[g]
        self.time[i] = _TIME_ORIGIN_S + start * self.dt
        self.batch.forward(ids)
        self.ref[i], self.frame[i], self.steps[i] = r, start, 0
        self.failed_eval[i] = False
        self.eval_mode[i] = eval_mode
        self.last_action[i] = self.action_from_ctrl(bank.ctrl[g])

    @property
    def task_object_index(self) -> int:
        return [o.name for o in self.task.objects].index(self.task.manipulated.name)

    def _randomized_ids(self) -> dict[str, np.ndarray]:
        hand_geoms, obj_geoms = [], []
        for g in range(self.model.ngeom):
            body = self.model.body(int(self.model.geom_bodyid[g])).name
            if body.startswith(self.prefix):
                hand_geoms.append(g)
            elif self.task is not None and body in [o.name for o in self.task.objects]:
                obj_geoms.append(g)
        body = [self.ids.obj_body] if self.ids.obj_body >= 0 else []
        return {"hand_geoms": np.array(hand_geoms, dtype=int),
                "object_geoms": np.array(obj_geoms, dtype=int),
                "object_bodies": np.array(body, dtype=int)}

    # ------------------------------------------------------------------ step
    def physics(self, ctrl: np.ndarray) -> np.ndarray:
        """Advance every copy by one control step with ``ctrl`` (n, nu) held. Returns (n,)
        True where the simulation diverged: MuJoCo then resets that copy's data (time 0)."""
        t_before = self.time.copy()
        self.ctrl[:, self.ids.act] = ctrl
        self.batch.step(nstep=self.substeps)
        # Normal: time advanced by exactly one control step. After a divergence MuJoCo reset
        # the data (time 0) mid-step, so less time has passed than the step's substeps.
        return self.time < t_before + self.dt - 0.5 * self.dt / self.substeps

    def render_data(self, i: int = 0) -> mujoco.MjData:
        """An ``MjData`` holding copy ``i``'s current state (for rendering and inspection)."""
        if self._render_data is None:
            self._render_data = mujoco.MjData(self.model)
        d = self._render_data
        mujoco.mj_setState(self.model, d, self.batch.bind("state")[i], _STATE)
        mujoco.mj_forward(self.model, d)
        return d

    def step(self, action: np.ndarray) -> dict[str, Any]:
        """Apply actions (n, nu) in [-1, 1]; returns the batch's rewards, flags and errors."""
        action = np.asarray(action, dtype=float).reshape(self.n, -1)
        diverged = self.physics(self.ctrl_from_action(action))
        self.last_action = action
        self.frame += 1
        self.steps += 1
        self.total_steps += self.n
        s = self.state()
        g = self._g()
        errors = self.errors(s, g)
        terms = R.kernels(errors, self._alpha, self._weight)
        if self.task is not None:
            omega = self._omega[g]
            terms = np.concatenate([terms, R.contact_reward(s["tip_force"], omega)[:, None]], 1)
        reward = np.where(diverged, 0.0, terms.sum(1))
        factor = np.where(self.eval_mode, 1.0, self.curriculum_factor())
        armed = self.steps >= GRACE_STEPS
        checked = errors[:, self._check_cols]
        over = exceeded(checked, self._check_thr, factor)
        over_eval = over if (factor == 1.0).all() else exceeded(checked, self._check_thr, 1.0)
        terminated = diverged | (armed & over.any(1))
        self.failed_eval |= diverged | (armed & over_eval.any(1))
        truncated = ~terminated & (self.frame >= self.bank.length[self.ref] - 1)
        return {"reward": reward, "terms": dict(zip(self.terms, terms.T, strict=True)),
                "term_matrix": terms,
                "errors": errors, "state": s, "terminated": terminated,
                "truncated": truncated, "success": truncated & ~self.failed_eval,
                "over": over & armed[:, None], "diverged": diverged, "g": g}

    def fail_reasons(self, out: dict[str, Any], i: int) -> list[str]:
        """Why copy ``i`` terminated in the step that returned ``out``."""
        why = sorted({self._check_why[k] for k in np.flatnonzero(out["over"][i])})
        return ["physics", *why] if out["diverged"][i] else why

    def _g(self) -> np.ndarray:
        return self.bank.offset[self.ref] + np.minimum(self.frame, self.bank.length[self.ref] - 1)

    def state(self) -> dict[str, np.ndarray]:
        """Batched simulator quantities in the bank's fused layout (world frame):
        ``points`` (n, P, 3) wrist, tips, level-1, level-2[, object]; ``vel`` (n, V) wrist
        linear, wrist angular, joints[, object linear, object angular]; ``rots`` (n, Q, 3, 3)
        wrist[, object]; ``joint_pos``; ``tip_force`` (n, n_tips) N."""
        ids = self.ids
        rots = self.xmat[:, ids.rot_bodies].reshape(self.n, -1, 3, 3)
        # one gather gives every velocity slot; the hinge rates and the object's local angular
        # velocity are then turned into world angular velocities in place
        vel = self.qvel[:, self._vel_gather]
        vel[:, 3:6] = np.einsum("nij,ni->nj", self.xaxis[:, ids.hinge_jnt], vel[:, 3:6])
        s = {"points": self.site_xpos[:, ids.point_sites], "vel": vel, "rots": rots,
             "joint_pos": self.qpos[:, ids.qadr[6:]]}
        if self.task is not None:
            vel[:, -3:] = np.einsum("nij,nj->ni", rots[:, 1], vel[:, -3:])
            force = self.sensordata[:, ids.force_adr]
            s["tip_force"] = np.sqrt(np.einsum("nki,nki->nk", force, force))
        return s

    def _fused_error_maps(self) -> None:
        """Linear maps from point distances (P), velocity errors (V) and rotation angles (Q) to
        the error columns: three matmuls give every term (means and sums included)."""
        b, cols = self.bank, self.error_columns
        n_pts, n_vel, n_rot = b.points.shape[1], b.vel.shape[1], b.rots.shape[1]
        sl = b.slices
        a = np.zeros((n_pts, len(cols)))
        v = np.zeros((n_vel, len(cols)))
        r = np.zeros((n_rot, len(cols)))
        for k, name in enumerate(cols):
            if name == "wrist_pos":
                a[0, k] = 1.0
            elif name.startswith("tip_"):
                a[sl["tips"].start + list(self.hand.fingers).index(name[4:]), k] = 1.0
            elif name in ("level1", "level2"):
                rows = np.arange(n_pts)[sl[name]]
                a[rows, k] = 1.0 / len(rows)
            elif name == "object_pos":
                a[n_pts - 1, k] = 1.0
            elif name == "wrist_rot":
                r[0, k] = 1.0
            elif name == "object_rot":
                r[1, k] = 1.0
            else:
                span = {"wrist_linvel": slice(0, 3), "wrist_angvel": slice(3, 6),
                        "joint_vel": sl["joint_vel"], "object_linvel": slice(n_vel - 6, n_vel - 3),
                        "object_angvel": slice(n_vel - 3, n_vel)}[name]
                rows = np.arange(n_vel)[span]
                # L1 for the wrist/object velocity vectors; mean |.| over the hand's joints
                v[rows, k] = 1.0 / len(rows) if name == "joint_vel" else 1.0
        self._map_pts, self._map_vel, self._map_rot = a, v, r

    def errors(self, s: dict[str, np.ndarray], g: np.ndarray | None = None) -> np.ndarray:
        """(n, K) tracking errors against each copy's current reference frame, columns
        :attr:`error_columns` (the kernel terms of the reward, in their table order): L2 of
        positions (mean over a level's keypoints), geodesic angles (object: up to symmetry),
        L1 of velocity vectors, mean |error| of the joint velocities."""
        b = self.bank
        g = self._g() if g is None else g
        dp = s["points"] - b.points[g]
        dist = np.sqrt(np.einsum("npi,npi->np", dp, dp))
        dv = np.abs(s["vel"] - b.vel[g])
        ang = np.empty((self.n, self._map_rot.shape[0]))
        ang[:, 0] = _angle(s["rots"][:, 0], b.rots[g, 0])
        if self.task is not None:
            ang[:, 1] = object_rotation_error(s["rots"][:, 1], b.rots[g, 1], self.symmetry)
        # einsum's own loops, not BLAS: a row's result must not depend on the batch size
        # (gemv vs gemm sum in different orders), or copy i would differ from a single env
        return (np.einsum("np,pk->nk", dist, self._map_pts)
                + np.einsum("nv,vk->nk", dv, self._map_vel)
                + np.einsum("nq,qk->nk", ang, self._map_rot))

    def observe(self, s: dict[str, np.ndarray] | None = None, g: np.ndarray | None = None
                ) -> np.ndarray:
        """(n, obs_dim) float32 observation; layout :attr:`obs_blocks`. ``s`` / ``g``: the
        current state and bank rows if already computed (a step's output has both)."""
        s = self.state() if s is None else s
        b, n, sl = self.bank, self.n, self.bank.slices
        g = self._g() if g is None else g
        ahead = np.minimum(g[:, None] + self._lookahead, self._last_row[self.ref][:, None])
        pts, rots, vel, joint_pos = s["points"], s["rots"], s["vel"], s["joint_pos"]
        ref_pts = self._obs_ref_points[ahead] - pts[:, None, self._obs_points]  # (n, k, S, 3)
        # reference rotations in the current wrist / object frame, first two columns (rot6),
        # for both bodies in one stacked product: (n, k, Q, 3, 2)
        rel = np.swapaxes(rots, -1, -2)[:, None] @ self._obs_ref_rot2[ahead]
        rot6 = rots[..., :2].reshape(n, -1, 6)
        n_tips = self._obs_points.size - 1 - (self.task is not None)
        parts = [
            joint_pos, vel[:, sl["joint_vel"]], pts[:, 0], rot6[:, 0], vel[:, 0:6],
            ref_pts[:, :, 0].reshape(n, -1),
            rel[:, :, 0].reshape(n, -1),
            ref_pts[:, :, 1:1 + n_tips].reshape(n, -1),
            (b.joint_pos[ahead] - joint_pos[:, None]).reshape(n, -1),
            (self.frame / self._phase_den[self.ref])[:, None],
        ]
        if self.task is not None:
            parts += [
                pts[:, -1] - pts[:, 0], rot6[:, 1], vel[:, -6:],
                s["tip_force"], self._shape_rows,
                ref_pts[:, :, -1].reshape(n, -1),
                rel[:, :, 1].reshape(n, -1),
            ]
        return np.concatenate(parts, axis=1).astype(np.float32)

    def close(self) -> None:
        self._render_data = None


def with_overrides(config: CoreConfig, **kwargs) -> CoreConfig:
    return replace(config, **kwargs)
