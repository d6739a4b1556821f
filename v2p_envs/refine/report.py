"""Scoring and pictures of the geometric refinement: before/after figures per task, a JSON +
Markdown report, and a PNG overlay of a few frames.

Figures (:func:`geometry_metrics`, millimetres) are measured independently of the optimiser: the
hand's capsules (:class:`~v2p_envs.hand_geometry.HandGeometry`) sampled every 1 mm along
their axes against the manipulated object's own numpy ``ObjectDef.signed_distance`` at the demo's
object pose. ``max/mean_penetration_mm``: the deepest capsule penetration per frame, max / mean
over all frames; ``contact_tip_distance_mean/max_mm``: ``|signed distance|`` of the contact
fingers' pads in the contact frames ``F_c`` (the refinement's flags, the same for before and
after); ``table_penetration_max_mm``: the hand below the table top (z = 0, reported only).
Against ground truth (:func:`compare`): ``hand_object_rel_err_mm``, the wrist expressed in the
manipulated object's frame, estimate vs GT, mean over all frames (the definition of
:func:`v2p_envs.synth.noise.estimate_errors`) and over ``F_c``; ``mpjpe_mm``; and the deviation of
the refined demo from the raw one (wrist, keypoints, wrist rotation).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from v2p_envs import rotations
from v2p_envs.demo import HumanDemo
from v2p_envs.human import FINGERS
from v2p_envs.objects import get_object
from v2p_envs.tasks import get_task

MM = 1000.0
METRIC_STEP_M = 0.001


def _object_frame(demo: HumanDemo) -> tuple[int, np.ndarray, np.ndarray]:
    k = list(demo.object_names).index(get_task(demo.task).manipulated.name)
    pose = demo.object_pose[:, k]
    return k, np.asarray(rotations.quat_to_matrix(np.array(pose[:, 3:]))), np.array(pose[:, :3])


def _posed_capsules(demo: HumanDemo) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """World capsule ends (T, C, 3) x 2, radii (C,) and pads (T, 5, 3) of the demo's hand."""
    import torch

    from v2p_envs.hand_geometry import HandGeometry
    from v2p_envs.human import HumanHand, mirror_hand_pose, mirror_points, mirror_wrist_rot

    geo = HandGeometry(HumanHand("right", use_env=False), np.asarray(demo.hand_shape))
    theta = np.array(demo.hand_pose)
    rot = np.asarray(rotations.quat_to_matrix(np.array(demo.wrist_quat)))
    pos = np.array(demo.wrist_pos)
    if demo.side == "left":
        theta, rot, pos = mirror_hand_pose(theta), mirror_wrist_rot(rot), mirror_points(pos)
    with torch.no_grad():
        posed = geo.pose(theta, rot, pos)
    a, b, pads = (posed.cap_a.numpy(), posed.cap_b.numpy(), posed.pads.numpy())
    if demo.side == "left":
        a, b, pads = mirror_points(a), mirror_points(b), mirror_points(pads)
    return a, b, geo.radii, pads


