"""``v2p build``, ``v2p replay``, ``v2p bench``, ``v2p list``: the environment-side commands.

Contract: names, variants, env ids and ranges are checked at parse time (:mod:`._common`); a
command then checks that the references it reads exist and that the result files it would
write do not (``replay --out/--video``, ``bench --out``; ``--force`` overwrites) before any
work. ``build`` writes references into the trajectories folder (its ``--force`` rebuilds
up-to-date ones).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ._common import (
    UserError,
    add_command,
    env_id_arg,
    expand,
    hand_arg,
    nonnegative_int,
    output_dir,
    output_file,
    positive_int,
    print_table,
    refuse_existing,
    task_arg,
    variant_arg,
)


def cmd_build(args: argparse.Namespace) -> int:
    from ..hands import HAND_NAMES
    from ..pipeline import build_references, default_plan
    from ..tasks import TASK_NAMES

    tasks, hands = expand(args.task, TASK_NAMES), expand(args.hand, HAND_NAMES)
    if args.variant == "paper":
        plan = default_plan(tasks, hands)
    else:
        plan = [(t, h, args.variant) for t in tasks for h in hands]
    _perceive_missing(plan, args.output)
    written = build_references(plan, args.output, force=args.force)
    print(f"wrote {len(written)} reference(s); {len(plan) - len(written)} were up to date")
    return 0


def _perceive_missing(plan: list[tuple[str, str, str]], root: Path | None) -> None:
    """The ``perceived`` variant starts from ``human_perceived.npz``: where it is missing, the
    task's GT demo is rendered and perceived first (~1 min a task; delete it to perceive again)."""
    from ..demo import HumanDemo
    from ..paths import data_dir
    from ..pipeline import PERCEIVED_DEMO

    folder = data_dir("trajectories") if root is None else root
    for task in sorted({t for t, _, v in plan if v == "perceived"}):
        path = folder / task / PERCEIVED_DEMO
        if not path.is_file():
            from ..synth.perceived import perceive_task

            print(f"{task}: perceiving the rendered video -> {path}")
            perceive_task(HumanDemo.load(folder / task / "human_gt.npz"), progress=True).save(path)


def _env_ids(spec: str) -> list[str]:
    from ..envs.registration import env_table

    table = env_table()
    if spec == "all":
        return [k for k, v in table.items() if v["stage"] == "residual"]
    return [spec]


def _check_references(ids: list[str], reference: str) -> None:
    """Every named-variant reference the ids will load exists (a path was checked at parse)."""
    from ..envs.registration import env_table
    from ..references import VARIANTS, reference_path

    if reference not in VARIANTS:
        return
    table = env_table()
    for env_id in ids:
        task, hand = table[env_id]["task"], table[env_id]["hand"]
        tasks = [task] if task is not None else _all_tasks()
        for t in tasks:
            path = reference_path(t, hand, reference)
            if not path.is_file():
                raise UserError(
                    f"--reference {reference}", f"an existing reference file for {env_id} "
                    f"(make it with `v2p build --task {t} --hand {hand} --variant {reference}`)",
                    f"no such file {path}")


def _all_tasks() -> list[str]:
    from ..tasks import TASK_NAMES

    return list(TASK_NAMES)


def cmd_replay(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..envs.evaluate import evaluate_env, rows_to_markdown
    from ..io import write_json, write_text

    ids = _env_ids(args.env_id)
    if args.video is not None and len(ids) > 1:
        raise UserError("--video", "a single environment id", f"{args.env_id!r}")
    _check_references(ids, args.reference)
    outputs = [args.out.with_suffix(s) for s in (".md", ".csv", ".json")] if args.out else []
    refuse_existing(outputs + ([args.video] if args.video else []), args.force)
    rows = []
    for env_id in tqdm(ids, desc="replay", disable=len(ids) == 1):
        rows.append(evaluate_env(env_id, episodes=args.episodes, seed=args.seed,
                                 randomize=args.randomize, protocol=args.protocol,
                                 video=str(args.video) if args.video else None,
                                 reference=args.reference))
    table = rows_to_markdown(rows)
    print(table)
    if args.out:
        import csv
        import io

        md, csv_path, json_path = outputs
        write_text(md, table)
        write_json(json_path, [r.as_dict() for r in rows])
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(rows[0].as_dict()))
        writer.writeheader()
        for r in rows:
            writer.writerow({**r.as_dict(), "fail_reasons": json.dumps(r.fail_reasons)})
        write_text(csv_path, buf.getvalue())
        print(f"wrote {md}, .csv, .json")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "perception":
        return _bench_perception(args)
    from ..envs.bench import bench_env
    from ..io import write_json

    if args.out:
        refuse_existing([args.out], args.force)
    if args.task == "all":
        raise UserError("--task", "one task key for `bench env`", args.task)
    result = bench_env(args.task or "place_orange", args.hand, tuple(args.sizes), args.steps,
                       args.threads, gym_vector=not args.no_gym_vector)
    width = max(len(k) for k in result)
    for key, value in result.items():
        print(f"{key:<{width}}  {value:.3f}" if isinstance(value, float) else
              f"{key:<{width}}  {value}")
    if args.out:
        write_json(args.out, result)
    return 0


