"""Hyperparameters of the geometric refinement (C1): the paper's table, plus our own settings
(marked "ours") for what the paper leaves open."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from v2p_envs.refine.contact import FINAL_RULE, SEED_RULE, ContactRule
from v2p_envs.refine.loss import LossWeights

STAGES = ("global", "local")


@dataclass(frozen=True)
class GeometricConfig:
    """C1 settings (metres, radians).

    Paper: ``weights`` (finger weights, thresholds, penalties), ``w_reg``, ``w_sm``, the global
    bounds ``trans_bound_m`` / ``rot_bound_rad`` (per component), the local ``search_factor``
    (times the global bounds) and ``pose_bound_rad``, iteration limits and tolerances.

    Ours (what the paper leaves open, or additions, each with its reason):

    * ``scale_bounds``: +-3.5 sigma of the hand/object depth-scale ratio of the monocular-error
      model; ``prealign_band_m`` / ``prealign_step``: the contact-free depth pre-alignment grid.
    * ``seed_rule`` / ``contact_rule``: the contact rules before / after the global stage
      (:mod:`v2p_envs.refine.contact`). The final rule enters contact at 8 mm and leaves at
      15 mm (a pad of a monocular hand is ~6.5 mm off by finger noise alone, so a 4 mm entry
      found a quarter of a hold) and fills gaps of up to 12 frames (the longest object-tracker
      jump of the error model: a jump takes the object away from a hand that still holds it).
    * ``spacing_m`` (collision-point spacing), ``active_margin_m``, ``candidates``,
      ``max_rounds``: the active-set evaluation of the loss (exact at the end of every solve).
    * ``global_fingers``: a finger-pose offset shared by all frames in the global stage (the
      estimator's per-demo articulation bias), its regulariser ``global_finger_w * w_reg
      |dθ|^2`` (at 1 the offset traded against the depth scale: on HoldMicrophone the scale
      stopped at 1.03 where the hand needed ~1.12, the fingers curling further round the handle
      instead; relative-error reduction >= 50 % on 6/8 tasks at 1 and at 10, 8/8 at 3);
      ``global_points``: the penetration of all
      collision points enters the global loss (not only the pads); ``global_stride`` /
      ``global_frames``: the global stage uses every ``global_stride``-th contact frame, at most
      ``global_frames`` of them; ``global_starts`` / ``global_starts_max`` /
      ``global_start_spacing``: starts from the best distinct pre-alignment scales, with an
      acceptance test (the solve keeps at least the pre-alignment's count of pads in its band
      over the whole demo; see :mod:`v2p_envs.refine.geometric`); ``w_proj``, an
      image-consistency prior of the global stage: ``w_proj * sum_t |pi_t(w_t') - pi_t(w_t)|^2``
      over the wrist's normalised image coordinates (camera extrinsics needed), because a
      monocular estimate is reliable across the image and ambiguous along the rays, and contact
      alone leaves the hand free to slide along a handle or around a ball (see
      :func:`v2p_envs.refine.stages.global_stage`);
      ``w_ray``, a prior ``w_ray * sum_t (r_t . dT)^2`` on the offset's component along each
      frame's unit ray ``r_t``: in the error model depth errors are scale errors about the
      camera (6 % per estimator, carried by ``s``) and the offsets are ~5 mm, while ``s`` and
      an along-ray ``dT`` trade off freely in the contact loss; without it a hollow object (a
      mug) let the hand slide 6 cm along the rays to a second contact-consistent placement.
    * ``smooth_median_frames`` / ``smooth_sigma_frames``: the robust temporal filter of the
      hand's pose relative to the object over contact runs, and of the propagated increments
      (:mod:`v2p_envs.refine.smooth`); ``smooth_free`` / ``free_median_frames``: the filter on
      the frames outside ``F_c`` after propagation (the approach and retreat keep the
      estimators' jitter otherwise; a 7-frame median, since a 25-frame one would clip the arc
      of a reach and the hand track has no tracker jumps to remove there).
    * ``resolve``, ``resolve_trigger_m``, ``resolve_depth_m``, ``resolve_weight``: the hard
      penetration term ``resolve_weight * w * relu(-d - resolve_depth_m)^2`` added to the local
      stage, and the resolution pass on every frame still deeper than ``resolve_trigger_m``
      (:func:`v2p_envs.refine.stages.resolve_stage`): the paper's Phi is free down to 3 mm and
      prices deeper penetration in metres^2 against a regulariser in radians^2, which leaves
      curled fingers 5-10 mm inside the object; the depth (1.5 mm) keeps a margin below the
      3 mm target for the collision points' 6 mm spacing. ``resolve_escalations``: frames
      still deeper than the trigger after the pass get it again with a 10x weight (at most
      that many times; PourCup's frame 40 needed 1e3 to lift a curled little finger out).
    * ``gap_close``, ``gap_depth_m``: the separation twin of the hard term, ``resolve_weight *
      w * relu(d - gap_depth_m)^2`` on the contact pads of the local stage: the paper's
      separation penalty (10 (d - 1 mm)^2 in metres^2) is outweighed by the radian-scale
      regulariser for a pad 8 mm off, which left Hammer's index and middle pads 7-9 mm from
      the handle in every contact frame.
    * ``table_term``: the hard term's form on every collision point's height above the table
      top (world z = 0, the plane the object track rests objects on), in all three stages: C1
      saw only the object and pushed hands up to 27 mm into the table where a hand estimate
      was low relative to the object (pour_cup, pour_mug, hammer, use_toothbrush), which C2's
      table clearance then had to undo by moving the grasp.
    * ``object_track``: the object tracks are consolidated first
      (:mod:`v2p_envs.refine.object_track`: tracker jumps re-filled, jitter smoothed, rests held
      still and lifted out of the table), also in the ``stages=()`` ablation, since it stands for
      the paper's tracker fusion (perception), not for C1.
    * ``consistent_skip``: an estimate that is already consistent with the object (contact
      found, nothing deeper than ``d_pen``, contact pads on average within ``d_pen``) is
      returned unchanged, so a zero-noise input is a fixed point.

    ``stages`` is the ablation switch: ``()`` skips C1.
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
