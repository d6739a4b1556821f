"""Early termination when tracking is lost, with a curriculum on the thresholds.

Evaluation thresholds (the public ManipTrans rule): object 2 cm and 30 degrees
(:data:`v2p_envs.tasks.SUCCESS_POS_M` / ``SUCCESS_ROT_RAD``, rotation up to the object's
symmetry); fingertip errors thumb 4, index 4.5, middle 5, ring 6, little 6 cm; mean level-1
keypoint error 7 cm, mean level-2 error 8 cm (:class:`TerminationConfig`). Checks start after
``grace_steps`` steps of an episode (a reset state is not yet settled). During training every
threshold is multiplied by a curriculum factor that falls linearly from ``start`` to 1 over
``steps`` environment steps (counted over all copies of the environment object); evaluation
always uses factor 1.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from ..tasks import SUCCESS_POS_M, SUCCESS_ROT_RAD

GRACE_STEPS = 8  # the default of TerminationConfig.grace_steps


@dataclass(frozen=True)
class TerminationConfig:
    """Tracking-loss thresholds (metres, radians) at curriculum factor 1 (evaluation)."""

    grace_steps: int = GRACE_STEPS
    tip_m: Mapping[str, float] = field(default_factory=lambda: {
        "thumb": 0.04, "index": 0.045, "middle": 0.05, "ring": 0.06, "little": 0.06})
    level1_m: float = 0.07
    level2_m: float = 0.08
    object_pos_m: float = SUCCESS_POS_M
    object_rot_rad: float = SUCCESS_ROT_RAD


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


def thresholds(columns: list[str], config: TerminationConfig | None = None
               ) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """For error columns named like the reward terms: (indices of the checked columns, their
    evaluation thresholds, the failure reason of each: tips / level1 / level2 / object_*)."""
    cfg = config or TerminationConfig()
    idx, thr, why = [], [], []
    for k, name in enumerate(columns):
        if name.startswith("tip_"):
            idx.append(k), thr.append(cfg.tip_m[name[4:]]), why.append("tips")
        elif name in ("level1", "level2", "object_pos", "object_rot"):
            value = {"level1": cfg.level1_m, "level2": cfg.level2_m,
                     "object_pos": cfg.object_pos_m, "object_rot": cfg.object_rot_rad}[name]
            idx.append(k), thr.append(value), why.append(name)
    return np.array(idx), np.array(thr), why


def exceeded(errors: np.ndarray, threshold: np.ndarray, factor: float | np.ndarray) -> np.ndarray:
    """(N, m) errors of the checked columns vs thresholds (m,) x factor (scalar or (N,))."""
    f = np.asarray(factor, dtype=float)
    return errors > threshold * (f[..., None] if f.ndim else f)
