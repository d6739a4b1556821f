"""GT feasibility of the bimanual tasks: synthesize each task's GT pair, retarget both hands to
Arti-MANO and replay them together (2 cm / 30 degrees on every manipulated object, every frame).

Run: ``python benchmarks/bench_bimanual_feasibility.py [--task lift_box ...] [--seed 0]``.
Prints a table; writes ``--out`` (default out/bench/bimanual_feasibility.json) atomically and,
with ``--save DIR`` (e.g. ``trajectories``), each GT pair as ``DIR/<task>/human_gt.npz``
(``v2p.bimanual_human/1``) with a ``manifest.json`` (seed, frames, grasps, feasibility).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from v2p_envs.bimanual_tasks import BIMANUAL_TASK_NAMES  # noqa: E402
from v2p_envs.io import write_json  # noqa: E402
from v2p_envs.synth.bimanual_gt import build_bimanual_gt, feasibility  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", nargs="*", default=list(BIMANUAL_TASK_NAMES))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="out/bench/bimanual_feasibility.json")
    parser.add_argument("--save", default=None)
    args = parser.parse_args(argv)
    rows = {}
    print("| task | frames | object | max pos error (mm) | max rot error (deg) | success |")
    print("|---|---|---|---|---|---|")
    for task in args.task:
        start = time.perf_counter()
        rng = np.random.default_rng([args.seed, BIMANUAL_TASK_NAMES.index(task)])
        gt = build_bimanual_gt(task, rng)
        synth_s = time.perf_counter() - start
        result = feasibility(gt)
        result |= {"n_frames": gt.n_frames, "synth_s": round(synth_s, 1),
                   "replay_s": round(time.perf_counter() - start - synth_s, 1)}
        rows[task] = result
        if args.save:
            folder = Path(args.save) / task
            gt.save(folder / "human_gt.npz")
            write_json(folder / "manifest.json", {
                "task": task, "seed": args.seed, "fps": gt.fps, "n_frames": gt.n_frames,
                "schema": gt.schema, "files": {"human_gt": "human_gt.npz"},
                "grasp": {s: gt.hand(s).history[0] for s in ("right", "left")},
                "replay_gt_arti_mano": result})
        for name, r in result.items():
            if isinstance(r, dict) and "max_pos_error_m" in r:
                print(f"| {task} | {gt.n_frames} | {name} | {1000 * r['max_pos_error_m']:.1f} | "
                      f"{math.degrees(r['max_rot_error_rad']):.1f} | {result['success']} "
                      f"(first failure {r['first_failure_frame']}) |", flush=True)
    write_json(args.out, {"seed": args.seed, "tasks": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
