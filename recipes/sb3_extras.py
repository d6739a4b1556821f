"""What the paper's PPO (rl_games) has and Stable-Baselines3's PPO has no switch for.

* :class:`BoundedPPO`: PPO plus rl_games' *bounds loss* on the Gaussian action mean,
  ``coef * mean_batch(sum_dims(relu(mu - b)^2 + relu(-b - mu)^2))`` with rl_games' soft bound
  ``b = 1.1`` (the action space is [-1, 1]). SB3's ``PPO.train()`` builds its loss inline and has
  no hook for an extra term, so instead of copying that method, ``BoundedPPO.train()`` wraps
  ``super().train()`` in :func:`bounds_loss_hook`: the hook computes the bounds loss wherever the
  policy builds its action distribution (``evaluate_actions``) and back-propagates it inside the
  optimizer's ``zero_grad()``, which SB3 calls right before ``loss.backward()``; the gradient
  SB3 then clips and applies is exactly that of ``loss + bounds_loss`` (a test pins this).
  Nothing of it is saved: a checkpoint is a plain SB3 PPO with the standard MlpPolicy, so
  ``PPO.load`` (and the env's ``SB3Base``) read it without this module.
* :class:`LearningRateCallback`: rl_games' KL-adaptive learning rate (``lr /= 1.5`` when the
  last update's KL > 2 x threshold, ``lr *= 1.5`` when < threshold / 2, clamped to
  [min_lr, max_lr]), optionally after a linear warm-up (the residual stage) during which the
  same rule scales the ramp down. The rate lives in ``model.learning_rate`` (a float, saved with
  the model: ``--resume`` continues it); its own state (warm-up factor, last KL) is in
  ``state_dict()``, which ``train.py`` saves in every checkpoint.

The run-folder callbacks (curves, checkpoints, frame-0 evaluation, early stop) are in
``callbacks.py``, the checkpoint format in ``checkpoint.py``.

This module is imported by ``train.py`` and, as ``recipes.sb3_extras``, by rl-zoo3 (``ppo.yml``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.utils import ConstantSchedule

RL_GAMES_SOFT_BOUND = 1.1


# --------------------------------------------------------------------------- bounds loss
def bounds_loss(mean: th.Tensor, bound: float = RL_GAMES_SOFT_BOUND) -> th.Tensor:
    """rl_games' bounds loss of action means ``(batch, dims)``: 0 inside [-bound, bound]."""
    high = th.clamp_min(mean - bound, 0.0) ** 2
    low = th.clamp_max(mean + bound, 0.0) ** 2
    return (high + low).sum(dim=-1).mean()


@contextlib.contextmanager
def bounds_loss_hook(policy: ActorCriticPolicy, coef: float,
                     bound: float = RL_GAMES_SOFT_BOUND) -> Iterator[list[float]]:
    """Add ``coef * bounds_loss(action mean)`` to every PPO gradient step inside the block.

    Yields the list of the bounds-loss values of the steps taken. Relies on SB3's order
    ``evaluate_actions -> optimizer.zero_grad() -> loss.backward() -> clip -> step``.
    """
    pending: list[th.Tensor] = []
    values: list[float] = []
    dist_from_latent = policy._get_action_dist_from_latent
    optimizer = policy.optimizer
    zero_grad = optimizer.zero_grad

    def dist_with_bounds(latent_pi: th.Tensor):
        dist = dist_from_latent(latent_pi)
        pending[:] = [coef * bounds_loss(dist.distribution.mean, bound)]
        return dist

    def zero_grad_with_bounds(set_to_none: bool = True) -> None:
        zero_grad(set_to_none=set_to_none)
        if pending:
            extra = pending.pop()
            values.append(float(extra.detach()))
            if extra.requires_grad:
                # keep the shared forward graph for SB3's own loss.backward() that follows
                extra.backward(retain_graph=True)

    policy._get_action_dist_from_latent = dist_with_bounds  # instance attributes shadow the
    optimizer.zero_grad = zero_grad_with_bounds  # class methods until the block ends
    try:
        yield values
    finally:
        del policy._get_action_dist_from_latent
        del optimizer.zero_grad


class BoundedPPO(PPO):
    """SB3 PPO + rl_games' bounds loss on the action mean (see the module docstring)."""

    def __init__(self, *args: Any, bounds_loss_coef: float = 1e-4,
                 bounds_soft_bound: float = RL_GAMES_SOFT_BOUND, **kwargs: Any) -> None:
        self.bounds_loss_coef = float(bounds_loss_coef)
        self.bounds_soft_bound = float(bounds_soft_bound)
        super().__init__(*args, **kwargs)

    def train(self) -> None:
        if self.bounds_loss_coef <= 0:
            return super().train()
        with bounds_loss_hook(self.policy, self.bounds_loss_coef, self.bounds_soft_bound) as bl:
            super().train()
        if bl:
            self.logger.record("train/bounds_loss", float(np.mean(bl)))


