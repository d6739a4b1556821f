"""Early termination when tracking is lost, with a curriculum on the thresholds.

Evaluation thresholds (the public ManipTrans rule, as the project issue gives it): object 2 cm and
30 degrees (rotation up to the object's symmetry); fingertip errors thumb 4, index 4.5, middle 5,
ring 6, little 6 cm; mean level-1 keypoint error 7 cm, mean level-2 error 8 cm. Checks start after
``GRACE_STEPS`` steps of an episode (a reset state is not yet settled). During training every
threshold is multiplied by a curriculum factor that falls linearly from ``start`` to 1 over
``steps`` environment steps (counted over all copies of the environment object); evaluation
always uses factor 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRACE_STEPS = 8
TIP_THRESHOLDS_M = {"thumb": 0.04, "index": 0.045, "middle": 0.05, "ring": 0.06, "little": 0.06}
LEVEL1_THRESHOLD_M = 0.07
LEVEL2_THRESHOLD_M = 0.08
OBJECT_POS_THRESHOLD_M = 0.02
OBJECT_ROT_THRESHOLD_RAD = float(np.deg2rad(30.0))


@dataclass(frozen=True)
class Curriculum:
    """Threshold factor ``start`` -> 1 linearly over ``steps`` env steps: all the steps the
    environment object has taken (over every copy of a vector env)."""

    start: float = 2.0
    steps: int = 2_000_000

    def factor(self, env_steps: int) -> float:
        if self.steps <= 0:
            return 1.0
        frac = min(1.0, env_steps / self.steps)
        return float(self.start + (1.0 - self.start) * frac)


def thresholds(columns: list[str]) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """For error columns named like the reward terms: (indices of the checked columns, their
    evaluation thresholds, the failure reason of each: tips / level1 / level2 / object_*)."""
    idx, thr, why = [], [], []
    for k, name in enumerate(columns):
        if name.startswith("tip_"):
            idx.append(k), thr.append(TIP_THRESHOLDS_M[name[4:]]), why.append("tips")
        elif name in ("level1", "level2", "object_pos", "object_rot"):
            value = {"level1": LEVEL1_THRESHOLD_M, "level2": LEVEL2_THRESHOLD_M,
                     "object_pos": OBJECT_POS_THRESHOLD_M,
                     "object_rot": OBJECT_ROT_THRESHOLD_RAD}[name]
            idx.append(k), thr.append(value), why.append(name)
    return np.array(idx), np.array(thr), why


def exceeded(errors: np.ndarray, threshold: np.ndarray, factor: float | np.ndarray) -> np.ndarray:
    """(N, m) errors of the checked columns vs thresholds (m,) x factor (scalar or (N,))."""
    f = np.asarray(factor, dtype=float)
    return errors > threshold * (f[..., None] if f.ndim else f)
