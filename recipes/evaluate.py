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
default ``<model folder>/eval``). The env's kwargs (base policy, residual scale, reference) come
from the ``config.json`` that ``train.py`` saved beside the model.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

EVAL_KWARGS = ("action_mode", "base", "residual_scale", "reference")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", help="model .zip (or its run folder)")
    p.add_argument("--env", default=None, help="env id (default: the one in config.json)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--video", default=None, help="mp4 of the first episode of the policy")
    p.add_argument("--out", default=None, help="output folder (default <model dir>/eval)")
    p.add_argument("--no-replay", action="store_true", help="skip the replay row")
    return p.parse_args(argv)


def _model_path(arg: str) -> Path:
    path = Path(arg)
    if path.is_dir():
        path = path / "model.zip"
    if not path.is_file() and path.with_suffix(".zip").is_file():
        path = path.with_suffix(".zip")
    if not path.is_file():
        raise SystemExit(f"no model at {arg}")
    return path


def env_kwargs_from_config(model: Path) -> tuple[str | None, dict[str, Any]]:
    """(env id, the env kwargs that change what the policy controls) from ``config.json``."""
    cfg_path = model.parent / "config.json"
    if not cfg_path.is_file():
        return None, {}
    cfg = json.loads(cfg_path.read_text())
    kwargs = {k: v for k, v in cfg.get("env_kwargs", {}).items() if k in EVAL_KWARGS}
    return cfg.get("env_id"), kwargs


def table_markdown(rows: list[tuple[str, Any]]) -> str:
    """``rows_to_markdown`` with a first "policy" column."""
    from v2p_envs.envs.evaluate import rows_to_markdown

    lines = rows_to_markdown([r for _, r in rows]).splitlines()
    out = ["| policy " + lines[0], "|---" + lines[1]]
    out += [f"| {name} " + line for (name, _), line in zip(rows, lines[2:], strict=True)]
    return "\n".join(out) + "\n"


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import v2p_envs  # noqa: F401  (registers the ids)
    from v2p_envs.envs.evaluate import evaluate_env
    from v2p_envs.wrappers import SB3Base

    model = _model_path(args.model)
    cfg_env, kwargs = env_kwargs_from_config(model)
    env_id = args.env or cfg_env
    if env_id is None:
        raise SystemExit("give --env (no config.json beside the model)")
    if args.env and cfg_env and args.env != cfg_env:
        print(f"note: the model was trained on {cfg_env}; evaluating on {args.env}")
    policy = SB3Base(model)  # deterministic, normalised with vecnormalize.pkl beside the model
    common = {"episodes": args.episodes, "seed": args.seed}
    t0 = time.time()
    rows = [("trained", evaluate_env(env_id, policy=policy, video=args.video, **common,
                                     **kwargs))]
    t_policy = time.time() - t0
    if not args.no_replay:
        replay_kwargs = {k: v for k, v in kwargs.items() if k != "base"}
        name = ("zero-residual replay" if kwargs.get("action_mode", "residual") == "residual"
                and "Imitate" not in env_id else "reference actions")
        rows.append((name, evaluate_env(env_id, policy=None, **common, **replay_kwargs)))
    table = table_markdown(rows)
    print(table)
    out = Path(args.out) if args.out else model.parent / "eval"
    protocol = "frame 0, no randomisation, deterministic policy"
    _atomic_write(out / "eval.md", f"{env_id}, {args.episodes} episodes each ({protocol}); "
                  f"model {model}\n\n{table}")
    records = [{"policy": name, **row.as_dict()} for name, row in rows]
    _atomic_write(out / "eval.json", json.dumps(
        {"env_id": env_id, "model": str(model), "episodes": args.episodes,
         "randomize": False, "deterministic": True, "env_kwargs": kwargs,
         "policy_eval_s": round(t_policy, 2), "rows": records}, indent=1) + "\n")
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(records[0]))
    writer.writeheader()
    for rec in records:
        writer.writerow({**rec, "fail_reasons": json.dumps(rec["fail_reasons"])})
    _atomic_write(out / "eval.csv", buf.getvalue())
    print(f"wrote {out}/eval.md, eval.csv, eval.json" + (f"; video {args.video}" if args.video
                                                         else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
