"""Rotation helpers: wxyz quaternions, rotation matrices and axis-angle vectors, numpy and torch.

Conventions (the project's, and MuJoCo's):

* quaternions are ``(w, x, y, z)``, Hamilton product, unit norm; ``q`` and ``-q`` are the same
  rotation, and functions that return quaternions return the representative with ``w >= 0``;
* rotations are active: ``quat_to_matrix(q) @ v == quat_rotate(q, v)`` rotates the vector ``v``;
* axis-angle is ``axis * angle`` with the angle in radians (MANO's pose format, scipy's "rotvec");
* every function takes arbitrary leading (batch) dimensions; two-input functions broadcast them.

numpy in gives numpy out, torch in gives torch out (same dtype and device). The numpy paths are
thin wrappers over :class:`scipy.spatial.transform.Rotation`, whose quaternions are ``xyzw``: the
reordering happens here and nowhere else. The torch paths are written here, differentiable
everywhere that matters, including the zero rotation: ``pytorch_kinematics.transforms`` has the
same formulas in wxyz, but its axis-angle conversion has a NaN gradient at angle 0 (a ``where``
over ``sin(x)/x``), is deprecated there, and importing it costs about 1 s. Quaternion products and
vector rotations are one formula for both backends, simpler than a round trip through scipy.

Torch is never imported by this module: a tensor can only reach it if the caller has imported torch.
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch

    Array = np.ndarray | torch.Tensor
else:
    Array = Any

__all__ = [
    "as_rotation_matrix",
    "axis_angle_to_matrix",
    "axis_angle_to_quat",
    "geodesic_angle",
    "is_torch",
    "matrix_to_axis_angle",
    "matrix_to_quat",
    "quat_conjugate",
    "quat_multiply",
    "quat_normalize",
    "quat_rotate",
    "quat_to_axis_angle",
    "quat_to_matrix",
]

_SMALL_ANGLE2 = 1e-6  # squared angle (rad^2) below which Taylor series replace sin(x)/x
# skew(a) = reshape(a @ _SKEW, (3, 3)), the cross-product matrix: skew(a) @ v == a x v
_SKEW = np.array(
    [[0, 0, 0, 0, 0, -1, 0, 1, 0], [0, 0, 1, 0, 0, 0, -1, 0, 0], [0, -1, 0, 1, 0, 0, 0, 0, 0]],
    dtype=float,
)


def is_torch(x: object) -> bool:
    """True if ``x`` is a ``torch.Tensor`` (without importing torch)."""
    torch_mod = sys.modules.get("torch")
    return torch_mod is not None and isinstance(x, torch_mod.Tensor)


def _torch() -> Any:
    import torch

    return torch


def _stack(parts: list[Any], like: Array, axis: int = -1) -> Array:
    return _torch().stack(parts, dim=axis) if is_torch(like) else np.stack(parts, axis=axis)


def _pair(a: Any, b: Any) -> tuple[Array, Array]:
    """Bring two inputs to the same backend (torch wins) and a common float dtype."""
    if is_torch(a) or is_torch(b):
        torch = _torch()
        ref = a if is_torch(a) else b
        return (
            torch.as_tensor(a, dtype=ref.dtype, device=ref.device),
            torch.as_tensor(b, dtype=ref.dtype, device=ref.device),
        )
    a, b = np.asarray(a), np.asarray(b)
    dtype = np.result_type(a.dtype, b.dtype, np.float32)
    return a.astype(dtype, copy=False), b.astype(dtype, copy=False)


def _np(x: Any) -> np.ndarray:
    x = np.asarray(x)
    return x.astype(np.result_type(x.dtype, np.float32), copy=False)


def _scipy(flat_fn: Any, x: np.ndarray, tail: int, out_dtype: Any) -> np.ndarray:
    """Apply a scipy function of a flat batch to ``x`` with ``tail`` trailing core dims."""
    lead = x.shape[: x.ndim - tail]
    out = flat_fn(x.reshape((-1,) + x.shape[x.ndim - tail :]).astype(np.float64))
    return out.reshape(lead + out.shape[1:]).astype(out_dtype, copy=False)


def _rotation() -> Any:
    from scipy.spatial.transform import Rotation

    return Rotation


def _check_tail(x: Array, tail: tuple[int, ...], name: str) -> None:
    if tuple(x.shape[x.ndim - len(tail) :]) != tail or x.ndim < len(tail):
        dims = ", ".join(str(d) for d in tail)
        raise ValueError(f"{name} must have shape (..., {dims}), got {tuple(x.shape)}")


# --- quaternion algebra (one formula for both backends) -----------------------------------------


def quat_normalize(q: Array) -> Array:
    """Unit quaternion(s) ``q / |q|``, shape (..., 4); the sign is kept."""
    q = q if is_torch(q) else _np(q)
    _check_tail(q, (4,), "q")
    norm = (
        (q * q).sum(-1, keepdims=True) ** 0.5 if not is_torch(q) else q.norm(dim=-1, keepdim=True)
    )
    return q / norm


def quat_conjugate(q: Array) -> Array:
    """Conjugate ``(w, -x, -y, -z)``: the inverse rotation of a unit quaternion, shape (..., 4)."""
    q = q if is_torch(q) else _np(q)
    _check_tail(q, (4,), "q")
    return _stack([q[..., 0], -q[..., 1], -q[..., 2], -q[..., 3]], q)


def quat_multiply(a: Array, b: Array) -> Array:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``), shapes broadcast, (..., 4)."""
    a, b = _pair(a, b)
    _check_tail(a, (4,), "a")
    _check_tail(b, (4,), "b")
    aw, ax, ay, az = (a[..., i] for i in range(4))
    bw, bx, by, bz = (b[..., i] for i in range(4))
    return _stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        a,
    )


