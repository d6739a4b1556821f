"""``v2p build``, ``v2p replay`` and ``v2p bench``: the environment-side subcommands."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _write_text(path: Path, text: str) -> None:
    """Atomic text write (temp file in the same folder, then rename)."""
    import os
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def cmd_build(args: argparse.Namespace) -> int:
    from .hands import HAND_NAMES
    from .references import VARIANTS, build_references, default_plan, hand_key
    from .tasks import TASK_NAMES, get_task

    tasks = list(TASK_NAMES) if args.task == "all" else [get_task(args.task).name]
    hands = list(HAND_NAMES) if args.hand == "all" else [hand_key(args.hand)]
    if args.variant == "paper":
        plan = default_plan(tasks, hands)
    elif args.variant in VARIANTS:
        plan = [(t, h, args.variant) for t in tasks for h in hands]
    else:
        raise ValueError(f"unknown variant {args.variant!r}; expected 'paper' or one of "
                         f"{', '.join(VARIANTS)}")
    written = build_references(plan, Path(args.output) if args.output else None,
                               force=args.force)
    print(f"wrote {len(written)} reference(s); {len(plan) - len(written)} were up to date")
    return 0


def _env_ids(spec: str) -> list[str]:
    from .envs.registration import env_table

    table = env_table()
    if spec == "all":
        return [k for k, v in table.items() if v["stage"] == "residual"]
    if spec not in table:
        raise SystemExit(f"unknown environment id {spec!r}; e.g. V2P/PlaceOrange-XHand-v0, "
                         "or 'all'")
    return [spec]


def cmd_replay(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .envs.evaluate import evaluate_env, rows_to_markdown

    ids = _env_ids(args.env_id)
    rows = []
    for env_id in tqdm(ids, desc="replay", disable=len(ids) == 1):
        rows.append(evaluate_env(env_id, episodes=args.episodes, seed=args.seed,
                                 randomize=args.randomize,
                                 video=args.video if len(ids) == 1 else None,
                                 reference=args.reference))
    table = rows_to_markdown(rows)
    print(table)
    if args.out:
        out = Path(args.out)
        _write_text(out.with_suffix(".md"), table)
        _write_text(out.with_suffix(".json"), json.dumps([r.as_dict() for r in rows], indent=1))
        import csv
        import io

        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(rows[0].as_dict()))
        writer.writeheader()
        for r in rows:
            writer.writerow({**r.as_dict(), "fail_reasons": json.dumps(r.fail_reasons)})
        _write_text(out.with_suffix(".csv"), buf.getvalue())
        print(f"wrote {out.with_suffix('.md')}, .csv, .json")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    if args.what != "env":
        raise SystemExit(f"unknown benchmark {args.what!r}; available: env")
    from .envs.bench import bench_env

    result = bench_env(args.task, args.hand, tuple(args.sizes), args.steps, args.threads,
                       gym_vector=not args.no_gym_vector)
    width = max(len(k) for k in result)
    for key, value in result.items():
        print(f"{key:<{width}}  {value:.3f}" if isinstance(value, float) else
              f"{key:<{width}}  {value}")
    if args.out:
        _write_text(Path(args.out), json.dumps(result, indent=1))
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("build", help="build robot references for the environments")
    p.add_argument("--task", default="all", help="task key or 'all'")
    p.add_argument("--hand", default="all", help="hand key or 'all'")
    p.add_argument("--variant", default="gt",
                   help="gt (default: GT -> retarget -> C2) | "
                        "gt_no_c2 | full (what the environments load) | no_c1 | no_c2 | raw, "
                        "or paper (full, gt, gt_no_c2 for "
                        "every pair and the ablations for XHand)")
    p.add_argument("-o", "--output", default=None, help="trajectories root (default: shipped)")
    p.add_argument("--force", action="store_true", help="rebuild up-to-date references too")
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("replay", help="zero-residual replay success table from frame 0")
    p.add_argument("env_id", help="e.g. V2P/PlaceOrange-XHand-v0, or 'all' (40 task ids)")
    p.add_argument("--episodes", type=int, default=1,
                   help="episodes per id (deterministic without --randomize)")
    p.add_argument("--randomize", action="store_true", help="domain randomisation on")
    p.add_argument("--reference", default="full",
                   help="reference variant (default full: the paper's chain) or .npz path")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--video", default=None, help="mp4 of the first episode (single id)")
    p.add_argument("--out", default=None, help="write OUT.md, OUT.csv, OUT.json")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("bench", help="benchmarks: `v2p bench env`")
    p.add_argument("what", help="env")
    p.add_argument("--task", default="place_orange")
    p.add_argument("--hand", default="arti_mano")
    p.add_argument("--sizes", type=int, nargs="+", default=[8, 16])
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--no-gym-vector", action="store_true",
                   help="skip gymnasium's Sync/AsyncVectorEnv")
    p.add_argument("--out", default=None, help="write the numbers as JSON")
    p.set_defaults(func=cmd_bench)
