"""Arm-mounted XHand envs (``V2P/<Task>-UR5e-XHand-v0``) beside the floating-hand ones.

Two measurements, both on the zero-residual policy (the reference replay's actions):

* **replay**: per task, one evaluation episode from frame 0 (no randomisation, evaluation
  thresholds) of ``V2P/<Task>-XHand-v0`` and of ``V2P/<Task>-UR5e-XHand-v0`` (per ``--adapters``
  and ``--controls``: joint servos, hand impedance) on the same reference (``--variant``):
  success and the frame the episode ended at (the last frame on success), with the
  termination reasons;
* **speed** (``--speed-task``): control steps/s of one env (the replay with autoreset) and of
  the batched vector env (16 copies, 2 threads), floating vs arm, in interleaved rounds (medians
  and per-round ratios to the floating hand: robust to a machine shared with other work), with
  the raw physics rate of each model (Python ``mj_step`` loop) for scale.

Run: ``python benchmarks/bench_arm_env.py [--variant gt] [--adapters xhand xhand_back]``.
Writes ``--out`` (default out/bench/arm_env_<variant>.json) and prints Markdown tables. The
IK behind each arm env runs at make time (2-3 s a reference).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from v2p_envs.envs.bench import _time_single, _time_vector, raw_rates  # noqa: E402
from v2p_envs.envs.tracking_env import TrackingEnv  # noqa: E402
from v2p_envs.envs.vector_env import TrackingVectorEnv  # noqa: E402
from v2p_envs.tasks import TASK_NAMES  # noqa: E402


def replay_episode(env: TrackingEnv) -> dict:
    """The zero-residual episode from frame 0: success, end frame, last frame, reasons."""
    env.reset(seed=0, options={"eval": True})
    while True:
        *_, term, trunc, info = env.step(env.reference_action())
        if term or trunc:
            break
    return {"success": bool(info["success"]), "frame": int(info["frame"]),
            "last": int(env.core.bank.length[0]) - 1, "reasons": info.get("fail_reasons", [])}


def speed(task: str, variant: str, adapter: str | None, steps: int,
          controls: list[str], rounds: int = 5) -> list[dict]:
    """Steps/s of each robot's single env and 16-copy vector env, measured in ``rounds``
    interleaved rounds (a machine shared with other work drifts: each round times every robot
    back to back, the medians and the per-round ratios to the floating hand are reported)."""
    robots = [(None, None), *(("ur5e", c) for c in controls)]
    envs, vecs, raw = [], [], []
    for arm, control in robots:
        kw = {"arm": arm, "adapter": adapter, "arm_control": control} if arm else {}
        env = TrackingEnv(task, "xhand", reference=variant, eval_mode=True, randomization=None,
                          **kw)
        # raw physics replays the recorded controls only: an impedance's mocap target would
        # stay put, so that rate would not be the same motion
        raw.append(float("nan") if control == "impedance" else raw_rates(env, 16, 2)[
            "raw_1thread"])
        envs.append(env)
        vecs.append(TrackingVectorEnv(16, task, "xhand", reference=variant, eval_mode=True,
                                      randomization=None, n_threads=2, **kw))
    single = np.zeros((rounds, len(robots)))
    vector = np.zeros((rounds, len(robots)))
    overhead = np.zeros((rounds, len(robots)))
    for r in range(rounds):
        for k in range(len(robots)):
            single[r, k], overhead[r, k] = _time_single(envs[k], steps)
            vector[r, k] = _time_vector(vecs[k], max(1, steps // 4),
                                        lambda v: v.core.reference_action())
    for e in envs + vecs:
        e.close()
    rows = []
    for k, (arm, control) in enumerate(robots):
        rows.append({"robot": f"UR5e + XHand ({control})" if arm else "floating XHand",
                     "task": task, "substeps": envs[k].core.substeps, "raw_1thread": raw[k],
                     "env_1": float(np.median(single[:, k])),
                     "env_1_vs_floating": float(np.median(single[:, k] / single[:, 0])),
                     "python_overhead_env_1": float(np.median(overhead[:, k])),
                     "vector_16": float(np.median(vector[:, k])),
                     "vector_16_vs_floating": float(np.median(vector[:, k] / vector[:, 0])),
                     "rounds": rounds})
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", default="full", help="reference variant (full, gt, ...)")
    parser.add_argument("--adapters", nargs="+", default=["xhand"],
                        help="arm adapters to run (xhand = inline, xhand_back)")
    parser.add_argument("--controls", nargs="+", default=["joint", "impedance"],
                        help="arm controls to run (joint servos, hand impedance)")
    parser.add_argument("--tasks", nargs="*", default=list(TASK_NAMES))
    parser.add_argument("--speed-task", default="place_orange", help="'' skips the speed part")
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    table = []
    for task in args.tasks:
        row = {"task": task}
        env = TrackingEnv(task, "xhand", reference=args.variant, randomization=None)
        row["floating"] = replay_episode(env)
        env.close()
        for adapter in args.adapters:
            for control in args.controls:
                t0 = time.perf_counter()
                env = TrackingEnv(task, "xhand", reference=args.variant, randomization=None,
                                  arm="ur5e", adapter=adapter, arm_control=control)
                row[f"make_s_{adapter}_{control}"] = time.perf_counter() - t0
                row[f"{adapter}_{control}"] = replay_episode(env)
                env.close()
        table.append(row)
        print(json.dumps(row), flush=True)

    def cell(r: dict) -> str:
        end = f"{r['frame']}/{r['last']}"
        return f"{end} ok" if r["success"] else f"{end} ({', '.join(r['reasons'])})"

    print(f"\nZero-residual replay from frame 0, variant {args.variant}: end frame / last frame")
    cols = [f"{a}_{c}" for a in args.adapters for c in args.controls]
    print("| task | floating XHand | " + " | ".join(f"UR5e {c}" for c in cols) + " |")
    print("|---|---|" + "---|" * len(cols))
    for r in table:
        print(f"| {r['task']} | {cell(r['floating'])} | "
              + " | ".join(cell(r[c]) for c in cols) + " |")
    for key in ["floating", *cols] if table else []:
        n = sum(r[key]["success"] for r in table)
        print(f"{key}: {n}/{len(table)} successes")
    speeds = speed(args.speed_task, args.variant, args.adapters[0], args.steps,
                   args.controls) if args.speed_task else []
    if speeds:
        print(f"\nSpeed ({args.speed_task}, {os.cpu_count()} CPUs; control steps/s)")
        print("| robot | substeps | raw mj_step 1 thread (physics steps/s) | env | vs floating "
              "| Python overhead | vector 16 (2 threads) | vs floating |")
        print("|---|---|---|---|---|---|---|---|")
        for s in speeds:
            print(f"| {s['robot']} | {s['substeps']} | {s['raw_1thread']:.0f} | {s['env_1']:.0f} "
                  f"| {s['env_1_vs_floating']:.2f} | {s['python_overhead_env_1']:.0%} "
                  f"| {s['vector_16']:.0f} | {s['vector_16_vs_floating']:.2f} |")
    out = Path(args.out or f"out/bench/arm_env_{args.variant}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(json.dumps({"cpu_count": os.cpu_count(), "variant": args.variant,
                               "replay": table, "speed": speeds}, indent=1))
    os.replace(tmp, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
