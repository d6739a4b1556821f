"""Object tracks up to their symmetry: drop the rotation that the observations cannot see.

Depth, masks and render-and-compare scores of a sphere are the same under any rotation, those of
an axially symmetric object under any spin about its axis; with an untextured model the point
tracks cannot see it either. Whatever the tracker reports there is noise, and it is not harmless:
the chain holds the hand rigid in the object's frame over a grasp (C1, C2's rigid holds), so a
spurious spin becomes a wrist swinging round the object (measured on place_orange: the fused
orange track turned 157 degrees over the carry and the held hand went 30 mm into the table).

:func:`observable_rotations` keeps only the observable part of a rotation track (T, 3, 3):
``"spherical"``: the first frame's rotation throughout; ``"axial_z"``: the axis (object z) of
every frame, reached from the previous frame by the smallest rotation (no spin about the axis);
any other symmetry: unchanged. Rotation errors up to symmetry
(:func:`v2p_envs.rotations.object_rotation_error`) are unchanged by construction.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def observable_rotations(rot: np.ndarray, symmetry: str) -> np.ndarray:
    """``rot`` (T, 3, 3) with the unobservable rotation of ``symmetry`` removed (module doc)."""
    rot = np.asarray(rot, dtype=float)
    if rot.ndim != 3 or rot.shape[1:] != (3, 3):
        raise ValueError(f"rotations: expected (T, 3, 3), got {rot.shape}")
    if symmetry == "spherical":
        return np.repeat(rot[:1], len(rot), axis=0)
    if symmetry != "axial_z":
        return rot.copy()
    out = rot.copy()
    for t in range(1, len(rot)):
        prev_axis, axis = out[t - 1][:, 2], rot[t][:, 2]
        swing, _ = Rotation.align_vectors(axis[None], prev_axis[None])
        out[t] = swing.as_matrix() @ out[t - 1]
    return out
