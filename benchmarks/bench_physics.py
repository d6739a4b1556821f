"""Physics presets: speed and behaviour of each, side by side with the baseline, in one run.

A preset is a set of overrides of the physics: ``physics_dt_s`` (the control step of 1/30 s is
split into ``round(1 / (30 dt))`` substeps) and any :class:`~v2p_envs.sim.scene.SceneConfig`
field (``noslip_iterations``, ``solver_iterations``, ``solver_tolerance``, ``ls_iterations``,
``cone``, ``impratio``, ``hand_self_collision``, ``disable`` = mjDSBL flags). It is applied
through ``CoreConfig(physics_dt_s=..., scene=SceneConfig(...))`` (environments) and
``ReplayConfig(physics_dt_s=..., scene=...)`` (the GT feasibility replay).

Speed (``--speed``; every preset measured in the same process, interleaved over ``--rounds``
rounds in a shuffled order; medians over the rounds, ratios = the median of each round's ratio
to the baseline of the same round, so they hold on a shared machine; ``baseline_again`` is the
baseline measured twice, i.e. the table's noise):

- ``raw``: ``mj_step``/s, one thread, Python loop over the zero-residual control sequence of the
  StackBlocks-XHand tracking scene (as ``v2p bench env``'s raw rate), and simulated seconds per
  wall second (``raw`` x timestep);
- ``env64``: env steps/s of ``TrackingVectorEnv(64, residual actions, base reference, DR and RSI
  as in training)`` with zero residual actions, ``--threads`` physics threads.

Behaviour (``--behaviour``; deterministic, so it may run on a busy machine): the zero-residual
replay from frame 0 of every ``full`` and ``gt`` reference (8 tasks x 5 hands, steps run and
success, as ``bench_references.py``) and the eight GT feasibility replays (``human_gt`` retargeted
to Arti-MANO, as ``synth.build.replay_check``). Results are cached per preset (by its overrides)
in ``<out>_behaviour.json``; tables compare each preset with the baseline and the shipped numbers
(``benchmarks/README.md``'s references table, ``trajectories/<task>/manifest.json``).

    python benchmarks/bench_physics.py --speed --behaviour [--presets baseline dt4_ns1 ...]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import re
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]

# name -> overrides (physics_dt_s, then SceneConfig fields). "baseline" is today's physics.
PRESETS: dict[str, dict[str, Any]] = {
    "baseline": {},
    "baseline_again": {},  # the baseline measured a second time: the speed table's noise
    "ns0": {"noslip_iterations": 0},
    "ns1": {"noslip_iterations": 1},
    "it20": {"solver_iterations": 20, "ls_iterations": 10},
    "tol6": {"solver_tolerance": 1e-6},
    "pyramidal": {"cone": "pyramidal"},
    "noself": {"hand_self_collision": False},
    "dt3": {"physics_dt_s": 1 / 300},
    "dt4": {"physics_dt_s": 0.004},
    "dt5": {"physics_dt_s": 0.005},
    "dt6": {"physics_dt_s": 1 / 150},
    "dt4_ns1": {"physics_dt_s": 0.004, "noslip_iterations": 1},
    "dt4_ns0": {"physics_dt_s": 0.004, "noslip_iterations": 0},
    "dt5_ns1": {"physics_dt_s": 0.005, "noslip_iterations": 1},
    "dt5_ns0": {"physics_dt_s": 0.005, "noslip_iterations": 0},
    "dt6_ns1": {"physics_dt_s": 1 / 150, "noslip_iterations": 1},
    "dt6_ns0": {"physics_dt_s": 1 / 150, "noslip_iterations": 0},
    "dt4_ns1_tol6": {"physics_dt_s": 0.004, "noslip_iterations": 1, "solver_tolerance": 1e-6},
    "dt4_ns1_it30": {"physics_dt_s": 0.004, "noslip_iterations": 1, "solver_iterations": 30,
                     "ls_iterations": 20},
    "sub13": {"physics_dt_s": 0.00256},  # 13 substeps of 2.56 ms
    "ns2": {"noslip_iterations": 2},
    "it20ls50": {"solver_iterations": 20},
    "ls20": {"ls_iterations": 20},
    "tol7": {"solver_tolerance": 1e-7},
    "tol10": {"solver_tolerance": 1e-10},  # more accurate than the baseline: the noise floor
    "noself_tol6": {"hand_self_collision": False, "solver_tolerance": 1e-6},
    "noself_tol7": {"hand_self_collision": False, "solver_tolerance": 1e-7},
    "noself_ns2": {"hand_self_collision": False, "noslip_iterations": 2},
    "noself_tol7_ns2": {"hand_self_collision": False, "solver_tolerance": 1e-7,
                        "noslip_iterations": 2},
}


def split(preset: dict[str, Any]) -> tuple[float, Any]:
    """(physics_dt_s, SceneConfig) of a preset."""
    from v2p_envs.sim.scene import SceneConfig

    over = dict(preset)
    dt = float(over.pop("physics_dt_s", 0.002))
    if "disable" in over:
        over["disable"] = tuple(over["disable"])
    return dt, replace(SceneConfig(), **over)


def core_options(preset: dict[str, Any]) -> dict[str, Any]:
    dt, scene = split(preset)
    return {"physics_dt_s": dt, "scene": scene}


# ---------------------------------------------------------------------------------- speed
def _speed_setup(preset: dict[str, Any], n_envs: int, threads: int) -> dict[str, Any]:
    import mujoco
    import numpy as np

    from v2p_envs.envs.bench import _episode_controls
    from v2p_envs.envs.tracking_env import TrackingEnv
    from v2p_envs.envs.vector_env import TrackingVectorEnv

    opts = core_options(preset)
    single = TrackingEnv("stack_blocks", "xhand", eval_mode=True, randomization=None,
                         n_threads=1, **opts)
    state, ctrls, sub = _episode_controls(single)
    model = single.core.model
    single.close()
    vec = TrackingVectorEnv(n_envs, "stack_blocks", "xhand", action_mode="residual",
                            n_threads=threads, **opts)
    vec.reset(seed=0)
    return {"model": model, "data": mujoco.MjData(model), "state": state, "ctrls": ctrls,
            "substeps": sub, "vec": vec, "zero": np.zeros((n_envs, model.nu), np.float32)}


def _raw_rate(s: dict[str, Any], min_s: float) -> float:
    import mujoco

    model, data, n, total = s["model"], s["data"], 0, 0.0
    while total < min_s:
        mujoco.mj_setState(model, data, s["state"], mujoco.mjtState.mjSTATE_INTEGRATION)
        t = time.perf_counter()
        for u in s["ctrls"]:
            data.ctrl[:] = u
            for _ in range(s["substeps"]):
                mujoco.mj_step(model, data)
        total += time.perf_counter() - t
        n += len(s["ctrls"]) * s["substeps"]
    return n / total


def _env_rate(s: dict[str, Any], steps: int) -> float:
    vec, zero = s["vec"], s["zero"]
    vec.step(zero)
    t = time.perf_counter()
    for _ in range(steps):
        vec.step(zero)
    return steps * vec.num_envs / (time.perf_counter() - t)


def measure_speed(names: list[str], rounds: int, env_steps: int, n_envs: int, threads: int,
                  raw_s: float) -> dict[str, dict[str, Any]]:
    """Per preset: median over the rounds of raw steps/s and env steps/s, and the median of the
    per-round ratios to the baseline measured in the same round (robust on a shared machine)."""
    from statistics import median

    setups = {n: _speed_setup(PRESETS[n], n_envs, threads) for n in names}
    runs: dict[str, dict[str, list[float]]] = {n: {"raw": [], "env": []} for n in names}
    for n in names:  # warm-up, not counted (the first preset measured was ~30% low without it)
        _raw_rate(setups[n], 0.2 * raw_s)
        _env_rate(setups[n], max(1, env_steps // 5))
    rng = random.Random(0)
    for r in range(rounds):
        order = list(names)
        rng.shuffle(order)  # interleaved, in a new order each round: a busy spell of the
        for n in order:  # machine (or the position in the round) favours no preset
            runs[n]["raw"].append(_raw_rate(setups[n], raw_s))
            runs[n]["env"].append(_env_rate(setups[n], env_steps))
        print(f"speed round {r + 1}/{rounds}: " + ", ".join(
            f"{n} {runs[n]['env'][-1]:.0f}" for n in names), flush=True)
    base = runs["baseline"]

    def ratio(n: str, key: str) -> float:
        return median(a / b for a, b in zip(runs[n][key], base[key], strict=True))

    out = {}
    for n in names:
        s = setups[n]
        dt = float(s["model"].opt.timestep)
        raw, env = median(runs[n]["raw"]), median(runs[n]["env"])
        out[n] = {"timestep_s": dt, "substeps": s["substeps"], "raw_steps_s": raw,
                  "sim_s_per_wall_s": raw * dt, f"env{n_envs}_steps_s": env,
                  "raw_ratio": ratio(n, "raw"), "env_ratio": ratio(n, "env"),
                  "rounds": runs[n]}
        out[n]["sim_ratio"] = out[n]["raw_ratio"] * dt / float(setups["baseline"]["model"]
                                                                 .opt.timestep)
        s["vec"].close()
    return out


# ---------------------------------------------------------------------------------- behaviour
def _pairs() -> list[tuple[str, str]]:
    from v2p_envs.hands import HAND_NAMES
    from v2p_envs.tasks import TASK_NAMES

    return [(t, h) for t in TASK_NAMES for h in HAND_NAMES]


def replay_rows(preset: dict[str, Any], variants: tuple[str, ...] = ("full", "gt")
                ) -> dict[str, dict[str, Any]]:
    from v2p_envs.envs.evaluate import evaluate_env
    from v2p_envs.envs.registration import HAND_ENV_NAMES
    from v2p_envs.references import reference_path
    from v2p_envs.tasks import get_task

    opts = core_options(preset)
    rows = {}
    for task, hand in _pairs():
        for v in variants:
            path = reference_path(task, hand, v)
            row = evaluate_env(get_task(task).env_id(HAND_ENV_NAMES[hand]), reference=str(path),
                               **opts)
            rows[f"{task}/{hand}/{v}"] = {"frames": row.mean_frames, "of": row.reference_frames,
                                          "success": bool(row.successes),
                                          "fail": sorted(row.fail_reasons)}
    return rows


_ROBOTS: dict[str, Any] = {}


def feasibility_rows(preset: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """GT feasibility replays (``replay_check(gt, gt)``); the retargeting is done once per task."""
    from v2p_envs.demo import HumanDemo
    from v2p_envs.sim.replay import ReplayConfig, replay
    from v2p_envs.squeeze import SQUEEZE_DEPTH_M as SQUEEZE_M
    from v2p_envs.squeeze import squeezed
    from v2p_envs.tasks import TASK_NAMES, get_task

    dt, scene = split(preset)
    cfg = ReplayConfig(physics_dt_s=dt, scene=scene)
    rows = {}
    for task in TASK_NAMES:
        gt = HumanDemo.load(ROOT / "trajectories" / get_task(task).name / "human_gt.npz")
        if task not in _ROBOTS:
            from v2p_envs.retarget import Retargeter

            target = squeezed(gt.replace(contact=gt.contact), SQUEEZE_M)
            _ROBOTS[task] = Retargeter("arti_mano", side=gt.side)(target)
        res = replay(_ROBOTS[task], cfg, object_reference=gt.object_pose)
        first = res.first_failure
        rows[task] = {"success": res.success, "max_pos_error_m": float(res.pos_error_m.max()),
                      "max_rot_error_rad": float(res.rot_error_rad.max()),
                      "frames": len(res.pos_error_m) if first is None else first,
                      "of": len(res.pos_error_m)}
    return rows


def measure_behaviour(names: list[str], cache_path: Path, fresh: bool) -> dict[str, Any]:
    cache = json.loads(cache_path.read_text()) if cache_path.is_file() and not fresh else {}
    for n in names:
        key = json.dumps(PRESETS[n], sort_keys=True)
        if n in cache and cache[n].get("key") == key:
            continue
        t = time.perf_counter()
        cache[n] = {"key": key, "replays": replay_rows(PRESETS[n]),
                    "feasibility": feasibility_rows(PRESETS[n])}
        cache[n]["time_s"] = time.perf_counter() - t
        cache_path.parent.mkdir(parents=True, exist_ok=True)
        cache_path.write_text(json.dumps(cache, indent=1))
        print(f"behaviour {n}: {cache[n]['time_s']:.0f} s", flush=True)
    return cache


def shipped() -> dict[str, Any]:
    """Shipped numbers: README's references table (gt, full columns) and the manifests."""
    from v2p_envs.tasks import TASK_NAMES, get_task

    text = (ROOT / "benchmarks" / "README.md").read_text()
    sec = text[text.index("## `bench_references.py`"):]
    head = next(line for line in sec.splitlines() if line.startswith("| task | hand |"))
    cols = [c.strip() for c in head.strip("|").split("|")]
    reps = {}
    for line in sec.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) != len(cols) or cells[0] not in TASK_NAMES:
            continue
        for v in ("gt", "full"):
            m = re.match(r"(\d+)/(\d+)( ok)?", cells[cols.index(v)])
            if m:
                reps[f"{cells[0]}/{cells[1]}/{v}"] = {"frames": int(m[1]), "of": int(m[2]),
                                                      "success": bool(m[3])}
    feas = {}
    for task in TASK_NAMES:
        man = json.loads((ROOT / "trajectories" / get_task(task).name / "manifest.json"
                          ).read_text())["replay_gt_arti_mano"]
        feas[task] = {"success": bool(man["success"]), "max_pos_error_m": man["max_pos_error_m"]}
    return {"replays": reps, "feasibility": feas}


