"""Exact signed distance to a task object's primitives, in torch, fast enough for optimisation.

:class:`PrimitiveSDF` evaluates the same analytic formulas as
:meth:`v2p_envs.objects.ObjectDef.signed_distance` (box, cylinder, capsule, sphere; min over the
primitives; metres, object frame, positive outside), but restructured for large batches: each
point's local coordinates in every primitive come from one einsum, and an optional *candidate
list* of primitives per point replaces the min over all primitives by a min over the few nearest
(a mug has 28 primitives, of which a fingertip is near two or three). Candidates are chosen once
from the starting configuration (:meth:`PrimitiveSDF.nearest`); the optimisers re-select them when
their active set is rebuilt, so motion within one solve is bounded by the stage's search range.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from v2p_envs import rotations
from v2p_envs.objects import ObjectDef

_KINDS = ("box", "cylinder", "capsule", "sphere")
_CHUNK = 1 << 15  # points per chunk for the no-grad full evaluations
DENSE_MAX = 6  # up to this many primitives, every point is scored against all of them


def _torch() -> Any:
    import torch

    return torch


def _norm(x: Any) -> Any:
    """Euclidean norm over the last axis with a finite gradient at 0."""
    return ((x * x).sum(-1) + 1e-18).sqrt()


class PrimitiveSDF:
    """Signed distance of an :class:`~v2p_envs.objects.ObjectDef` (torch, float64 by default)."""

    def __init__(self, obj: ObjectDef, dtype: Any = None) -> None:
        torch = _torch()
        dtype = dtype or torch.float64
        self.name = obj.name
        prims = obj.primitives
        rot = np.array([rotations.quat_to_matrix(np.array(p.quat, float)) for p in prims])
        pos = np.array([p.pos for p in prims], float)
        size = np.zeros((len(prims), 3))
        for i, p in enumerate(prims):
            size[i, : len(p.size)] = p.size
        self.n = len(prims)
        self.rot = torch.as_tensor(rot, dtype=dtype)  # (n, 3, 3) object-from-primitive
        self.rot_cat = self.rot.permute(1, 0, 2).reshape(3, 3 * self.n)  # [R_1 | R_2 | ...]
        self.offset = torch.as_tensor(np.einsum("ni,nij->nj", pos, rot), dtype=dtype)  # R^T p
        self.size = torch.as_tensor(size, dtype=dtype)
        self.kind = torch.as_tensor([_KINDS.index(p.kind) for p in prims])
        self.kinds_present = sorted({_KINDS.index(p.kind) for p in prims})
        kinds = np.array([_KINDS.index(p.kind) for p in prims])
        self._by_kind = [(k, torch.as_tensor(np.flatnonzero(kinds == k)))
                         for k in self.kinds_present]
        perm = np.concatenate([np.flatnonzero(kinds == k) for k in self.kinds_present])
        self._order = torch.as_tensor(np.argsort(perm))  # cat-by-kind -> primitive order

    def distances(self, points: Any, prims: Any = None) -> Any:
        """Per-primitive signed distances (..., k) of object-frame points (..., 3): all primitives
        (k = n) when ``prims`` is None, else the primitives indexed by ``prims`` (..., k)."""
        torch = _torch()
        if prims is None:  # one matmul against all primitives' rotations side by side
            local = (points @ self.rot_cat).unflatten(-1, (self.n, 3)) - self.offset
            if len(self.kinds_present) == 1:
                return self._kind(self.kinds_present[0], local, self.size)
            # each kind's formula on its own primitives only, back in primitive order
            parts = [self._kind(k, local[..., idx, :], self.size[idx])
                     for k, idx in self._by_kind]
            return torch.cat(parts, -1)[..., self._order]
        else:  # elementwise: faster than batched 3x3 matmuls on CPU
            rot = self.rot[prims]  # (..., k, 3, 3); local_j = sum_i x_i R_ij
            x = points[..., None, :]
            local = (x[..., 0:1] * rot[..., 0, :] + x[..., 1:2] * rot[..., 1, :]
                     + x[..., 2:3] * rot[..., 2, :]) - self.offset[prims]
            size, kind = self.size[prims], self.kind[prims]
        out = None
        for k in self.kinds_present:
            d = self._kind(k, local, size)
            out = d if out is None else torch.where(kind == k, d, out)
        return out

    @staticmethod
    def _kind(k: int, local: Any, s: Any) -> Any:
        torch = _torch()
        if k == 3:  # sphere
            return _norm(local) - s[..., 0]
        if k == 2:  # capsule along local z
            z = local[..., 2] - torch.maximum(torch.minimum(local[..., 2], s[..., 1]), -s[..., 1])
            return _norm(torch.stack([local[..., 0], local[..., 1], z], -1)) - s[..., 0]
        if k == 0:  # box
            q = local.abs() - s
        else:  # cylinder along local z
            radial = _norm(local[..., :2]) - s[..., 0]
            q = torch.stack([radial, local[..., 2].abs() - s[..., 1]], -1)
        return _norm(q.clamp(min=0.0)) + q.max(-1).values.clamp(max=0.0)

    def __call__(self, points: Any, prims: Any = None) -> Any:
        """Signed distance (...,) of object-frame points (..., 3): min over (candidate) prims.
        With few primitives (<= ``DENSE_MAX``) all are used whatever ``prims`` says."""
        if self.n <= DENSE_MAX:
            prims = None
        d = self.distances(points, prims)
        return d[..., 0] if d.shape[-1] == 1 else d.min(-1).values

    def nearest(self, points: Any, k: int) -> Any:
        """Indices (..., min(k, n)) of each point's primitives with the smallest signed distance
        (no gradient; chunked)."""
        torch = _torch()
        k = min(k, self.n)
        flat = points.detach().reshape(-1, 3)
        with torch.no_grad():
            out = [self.distances(c).topk(k, dim=-1, largest=False).indices
                   for c in flat.split(_CHUNK)] if len(flat) else [flat.new_zeros((0, k)).long()]
        return torch.cat(out).reshape(points.shape[:-1] + (k,))

    def full(self, points: Any) -> Any:
        """Exact signed distance (...,) over all primitives, no gradient, chunked."""
        torch = _torch()
        flat = points.detach().reshape(-1, 3)
        with torch.no_grad():
            out = [self(c) for c in flat.split(_CHUNK)] if len(flat) else [flat.new_zeros(0)]
        return torch.cat(out).reshape(points.shape[:-1])
