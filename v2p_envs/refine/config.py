"""Hyperparameters of the geometric refinement (C1): the paper's table, plus our own settings
(marked "ours") for what the paper leaves open."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from v2p_envs.refine.contact import SEED_RULE, ContactRule
from v2p_envs.refine.loss import LossWeights

STAGES = ("global", "local")


@dataclass(frozen=True)
class GeometricConfig:
    """C1 settings (metres, radians).

    Paper: ``weights`` (finger weights, thresholds, penalties), ``w_reg``, ``w_sm``, the global
    bounds ``trans_bound_m`` / ``rot_bound_rad`` (per component), the local ``search_factor``
    (times the global bounds) and ``pose_bound_rad``, iteration limits and tolerances.
    Ours: ``scale_bounds`` (+-3.5 sigma of the hand/object depth-scale ratio of the
    monocular-error model), the contact rules, the pre-alignment grid, the collision-point
    ``spacing_m``, the active-set ``active_margin_m``, SDF ``candidates`` per point and the
    active-set ``max_rounds``; ``global_slack`` / ``global_stride`` (per-frame slack in the
    global stage, on every ``global_stride``-th contact frame, see
    :func:`v2p_envs.refine.stages.global_stage`); ``w_proj``, an image-consistency prior of the
    global stage: ``w_proj * sum_t |pi_t(w_t') - pi_t(w_t)|^2`` over the wrist's normalised
    image coordinates (camera extrinsics needed), because a monocular estimate is reliable
    across the image and ambiguous along the rays, and contact alone leaves the hand free to
    slide along a handle or around a ball. ``stages`` is the ablation switch: ``()`` skips C1.
    """

    weights: LossWeights = field(default_factory=LossWeights)
    w_reg: float = 1.0
    w_sm: float = 1.0
    trans_bound_m: float = 0.05
    rot_bound_rad: float = 0.1
    scale_bounds: tuple[float, float] = (0.7, 1.3)
    search_factor: float = 0.2
    pose_bound_rad: float = 0.1
    global_maxiter: int = 2000
    global_tol: float = 1e-6
    local_maxiter: int = 2000
    local_tol: float = 1e-7
    stages: tuple[str, ...] = STAGES
    seed_rule: ContactRule = SEED_RULE
    contact_rule: ContactRule = field(default_factory=ContactRule)
    prealign_band_m: float = 0.008
    prealign_step: float = 0.005
    spacing_m: float = 0.006
    active_margin_m: float = 0.02
    candidates: int = 4
    max_rounds: int = 4
    global_slack: bool = True
    w_proj: float = 30.0
    global_stride: int = 5

    def __post_init__(self) -> None:
        bad = [s for s in self.stages if s not in STAGES]
        if bad or len(set(self.stages)) != len(self.stages):
            raise ValueError(f"stages must be distinct names from {STAGES}, got {self.stages}")
        lo, hi = self.scale_bounds
        if not 0 < lo <= 1 <= hi:
            raise ValueError(f"scale_bounds must bracket 1, got {self.scale_bounds}")
        positive = (self.trans_bound_m, self.rot_bound_rad, self.search_factor,
                    self.pose_bound_rad, self.global_tol, self.local_tol, self.spacing_m,
                    self.active_margin_m, self.prealign_step, self.prealign_band_m)
        if min(positive) <= 0 or min(self.w_reg, self.w_sm) < 0:
            raise ValueError(f"GeometricConfig bounds, tolerances, spacings must be > 0: {self}")
        if min(self.global_maxiter, self.local_maxiter, self.candidates, self.max_rounds) < 1:
            raise ValueError(f"GeometricConfig iteration counts must be >= 1: {self}")

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["stages"] = list(self.stages)
        return out
