"""Hyperparameters of the geometric refinement (C1): the paper's table, plus our own settings
(marked "ours") for what the paper leaves open. Reasons: docs/c1_geometric.md."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from v2p_envs.refine.contact import FINAL_RULE, SEED_RULE, ContactRule
from v2p_envs.refine.loss import LossWeights

STAGES = ("global", "local")


@dataclass(frozen=True)
class GeometricConfig:
    """C1 settings (metres, radians, frames); frozen, override with ``dataclasses.replace``.

    Paper: ``weights`` (finger weights, thresholds, penalties), ``w_reg``, ``w_sm``, the global
    bounds ``trans_bound_m`` / ``rot_bound_rad`` (per component), the local ``search_factor``
    (times the global bounds) and ``pose_bound_rad``, iteration limits and tolerances.

    Ours (what the paper leaves open, or additions; reasons in docs/c1_geometric.md):

    * ``scale_bounds``: the depth-scale range; ``prealign_band_m`` / ``prealign_step``: the
      contact-free depth pre-alignment grid.
    * ``seed_rule`` / ``contact_rule``: the contact rules before / after the global stage
      (:mod:`v2p_envs.refine.contact`).
    * ``spacing_m`` (collision-point spacing), ``active_margin_m``, ``candidates``,
      ``max_rounds``: the active-set evaluation of the loss (exact at the end of every solve).
    * Global stage: ``global_fingers`` / ``global_finger_w`` (a finger-pose offset shared by all
      frames, regularised by ``global_finger_w * w_reg |dθ|^2``); ``global_points`` (every
      collision point's penetration in the loss, not only the pads'); ``global_stride`` /
      ``global_frames`` (every ``global_stride``-th contact frame, at most ``global_frames``);
      ``global_starts`` / ``global_starts_max`` / ``global_start_spacing`` (starts from distinct
      pre-alignment scales, with an acceptance test); ``w_proj``, the image-consistency prior
      ``w_proj * sum_t |pi_t(w_t') - pi_t(w_t)|^2`` on the wrist's normalised image coordinates;
      ``w_ray``, the prior ``w_ray * sum_t (r_t . dT)^2`` on the offset along each frame's ray.
    * ``smooth_median_frames`` / ``smooth_sigma_frames``: the temporal filter of the hand's pose
      relative to the object over contact runs, and of the propagated increments
      (:mod:`v2p_envs.refine.smooth`); ``smooth_free`` / ``free_median_frames``: the filter on the
      frames outside ``F_c`` after propagation.
    * ``resolve``, ``resolve_trigger_m``, ``resolve_depth_m``, ``resolve_weight``: the hard
      penetration term ``resolve_weight * w * relu(-d - resolve_depth_m)^2`` of the local stage and
      the resolution pass on every frame deeper than ``resolve_trigger_m``
      (:func:`v2p_envs.refine.stages.resolve_stage`); ``resolve_escalations``: re-runs of the pass
      with a 10x weight on the frames still deeper.
    * ``gap_close``, ``gap_depth_m``: the separation twin ``resolve_weight * w *
      relu(d - gap_depth_m)^2`` on the contact pads of the local stage.
    * ``table_term``: the hard term on every collision point's height above the table top (z = 0).
    * ``object_track``: consolidate the object tracks first (:mod:`v2p_envs.refine.object_track`),
      also when ``stages=()``.
    * ``consistent_skip``: an estimate already consistent with the object is returned unchanged.

    ``stages`` is the ablation switch: ``()`` leaves the hand as estimated (contact flags only).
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
    contact_rule: ContactRule = FINAL_RULE
    prealign_band_m: float = 0.008
    prealign_step: float = 0.005
    spacing_m: float = 0.006
    active_margin_m: float = 0.008
    candidates: int = 4
    max_rounds: int = 4
    global_fingers: bool = True
    global_finger_w: float = 3.0
    global_points: bool = True
    smooth_median_frames: int = 25
    smooth_sigma_frames: float = 3.0
    smooth_free: bool = True
    free_median_frames: int = 7
    resolve: bool = True
    resolve_trigger_m: float = 0.0025
    resolve_depth_m: float = 0.0015
    resolve_weight: float = 1e2
    resolve_escalations: int = 2  # re-runs of the pass, weight x10 each, on frames still deep
    gap_close: bool = True
    table_term: bool = True
    gap_depth_m: float = 0.0015
    consistent_skip: bool = True
    object_track: bool = True
    w_proj: float = 30.0
    w_ray: float = 100.0
    global_stride: int = 5
    global_frames: int = 20
    global_starts: int = 1
    global_starts_max: int = 1
    global_start_spacing: float = 0.03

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
