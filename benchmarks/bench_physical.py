"""C2 benchmark: stability, table clearance, time and zero-residual replay, per task and hand.

For every (task, hand) the shipped reference without C2 (``<hand>_gt_no_c2.npz`` if present,
else ``<hand>_gt.npz`` made before C2) is refined by :func:`v2p_envs.refine.physical
.refine_physical`; the table gives the stable contact frames before/after (two-phase check, see
``v2p_envs/refine/stability.py``), the deepest hand link below the table top before/after, the
force-closure keyframes, the time of C2, and the zero-residual replay from frame 0 of both
references (steps run of the reference's, success). Writes ``out/bench/physical.{json,md}``.

    python benchmarks/bench_physical.py [--tasks ...] [--hands ...] [--out out/bench/physical]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny solves: BLAS threads only cost


def _source(task: str, hand: str) -> Path:
    from v2p_envs.references import reference_path

    no_c2 = reference_path(task, hand, "gt_no_c2")
    return no_c2 if no_c2.is_file() else reference_path(task, hand, "gt")


def run(tasks: list[str], hands: list[str]) -> list[dict]:
    from tqdm.auto import tqdm

    from v2p_envs.demo import RobotDemo
    from v2p_envs.envs.evaluate import evaluate_env
    from v2p_envs.envs.registration import HAND_ENV_NAMES
    from v2p_envs.refine.physical import refine_physical
    from v2p_envs.tasks import get_task

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for task in tqdm(tasks, desc="tasks"):
            for hand in hands:
                src = _source(task, hand)
                robot = RobotDemo.load(src)
                t = time.perf_counter()
                refined = refine_physical(robot)
                elapsed = time.perf_counter() - t
                path = refined.save(Path(tmp) / f"{task}_{hand}.npz")
                env_id = get_task(task).env_id(HAND_ENV_NAMES[hand])
                before = evaluate_env(env_id, reference=str(src))
                after = evaluate_env(env_id, reference=str(path))
                q = refined.quality["physical"]
                rows.append({"task": task, "hand": hand, "source": src.name, "time_s": elapsed,
                             **q, "replay_before": before.as_dict(),
                             "replay_after": after.as_dict()})
    return rows


def markdown(rows: list[dict]) -> str:
    head = ("| task | hand | contact frames | stable before -> after | table mm before -> after "
            "| keyframes (runs kept/reverted/abandoned) | C2 s "
            "| replay steps before -> after / of | replay success before -> after |\n"
            "|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        a, b = r["replay_before"], r["replay_after"]
        lines.append(
            f"| {r['task']} | {r['hand']} | {r['contact_frames']} | "
            f"{r['stable_fraction_before']:.0%} -> {r['stable_fraction_after']:.0%} | "
            f"{1000 * r['max_table_penetration_before_m']:.0f} -> "
            f"{1000 * r['max_table_penetration_after_m']:.1f} | {r['keyframes']} "
            f"({r.get('runs_repaired', 0)}/{r.get('runs_reverted', 0)}/"
            f"{r.get('runs_abandoned', 0)}) | {r['time_s']:.0f} | "
            f"{a['mean_frames']:.0f} -> {b['mean_frames']:.0f} / {a['reference_frames']:.0f} | "
            f"{a['successes']} -> {b['successes']} |")
    n = max(len(rows), 1)
    sb = sum(r["replay_before"]["successes"] for r in rows)
    sa = sum(r["replay_after"]["successes"] for r in rows)
    fb = sum(r["replay_before"]["mean_frames"] / r["replay_before"]["reference_frames"]
             for r in rows) / n
    fa = sum(r["replay_after"]["mean_frames"] / r["replay_after"]["reference_frames"]
             for r in rows) / n
    st_b = sum(r["stable_fraction_before"] for r in rows) / n
    st_a = sum(r["stable_fraction_after"] for r in rows) / n
    summary = (f"\nMean over {len(rows)} pairs: stable {st_b:.0%} -> {st_a:.0%}; replay "
               f"successes {sb} -> {sa}; fraction of the reference replayed {fb:.0%} -> {fa:.0%}; "
               f"C2 time mean {sum(r['time_s'] for r in rows) / n:.0f} s, max "
               f"{max((r['time_s'] for r in rows), default=0):.0f} s.\n")
    return head + "\n".join(lines) + "\n" + summary


def main() -> None:
    from v2p_envs.hands import HAND_NAMES
    from v2p_envs.tasks import TASK_NAMES

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=list(TASK_NAMES))
    p.add_argument("--hands", nargs="+", default=list(HAND_NAMES))
    p.add_argument("--out", default="out/bench/physical")
    args = p.parse_args()
    rows = run(args.tasks, args.hands)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"machine": platform.platform(), "cpus": os.cpu_count(),
            "load_1min": os.getloadavg()[0]}
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    text = markdown(rows)
    out.with_suffix(".md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
