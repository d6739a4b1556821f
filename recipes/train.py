#!/usr/bin/env python
"""Train one registered env with SB3 PPO and the paper's hyperparameters (recipes/README.md).

    python recipes/train.py --env V2P/PlaceOrange-XHand-v0 --timesteps 300000 --out out/runs/orange
    python recipes/train.py --env V2P/Imitate-XHand-v0 --timesteps 2000000 --out out/runs/imitator
    python recipes/train.py --env V2P/PourMug-XHand-v0 --base out/runs/imitator/model.zip
    python recipes/train.py --out out/runs/orange --timesteps 600000 --resume

Stage from the id: ``V2P/Imitate-<Hand>-v0`` trains the base imitator (absolute actions, KL-adaptive
learning rate); ``V2P/<Task>-<Hand>-v0`` trains the residual policy on ``--base`` (the reference
replay by default, or an imitator ``.zip``), with a warm-up then the KL rule and a small initial
policy std. The hyperparameters are the env id's entry of ``recipes/ppo.yml`` (the file rl-zoo3
reads too), then its ``x-train-py`` section, then these flags. The batched env
(:class:`v2p_envs.envs.sb3.SB3VecEnv`) runs all copies in one process on MuJoCo's threads,
wrapped in ``VecNormalize``.

The run folder (``checkpoint.py`` has the format): ``checkpoints/step_<n>/`` (each checkpoint one
atomic unit: model, normalisation statistics, counters, manifest; the last 3 kept, written every
``--checkpoint-every`` iterations, at the start, at the end and on SIGINT / SIGTERM), ``ckpt``
(link to the newest), ``model.zip`` + ``vecnormalize.pkl`` (links into ``ckpt/``),
``config.json`` (the resolved configuration and every session's command and status: running,
finished, interrupted, failed, or killed when a later ``--resume`` found it running),
``curve.csv`` (one row per PPO iteration, read by ``plot.py``), ``logs/session_<k>/`` (SB3's CSV
and TensorBoard logs), ``eval_curve.csv`` (the frame-0 evaluation every ``--eval-every``
iterations) and ``best/`` (the best policy on that evaluation, starting from the initial one).
``--resume`` continues from the newest complete checkpoint after any stop, a SIGKILL included:
the curves are cut back to its env steps and the counters come from it.

A user error (unknown id, a number out of range, a missing or corrupt model, an existing run
without ``--resume``) prints one line and exits 2 (``--debug``: the traceback); every check runs
before anything is written.
"""

from __future__ import annotations

import os
import platform
import signal
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cli_common import (  # noqa: E402
    Parser,
    UsageError,
    env_option,
    finite_float,
    int_at_least,
    positive_float,
    residual_scale,
    run,
)
from train_config import plan, resolve_config  # noqa: E402,F401  (resolve_config: tests)

EXIT = {"SIGINT": 130, "SIGTERM": 128 + signal.SIGTERM}


