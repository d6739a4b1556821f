"""Rebuild references from the shipped human demos and compare them bit for bit.

Copies ``trajectories/<task>/human_{gt,raw,refined}.npz`` into ``--out`` (default
``out/rebuild``), builds the requested (task, hand, variant) references there with the current
code (:func:`v2p_envs.pipeline.build_references`, ``force``), and compares ``qpos`` and
``target_qpos`` with the same files under ``--against`` (default: the shipped trajectories).
A refactor that must not change numbers passes with every row ``identical``.

    python benchmarks/bench_rebuild.py [--tasks ...] [--hands ...] [--variants ...]
        [--against DIR] [--out DIR]

Prints a Markdown table (max |difference| per array) and writes ``<out>/rebuild.json``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    from v2p_envs.demo import RobotDemo
    from v2p_envs.hands import HAND_NAMES
    from v2p_envs.io import write_json
    from v2p_envs.paths import data_dir
    from v2p_envs.pipeline import build_references, default_plan
    from v2p_envs.references import VARIANTS, reference_path
    from v2p_envs.tasks import TASK_NAMES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASK_NAMES), choices=TASK_NAMES)
    parser.add_argument("--hands", nargs="+", default=list(HAND_NAMES), choices=HAND_NAMES)
    parser.add_argument("--variants", nargs="+", default=None, choices=VARIANTS,
                        help="default: the paper plan (v2p build --variant paper)")
    parser.add_argument("--against", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=Path("out/rebuild"))
    args = parser.parse_args()
    shipped = data_dir("trajectories")
    against = args.against or shipped
    plan = [p for p in default_plan(args.tasks, args.hands)
            if args.variants is None or p[2] in args.variants]
    for task in args.tasks:
        (args.out / task).mkdir(parents=True, exist_ok=True)
        for name in ("human_gt.npz", "human_raw.npz", "human_refined.npz"):
            if (shipped / task / name).is_file():
                shutil.copy(shipped / task / name, args.out / task / name)
    start = time.perf_counter()
    build_references(plan, args.out, force=True)
    rows = []
    for task, hand, variant in plan:
        new = RobotDemo.load(reference_path(task, hand, variant, args.out))
        old = RobotDemo.load(reference_path(task, hand, variant, against))
        row = {"task": task, "hand": hand, "variant": variant}
        for name in ("qpos", "target_qpos"):
            a, b = getattr(new, name), getattr(old, name)
            if a is None or b is None:
                row[name] = 0.0 if a is None and b is None else float("inf")
            elif a.shape != b.shape:
                row[name] = float("inf")
            else:
                row[name] = float(abs(a - b).max())
        row["identical"] = row["qpos"] == 0.0 and row["target_qpos"] == 0.0
        rows.append(row)
    print(f"\n{len(plan)} references rebuilt in {time.perf_counter() - start:.0f} s, compared "
          f"with {against}\n")
    print("| task | hand | variant | max abs qpos | max abs target_qpos | identical |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['task']} | {r['hand']} | {r['variant']} | {r['qpos']:.3g} | "
              f"{r['target_qpos']:.3g} | {'yes' if r['identical'] else 'NO'} |")
    write_json(args.out / "rebuild.json", {"against": str(against), "rows": rows})
    print(f"\nidentical: {sum(r['identical'] for r in rows)} / {len(rows)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
