"""Manipulation phases of a reference, from the reference alone: where in a task an episode fails.

``approach`` before any reference fingertip is within 1 cm of the object surface, ``grasp`` from
then until the reference object has risen 1 cm, ``lift`` while it keeps rising to its highest
point, ``transport`` while it stays up, ``release`` once it is back within 1 cm of its start
height. A reference that never lifts its object stays in ``grasp`` after the first touch.
"""

from __future__ import annotations

from typing import Any

import numpy as np

PHASES = ("approach", "grasp", "lift", "transport", "release")
NEAR_M = 0.01  # a reference fingertip this close to the surface counts as contact
LIFT_M = 0.01  # the reference object this far above its start counts as lifted


def reference_phases(object_z: np.ndarray, tip_surface_m: np.ndarray) -> np.ndarray:
    """Phase index (into :data:`PHASES`) of every frame of a reference, from the object height
    (T,) and the reference fingertips' distances to the object surface (T, n_tips)."""
    t = object_z.size
    rise = object_z - object_z[0]
    touch = np.flatnonzero((tip_surface_m < NEAR_M).any(1))
    up = np.flatnonzero(rise > LIFT_M)
    phase = np.zeros(t, int)
    if touch.size:
        phase[touch[0]:] = 1
    if up.size:
        first_up = up[0]
        peak = first_up + int(np.argmax(object_z[first_up:]))
        phase[first_up:] = 3
        phase[first_up:peak + 1] = 2
        down = np.flatnonzero(rise[peak:] <= LIFT_M)
        if down.size:
            phase[peak + down[0]:] = 4
    return phase


def bank_phases(core: Any, ref: int) -> np.ndarray | None:
    """Phases of reference ``ref`` of an env core's bank (None for a hand-only bank)."""
    if core.task is None:
        return None
    bank = core.bank
    sl = slice(int(bank.offset[ref]), int(bank.offset[ref] + bank.length[ref]))
    return reference_phases(bank.points[sl, -1, 2], bank.tip_surface_m[sl])


def phase_at(phases: np.ndarray | None, frame: int) -> str:
    """The phase name of ``frame`` (clipped to the reference), ``"-"`` without phases."""
    if phases is None:
        return "-"
    return PHASES[int(phases[min(max(frame, 0), phases.size - 1)])]
