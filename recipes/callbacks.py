"""``train.py``'s callbacks around one shared :class:`Progress`, and their checkpointed state.

A PPO iteration is a rollout then an update. :class:`Progress` counts the iterations whose
rollout has ended (``iteration``) and the env steps at that moment (``env_steps``): in SB3's
order an update has been applied to those weights by the next ``on_rollout_start`` and by the
end of ``learn()``, which is where checkpoints, frame-0 evaluations and the final save happen,
so a checkpoint at ``env_steps = iteration x n_steps x n_envs`` holds the weights after
``iteration`` updates. A stop in the middle of a rollout (a signal, the early stop) drops that
partial rollout: its data never reached the weights, and the final save rolls the model's step
counter back to ``Progress.env_steps``.

* :class:`CurveCallback`: one row of ``curve.csv`` per iteration (plot.py reads it).
* :class:`EarlyStopHorizon`: stop when neither the success rate nor the return of the last 100
  episodes improved for ``horizon`` iterations (the table's "Early Stop Horizon (Epochs) 500").
* :class:`FrameZeroEval`: every ``every`` iterations (and before the first) the paper's
  evaluation (frame 0, no randomisation, deterministic policy), a row in ``eval_curve.csv``
  and the best policy so far (success rate, then frames survived, then object error) in
  ``best/``. ``train.py`` zero-initialises the residual policy's mean, so the first evaluation
  is the base itself and the best policy is never worse than the base on this protocol.
* :class:`CheckpointCallback`: a checkpoint (:mod:`checkpoint`) at step 0 (so that a run killed
  at any later moment can be resumed) and every ``every`` iterations.
* :class:`StopOnRequest`: ends ``learn()`` at the next env step once a signal asked for it.
"""

from __future__ import annotations

import os
import pickle
import random
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from checkpoint import (
    BEST,
    BESTS,
    CHECKPOINTS,
    append_csv_row,
    point,
    prune_bests,
    publish,
    write_unit,
)
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize

from v2p_envs.io import write_json


@dataclass
class Progress:
    """Counters shared by the callbacks and saved in every checkpoint."""

    iteration: int = 0  # PPO iterations whose rollout has ended
    env_steps: int = 0  # num_timesteps at the end of that rollout
    episodes: int = 0  # training episodes finished
    time_s: float = 0.0  # wall-clock seconds of training before this session
    stop_reason: str | None = None  # a signal's name once one asked to stop


