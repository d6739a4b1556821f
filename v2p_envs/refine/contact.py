"""Contact frames ``F_c`` of a monocular hand-object estimate: per-finger contact flags from
fingertip-pad-to-surface distances, with temporal smoothing and hysteresis.

**Rule** (:func:`contact_flags`), per finger, on the pad's signed distance to the manipulated
object (``d``, metres; :mod:`v2p_envs.refine.model`):

1. *smoothing*: a running median over ``median_frames`` frames (odd), which removes single-frame
   jitter and the short tracking glitches of the object estimate without delaying edges;
2. *hysteresis*: a finger enters contact when the smoothed ``|d|`` drops below ``on_m`` and leaves
   when it exceeds ``off_m`` (``off_m > on_m``), so noise around one threshold does not chatter;
3. *clean-up*: gaps of at most ``max_gap`` frames inside a contact are filled and contacts
   shorter than ``min_frames`` frames are dropped;
4. *grasp*: a frame is a contact frame when at least ``min_fingers`` fingers are in contact (an
   opposing pair: one pad near the surface is usually a hand passing by); fingers of frames that
   are not contact frames are cleared.

**Where the distances are measured.** A monocular depth-scale error slides the whole hand along
the camera rays: a 20 % mismatch between hand and object depth puts the raw hand ~12 cm from the
object it holds, where no distance threshold sees contact. So the rule is applied twice: first
on the raw hand after a contact-free depth pre-alignment (:func:`prealign_scale`: the depth scale
about the camera centre that brings the most fingertip pads within ``prealign_band_m`` of the
surface over the whole demo) with the loose thresholds, to seed the global stage; then on the
hand after the global stage with the final thresholds.
Both sets are recorded in the history. The final rule (``FINAL_RULE``) enters contact at
8 mm, leaves at 15 mm and fills gaps of up to 12 frames (see its comment).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.ndimage import median_filter

from ..runs import mask_runs


@dataclass(frozen=True)
class ContactRule:
    """Thresholds of the contact rule (metres, frames)."""

    on_m: float = 0.004
    off_m: float = 0.010
    median_frames: int = 5
    max_gap: int = 2
    min_frames: int = 4
    min_fingers: int = 2

    def __post_init__(self) -> None:
        if not 0 < self.on_m < self.off_m:
            raise ValueError(f"ContactRule needs 0 < on_m < off_m, got {self.on_m}, {self.off_m}")
        if self.median_frames < 1 or self.median_frames % 2 == 0:
            raise ValueError(f"median_frames must be odd and >= 1, got {self.median_frames}")
        if min(self.max_gap, self.min_frames, self.min_fingers) < 0 or self.min_fingers > 5:
            raise ValueError(f"bad ContactRule counts: {self}")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


SEED_RULE = ContactRule(on_m=0.015, off_m=0.025)  # before the global stage (residual biases)
# After the global stage: a monocular hand's pad is ~6.5 mm off by finger noise alone, so
# contact starts at 8 mm; gaps up to 12 frames (the longest object-tracker jump of the error
# model, during which the estimated object leaves a hand that still holds it) are filled.
FINAL_RULE = ContactRule(on_m=0.008, off_m=0.015, max_gap=12)


def _hysteresis(x: np.ndarray, on: float, off: float) -> np.ndarray:
    out = np.zeros(x.shape, dtype=bool)
    state = False
    for t, v in enumerate(x):
        state = v < on if not state else v <= off
        out[t] = state
    return out


def contact_flags(pad_distance: np.ndarray, rule: ContactRule) -> np.ndarray:
    """Per-finger contact flags (T, 5) from pad signed distances (T, 5), metres."""
    d = np.abs(np.asarray(pad_distance, dtype=float))
    if d.ndim != 2 or d.shape[1] != 5:
        raise ValueError(f"pad distances must be (T, 5), got {d.shape}")
    if rule.median_frames > 1:
        d = median_filter(d, size=(rule.median_frames, 1), mode="nearest")
    flags = np.stack([_hysteresis(d[:, f], rule.on_m, rule.off_m) for f in range(5)], axis=1)
    for f in range(5):
        col = flags[:, f]
        for a, b in mask_runs(~col):  # fill short gaps inside a contact
            if 0 < a and b < len(col) and b - a <= rule.max_gap:
                col[a:b] = True
        for a, b in mask_runs(col):
            if b - a < rule.min_frames:
                col[a:b] = False
    frames = flags.sum(axis=1) >= max(rule.min_fingers, 1)
    flags[~frames] = False
    return flags


def prealign_scale(pad_distance_at: Any, scales: np.ndarray, band_m: float, tie: float = 0.95
                   ) -> tuple[float, Any]:
    """The depth scale (from ``scales``) whose pads are within ``band_m`` of the surface most
    often: ``pad_distance_at(s)`` gives the (T, 5) pad signed distances at scale s. Scales with
    at least ``tie`` times the best count tie, and go to the one closest to 1 (an estimate that
    is already right stays put). Returns (scale, per-scale counts)."""
    counts = np.array([(np.abs(pad_distance_at(s)) < band_m).sum() for s in scales])
    best = np.flatnonzero(counts >= tie * counts.max())
    return float(scales[best[np.argmin(np.abs(scales[best] - 1.0))]]), counts


def frame_runs(frames: np.ndarray) -> list[list[int]]:
    """[start, stop) intervals of a boolean (T,) frame mask, as JSON-friendly lists."""
    return [[a, b] for a, b in mask_runs(np.asarray(frames, dtype=bool))]


def nearest_contact(frames: np.ndarray) -> np.ndarray:
    """For each frame t (T,), the contact frame nearest to it, ``argmin_{i in F_c} |t - i|`` (the
    earlier one on a tie); contact frames map to themselves. ``frames`` must have a True."""
    idx = np.flatnonzero(frames)
    if idx.size == 0:
        raise ValueError("no contact frames")
    t = np.arange(len(frames))
    pos = np.searchsorted(idx, t)
    left = idx[np.clip(pos - 1, 0, idx.size - 1)]
    right = idx[np.clip(pos, 0, idx.size - 1)]
    return np.where(np.abs(t - left) <= np.abs(right - t), left, right)
