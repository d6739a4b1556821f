"""``train.py``'s configuration: a new run's from ``recipes/ppo.yml`` and the flags, a resumed
run's from its ``config.json``; every check on the command line, before anything is written."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import hyperparams
from cli_common import UsageError, check_creatable_dir, check_env_id, check_model_zip

# what a resumable config.json holds
RUN_KEYS = ("env_id", "stage", "env_kwargs", "curriculum", "n_envs", "seed", "total_timesteps",
            "ppo", "lr_schedule", "vecnormalize")
# flags that a run's config.json fixes: not accepted with --resume
FIXED_ON_RESUME = ("base", "reference", "residual_scale", "log_std_init", "warmup_steps",
                   "curriculum_steps", "n_steps", "n_envs", "seed", "no_randomization",
                   "lr_schedule", "learning_rate", "kl_threshold", "env_option", "bc_steps",
                   "bc_epochs", "bc_noise", "bc_std", "freeze_actor", "init_from",
                   "eval_robust_episodes")
BC_DEFAULTS = {"epochs": 60, "noise": 0.02,
               "std": {"wrist_pos": 0.005, "wrist_rot": 0.005, "fingers": 0.03}}

def _check_reference(value: str) -> None:
    if value.endswith(".npz"):
        if not Path(value).is_file():
            raise UsageError("--reference", "a reference variant or an existing .npz", value,
                             "no such file")
        return
    try:
        from v2p_envs.references import VARIANTS
    except ImportError:  # the package moved it: the env checks the name
        return
    if value not in VARIANTS:
        raise UsageError("--reference", f"one of {', '.join(VARIANTS)} or a .npz file", value)


def _check_env_option(key: str, value: Any) -> None:
    """``--env-option KEY=VALUE``: a CoreConfig field that takes a plain value."""
    import dataclasses

    from v2p_envs.envs.core import CoreConfig

    plain = {f.name for f in dataclasses.fields(CoreConfig)} - {
        "scene", "reward", "termination", "curriculum", "randomization", "residual"}
    if key not in plain:
        raise UsageError("--env-option", f"KEY=VALUE with KEY one of {', '.join(sorted(plain))}",
                         f"{key}={value!r}")


def resolve_config(args) -> dict[str, Any]:
    """The full configuration of a new run: ``ppo.yml`` (the env id's entry and ``x-train-py``)
    overridden by the command line."""
    spec = check_env_id(args.env)
    residual = spec["stage"] == "residual"
    hp = hyperparams.load(args.env)
    recipe, ppo_yml = hp["recipe"], dict(hp["ppo"])
    timesteps = int(args.timesteps or hp["n_timesteps"])
    n_envs = int(args.n_envs or recipe.get("n_envs", 64))
    n_steps = int(args.n_steps or ppo_yml.pop("n_steps"))
    ppo_yml.pop("n_steps", None)
    rollout = n_steps * n_envs
    if rollout < 2:
        raise UsageError("--n-steps x --n-envs", "at least 2 steps per rollout (SB3 normalises "
                         "advantages over it)", rollout)
    notes = []
    batch = int(recipe.get("batch_size", ppo_yml.get("batch_size", 64)))
    ppo_yml.pop("batch_size", None)
    if rollout < batch:
        notes.append(f"minibatch {batch} capped at the rollout size {rollout} "
                     f"({n_steps} steps x {n_envs} envs): one minibatch per epoch")
        batch = rollout
    elif rollout % batch:
        notes.append(f"rollout {rollout} is not a multiple of the minibatch {batch}: SB3 uses a "
                     "smaller last minibatch")
    env_kwargs: dict[str, Any] = {"task": spec["task"], "hand": spec["hand"],
                                  "stage": spec["stage"], "action_mode": spec["action_mode"]}
    if "natural_motions" in spec:  # the imitator ids' data (the evaluation env gets it too)
        env_kwargs["natural_motions"] = spec["natural_motions"]
    if residual:
        env_kwargs["base"] = args.base or "reference"
        if env_kwargs["base"] != "reference":
            env_kwargs["base"] = os.path.abspath(check_model_zip(Path(args.base), "--base"))
        if args.residual_scale is not None:
            env_kwargs["residual_scale"] = args.residual_scale
    elif args.base:
        raise UsageError("--base", "no --base for an imitator id (only V2P/<Task>-<Hand>-v0)",
                         args.base)
    bc_flags = {"steps": args.bc_steps, "epochs": args.bc_epochs, "noise": args.bc_noise,
                "std": args.bc_std}
    given = [k for k, v in bc_flags.items() if v is not None]
    if residual and given:
        raise UsageError(f"--bc-{given[0]}", "no behaviour-cloning warm start for a residual id "
                         "(only V2P/Imitate-<Hand>-v0)", bc_flags[given[0]])
    init_from = None
    if args.init_from:
        init_from = os.path.abspath(check_model_zip(Path(args.init_from), "--init-from"))
        if not (Path(init_from).resolve().parent / "vecnormalize.pkl").is_file():
            raise UsageError("--init-from", "a model .zip with its vecnormalize.pkl beside it",
                             args.init_from, "no vecnormalize.pkl")
        if args.bc_steps:
            raise UsageError("--bc-steps", "not with --init-from (the model is the start)",
                             args.bc_steps)
    bc = None
    if args.bc_steps:
        bc = {**BC_DEFAULTS, **{k: v for k, v in bc_flags.items() if v is not None}}
        if not isinstance(bc["std"], dict):
            bc["std"] = dict.fromkeys(("wrist_pos", "wrist_rot", "fingers"), float(bc["std"]))
    if args.reference:
        _check_reference(args.reference)
        env_kwargs["reference"] = args.reference
    if args.threads:
        env_kwargs["n_threads"] = args.threads
    if args.no_randomization:
        env_kwargs["randomization"] = None
    for key, value in args.env_option or []:
        _check_env_option(key, value)
        env_kwargs[key] = value
    curriculum_steps = (args.curriculum_steps if args.curriculum_steps is not None
                        else int(recipe.get("curriculum_fraction", 0.5) * timesteps))
    policy_kwargs = dict(hp["policy_kwargs"])
    if args.log_std_init is not None:
        policy_kwargs["log_std_init"] = args.log_std_init
    lr = dict(hp["lr_schedule"])
    lr.setdefault("schedule", "adaptive")
    if args.lr_schedule:
        lr["schedule"] = args.lr_schedule
    if args.learning_rate:
        lr["learning_rate"] = args.learning_rate
        ppo_yml["learning_rate"] = args.learning_rate
    if args.kl_threshold:
        lr["kl_threshold"] = args.kl_threshold
    if lr["schedule"] == "warmup":
        lr["warmup_steps"] = int(args.warmup_steps if args.warmup_steps is not None else max(
            rollout, int(recipe.get("warmup_fraction", 0.05) * timesteps)))
    return {
        "env_id": args.env,
        "stage": spec["stage"],
        "env_kwargs": env_kwargs,
        "curriculum": {"start": float(recipe.get("curriculum_start", 2.0)),
                       "steps": int(curriculum_steps)},
        "n_envs": n_envs,
        "seed": int(args.seed if args.seed is not None else 0),
        "total_timesteps": timesteps,
        "ppo": {**ppo_yml, "n_steps": n_steps, "batch_size": batch,
                "bounds_loss_coef": float(recipe.get("bounds_loss_coef", 0.0)),
                "zero_init_action_mean": residual, "policy_kwargs": policy_kwargs},
        "lr_schedule": lr,
        "vecnormalize": {**hp["normalize"], "gamma": ppo_yml["gamma"]},
        "early_stop_horizon": int(recipe.get("early_stop_horizon", 0)),
        "checkpoint_every": int(args.checkpoint_every if args.checkpoint_every is not None
                                else recipe.get("checkpoint_every", 25)),
        "keep_checkpoints": int(args.keep_checkpoints or recipe.get("keep_checkpoints", 3)),
        "eval_every": int(args.eval_every if args.eval_every is not None
                          else recipe.get("eval_every", 10)),
        "eval_robust_episodes": int(args.eval_robust_episodes if args.eval_robust_episodes
                                    is not None else recipe.get("eval_robust_episodes", 0))
        if residual else 0,
        "bc": bc,
        "init_from": init_from,
        "freeze_actor": int(args.freeze_actor if args.freeze_actor is not None
                            else (10 if bc or init_from else 0)),
        "hyperparameters": os.path.relpath(hp["source"], Path(__file__).resolve().parents[1]),
        "notes": notes,
    }


def plan(args) -> tuple[Path, dict[str, Any], Any]:
    """Every check, before any file is written: (run folder, config, checkpoint to resume or
    None)."""
    from checkpoint import latest_checkpoint, legacy_checkpoint

    if args.resume:
        if not args.out:
            raise UsageError("--out", "the run folder to continue with --resume", None)
        run_dir = check_creatable_dir(Path(args.out), "--out")
        cfg = run_dir / "config.json"
        try:
            config = json.loads(cfg.read_text())
        except (OSError, ValueError) as exc:
            raise UsageError("--out", "a train.py run folder with a readable config.json",
                             str(run_dir), f"{cfg}: {exc.__class__.__name__}") from None
        for name in FIXED_ON_RESUME:
            value = getattr(args, name)
            if value not in (None, False):
                raise UsageError(f"--{name.replace('_', '-')}", "no value with --resume (the "
                                 "run's config.json fixes it)", value)
        if args.env and args.env != config.get("env_id"):
            raise UsageError("--env", f"the run's id {config.get('env_id')} (or no --env)",
                             args.env)
        rollout = int(config.get("n_envs", 1)) * int(config.get("ppo", {}).get("n_steps", 1))
        ckpt = latest_checkpoint(run_dir) or legacy_checkpoint(run_dir, rollout)
        if ckpt is None and not all(k in config for k in RUN_KEYS):
            raise UsageError("--out", "a run folder with a complete checkpoint "
                             "(checkpoints/step_<n>/manifest.json)", str(run_dir))
        # no checkpoint but a full config: killed before its first one, starts again
        done = 0 if ckpt is None else ckpt.env_steps
        if args.timesteps is not None:
            if args.timesteps < done:
                raise UsageError("--timesteps", f">= {done} (the checkpoint's env steps; the "
                                 "new total)", args.timesteps)
            config["total_timesteps"] = int(args.timesteps)
        for key in ("checkpoint_every", "keep_checkpoints", "eval_every"):
            if getattr(args, key) is not None:
                config[key] = int(getattr(args, key))
        return run_dir, config, ckpt
    if not args.env:
        raise UsageError("--env", "a registered id (or --out RUN_DIR --resume)", None)
    config = resolve_config(args)
    run_dir = check_creatable_dir(
        Path(args.out or f"out/runs/{config['env_id'].split('/')[-1]}"), "--out")
    held = [n for n in ("config.json", "checkpoints", "model.zip") if (run_dir / n).exists()]
    if held:
        raise UsageError("--out", "a new or empty folder (or --resume to continue the run in "
                         "it)", str(run_dir), f"holds {held[0]}")
    return run_dir, config, None
