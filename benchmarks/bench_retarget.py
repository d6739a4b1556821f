"""Retargeting speed and quality: our batched LM retargeter vs a per-frame scipy SLSQP baseline.

For every hand, on a ``random_hand_motion`` sequence (ground-truth HumanDemo) and on its
``detector_track`` (wrist-centred noisy keypoints with glitches, the keypoints-only input path):

* ours: frames/s of the first call (new ``Retargeter``, set-up included) and warm (median of 3
  further calls), fingertip error (``RobotDemo.quality["retarget"]["tip_error_mm"]``: against
  ``Retargeter.targets``, in the corrected root frame; mean of the per-finger means, and max),
  joint-limit and coupling violations (counts of (frame, joint) entries), the largest
  frame-to-frame hand-joint step outside frames next to input glitches, and the largest wrist
  rotation step at glitches;
* baseline: ``scipy.optimize.minimize(method="SLSQP")`` frame by frame over the same variables
  (one per actuator, then the retargeter's bounded wrist correction: shift and rotation vector),
  bounds, targets (``Retargeter.targets``) and objective (``Retargeter._problem``: weighted squared
  keypoint error + priors + smoothness, here to the previous frame's solution; in mm^2 so SLSQP's
  absolute ``ftol`` means something), analytic gradient from the same FK Jacobian (single-frame
  batch), warm-started from the previous frame, one torch thread.

Run: ``python benchmarks/bench_retarget.py [--hands xhand allegro] [--frames 600] [--quick]``.
Writes ``--out`` (default out/bench/retarget.json) atomically.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import scipy
import torch
from scipy.optimize import minimize
from tqdm import tqdm

from v2p_envs.demo import HumanDemo
from v2p_envs.hand_motion import DetectorTrack, detector_track, random_hand_motion
from v2p_envs.hands import HAND_NAMES, HandModel
from v2p_envs.retarget import Retargeter, human_demo_from_keypoints
from v2p_envs.rotations import geodesic_angle, quat_to_matrix
from v2p_envs.sim.floating_base import wrist_pose_from_qpos

FPS = 30.0
TARGETS = {"warm_fps": 2000.0, "speedup": 10.0, "tip_mm": 12.0, "tip_mm_arti_mano": 2.0,
           "step_rad": 0.3}
LIMIT_TOL_RAD = 1e-9
COUPLING_TOL_RAD = 1e-6


def machine_info() -> dict[str, Any]:
    return {"cpu_count": os.cpu_count(), "platform": platform.platform(),
            "processor": platform.processor(), "python": sys.version.split()[0],
            "torch": torch.__version__, "mujoco": mujoco.__version__, "numpy": np.__version__,
            "scipy": scipy.__version__, "torch_threads_default": torch.get_num_threads()}


def _violations_and_steps(hand: HandModel, q: np.ndarray, wrist_rot: np.ndarray,
                          glitches: np.ndarray) -> dict[str, Any]:
    """Limit/coupling violation counts, joint steps (rad) outside glitch-adjacent frames, and
    wrist rotation steps (rad) at / away from glitches, for q (T, n_joints), wrist (T, 3, 3)."""
    lo, hi = hand.joint_limits.T
    limit = int(((q < lo - LIMIT_TOL_RAD) | (q > hi + LIMIT_TOL_RAD)).sum())
    coupling = int((np.abs(hand.enforce_couplings(q) - q) > COUPLING_TOL_RAD).sum())
    near = np.zeros(len(q), dtype=bool)
    for g in glitches:
        near[max(g - 1, 0) : g + 2] = True
    steps = np.abs(np.diff(q, axis=0)).max(axis=1)
    clean = ~(near[1:] | near[:-1])
    wrist_step = geodesic_angle(wrist_rot[1:], wrist_rot[:-1])
    return {"limit_violations": limit, "coupling_violations": coupling,
            "max_step_rad": float(steps[clean].max()) if clean.any() else 0.0,
            "max_step_all_rad": float(steps.max()),
            "wrist_step_at_glitch_rad": float(wrist_step[~clean].max()) if (~clean).any() else 0.0,
            "wrist_step_clean_rad": float(wrist_step[clean].max()) if clean.any() else 0.0}


def _tip_errors(r: Retargeter, err: np.ndarray) -> dict[str, float]:
    """Mean of the per-finger mean and the max fingertip error (mm) from errors (T, K, 3)."""
    tips = [r._sites.index(r.hand.tip_sites[f]) for f in r.hand.fingers]
    dist = np.linalg.norm(err[:, tips], axis=-1) * 1e3
    return {"tip_mean_mm": float(dist.mean(axis=0).mean()), "tip_max_mm": float(dist.max())}


def run_ours(hand_name: str, inp: HumanDemo | np.ndarray, warm_runs: int = 3) -> dict[str, Any]:
    start = time.perf_counter()
    r = Retargeter(hand_name)
    out = r(inp, fps=FPS)
    first = time.perf_counter() - start
    warm = []
    for _ in range(warm_runs):
        start = time.perf_counter()
        out = r(inp, fps=FPS)
        warm.append(time.perf_counter() - start)
    n = out.n_frames
    return {"retargeter": r, "demo": out, "first_fps": n / first,
            "warm_fps": n / statistics.median(warm), "warm_s": warm}


def run_slsqp(r: Retargeter, demo: HumanDemo, progress: bool = True) -> dict[str, Any]:
    """Per-frame SLSQP on the retargeter's own problem (``Retargeter._problem``: variables x =
    actuator variables u, then the wrist correction; bounds, weights, priors, residual and its
    analytic Jacobian), smoothness to the previous frame's solution, warm-started from it."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        start = time.perf_counter()
        targets, nominal_root, glitches = r.targets(demo)
        tg = torch.as_tensor(targets, dtype=torch.float64)
        full = r._problem(tg, r._smooth_for(demo.source == "video"))
        lo, hi = full.lower.numpy(), full.upper.numpy()
        bounds = list(zip(lo, hi, strict=True))
        rest, rest_w = full.rest.numpy(), full.rest_weight.numpy()
        smooth_w, w = full.smooth_weight.numpy(), full.weights.numpy()[:, None]
        scale = 1e6  # m^2 -> mm^2, so that SLSQP's absolute ftol (1e-6) is meaningful
        x_prev = np.clip(rest, lo, hi)
        out, iters = np.zeros((len(targets), len(lo))), []

        def fun(x: np.ndarray, problem: Any, prev: np.ndarray | None) -> tuple[float, np.ndarray]:
            err, jac = problem.residual(torch.as_tensor(x)[None], True)
            e, j = err[0].numpy(), jac[0].numpy()  # (K, 3), (K, 3, n)
            f = (w * e**2).sum() + (rest_w * (x - rest) ** 2).sum()
            g = 2 * np.einsum("kc,kcv->v", w * e, j) + 2 * rest_w * (x - rest)
            if prev is not None:
                f += (smooth_w * (x - prev) ** 2).sum()
                g = g + 2 * smooth_w * (x - prev)
            return scale * float(f), scale * g

        frames = tqdm(range(len(targets)), desc="  slsqp", leave=False, disable=not progress)
        for t in frames:
            problem = r._problem(tg[t : t + 1], full.smooth_weight)
            res = minimize(fun, x_prev, args=(problem, None if t == 0 else x_prev), jac=True,
                           method="SLSQP", bounds=bounds)
            x_prev = np.clip(res.x, lo, hi)
            out[t] = x_prev
            iters.append(int(res.nit))
        x = torch.as_tensor(out)
        q = r.joints_from_u(x[:, : len(r._lower)]).numpy()
        err = r._residual(x, tg, False)[0].numpy()
        elapsed = time.perf_counter() - start
        world_root = nominal_root @ r._correction(x)
    finally:
        torch.set_num_threads(threads)
    return {"q": q, "err": err, "wrist_rot": world_root[:, :3, :3], "glitches": glitches,
            "fps": len(q) / elapsed, "mean_iterations": float(np.mean(iters))}


