#!/usr/bin/env python
"""Evaluate a trained policy as the paper does: successes out of N episodes, SR, E_R, E_T.

    python recipes/evaluate.py out/runs/orange/model.zip --episodes 100
    python recipes/evaluate.py out/runs/orange --env V2P/PlaceOrange-XHand-v0 --video orange.mp4

Each episode starts at frame 0 of the reference (``options={"eval": True}``) with no domain
randomisation and the evaluation thresholds; the policy acts deterministically (the mean action)
on observations normalised with the ``vecnormalize.pkl`` saved beside the model. With both of
these the episodes are identical, as in the paper's protocol (there is no randomised variant:
``evaluate_env``'s ``randomize`` has no effect while evaluation resets turn randomisation off).
The same env's zero-residual replay (for an imitator id: the reference actions) is evaluated
alongside for comparison.

Prints a Markdown table and writes ``OUT/eval.md``, ``OUT/eval.csv``, ``OUT/eval.json`` (``--out``,
default ``<model folder>/eval``, or ``RUN/eval_<name>`` for a checkpoint unit such as ``RUN/best``
or ``RUN/checkpoints/step_<n>``, which is never written into). The env's kwargs (base policy,
residual scale, reference) come from the ``config.json`` that ``train.py`` saved beside the model.
A missing, truncated or corrupt model (or its ``vecnormalize.pkl``) is a one-line error, exit 2.
"""

from __future__ import annotations

import csv
import io
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cli_common import (  # noqa: E402
    Parser,
    UsageError,
    check_creatable_dir,
    check_env_id,
    check_model_zip,
    int_at_least,
    run,
)

# env kwargs of a run that only shape its training episodes; every other one (action mode,
# base, residual scale, reference, physics options) makes the evaluation env match training
TRAINING_ONLY = ("randomization", "frame0_fraction", "min_start_margin", "n_threads",
                 "assist_steps", "assist_hz",
                 "curriculum", "task", "hand", "stage")


