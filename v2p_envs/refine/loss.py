"""The anatomically weighted contact loss of the geometric refinement (paper appendix
"Geometric & Physical Constraints", table of core hyperparameters).

``Phi(d) = w_pen * relu(-d - d_pen)^2 + w_sep * relu(d - d_sep)^2`` of a signed distance ``d``
(metres, positive outside): no cost inside the contact band ``[-d_pen, d_sep]`` (a pad may sink up
to 3 mm into the object, as soft skin does, and float at most 1 mm above it), quadratic outside.
The per-frame contact loss is ``L_c,t = sum_f w_f * Phi(d(pad_f))`` over the fingers in contact at
t (finger weights thumb..little), plus the penetration half of Phi on every collision point of the
hand (capsule axis samples, ``d = sdf - radius``), weighted by its finger's weight (palm 20): the
paper's loss names only the fingers, but a palm or knuckle inside the object is as implausible as
a fingertip inside it, and the penetration target is measured on the whole hand.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class LossWeights:
    """Hyperparameters of ``Phi`` and ``L_c`` (metres; the paper's table)."""

    finger_weights: tuple[float, float, float, float, float] = (40.0, 20.0, 20.0, 10.0, 10.0)
    d_pen: float = 0.003
    d_sep: float = 0.001
    w_pen: float = 200.0
    w_sep: float = 10.0

    def __post_init__(self) -> None:
        values = (*self.finger_weights, self.d_pen, self.d_sep, self.w_pen, self.w_sep)
        if len(self.finger_weights) != 5 or not all(v >= 0 for v in values):
            raise ValueError(f"LossWeights must be 5 finger weights and values >= 0: {self}")


def penetration_cost(d: Any, w: LossWeights) -> Any:
    """``w_pen * relu(-d - d_pen)^2`` elementwise."""
    return w.w_pen * (-d - w.d_pen).clamp(min=0.0) ** 2


def phi(d: Any, w: LossWeights) -> Any:
    """The two-sided contact penalty ``Phi(d)`` elementwise."""
    return penetration_cost(d, w) + w.w_sep * (d - w.d_sep).clamp(min=0.0) ** 2


def contact_loss(
    pad_d: Any, contact: Any, point_d: Any, point_w: Any, finger_w: Any, w: LossWeights
) -> Any:
    """Per-frame ``L_c`` (F,): pad signed distances (F, 5) with contact flags (F, 5) (float 0/1),
    collision-point clearances (F, N) with weights (F, N) or (N,) (0 = inactive), finger weights
    (5,) tensor."""
    pads = (finger_w * (contact * phi(pad_d, w) + (1.0 - contact) * penetration_cost(pad_d, w)))
    return pads.sum(-1) + (point_w * penetration_cost(point_d, w)).sum(-1)
