"""Refinement of monocular hand-object estimates.

C1, the geometric constraint (:mod:`v2p_envs.refine.geometric`): contact frames, a global scale and
rigid offset of the hand relative to the object, per-frame increments, propagation to non-contact
frames. C2 (physical) comes later. Heavy imports (torch, scipy) happen in the submodules.
"""

from v2p_envs.refine.config import STAGES, GeometricConfig
from v2p_envs.refine.contact import ContactRule, contact_flags, nearest_contact
from v2p_envs.refine.geometric import GeometricResult, refine_geometric
from v2p_envs.refine.loss import LossWeights, phi

__all__ = [
    "STAGES",
    "ContactRule",
    "GeometricConfig",
    "GeometricResult",
    "LossWeights",
    "contact_flags",
    "nearest_contact",
    "phi",
    "refine_geometric",
]
