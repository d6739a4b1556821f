"""``TrackingVectorEnv``: N tracking environments stepped in one process on MuJoCo's threads.

The physics of all copies runs on ``mjbatch``'s C++ thread pool (no GIL, no processes);
observations, rewards and resets are numpy over the batch (:class:`~.core.TrackingCore`). Copy
``i`` behaves exactly like a :class:`~.tracking_env.TrackingEnv` seeded with ``seed + i``: the
same physics path and the same per-copy random stream. Autoreset: same step (gymnasium's
``AutoresetMode.SAME_STEP``): a finished copy's last observation and info are in
``infos["final_obs"]`` / ``infos["final_info"]`` and the returned observation is its reset one.
Infos hold arrays over the batch (``reward/<term>``, ``frame``) with gymnasium's ``_key`` masks.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..references import DEFAULT_VARIANT
from .core import CoreConfig, validated_action
from .tracking_env import _info, make_core, perturbation_option


class TrackingVectorEnv(VectorEnv):
    """Batched :class:`TrackingEnv`; ``action_mode="residual"`` applies residual actions on the
    reference replay (``base="reference"``) or on a batched callable ``f(obs (N, d)) -> (N, nu)``.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": ["rgb_array"]}

    def __init__(self, num_envs: int, task: str | None = None, hand: str = "xhand",
                 stage: str = "residual", reference: Any = DEFAULT_VARIANT,
                 eval_mode: bool = False,
                 action_mode: str = "absolute", base: Any = "reference",
                 residual_scale: float | Mapping[str, float] = 0.1,
                 config: CoreConfig | None = None, natural_motions: int = 0,
                 arm: str | None = None, adapter: str | None = None,
                 arm_reference: Any = None, arm_control: str = "joint",
                 **options: Any) -> None:
        if action_mode not in ("absolute", "residual"):
            raise ValueError(f"unknown action_mode {action_mode!r}")
        self.core = make_core(task, hand, stage, reference, num_envs, config, options,
                              natural_motions, arm, adapter, arm_reference, arm_control)
        self.num_envs = int(num_envs)
        self.eval_mode = bool(eval_mode)
        self.residual = action_mode == "residual"
        from .wrappers import residual_scale_vector

        self.scale = residual_scale_vector(residual_scale, self.core.nu,
                                           self.core.action_groups)
        self.base = None if (isinstance(base, str) and base == "reference") else base
        if self.residual and self.base is not None and not callable(self.base):
            from .wrappers import SB3Base

            self.base = SB3Base(base)  # batched: one forward for every copy
        nu = self.core.nu
        dim = self.core.obs_dim + (nu if self.residual else 0)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (nu,), np.float32)
        lim = self.core.cfg.obs_limit  # observations are clipped to it (the core's docstring)
        self.single_observation_space = gym.spaces.Box(-lim, lim, (dim,), np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.core.dt)}
        self._rngs = [np.random.default_rng(i) for i in range(self.num_envs)]
        self._base_action = np.zeros((self.num_envs, nu))
        self._randomize: bool | None = None

    def _observe(self, state: dict[str, np.ndarray] | None = None,
                 g: np.ndarray | None = None) -> np.ndarray:
        obs = self.core.observe(state, g)
        if not self.residual:
            return obs
        if self.base is None:
            self._base_action = self.core.reference_action()
        else:
            self._base_action = np.clip(np.asarray(self.base(obs), dtype=float), -1.0, 1.0)
        return np.concatenate([obs, self._base_action], axis=1).astype(np.float32)

    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None):
        if seed is not None:
            seeds = seed if isinstance(seed, (list, tuple)) else [seed + i
                                                                   for i in range(self.num_envs)]
            from gymnasium.utils import seeding

            self._rngs = [seeding.np_random(int(s))[0] for s in seeds]
        options = dict(options or {})
        eval_mode = bool(options.pop("eval", self.eval_mode))
        ref, start = options.pop("reference", None), options.pop("start_frame", None)
        randomize = options.pop("randomize", None)
        perturb = perturbation_option(options.pop("perturb", None))
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}")
        self._randomize = randomize
        for i in range(self.num_envs):
            self.core.reset(i, self._rngs[i], eval_mode, ref=ref, start=start,
                            randomize=randomize, perturb=perturb)
        return self._observe(), {"frame": self.core.frame.copy(),
                                 "_frame": np.ones(self.num_envs, bool)}

    def step(self, actions: np.ndarray):
        actions = validated_action(actions, self.action_space.shape, "actions")
        if self.residual:
            actions = np.clip(self._base_action + self.scale * actions, -1.0, 1.0)
        out = self.core.step(actions)
        done = out["terminated"] | out["truncated"]
        obs = self._observe(out["state"], out["g"])
        mask = np.ones(self.num_envs, bool)
        infos: dict[str, Any] = {}
        for key, value in out["terms"].items():
            infos[f"reward/{key}"], infos[f"_reward/{key}"] = value, mask
        if done.any():
            final_obs = np.empty(self.num_envs, dtype=object)
            final_info = np.empty(self.num_envs, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = obs[i].copy()
                final_info[i] = _info(self.core, out, i)
                self.core.reset(i, self._rngs[i], self.eval_mode, randomize=self._randomize)
            infos["final_obs"], infos["_final_obs"] = final_obs, done
            infos["final_info"], infos["_final_info"] = final_info, done
            obs = self._observe()
        infos["frame"], infos["_frame"] = self.core.frame.copy(), mask
        return (obs, out["reward"].astype(np.float64), out["terminated"].copy(),
                out["truncated"].copy(), infos)

    def set_curriculum_factor(self, factor: float | None) -> None:
        self.core.factor_override = None if factor is None else float(factor)

    def close_extras(self, **kwargs: Any) -> None:
        self.core.close()