def compare(rows: dict[str, Any], base: dict[str, Any]) -> dict[str, Any]:
    """Successes per variant, frame differences vs ``base`` and the pairs that changed."""
    out: dict[str, Any] = {}
    for v in ("full", "gt"):
        keys = [k for k in rows["replays"] if k.endswith(f"/{v}")]
        out[f"success_{v}"] = sum(rows["replays"][k]["success"] for k in keys)
    out["success_feasibility"] = sum(r["success"] for r in rows["feasibility"].values())
    diffs, changed, lost, gained = [], [], [], []
    for k, r in rows["replays"].items():
        b = base["replays"].get(k)
        if b is None:
            continue
        d = r["frames"] - b["frames"]
        diffs.append(d)
        if d:
            changed.append(f"{k} {b['frames']:.0f}->{r['frames']:.0f}")
        if b["success"] and not r["success"]:
            lost.append(k)
        if r["success"] and not b["success"]:
            gained.append(k)
    for task, r in rows["feasibility"].items():
        b = base["feasibility"].get(task)
        if b is not None and b["success"] and not r["success"]:
            lost.append(f"{task}/feasibility")
    out.update({"max_abs_diff": max(map(abs, diffs)) if diffs else 0,
                "mean_abs_diff": sum(map(abs, diffs)) / len(diffs) if diffs else 0.0,
                "mean_diff": sum(diffs) / len(diffs) if diffs else 0.0,
                "n_changed": len(changed), "changed": changed, "lost": lost, "gained": gained,
                "worse_by_more_than_3": sum(d < -3 for d in diffs)})
    return out


