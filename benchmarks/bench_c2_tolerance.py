"""C2 tolerance benchmark: how much hand-object error can the physical refinement absorb?

The ground-truth human demo of a task is given a constant hand offset relative to the object
(wrist and all 21 keypoints shifted by ``magnitude`` along a seeded random direction; the
object track untouched): the kind of error the estimate chain keeps after C1 (10-25 mm of
relative error, ``benchmarks/README.md``). Each perturbed demo is retargeted (with the squeeze
phase) and refined by C2 exactly as a shipped ``gt`` reference is (:func:`v2p_envs.references
.gt_reference`); the table gives the stable contact frames before/after C2 and the
zero-residual replay from frame 0. Magnitude 0 is the shipped GT chain. A second table places
the shipped estimate chain on the same scale: per pair, how far its grasp is from the GT
reference's in the object frame (median over the contact frames both have: wrist position,
mean fingertip position), next to both chains' stable fractions. Writes ``<out>.json``,
``<out>.md`` and ``<out>.png`` (stable fraction after C2 against the offset).

    python benchmarks/bench_c2_tolerance.py [--tasks ...] [--hands ...] [--mm 0 5 10 20]
        [--directions 2] [--out out/bench/c2_tolerance]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny solves: BLAS threads only cost


def directions(n: int, seed: int = 0) -> np.ndarray:
    """``n`` seeded unit directions (the same for every task and hand)."""
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def offset_hand(human: object, shift: np.ndarray) -> object:
    """``human`` with its hand (wrist and keypoints) moved by ``shift`` (m) in every frame."""
    return human.replace(wrist_pos=human.wrist_pos + shift,
                         keypoints=np.asarray(human.keypoints) + shift)


def run(tasks: list[str], hands: list[str], mm: list[float], n_dir: int) -> list[dict]:
    from tqdm.auto import tqdm

    from v2p_envs.demo import HumanDemo
    from v2p_envs.envs.evaluate import evaluate_env
    from v2p_envs.envs.registration import HAND_ENV_NAMES
    from v2p_envs.paths import data_dir
    from v2p_envs.pipeline import gt_reference
    from v2p_envs.tasks import get_task

    dirs = directions(n_dir)
    cases = [(m, i) for m in mm for i in (range(n_dir) if m > 0 else [0])]
    rows = []
    with tempfile.TemporaryDirectory() as tmp, tqdm(total=len(tasks) * len(hands) * len(cases),
                                                    desc="C2 tolerance") as bar:
        for task in tasks:
            human = HumanDemo.load(data_dir("trajectories") / get_task(task).name
                                   / "human_gt.npz")
            for hand in hands:
                env_id = get_task(task).env_id(HAND_ENV_NAMES[hand])
                for m, i in cases:
                    shift = 1e-3 * m * dirs[i]
                    t = time.perf_counter()
                    robot = gt_reference(offset_hand(human, shift), hand)
                    elapsed = time.perf_counter() - t
                    path = robot.save(Path(tmp) / f"{task}_{hand}_{m}_{i}.npz")
                    replay = evaluate_env(env_id, reference=str(path))
                    q = robot.quality["physical"]
                    rows.append({"task": task, "hand": hand, "offset_mm": m, "direction": i,
                                 "shift_m": shift.tolist(), "time_s": elapsed,
                                 "contact_frames": q["contact_frames"],
                                 "stable_before": q["stable_fraction_before"],
                                 "stable_after": q["stable_fraction_after"],
                                 "replay": replay.as_dict()})
                    bar.update()
    return rows


def estimate_offsets(tasks: list[str], hands: list[str]) -> list[dict]:
    """The shipped estimate reference's grasp vs the GT reference's, in the object frame."""
    from scipy.spatial.transform import Rotation

    from v2p_envs.references import load_reference
    from v2p_envs.refine.stability import contact_frames
    from v2p_envs.tasks import get_task

    def local(robot: object, k: int, pts: np.ndarray) -> np.ndarray:
        pose = robot.object_pose[:, k]
        rot = Rotation.from_quat(pose[:, [4, 5, 6, 3]]).as_matrix()
        rel = pts - (pose[:, None, :3] if pts.ndim == 3 else pose[:, :3])
        return np.einsum("tji,t...j->t...i", rot, rel)

    rows = []
    for task in tasks:
        for hand in hands:
            est, gt = load_reference(task, hand, "full"), load_reference(task, hand, "gt")
            k = list(est.object_names).index(get_task(task).manipulated.name)
            both = np.intersect1d(contact_frames(est), contact_frames(gt))
            wrist = np.linalg.norm(local(est, k, est.qpos[:, :3])
                                   - local(gt, k, gt.qpos[:, :3]), axis=-1)[both]
            tips = np.linalg.norm(local(est, k, est.tip_pos) - local(gt, k, gt.tip_pos),
                                  axis=-1)[both].mean(-1)
            rows.append({"task": task, "hand": hand, "frames": int(len(both)),
                         "wrist_mm": float(1e3 * np.median(wrist)) if len(both) else None,
                         "tips_mm": float(1e3 * np.median(tips)) if len(both) else None,
                         "stable_full": est.quality["physical"]["stable_fraction_after"],
                         "stable_gt": gt.quality["physical"]["stable_fraction_after"]})
    return rows


def offsets_markdown(rows: list[dict]) -> str:
    head = ("| task | hand | wrist offset mm | tip offset mm | stable (estimate) | stable (GT) |\n"
            "|---|---|---|---|---|---|\n")
    mm = lambda v: "-" if v is None else f"{v:.0f}"  # noqa: E731
    lines = [f"| {r['task']} | {r['hand']} | {mm(r['wrist_mm'])} | {mm(r['tips_mm'])} | "
             f"{r['stable_full']:.0%} | {r['stable_gt']:.0%} |" for r in rows]
    return ("\nThe shipped estimate chain: its grasp's offset from the GT reference's in the "
            "object frame (median over the contact frames both have; - : none in common)\n\n"
            + head + "\n".join(lines) + "\n")


def markdown(rows: list[dict], mm: list[float]) -> str:
    pairs = sorted({(r["task"], r["hand"]) for r in rows}, key=lambda p: (p[0], p[1]))
    head = ("| task | hand | " + " | ".join(f"{m:g} mm" for m in mm) + " |\n|---|---|"
            + "---|" * len(mm) + "\n")
    lines = []
    for task, hand in pairs:
        cells = []
        for m in mm:
            rs = [r for r in rows if (r["task"], r["hand"], r["offset_mm"]) == (task, hand, m)]
            cells.append(" / ".join(
                f"{r['stable_before']:.0%} -> {r['stable_after']:.0%}, "
                f"{r['replay']['mean_frames']:.0f}{'*' if r['replay']['successes'] else ''}"
                for r in rs))
        lines.append(f"| {task} | {hand} | " + " | ".join(cells) + " |")
    summary = ["", "Per offset over all pairs and directions: stable after C2 (mean), pairs "
               ">= 95% stable, replay successes, fraction of the reference replayed:", ""]
    for m in mm:
        rs = [r for r in rows if r["offset_mm"] == m]
        if not rs:
            continue
        frac = np.mean([r["replay"]["mean_frames"] / r["replay"]["reference_frames"] for r in rs])
        summary.append(
            f"- {m:g} mm: stable {np.mean([r['stable_after'] for r in rs]):.0%}, "
            f">= 95% on {sum(r['stable_after'] >= 0.95 for r in rs)} of {len(rs)}, "
            f"successes {sum(bool(r['replay']['successes']) for r in rs)}, replayed {frac:.0%}")
    note = ("\nCells: stable contact frames before -> after C2, replayed steps (* success); "
            "one entry per direction.\n")
    return head + "\n".join(lines) + "\n" + note + "\n".join(summary) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    """Per offset over all pairs and directions: the share of cases >= 95% stable after C2,
    mean replayed fraction and replay success rate; thin grey: each pair's mean stable."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ms = sorted({r["offset_mm"] for r in rows})
    at = {m: [r for r in rows if r["offset_mm"] == m] for m in ms}
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for task, hand in sorted({(r["task"], r["hand"]) for r in rows}):
        mean = [np.mean([r["stable_after"] for r in at[m] if (r["task"], r["hand"]) == (task, hand)]
                        or [np.nan]) for m in ms]
        ax.plot(ms, mean, color="0.8", linewidth=0.8, zorder=1)
    curves = {
        "cases >= 95% stable after C2": [np.mean([r["stable_after"] >= 0.95 for r in at[m]])
                                         for m in ms],
        "replayed fraction (zero residual)": [np.mean([r["replay"]["mean_frames"]
                                                       / r["replay"]["reference_frames"]
                                                       for r in at[m]]) for m in ms],
        "replay successes": [np.mean([bool(r["replay"]["successes"]) for r in at[m]])
                             for m in ms]}
    for label, ys in curves.items():
        ax.plot(ms, ys, marker="o", linewidth=2, label=label, zorder=2)
    ax.set_xlabel("hand offset relative to the object (mm)")
    ax.set_ylabel("fraction")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title("C2 vs a hand-object offset (GT demos; grey: each pair's stable)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    from v2p_envs.hands import HAND_NAMES
    from v2p_envs.tasks import TASK_NAMES

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=list(TASK_NAMES))
    p.add_argument("--hands", nargs="+", default=["arti_mano", "xhand"])
    p.add_argument("--mm", nargs="+", type=float, default=[0.0, 5.0, 10.0, 20.0])
    p.add_argument("--directions", type=int, default=2)
    p.add_argument("--out", default="out/bench/c2_tolerance")
    args = p.parse_args()
    rows = run(args.tasks, args.hands, args.mm, args.directions)
    estimate = estimate_offsets(args.tasks, list(HAND_NAMES))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"machine": platform.platform(), "cpus": os.cpu_count(),
            "load_1min": os.getloadavg()[0], "directions": directions(args.directions).tolist()}
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows,
                                                    "estimate": estimate}, indent=1))
    text = markdown(rows, args.mm) + offsets_markdown(estimate)
    out.with_suffix(".md").write_text(text)
    plot(rows, out.with_suffix(".png"))
    print(text)


if __name__ == "__main__":
    main()
