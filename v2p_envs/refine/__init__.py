"""Refinement stages: C1 on human demos, C2 on robot demos (each ``demo -> demo``).

C1, the geometric constraint (:mod:`v2p_envs.refine.geometric`, rationale in
``docs/c1_geometric.md``): contact frames, a global scale and rigid offset of the hand relative
to the object, per-frame increments, propagation to non-contact frames. C2, the physical
constraint (:mod:`v2p_envs.refine.physical`, ``docs/c2_physical.md``): rigid holds, table
clearance, stability check in simulation, force-closure repair, squeeze adaptation. This package
imports neither :mod:`v2p_envs.envs` nor :mod:`v2p_envs.synth`. Heavy imports (torch, scipy)
happen in the submodules.
"""

from v2p_envs.refine.config import STAGES, GeometricConfig
from v2p_envs.refine.contact import ContactRule, contact_flags, nearest_contact
from v2p_envs.refine.geometric import GeometricResult, detect_contacts, refine_geometric
from v2p_envs.refine.loss import LossWeights, phi

__all__ = [
    "STAGES",
    "ContactRule",
    "GeometricConfig",
    "GeometricResult",
    "LossWeights",
    "contact_flags",
    "detect_contacts",
    "nearest_contact",
    "phi",
    "refine_geometric",
]