def markdown(speed: dict[str, Any] | None, behaviour: dict[str, Any] | None,
             names: list[str], n_envs: int, threads: int) -> str:
    lines: list[str] = []
    if speed:
        b = speed.get("baseline")
        lines += [f"Speed (StackBlocks-XHand; raw: one thread; env: {n_envs} envs, "
                  f"{threads} physics thread(s); medians over the rounds; ratios: median of "
                  "the per-round ratios to the baseline):", "",
                  "| preset | dt (ms) | substeps | raw mj_step/s | sim s / wall s | "
                  f"env{n_envs} steps/s | raw x | sim x | env x |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for n in names:
            s = speed.get(n)
            if s is None:
                continue
            env = s[f"env{n_envs}_steps_s"]
            ratio = (f"{s['raw_ratio']:.2f} | {s['sim_ratio']:.2f} | {s['env_ratio']:.2f}"
                     if b else "- | - | -")
            lines.append(f"| {n} | {1e3 * s['timestep_s']:.3f} | {s['substeps']} | "
                         f"{s['raw_steps_s']:.0f} | {s['sim_s_per_wall_s']:.1f} | {env:.0f} | "
                         f"{ratio} |")
        lines.append("")
    if behaviour:
        ship = shipped()
        base = behaviour.get("baseline")
        lines += ["Behaviour (successes full /40, gt /40, GT feasibility /8; frame differences "
                  "per pair vs baseline over the 80 replays):", "",
                  "| preset | full | gt | feasibility | max abs d | mean abs d | mean d | "
                  "pairs changed | worse by > 3 | lost | gained |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        rows = [("shipped", ship)] + [(n, behaviour[n]) for n in names if n in behaviour]
        for n, r in rows:
            c = compare(r, base or ship)
            full_ = c["success_full"]
            lines.append(f"| {n} | {full_} | {c['success_gt']} | {c['success_feasibility']} | "
                         f"{c['max_abs_diff']:.0f} | {c['mean_abs_diff']:.1f} | "
                         f"{c['mean_diff']:+.1f} | {c['n_changed']} | "
                         f"{c['worse_by_more_than_3']} | "
                         f"{', '.join(c['lost']) or '-'} | {', '.join(c['gained']) or '-'} |")
        lines.append("")
        shown = [n for n in names if n in behaviour]
        lines += ["Steps run per pair (shipped | " + " | ".join(shown) + "):", "",
                  "| pair | shipped | " + " | ".join(shown) + " |",
                  "|---|---|" + "---|" * len(shown)]
        keys = list(ship["replays"]) or list(next(iter(behaviour.values()))["replays"])
        for k in sorted(keys, key=lambda x: (x.rsplit("/", 1)[1], x)):
            def cell(r: dict[str, Any] | None) -> str:
                if r is None:
                    return ""
                return f"{r['frames']:.0f}{' ok' if r['success'] else ''}"
            lines.append(f"| {k} | {cell(ship['replays'].get(k))} | " + " | ".join(
                cell(behaviour[n]["replays"].get(k)) for n in shown) + " |")
        lines += ["", "GT feasibility (max position error mm, ok = success):", "",
                  "| task | shipped | " + " | ".join(shown) + " |",
                  "|---|---|" + "---|" * len(shown)]
        for task, r in ship["feasibility"].items():
            def fcell(x: dict[str, Any]) -> str:
                return f"{1e3 * x['max_pos_error_m']:.1f}{' ok' if x['success'] else ''}"
            lines.append(f"| {task} | {fcell(r)} | " + " | ".join(
                fcell(behaviour[n]["feasibility"][task]) for n in shown) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", nargs="*", default=list(PRESETS))
    p.add_argument("--speed", action="store_true")
    p.add_argument("--behaviour", action="store_true")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--env-steps", type=int, default=150, help="vector steps per round")
    p.add_argument("--raw-s", type=float, default=1.0, help="seconds of raw stepping per round")
    p.add_argument("--n-envs", type=int, default=64)
    p.add_argument("--threads", type=int, default=1, help="physics threads of the vector env")
    p.add_argument("--out", default="out/bench/physics")
    p.add_argument("--fresh", action="store_true", help="ignore cached behaviour results")
    args = p.parse_args()
    names = list(dict.fromkeys(["baseline", *args.presets]))
    unknown = [n for n in names if n not in PRESETS]
    if unknown:
        raise SystemExit(f"unknown preset(s) {unknown}; known: {list(PRESETS)}")
    out = Path(args.out)
    speed = behaviour = None
    if args.behaviour:
        behaviour = measure_behaviour(names, out.with_name(out.name + "_behaviour.json"),
                                      args.fresh)
    if args.speed:
        speed = measure_speed(names, args.rounds, args.env_steps, args.n_envs, args.threads,
                              args.raw_s)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.with_name(out.name + "_speed.json").write_text(json.dumps(
            {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                         "load": os.getloadavg()}, "threads": args.threads,
             "n_envs": args.n_envs, "presets": {n: PRESETS[n] for n in names},
             "speed": speed}, indent=1))
    table = markdown(speed, behaviour, names, args.n_envs, args.threads)
    print(table)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(table)


if __name__ == "__main__":
    main()