def bench_hand(hand_name: str, inputs: dict[str, tuple[Any, np.ndarray]],
               progress: bool) -> list[dict[str, Any]]:
    rows = []
    for kind, (inp, true_glitches) in inputs.items():
        ours = run_ours(hand_name, inp)
        r, rd = ours["retargeter"], ours["demo"]
        quality = rd.quality["retarget"]
        demo = inp if isinstance(inp, HumanDemo) else human_demo_from_keypoints(inp, fps=FPS)
        base = run_slsqp(r, demo, progress)
        found = np.flatnonzero(base["glitches"])
        glitches = np.union1d(true_glitches, found).astype(int)
        tips = quality["tip_error_mm"].values()
        m_ours = {"tip_mean_mm": quality["tip_error_mean_mm"],
                  "tip_max_mm": max(t["max"] for t in tips)}
        _, wrist_quat = wrist_pose_from_qpos(rd.wrist_qpos)
        m_ours |= _violations_and_steps(r.hand, rd.joint_qpos, quat_to_matrix(wrist_quat),
                                        glitches)
        m_base = _tip_errors(r, base["err"])
        m_base |= _violations_and_steps(r.hand, base["q"], base["wrist_rot"], glitches)
        tip_goal = TARGETS["tip_mm_arti_mano"] if hand_name == "arti_mano" else TARGETS["tip_mm"]
        speedup = ours["warm_fps"] / base["fps"]
        checks = {
            "warm_fps": ours["warm_fps"] >= TARGETS["warm_fps"],
            "speedup": speedup >= TARGETS["speedup"],
            "tip_error": m_ours["tip_mean_mm"] <= tip_goal,
            "violations": m_ours["limit_violations"] + m_ours["coupling_violations"] == 0,
            "step": m_ours["max_step_rad"] <= TARGETS["step_rad"],
        }
        rows.append({
            "hand": hand_name, "input": kind, "frames": int(rd.n_frames),
            "true_glitch_frames": [int(g) for g in true_glitches],
            "detected_glitch_frames": rd.quality["retarget"]["glitch_frames"],
            "ours": {"first_fps": ours["first_fps"], "warm_fps": ours["warm_fps"],
                     "warm_s": ours["warm_s"], **m_ours},
            "slsqp": {"fps": base["fps"], "mean_iterations": base["mean_iterations"], **m_base},
            "speedup": speedup, "tip_goal_mm": tip_goal, "checks": checks,
            "all_targets_met": all(checks.values()),
        })
    return rows