def parse_args(argv: list[str] | None = None):
    p = Parser(prog="train.py", description=__doc__.splitlines()[0])
    p.add_argument("--env", help="registered id, e.g. V2P/PlaceOrange-XHand-v0 (not needed with "
                   "--resume)")
    p.add_argument("--base", default=None,
                   help="residual stage: 'reference' (default) or an imitator model .zip")
    p.add_argument("--timesteps", type=int_at_least(1), default=None,
                   help="total env steps (default: ppo.yml's n_timesteps; with --resume the new "
                   "total)")
    p.add_argument("--n-envs", type=int_at_least(1), default=None,
                   help="env copies (default: ppo.yml's x-train-py n_envs); a PPO batch is "
                   "n-steps x n-envs steps")
    p.add_argument("--seed", type=int_at_least(0), default=None, help="default 0")
    p.add_argument("--out", default=None, help="run folder (default out/runs/<env name>)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its newest complete checkpoint")
    p.add_argument("--reference", default=None,
                   help="reference variant or .npz (default: the env's, full)")
    p.add_argument("--residual-scale", type=residual_scale, default=None,
                   help="a = base + scale * residual: a number, or per actuator group "
                   "wrist_pos=S,wrist_rot=S,fingers=S (env default 0.1)")
    p.add_argument("--lr-schedule", choices=("adaptive", "warmup", "constant"), default=None,
                   help="learning-rate schedule (default: ppo.yml's callback)")
    p.add_argument("--learning-rate", type=positive_float, default=None,
                   help="(start) learning rate (default: ppo.yml's)")
    p.add_argument("--kl-threshold", type=positive_float, default=None,
                   help="KL target of the adaptive rule (default: ppo.yml's 0.008)")
    p.add_argument("--env-option", type=env_option, action="append", default=None,
                   metavar="KEY=VALUE", help="a CoreConfig field of the env (repeatable), e.g. "
                   "frame0_fraction=0.5")
    p.add_argument("--log-std-init", type=finite_float, default=None,
                   help="initial log std of the policy (default: ppo.yml's policy_kwargs)")
    p.add_argument("--warmup-steps", type=int_at_least(0), default=None,
                   help="residual lr warm-up, env steps (default: ppo.yml's warmup_fraction of "
                   "--timesteps)")
    p.add_argument("--curriculum-steps", type=int_at_least(0), default=None,
                   help="env steps over which the termination thresholds tighten from 2x to 1x "
                   "(default: half of --timesteps)")
    p.add_argument("--n-steps", type=int_at_least(1), default=None,
                   help="horizon per env (ppo.yml: 32)")
    p.add_argument("--checkpoint-every", type=int_at_least(0), default=None,
                   help="checkpoint every N PPO iterations (default 25; 0: start and end only)")
    p.add_argument("--keep-checkpoints", type=int_at_least(1), default=None,
                   help="checkpoints kept (default 3)")
    p.add_argument("--eval-every", type=int_at_least(0), default=None,
                   help="frame-0 evaluation (and best/ policy) every N PPO iterations "
                   "(default 10; 0: off)")
    p.add_argument("--bc-steps", type=int_at_least(0), default=None,
                   help="imitator: env steps of noisy reference replay to clone into the policy "
                   "before PPO (bc.py; default 0: PPO from scratch, the paper's)")
    p.add_argument("--bc-epochs", type=int_at_least(1), default=None,
                   help="imitator warm start: epochs of the MSE fit (default 60)")
    p.add_argument("--bc-noise", type=positive_float, default=None,
                   help="imitator warm start: std of the action noise while collecting "
                   "(default 0.02 of the action range)")
    p.add_argument("--bc-std", type=residual_scale, default=None,
                   help="imitator warm start: the policy's exploration std after it, per group "
                   "wrist_pos=S,wrist_rot=S,fingers=S (default 0.005,0.005,0.03)")
    p.add_argument("--init-from", default=None,
                   help="a new run starts from this model .zip's weights (and the "
                   "vecnormalize.pkl beside it) instead of a fresh policy, e.g. a warm-started "
                   "imitator's best/model.zip")
    p.add_argument("--freeze-actor", type=int_at_least(0), default=None,
                   help="PPO iterations with the policy frozen while the critic learns (default: "
                   "10 after a --bc-steps warm start, else 0)")
    p.add_argument("--eval-robust-episodes", type=int_at_least(0), default=None,
                   help="residual: robust-protocol episodes (seeds 10000..) run when a frame-0 "
                   "evaluation succeeds, to choose best/ among successes (default: ppo.yml's 5; "
                   "0: nominal only)")
    p.add_argument("--threads", type=int_at_least(1), default=None,
                   help="physics threads of the batched env (mjbatch; default 2)")
    p.add_argument("--torch-threads", type=int_at_least(1), default=1,
                   help="torch intra-op threads (default 1: the MLP is small and the physics "
                   "threads need the cores)")
    p.add_argument("--no-randomization", action="store_true", help="domain randomisation off")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--print-every", type=int_at_least(0), default=10,
                   help="print a summary line every N iterations (0: never)")
    return p.parse_args(argv)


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
    from sb3_extras import BoundedPPO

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


def _init_stats(path: str, venv):
    """The VecNormalize of ``--init-from``'s model (its observation statistics), on ``venv``."""
    from stable_baselines3.common.vec_env import VecNormalize

    stats = Path(path).resolve().parent / "vecnormalize.pkl"
    env = VecNormalize.load(str(stats), venv)
    env.training = True
    return env