def _cross(u: Array, v: Array) -> Array:
    return _stack(
        [
            u[..., 1] * v[..., 2] - u[..., 2] * v[..., 1],
            u[..., 2] * v[..., 0] - u[..., 0] * v[..., 2],
            u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0],
        ],
        u,
    )


def quat_rotate(q: Array, v: Array) -> Array:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4); shapes broadcast."""
    q, v = _pair(q, v)
    _check_tail(q, (4,), "q")
    _check_tail(v, (3,), "v")
    u, w = q[..., 1:], q[..., :1]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


# --- conversions ---------------------------------------------------------------------------------


def quat_to_matrix(q: Array) -> Array:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) wxyz; ``q`` is normalised first."""
    if not is_torch(q):
        q = _np(q)
        _check_tail(q, (4,), "q")
        return _scipy(
            lambda f: _rotation().from_quat(f[:, [1, 2, 3, 0]]).as_matrix(), q, 1, q.dtype
        )
    w, x, y, z = (c for c in quat_normalize(q).unbind(-1))
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    torch = _torch()
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def matrix_to_quat(m: Array) -> Array:
    """Unit quaternions (..., 4) wxyz with ``w >= 0`` of rotation matrices (..., 3, 3)."""
    if not is_torch(m):
        m = _np(m)
        _check_tail(m, (3, 3), "m")
        return _scipy(
            lambda f: _rotation().from_matrix(f).as_quat(canonical=True)[:, [3, 0, 1, 2]],
            m,
            2,
            m.dtype,
        )
    _check_tail(m, (3, 3), "m")
    torch = _torch()
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m.reshape(m.shape[:-2] + (9,)).unbind(-1)
    # Each candidate row equals 4 q_i * q; the one with the largest |q_i| is best conditioned.
    cands = torch.stack(
        [
            torch.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], dim=-1),
            torch.stack([m21 - m12, 1 + m00 - m11 - m22, m10 + m01, m02 + m20], dim=-1),
            torch.stack([m02 - m20, m10 + m01, 1 - m00 + m11 - m22, m12 + m21], dim=-1),
            torch.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], dim=-1),
        ],
        dim=-2,
    )
    best = torch.diagonal(cands, dim1=-2, dim2=-1).argmax(dim=-1)
    index = best[..., None, None].expand(best.shape + (1, 4))
    q = quat_normalize(cands.gather(-2, index).squeeze(-2))
    return torch.where(q[..., :1] < 0, -q, q)