def print_table(rows: list[dict[str, Any]]) -> None:
    head = ("hand", "input", "first f/s", "warm f/s", "slsqp f/s", "ratio", "tip mm ours",
            "tip mm slsqp", "viol o/s", "step rad o/s", "wrist@gl", "targets")
    lines = [head]
    for row in rows:
        o, b = row["ours"], row["slsqp"]
        failed = [k for k, ok in row["checks"].items() if not ok]
        lines.append((
            row["hand"], row["input"], f"{o['first_fps']:.0f}", f"{o['warm_fps']:.0f}",
            f"{b['fps']:.0f}", f"{row['speedup']:.1f}x",
            f"{o['tip_mean_mm']:.2f}/{o['tip_max_mm']:.1f}",
            f"{b['tip_mean_mm']:.2f}/{b['tip_max_mm']:.1f}",
            f"{o['limit_violations'] + o['coupling_violations']}/"
            f"{b['limit_violations'] + b['coupling_violations']}",
            f"{o['max_step_rad']:.3f}/{b['max_step_rad']:.3f}",
            f"{o['wrist_step_at_glitch_rad']:.3f}",
            "ok" if not failed else "FAIL: " + ",".join(failed),
        ))
    widths = [max(len(str(line[i])) for line in lines) for i in range(len(head))]
    for k, line in enumerate(lines):
        print("  ".join(str(c).rjust(w) if i > 1 else str(c).ljust(w)
                        for i, (c, w) in enumerate(zip(line, widths, strict=True))))
        if k == 0:
            print("  ".join("-" * w for w in widths))
    print("tip mm = mean of per-finger means / max; viol = limit+coupling violations ours/slsqp; "
          "step = max hand-joint step outside glitch-adjacent frames; wrist@gl = max wrist "
          "rotation step (rad) at glitch frames (ours)")


def write_json(path: Path, payload: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(payload, fh, indent=1)
        os.chmod(tmp, 0o644)  # mkstemp makes it 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--hands", nargs="+", default=list(HAND_NAMES), choices=HAND_NAMES)
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="150 frames")
    parser.add_argument("--out", type=Path, default=Path("out/bench/retarget.json"))
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    frames = 150 if args.quick else args.frames
    rng = np.random.default_rng(args.seed)
    demo = random_hand_motion(frames, FPS, rng=rng, kind="free")
    track: DetectorTrack = detector_track(demo, rng)
    inputs = {"gt_demo": (demo, np.zeros(0, dtype=int)),
              "detector": (np.asarray(track), track.glitch_frames)}
    rows: list[dict[str, Any]] = []
    for hand in tqdm(args.hands, desc="hands", disable=args.no_progress):
        rows += bench_hand(hand, inputs, progress=not args.no_progress)
    print_table(rows)
    payload = {"benchmark": "retarget", "frames": frames, "fps": FPS, "seed": args.seed,
               "targets": TARGETS, "machine": machine_info(),
               "detector": {"noise_mm": track.noise_mm, **track.meta,
                            "glitch_frames": track.glitch_frames.tolist()},
               "results": rows}
    write_json(args.out, payload)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
