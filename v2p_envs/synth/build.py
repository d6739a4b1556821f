"""Synthesize the shipped task data: GT human demo, monocular estimate, checks, manifest.

``synthesize_task(task, seed)`` builds ``human_gt`` (grasp synthesis + scripted motion) and
``human_raw`` (the monocular-error model), measures the GT geometry (hand-object penetration,
fingertip-surface distance in contact frames), replays both on the Arti-MANO hand in MuJoCo
against the true object path, and writes ``trajectories/<task>/{human_gt,human_raw}.npz`` and
``manifest.json`` atomically. Randomness comes from ``np.random.default_rng([seed, task index])``
split into independent streams, so each task regenerates identically on its own.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..demo import _FILE_MODE, HumanDemo
from ..tasks import TASK_NAMES, get_task

NOISE_STRENGTH = 1.0


def _rngs(task: str, seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    root = np.random.SeedSequence([seed, TASK_NAMES.index(task)])
    grasp_seq, noise_seq = root.spawn(2)
    return np.random.default_rng(grasp_seq), np.random.default_rng(noise_seq)


def write_json(path: Path, data: dict[str, Any]) -> Path:
    """Write JSON atomically (temp file in the same folder + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.chmod(tmp, _FILE_MODE)
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh, indent=2, sort_keys=True)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def gt_geometry(demo: HumanDemo) -> dict[str, float]:
    """Hand-object penetration over all frames and tip-pad distance in contact frames (mm),
    against the manipulated object (and the table) at its demo pose."""
    from ..human import FINGERS
    from ..rotations import quat_to_matrix
    from .hand_geometry import HandGeometry, evaluate_pose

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


SQUEEZE_M = 0.015  # fingertip targets this far inside the object while holding
SQUEEZE_RAMP_S = 0.3  # the squeeze builds up (and eases off) over this time in each contact run


def replay_check(human: HumanDemo, truth: HumanDemo, squeeze_m: float = SQUEEZE_M
                 ) -> dict[str, Any]:
    """Retarget ``human`` (tips squeezed into the object where ``truth`` has contact) to
    Arti-MANO and replay it against ``truth``'s object path."""
    from ..retarget import Retargeter
    from ..sim.replay import replay

    target = squeezed(human.replace(contact=truth.contact), squeeze_m)
    robot = Retargeter("arti_mano", side=human.side)(target)
    result = replay(robot, object_reference=truth.object_pose)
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
        write_json(folder / "manifest.json", _jsonable(manifest))
    return gt, raw, manifest


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def squeeze_profile(contact: np.ndarray, fps: float, ramp_s: float = SQUEEZE_RAMP_S
                    ) -> np.ndarray:
    """Per frame and finger (T, 5) fraction of the squeeze depth: 0 without contact, rising
    (and at the end of each contact run falling) with a minimum-jerk ramp of ``ramp_s``."""
    from .task_motion import min_jerk

    contact = np.asarray(contact, bool)
    n = max(int(round(ramp_s * fps)), 1)
    out = np.zeros(contact.shape)
    for i in range(contact.shape[1]):
        on = np.flatnonzero(contact[:, i])
        if len(on) == 0:
            continue
        runs = np.split(on, np.flatnonzero(np.diff(on) > 1) + 1)
        for run in runs:
            k = np.arange(len(run), dtype=float)
            rise = min_jerk(np.clip((k + 1) / n, 0.0, 1.0))
            fall = min_jerk(np.clip((len(run) - k) / n, 0.0, 1.0))
            out[run, i] = np.minimum(rise, fall)
    return out


def squeezed(demo: HumanDemo, depth_m: float, ramp_s: float = SQUEEZE_RAMP_S) -> HumanDemo:
    """``demo`` with the fingertips of contact fingers pressed ``depth_m`` into the manipulated
    object along its inward surface normal (numerical gradient of the signed distance), the
    depth ramped in and out over ``ramp_s`` at the ends of each contact run
    (:func:`squeeze_profile`).

    A PD-controlled hand stops where its fingers meet the surface and then presses with almost
    no force; targets slightly inside the object turn the position error into a grip force
    (the paper's "squeeze phase"). Ramping it keeps the tips from kicking the object when the
    grip closes or opens. Used for the physical feasibility check of GT demos and the squeezed
    PD targets of the references.
    """
    from ..human import FINGERS, TIP_INDICES
    from ..objects import get_object
    from ..rotations import quat_to_matrix

    if demo.contact is None or depth_m == 0.0:
        return demo
    spec = get_task(demo.task)
    k = list(demo.object_names).index(spec.manipulated.name)
    obj = get_object(spec.manipulated.object_name)
    rot = np.asarray(quat_to_matrix(np.asarray(demo.object_pose[:, k, 3:])))
    pos = demo.object_pose[:, k, :3]
    kp = np.array(demo.keypoints)
    eps = 1e-4
    profile = squeeze_profile(demo.contact, demo.fps, ramp_s)
    inward = np.zeros((demo.n_frames, len(FINGERS), 3))  # world frame, zero without contact
    for i in range(len(FINGERS)):
        frames = np.flatnonzero(demo.contact[:, i])
        if len(frames) == 0:
            continue
        tip = kp[frames, TIP_INDICES[i]]
        local = np.einsum("tji,tj->ti", rot[frames], tip - pos[frames])
        sd = obj.signed_distance
        grad = np.stack([(sd(local + eps * e) - sd(local - eps * e)) / (2 * eps)
                         for e in np.eye(3)], axis=-1)
        n = -grad / np.maximum(np.linalg.norm(grad, axis=-1, keepdims=True), 1e-9)
        inward[frames, i] = np.einsum("tij,tj->ti", rot[frames], n)
    for i in range(len(FINGERS)):
        depth = depth_m * profile[:, i, None]
        kp[:, TIP_INDICES[i]] += depth * inward[:, i]
    return demo.replace(keypoints=kp).with_history("squeeze", depth_m=depth_m, ramp_s=ramp_s)

