"""SB3's ``VecEnv`` over :class:`~.vector_env.TrackingVectorEnv` (one process, C++ threads).

SB3 takes its own ``VecEnv``, not gymnasium's; this adapter keeps the batched physics (instead of
N Python envs in ``DummyVecEnv``/``SubprocVecEnv``). Episode bookkeeping follows SB3's
conventions: per-env ``infos`` with ``terminal_observation``, ``TimeLimit.truncated``,
``is_success`` and ``episode`` ({"r", "l", "t"}, what ``Monitor`` would add, so SB3's logger
shows ``rollout/ep_rew_mean`` and ``rollout/success_rate``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .vector_env import TrackingVectorEnv


class SB3VecEnv(VecEnv):
    """``SB3VecEnv(num_envs, task=..., hand=..., ...)`` or ``SB3VecEnv.from_vector(vec)``;
    keyword arguments are those of :class:`TrackingVectorEnv`."""

    def __init__(self, num_envs: int | None = None, vector: TrackingVectorEnv | None = None,
                 **kwargs: Any) -> None:
        if vector is None:
            if num_envs is None:
                raise ValueError("give num_envs (and the env kwargs) or a TrackingVectorEnv")
            vector = TrackingVectorEnv(num_envs, **kwargs)
        self.vector = vector
        self.render_mode = None
        super().__init__(vector.num_envs, vector.single_observation_space,
                         vector.single_action_space)
        self._actions: np.ndarray | None = None
        self._ep_return = np.zeros(self.num_envs)
        self._ep_len = np.zeros(self.num_envs, dtype=int)
        self._t0 = time.time()

    @classmethod
    def from_vector(cls, vector: TrackingVectorEnv) -> SB3VecEnv:
        return cls(vector=vector)

    def reset(self) -> np.ndarray:
        seed = self._seeds[0]
        options = self._options[0] or None
        obs, _ = self.vector.reset(seed=seed, options=options)
        self._reset_seeds()
        self._reset_options()
        self._ep_return[:] = 0.0
        self._ep_len[:] = 0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, reward, terminated, truncated, infos = self.vector.step(self._actions)
        done = terminated | truncated
        self._ep_return += reward
        self._ep_len += 1
        out: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(done):
            info = dict(infos["final_info"][i])
            info["terminal_observation"] = infos["final_obs"][i]
            info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            info["episode"] = {"r": float(self._ep_return[i]), "l": int(self._ep_len[i]),
                               "t": round(time.time() - self._t0, 6)}
            out[i] = info
            self._ep_return[i] = 0.0
            self._ep_len[i] = 0
        return obs, reward.astype(np.float32), done, out

    def close(self) -> None:
        self.vector.close()

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        self._seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        return self._seeds

    # attribute access goes to the batched core / vector env (there are no per-env objects)
    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        if attr_name == "render_mode":
            return [None] * len(list(self._get_indices(indices)))
        value = getattr(self.vector, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self.vector, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None,
                   **method_kwargs: Any) -> list[Any]:
        result = getattr(self.vector, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: Any = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
