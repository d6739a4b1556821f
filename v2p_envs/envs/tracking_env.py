"""``TrackingEnv``: a Gymnasium env that makes a floating robot hand track a RobotDemo reference.

Stages (the paper's residual RL): ``stage="imitator"`` tracks the hand only (no objects in the
scene; hand friction 4.0; all references of the hand, one drawn per reset); ``stage="residual"``
tracks hand and object of one task (hand and object friction 2.0, table 0.1; MuJoCo takes the
larger friction of two touching geoms, so hand-object contacts use 2.0, object-table 2.0 and
hand-table the hand's value: the paper's Isaac Gym values average instead, see the README).

Control: one step per reference frame (``control_decimation`` > 1 interpolates the reference),
``substeps`` physics steps of ~2 ms each. Action in [-1, 1]^nu: position-actuator targets, the
wrist's x, y, z mapped to a world box (``sim.tracking_scene.WRIST_POS_LO/HI``), its three
Euler hinges to +-``WRIST_ROT_LIMIT`` rad, each finger actuator to its control (joint) range.

Observation (flat float32; ``env.unwrapped.obs_blocks`` lists (name, size) in order):
``joint_pos, joint_vel`` (hand joints), ``wrist_pos (3), wrist_rot6 (6)`` (first two columns of
the rotation matrix), ``wrist_linvel, wrist_angvel`` (world), then for each lookahead frame k in
``lookahead`` the reference relative to the current state: ``ref_wrist_pos`` (world delta),
``ref_wrist_rot6`` (R_wrist^T R_ref), ``ref_tips`` (world deltas of every fingertip),
``ref_joint_pos`` (joint deltas), then ``phase`` (frame / last frame). This is the hand-only
prefix (``hand_obs_dim``), the imitator's whole observation. The residual stage appends
``object_pos_rel`` (object minus wrist), ``object_rot6``, ``object_linvel``, ``object_angvel``,
``tip_force`` (N, net contact force of each fingertip link on the object), ``shape`` (32-point
basis-point-set distances, m) and per lookahead ``ref_object_pos`` / ``ref_object_rot6``.

Arm-mounted hand (``arm="ur5e"``, ids ``V2P/<Task>-UR5e-<Hand>-v0``): the same task, reference
targets, reward and termination; the robot is the arm carrying the hand
(:class:`~v2p_envs.sim.arm_tracking_scene.ArmTrackingScene`): the action's first entries are
the arm's joint targets over its joint ranges instead of the wrist's six, reset states and the
zero-residual base come from the arm-hand reference (``arm_reference``, ``adapter``; the arm
executes its targets with joint servos, or ``arm_control="impedance"``: a Cartesian impedance
at the hand with the floating wrist's gains, :mod:`v2p_envs.sim.arm_impedance`), and the
observation appends the arm's joints (``arm_joint_pos``, ``arm_joint_vel``,
``ref_arm_joint_pos``).

Reward: :mod:`v2p_envs.envs.rewards` (``info["reward/<term>"]`` for every term; their sum is the
reward). Termination: :mod:`v2p_envs.envs.termination`; ``truncated`` at the end of the
reference; ``info["success"]`` (and SB3's ``info["is_success"]``) on the last step of an episode.
Reset options: ``eval`` (frame 0, no randomisation, evaluation thresholds), ``start_frame``,
``reference`` (index, imitator stage), ``randomize`` (force domain randomisation on or off),
``perturb`` (True or a :class:`~v2p_envs.envs.randomize.Perturbation`: the robust evaluation
protocol's object offset, yaw, friction and mass, drawn from the reset's seed).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ..hands import load_hand
from ..references import DEFAULT_VARIANT
from ..tasks import get_task
from .core import CoreConfig, TrackingCore, validated_action
from .loading import resolve_references

STAGES = ("imitator", "residual")


def make_core(task: str | None, hand: str, stage: str, reference: Any, n: int,
              config: CoreConfig | None, overrides: dict[str, Any],
              natural_motions: int = 0, arm: str | None = None, adapter: str | None = None,
              arm_reference: Any = None, arm_control: str = "joint") -> TrackingCore:
    """The core of one env id. ``arm`` (e.g. ``"ur5e"``): the hand on that arm (``adapter``
    from its metadata), following the arm-hand reference ``arm_reference``
    (:func:`~v2p_envs.envs.arm_loading.resolve_arm_reference`; None: solved by the IK),
    executed by ``arm_control`` (``"joint"`` servos or the hand ``"impedance"``)."""
    from dataclasses import fields, replace

    if stage not in STAGES:
        raise ValueError(f"unknown stage {stage!r}; expected one of {STAGES}")
    residual = stage == "residual"
    if residual and task is None:
        raise ValueError("the residual stage needs a task")
    known = {f.name for f in fields(CoreConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise TypeError(f"unknown environment option(s) {unknown}; known: {sorted(known)}")
    cfg = replace(config or CoreConfig(), residual=residual, **overrides)
    from ..references import hand_key

    hand_model = load_hand(hand_key(hand))
    refs = resolve_references(task if residual else None, hand_model.name, reference)
    if natural_motions:
        if residual:
            raise ValueError("natural_motions: hand-only references are for the imitator stage")
        from ..pipeline import natural_references

        refs += natural_references(hand_model.name, natural_motions)
    if arm is None:
        if adapter is not None or arm_reference is not None or arm_control != "joint":
            raise ValueError("adapter / arm_reference / arm_control: only with an arm "
                             "(arm='ur5e')")
        return TrackingCore(hand_model, refs, get_task(task) if residual else None, n=n,
                            config=cfg)
    if not residual:
        raise ValueError("arm: the arm-mounted environments are residual-stage (task) ones")
    from ..arms import load_arm_hand
    from ..sim.arm_tracking_scene import ArmTrackingScene
    from .arm_loading import resolve_arm_reference

    arm_hand = load_arm_hand(arm, hand_model, hand_model.side, adapter)
    arm_demos = [resolve_arm_reference(r, arm_hand, arm_reference) for r in refs]
    return TrackingCore(hand_model, refs, get_task(task), n=n, config=cfg,
                        scene_type=ArmTrackingScene,
                        scene_kwargs={"arm_hand": arm_hand, "arm_demos": arm_demos,
                                      "arm_control": arm_control})


def perturbation_option(value: Any) -> Any:
    """The ``perturb`` reset option: None/False (off), True (the default protocol) or a
    Perturbation."""
    from .randomize import Perturbation

    if value is None or value is False:
        return None
    if value is True:
        return Perturbation()
    if isinstance(value, Perturbation):
        return value
    raise ValueError(f"reset option perturb: expected a bool or a Perturbation, got {value!r}")


def _info_keys(core: TrackingCore) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The info keys of the reward terms and errors, made once per core (a step's hot path)."""
    keys = getattr(core, "_info_keys", None)
    if keys is None:
        keys = (tuple(f"reward/{k}" for k in core.terms),
                tuple(f"error/{k}" for k in core.error_columns))
        core._info_keys = keys
    return keys


