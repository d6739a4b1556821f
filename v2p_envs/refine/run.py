"""Batch runner behind ``v2p refine --stage geometric``: refine the shipped raw demos of tasks,
write ``<out>/<task>/human_refined.npz`` (atomic), the report (``refine_report.json`` / ``.md``
in ``<out>``) and PNG overlays."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from v2p_envs.demo import HumanDemo
from v2p_envs.io import file_sha256
from v2p_envs.refine.config import STAGES, GeometricConfig
from v2p_envs.refine.geometric import STAGE_NAME, refine_geometric
from v2p_envs.refine.report import overlay_png, task_report, write_report

RAW_NAME, GT_NAME, REFINED_NAME = "human_raw.npz", "human_gt.npz", "human_refined.npz"
REPORT_STEM = "refine_report"


def parse_stages(text: str) -> tuple[str, ...]:
    """``global,local`` (default), ``global``, ``local`` or ``none`` (C1 skipped)."""
    if text.strip().lower() in ("none", ""):
        return ()
    stages = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in stages if s not in STAGES]
    if bad:
        raise ValueError(f"--stages: unknown {bad}; use a comma list of {STAGES} or 'none'")
    return tuple(s for s in STAGES if s in stages)


def overlay_frames(contact_frames: np.ndarray, n: int = 2) -> list[int]:
    """``n`` frames spread over the contact frames (or the whole demo without any)."""
    idx = np.flatnonzero(contact_frames)
    idx = idx if idx.size else np.arange(len(contact_frames))
    return [int(idx[i]) for i in np.linspace(0, idx.size - 1, n + 2).round().astype(int)[1:-1]]


def refine_tasks(tasks: Sequence[str], source: Path, out: Path, config: GeometricConfig,
                 png_dir: Path | None = None, progress: Callable[[Iterable], Iterable] = iter
                 ) -> list[dict[str, Any]]:
    """Refine ``source/<task>/human_raw.npz`` for each task into ``out/<task>/``; returns the
    report rows (also merged into ``out/refine_report.{json,md}``)."""
    rows = []
    for task in progress(tasks):
        raw_path = Path(source) / task / RAW_NAME
        sha = file_sha256(raw_path) if raw_path.is_file() else None
        raw = HumanDemo.load(raw_path)
        result = refine_geometric(raw, config, raw_file_sha256=sha)
        result.demo.save(Path(out) / task / REFINED_NAME)
        gt_path = Path(source) / task / GT_NAME
        gt = HumanDemo.load(gt_path) if gt_path.is_file() else None
        row = task_report(raw, result.demo, gt, result.contact, result.info)
        row["stages"] = list(config.stages)
        if png_dir is not None:
            path = Path(png_dir) / f"{task}_geometric.png"
            row["overlay_png"] = str(overlay_png(raw, result.demo, gt,
                                                 overlay_frames(result.frames), path))
        rows.append(row)
    _merge_report(Path(out), rows)
    return rows


def _merge_report(out: Path, rows: list[dict[str, Any]]) -> None:
    path = out / f"{REPORT_STEM}.json"
    old: list[dict[str, Any]] = []
    if path.is_file():
        try:
            old = json.loads(path.read_text()).get("tasks", [])
        except (json.JSONDecodeError, AttributeError):
            old = []
    new_tasks = {r["task"] for r in rows}
    from v2p_envs.tasks import TASK_NAMES

    merged = [r for r in old if r.get("task") not in new_tasks] + rows
    merged.sort(key=lambda r: TASK_NAMES.index(r["task"]) if r["task"] in TASK_NAMES else 99)
    write_report(merged, out, REPORT_STEM)


def recorded_raw_sha(refined_path: Path) -> str | None:
    """The raw file hash recorded in a refined demo's ``refine_geometric`` history entry."""
    demo = HumanDemo.load(refined_path)
    for entry in reversed(demo.history):
        if entry.get("stage") == STAGE_NAME:
            return entry.get("raw_file_sha256")
    return None
