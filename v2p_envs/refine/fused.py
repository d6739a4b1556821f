"""Hand-written gradients for the two hot spots of C1's objective (ours, for speed).

The local stage evaluates its loss ~10^2-10^3 times on ~10^4 active hand points. Autograd through
the signed-distance formulas and the per-point gathers records ~60 small ops per evaluation and
spends most of its time allocating and scattering their intermediates, and torch's reductions
over a last axis of size 3 are ~10x slower than the elementwise ops around them. The closed forms
below do the same work in a few contiguous elementwise ops:

* :func:`sdf_value` - the signed distance of object-frame points to a
  :class:`~v2p_envs.refine.sdf.PrimitiveSDF`: the min over all primitives (objects with at most
  ``DENSE_MAX`` of them) or over each point's candidates (:func:`prepare`). Its gradient, the
  unit normal of the nearest primitive, is computed analytically in the forward pass (the
  derivatives of the box, cylinder, capsule and sphere formulas of ``PrimitiveSDF._kind``), so
  the backward pass is one multiply. Layout: coordinates as separate rows, one row per candidate
  slot, so every op runs on contiguous arrays.
* :func:`table_points` - object-frame positions ``R p + t`` of points rigid in joint frames,
  gathered from :meth:`~v2p_envs.refine.model.HandObjectModel.object_table`; the backward pass
  is one outer product and one ``index_add``.
* :func:`hand_frames` - the kinematic chain of :meth:`v2p_envs.human.HumanHand.forward` (joint
  frames and keypoints of the five fingers, batched), with its adjoint recursion written out
  (autograd keeps only the Rodrigues step before it).

Both match the autograd versions to float64 round-off (``tests/test_geometric.py`` checks values
and gradients); neither supports double backward (L-BFGS-B needs first derivatives only).
"""

from __future__ import annotations

from typing import Any, NamedTuple

from v2p_envs import rotations
from v2p_envs.human import _CHAIN_OF_FINGER, HumanHand
from v2p_envs.refine.sdf import DENSE_MAX, PrimitiveSDF

_EPS = 1e-18  # as sdf._norm: a finite gradient at 0
_FINGER_OF_CHAIN = [_CHAIN_OF_FINGER.index(c) for c in range(5)]  # chain row -> FINGERS order
_BOX, _CYLINDER, _CAPSULE, _SPHERE = 0, 1, 2, 3


def _torch() -> Any:
    import torch

    return torch


class Slots(NamedTuple):
    """Primitive constants of m candidate slots, shaped (c, m, 1) (the same primitives for every
    point) or (c, m, N) (per point): rotations R_ij at row 3i + j, offsets, sizes, and each
    kind present with its mask (None: every slot is of that kind)."""

    rot: tuple[Any, ...]
    offset: tuple[Any, ...]
    size: tuple[Any, ...]
    kinds: list[tuple[int, Any]]


def _slots(sdf: PrimitiveSDF, prims: Any) -> Slots:
    """Slots of primitive indices ``prims`` (m,) (shared) or (N, m) (per point)."""
    shared = prims.dim() == 1

    def arrange(x: Any) -> Any:  # (..., m, c) -> (c, m, N or 1)
        x = x.reshape(x.shape[: prims.dim()] + (-1,))
        return (x.permute(1, 0)[..., None] if shared else x.permute(2, 1, 0)).contiguous()

    kind = sdf.kind[prims]
    present = sorted({int(k) for k in kind.reshape(-1).tolist()})
    masks = [(k, None if len(present) == 1 else arrange((kind == k)[..., None])[0])
             for k in present]
    rows = [tuple(arrange(x).unbind(0)) for x in (sdf.rot[prims], sdf.offset[prims],
                                                   sdf.size[prims])]
    return Slots(*rows, masks)


def prepare(sdf: PrimitiveSDF, prims: Any | None) -> list[Slots]:
    """The slot groups that :func:`sdf_value` scores: every primitive, one group per kind, for
    objects with at most ``DENSE_MAX`` primitives (``prims`` ignored) or without ``prims``;
    otherwise the candidate list ``prims`` (N, k) of each point."""
    torch = _torch()
    if sdf.n <= DENSE_MAX or prims is None:
        cached = getattr(sdf, "_fused_dense", None)
        if cached is None:
            cached = [_slots(sdf, torch.nonzero(sdf.kind == k).squeeze(1))
                      for k in sdf.kinds_present]
            sdf._fused_dense = cached
        return cached
    return [_slots(sdf, prims)]


def _where(mask: Any, a: tuple[Any, ...], b: tuple[Any, ...] | None) -> tuple[Any, ...]:
    torch = _torch()
    return a if b is None else tuple(torch.where(mask, u, v) for u, v in zip(a, b, strict=True))