def axis_angle_to_matrix(aa: Array) -> Array:
    """Rotation matrices (..., 3, 3) of axis-angle vectors (..., 3) (Rodrigues' formula)."""
    if not is_torch(aa):
        aa = _np(aa)
        _check_tail(aa, (3,), "aa")
        return _scipy(lambda f: _rotation().from_rotvec(f).as_matrix(), aa, 1, aa.dtype)
    _check_tail(aa, (3,), "aa")
    torch = _torch()
    t2 = (aa * aa).sum(-1)[..., None, None]
    small = t2 < _SMALL_ANGLE2
    t = torch.where(small, torch.ones_like(t2), t2).sqrt()  # safe: no sqrt(0) in the graph
    # R = I + a K + b K^2 with a = sin(t)/t and b = (1 - cos t)/t^2 = (sin(t/2)/(t/2))^2 / 2.
    a = torch.where(small, 1 - t2 / 6 + t2 * t2 / 120, torch.sin(t) / t)
    b = torch.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, 0.5 * (torch.sin(t / 2) / (t / 2)) ** 2)
    k = (aa @ torch.as_tensor(_SKEW, dtype=aa.dtype, device=aa.device)).unflatten(-1, (3, 3))
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device)
    return eye + a * k + b * (k @ k)


def axis_angle_to_quat(aa: Array) -> Array:
    """Unit quaternions (..., 4) wxyz of axis-angle vectors (..., 3); ``w >= 0`` if angle <= pi."""
    if not is_torch(aa):
        aa = _np(aa)
        _check_tail(aa, (3,), "aa")
        return _scipy(
            lambda f: _rotation().from_rotvec(f).as_quat()[:, [3, 0, 1, 2]], aa, 1, aa.dtype
        )
    _check_tail(aa, (3,), "aa")
    torch = _torch()
    t2 = (aa * aa).sum(-1, keepdim=True)
    small = t2 < _SMALL_ANGLE2
    t = torch.where(small, torch.ones_like(t2), t2).sqrt()
    w = torch.where(small, 1 - t2 / 8 + t2 * t2 / 384, torch.cos(t / 2))
    s = torch.where(small, 0.5 - t2 / 48 + t2 * t2 / 3840, torch.sin(t / 2) / t)
    return torch.cat([w, aa * s], dim=-1)


def quat_to_axis_angle(q: Array) -> Array:
    """Axis-angle vectors (..., 3), angle in [0, pi], of quaternions (..., 4) wxyz (normalised)."""
    if not is_torch(q):
        q = _np(q)
        _check_tail(q, (4,), "q")
        return _scipy(
            lambda f: _rotation().from_quat(f[:, [1, 2, 3, 0]]).as_rotvec(), q, 1, q.dtype
        )
    torch = _torch()
    q = quat_normalize(q)
    q = torch.where(q[..., :1] < 0, -q, q)
    w, v = q[..., :1], q[..., 1:]
    s2 = (v * v).sum(-1, keepdim=True)
    small = s2 < _SMALL_ANGLE2
    s = torch.where(small, torch.ones_like(s2), s2).sqrt()
    # angle / |v| = 2 atan2(|v|, w) / |v|, with its series 2/w (1 - |v|^2 / (3 w^2)) near identity.
    factor = torch.where(small, 2 / w * (1 - s2 / (3 * w * w)), 2 * torch.atan2(s, w) / s)
    return v * factor


def matrix_to_axis_angle(m: Array) -> Array:
    """Axis-angle vectors (..., 3), angle in [0, pi], of rotation matrices (..., 3, 3)."""
    if not is_torch(m):
        m = _np(m)
        _check_tail(m, (3, 3), "m")
        return _scipy(lambda f: _rotation().from_matrix(f).as_rotvec(), m, 2, m.dtype)
    return quat_to_axis_angle(matrix_to_quat(m))


