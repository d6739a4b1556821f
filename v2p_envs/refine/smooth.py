"""Temporal smoothing of the hand *relative to the object* over contact runs (ours, before the
local stage), and of the increments that are propagated to the frames outside ``F_c``.

**Why.** Independent estimators give the hand and the object their own per-frame errors: in the
synthetic error model a wrist jitter of 2 / 2 / 6 mm (across / along the rays), 0.03 rad of wrist
orientation and 0.06 rad of finger jitter, and an object jitter of 3.7 mm and 0.02 rad, plus
tracker *jumps* (a few frames at a pose 5-12 cm off) and dropped frames. The hand's pose in the
object's frame jitters with the sum of both, although during a hold a human grasp is nearly
rigid in the object's frame (ground truth moves ~1 mm there). The paper's ``L_s`` (weight 1,
metres^2) is too weak against the contact terms to remove a 6 mm jitter, and the local bounds
(+-1 cm) cannot absorb a jump. So, per contact run, the wrist position and orientation in the
object frame and the finger pose are low-pass filtered with a *running median* (window
``median_frames``, wider than the longest tracker jump, so a jump or a dropout is an outlier that
the median ignores, while a monotonic motion such as the closing of a grasp passes unchanged)
followed by a Gaussian (``sigma_frames``). The smoothed hand is put back at the estimated object
pose: the local stage then starts from a hand that follows the object's track, and its contact
loss only has to remove the (slowly varying) biases.

**Propagation.** A frame outside ``F_c`` takes the increment of its nearest contact frame (the
paper's rule). A single contact frame's increment contains that frame's jitter, which the rule
would copy to every frame of the gap, so the increments are propagated after the same robust
filter over the contact run (:func:`filtered_increments`).

**Frames outside** ``F_c`` (approach, release, retreat) keep the estimators' per-frame jitter
after propagation (6 mm along the ray, 0.06 rad per finger component): a robot replaying it
sweeps its fingers +-1 cm per frame next to the object and knocks it before the grasp (the
estimate-chain references of UseBrush and Hammer did). :func:`smooth_free` runs the same filter
over those runs, with the neighbouring (already smoothed) contact frames as context so the run
joins them without a step.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter1d, median_filter

from v2p_envs import rotations
from v2p_envs.refine.contact import frame_runs


def _filter(x: np.ndarray, median: int, sigma: float) -> np.ndarray:
    """Running median (odd window, clipped to the run length) then Gaussian over axis 0."""
    n = len(x)
    out = np.array(x, float)
    m = min(median, n if n % 2 else n - 1)
    if m > 1:
        out = median_filter(out, size=(m,) + (1,) * (out.ndim - 1), mode="nearest")
    if sigma > 0 and n > 1:
        out = gaussian_filter1d(out, sigma, axis=0, mode="nearest")
    return out


def _quat_filter(q: np.ndarray, median: int, sigma: float) -> np.ndarray:
    """Filter a (n, 4) quaternion track: sign-continuous components, filtered, renormalised."""
    q = np.array(q, float)
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return np.asarray(rotations.quat_normalize(_filter(q, median, sigma)))


def smooth_relative(state: Any, obj_rot: np.ndarray, obj_pos: np.ndarray, frames: np.ndarray,
                    median: int, sigma: float) -> Any:
    """A copy of ``state`` (a :class:`~v2p_envs.refine.stages.HandState`) whose contact runs
    (``frames`` (T,) True) have their wrist pose in the object frame (object rotation (T, 3, 3),
    position (T, 3)) and their finger pose filtered (module docstring)."""
    out = type(state)(state.hand_pose.copy(), state.wrist_rot.copy(), state.wrist_pos.copy())
    rel_pos = np.einsum("tji,tj->ti", obj_rot, state.wrist_pos - obj_pos)
    rel_rot = np.einsum("tji,tjk->tik", obj_rot, state.wrist_rot)
    rel_q = np.asarray(rotations.matrix_to_quat(rel_rot))
    for a, b in frame_runs(frames):
        p = _filter(rel_pos[a:b], median, sigma)
        q = _quat_filter(rel_q[a:b], median, sigma)
        r = np.asarray(rotations.quat_to_matrix(q))
        out.wrist_pos[a:b] = obj_pos[a:b] + np.einsum("tij,tj->ti", obj_rot[a:b], p)
        out.wrist_rot[a:b] = np.einsum("tij,tjk->tik", obj_rot[a:b], r)
        out.hand_pose[a:b] = _filter(state.hand_pose[a:b], median, sigma)
    return out


def _odd_pad(x: np.ndarray, front: int, back: int) -> np.ndarray:
    """``x`` extended by point reflection about its end values (``2 x_0 - x_k``): a filter then
    keeps a linear trend at the ends (edge repetition bends a reach by ~sigma x speed)."""
    head = 2 * x[:1] - x[1:front + 1][::-1] if front else x[:0]
    tail = 2 * x[-1:] - x[-back - 1:-1][::-1] if back else x[:0]
    return np.concatenate([head, x, tail])


def smooth_free(state: Any, obj_rot: np.ndarray, obj_pos: np.ndarray, frames: np.ndarray,
                median: int, sigma: float) -> Any:
    """A copy of ``state`` whose runs *outside* ``frames`` (T,) have their wrist pose in the
    object frame and finger pose filtered as in :func:`smooth_relative`; each run is filtered
    together with up to ``max(median // 2, 3 sigma)`` frames of context on each side, which
    keep their values, and at the demo's ends the positions and finger angles are extended by
    point reflection (a reach in the first frames keeps its speed)."""
    out = type(state)(state.hand_pose.copy(), state.wrist_rot.copy(), state.wrist_pos.copy())
    n, pad = len(frames), max(median // 2, int(np.ceil(3 * sigma)))
    rel_pos = np.einsum("tji,tj->ti", obj_rot, state.wrist_pos - obj_pos)
    rel_q = np.asarray(rotations.matrix_to_quat(np.einsum("tji,tjk->tik", obj_rot,
                                                          state.wrist_rot)))
    for a, b in frame_runs(~np.asarray(frames, dtype=bool)):
        lo, hi = max(0, a - pad), min(n, b + pad)
        front = min(pad, hi - lo - 1) if lo == 0 else 0
        back = min(pad, hi - lo - 1) if hi == n else 0
        keep = slice(front + a - lo, front + b - lo)
        p = _filter(_odd_pad(rel_pos[lo:hi], front, back), median, sigma)[keep]
        theta = _filter(_odd_pad(state.hand_pose[lo:hi], front, back), median, sigma)[keep]
        q = np.asarray(rotations.quat_to_matrix(_quat_filter(rel_q[lo:hi], median, sigma)))
        r = q[a - lo:b - lo]
        out.wrist_pos[a:b] = obj_pos[a:b] + np.einsum("tij,tj->ti", obj_rot[a:b], p)
        out.wrist_rot[a:b] = np.einsum("tij,tjk->tik", obj_rot[a:b], r)
        out.hand_pose[a:b] = theta
    return out


def filtered_increments(delta: np.ndarray, frames: np.ndarray, median: int, sigma: float
                        ) -> np.ndarray:
    """Increments (T, k) with each contact run's rows filtered (others unchanged)."""
    out = np.array(delta, float)
    for a, b in frame_runs(frames):
        out[a:b] = _filter(delta[a:b], median, sigma)
    return out
