#!/usr/bin/env python
"""Train one registered env with SB3 PPO and the paper's hyperparameters (recipes/README.md).

    python recipes/train.py --env V2P/PlaceOrange-XHand-v0 --timesteps 300000 --out out/runs/orange
    python recipes/train.py --env V2P/Imitate-XHand-v0 --timesteps 2000000 --out out/runs/imitator
    python recipes/train.py --env V2P/PourMug-XHand-v0 --base out/runs/imitator/model.zip
    python recipes/train.py --out out/runs/orange --timesteps 600000 --resume

Stage from the id: ``V2P/Imitate-<Hand>-v0`` trains the base imitator (absolute actions, KL-adaptive
learning rate); ``V2P/<Task>-<Hand>-v0`` trains the residual policy on ``--base`` (the reference
replay by default, or an imitator ``.zip``), with a warm-up then the KL rule and a small initial
policy std. The batched env (:class:`v2p_envs.envs.sb3.SB3VecEnv`) runs all copies in one process
on MuJoCo's threads, wrapped in ``VecNormalize``.

The run folder holds ``model.zip`` + ``vecnormalize.pkl`` (the latest usable checkpoint: rewritten
every ``--checkpoint-every`` iterations, at the end and on Ctrl-C), ``config.json`` (the resolved
configuration), ``curve.csv`` (success rate and return vs env steps, one row per iteration, read
by ``plot.py``), ``logs/session_<k>/`` (SB3's CSV and TensorBoard logs:
``tensorboard --logdir RUN/logs``), ``checkpoints/``, ``eval_curve.csv`` (the frame-0 evaluation of
the policy every ``--eval-every`` iterations) and ``best/`` (the best policy on that evaluation,
starting from the initial one: the residual stage zero-initialises the policy's mean, so that
one is the base itself and ``best/`` is never worse than the base on that evaluation).
"""

from __future__ import annotations

import argparse
import json
import platform
import signal
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from sb3_extras import (  # noqa: E402
    BoundedPPO,
    CurveCallback,
    EarlyStopHorizon,
    FrameZeroEval,
    LearningRateCallback,
    SaveCallback,
    save_run,
)

# The paper's table (appendix "Reinforcement Learning Training"), both stages.
PAPER = {
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "learning_rate": 5e-4,
    "kl_threshold": 0.008,
    "early_stop_horizon": 500,
    "n_steps": 32,
    "batch_size": 1024,
    "n_epochs": 5,
    "max_grad_norm": 1.0,
    "vf_coef": 4.0,
    "bounds_loss_coef": 1e-4,
    "net_arch": [256, 512, 128, 64],
    "activation": "ELU",
}
# Our choices where the table says nothing (recipes/README.md explains each).
RESIDUAL_LOG_STD_INIT = -2.0
IMITATOR_LOG_STD_INIT = 0.0
WARMUP_FRACTION = 0.05
DEFAULT_N_ENVS = 64


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", help="registered id, e.g. V2P/PlaceOrange-XHand-v0 (not needed with "
                   "--resume)")
    p.add_argument("--base", default=None,
                   help="residual stage: 'reference' (default) or an imitator model .zip")
    p.add_argument("--timesteps", type=int, default=None,
                   help="total env steps (default 1M; with --resume the new total)")
    p.add_argument("--n-envs", type=int, default=None, help=f"env copies (default "
                   f"{DEFAULT_N_ENVS}); a PPO batch is 32 x n-envs steps")
    p.add_argument("--seed", type=int, default=None, help="default 0")
    p.add_argument("--out", default=None, help="run folder (default out/runs/<env name>)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its model.zip and vecnormalize.pkl")
    p.add_argument("--reference", default=None,
                   help="reference variant or .npz (default: the env's, full)")
    p.add_argument("--residual-scale", type=float, default=None,
                   help="a = base + scale * residual (env default 0.1)")
    p.add_argument("--log-std-init", type=float, default=None,
                   help=f"initial log std of the policy (residual {RESIDUAL_LOG_STD_INIT}, "
                   f"imitator {IMITATOR_LOG_STD_INIT})")
    p.add_argument("--warmup-steps", type=int, default=None, help="residual lr warm-up, env "
                   f"steps (default {100 * WARMUP_FRACTION:.0f}%% of --timesteps)")
    p.add_argument("--curriculum-steps", type=int, default=None,
                   help="env steps over which the termination thresholds tighten from 2x to 1x "
                   "(default: half of --timesteps)")
    p.add_argument("--n-steps", type=int, default=None, help="horizon per env (paper: 32)")
    p.add_argument("--checkpoint-every", type=int, default=None,
                   help="save every N PPO iterations (default 25)")
    p.add_argument("--eval-every", type=int, default=None,
                   help="frame-0 evaluation (and best/ policy) every N PPO iterations "
                   "(default 10; 0: off)")
    p.add_argument("--threads", type=int, default=None,
                   help="physics threads of the batched env (mjbatch; default 2)")
    p.add_argument("--torch-threads", type=int, default=1,
                   help="torch intra-op threads (default 1: the MLP is small and the physics "
                   "threads need the cores)")
    p.add_argument("--no-randomization", action="store_true", help="domain randomisation off")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--print-every", type=int, default=10,
                   help="print a summary line every N iterations (0: never)")
    return p.parse_args(argv)