# --------------------------------------------------------------------------- learning rate
def adaptive_kl_lr(lr: float, kl: float, threshold: float = 0.008, factor: float = 1.5,
                   min_lr: float = 1e-6, max_lr: float = 1e-2) -> float:
    """rl_games' ``AdaptiveScheduler`` rule: the next learning rate after an update of KL ``kl``."""
    if kl > 2.0 * threshold:
        lr = lr / factor
    elif kl < 0.5 * threshold:
        lr = lr * factor
    return float(min(max(lr, min_lr), max_lr))


class LearningRateCallback(BaseCallback):
    """``schedule="adaptive"``: the KL rule after every PPO update, from ``learning_rate``.
    ``schedule="warmup"``: for the first ``warmup_steps`` env steps the rate is a linear ramp to
    ``learning_rate`` (from one batch's worth: ``learning_rate * batch / warmup_steps``) times a
    factor in (0, 1] that the same KL rule moves (so a too-large KL still lowers the rate), then
    the KL rule alone. ``schedule="constant"``: nothing. The KL is the mean approximate KL of the
    last epoch of the previous update (SB3's ``train/approx_kl``). The rate is set before each
    update, in ``model.learning_rate`` and ``model.lr_schedule``, both saved with the model."""

    def __init__(self, schedule: str = "adaptive", learning_rate: float = 5e-4,
                 kl_threshold: float = 0.008, factor: float = 1.5, min_lr: float = 1e-6,
                 max_lr: float = 1e-2, warmup_steps: int = 0, verbose: int = 0) -> None:
        super().__init__(verbose)
        if schedule not in ("adaptive", "warmup", "constant"):
            raise ValueError(f"unknown learning-rate schedule {schedule!r}")
        self.schedule, self.base_lr = schedule, float(learning_rate)
        self.kl_threshold, self.factor = float(kl_threshold), float(factor)
        self.min_lr, self.max_lr = float(min_lr), float(max_lr)
        self.warmup_steps = int(warmup_steps) if schedule == "warmup" else 0
        self.warmup_scale = 1.0
        self._restored: dict[str, Any] | None = None

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint needs to continue the schedule exactly: the warm-up factor and
        the KL of the last update (SB3's logger forgets it when a new process starts)."""
        return {"warmup_scale": self.warmup_scale, "last_kl": self._kl()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._restored = dict(state)
        self.warmup_scale = float(state.get("warmup_scale", 1.0))

    def set_lr(self, lr: float) -> None:
        """The rate PPO uses at its next update (``train()`` reads ``lr_schedule``)."""
        self.model.learning_rate = float(lr)
        self.model.lr_schedule = ConstantSchedule(float(lr))

    def in_warmup(self, num_timesteps: int) -> bool:
        return self.warmup_steps > 0 and num_timesteps < self.warmup_steps

    def ramp(self, num_timesteps: int) -> float:
        """The warm-up ramp for the update after a rollout that ended at ``num_timesteps``."""
        batch = self.model.n_steps * self.model.n_envs
        return self.base_lr * min(1.0, max(num_timesteps, batch) / self.warmup_steps)

    def _kl(self) -> float | None:
        model = getattr(self, "model", None)  # None: not in learn() yet
        kl = None if model is None else model.logger.name_to_value.get("train/approx_kl")
        if kl is None and self._restored is not None:  # resumed, before its first update
            kl = self._restored.get("last_kl")
        return float(kl) if kl is not None and np.isfinite(kl) else None  # None: no update yet

    def _on_training_start(self) -> None:
        if self.schedule == "constant":
            return
        t = self.model.num_timesteps
        if t == 0:  # a fresh run (a resumed one keeps its saved, adapted rate)
            self.warmup_scale = 1.0
            self.set_lr(self.ramp(0) if self.in_warmup(0) else self.base_lr)
        elif self.in_warmup(t) and self._restored is None:  # resumed without a saved state
            self.warmup_scale = min(1.0, float(self.model.learning_rate) / self.ramp(t))

    def _on_rollout_end(self) -> None:
        # runs after every rollout (num_timesteps counts it), before the update that follows
        if self.schedule == "constant":
            return
        t, kl = self.model.num_timesteps, self._kl()
        if self.in_warmup(t):
            if kl is not None:
                self.warmup_scale = adaptive_kl_lr(self.warmup_scale, kl, self.kl_threshold,
                                                   self.factor, min_lr=0.0, max_lr=1.0)
            self.set_lr(max(self.min_lr, self.ramp(t) * self.warmup_scale))
        elif kl is not None:
            self.set_lr(adaptive_kl_lr(float(self.model.learning_rate), kl, self.kl_threshold,
                                       self.factor, self.min_lr, self.max_lr))
        self._restored = None  # the saved KL is used once, for the first update after a resume

    def _on_step(self) -> bool:
        return True
