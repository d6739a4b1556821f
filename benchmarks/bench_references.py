"""Zero-residual replay of every shipped reference variant, per task and hand.

For each (task, hand) and each variant file present in ``trajectories/<task>/`` (``gt_no_c2``,
``gt``, ``full``, and XHand's ablations ``raw``, ``no_c1``, ``no_c2``; see
``v2p_envs/references.py``) the residual env replays the reference from frame 0 with a zero
residual (deterministic: one episode). The table gives steps run / of and success per variant,
the stable contact-frame fraction after C2 where C2 ran, and a summary per variant: successes,
mean fraction of the reference replayed, mean stable fraction. Writes
``out/bench/references.{json,md}``.

    python benchmarks/bench_references.py [--tasks ...] [--hands ...] [--variants ...]
        [--merge out/bench/references.json]

``--merge``: keep the rows of an earlier run that this run does not replay (after rebuilding
part of the references, replay only those and merge; the replay is deterministic).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

VARIANTS = ("gt_no_c2", "gt", "raw", "no_c1", "no_c2", "full")


def run(tasks: list[str], hands: list[str], variants: list[str]) -> list[dict]:
    from tqdm.auto import tqdm

    from v2p_envs.demo import RobotDemo
    from v2p_envs.envs.evaluate import evaluate_env
    from v2p_envs.envs.registration import HAND_ENV_NAMES
    from v2p_envs.references import reference_path
    from v2p_envs.tasks import get_task

    jobs = [(t, h, v) for t in tasks for h in hands for v in variants
            if reference_path(t, h, v).is_file()]
    rows = []
    for task, hand, variant in tqdm(jobs, desc="replays"):
        path = reference_path(task, hand, variant)
        quality = RobotDemo.load(path).quality.get("physical", {})
        row = evaluate_env(get_task(task).env_id(HAND_ENV_NAMES[hand]), reference=str(path))
        rows.append({"task": task, "hand": hand, "variant": variant,
                     "stable_fraction": quality.get("stable_fraction_after"),
                     "c2_time_s": quality.get("time_s"), **row.as_dict()})
    return rows


def summary(rows: list[dict]) -> dict[str, dict]:
    out = {}
    for v in VARIANTS:
        sel = [r for r in rows if r["variant"] == v]
        if not sel:
            continue
        stable = [r["stable_fraction"] for r in sel if r["stable_fraction"] is not None]
        out[v] = {"pairs": len(sel), "successes": sum(r["successes"] for r in sel),
                  "replayed_fraction": sum(r["mean_frames"] / r["reference_frames"]
                                           for r in sel) / len(sel),
                  "stable_fraction": sum(stable) / len(stable) if stable else None,
                  "stable_ge_95": sum(s >= 0.95 for s in stable) if stable else None}
    return out


def markdown(rows: list[dict]) -> str:
    present = [v for v in VARIANTS if any(r["variant"] == v for r in rows)]
    pairs = list(dict.fromkeys((r["task"], r["hand"]) for r in rows))  # first-seen order
    by = {(r["task"], r["hand"], r["variant"]): r for r in rows}
    head = "| task | hand | " + " | ".join(present) + " |\n"
    head += "|---|---|" + "---|" * len(present) + "\n"
    lines = []
    for task, hand in pairs:
        cells = []
        for v in present:
            r = by.get((task, hand, v))
            if r is None:
                cells.append("")
                continue
            ok = " ok" if r["successes"] else ""
            st = "" if r["stable_fraction"] is None else f" ({r['stable_fraction']:.0%})"
            cells.append(f"{r['mean_frames']:.0f}/{r['reference_frames']:.0f}{ok}{st}")
        lines.append(f"| {task} | {hand} | " + " | ".join(cells) + " |")
    s = summary(rows)
    tail = ["", "| variant | pairs | successes | replayed fraction | mean stable | pairs >= 95% "
            "stable |", "|---|---|---|---|---|---|"]
    for v, d in s.items():
        st = "-" if d["stable_fraction"] is None else f"{d['stable_fraction']:.0%}"
        ge = "-" if d["stable_ge_95"] is None else str(d["stable_ge_95"])
        tail.append(f"| {v} | {d['pairs']} | {d['successes']} | {d['replayed_fraction']:.0%} "
                    f"| {st} | {ge} |")
    return head + "\n".join(lines) + "\n" + "\n".join(tail) + "\n"


def main() -> None:
    from v2p_envs.hands import HAND_NAMES
    from v2p_envs.tasks import TASK_NAMES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=list(TASK_NAMES))
    parser.add_argument("--hands", nargs="*", default=list(HAND_NAMES))
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS))
    parser.add_argument("--out", default="out/bench/references")
    parser.add_argument("--merge", default=None, help="earlier references.json to update")
    args = parser.parse_args()
    rows = run(args.tasks, args.hands, args.variants)
    if args.merge:
        key = lambda r: (r["task"], r["hand"], r["variant"])  # noqa: E731
        fresh = {key(r): r for r in rows}
        old = json.loads(Path(args.merge).read_text())["rows"]
        rows = [fresh.pop(key(r), r) for r in old] + list(fresh.values())
    table = markdown(rows)
    print(table)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    machine = {"platform": platform.platform(), "cpus": os.cpu_count()}
    out.with_suffix(".json").write_text(json.dumps(
        {"machine": machine, "rows": rows, "summary": summary(rows)}, indent=2))
    out.with_suffix(".md").write_text(table)
    print(f"wrote {out}.md / .json")


if __name__ == "__main__":
    main()