def eval_env_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The evaluation env's kwargs from a run's training ``env_kwargs``."""
    return {k: v for k, v in env_kwargs.items() if k not in TRAINING_ONLY}


def parse_args(argv: list[str] | None = None):
    p = Parser(prog="evaluate.py", description=__doc__.splitlines()[0])
    p.add_argument("model", help="model .zip (or its run folder)")
    p.add_argument("--env", default=None, help="env id (default: the one in config.json)")
    p.add_argument("--episodes", type=int_at_least(1), default=100)
    p.add_argument("--seed", type=int_at_least(0), default=0)
    p.add_argument("--video", default=None, help="mp4 of the first episode of the policy")
    p.add_argument("--out", default=None, help="output folder (default <model dir>/eval; "
                   "RUN/eval_best for RUN/best)")
    p.add_argument("--no-replay", action="store_true", help="skip the replay row")
    p.add_argument("--protocol", choices=("nominal", "robust", "both"), default="both",
                   help="nominal: the paper's frame-0 episode (deterministic: one episode is "
                   "all of them); robust: --episodes seeded episodes (seeds --seed.."
                   "--seed+episodes-1) with a small object offset/yaw, friction and mass each")
    return p.parse_args(argv)


def _model_path(arg: str) -> Path:
    """The model file of ``arg`` (a .zip, the same without suffix, or a folder holding
    model.zip), checked to be a complete SB3 archive."""
    path = Path(arg)
    if path.is_dir():
        path = path / "model.zip"
    if not path.is_file() and path.with_suffix(".zip").is_file():
        path = path.with_suffix(".zip")
    return check_model_zip(path, "model")


def default_out(model: Path) -> Path:
    """``<model folder>/eval``; beside the run for a checkpoint unit (immutable, see
    checkpoint.py): ``RUN/best/model.zip`` -> ``RUN/eval_best``."""
    folder = model.parent
    if not (folder.resolve() / "manifest.json").is_file():
        return folder / "eval"
    base = folder.parent
    if base.name in ("checkpoints", "bests"):
        base = base.parent
    return base / f"eval_{folder.name}"


def _config_path(model: Path) -> Path | None:
    """``config.json`` beside the model, else beside the checkpoint it links to."""
    for folder in (model.parent, model.resolve().parent):
        if (folder / "config.json").is_file():
            return folder / "config.json"
    return None


def env_kwargs_from_config(model: Path) -> tuple[str | None, dict[str, Any]]:
    """(env id, the env kwargs that change what the policy controls) from ``config.json``."""
    cfg_path = _config_path(model)
    if cfg_path is None:
        return None, {}
    try:
        cfg = json.loads(cfg_path.read_text())
    except (OSError, ValueError) as exc:
        raise UsageError(str(cfg_path), "train.py's config.json (JSON)", str(cfg_path),
                         f"{exc.__class__.__name__}: {exc}") from None
    kwargs = eval_env_kwargs(cfg.get("env_kwargs", {}))
    return cfg.get("env_id"), kwargs


def _load_policy(model: Path):
    """The policy of ``model`` with the ``vecnormalize.pkl`` beside the file it resolves to
    (a run's ``model.zip`` links into its newest checkpoint: both come from that one)."""
    from v2p_envs.envs.wrappers import SB3Base

    resolved = model.resolve()
    stats = resolved.parent / "vecnormalize.pkl"
    if stats.is_file():
        import pickle

        try:
            with open(stats, "rb") as fh:
                pickle.load(fh)
        except Exception as exc:  # a user file: any failure to read it is a user error
            raise UsageError(str(stats), "the VecNormalize statistics saved with the model",
                             str(stats), f"{exc.__class__.__name__}: {exc}") from None
    try:
        return SB3Base(resolved)
    except Exception as exc:  # a complete zip that SB3 still cannot read
        raise UsageError("model", "an SB3 PPO model .zip", str(model),
                         f"{exc.__class__.__name__}: {exc}") from None


def table_markdown(rows: list[tuple[str, Any]]) -> str:
    """``rows_to_markdown`` with a first "policy" column."""
    from v2p_envs.envs.evaluate import rows_to_markdown

    lines = rows_to_markdown([r for _, r in rows]).splitlines()
    out = ["| policy " + lines[0], "|---" + lines[1]]
    out += [f"| {name} " + line for (name, _), line in zip(rows, lines[2:], strict=True)]
    return "\n".join(out) + "\n"


def tracking_markdown(rows: list[tuple[str, Any]]) -> str:
    """The hand tracking errors of each row (mean over every step run)."""
    head = ("| policy | protocol | wrist (cm) | wrist rot (rad) | fingertips (cm) | joints (rad) |"
            "\n|---|---|---|---|---|---|\n")
    lines = []
    for name, r in rows:
        t = r.tracking or {}
        if not t:
            continue
        lines.append(f"| {name} | {r.protocol} | {100 * t['wrist_pos_m']:.2f} | "
                     f"{t['wrist_rot_rad']:.4f} | {100 * t['tips_m']:.2f} | "
                     f"{t['joints_rad']:.4f} |")
    return head + "\n".join(lines) + "\n" if lines else ""


def _main(argv: list[str] | None) -> int:
    args = parse_args(argv)
    model = _model_path(args.model)
    cfg_env, kwargs = env_kwargs_from_config(model)
    env_id = args.env or cfg_env
    if env_id is None:
        raise UsageError("--env", "an env id (there is no config.json beside the model)", None)
    check_env_id(env_id, "--env" if args.env else "config.json env_id")
    if kwargs.get("base") not in (None, "reference"):  # an imitator base policy
        check_model_zip(Path(kwargs["base"]), "config.json env_kwargs.base")
    out = Path(args.out) if args.out else default_out(model)
    check_creatable_dir(out, "--out")
    if args.video:
        check_creatable_dir(Path(args.video).parent, "--video")
    policy = _load_policy(model)  # deterministic, normalised as in training

    import v2p_envs  # noqa: F401  (registers the ids)
    from v2p_envs.envs.evaluate import evaluate_env
    from v2p_envs.io import write_text

    if args.env and cfg_env and args.env != cfg_env:
        print(f"note: the model was trained on {cfg_env}; evaluating on {args.env}")
    protocols = ["nominal", "robust"] if args.protocol == "both" else [args.protocol]
    episodes = {"nominal": 1, "robust": args.episodes}
    if "Imitate" in env_id:  # hand only: every reference once, nothing to perturb
        if args.protocol == "robust":
            raise UsageError("--protocol", "nominal for an imitator id (the robust protocol "
                             "perturbs the object)", args.protocol)
        protocols, episodes["nominal"] = ["nominal"], None
    replay_kwargs = {k: v for k, v in kwargs.items() if k != "base"}
    replay_name = ("zero-residual replay" if kwargs.get("action_mode", "residual") == "residual"
                   and "Imitate" not in env_id else "reference actions")
    t0 = time.time()
    rows = []
    for proto in protocols:
        common = {"episodes": episodes[proto], "seed": args.seed, "protocol": proto}
        rows.append(("trained", evaluate_env(env_id, policy=policy, video=args.video
                                             if proto == protocols[0] else None, **common,
                                             **kwargs)))
        if not args.no_replay:
            rows.append((replay_name, evaluate_env(env_id, policy=None, **common,
                                                   **replay_kwargs)))
    t_policy = time.time() - t0
    table = table_markdown(rows) + "\n" + tracking_markdown(rows)
    print(table)
    protocol = ("deterministic policy from frame 0; nominal: no randomisation (one episode is "
                f"all of them); robust: {args.episodes} episodes, seeds {args.seed}.."
                f"{args.seed + args.episodes - 1}, each with its object offset/yaw, friction "
                "and mass")
    write_text(out / "eval.md", f"{env_id} ({protocol}); model {model}\n\n{table}")
    records = [{"policy": name, **row.as_dict()} for name, row in rows]
    write_text(out / "eval.json", json.dumps(
        {"env_id": env_id, "model": str(model), "episodes": args.episodes,
         "protocols": protocols, "seed": args.seed, "deterministic": True,
         "env_kwargs": kwargs,
         "policy_eval_s": round(t_policy, 2), "rows": records}, indent=1) + "\n")
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(records[0]))
    writer.writeheader()
    for rec in records:
        writer.writerow({**rec, "fail_reasons": json.dumps(rec["fail_reasons"])})
    write_text(out / "eval.csv", buf.getvalue())
    print(f"wrote {out}/eval.md, eval.csv, eval.json" + (f"; video {args.video}" if args.video
                                                         else ""))
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(_main, argv, "evaluate.py")


if __name__ == "__main__":
    sys.exit(main())
