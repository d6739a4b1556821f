"""Benchmark of the geometric refinement (C1) over the eight shipped tasks: raw -> refined vs GT.

``python benchmarks/bench_geometric.py [--tasks ...] [--out out/bench/geometric.json]``

Refines each ``trajectories/<task>/human_raw.npz`` with the default ``GeometricConfig`` (timed,
single torch thread as the library runs it), scores raw and refined against ``human_gt.npz``
with :func:`v2p_envs.refine.report.task_report` and prints the before -> after table with the
targets: max penetration <= 3 mm, mean tip-surface distance in contact frames <= 3 mm,
hand-object relative error reduced >= 50 %, <= 10 s per 300 frames.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

from v2p_envs.demo import HumanDemo
from v2p_envs.io import file_sha256
from v2p_envs.paths import data_dir
from v2p_envs.refine import refine_geometric
from v2p_envs.refine.report import check_targets, markdown_table, task_report
from v2p_envs.tasks import TASK_NAMES


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=list(TASK_NAMES))
    parser.add_argument("--out", default="out/bench/geometric.json")
    args = parser.parse_args()
    root = data_dir("trajectories")
    rows = []
    for task in args.tasks:
        raw_path = root / task / "human_raw.npz"
        raw, gt = HumanDemo.load(raw_path), HumanDemo.load(root / task / "human_gt.npz")
        res = refine_geometric(raw, raw_file_sha256=file_sha256(raw_path))
        row = task_report(raw, res.demo, gt, res.contact, res.info)
        row["time_per_300_frames_s"] = row["time_s"] * 300.0 / row["n_frames"]
        row["targets_met"] = check_targets(row)
        rows.append(row)
        print(f"{task}: {row['time_s']:.1f} s, rel err {row['raw']['hand_object_rel_err_mm']:.1f}"
              f" -> {row['refined']['hand_object_rel_err_mm']:.1f} mm", flush=True)
    print(markdown_table(rows))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    machine = {"platform": platform.platform(), "cpus": os.cpu_count(),
               "load_avg": os.getloadavg()}
    out.write_text(json.dumps({"machine": machine, "tasks": rows}, indent=2, default=str))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