def _rounded(q: list[Any]) -> tuple[Any, list[Any]]:
    """``|max(q, 0)| + min(max_k q_k, 0)`` of the components ``q`` and its gradient wrt them."""
    torch = _torch()
    qp = [c.clamp(min=0.0) for c in q]
    outside = (sum(c * c for c in qp) + _EPS).sqrt()
    top = q[0]
    for c in q[1:]:
        top = torch.maximum(top, c)
    inner = top < 0
    grads, taken = [], None  # the inside term's gradient goes to the first arg-max component
    for c, p in zip(q, qp, strict=True):
        hit = inner & (c == top)
        if taken is not None:
            hit = hit & ~taken
        taken = hit if taken is None else taken | hit
        g = p / outside
        grads.append(torch.where(hit, g + 1.0, g))
    return outside + top.clamp(max=0.0), grads


def _kind(k: int, lx: Any, ly: Any, lz: Any, s: Any) -> tuple[Any, Any, Any, Any]:
    """Signed distance of primitive-frame points (components ``lx, ly, lz``) to primitives of
    kind ``k`` with sizes ``s`` (3 rows), and its gradient wrt the local coordinates."""
    torch = _torch()
    if k == _SPHERE:
        n = (lx * lx + ly * ly + lz * lz + _EPS).sqrt()
        return n - s[0], lx / n, ly / n, lz / n
    if k == _CAPSULE:  # along local z: distance to the clamped axis point
        z = lz - torch.maximum(torch.minimum(lz, s[1]), -s[1])
        n = (lx * lx + ly * ly + z * z + _EPS).sqrt()
        return n - s[0], lx / n, ly / n, z / n
    if k == _BOX:
        d, (gx, gy, gz) = _rounded([lx.abs() - s[0], ly.abs() - s[1], lz.abs() - s[2]])
        return d, gx * lx.sign(), gy * ly.sign(), gz * lz.sign()
    radial = (lx * lx + ly * ly + _EPS).sqrt()  # cylinder along local z
    d, (gr, gz) = _rounded([radial - s[0], lz.abs() - s[1]])
    gr = gr / radial
    return d, gr * lx, gr * ly, gz * lz.sign()


def value_and_normal(points: Any, groups: list[Slots]) -> tuple[Any, Any]:
    """Signed distance (N,) of object-frame points (N, 3) and its gradient (N, 3), the min over
    the slots of ``groups`` (:func:`prepare`); no autograd."""
    torch = _torch()
    with torch.no_grad():
        x0, x1, x2 = points.T.contiguous()
        ds, ns = [], []
        for g in groups:
            r, o = g.rot, g.offset  # local_j = sum_i x_i R_ij - offset_j
            lx = x0 * r[0] + x1 * r[3] + x2 * r[6] - o[0]
            ly = x0 * r[1] + x1 * r[4] + x2 * r[7] - o[1]
            lz = x0 * r[2] + x1 * r[5] + x2 * r[8] - o[2]
            out = None
            for k, mask in g.kinds:
                out = _where(mask, _kind(k, lx, ly, lz, g.size), out)
            d, gx, gy, gz = out
            ds.append(d)
            # into the object frame: d d / d x_i = sum_j R_ij g_j
            ns.append(torch.stack([gx * r[0] + gy * r[1] + gz * r[2],
                                   gx * r[3] + gy * r[4] + gz * r[5],
                                   gx * r[6] + gy * r[7] + gz * r[8]]))  # (3, m, N)
        d = torch.cat(ds) if len(ds) > 1 else ds[0]  # (M, N) slots x points
        normal = torch.cat(ns, 1) if len(ns) > 1 else ns[0]
        best, arg = d.min(0)
        picked = normal.gather(1, arg[None, None].expand(3, 1, -1))[:, 0]  # (3, N)
        return best, picked.T