def _warm_start(model, env, venv, config: dict[str, Any]) -> dict[str, Any]:
    """The imitator's behaviour-cloning warm start (bc.py) on a new model."""
    import numpy as np
    from bc import clone_reference

    from v2p_envs.envs.wrappers import residual_scale_vector

    bc = config["bc"]
    nu = venv.action_space.shape[0]
    std = residual_scale_vector(bc["std"], nu)
    print(f"warm start: cloning {bc['steps']} steps of the reference replay (noise "
          f"{bc['noise']}) for {bc['epochs']} epochs ...", flush=True)
    result = clone_reference(model, env, venv.vector.core, bc["steps"], bc["epochs"],
                             np.full(nu, bc["noise"]), std, config["seed"])
    print(f"warm start: {result['samples']} samples, loss {result['loss_first']:.2e} -> "
          f"{result['loss_last']:.2e}, action RMSE wrist {result['action_rmse_wrist_pos']:.4f}"
          f" / {result['action_rmse_wrist_rot']:.4f}, fingers "
          f"{result['action_rmse_fingers']:.4f} ({result['collect_s']} + {result['fit_s']} s)",
          flush=True)
    return result


def _versions() -> dict[str, str]:
    import gymnasium
    import mujoco
    import stable_baselines3
    import torch

    import v2p_envs

    return {"python": platform.python_version(), "v2p_envs": v2p_envs.__version__,
            "stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
            "gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__}


def _logger_formats() -> list[str]:
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        print("tensorboard is not installed (pip install -e '.[train]'): SB3 CSV logs only")
        return ["csv"]
    return ["csv", "tensorboard"]


def _lock(run_dir: Path):
    """An exclusive lock on ``run_dir/train.lock`` for this process's lifetime."""
    import fcntl

    fh = open(run_dir / "train.lock", "a")  # noqa: SIM115 (held until the process ends)
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        raise UsageError("--out", "a run folder no other train.py is writing", str(run_dir),
                         "locked") from None
    return fh


def _main(argv: list[str] | None) -> int:
    args = parse_args(argv)
    run_dir, config, ckpt = plan(args)  # all checks; nothing written before this line

    import torch
    from callbacks import Progress

    torch.set_num_threads(args.torch_threads)
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = _lock(run_dir)
    progress = Progress()

    def request_stop(signum, _frame) -> None:
        if progress.stop_reason is not None:  # a second signal: stop now
            raise KeyboardInterrupt
        progress.stop_reason = signal.Signals(signum).name

    handlers = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _train(args, sys.argv if argv is None else argv, run_dir, config, ckpt, progress)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        lock.close()


def _train(args, command: list[str], run_dir: Path, config: dict[str, Any], ckpt, progress) -> int:
    from callbacks import (
        CheckpointCallback,
        CurveCallback,
        EarlyStopHorizon,
        FrameZeroEval,
        FreezeActor,
        StopOnRequest,
        progress_state,
        restore_rng,
    )
    from checkpoint import now, prepare_resume
    from sb3_extras import BoundedPPO, LearningRateCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecNormalize

    from v2p_envs.io import write_json

    session: dict[str, Any] = {"command": command,
                               "started": now(), "status": "running", "pid": os.getpid()}
    if args.resume:
        ckpt, repair = prepare_resume(run_dir, ckpt)  # ckpt None: none yet, from step 0
        done = 0 if ckpt is None else ckpt.env_steps
        for old in config.get("sessions", []):
            if old.get("status") == "running":  # died without its final save
                old.update(status="killed", killed_after_checkpoint=done)
        session.update(resumed_from=done, **repair)
    config.setdefault("sessions", []).append(session)
    config["run_dir"] = str(run_dir)
    config["versions"] = _versions()

    venv, env = make_env(config)
    if ckpt is not None:
        env = VecNormalize.load(str(ckpt.path / "vecnormalize.pkl"), venv)
        env.training = True
        model = BoundedPPO.load(ckpt.path / "model.zip", env=env, device="cpu")
        state = ckpt.state
        for key in ("iteration", "episodes", "time_s"):
            setattr(progress, key, type(getattr(progress, key))(
                state.get("progress", {}).get(key, ckpt.iteration if key == "iteration" else 0)))
        progress.env_steps = int(model.num_timesteps)
        if progress.env_steps != ckpt.env_steps:
            raise RuntimeError(f"{ckpt.path}: model at {model.num_timesteps} env steps, manifest "
                               f"at {ckpt.env_steps}")
        model.set_random_seed(config["seed"] + progress.iteration)  # new episodes, same seed
        restore_rng(ckpt.path)
        # the env's curriculum counts env steps since it was built: continue where it was
        venv.vector.core.total_steps = int(model.num_timesteps)
        print(f"resuming {config['env_id']} at {model.num_timesteps} env steps, iteration "
              f"{progress.iteration} (lr {model.learning_rate:.2e})")
    else:
        if config.get("init_from"):
            env = _init_stats(config["init_from"], venv)
        model = build_model(config, env)
        state = {}
        if config.get("init_from"):
            model.set_parameters(config["init_from"], exact_match=True, device="cpu")
            print(f"starting from the weights of {config['init_from']}")
        if config.get("bc"):
            config["bc_result"] = _warm_start(model, env, venv, config)
    model.set_logger(configure(str(run_dir / "logs" / f"session_{len(config['sessions'])}"),
                               _logger_formats()))
    write_json(run_dir / "config.json", config)
    for note in config.get("notes", []):
        print(f"note: {note}")

    lr_cb = LearningRateCallback(**config["lr_schedule"])
    curve = CurveCallback(run_dir / "curve.csv", progress, print_every=args.print_every)
    early = EarlyStopHorizon(progress, config["early_stop_horizon"], verbose=1)
    evaluator = None
    if config.get("eval_every", 0) > 0:
        from evaluate import eval_env_kwargs

        eval_kwargs = eval_env_kwargs(config["env_kwargs"])
        # the imitator: every reference once (task demos and natural motions)
        episodes = venv.vector.core.bank.n_refs if config["stage"] == "imitator" else 1
        evaluator = FrameZeroEval(config["env_id"], run_dir, progress, eval_kwargs,
                                  every=config["eval_every"], episodes=episodes, config=config,
                                  robust_episodes=config.get("eval_robust_episodes", 0),
                                  verbose=int(args.print_every > 0))
    if state:
        lr_cb.load_state_dict(state.get("lr", {}))
        if state.get("early_stop"):
            early.load_state_dict(state["early_stop"])
        if evaluator is not None:
            evaluator.load_state_dict(state)

    def checkpoint_state() -> dict[str, Any]:
        saved = {"progress": {**progress_state(progress), "time_s": curve.elapsed()},
                 "lr": lr_cb.state_dict(), "early_stop": early.state_dict(),
                 "learning_rate": float(model.learning_rate)}
        saved.update(evaluator.state_dict() if evaluator is not None else
                     {k: state.get(k) for k in ("best_key", "best_dir", "last_eval_steps")})
        return saved

    saver = CheckpointCallback(run_dir, progress, checkpoint_state, config,
                               every=config["checkpoint_every"],
                               keep=config.get("keep_checkpoints", 3))
    # order: the curve advances the counters; the evaluation runs before the checkpoint
    freeze = config.get("freeze_actor", 0)
    callbacks = [curve, lr_cb, *([FreezeActor(progress, freeze)] if freeze else []),
                 *([evaluator] if evaluator else []), saver, early, StopOnRequest(progress)]
    saver.init_callback(model)  # for the final save, should learn() not start
    remaining = config["total_timesteps"] - model.num_timesteps
    print(f"training {config['env_id']} ({config['stage']} stage) for {remaining} env steps on "
          f"{config['n_envs']} envs -> {run_dir}/")
    status, t0, steps0 = "finished", time.time(), model.num_timesteps
    try:
        if remaining > 0:
            model.learn(remaining, callback=callbacks, reset_num_timesteps=False,
                        progress_bar=not args.no_progress)
        if progress.stop_reason is not None:
            status = "interrupted"
    except KeyboardInterrupt:
        status = "interrupted"
        progress.stop_reason = progress.stop_reason or "SIGINT"
        print("\ninterrupted: saving a checkpoint ...")
    except BaseException:
        status = "failed"
        raise
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):  # the final save is not interrupted
            signal.signal(sig, signal.SIG_IGN)
        saver.save()
        elapsed = time.time() - t0
        session.update({"status": status, "ended": now(), "env_steps": int(model.num_timesteps),
                        "wall_s": round(elapsed, 1), "steps_per_s": round(
                            (model.num_timesteps - steps0) / max(elapsed, 1e-9), 1)})
        if status == "interrupted":
            session["signal"] = progress.stop_reason
        config["num_timesteps"] = int(model.num_timesteps)
        config["iteration"] = progress.iteration
        config["learning_rate_now"] = float(model.learning_rate)
        write_json(run_dir / "config.json", config)
        env.close()
    print(f"{status}: {session['env_steps']} env steps, {session['steps_per_s']} steps/s; saved "
          f"{run_dir}/ckpt -> checkpoints/step_{model.num_timesteps}, config.json, curve.csv")
    return EXIT.get(progress.stop_reason, 130) if status == "interrupted" else 0


def main(argv: list[str] | None = None) -> int:
    return run(_main, argv, "train.py")


if __name__ == "__main__":
    sys.exit(main())