def _bench_perception(args: argparse.Namespace) -> int:
    """``v2p bench perception``: object tracking on the rendered task videos."""
    from ..io import write_json, write_text
    from ..synth.perception_bench import markdown, run
    from ..tasks import TASK_NAMES

    out = args.out or Path("benchmarks/results/perception_objects.json")
    if args.out:
        refuse_existing([out], args.force)
    tasks = list(TASK_NAMES) if args.task in (None, "all") else [args.task]

    def write(rows: list[dict]) -> None:
        write_json(out.with_suffix(".json"), {"rows": rows, "size": args.size, "seed": args.seed})
        write_text(out.with_suffix(".md"), markdown(rows))

    rows = run(tasks, args.cameras, args.depth, args.modes, tuple(args.size), args.seed,
               args.cache, on_row=write)
    print(markdown(rows))
    print(f"wrote {out.with_suffix('.md')}, .json")
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    from ..envs.registration import env_table

    rows = [{"id": k, "task": v["task"] or "(all)", "hand": v["hand"],
             "arm": v.get("arm", "-"), "stage": v["stage"],
             "action mode": v["action_mode"]} for k, v in env_table().items()
            if args.stage in (None, v["stage"])]
    print_table(rows, "Registered environments (gymnasium.make(id))")
    return 0


def add_parsers(sub: Any) -> None:
    """Register build, replay, bench and list on the ``v2p`` subparsers."""
    p = add_command(sub, "build", cmd_build, "build robot references for the environments")
    p.add_argument("--task", default="all", type=task_arg(), help="task key or 'all'")
    p.add_argument("--hand", default="all", type=hand_arg(), help="hand key or 'all'")
    p.add_argument("--variant", default="gt", type=variant_arg(extra=("paper",)),
                   help="gt (default: GT -> retarget -> C2) | "
                        "gt_no_c2 | full (what the environments load) | no_c1 | no_c2 | raw | "
                        "perceived (full on the demo perceived from the rendered video), "
                        "or paper (full, gt, gt_no_c2 for "
                        "every pair and the ablations for XHand)")
    p.add_argument("-o", "--output", type=output_dir, default=None,
                   help="trajectories root (default: shipped)")
    p.add_argument("--force", action="store_true", help="rebuild up-to-date references too")

    p = add_command(sub, "replay", cmd_replay, "zero-residual replay success table from frame 0")
    p.add_argument("env_id", type=env_id_arg,
                   help="e.g. V2P/PlaceOrange-XHand-v0, or 'all' (40 task ids)")
    p.add_argument("--episodes", type=positive_int, default=1,
                   help="episodes per id (deterministic without --randomize)")
    p.add_argument("--randomize", action="store_true", help="domain randomisation on")
    p.add_argument("--protocol", choices=("nominal", "robust"), default="nominal",
                   help="nominal: the paper's frame-0 episodes; robust: each episode's seed "
                        "(--seed + k) draws a small object offset/yaw, friction and mass")
    p.add_argument("--reference", default="full", type=variant_arg(allow_npz=True),
                   help="reference variant (default full: the paper's chain) or .npz path")
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--video", type=output_file, default=None,
                   help="mp4 of the first episode (single id)")
    p.add_argument("--out", type=output_file, default=None, help="write OUT.md, OUT.csv, OUT.json")
    p.add_argument("--force", action="store_true", help="overwrite existing --out/--video files")

    p = add_command(sub, "bench", cmd_bench,
                    "benchmarks: `v2p bench env`, `v2p bench perception`")
    p.add_argument("what", choices=["env", "perception"],
                   help="env: env steps/s; perception: object tracking on rendered videos")
    p.add_argument("--task", default=None, type=task_arg(),
                   help="task key (env: default place_orange; perception: default all)")
    p.add_argument("--hand", default="arti_mano", type=hand_arg(allow_all=False))
    p.add_argument("--sizes", type=positive_int, nargs="+", default=[8, 16])
    p.add_argument("--steps", type=positive_int, default=400)
    p.add_argument("--threads", type=positive_int, default=2)
    p.add_argument("--no-gym-vector", action="store_true",
                   help="skip gymnasium's Sync/AsyncVectorEnv")
    p.add_argument("--cameras", nargs="+", default=["static"], choices=["static", "ego"],
                   help="perception: camera rigs")
    p.add_argument("--depth", nargs="+", default=["clean", "noisy"], choices=["clean", "noisy"],
                   help="perception: depth conditions")
    p.add_argument("--modes", nargs="+", default=["icp", "tracks", "fusion"],
                   choices=["icp", "tracks", "fusion"], help="perception: trackers")
    p.add_argument("--size", nargs=2, type=positive_int, default=[320, 240],
                   metavar=("W", "H"), help="perception: video size")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="perception: noise seed")
    p.add_argument("--cache", type=Path, default=Path("out/bench/perception_videos"),
                   help="perception: rendered videos cache")
    p.add_argument("--out", type=output_file, default=None,
                   help="env: write the numbers as JSON; perception: OUT.md/.json (default "
                        "benchmarks/results/perception_objects)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")

    p = add_command(sub, "list", cmd_list, "table of the registered environment ids")
    p.add_argument("--stage", choices=["residual", "imitator"], default=None,
                   help="only this stage")
