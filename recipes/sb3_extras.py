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
  the model: ``--resume`` continues it).
* :class:`CurveCallback`: one CSV row per PPO iteration (env steps, success rate and return of the
  last 100 episodes, ...), the file ``plot.py`` reads.
* :class:`EarlyStopHorizon`: stop when neither the success rate nor the return of the last 100
  episodes improved for ``horizon`` iterations (the table's "Early Stop Horizon (Epochs) 500").
* :class:`SaveCallback`: every ``every`` iterations, ``model.zip`` + ``vecnormalize.pkl`` in the
  run folder (atomically) and a copy under ``checkpoints/``.
* :class:`FrameZeroEval`: every ``every`` iterations (and before the first), the paper's
  evaluation (frame 0, no randomisation, deterministic policy) of the current policy, a row in
  ``eval_curve.csv``, and the best policy so far (success rate, then frames survived, then object
  error) in ``best/``. Its first evaluation is the initial policy; ``train.py`` zero-initialises
  the residual policy's mean, so that one is the base itself and the best policy is never worse
  than the base on this protocol.

This module is imported by ``train.py`` and, as ``recipes.sb3_extras``, by rl-zoo3 (``ppo.yml``).
"""

from __future__ import annotations

import contextlib
import csv
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.utils import ConstantSchedule
from stable_baselines3.common.vec_env import VecNormalize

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
        kl = self.logger.name_to_value.get("train/approx_kl")
        return float(kl) if kl is not None and np.isfinite(kl) else None  # None: no update yet

    def _on_training_start(self) -> None:
        if self.schedule == "constant":
            return
        t = self.model.num_timesteps
        if t == 0:  # a fresh run (a resumed one keeps its saved, adapted rate)
            self.warmup_scale = 1.0
            self.set_lr(self.ramp(0) if self.in_warmup(0) else self.base_lr)
        elif self.in_warmup(t):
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

    def _on_step(self) -> bool:
        return True


# --------------------------------------------------------------------------- curves
CURVE_FIELDS = ("env_steps", "iteration", "time_s", "steps_per_s", "episodes", "success_rate",
                "ep_return", "ep_length", "iter_episodes", "iter_success_rate", "iter_return",
                "learning_rate", "approx_kl", "curriculum_factor", "rollout_s", "update_s")


class CurveCallback(BaseCallback):
    """Appends one row per PPO iteration to ``path`` (CSV, header :data:`CURVE_FIELDS`).

    ``success_rate`` / ``ep_return`` / ``ep_length``: the last 100 finished episodes (SB3's
    ``rollout/success_rate`` and ``rollout/ep_rew_mean``); ``iter_*``: the episodes that finished
    during this iteration's rollout; ``curriculum_factor``: the env's termination thresholds
    relative to the evaluation ones (training episodes get shorter as it falls to 1);
    ``steps_per_s``: env steps per wall-clock second over the iteration, PPO update included
    (``rollout_s``: collecting the rollout; ``update_s``: the PPO update before it, callbacks
    included). Resumed runs append to the same file."""

    def __init__(self, path: str | os.PathLike, print_every: int = 0, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.path = Path(path)
        self.print_every = int(print_every)
        self._iter_success: list[float] = []
        self._iter_return: list[float] = []
        self._t0 = self._t_last = 0.0
        self._steps_last = 0
        self._episodes = 0
        self._iteration = 0
        self._time_offset = 0.0
        self._t_rollout = 0.0
        self._update_s: float | str = ""

    def _on_training_start(self) -> None:
        self._t0 = self._t_last = time.time()
        self._steps_last = self.model.num_timesteps
        if self.path.is_file():  # resumed: continue the iteration count, episodes and clock
            with open(self.path, newline="") as fh:
                rows = list(csv.DictReader(fh))
            if rows:
                self._iteration = int(rows[-1]["iteration"])
                self._episodes = int(rows[-1]["episodes"])
                self._time_offset = float(rows[-1]["time_s"])

    def _on_rollout_start(self) -> None:
        now = time.time()
        if self._iteration or self._t_rollout:  # time since the previous rollout ended
            self._update_s = round(now - self._t_last, 3)
        self._t_rollout = now

    def _curriculum_factor(self) -> float | str:
        """The termination-threshold factor of the env (1 = evaluation thresholds)."""
        try:
            return round(float(self.training_env.get_attr("core")[0].curriculum_factor()), 4)
        except (AttributeError, IndexError, TypeError):
            return ""

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
            if done and "episode" in info:
                self._iter_return.append(float(info["episode"]["r"]))
                if "is_success" in info:
                    self._iter_success.append(float(info["is_success"]))
        return True

    def _on_rollout_end(self) -> None:
        now = time.time()
        self._iteration += 1
        self._episodes += len(self._iter_return)
        ep_info = list(self.model.ep_info_buffer)
        success = list(self.model.ep_success_buffer)
        kl = self.logger.name_to_value.get("train/approx_kl")
        row = {
            "env_steps": self.model.num_timesteps,
            "iteration": self._iteration,
            "time_s": round(self._time_offset + now - self._t0, 3),
            "steps_per_s": round((self.model.num_timesteps - self._steps_last)
                                 / max(now - self._t_last, 1e-9), 1),
            "episodes": self._episodes,
            "success_rate": _mean(success),
            "ep_return": _mean([e["r"] for e in ep_info]),
            "ep_length": _mean([e["l"] for e in ep_info]),
            "iter_episodes": len(self._iter_return),
            "iter_success_rate": _mean(self._iter_success),
            "iter_return": _mean(self._iter_return),
            "learning_rate": float(self.model.learning_rate),
            "approx_kl": "" if kl is None else float(kl),
            "curriculum_factor": self._curriculum_factor(),
            "rollout_s": round(now - self._t_rollout, 3),
            "update_s": self._update_s,
        }
        new = not self.path.is_file()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=CURVE_FIELDS)
            if new:
                writer.writeheader()
            writer.writerow(row)
        if self.print_every and self._iteration % self.print_every == 0:
            print(f"[iter {row['iteration']}] steps {row['env_steps']}  "
                  f"success(100 ep) {_fmt(row['success_rate'])}  return {_fmt(row['ep_return'])}"
                  f"  len {_fmt(row['ep_length'])}  {row['steps_per_s']} steps/s  "
                  f"lr {row['learning_rate']:.2e}", flush=True)
        self._iter_success, self._iter_return = [], []
        self._t_last, self._steps_last = now, self.model.num_timesteps


def _mean(values: list[float]) -> float | str:
    return round(float(np.mean(values)), 5) if values else ""


def _fmt(value: float | str) -> str:
    return "-" if value == "" else f"{value:.3g}"


class EarlyStopHorizon(BaseCallback):
    """Stop training when neither the success rate nor the mean return of the last 100 episodes
    improved for ``horizon`` PPO iterations (``horizon <= 0``: never)."""

    def __init__(self, horizon: int = 500, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.horizon = int(horizon)
        self.best = (-np.inf, -np.inf)
        self.stale = 0
        self.stopped = False

    def _on_rollout_end(self) -> None:
        if self.horizon <= 0 or not self.model.ep_info_buffer:
            return
        sr = float(np.mean(self.model.ep_success_buffer)) if self.model.ep_success_buffer else 0.0
        ret = float(np.mean([e["r"] for e in self.model.ep_info_buffer]))
        if sr > self.best[0] or ret > self.best[1]:
            self.best = (max(sr, self.best[0]), max(ret, self.best[1]))
            self.stale = 0
        else:
            self.stale += 1
        if self.stale >= self.horizon:
            self.stopped = True
            if self.verbose:
                print(f"early stop: no improvement for {self.horizon} iterations")

    def _on_step(self) -> bool:
        return not self.stopped


# --------------------------------------------------------------------------- checkpoints
def save_run(model: PPO, run_dir: str | os.PathLike, stem: str = "model") -> Path:
    """``run_dir/<stem>.zip`` + ``run_dir/vecnormalize.pkl`` (each written to a temporary name and
    renamed, so an interrupted save never leaves a half-written checkpoint)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    target = run_dir / f"{stem}.zip"
    tmp = run_dir / f".{stem}.tmp.zip"
    model.save(tmp)
    os.replace(tmp, target)
    env = model.get_env()
    if isinstance(env, VecNormalize):
        tmp_stats = run_dir / ".vecnormalize.tmp.pkl"
        env.save(str(tmp_stats))
        os.replace(tmp_stats, run_dir / "vecnormalize.pkl")
    return target


class SaveCallback(BaseCallback):
    """Every ``every`` PPO iterations: :func:`save_run` into ``run_dir`` and a copy of both files
    to ``run_dir/checkpoints/step_<env steps>{.zip,_vecnormalize.pkl}`` (the last ``keep``)."""

    def __init__(self, run_dir: str | os.PathLike, every: int = 50, keep: int = 3,
                 verbose: int = 0) -> None:
        super().__init__(verbose)
        self.run_dir, self.every, self.keep = Path(run_dir), int(every), int(keep)
        self._iteration = 0

    def _on_rollout_end(self) -> None:
        # called before the update that follows this rollout; the saved weights are those the
        # rollout was collected with, and num_timesteps counts that rollout
        self._iteration += 1
        if self.every <= 0 or self._iteration % self.every:
            return
        path = save_run(self.model, self.run_dir)
        ckpt = self.run_dir / "checkpoints"
        ckpt.mkdir(exist_ok=True)
        step = self.model.num_timesteps
        shutil.copyfile(path, ckpt / f"step_{step}.zip")
        stats = self.run_dir / "vecnormalize.pkl"
        if stats.is_file():
            shutil.copyfile(stats, ckpt / f"step_{step}_vecnormalize.pkl")
        old = sorted(ckpt.glob("step_*.zip"), key=lambda p: int(p.stem.split("_")[1]))
        for stale in old[:-self.keep] if self.keep > 0 else []:
            stale.unlink(missing_ok=True)
            (ckpt / f"{stale.stem}_vecnormalize.pkl").unlink(missing_ok=True)

    def _on_step(self) -> bool:
        return True


# --------------------------------------------------------------------------- frame-0 evaluation
EVAL_FIELDS = ("env_steps", "episodes", "successes", "success_rate", "mean_frames",
               "reference_frames", "e_r_rad", "e_t_m", "best")


class FrameZeroEval(BaseCallback):
    """Periodic frame-0 evaluation and best-policy selection (see the module docstring).

    ``env_kwargs``: what ``gym.make(env_id, ...)`` needs so the env matches training (action
    mode, base, residual scale, reference); randomisation is off. Writes ``run_dir/eval_curve.csv``
    and ``run_dir/best/{model.zip, vecnormalize.pkl, config.json, best.json}``."""

    def __init__(self, env_id: str, run_dir: str | os.PathLike, env_kwargs: dict | None = None,
                 every: int = 10, episodes: int = 1, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.env_id, self.run_dir = env_id, Path(run_dir)
        self.env_kwargs = dict(env_kwargs or {})
        self.every, self.episodes = int(every), int(episodes)
        self._iteration = 0
        self.best_key: tuple[float, ...] | None = None

    def _on_training_start(self) -> None:
        best = self.run_dir / "best" / "best.json"
        if best.is_file():  # resumed
            import json

            self.best_key = tuple(json.loads(best.read_text())["key"])
        if self.model.num_timesteps == 0:
            self.evaluate()

    def _on_rollout_end(self) -> None:
        self._iteration += 1
        if self.every > 0 and self._iteration % self.every == 0:
            self.evaluate()

    def _on_training_end(self) -> None:
        if self.every > 0 and self._iteration % self.every:
            self.evaluate()

    def _on_step(self) -> bool:
        return True

    def evaluate(self):
        from v2p_envs.envs.evaluate import evaluate_env

        vec = self.model.get_env()
        normalize = vec.normalize_obs if isinstance(vec, VecNormalize) else (lambda o: o)

        def policy(obs: np.ndarray) -> np.ndarray:
            action, _ = self.model.predict(normalize(obs), deterministic=True)
            return action

        row = evaluate_env(self.env_id, episodes=self.episodes, policy=policy, randomize=False,
                           **self.env_kwargs)
        e_t = row.e_t_m if row.e_t_m is not None else 0.0
        key = (row.success_rate, row.mean_frames, -e_t)
        improved = self.best_key is None or key > tuple(self.best_key)
        if improved:
            self.best_key = key
            self._save_best(row, key)
        record = {"env_steps": self.model.num_timesteps, "episodes": row.episodes,
                  "successes": row.successes, "success_rate": row.success_rate,
                  "mean_frames": row.mean_frames, "reference_frames": row.reference_frames,
                  "e_r_rad": "" if row.e_r_rad is None else row.e_r_rad,
                  "e_t_m": "" if row.e_t_m is None else row.e_t_m, "best": int(improved)}
        path = self.run_dir / "eval_curve.csv"
        new = not path.is_file()
        with open(path, "a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=EVAL_FIELDS)
            if new:
                writer.writeheader()
            writer.writerow(record)
        if self.verbose:
            err = "" if row.e_t_m is None else f"  E_T {row.e_t_m:.4f} m"
            print(f"[frame-0 eval @ {record['env_steps']}] {row.successes}/{row.episodes} "
                  f"frames {row.mean_frames:.0f}/{row.reference_frames:.0f}{err}"
                  + ("  (new best)" if improved else ""), flush=True)
        return row

    def _save_best(self, row, key) -> None:
        import json

        best = self.run_dir / "best"
        save_run(self.model, best)
        config = self.run_dir / "config.json"
        if config.is_file():
            shutil.copyfile(config, best / "config.json")
        tmp = best / ".best.json.tmp"
        tmp.write_text(json.dumps({"env_steps": self.model.num_timesteps, "key": list(key),
                                   "row": row.as_dict()}, indent=1) + "\n")
        os.replace(tmp, best / "best.json")
