"""World-from-camera extrinsics (OpenCV axes: +z forward, +x right, +y down) and the camera
the stages assume when a demo carries none.

A demo without ``camera_extrinsics`` (a dataset without calibration) is taken as seen from the
fallback rig: at ``FALLBACK_CAMERA_EYE_M`` looking at ``FALLBACK_CAMERA_TARGET_M``, world z up
(the scene's ``front`` camera, the synthetic videos' ``static`` rig).
"""

from __future__ import annotations

import numpy as np

FALLBACK_CAMERA_EYE_M = (0.1, -0.5, 0.33)
FALLBACK_CAMERA_TARGET_M = (0.0, 0.0, 0.03)


def look_at_extrinsic(
    eye: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0)
) -> np.ndarray:
    """World-from-camera (..., 4, 4), OpenCV convention: at ``eye`` (..., 3) looking at
    ``target`` (..., 3), image 'up' (-y) towards world ``up`` (z by default)."""
    eye, target = np.asarray(eye, dtype=float), np.asarray(target, dtype=float)
    fwd = unit_vector(target - eye)
    right = np.cross(fwd, np.asarray(up, dtype=float))
    if (np.linalg.norm(right, axis=-1) < 1e-6).any():
        raise ValueError("look_at: the viewing direction is parallel to 'up'")
    right = unit_vector(right)
    down = np.cross(fwd, right)
    out = np.zeros((*fwd.shape[:-1], 4, 4))
    out[..., :3, :3] = np.stack([right, down, fwd], axis=-1)  # columns: camera axes in world
    out[..., :3, 3] = eye
    out[..., 3, 3] = 1.0
    return out


def unit_vector(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def fallback_camera_extrinsics() -> np.ndarray:
    """World-from-camera (4, 4) of the fallback rig (see the module docstring)."""
    return look_at_extrinsic(np.array(FALLBACK_CAMERA_EYE_M), np.array(FALLBACK_CAMERA_TARGET_M))
