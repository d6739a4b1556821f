"""The batched tracking simulation behind :class:`TrackingEnv` and :class:`TrackingVectorEnv`.

One :class:`TrackingCore` steps ``n`` copies of one :class:`~v2p_envs.sim.tracking_scene.
TrackingScene` (the compiled model, ids, sensors, friction and reference bank) with ``mjbatch``
(MuJoCo on a C++ thread pool, GIL released; each copy keeps its full integration state,
warm-start included, so a copy steps exactly like ``mj_step`` on its own ``MjData``:
bit-identical to :func:`v2p_envs.sim.replay.replay` and to a single environment). The batch
ends every control step with ``mj_forward`` so positions, contacts and contact sensors describe
the reached state. The task logic (action mapping, observations, rewards, termination) is
numpy over the batch's live (n, ...) views, so one copy and sixteen cost nearly the same
Python time. Domain randomisation writes per-copy model parameters (``Batch.expand``).

Object assist (``CoreConfig.assist_steps``, training only, never in evaluation mode): a
force and torque on the manipulated object, ``w m (k (p_ref - p) + c (v_ref - v) - g)`` and its
rotational twin per principal axis of inertia, pull it towards the next reference frame's pose
(k = (2 pi f)^2, c = 2 (2 pi f): critically damped at ``assist_hz``), re-evaluated every
:data:`ASSIST_SUBSTEPS` physics steps. The weight ``w`` falls linearly from 1 to 0 over
``assist_steps`` env steps, a curriculum in the spirit of DexMachina's virtual object
controllers: early on the object follows its reference even under a poor grasp, so the
imitation and object rewards are reachable; by the end the hand alone must carry it.

Safety: a copy whose state is non-finite or moves faster than ``CoreConfig.max_speed`` (m/s or
rad/s of any degree of freedom) terminates on that step with reason ``physics``, and every
observation is clipped to +-``CoreConfig.obs_limit`` (non-finite entries become 0), so no value
beyond that bound reaches a policy. Non-finite actions (NaN or inf) raise ``ValueError``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from ..demo import RobotDemo
from ..rotations import matrix_angle, matrix_to_axis_angle, object_rotation_error
from ..sim.scene import PHYSICS_DT_S, SceneConfig
from ..sim.tracking_scene import TrackingScene, TrackingSceneConfig
from . import rewards as R
from .observation import Observation
from .randomize import Perturbation, Randomization, apply_randomization
from .termination import Curriculum, TerminationConfig, exceeded, thresholds


def _clip(x: np.ndarray, lo: float | np.ndarray, hi: float | np.ndarray) -> np.ndarray:
    """np.clip without its Python dispatch (~10 us a call, four calls an env step)."""
    return np.minimum(np.maximum(x, lo), hi)


def validated_action(action: Any, shape: tuple[int, ...], what: str = "action") -> np.ndarray:
    """``action`` as a float array of ``shape`` with finite values, else a ValueError naming
    the expected and the received (NaN and inf are refused alike, never clipped)."""
    out = np.asarray(action, dtype=float)
    if out.shape != tuple(shape):
        raise ValueError(f"{what}: expected shape {tuple(shape)}, got {out.shape}")
    if not np.isfinite(out).all():
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(out))[0])
        raise ValueError(f"{what}: expected finite values, got NaN/inf ({out[bad]} at index "
                         f"{bad})")
    return out


_STATE = mujoco.mjtState.mjSTATE_INTEGRATION  # mjbatch's per-copy state (warm-start included)
# Simulation time of reference frame 0. MuJoCo resets a diverged data to time 0, so an offset
# makes every such reset visible as time running backwards (see TrackingCore.physics).
_TIME_ORIGIN_S = 1000.0
ASSIST_SUBSTEPS = 4  # physics steps between updates of the object assist's spring (8 ms)


@dataclass(frozen=True)
class CoreConfig:
    """Physics, task and episode settings of a tracking environment (see the env docstring);
    the defaults are the paper's values. Override with ``dataclasses.replace`` or as
    ``gymnasium.make`` keyword arguments."""

    residual: bool = True  # residual stage: object terms, contact reward, friction 2.0
    physics_dt_s: float = PHYSICS_DT_S  # rounded so a control step has whole substeps
    control_decimation: int = 1  # control steps per reference frame (targets interpolated)
    hand_friction: float | None = None  # None: the paper's 2.0 (residual) / 4.0 (imitator)
    object_friction: float = 2.0
    velocity_feedforward: bool = True
    scene: SceneConfig = field(default_factory=SceneConfig)  # solver, cone, no-slip, wrist PD
    lookahead: tuple[int, ...] = (1, 2, 4)  # reference frames ahead in the observation
    reward: R.RewardConfig = field(default_factory=R.RewardConfig)
    termination: TerminationConfig = field(default_factory=TerminationConfig)
    curriculum: Curriculum = field(default_factory=Curriculum)
    randomization: Randomization | None = field(default_factory=Randomization)
    min_start_margin: int = 16  # RSI starts at least this many frames before the end
    frame0_fraction: float = 0.0  # training resets at frame 0 instead of RSI, this often
    # Object assist (training only): a spring-damper pulls the manipulated object to its
    # reference pose with a weight falling linearly from 1 to 0 over this many env steps
    # (0: off). See TrackingCore.assist_weight.
    assist_steps: int = 0
    assist_hz: float = 8.0  # the spring's natural frequency at weight 1 (critically damped)
    max_speed: float = 1e3  # m/s or rad/s of any dof beyond which a copy counts as diverged
    obs_limit: float = 1e4  # every observation entry is clipped to +-this
    n_threads: int = 2

    @property
    def friction_hand(self) -> float:
        if self.hand_friction is not None:
            return self.hand_friction
        return 2.0 if self.residual else 4.0

    def tracking_scene(self) -> TrackingSceneConfig:
        """The physics part of this config, as the scene (and C2) take it."""
        return TrackingSceneConfig(
            physics_dt_s=self.physics_dt_s, control_decimation=self.control_decimation,
            hand_friction=self.friction_hand, object_friction=self.object_friction,
            velocity_feedforward=self.velocity_feedforward, scene=self.scene)


class TrackingCore:
    """``n`` copies of one tracking scene; see the module docstring."""

    def __init__(self, hand: object, references: list[RobotDemo], task: object | None,
                 n: int = 1, config: CoreConfig | None = None,
                 scene_type: type[TrackingScene] = TrackingScene,
                 scene_kwargs: dict[str, Any] | None = None) -> None:
        """``scene_type`` / ``scene_kwargs``: the scene class and its extra arguments (an
        arm-mounted hand's :class:`~v2p_envs.sim.arm_tracking_scene.ArmTrackingScene`)."""
        self.cfg = config or CoreConfig()
        self.n = int(n)
        if self.n < 1:
            raise ValueError(f"need at least one environment copy, got n={n}")
        if task is None and self.cfg.residual:
            raise ValueError("the residual stage tracks an object: give a task")
        scene = scene_type(hand, references, task, self.cfg.tracking_scene(),
                           **(scene_kwargs or {}))
        self.scene = scene
        self.hand, self.task, self.prefix = scene.hand, scene.task, scene.prefix
        self.model, self.ids, self.bank = scene.model, scene.ids, scene.bank
        self.substeps, self.dt = scene.substeps, scene.dt
        self.object_def, self.symmetry = scene.object_def, scene.symmetry
        self._ctrl_lo, self._ctrl_hi = scene.ctrl_lo, scene.ctrl_hi
        self._ctrl_half = 0.5 * (self._ctrl_hi - self._ctrl_lo)
        self._setup_task()
        import mjbatch

        self.batch = mjbatch.Batch(self.model, self.n, num_threads=max(1, min(
            self.cfg.n_threads, self.n)), forward=True)
        b = self.batch
        self.qpos, self.qvel, self.ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self.time, self.site_xpos = b.bind("time"), b.bind("site_xpos")
        self.xmat, self.xaxis = b.bind("xmat"), b.bind("xaxis")
        self.sensordata, self.warmstart = b.bind("sensordata"), b.bind("qacc_warmstart")
        # an arm under hand impedance: its target frame follows the arm's joint targets
        self._hand_target = getattr(scene, "hand_target", None)
        if self._hand_target is not None:
            k = scene.target_mocap
            self._mocap_pos, self._mocap_quat = (b.bind("mocap_pos")[:, k],
                                                 b.bind("mocap_quat")[:, k])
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
        # actions drive ids.act: every actuator but an arm impedance's (its targets follow)
        self.nu = len(self.ids.act)
        self.last_action = np.zeros((self.n, self.nu))
        self._setup_assist()
        self.observation = Observation(self.bank, hand, task, self.object_def,
                                       self.cfg.lookahead, self.n, self.cfg.obs_limit,
                                       n_arm=0 if self.ids.wrist_vel_adr is None
                                       else self.ids.n_base)
        self.shape, self.obs_blocks = self.observation.shape, self.observation.blocks

    def _setup_task(self) -> None:
        """Per-step constants of the task logic: the velocity gather, the contact weights of
        every reference frame, the reward table as arrays, the termination thresholds and the
        fused error maps."""
        hand, task, rcfg = self.hand, self.task, self.cfg.reward
        ids = self.ids
        # the six wrist velocity slots: the floating wrist's dofs, or placeholders that
        # state() overwrites from the wrist's velocity sensors (an arm)
        base = ids.dadr[:6] if ids.wrist_vel_adr is None else np.zeros(6, dtype=int)
        gather = [base, ids.dadr[ids.n_base:]]
        if task is not None:
            gather.append(self.ids.obj_dadr + np.arange(6))
        self._vel_gather = np.concatenate(gather).astype(int)
        self._omega = (R.proximity_weights(self.bank.tip_surface_m, rcfg.contact_near_m,
                                           rcfg.contact_far_m) if task is not None else None)
        self.terms = R.terms_for(tuple(hand.fingers), self.cfg.residual, rcfg.terms)
        kernel_terms = [t for t in self.terms if t != "contact"]
        self._alpha = np.array([rcfg.terms[t].alpha for t in kernel_terms])
        self._weight = np.array([rcfg.terms[t].weight for t in kernel_terms])
        order = ["wrist_pos", "wrist_rot", *[f"tip_{f}" for f in hand.fingers], "level1",
                 "level2", "wrist_linvel", "wrist_angvel", "joint_vel"]
        if task is not None:
            order += ["object_pos", "object_rot", "object_linvel", "object_angvel"]
        if order != kernel_terms:  # the fused error matrix relies on this column order
            raise RuntimeError(f"reward term order {kernel_terms} != error columns {order}")
        self.error_columns = kernel_terms
        self.error_index = {name: k for k, name in enumerate(kernel_terms)}
        self._check_cols, self._check_thr, self._check_why = thresholds(
            kernel_terms, self.cfg.termination)
        self._fused_error_maps()

    def _setup_assist(self) -> None:
        """The object assist's views and constants (see the module docstring)."""
        self._assist = self.task is not None and self.cfg.assist_steps > 0
        if not self._assist:
            return
        body = self.ids.obj_body
        self._xfrc = self.batch.bind("xfrc_applied")[:, body]  # (n, 6) world force, torque
        self._ximat = self.batch.bind("ximat")[:, body]  # principal inertia axes (world)
        omega = 2.0 * np.pi * self.cfg.assist_hz
        self._assist_k, self._assist_c = omega**2, 2.0 * omega
        self._gravity = np.asarray(self.model.opt.gravity, dtype=float)

    def assist_weight(self) -> np.ndarray:
        """(n,) weight of the object assist: 1 -> 0 linearly over ``assist_steps`` env steps
        (over every copy, like the curriculum), 0 for copies in evaluation mode."""
        if not self._assist:
            return np.zeros(self.n)
        w = max(0.0, 1.0 - self.total_steps / self.cfg.assist_steps)
        return np.where(self.eval_mode, 0.0, w)

    def _apply_assist(self) -> None:
        w = self.assist_weight()
        b, ids = self.bank, self.ids
        g = self.bank.offset[self.ref] + np.minimum(self.frame + 1, self.bank.length[self.ref] - 1)
        body = ids.obj_body
        mass = (self.params["body_mass"][:, body] if self.params is not None
                else np.full(self.n, self.model.body_mass[body]))
        inertia = (self.params["body_inertia"][:, body] if self.params is not None
                   else np.tile(self.model.body_inertia[body], (self.n, 1)))
        pos = self.site_xpos[:, ids.point_sites[-1]]
        rot = self.xmat[:, body].reshape(self.n, 3, 3)
        lin = self.qvel[:, ids.obj_dadr:ids.obj_dadr + 3]
        ang = np.einsum("nij,nj->ni", rot, self.qvel[:, ids.obj_dadr + 3:ids.obj_dadr + 6])
        k, c = self._assist_k, self._assist_c
        force = k * (b.points[g, -1] - pos) + c * (b.object_linvel[g] - lin) - self._gravity
        err = matrix_to_axis_angle(b.object_rot[g] @ np.swapaxes(rot, -1, -2))
        # per principal axis (a brush's long axis has a tenth of the others' inertia: one
        # scalar inertia would make that axis' spring unstable at the control rate)
        axes = self._ximat.reshape(self.n, 3, 3)
        accel = np.einsum("nji,nj->ni", axes, k * err + c * (b.object_angvel[g] - ang))
        torque = np.einsum("nij,nj->ni", axes, inertia * accel)
        self._xfrc[:, :3] = (w * mass)[:, None] * force
        self._xfrc[:, 3:] = w[:, None] * torque

    @property
    def action_groups(self) -> dict[str, slice]:
        """Actuator groups of the action (the residual scale's keys): the floating wrist's
        position and rotation then the fingers, or the arm's joints then the fingers."""
        nb = self.ids.n_base
        if self.ids.wrist_vel_adr is None:
            return {"wrist_pos": slice(0, 3), "wrist_rot": slice(3, 6),
                    "fingers": slice(6, self.nu)}
        return {"arm": slice(0, nb), "fingers": slice(nb, self.nu)}

    @property
    def obs_dim(self) -> int:
        return self.observation.dim

    @property
    def hand_obs_dim(self) -> int:
        """Length of the hand-only prefix of the observation (the imitator's observation)."""
        return self.observation.hand_dim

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
              randomize: bool | None = None, perturb: Perturbation | None = None) -> None:
        """Reference-state initialisation of copy ``i`` (frame 0 and no DR in eval mode;
        ``randomize`` overrides the DR choice). ``perturb``: the robust protocol's object
        offset, yaw and physics draw (:class:`~v2p_envs.envs.randomize.Perturbation`)."""
        bank = self.bank
        r = int(rng.integers(bank.n_refs)) if ref is None else int(ref)
        if not 0 <= r < bank.n_refs:
            raise ValueError(f"reference index {r} out of range (0..{bank.n_refs - 1})")
        last = int(bank.length[r]) - 1
        if start is None:
            hi = max(1, last - self.cfg.min_start_margin)
            start = 0 if eval_mode else int(rng.integers(hi))
            if not eval_mode and self.cfg.frame0_fraction > 0 and (
                    rng.uniform() < self.cfg.frame0_fraction):
                start = 0
        if not 0 <= start < last:
            raise ValueError(f"start frame {start} outside 0..{last - 1}")
        if perturb is not None and self.task is None:
            raise ValueError("perturb: the robust protocol moves the object; this env has none")
        if perturb is not None and self.params is None:
            raise ValueError("perturb: needs per-copy physics parameters; make the env with "
                             "domain randomisation enabled (the default)")
        if self.params is not None:
            use = (not eval_mode) if randomize is None else bool(randomize)
            rand = perturb.physics if perturb is not None else (
                self.cfg.randomization if use else None)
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
            if perturb is not None:
                self._perturb_object(qpos, perturb, rng)
        self.ctrl[i, self.ids.act] = bank.ctrl[g]
        if self._hand_target is not None:
            self._mocap_pos[i], self._mocap_quat[i] = (
                x[0] for x in self._hand_target(bank.ctrl[g, :self.ids.n_base]))
        self.time[i] = _TIME_ORIGIN_S + start * self.dt
        self.batch.forward(ids)
        self.ref[i], self.frame[i], self.steps[i] = r, start, 0
        self.failed_eval[i] = False
        self.eval_mode[i] = eval_mode
        self.last_action[i] = self.action_from_ctrl(bank.ctrl[g])

    @property
    def task_object_index(self) -> int:
        return self.scene.task_object_index

    def _perturb_object(self, qpos: np.ndarray, perturb: Perturbation,
                        rng: np.random.Generator) -> None:
        """Shift the manipulated object in the table plane and turn it about the world z."""
        from ..rotations import quat_multiply

        supported = any(o.role == "static" for o in self.task.objects)
        shift, yaw = perturb.draw(rng, supported)
        adr = self.ids.obj_qadr
        qpos[adr:adr + 2] += shift
        turn = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        qpos[adr + 3:adr + 7] = quat_multiply(turn, qpos[adr + 3:adr + 7])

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
        if self._hand_target is not None:
            self._mocap_pos[:], self._mocap_quat[:] = self._hand_target(ctrl[:, :self.ids.n_base])
        if self._assist and self.assist_weight().any():
            # the spring is re-evaluated every few substeps: held over a whole control step
            # (34 ms) a spring stiff enough to matter would be unstable
            done = 0
            while done < self.substeps:
                chunk = min(ASSIST_SUBSTEPS, self.substeps - done)
                self._apply_assist()
                self.batch.step(nstep=chunk)
                done += chunk
        else:
            if self._assist:
                self._xfrc[:] = 0.0
            self.batch.step(nstep=self.substeps)
        # Normal: time advanced by exactly one control step. After a divergence MuJoCo reset
        # the data (time 0) mid-step, so less time has passed than the step's substeps.
        return self.time < t_before + self.dt - 0.5 * self.dt / self.substeps

    def _unsafe(self) -> np.ndarray:
        """(n,) True where the state is non-finite or some dof moves faster than max_speed."""
        speed = np.abs(self.qvel)
        with np.errstate(invalid="ignore"):
            fast = ~(speed <= self.cfg.max_speed).all(1)  # NaN compares False: counted
        return fast | ~np.isfinite(self.qpos).all(1)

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
        action = np.asarray(action, dtype=float)
        if action.size != self.n * self.nu:
            raise ValueError(f"action: expected {self.n} x {self.nu} values (copies x "
                             f"actuators), got shape {action.shape}")
        action = action.reshape(self.n, -1)
        if not np.isfinite(action).all():
            bad = np.argwhere(~np.isfinite(action))[0]
            raise ValueError(f"non-finite action {action[tuple(bad)]} (copy {bad[0]}, actuator "
                             f"{bad[1]}); actions must be finite, in [-1, 1]")
        diverged = self.physics(self.ctrl_from_action(action))
        diverged |= self._unsafe()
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
            contact = R.contact_reward(s["tip_force"], omega, self.cfg.reward.terms["contact"],
                                       self.cfg.reward.contact_eps)
            terms = np.concatenate([terms, contact[:, None]], 1)
        reward = np.where(diverged, 0.0, terms.sum(1))
        factor = np.where(self.eval_mode, 1.0, self.curriculum_factor())
        armed = self.steps >= self.cfg.termination.grace_steps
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
        if ids.wrist_vel_adr is None:
            vel[:, 3:6] = np.einsum("nij,ni->nj", self.xaxis[:, ids.hinge_jnt], vel[:, 3:6])
        else:
            vel[:, 0:6] = self.sensordata[:, ids.wrist_vel_adr]
        s = {"points": self.site_xpos[:, ids.point_sites], "vel": vel, "rots": rots,
             "joint_pos": self.qpos[:, ids.qadr[ids.n_base:]]}
        if ids.wrist_vel_adr is not None:  # an arm: its joints, for the observation
            s["arm_pos"] = self.qpos[:, ids.qadr[:ids.n_base]]
            s["arm_vel"] = self.qvel[:, ids.dadr[:ids.n_base]]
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
        ang[:, 0] = matrix_angle(s["rots"][:, 0], b.rots[g, 0])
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
        return self.observation(s, self._g() if g is None else g, self.ref, self.frame)

    def close(self) -> None:
        self._render_data = None

