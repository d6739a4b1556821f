"""Environment throughput vs raw MuJoCo physics, per hand (``v2p bench env`` for one pair).

For each hand on one task (default PlaceOrange, every copy replaying the GT reference from frame 0
with autoreset, no randomisation): raw physics steps/s of the same model and substeps (Python
``mj_step`` loop, and ``mujoco.rollout`` over 16 copies on 2 threads), the single TrackingEnv
(ratio to raw one-thread, i.e. 1 / (1 + Python overhead)), the batched TrackingVectorEnv with
N = 8 and 16 (ratio to raw two-thread), and gymnasium's Sync/AsyncVectorEnv of N = 8 TrackingEnvs.
Targets (issue 5): vector env >= 0.8 x raw two-thread; single env Python overhead <= 30%.

Run: ``python benchmarks/bench_env.py [--hands xhand arti_mano] [--task place_orange]``.
Writes ``--out`` (default out/bench/env.json) atomically and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from v2p_envs.envs.bench import bench_env  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hands", nargs="+",
                        default=["xhand", "allegro", "inspire", "shadow", "arti_mano"])
    parser.add_argument("--task", default="place_orange")
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--no-gym-vector", action="store_true")
    parser.add_argument("--out", default="out/bench/env.json")
    args = parser.parse_args()
    rows = []
    for hand in args.hands:
        r = bench_env(args.task, hand, (8, 16), args.steps, 2, gym_vector=not args.no_gym_vector)
        rows.append(r)
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()}),
              flush=True)
    print("\n| hand | substeps | raw 1 thread (steps/s) | env (ctrl steps/s) | Python overhead "
          "| raw 2 threads | vector 8 | ratio | vector 16 | ratio | Sync 8 ratio | Async 8 ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        sync, asyn = (r.get(f"ratio_{k}_8_vs_raw_2threads") for k in ("sync", "async"))
        sync = "-" if sync is None else f"{sync:.2f}"
        asyn = "-" if asyn is None else f"{asyn:.2f}"
        print(f"| {r['hand']} | {r['substeps']} | {r['raw_1thread']:.0f} | {r['env_1']:.0f} | "
              f"{r['python_overhead_env_1']:.0%} | {r['raw_2threads']:.0f} | {r['vector_8']:.0f} | "
              f"{r['ratio_vector_8_vs_raw_2threads']:.2f} | {r['vector_16']:.0f} | "
              f"{r['ratio_vector_16_vs_raw_2threads']:.2f} | "
              f"{sync} | {asyn} |")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(json.dumps({"cpu_count": os.cpu_count(), "rows": rows}, indent=1))
    os.replace(tmp, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