def geometry_metrics(demo: HumanDemo, contact: np.ndarray | None) -> dict[str, float]:
    """Penetration and tip-surface figures (mm) of a task demo (module docstring);
    ``contact`` (T, 5) are the flags of the contact frames (None: no tip-distance figures)."""
    obj = get_object(get_task(demo.task).manipulated.object_name)
    _, orot, opos = _object_frame(demo)
    a, b, radii, pads = _posed_capsules(demo)
    n = int(np.ceil(np.linalg.norm(b - a, axis=-1).max() / METRIC_STEP_M)) + 1
    t = np.linspace(0.0, 1.0, n)[None, None, :, None]
    pts = a[:, :, None] + t * (b - a)[:, :, None]  # (T, C, n, 3)
    local = np.einsum("tcni,tij->tcnj", pts - opos[:, None, None], orot)
    sd = obj.signed_distance(local.reshape(-1, 3)).reshape(pts.shape[:3]).min(-1) - radii
    pen = np.maximum(-sd.min(axis=1), 0.0)  # (T,) deepest penetration per frame
    table = np.maximum(-(np.minimum(a[..., 2], b[..., 2]) - radii).min(axis=1), 0.0)
    out = {"max_penetration_mm": MM * float(pen.max()), "mean_penetration_mm": MM * float(
        pen.mean()), "table_penetration_max_mm": MM * float(table.max())}
    if contact is not None:
        frames = contact.any(1)
        out["contact_max_penetration_mm"] = MM * float(pen[frames].max(initial=0.0))
        pad_local = np.einsum("tfi,tij->tfj", pads - opos[:, None], orot)
        pad_d = np.abs(obj.signed_distance(pad_local.reshape(-1, 3)).reshape(pads.shape[:2]))
        sel = pad_d[contact]
        out["contact_tip_distance_mean_mm"] = MM * float(sel.mean()) if sel.size else math.nan
        out["contact_tip_distance_max_mm"] = MM * float(sel.max()) if sel.size else math.nan
        out["contact_tip_distance_per_finger_mm"] = {
            f: MM * float(pad_d[contact[:, i], i].mean()) for i, f in enumerate(FINGERS)
            if contact[:, i].any()}
    return out


def _wrist_in_object(demo: HumanDemo, k: np.ndarray) -> np.ndarray:
    frames = np.arange(demo.n_frames)
    o = demo.object_pose[frames, k]
    return rotations.quat_rotate(rotations.quat_conjugate(o[:, 3:]), demo.wrist_pos - o[:, :3])


def relative_error(demo: HumanDemo, gt: HumanDemo) -> np.ndarray:
    """Per-frame hand-object relative wrist error (T,), metres: the wrist in the frame of the
    manipulated object (:func:`~v2p_envs.tasks.manipulated_object_index`, as
    :func:`~v2p_envs.synth.noise.estimate_errors`)."""
    from ..tasks import manipulated_object_index

    k = manipulated_object_index(gt)
    return np.linalg.norm(_wrist_in_object(demo, k) - _wrist_in_object(gt, k), axis=-1)


def compare(demo: HumanDemo, gt: HumanDemo, frames: np.ndarray) -> dict[str, float]:
    """Figures of an estimate against its ground truth (mm); ``frames`` (T,) is F_c."""
    rel = relative_error(demo, gt)
    kp = np.linalg.norm(demo.keypoints - gt.keypoints, axis=-1)
    return {"hand_object_rel_err_mm": MM * float(rel.mean()),
            "hand_object_rel_err_contact_mm": MM * float(rel[frames].mean()) if frames.any()
            else math.nan,
            "hand_object_rel_err_other_mm": MM * float(rel[~frames].mean()) if (~frames).any()
            else math.nan,
            "mpjpe_mm": MM * float(kp.mean())}


def deviation(refined: HumanDemo, raw: HumanDemo) -> dict[str, float]:
    """How far the refinement moved the estimate: wrist (mm), keypoints (mm), wrist rotation."""
    wrist = np.linalg.norm(refined.wrist_pos - raw.wrist_pos, axis=-1)
    kp = np.linalg.norm(refined.keypoints - raw.keypoints, axis=-1)
    ang = rotations.geodesic_angle(np.array(refined.wrist_quat), np.array(raw.wrist_quat))
    return {"wrist_mean_mm": MM * float(wrist.mean()), "wrist_max_mm": MM * float(wrist.max()),
            "keypoints_mean_mm": MM * float(kp.mean()), "keypoints_max_mm": MM * float(kp.max()),
            "wrist_rot_mean_rad": float(np.mean(ang)), "wrist_rot_max_rad": float(np.max(ang))}


