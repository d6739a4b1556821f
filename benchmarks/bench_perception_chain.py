"""The whole chain from a rendered video: perceive -> C1 -> retarget -> C2 -> zero-residual
replay, beside the same chain from the monocular error model (``human_raw.npz``).

Per task: :func:`v2p_envs.synth.perceived.perceive_task` renders the GT demo (static camera,
320x240, skinned hand) with depth, masks, K and extrinsics and perceives it: HumanDemo(raw)
(source "video");
its hand and object errors against the GT are measured (world frame: MPJPE, PA-MPJPE, wrist, the
manipulated object's position / rotation error, the rotation up to the object's
symmetry as the environments score it), the same for the shipped error-model estimate;
then both go through ``estimate_reference(raw, hand, "full")`` (C1 -> retarget -> C2) and the
residual env replays each reference from frame 0 with a zero residual, beside the shipped GT
chain (``<hand>_gt.npz``: what the hand can replay of this task at all); C2's figures (deepest
link below the table before it, frames cleared, stable contact frames after) per source. Writes
``benchmarks/results/perception_chain.{md,json}`` and the perceived demos under
``out/bench/perceived/<task>/human_perceived.npz``.

    python benchmarks/bench_perception_chain.py [--tasks ...] [--hand xhand]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]


def errors(demo, gt) -> dict:
    from v2p_envs.objects import get_object
    from v2p_envs.perception import metrics
    from v2p_envs.rotations import object_rotation_error, quat_to_matrix
    from v2p_envs.tasks import get_task

    spec = get_task(gt.task).manipulated
    i, j = demo.object_names.index(spec.name), gt.object_names.index(spec.name)
    obj, ref = demo.object_pose[:, i], gt.object_pose[:, j]
    rot = object_rotation_error(quat_to_matrix(obj[:, 3:]), quat_to_matrix(ref[:, 3:]),
                                get_object(spec.object_name).symmetry)  # as the envs score it
    return {"mpjpe_m": metrics.mpjpe(demo.keypoints, gt.keypoints),
            "pa_mpjpe_m": metrics.pa_mpjpe(demo.keypoints, gt.keypoints),
            "wrist_m": metrics.wrist_error(demo.keypoints, gt.keypoints),
            "object_pos_m": float(np.linalg.norm(obj[:, :3] - ref[:, :3], axis=1).mean()),
            "object_rot_rad": float(np.mean(rot))}


def replay(robot, path: Path, task: str, hand: str) -> dict:
    from v2p_envs.envs.evaluate import evaluate_env
    from v2p_envs.envs.registration import HAND_ENV_NAMES
    from v2p_envs.tasks import get_task

    robot.save(path)
    row = evaluate_env(get_task(task).env_id(HAND_ENV_NAMES[hand]), reference=str(path))
    return {"frames": row.mean_frames, "of": row.reference_frames, "success": row.successes}


def run_task(task: str, hand: str, out: Path) -> dict:
    import time

    from v2p_envs.demo import load_demo
    from v2p_envs.pipeline import estimate_reference
    from v2p_envs.synth.perceived import perceive_task

    folder = ROOT / "trajectories" / task
    gt = load_demo(folder / "human_gt.npz")
    t0 = time.perf_counter()  # render + perceive: what `v2p build --variant perceived` runs
    perceived = perceive_task(gt)
    perceive_s = time.perf_counter() - t0
    (out / task).mkdir(parents=True, exist_ok=True)
    perceived.save(out / task / "human_perceived.npz")
    row = {"task": task, "hand": hand, "frames": len(gt.keypoints), "perceive_s": perceive_s}
    raw = load_demo(folder / "human_raw.npz")
    for name, demo in (("perceived", perceived), ("error_model", raw)):
        row[name] = errors(demo, gt)
        t1 = time.perf_counter()
        robot = estimate_reference(demo, hand, "perceived" if name == "perceived" else "full")
        row[name]["chain_s"] = time.perf_counter() - t1
        row[name]["replay"] = replay(robot, out / task / f"{hand}_{name}.npz", task, hand)
        c2 = robot.quality["physical"]
        row[name]["c2"] = {"table_before_m": c2["max_table_penetration_before_m"],
                           "table_frames": c2["table_cleared_frames"],
                           "stable_after": c2["stable_fraction_after"]}
    from v2p_envs.demo import RobotDemo
    from v2p_envs.references import reference_path

    row["gt_replay"] = replay(RobotDemo.load(reference_path(task, hand, "gt")),
                              out / task / f"{hand}_gt.npz", task, hand)  # the shipped GT chain
    return row


def markdown(rows: list[dict]) -> str:
    lines = ["| task | source | MPJPE (mm) | PA-MPJPE (mm) | wrist (mm) | object pos (mm) | "
             "object rot (deg) | C2: table mm / cleared frames / stable | "
             "full-chain replay (frames) | GT chain replay | render + perceive s |",
             "|---" * 11 + "|"]
    for r in rows:
        for name in ("perceived", "error_model"):
            e, rep = r[name], r[name]["replay"]
            took = f"{r['perceive_s']:.0f}" if name == "perceived" else "-"
            ok = " (success)" if rep["success"] else ""
            c2 = e.get("c2")
            c2_cell = (f"{1000 * c2['table_before_m']:.1f} / {c2['table_frames']} / "
                       f"{100 * c2['stable_after']:.0f}%") if c2 else "-"
            gt = r.get("gt_replay")
            gt_cell = f"{gt['frames']:.0f}/{gt['of']:.0f}" if gt and name == "perceived" else ""
            lines.append(f"| {r['task']} | {name} | {1000 * e['mpjpe_m']:.1f} | "
                         f"{1000 * e['pa_mpjpe_m']:.1f} | {1000 * e['wrist_m']:.1f} | "
                         f"{1000 * e['object_pos_m']:.1f} | "
                         f"{np.degrees(e['object_rot_rad']):.1f} | {c2_cell} | "
                         f"{rep['frames']:.0f}/{rep['of']:.0f}{ok} | {gt_cell} | {took} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    from tqdm.auto import tqdm

    from v2p_envs.io import write_json, write_text
    from v2p_envs.tasks import TASK_NAMES

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=list(TASK_NAMES))
    p.add_argument("--hand", default="xhand")
    p.add_argument("--work", type=Path, default=ROOT / "out" / "bench" / "perceived")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" /
                   "perception_chain")
    args = p.parse_args()
    rows = []
    for task in tqdm(args.tasks, desc="tasks"):
        try:
            rows.append(run_task(task, args.hand, args.work))
        except Exception as exc:  # one task's failure is recorded, the rest go on
            print(f"{task}: {type(exc).__name__}: {exc}")
            continue
        write_json(args.out.with_suffix(".json"), {"rows": rows})
        write_text(args.out.with_suffix(".md"), markdown(rows))
    print(markdown(rows))


if __name__ == "__main__":
    main()
