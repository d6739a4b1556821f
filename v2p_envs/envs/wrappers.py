"""Residual actions: ``a = clip(a_base + scale * a_res, -1, 1)`` on a tracking environment.

``scale`` is one number for every actuator or, per actuator group, a mapping with the keys
``wrist_pos``, ``wrist_rot`` and ``fingers`` (an arm-mounted hand: ``arm`` and ``fingers``;
:func:`residual_scale_vector`): the wrist's
action spans a 1.4 m box and 8 rad, a finger's its joint range, so one number cannot give the
wrist centimetres and the fingers a grip at once.

The base is the reference replay (``"reference"``: the actions that command the reference's PD
targets), a trained SB3 policy (a path to its ``.zip``; a ``vecnormalize.pkl`` beside it is used
to normalise the base's observations as in training), or any callable ``f(observation) ->
action``. The base policy sees the hand-only prefix of the observation when it was trained on
the imitator environment (its observation space is shorter), else the whole observation. The
base's action is appended to the residual policy's observation, as in the paper.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

RESIDUAL_GROUPS = ("wrist_pos", "wrist_rot", "fingers")


def residual_scale_vector(scale: float | Mapping[str, float], nu: int,
                          groups: Mapping[str, slice] | None = None) -> np.ndarray:
    """(nu,) per-actuator residual scale from one number or a ``{group: scale}`` mapping.
    ``groups``: the env's actuator groups (``core.action_groups``; default the floating
    wrist's: wrist x, y, z, the three wrist hinges, then the fingers; an arm env has ``arm``
    and ``fingers``)."""
    if groups is None:
        groups = {"wrist_pos": slice(0, 3), "wrist_rot": slice(3, 6), "fingers": slice(6, nu)}
    if isinstance(scale, Mapping):
        unknown = sorted(set(scale) - set(groups))
        missing = sorted(set(groups) - set(scale))
        if unknown or missing:
            raise ValueError(f"residual scale: expected the keys {list(groups)}, got "
                             f"{sorted(scale)}")
        out = np.empty(nu)
        for name, span in groups.items():
            out[span] = float(scale[name])
    else:
        out = np.full(nu, float(scale))
    if not (np.isfinite(out).all() and (out > 0).all()):
        raise ValueError(f"residual scale: expected finite values > 0, got {scale!r}")
    return out


class SB3Base:
    """A saved SB3 policy as a base: deterministic actions, optional VecNormalize statistics."""

    def __init__(self, path: str | os.PathLike, algo: str = "PPO") -> None:
        import stable_baselines3 as sb3

        path = Path(path)
        if not path.is_file() and path.with_suffix(".zip").is_file():
            path = path.with_suffix(".zip")
        if not path.is_file():
            raise FileNotFoundError(f"base policy checkpoint {path} does not exist")
        self.model = getattr(sb3, algo).load(path, device="cpu")
        self.obs_dim = int(np.prod(self.model.observation_space.shape))
        self.obs_rms = None
        stats = path.parent / "vecnormalize.pkl"
        if stats.is_file():
            import pickle

            with open(stats, "rb") as fh:
                vec = pickle.load(fh)
            self.obs_rms, self.clip_obs, self.epsilon = vec.obs_rms, vec.clip_obs, vec.epsilon

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        """The base action of one observation (dim,) or of a batch (n, dim) in one forward."""
        obs = np.asarray(observation, dtype=np.float32)[..., : self.obs_dim]
        if self.obs_rms is not None:
            obs = np.clip((obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon),
                          -self.clip_obs, self.clip_obs).astype(np.float32)
        action, _ = self.model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=float)


class ResidualAction(gym.Wrapper):
    """Residual control on a :class:`~v2p_envs.envs.TrackingEnv` (see the module docstring)."""

    def __init__(self, env: gym.Env, base: str | os.PathLike | Callable[[np.ndarray], Any] =
                 "reference", scale: float | Mapping[str, float] = 0.1) -> None:
        super().__init__(env)
        self.scale = residual_scale_vector(scale, env.action_space.shape[0],
                                           getattr(getattr(env.unwrapped, "core", None),
                                                   "action_groups", None))
        if isinstance(base, str) and base == "reference":
            self.base = None
        elif isinstance(base, (str, os.PathLike)):
            self.base = SB3Base(base)
        elif callable(base):
            self.base = base
        else:
            raise TypeError(f"base must be 'reference', a checkpoint path or a callable, not "
                            f"{type(base).__name__}")
        inner = env.observation_space
        nu = env.action_space.shape[0]
        self.observation_space = gym.spaces.Box(
            np.concatenate([inner.low, -np.ones(nu)]).astype(np.float32),
            np.concatenate([inner.high, np.ones(nu)]).astype(np.float32), dtype=np.float32)
        self._obs = None
        self._base_action = np.zeros(nu)

    def _base(self, obs: np.ndarray) -> np.ndarray:
        if self.base is None:
            action = self.env.unwrapped.reference_action()
        else:
            action = np.asarray(self.base(obs), dtype=float).reshape(self.action_space.shape)
        return np.clip(action, -1.0, 1.0)

    def _augment(self, obs: np.ndarray) -> np.ndarray:
        self._obs = obs
        self._base_action = self._base(obs)
        return np.concatenate([obs, self._base_action]).astype(np.float32)

    @property
    def base_action(self) -> np.ndarray:
        return self._base_action.astype(np.float32)

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        return self._augment(obs), info

    def step(self, action: np.ndarray):
        from .core import validated_action

        residual = validated_action(action, self.action_space.shape, "residual action")
        combined = np.clip(self._base_action + self.scale * residual, -1.0, 1.0)
        obs, reward, terminated, truncated, info = self.env.step(combined.astype(np.float32))
        return self._augment(obs), reward, terminated, truncated, info