def _info(core: TrackingCore, out: dict[str, Any] | None, i: int) -> dict[str, Any]:
    info: dict[str, Any] = {"frame": int(core.frame[i]), "reference": int(core.ref[i])}
    if out is None:
        return info
    reward_keys, error_keys = _info_keys(core)
    info.update(zip(reward_keys, out["term_matrix"][i].tolist(), strict=True))
    info.update(zip(error_keys, out["errors"][i].tolist(), strict=True))
    if out["terminated"][i]:
        info["fail_reasons"] = core.fail_reasons(out, i)
    if out["terminated"][i] or out["truncated"][i]:
        info["success"] = info["is_success"] = bool(out["success"][i])
    return info


class TrackingEnv(gym.Env):
    """One tracking environment; the module docstring documents spaces, reward and resets."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, task: str | None = None, hand: str = "xhand", stage: str = "residual",
                 reference: Any = DEFAULT_VARIANT, eval_mode: bool = False,
                 render_mode: str | None = None,
                 render_size: tuple[int, int] = (320, 240), camera: str = "front",
                 config: CoreConfig | None = None, natural_motions: int = 0,
                 arm: str | None = None, adapter: str | None = None,
                 arm_reference: Any = None, arm_control: str = "joint",
                 **options: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r} unsupported; use 'rgb_array' or None")
        self.core = make_core(task, hand, stage, reference, 1, config, options, natural_motions,
                              arm, adapter, arm_reference, arm_control)
        self.stage, self.eval_mode = stage, bool(eval_mode)
        self.render_mode, self.render_size, self.camera = render_mode, render_size, camera
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.core.dt)}
        nu = self.core.nu
        self.action_space = gym.spaces.Box(-1.0, 1.0, (nu,), np.float32)
        lim = self.core.cfg.obs_limit  # observations are clipped to it (the core's docstring)
        self.observation_space = gym.spaces.Box(-lim, lim, (self.core.obs_dim,), np.float32)
        self._renderer = None

    @property
    def obs_blocks(self) -> list[tuple[str, int]]:
        return self.core.obs_blocks

    @property
    def hand_obs_dim(self) -> int:
        return self.core.hand_obs_dim

    def reference_action(self) -> np.ndarray:
        """The zero-residual replay's action for the current state (float32)."""
        return self.core.reference_action()[0].astype(np.float32)

    def set_curriculum_factor(self, factor: float | None) -> None:
        """Fix the termination threshold factor (None: back to the configured schedule)."""
        self.core.factor_override = None if factor is None else float(factor)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        eval_mode = bool(options.pop("eval", self.eval_mode))
        self.core.reset(0, self.np_random, eval_mode, ref=options.pop("reference", None),
                        start=options.pop("start_frame", None),
                        randomize=options.pop("randomize", None),
                        perturb=perturbation_option(options.pop("perturb", None)))
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}")
        return self.core.observe()[0], _info(self.core, None, 0)

    def step(self, action: np.ndarray):
        action = validated_action(action, self.action_space.shape, "action")
        out = self.core.step(action[None])
        obs = self.core.observe(out["state"], out["g"])[0]
        return (obs, float(out["reward"][0]), bool(out["terminated"][0]),
                bool(out["truncated"][0]), _info(self.core, out, 0))

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        import mujoco

        if self._renderer is None:
            w, h = self.render_size
            model = self.core.model
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, w)
            model.vis.global_.offheight = max(model.vis.global_.offheight, h)
            self._renderer = mujoco.Renderer(model, height=h, width=w)
        self._renderer.update_scene(self.core.render_data(0), camera=self.camera)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.core.close()
