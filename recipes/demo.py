#!/usr/bin/env python
"""The training half of ``v2p demo``: a short residual PPO run, its evaluation table and curve.

    python recipes/demo.py -o out/demo/train [--env V2P/PlaceOrange-XHand-v0]
        [--recipe grouped] [--timesteps 266240]

Runs ``train.py`` with a recipe of ``variants.yml`` (a fresh run in ``OUT/run``, replacing an
old one), ``evaluate.py`` (the best policy and the zero-residual replay, both protocols:
``OUT/run/eval_best/eval.md``; the last policy: ``OUT/run/eval/eval.md``) and ``plot.py``
(``OUT/curve.png``) in this process. On the default pair the zero-residual replay loses the
orange at frame 166 of 168 (it rolls on the plate after the release); the grouped residual
succeeds from frame 0 from ~205k env steps on (measured: best 168/168 nominal, robust 3/10 vs
the replay's 1/10; about 6 minutes on 2 cores). StackBlocks-XHand shows a larger gap
(recipes/README.md) at the same budget.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import evaluate  # noqa: E402
import plot  # noqa: E402
import train  # noqa: E402
from cli_common import (  # noqa: E402
    Parser,
    UsageError,
    check_creatable_dir,
    check_env_id,
    int_at_least,
)
from cli_common import run as run_cli  # noqa: E402


def _main(argv: list[str] | None) -> int:
    p = Parser(prog="demo.py", description=__doc__.splitlines()[0])
    p.add_argument("-o", "--output", default="out/demo/train", help="output folder")
    p.add_argument("--env", default="V2P/PlaceOrange-XHand-v0")
    p.add_argument("--recipe", default="grouped", help="a recipe of recipes/variants.yml")
    p.add_argument("--timesteps", type=int_at_least(1), default=266_240)
    p.add_argument("--n-envs", type=int_at_least(1), default=64)
    p.add_argument("--episodes", type=int_at_least(1), default=10,
                   help="evaluation episodes per row")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    check_env_id(args.env)
    check_creatable_dir(Path(args.output), "--output")
    import tables

    variants = tables.load_variants(tables.RECIPES / "variants.yml")
    if args.recipe not in variants:
        raise UsageError("--recipe", f"one of {', '.join(variants)}", args.recipe)

    out = Path(args.output)
    run = out / "run"
    if run.exists():
        shutil.rmtree(run)  # the demo always starts afresh
    train_args = ["--env", args.env, "--timesteps", str(args.timesteps), "--n-envs",
                  str(args.n_envs), "--out", str(run), "--print-every", "10",
                  *variants[args.recipe]]
    code = train.main(train_args + (["--no-progress"] if args.no_progress else []))
    if code:
        return code
    best = run / "best" / "model.zip"  # kept by the frame-0 evaluations during training
    code = evaluate.main([str(best), "--episodes", str(args.episodes), "--out",
                          str(run / "eval_best")])
    if code:
        return code
    code = evaluate.main([str(run / "model.zip"), "--episodes", str(args.episodes),
                          "--no-replay"])
    if code:
        return code
    curve = out / "curve.png"
    plot.plot_runs([str(run)], curve, title=f"{args.env}: residual PPO ({args.recipe}), "
                   f"{args.timesteps} env steps (demo)")
    print(f"learning curve: {curve}\nevaluation tables: {run / 'eval_best' / 'eval.md'} (best "
          f"policy and the zero-residual replay), {run / 'eval' / 'eval.md'} (last policy)")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_cli(_main, argv, "demo.py")


if __name__ == "__main__":
    sys.exit(main())