def resolve_config(args: argparse.Namespace) -> dict[str, Any]:
    """The full configuration of a new run from the command line and the paper's values."""
    from v2p_envs.envs.registration import env_table

    table = env_table()
    if args.env not in table:
        raise SystemExit(f"unknown env id {args.env!r}; e.g. V2P/PlaceOrange-XHand-v0 or "
                         "V2P/Imitate-XHand-v0")
    spec = table[args.env]
    residual = spec["stage"] == "residual"
    timesteps = int(args.timesteps or 1_000_000)
    n_envs = int(args.n_envs or DEFAULT_N_ENVS)
    n_steps = int(args.n_steps or PAPER["n_steps"])
    rollout = n_steps * n_envs
    notes = []
    batch = PAPER["batch_size"]
    if rollout < batch:
        notes.append(f"minibatch {batch} capped at the rollout size {rollout} "
                     f"({n_steps} steps x {n_envs} envs): one minibatch per epoch")
        batch = rollout
    elif rollout % batch:
        notes.append(f"rollout {rollout} is not a multiple of the minibatch {batch}: SB3 uses a "
                     "smaller last minibatch")
    env_kwargs: dict[str, Any] = {"task": spec["task"], "hand": spec["hand"],
                                  "stage": spec["stage"], "action_mode": spec["action_mode"]}
    if residual:
        env_kwargs["base"] = args.base or "reference"
        if env_kwargs["base"] != "reference":
            env_kwargs["base"] = str(Path(env_kwargs["base"]).resolve())
        if args.residual_scale is not None:
            env_kwargs["residual_scale"] = args.residual_scale
    elif args.base:
        raise SystemExit("--base is for residual ids (V2P/<Task>-<Hand>-v0)")
    if args.reference:
        env_kwargs["reference"] = args.reference
    if args.threads:
        env_kwargs["n_threads"] = args.threads
    if args.no_randomization:
        env_kwargs["randomization"] = None
    curriculum_steps = (args.curriculum_steps if args.curriculum_steps is not None
                        else timesteps // 2)
    log_std = (args.log_std_init if args.log_std_init is not None else
               RESIDUAL_LOG_STD_INIT if residual else IMITATOR_LOG_STD_INIT)
    warmup = (args.warmup_steps if args.warmup_steps is not None
              else max(rollout, int(WARMUP_FRACTION * timesteps))) if residual else 0
    return {
        "env_id": args.env,
        "stage": spec["stage"],
        "env_kwargs": env_kwargs,
        "curriculum": {"start": 2.0, "steps": int(curriculum_steps)},
        "n_envs": n_envs,
        "seed": int(args.seed if args.seed is not None else 0),
        "total_timesteps": timesteps,
        "ppo": {
            "gamma": PAPER["gamma"], "gae_lambda": PAPER["gae_lambda"],
            "clip_range": PAPER["clip_range"], "learning_rate": PAPER["learning_rate"],
            "n_steps": n_steps, "batch_size": batch, "n_epochs": PAPER["n_epochs"],
            "max_grad_norm": PAPER["max_grad_norm"], "vf_coef": PAPER["vf_coef"],
            "ent_coef": 0.0, "normalize_advantage": True,
            "bounds_loss_coef": PAPER["bounds_loss_coef"],
            "zero_init_action_mean": residual,
            "policy_kwargs": {"net_arch": {"pi": PAPER["net_arch"], "vf": PAPER["net_arch"]},
                              "activation_fn": PAPER["activation"], "log_std_init": log_std},
        },
        "lr_schedule": {"schedule": "warmup" if residual else "adaptive",
                        "learning_rate": PAPER["learning_rate"],
                        "kl_threshold": PAPER["kl_threshold"], "factor": 1.5,
                        "min_lr": 1e-6, "max_lr": 1e-2, "warmup_steps": warmup},
        "vecnormalize": {"norm_obs": True, "norm_reward": True, "clip_obs": 10.0,
                         "gamma": PAPER["gamma"]},
        "early_stop_horizon": PAPER["early_stop_horizon"],
        "checkpoint_every": int(args.checkpoint_every or 25),
        "eval_every": int(args.eval_every if args.eval_every is not None else 10),
        "notes": notes,
    }


def make_env(config: dict[str, Any]):
    from stable_baselines3.common.vec_env import VecNormalize

    import v2p_envs  # noqa: F401
    from v2p_envs.envs.sb3 import SB3VecEnv
    from v2p_envs.envs.termination import Curriculum

    kwargs = dict(config["env_kwargs"])
    kwargs["curriculum"] = Curriculum(**config["curriculum"])
    venv = SB3VecEnv(config["n_envs"], **kwargs)
    return venv, VecNormalize(venv, **config["vecnormalize"])


def build_model(config: dict[str, Any], env):
    import torch.nn as nn

    ppo = dict(config["ppo"])
    policy_kwargs = dict(ppo.pop("policy_kwargs"))
    policy_kwargs["activation_fn"] = getattr(nn, policy_kwargs["activation_fn"])
    zero_init = ppo.pop("zero_init_action_mean", False)
    model = BoundedPPO("MlpPolicy", env, policy_kwargs=policy_kwargs, seed=config["seed"],
                       device="cpu", verbose=0, **ppo)
    if zero_init:  # the residual starts at exactly 0: the initial policy is the base
        nn.init.zeros_(model.policy.action_net.weight)
        nn.init.zeros_(model.policy.action_net.bias)
    return model


def _versions() -> dict[str, str]:
    import gymnasium
    import mujoco
    import stable_baselines3
    import torch

    import v2p_envs

    return {"python": platform.python_version(), "v2p_envs": v2p_envs.__version__,
            "stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
            "gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__}


def _write_json(path: Path, data: dict[str, Any]) -> None:
    import os

    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)


def _logger_formats() -> list[str]:
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        print("tensorboard is not installed (pip install -e '.[train]'): SB3 CSV logs only")
        return ["csv"]
    return ["csv", "tensorboard"]


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import torch
    from stable_baselines3.common.logger import configure

    torch.set_num_threads(max(1, args.torch_threads))
    from stable_baselines3.common.vec_env import VecNormalize

    if args.resume:
        if not args.out:
            raise SystemExit("--resume needs --out RUN_DIR")
        run = Path(args.out)
        if not (run / "model.zip").is_file() or not (run / "config.json").is_file():
            raise SystemExit(f"nothing to resume in {run}: no model.zip/config.json")
        config = json.loads((run / "config.json").read_text())
        if args.env and args.env != config["env_id"]:
            raise SystemExit(f"{run} trains {config['env_id']}, not {args.env}")
        if args.timesteps:
            config["total_timesteps"] = int(args.timesteps)
    else:
        if not args.env:
            raise SystemExit("give --env ID (or --out RUN_DIR --resume)")
        config = resolve_config(args)
        run = Path(args.out or f"out/runs/{config['env_id'].split('/')[-1]}")
        if (run / "model.zip").is_file():
            raise SystemExit(f"{run} already holds a run: pass --resume, or another --out")
    run.mkdir(parents=True, exist_ok=True)
    config["run_dir"] = str(run)
    config["versions"] = _versions()
    config.setdefault("sessions", []).append({"command": sys.argv if argv is None else argv,
                                              "started": time.strftime("%Y-%m-%dT%H:%M:%S")})

    venv, env = make_env(config)
    if args.resume:
        env = VecNormalize.load(str(run / "vecnormalize.pkl"), venv)
        env.training = True
        model = BoundedPPO.load(run / "model.zip", env=env, device="cpu")
        # the env's curriculum counts env steps since it was built: continue where it was
        venv.vector.core.total_steps = int(model.num_timesteps)
        print(f"resuming {config['env_id']} at {model.num_timesteps} env steps "
              f"(lr {model.learning_rate:.2e})")
    else:
        model = build_model(config, env)
    session = len(config["sessions"])
    model.set_logger(configure(str(run / "logs" / f"session_{session}"), _logger_formats()))
    _write_json(run / "config.json", config)
    for note in config["notes"]:
        print(f"note: {note}")

    lr = config["lr_schedule"]
    callbacks = [
        LearningRateCallback(**lr),
        CurveCallback(run / "curve.csv", print_every=args.print_every),
        SaveCallback(run, every=config["checkpoint_every"]),
        EarlyStopHorizon(config["early_stop_horizon"], verbose=1),
    ]
    if config.get("eval_every", 0) > 0:
        eval_kwargs = {k: v for k, v in config["env_kwargs"].items()
                       if k in ("action_mode", "base", "residual_scale", "reference")}
        callbacks.append(FrameZeroEval(config["env_id"], run, eval_kwargs,
                                       every=config["eval_every"],
                                       verbose=int(args.print_every > 0)))
    remaining = config["total_timesteps"] - model.num_timesteps
    print(f"training {config['env_id']} ({config['stage']} stage) for {remaining} env steps on "
          f"{config['n_envs']} envs -> {run}/")
    status, t0, steps0 = "finished", time.time(), model.num_timesteps
    try:
        if remaining > 0:
            model.learn(remaining, callback=callbacks, reset_num_timesteps=False,
                        progress_bar=not args.no_progress)
    except KeyboardInterrupt:
        status = "interrupted"
        print("\ninterrupted: saving a checkpoint ...")
    except BaseException:
        status = "failed"
        raise
    finally:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C waits
        try:
            save_run(model, run)
            elapsed = time.time() - t0
            config["sessions"][-1].update({
                "status": status, "env_steps": int(model.num_timesteps),
                "wall_s": round(elapsed, 1),
                "steps_per_s": round((model.num_timesteps - steps0) / max(elapsed, 1e-9), 1)})
            config["num_timesteps"] = int(model.num_timesteps)
            config["learning_rate_now"] = float(model.learning_rate)
            _write_json(run / "config.json", config)
            env.close()
        finally:
            signal.signal(signal.SIGINT, previous)
    s = config["sessions"][-1]
    print(f"{status}: {s['env_steps']} env steps, {s['steps_per_s']} steps/s; saved "
          f"{run}/model.zip, vecnormalize.pkl, config.json, curve.csv")
    return 130 if status == "interrupted" else 0


if __name__ == "__main__":
    sys.exit(main())
