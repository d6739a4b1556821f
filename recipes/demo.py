#!/usr/bin/env python
"""The training half of ``v2p demo``: a short residual PPO run, its evaluation table and curve.

    python recipes/demo.py -o out/demo/train [--env V2P/PlaceOrange-XHand-v0] [--timesteps 30000]

Runs ``train.py`` (a fresh run in ``OUT/run``, replacing an old one), ``evaluate.py`` (frame-0
episodes of the last policy and of the zero-residual replay: ``OUT/run/eval/eval.md``) and
``plot.py`` (``OUT/curve.png``) in this process. The defaults fit in a few minutes on a laptop
CPU; the run is far too short to beat the replay (recipes/README.md has the 30-minute benchmark).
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
from cli_common import Parser, check_creatable_dir, check_env_id, int_at_least  # noqa: E402
from cli_common import run as run_cli  # noqa: E402


def _main(argv: list[str] | None) -> int:
    p = Parser(prog="demo.py", description=__doc__.splitlines()[0])
    p.add_argument("-o", "--output", default="out/demo/train", help="output folder")
    p.add_argument("--env", default="V2P/PlaceOrange-XHand-v0")
    p.add_argument("--timesteps", type=int_at_least(1), default=30_720)
    p.add_argument("--n-envs", type=int_at_least(1), default=32)
    p.add_argument("--episodes", type=int_at_least(1), default=10,
                   help="evaluation episodes per row")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    check_env_id(args.env)
    check_creatable_dir(Path(args.output), "--output")

    out = Path(args.output)
    run = out / "run"
    if run.exists():
        shutil.rmtree(run)  # the demo always starts afresh
    train_args = ["--env", args.env, "--timesteps", str(args.timesteps), "--n-envs",
                  str(args.n_envs), "--out", str(run), "--print-every", "5"]
    code = train.main(train_args + (["--no-progress"] if args.no_progress else []))
    if code:
        return code
    code = evaluate.main([str(run / "model.zip"), "--episodes", str(args.episodes)])
    if code:
        return code
    best = run / "best" / "model.zip"
    if best.is_file():  # the policy kept by the frame-0 evaluations during training
        code = evaluate.main([str(best), "--episodes", str(args.episodes), "--no-replay",
                              "--out", str(run / "eval_best")])
        if code:
            return code
    curve = out / "curve.png"
    plot.plot_runs([str(run)], curve, title=f"{args.env}: residual PPO, {args.timesteps} env "
                   "steps (demo)")
    print(f"learning curve: {curve}\nevaluation tables: {run / 'eval' / 'eval.md'} (last policy "
          f"and the zero-residual replay), {run / 'eval_best' / 'eval.md'} (best policy)")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_cli(_main, argv, "demo.py")


if __name__ == "__main__":
    sys.exit(main())