def _functions() -> tuple[Any, Any]:
    torch = _torch()

    class SDFValue(torch.autograd.Function):
        @staticmethod
        def forward(ctx: Any, points: Any, groups: Any) -> Any:
            d, normal = value_and_normal(points, groups)
            ctx.save_for_backward(normal)
            return d

        @staticmethod
        def backward(ctx: Any, grad: Any) -> Any:
            (normal,) = ctx.saved_tensors
            return grad[:, None] * normal, None

    class TablePoints(torch.autograd.Function):
        @staticmethod
        def forward(ctx: Any, table: Any, row: Any, local: Any) -> Any:
            g = table.index_select(0, row)  # columns of R, then t: no (N, 3, 3) temporaries
            ctx.save_for_backward(row, local)
            ctx.rows = table.shape[0]
            out = torch.addcmul(g[:, 9:], g[:, 0:3], local[:, 0:1])
            out.addcmul_(g[:, 3:6], local[:, 1:2])
            return out.addcmul_(g[:, 6:9], local[:, 2:3])

        @staticmethod
        def backward(ctx: Any, grad: Any) -> Any:
            row, local = ctx.saved_tensors
            per = torch.cat([grad * local[:, 0:1], grad * local[:, 1:2], grad * local[:, 2:3],
                             grad], 1)
            return grad.new_zeros((ctx.rows, 12)).index_add_(0, row, per), None, None

    class ChainFK(torch.autograd.Function):
        """Inputs: local joint rotations L (F, 5, 3, 3, 3) (chain order: finger, level),
        wrist R (F, 3, 3) and t (F, 3), bones b (5, 4, 3) (constant). Per finger,
        ``p_{k+1} = p_k + g_k b_k``, ``g_{k+1} = g_k L_k`` from ``g_0 = R``, ``p_0 = t``."""

        @staticmethod
        def forward(ctx: Any, local: Any, rot: Any, pos: Any, bones: Any) -> Any:
            n = rot.shape[0]
            g = rot[:, None].expand(n, 5, 3, 3)
            p = pos[:, None].expand(n, 5, 3)
            gs, ps = [g], []
            for k in range(4):
                p = p + torch.einsum("fcij,cj->fci", g, bones[:, k])
                ps.append(p)
                if k < 3:
                    g = g @ local[:, :, k]
                    gs.append(g)
            ctx.save_for_backward(local, bones, *gs)
            rots = torch.cat([rot[:, None], torch.stack(gs[1:], 2).reshape(n, 15, 3, 3)], 1)
            trans = torch.cat([pos[:, None], torch.stack(ps[:3], 2).reshape(n, 15, 3)], 1)
            kp = torch.stack(ps, 2)[:, _CHAIN_OF_FINGER].reshape(n, 20, 3)
            return rots, trans, torch.cat([pos[:, None], kp], 1)

        @staticmethod
        def backward(ctx: Any, g_rots: Any, g_trans: Any, g_kp: Any) -> Any:
            local, bones, *gs = ctx.saved_tensors
            n = local.shape[0]
            frame_bar = g_rots[:, 1:].reshape(n, 5, 3, 3, 3)  # adjoints of g_1..g_3
            point_bar = g_kp[:, 1:].reshape(n, 5, 4, 3)[:, _FINGER_OF_CHAIN].clone()
            point_bar[:, :, :3] += g_trans[:, 1:].reshape(n, 5, 3, 3)  # of p_1..p_4
            p_hat = point_bar[:, :, 3]
            g_hat = frame_bar[:, :, 2] + p_hat[..., None] * bones[:, 3, None, :]
            local_bar = [None, None, None]
            for k in (2, 1, 0):  # g_{k+1} = g_k L_k, p_{k+1} = p_k + g_k b_k
                local_bar[k] = gs[k].transpose(-1, -2) @ g_hat
                p_hat = point_bar[:, :, k] + p_hat
                up = g_hat @ local[:, :, k].transpose(-1, -2)
                g_hat = up + p_hat[..., None] * bones[:, k, None, :]
                if k:
                    g_hat = g_hat + frame_bar[:, :, k - 1]
            rot_bar = g_rots[:, 0] + g_hat.sum(1)
            pos_bar = g_trans[:, 0] + g_kp[:, 0] + p_hat.sum(1)
            return torch.stack(local_bar, 2), rot_bar, pos_bar, None

    return SDFValue, TablePoints, ChainFK


_FUNCS: tuple[Any, Any, Any] | None = None


def _get() -> tuple[Any, Any, Any]:
    global _FUNCS
    if _FUNCS is None:
        _FUNCS = _functions()
    return _FUNCS


def sdf_value(points: Any, groups: list[Slots]) -> Any:
    """Differentiable signed distance (N,) of object-frame points (N, 3) (see the module)."""
    return _get()[0].apply(points, groups)


def table_points(table: Any, row: Any, local: Any) -> Any:
    """Differentiable ``R p + t`` (N, 3) from table rows ``row`` (N,) and offsets (N, 3)."""
    return _get()[1].apply(table, row, local)


def hand_frames(hand: HumanHand, pose: Any, beta: Any, rot: Any, pos: Any
                ) -> tuple[Any, Any, Any]:
    """Joint rotations (F, 16, 3, 3), origins (F, 16, 3) and keypoints (F, 21, 3) of MANO θ
    (F, 15, 3), a constant shape ``beta`` and wrist R (F, 3, 3), t (F, 3): the same values as
    ``hand.forward(..., return_transforms=True)`` (its transforms' rotation and translation)."""
    chains, _ = hand._rest(beta.detach())  # (5, 4, 3) rest chains relative to the wrist
    bones = chains - _torch().cat([chains.new_zeros((5, 1, 3)), chains[:, :-1]], 1)
    local = rotations.axis_angle_to_matrix(pose.reshape(pose.shape[0], 5, 3, 3))
    return _get()[2].apply(local, rot, pos, bones)