def as_rotation_matrix(rot: Array, name: str = "rot", tol: float = 1e-3) -> Array:
    """Checked rotation matrices (..., 3, 3) from matrices (..., 3, 3) or wxyz (..., 4).

    Quaternions are normalised (a zero norm raises); matrices must be orthonormal within ``tol``
    with determinant +1 (a reflection raises). Errors are ``ValueError`` naming ``name``.
    """
    rot = rot if is_torch(rot) else _np(rot)
    is_quat = rot.ndim >= 1 and rot.shape[-1] == 4
    if not is_quat and (rot.ndim < 2 or tuple(rot.shape[-2:]) != (3, 3)):
        raise ValueError(f"{name} must have shape (..., 3, 3) or (..., 4) (wxyz), got {rot.shape}")
    check = rot.detach() if is_torch(rot) else rot
    if (check.numel() if is_torch(check) else check.size) == 0:
        return quat_to_matrix(rot) if is_quat else rot
    if is_quat:
        if float(((check * check).sum(-1)).min()) < 1e-16:
            raise ValueError(f"{name} quaternion has zero norm")
        return quat_to_matrix(rot)
    gram = check.swapaxes(-1, -2) @ check
    eye = _torch().eye(3, dtype=gram.dtype, device=gram.device) if is_torch(gram) else np.eye(3)
    err = float(abs(gram - eye).max())
    det = float((_cross(check[..., 0, :], check[..., 1, :]) * check[..., 2, :]).sum(-1).min())
    if err > tol or det < 0:
        raise ValueError(
            f"{name} must hold rotation matrices: max |R^T R - I| = {err:.3g}, min det = {det:.3g}"
        )
    return rot


def geodesic_angle(a: Array, b: Array) -> Array:
    """Angle (radians, in [0, pi]) of the relative rotation between ``a`` and ``b``, shape (...,).

    ``a`` and ``b`` are both wxyz quaternions (..., 4) or both rotation matrices (..., 3, 3); their
    leading dimensions broadcast. Uses ``atan2``, accurate near 0 and near pi (unlike ``arccos``).
    """
    a, b = _pair(a, b)
    atan2 = _torch().atan2 if is_torch(a) else np.arctan2
    if a.shape[-1] == 4 and b.shape[-1] == 4:
        rel = quat_multiply(quat_conjugate(a), b)
        sin_half = ((rel[..., 1:] ** 2).sum(-1)) ** 0.5
        return 2 * atan2(sin_half, abs(rel[..., 0]))
    _check_tail(a, (3, 3), "a")
    _check_tail(b, (3, 3), "b")
    rel = a.swapaxes(-1, -2) @ b
    vee = _stack(
        [
            rel[..., 2, 1] - rel[..., 1, 2],
            rel[..., 0, 2] - rel[..., 2, 0],
            rel[..., 1, 0] - rel[..., 0, 1],
        ],
        rel,
    )
    sin_t = 0.5 * ((vee * vee).sum(-1)) ** 0.5
    cos_t = 0.5 * (rel[..., 0, 0] + rel[..., 1, 1] + rel[..., 2, 2] - 1)
    return atan2(sin_t, cos_t)


def matrix_angle(rot_a: np.ndarray, rot_b: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad) between rotation matrices (..., 3, 3), numpy."""
    cos = 0.5 * (np.einsum("...ij,...ij->...", rot_a, rot_b) - 1.0)
    return np.arccos(np.minimum(np.maximum(cos, -1.0), 1.0))


def object_rotation_error(rot: np.ndarray, ref: np.ndarray, symmetry: str) -> np.ndarray:
    """Rotation error (rad) of matrices (..., 3, 3) up to an object's symmetry, as ADD-S
    scores it: none for ``"spherical"``, the angle between the z axes for ``"axial_z"``, the
    geodesic angle otherwise."""
    if symmetry == "spherical":
        return np.zeros(rot.shape[:-2])
    if symmetry == "axial_z":
        cos = (rot[..., :, 2] * ref[..., :, 2]).sum(-1)
        return np.arccos(np.minimum(np.maximum(cos, -1.0), 1.0))
    return matrix_angle(rot, ref)