def task_report(raw: HumanDemo, refined: HumanDemo, gt: HumanDemo | None, contact: np.ndarray,
                info: Mapping[str, Any]) -> dict[str, Any]:
    """Before/after figures of one task (JSON-ready)."""
    frames = contact.any(1)
    out: dict[str, Any] = {
        "task": raw.task, "n_frames": raw.n_frames, "contact_frames": int(frames.sum()),
        "raw": geometry_metrics(raw, contact), "refined": geometry_metrics(refined, contact),
        "deviation_from_raw": deviation(refined, raw),
        "time_s": float(info.get("timings_s", {}).get("total_s", math.nan)),
        "raw_file_sha256": info.get("raw_file_sha256"),
        "global": {k: info["global"][k] for k in ("scale", "dT_m", "dR_rad")}
        if "global" in info else None,
    }
    if gt is not None:
        before, after = compare(raw, gt, frames), compare(refined, gt, frames)
        out["raw"] |= before
        out["refined"] |= after
        gt_frames = gt.contact.any(1) if gt.contact is not None else None
        if gt_frames is not None:
            out["contact_frames_agreement_with_gt"] = float((gt_frames == frames).mean())
        b, a = before["hand_object_rel_err_mm"], after["hand_object_rel_err_mm"]
        out["rel_err_reduction"] = float(1.0 - a / b) if b > 0 else math.nan
    return out


TARGETS = {"max_penetration_mm": 3.0, "contact_tip_distance_mean_mm": 3.0,
           "rel_err_reduction": 0.5, "time_per_300_frames_s": 10.0}


def check_targets(row: Mapping[str, Any]) -> dict[str, bool]:
    """The issue's targets for one task report."""
    ref = row["refined"]
    out = {"max_penetration_mm": ref["max_penetration_mm"] <= TARGETS["max_penetration_mm"],
           "contact_tip_distance_mean_mm": ref["contact_tip_distance_mean_mm"]
           <= TARGETS["contact_tip_distance_mean_mm"],
           "time_per_300_frames_s": row["time_s"] * 300.0 / row["n_frames"]
           <= TARGETS["time_per_300_frames_s"]}
    if "rel_err_reduction" in row:
        out["rel_err_reduction"] = row["rel_err_reduction"] >= TARGETS["rel_err_reduction"]
    return out


def markdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The before -> after table (one row per task)."""
    head = ("| task | frames | F_c | max pen mm | mean pen mm | tip dist F_c mm | rel err mm "
            "| rel err F_c mm | reduction | dev. wrist mm | time s | targets |")
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        a, b = r["raw"], r["refined"]
        ok = check_targets(r)
        missed = [k for k, v in ok.items() if not v]
        lines.append(
            f"| {r['task']} | {r['n_frames']} | {r['contact_frames']} "
            f"| {a['max_penetration_mm']:.1f} -> {b['max_penetration_mm']:.1f} "
            f"| {a['mean_penetration_mm']:.2f} -> {b['mean_penetration_mm']:.2f} "
            f"| {a['contact_tip_distance_mean_mm']:.1f} -> {b['contact_tip_distance_mean_mm']:.1f} "
            f"| {a.get('hand_object_rel_err_mm', math.nan):.1f} -> "
            f"{b.get('hand_object_rel_err_mm', math.nan):.1f} "
            f"| {a.get('hand_object_rel_err_contact_mm', math.nan):.1f} -> "
            f"{b.get('hand_object_rel_err_contact_mm', math.nan):.1f} "
            f"| {100 * r.get('rel_err_reduction', math.nan):.0f}% "
            f"| {r['deviation_from_raw']['wrist_mean_mm']:.1f} | {r['time_s']:.1f} "
            f"| {'all met' if not missed else 'missed: ' + ', '.join(missed)} |")
    return "\n".join(lines)


def write_report(rows: Sequence[Mapping[str, Any]], folder: Path, stem: str = "refine_report",
                 extra: Mapping[str, Any] | None = None) -> tuple[Path, Path]:
    """``<stem>.json`` and ``<stem>.md`` in ``folder`` (atomic writes)."""
    from v2p_envs.io import jsonable, write_json, write_text

    folder = Path(folder)
    data = {"stage": "geometric", "targets": TARGETS, "tasks": list(rows), **(extra or {})}
    js = write_json(folder / f"{stem}.json", jsonable(data))
    text = ["# Geometric refinement (C1): raw -> refined, against ground truth", "",
            "Figures as defined in `v2p_envs/refine/report.py`; `x -> y` is raw -> refined. "
            "Targets: max penetration <= 3 mm, mean tip-surface distance in F_c <= 3 mm, "
            "relative error reduced >= 50 %, <= 10 s per 300 frames.", "",
            markdown_table(rows), ""]
    md = folder / f"{stem}.md"
    write_text(md, "\n".join(text))
    return js, md


# --------------------------------------------------------------------------- picture


def _draw_skeleton(scene: Any, points: np.ndarray, rgba: Sequence[float], width: float) -> None:
    import mujoco

    from v2p_envs.render_demo import BONES

    for a, b in BONES:
        if scene.ngeom >= scene.maxgeom:
            return
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, np.full(3, width),
                            np.zeros(3), np.eye(3).ravel(), np.asarray(rgba, np.float32))
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, width,
                             np.asarray(points[a], float), np.asarray(points[b], float))
        scene.ngeom += 1


def overlay_png(raw: HumanDemo, refined: HumanDemo, gt: HumanDemo | None, frames: Sequence[int],
                path: Path, size: tuple[int, int] = (360, 360)) -> Path:
    """PNG of ``frames``: the object at its estimated pose with the raw (red), refined (green)
    and, if given, ground-truth (grey, GT hand moved into the estimated object's frame) hands."""
    import mujoco

    from v2p_envs.render import OffscreenRenderer, View, contact_sheet, free_camera, save_png
    from v2p_envs.sim.scene import SceneConfig, build_scene

    spec, _ = build_scene(task=raw.task, config=SceneConfig(offscreen_size=size))
    model = spec.compile()
    data = mujoco.MjData(model)
    k, orot, opos = _object_frame(raw)
    tiles, labels = [], []
    views = (View("side", 0.0, -15.0, 0.35), View("top", 90.0, -60.0, 0.35))
    with OffscreenRenderer(model, width=size[0], height=size[1]) as renderer:
        for t in frames:
            for name, pose in zip(raw.object_names, raw.object_pose[t], strict=True):
                jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/free")
                if jid >= 0:
                    adr = model.jnt_qposadr[jid]
                    data.qpos[adr: adr + 7] = pose
            mujoco.mj_forward(model, data)
            hands = [(raw.keypoints[t], (0.85, 0.2, 0.15, 1.0)),
                     (refined.keypoints[t], (0.15, 0.7, 0.25, 1.0))]
            if gt is not None:
                kg, rg, pg = _object_frame(gt)
                local = (gt.keypoints[t] - pg[t]) @ rg[t]
                hands.append((local @ orot[t].T + opos[t], (0.5, 0.5, 0.5, 0.6)))

            def decorate(scene: Any, hands: list = hands) -> None:
                for pts, rgba in hands:
                    _draw_skeleton(scene, pts, rgba, 0.003)

            for view in views:
                cam = free_camera(refined.keypoints[t].mean(0), view, 0.3)
                tiles.append(renderer.render(data, cam, decorate=decorate))
                labels.append(f"frame {t}, {view.name}")
    sheet = contact_sheet(tiles, labels, cols=2 * min(len(frames), 2),
                          title=f"{raw.task}: raw (red) / refined (green) / GT (grey)")
    return save_png(sheet, Path(path))


def load_report(path: Path) -> dict[str, Any]:
    return json.loads(Path(path).read_text())