class _Base(BaseCallback):
    def __init__(self, progress: Progress, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.progress = progress

    def _on_step(self) -> bool:
        return True


# --------------------------------------------------------------------------- curves
CURVE_FIELDS = ("env_steps", "iteration", "time_s", "steps_per_s", "episodes", "success_rate",
                "ep_return", "ep_length", "iter_episodes", "iter_success_rate", "iter_return",
                "learning_rate", "approx_kl", "curriculum_factor", "rollout_s", "update_s")


class CurveCallback(_Base):
    """Appends one row per PPO iteration to ``path`` (CSV, header :data:`CURVE_FIELDS`), and
    advances the shared :class:`Progress` (put it first in the callback list).

    ``success_rate`` / ``ep_return`` / ``ep_length``: the last 100 finished episodes (SB3's
    ``rollout/success_rate`` and ``rollout/ep_rew_mean``); ``iter_*``: the episodes that finished
    during this iteration's rollout; ``curriculum_factor``: the env's termination thresholds
    relative to the evaluation ones; ``steps_per_s``: env steps per wall-clock second over the
    iteration, PPO update included (``rollout_s``: collecting the rollout; ``update_s``: the PPO
    update before it, callbacks included). A resumed run appends to the file ``--resume``
    truncated to its checkpoint."""

    def __init__(self, path: str | os.PathLike, progress: Progress, print_every: int = 0,
                 verbose: int = 0) -> None:
        super().__init__(progress, verbose)
        self.path = Path(path)
        self.print_every = int(print_every)
        self._iter_success: list[float] = []
        self._iter_return: list[float] = []
        self._t0 = self._t_last = self._t_rollout = 0.0
        self._steps_last = 0
        self._update_s: float | str = ""

    def _on_training_start(self) -> None:
        self._t0 = self._t_last = time.time()
        self._steps_last = self.model.num_timesteps

    def _on_rollout_start(self) -> None:
        now = time.time()
        if self._t_rollout:  # time since the previous rollout ended
            self._update_s = round(now - self._t_last, 3)
        self._t_rollout = now

    def _curriculum_factor(self) -> float | str:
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
        now, p = time.time(), self.progress
        p.iteration += 1
        p.env_steps = int(self.model.num_timesteps)
        p.episodes += len(self._iter_return)
        ep_info = list(self.model.ep_info_buffer)
        kl = self.logger.name_to_value.get("train/approx_kl")
        row = {
            "env_steps": p.env_steps, "iteration": p.iteration,
            "time_s": round(p.time_s + now - self._t0, 3),
            "steps_per_s": round((p.env_steps - self._steps_last) / max(now - self._t_last, 1e-9),
                                 1),
            "episodes": p.episodes, "success_rate": _mean(list(self.model.ep_success_buffer)),
            "ep_return": _mean([e["r"] for e in ep_info]),
            "ep_length": _mean([e["l"] for e in ep_info]),
            "iter_episodes": len(self._iter_return),
            "iter_success_rate": _mean(self._iter_success),
            "iter_return": _mean(self._iter_return),
            "learning_rate": float(self.model.learning_rate),
            "approx_kl": "" if kl is None else float(kl),
            "curriculum_factor": self._curriculum_factor(),
            "rollout_s": round(now - self._t_rollout, 3), "update_s": self._update_s,
        }
        append_csv_row(self.path, CURVE_FIELDS, row)
        if self.print_every and p.iteration % self.print_every == 0:
            print(f"[iter {p.iteration}] steps {p.env_steps}  success(100 ep) "
                  f"{_fmt(row['success_rate'])}  return {_fmt(row['ep_return'])}  len "
                  f"{_fmt(row['ep_length'])}  {row['steps_per_s']} steps/s  "
                  f"lr {row['learning_rate']:.2e}", flush=True)
        self._iter_success, self._iter_return = [], []
        self._t_last, self._steps_last = now, p.env_steps

    def elapsed(self) -> float:
        """Training wall-clock seconds, this session included (for the checkpoint)."""
        return round(self.progress.time_s + time.time() - self._t0, 3) if self._t0 else \
            self.progress.time_s


def _mean(values: list[float]) -> float | str:
    return round(float(np.mean(values)), 5) if values else ""


def _fmt(value: float | str) -> str:
    return "-" if value == "" else f"{value:.3g}"


# --------------------------------------------------------------------------- stops
class StopOnRequest(_Base):
    """``learn()`` ends at the next env step once ``progress.stop_reason`` is set."""

    def _on_step(self) -> bool:
        if self.progress.stop_reason is not None:
            print(f"\n{self.progress.stop_reason}: stopping; saving a checkpoint ...", flush=True)
            return False
        return True


class FreezeActor(_Base):
    """The policy (actor and its std) frozen for the first ``iterations`` PPO iterations: a
    warm-started policy's updates wait until the value function has learnt its returns (with
    a random critic the first updates follow noise and undo the warm start). Counted on
    ``progress.iteration``, so a resumed run keeps the same schedule."""

    def __init__(self, progress: Progress, iterations: int, verbose: int = 0) -> None:
        super().__init__(progress, verbose)
        self.iterations = int(iterations)

    def _actor_params(self):
        policy = self.model.policy
        return [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters(),
                policy.log_std]

    def _set(self, trainable: bool) -> None:
        for param in self._actor_params():
            param.requires_grad_(trainable)

    def _on_training_start(self) -> None:
        self._set(self.progress.iteration >= self.iterations)

    def _on_rollout_end(self) -> None:  # before the update of this iteration
        if self.progress.iteration >= self.iterations:
            self._set(True)


class EarlyStopHorizon(_Base):
    """Stop training when neither the success rate nor the mean return of the last 100 episodes
    improved for ``horizon`` PPO iterations (``horizon <= 0``: never)."""

    def __init__(self, progress: Progress, horizon: int = 500, verbose: int = 0) -> None:
        super().__init__(progress, verbose)
        self.horizon = int(horizon)
        self.best = [-np.inf, -np.inf]
        self.stale = 0
        self.stopped = False

    def state_dict(self) -> dict[str, Any]:
        return {"best": [float(b) if np.isfinite(b) else None for b in self.best],
                "stale": self.stale}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.best = [-np.inf if b is None else float(b) for b in state["best"]]
        self.stale = int(state["stale"])

    def _on_rollout_end(self) -> None:
        if self.horizon <= 0 or not self.model.ep_info_buffer:
            return
        sr = float(np.mean(self.model.ep_success_buffer)) if self.model.ep_success_buffer else 0.0
        ret = float(np.mean([e["r"] for e in self.model.ep_info_buffer]))
        if sr > self.best[0] or ret > self.best[1]:
            self.best = [max(sr, self.best[0]), max(ret, self.best[1])]
            self.stale = 0
        else:
            self.stale += 1
        if self.stale >= self.horizon:
            self.stopped = True
            if self.verbose:
                print(f"early stop: no improvement for {self.horizon} iterations")

    def _on_step(self) -> bool:
        return not self.stopped


# --------------------------------------------------------------------------- units
def fill_unit(model, config: dict[str, Any] | None, extra: dict[str, Any] | None = None
              ) -> Callable[[Path], None]:
    """What a checkpoint or best unit holds: model.zip, vecnormalize.pkl, config.json, rng.pkl
    and the JSON files of ``extra``."""

    def fill(folder: Path) -> None:
        model.save(folder / "model.zip")
        env = model.get_env()
        if isinstance(env, VecNormalize):
            env.save(str(folder / "vecnormalize.pkl"))
        if config is not None:
            write_json(folder / "config.json", config)
        with open(folder / "rng.pkl", "wb") as fh:
            pickle.dump({"torch": th.get_rng_state(), "numpy": np.random.get_state(),
                         "python": random.getstate()}, fh)
        for name, data in (extra or {}).items():
            write_json(folder / name, data)

    return fill


def restore_rng(folder: Path) -> None:
    path = folder / "rng.pkl"
    if path.is_file():
        with open(path, "rb") as fh:
            state = pickle.load(fh)
        th.set_rng_state(state["torch"])
        np.random.set_state(state["numpy"])
        random.setstate(state["python"])


# --------------------------------------------------------------------------- frame-0 evaluation
ROBUST_SELECTION_SEED = 10_000  # the best/ selection's robust episodes: seeds 10000..
EVAL_FIELDS = ("env_steps", "episodes", "successes", "success_rate", "mean_frames",
               "reference_frames", "e_r_rad", "e_t_m", "best")


class FrameZeroEval(_Base):
    """Periodic frame-0 evaluation and best-policy selection (see the module docstring).

    ``env_kwargs``: what ``gym.make(env_id, ...)`` needs so the env matches training (action
    mode, base, residual scale, reference); randomisation is off. Writes ``run_dir/eval_curve.csv``
    and the best unit ``run_dir/best/{model.zip, vecnormalize.pkl, config.json, best.json}``."""

    def __init__(self, env_id: str, run_dir: str | os.PathLike, progress: Progress,
                 env_kwargs: dict | None = None, every: int = 10, episodes: int = 1,
                 config: dict[str, Any] | None = None, verbose: int = 0,
                 robust_episodes: int = 0) -> None:
        super().__init__(progress, verbose)
        self.env_id, self.run_dir = env_id, Path(run_dir)
        self.env_kwargs = dict(env_kwargs or {})
        self.every, self.episodes = int(every), int(episodes)
        self.robust_episodes = int(robust_episodes)
        self.fields = EVAL_FIELDS + (("robust_success_rate",) if self.robust_episodes else ())
        self.config = config
        self.best_key: tuple[float, ...] | None = None
        self.best_dir: str | None = None
        self.last_eval_steps: int | None = None

    def state_dict(self) -> dict[str, Any]:
        return {"best_key": None if self.best_key is None else list(self.best_key),
                "best_dir": self.best_dir, "last_eval_steps": self.last_eval_steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.best_key = None if state.get("best_key") is None else tuple(state["best_key"])
        self.best_dir = state.get("best_dir")
        self.last_eval_steps = state.get("last_eval_steps")

    def _due(self) -> bool:
        return self.progress.stop_reason is None and \
            self.last_eval_steps != self.progress.env_steps

    def _on_training_start(self) -> None:
        if self.model.num_timesteps == 0 and self._due():
            self.evaluate()

    def _on_rollout_start(self) -> None:  # after the update of the last iteration
        if self.every > 0 and self.progress.iteration % self.every == 0 and self._due():
            self.evaluate()

    def _on_training_end(self) -> None:
        if self.every > 0 and self._due():
            self.evaluate()

    def evaluate(self):
        from v2p_envs.envs.evaluate import evaluate_env

        vec = self.model.get_env()
        normalize = vec.normalize_obs if isinstance(vec, VecNormalize) else (lambda o: o)

        def policy(obs: np.ndarray) -> np.ndarray:
            action, _ = self.model.predict(normalize(obs), deterministic=True)
            return action

        steps = self.progress.env_steps
        row = evaluate_env(self.env_id, episodes=self.episodes, policy=policy, randomize=False,
                           **self.env_kwargs)
        # ties broken by the object error (residual) or the fingertip error (imitator)
        e_t = row.e_t_m if row.e_t_m is not None else (row.tracking or {}).get("tips_m", 0.0)
        key: tuple[float, ...] = (row.success_rate, row.mean_frames, -e_t)
        robust = None
        if self.robust_episodes:
            # among policies that pass the nominal episode, prefer the one that also passes
            # perturbed ones (selection seeds ROBUST_SELECTION_SEED.., never evaluate.py's 0..)
            if row.success_rate > 0:
                robust = evaluate_env(self.env_id, episodes=self.robust_episodes, policy=policy,
                                      protocol="robust", seed=ROBUST_SELECTION_SEED,
                                      **self.env_kwargs).success_rate
            key = (row.success_rate, 0.0 if robust is None else robust, row.mean_frames, -e_t)
        improved = self.best_key is None or key > tuple(self.best_key)
        if improved:
            self._save_best(row, key, steps)
        record = {"env_steps": steps, "episodes": row.episodes,
                  "successes": row.successes, "success_rate": row.success_rate,
                  "mean_frames": row.mean_frames, "reference_frames": row.reference_frames,
                  "e_r_rad": "" if row.e_r_rad is None else row.e_r_rad,
                  "e_t_m": "" if row.e_t_m is None else row.e_t_m, "best": int(improved)}
        if self.robust_episodes:
            record["robust_success_rate"] = "" if robust is None else robust
        append_csv_row(self.run_dir / "eval_curve.csv", self.fields, record)
        self.last_eval_steps = steps
        if self.verbose:
            err = "" if row.e_t_m is None else f"  E_T {row.e_t_m:.4f} m"
            rob = "" if robust is None else f"  robust {robust:.0%}"
            print(f"[frame-0 eval @ {steps}] {row.successes}/{row.episodes} "
                  f"frames {row.mean_frames:.0f}/{row.reference_frames:.0f}{err}{rob}"
                  + ("  (new best)" if improved else ""), flush=True)
        return row

    def _save_best(self, row, key, steps: int) -> None:
        best = {"env_steps": steps, "key": list(key), "row": row.as_dict()}
        name = f"step_{steps}"
        write_unit(self.run_dir / BESTS, name,
                   fill_unit(self.model, self.config, {"best.json": best}),
                   {"env_steps": steps, "iteration": self.progress.iteration,
                    "kind": "best", "key": list(key)})
        point(self.run_dir / BEST, f"{BESTS}/{name}")
        self.best_key, self.best_dir = key, f"{BESTS}/{name}"
        prune_bests(self.run_dir)


# --------------------------------------------------------------------------- checkpoints
class CheckpointCallback(_Base):
    """A checkpoint every ``every`` iterations (``every <= 0``: only the final one), at the
    start of the next rollout, once the iteration's update is applied. ``state()`` gives the
    counters a checkpoint records (``train.py`` wires it to every stateful callback)."""

    def __init__(self, run_dir: str | os.PathLike, progress: Progress,
                 state: Callable[[], dict[str, Any]], config: dict[str, Any], every: int = 25,
                 keep: int = 3, verbose: int = 0) -> None:
        super().__init__(progress, verbose)
        self.run_dir, self.every, self.keep = Path(run_dir), int(every), int(keep)
        self.state, self.config = state, config
        self.last_saved: int | None = None

    def _on_training_start(self) -> None:
        self.last_saved = self.progress.iteration
        if self.model.num_timesteps == 0:  # a new run, after its first evaluation
            self.save()

    def _on_rollout_start(self) -> None:
        p = self.progress
        if (self.every > 0 and p.iteration and p.iteration % self.every == 0
                and p.iteration != self.last_saved and p.stop_reason is None):
            self.save()

    def save(self) -> Path:
        """The checkpoint of the current weights at ``progress.env_steps``."""
        p = self.progress
        self.model.num_timesteps = p.env_steps  # drops a partial rollout (module docstring)
        meta = {"env_steps": p.env_steps, "iteration": p.iteration, "state": self.state(),
                "written": time.strftime("%Y-%m-%dT%H:%M:%S")}
        path = write_unit(self.run_dir / CHECKPOINTS, f"step_{p.env_steps}",
                          fill_unit(self.model, self.config), meta)
        publish(self.run_dir, path, self.keep)
        self.last_saved = p.iteration
        return path


def progress_state(progress: Progress) -> dict[str, Any]:
    state = asdict(progress)
    state.pop("stop_reason")
    return state
