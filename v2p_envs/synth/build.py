"""Synthesize the shipped task data: GT human demo, monocular estimate, checks, manifest.

``synthesize_task(task, seed)`` builds ``human_gt`` (grasp synthesis + scripted motion) and
``human_raw`` (the monocular-error model), measures the GT geometry (hand-object penetration,
fingertip-surface distance in contact frames), replays both on the Arti-MANO hand in MuJoCo
against the true object path, and writes ``trajectories/<task>/{human_gt,human_raw}.npz`` and
``manifest.json`` atomically. Randomness comes from ``np.random.default_rng([seed, task index])``
split into independent streams, so each task regenerates identically on its own.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from ..demo import HumanDemo
from ..io import jsonable, write_json
from ..squeeze import SQUEEZE_DEPTH_M, squeezed
from ..tasks import TASK_NAMES, get_task

NOISE_STRENGTH = 1.0


def _rngs(task: str, seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    root = np.random.SeedSequence([seed, TASK_NAMES.index(task)])
    grasp_seq, noise_seq = root.spawn(2)
    return np.random.default_rng(grasp_seq), np.random.default_rng(noise_seq)


def gt_geometry(demo: HumanDemo) -> dict[str, float]:
    """Hand-object penetration over all frames and tip-pad distance in contact frames (mm),
    against the manipulated object (and the table) at its demo pose."""
    from ..hand_geometry import HandGeometry, evaluate_pose
    from ..human import FINGERS
    from ..rotations import quat_to_matrix

    spec = get_task(demo.task)
    k = list(demo.object_names).index(spec.manipulated.name)
    geo = HandGeometry(hand_shape=np.asarray(demo.hand_shape))
    wrist_rot = np.asarray(quat_to_matrix(np.asarray(demo.wrist_quat)))
    obj_rot = np.asarray(quat_to_matrix(np.asarray(demo.object_pose[:, k, 3:])))
    pen, table, pads = [], [], []
    for t in range(demo.n_frames):
        tf = np.eye(4)
        tf[:3, :3], tf[:3, 3] = obj_rot[t], demo.object_pose[t, k, :3]
        rot = obj_rot[t].T @ wrist_rot[t]
        pos = obj_rot[t].T @ (demo.wrist_pos[t] - tf[:3, 3])
        m = evaluate_pose(spec.manipulated.object_name, geo, np.array(demo.hand_pose[t]), rot,
                          pos, tf)
        pen.append(m["penetration_mm"])
        table.append(m["table_mm"])
        if demo.contact is not None and demo.contact[t].any():
            pads += [m["pads_mm"][i] for i, f in enumerate(FINGERS) if demo.contact[t, i]]
    pads_arr = np.abs(np.array(pads)) if pads else np.zeros(1)
    return {"max_penetration_mm": float(max(pen)), "max_table_penetration_mm": float(max(table)),
            "contact_tip_distance_mean_mm": float(pads_arr.mean()),
            "contact_tip_distance_max_mm": float(pads_arr.max())}


def replay_check(human: HumanDemo, truth: HumanDemo, squeeze_m: float = SQUEEZE_DEPTH_M,
                 config: Any = None) -> dict[str, Any]:
    """Retarget ``human`` (tips squeezed into the object where ``truth`` has contact) to
    Arti-MANO and replay it against ``truth``'s object path (``config``: a ``ReplayConfig``)."""
    from ..retarget import Retargeter
    from ..sim.replay import replay

    target = squeezed(human.replace(contact=truth.contact), squeeze_m)
    robot = Retargeter("arti_mano", side=human.side)(target)
    result = replay(robot, config, object_reference=truth.object_pose)
    out = result.summary()
    out["retarget_tip_error_mean_mm"] = robot.quality["retarget"]["tip_error_mean_mm"]
    return out


def synthesize_task(task: str, seed: int = 0, out_dir: Path | None = None,
                    check: bool = True) -> tuple[HumanDemo, HumanDemo, dict[str, Any]]:
    """Build GT and raw demos of ``task``; with ``out_dir``, write them and the manifest there."""
    from .. import __version__
    from .gt_demo import build_gt_demo
    from .noise import estimate_errors, monocular_estimate

    spec = get_task(task)
    grasp_rng, noise_rng = _rngs(spec.name, seed)
    start = time.perf_counter()
    gt = build_gt_demo(spec.name, grasp_rng)
    raw = monocular_estimate(gt, noise_rng, strength=NOISE_STRENGTH)
    synth_s = time.perf_counter() - start
    manifest: dict[str, Any] = {
        "task": spec.name, "env_name": spec.env_name, "seed": seed, "code_version": __version__,
        "fps": gt.fps, "n_frames": gt.n_frames, "duration_s": gt.duration_s,
        "grasp": gt.history[0], "noise_strength": NOISE_STRENGTH,
        "noise": raw.history[-1].get("params"), "synthesis_time_s": round(synth_s, 2),
        "files": {"human_gt": "human_gt.npz", "human_raw": "human_raw.npz"},
    }
    if check:
        manifest["gt_geometry"] = gt_geometry(gt)
        manifest["raw_errors"] = estimate_errors(raw, gt)
        manifest["replay_gt_arti_mano"] = replay_check(gt, gt)
        manifest["replay_raw_arti_mano"] = replay_check(raw, gt)
        manifest["check_time_s"] = round(time.perf_counter() - start - synth_s, 2)
    if out_dir is not None:
        folder = Path(out_dir) / spec.name
        gt.save(folder / "human_gt.npz")
        raw.save(folder / "human_raw.npz")
        write_json(folder / "manifest.json", jsonable(manifest))
    return gt, raw, manifest
