"""Reward terms: pure functions of tracking errors; the paper's scales and weights in one table.

``r_imit = sum_k w_k exp(-alpha_k * e_k)`` (paper, "Residual Reinforcement Learning", and the
appendix table "Hyperparameter Scales and Weights of the Reward Function Components"). The error
``e_k`` is the L2 distance for positions, the geodesic angle for orientations (up to the object's
symmetry, as in the success rule) and the L1 distance for velocities. For the joint-velocity term
the L1 distance is averaged over the hand's joints (so hands with 12 and 24 joints get comparable
terms; a plain sum would make the kernel ~0 for every hand with many joints); the wrist and object
velocity terms are L1 over their three components. Level-1 / level-2 errors are the mean L2
distance over that level's keypoints. The contact term (residual stage only) is
``r_cont = w_c exp(-alpha_c / (sum_i omega_i F_i + eps))`` with ``F_i`` the magnitude of the net
contact force between fingertip ``i`` and the object (the table's "fingertip normal force"; a
vector sum over fingers would cancel opposing fingers, i.e. punish a good grasp) and ``omega_i``
a proximity weight from the reference: 1 when the reference fingertip is within
``contact_near_m`` of the object surface, falling linearly to 0 at ``contact_far_m``.

The scales, weights and contact distances live in :class:`RewardConfig` (a field of
:class:`~v2p_envs.envs.core.CoreConfig`), whose defaults are the paper's table; the functions
here take them as arguments and hold no weights of their own.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Term:
    """One reward component: its scale alpha, weight w, and the stage that uses it."""

    alpha: float
    weight: float
    stage: str  # "imitation" (both stages) or "residual" (residual stage only)


# The paper's appendix table, verbatim. Keys are the info names: info["reward/<key>"].
REWARD_TABLE: dict[str, Term] = {
    "wrist_pos": Term(40.0, 0.10, "imitation"),
    "wrist_rot": Term(1.0, 0.60, "imitation"),
    "tip_thumb": Term(100.0, 0.90, "imitation"),
    "tip_index": Term(90.0, 0.80, "imitation"),
    "tip_middle": Term(80.0, 0.75, "imitation"),
    "tip_ring": Term(60.0, 0.60, "imitation"),
    "tip_little": Term(60.0, 0.60, "imitation"),
    "level1": Term(50.0, 0.50, "imitation"),
    "level2": Term(40.0, 0.30, "imitation"),
    "wrist_linvel": Term(1.0, 0.10, "imitation"),
    "wrist_angvel": Term(1.0, 0.05, "imitation"),
    "joint_vel": Term(1.0, 0.10, "imitation"),
    "object_pos": Term(80.0, 5.00, "residual"),
    "object_rot": Term(3.0, 1.00, "residual"),
    "object_linvel": Term(1.0, 0.10, "residual"),
    "object_angvel": Term(1.0, 0.10, "residual"),
    "contact": Term(1.0, 1.00, "residual"),
}


@dataclass(frozen=True)
class RewardConfig:
    """The reward's scales and weights (``terms``, default the paper's table) and the contact
    term's proximity weighting and epsilon. Override with ``dataclasses.replace``."""

    terms: Mapping[str, Term] = field(default_factory=lambda: dict(REWARD_TABLE))
    contact_near_m: float = 0.01
    contact_far_m: float = 0.03
    contact_eps: float = 1e-6


def kernel(error: np.ndarray, term: Term) -> np.ndarray:
    """``w exp(-alpha e)`` elementwise."""
    return term.weight * np.exp(-term.alpha * error)


def contact_reward(tip_force: np.ndarray, omega: np.ndarray, term: Term, eps: float
                   ) -> np.ndarray:
    """``w exp(-alpha / (sum_i omega_i F_i + eps))`` for forces (N, n_tips) >= 0."""
    total = (omega * tip_force).sum(-1)
    return term.weight * np.exp(-term.alpha / (total + eps))


def proximity_weights(tip_surface_distance_m: np.ndarray, near_m: float, far_m: float
                      ) -> np.ndarray:
    """omega in [0, 1]: 1 within ``near_m`` of the surface, 0 beyond ``far_m``."""
    return np.clip((far_m - tip_surface_distance_m) / (far_m - near_m), 0.0, 1.0)


def terms_for(fingers: tuple[str, ...], residual: bool,
              table: Mapping[str, Term] = REWARD_TABLE) -> tuple[str, ...]:
    """The active term names for a hand's fingers and stage (4-finger hands drop tip_little)."""
    out = []
    for key, term in table.items():
        if key.startswith("tip_") and key[4:] not in fingers:
            continue
        if term.stage == "residual" and not residual:
            continue
        out.append(key)
    return tuple(out)


def kernels(errors: np.ndarray, alpha: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """All kernel terms at once: errors (N, K) with per-column alpha, w (K,) -> (N, K)."""
    return weight * np.exp(-alpha * errors)
