"""Runs of consecutive frames (contact runs, holds): the one splitting rule of the package."""

from __future__ import annotations

import numpy as np


def index_runs(frames: np.ndarray) -> list[np.ndarray]:
    """Sorted frame indices -> runs of consecutive indices: ``[0, 1, 2, 5, 6]`` ->
    ``[array([0, 1, 2]), array([5, 6])]``; no frames, no runs."""
    frames = np.asarray(frames, dtype=int)
    if len(frames) == 0:
        return []
    return np.split(frames, np.flatnonzero(np.diff(frames) > 1) + 1)


def mask_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of each run of True in a boolean (T,) array."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], np.asarray(mask).astype(np.int8), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))
