"""The two optimisation stages of C1 (:mod:`v2p_envs.refine.geometric` describes the method).

Both stages are single scipy L-BFGS-B problems whose objective and gradient come from torch
autograd (float64) over all contact frames at once: the global stage has 7 variables, the local
stage 51 per contact frame. Variables are optimised in units of their bounds (``z = x / bound``,
so every box is [-1, 1]), which only conditions the problem: objective and bounds are unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import Bounds, minimize

from v2p_envs import rotations
from v2p_envs.demo import HumanDemo
from v2p_envs.refine.config import GeometricConfig
from v2p_envs.refine.contact import prealign_scale
from v2p_envs.refine.fused import prepare, sdf_value, table_points
from v2p_envs.refine.loss import LossWeights, contact_loss, penetration_cost
from v2p_envs.refine.model import HandObjectModel, JointFrames


def _torch() -> Any:
    import torch

    return torch


@dataclass
class HandState:
    """A hand trajectory: MANO θ (T, 15, 3), wrist rotation (T, 3, 3), wrist position (T, 3)."""

    hand_pose: np.ndarray
    wrist_rot: np.ndarray
    wrist_pos: np.ndarray

    @classmethod
    def of(cls, demo: HumanDemo) -> HandState:
        rot = np.asarray(rotations.quat_to_matrix(np.array(demo.wrist_quat)))
        return cls(np.array(demo.hand_pose), rot, np.array(demo.wrist_pos))

    def tensors(self, frames: Any = None) -> tuple[Any, Any, Any]:
        torch = _torch()
        sel = slice(None) if frames is None else frames
        return (torch.as_tensor(self.hand_pose[sel]), torch.as_tensor(self.wrist_rot[sel]),
                torch.as_tensor(self.wrist_pos[sel]))


def apply_global(state: HandState, x: np.ndarray, centre: np.ndarray) -> HandState:
    """The global transform x = [s, dT (3), dR (3)] or [s, dT, dR, dθ (45)]: wrist
    ``C + s (w - C) + dT`` about the per-frame pivots ``centre`` (T, 3), orientation
    ``exp(dR) R``, finger pose ``θ + dθ`` (the shared finger offset; unchanged without it)."""
    x = np.asarray(x, float)
    rot = np.asarray(rotations.axis_angle_to_matrix(x[4:7]))
    pos = centre + x[0] * (state.wrist_pos - centre) + x[1:4]
    theta = state.hand_pose.copy()
    if len(x) > 7:
        theta = theta + x[7:52].reshape(1, 15, 3)
    return HandState(theta, np.einsum("ij,tjk->tik", rot, state.wrist_rot), pos)


def apply_local(state: HandState, delta: np.ndarray) -> HandState:
    """Per-frame increments delta (T, 51) = [dθ (45), dr (3), dt (3)]: θ + dθ, exp(dr) R, w + dt."""
    rot = np.asarray(rotations.axis_angle_to_matrix(delta[:, 45:48]))
    theta = state.hand_pose + delta[:, :45].reshape(-1, 15, 3)
    return HandState(theta, np.einsum("tij,tjk->tik", rot, state.wrist_rot),
                     state.wrist_pos + delta[:, 48:])


def local_bounds(cfg: GeometricConfig) -> np.ndarray:
    """Per-variable bound (51,) of the local stage: finger pose, root orientation, translation."""
    r = cfg.search_factor
    return np.r_[np.full(45, cfg.pose_bound_rad), np.full(3, r * cfg.rot_bound_rad),
                 np.full(3, r * cfg.trans_bound_m)]


def increments(init: HandState, frames: np.ndarray, idx: np.ndarray, part: HandState
               ) -> np.ndarray:
    """Increments (T, 51) [dθ, dr, dt] of ``part`` (the states of frames ``idx``) relative to
    ``init`` (as :func:`apply_local` applies them); zero outside ``idx``."""
    out = np.zeros((len(frames), 51))
    out[idx, :45] = (part.hand_pose - init.hand_pose[idx]).reshape(len(idx), 45)
    rel = np.einsum("tij,tkj->tik", part.wrist_rot, init.wrist_rot[idx])
    out[idx, 45:48] = np.asarray(rotations.matrix_to_axis_angle(rel))
    out[idx, 48:] = part.wrist_pos - init.wrist_pos[idx]
    return out


class _Active:
    """Active collision points (flat (frame row, point id) pairs: those within ``margin`` of the
    object) and each point's and pad's SDF candidates, chosen at a starting configuration, with
    every per-point constant (table rows, offsets, radii, weights, candidate primitives) gathered
    once, since a solve evaluates the same set hundreds of times."""

    def __init__(self, model: HandObjectModel, frames: Any, pads: Any, points: Any,
                 point_w: Any, margin: float, k: int, table: bool = False) -> None:
        torch = _torch()
        n = len(frames)
        with torch.no_grad():
            clear = model.signed_distance(points, frames) - model.radii
        self.fi, self.si = torch.nonzero(clear < margin, as_tuple=True)
        # points near the table top (world z = 0): their height is R_obj[2] . p_obj + t_obj[2]
        near = (points[..., 2] - model.radii < margin) if table else clear.new_zeros(
            clear.shape, dtype=torch.bool)
        ti, tsi = torch.nonzero(near, as_tuple=True)
        self.n_table = int(ti.numel())
        self.table_rz = model.obj_rot[frames[ti], 2]
        self.table_tz = model.obj_pos[frames[ti], 2]
        self.table_radii, self.table_w = model.radii[tsi], point_w[tsi]
        t_row, t_local = model.table_rows(ti, tsi)
        self.n = int(self.fi.numel())
        self.frames = frames
        self.radii, self.point_w = model.radii[self.si], point_w[self.si]
        pad_row, pad_local = model.table_rows(
            torch.arange(n)[:, None].expand(n, 5), model.pad_ids[None].expand(n, 5))
        pt_row, pt_local = model.table_rows(self.fi, self.si)
        # pads first, then the active points: one gather and one SDF call per evaluation
        self.row = torch.cat([pad_row, pt_row, t_row])
        self.local = torch.cat([pad_local, pt_local, t_local])
        local = torch.cat([model.to_object(pads, frames).reshape(-1, 3),
                           model.to_object(points, frames)[self.fi, self.si]])
        self.n_pads = 5 * n
        self.cand = prepare(model.sdf, model.sdf.nearest(local, k))

    def posed(self, model: HandObjectModel, fr: JointFrames) -> Any:
        """Object-frame positions (F 5 + A, 3) of the pads, then the active points, of posed
        joint frames ``fr``."""
        return table_points(model.object_table(fr, self.frames), self.row, self.local)

    def distances(self, model: HandObjectModel, local: Any) -> tuple[Any, Any, Any]:
        """Pad signed distances (F, 5), active-point clearances (A,) and the table points'
        heights above the table top (B,) of the object-frame points ``local`` from
        :meth:`posed`."""
        m = self.n_pads + self.n
        d = sdf_value(local[:m], self.cand)
        tp = local[m:]  # the table points' height above the table top, minus their radius
        height = (tp[:, 0] * self.table_rz[:, 0] + tp[:, 1] * self.table_rz[:, 1]
                  + tp[:, 2] * self.table_rz[:, 2] + self.table_tz - self.table_radii)
        return d[: self.n_pads].reshape(-1, 5), d[self.n_pads:] - self.radii, height

    def loss(self, dists: tuple[Any, Any, Any], contact: Any, finger_w: Any, w: LossWeights) -> Any:
        """The summed contact loss of the active set from :meth:`distances`."""
        pad_d, clear = dists[:2]
        zeros = pad_d.new_zeros(pad_d.shape[:1] + (1,))
        out = contact_loss(pad_d, contact, zeros, zeros, finger_w, w).sum()
        if self.n:
            out = out + (self.point_w * penetration_cost(clear, w)).sum()
        return out


def _hard(d: Any, w: Any, cfg: GeometricConfig) -> Any:
    """``resolve_weight * sum w relu(-d - resolve_depth_m)^2`` (0 without ``cfg.resolve``)."""
    if not cfg.resolve:
        return d.new_zeros(())
    return cfg.resolve_weight * (w * (-d - cfg.resolve_depth_m).clamp(min=0.0) ** 2).sum()


def _gap(pad_d: Any, contact: Any, w: Any, cfg: GeometricConfig) -> Any:
    """``resolve_weight * sum_contact w relu(d - gap_depth_m)^2`` on the contact pads (0 without
    ``cfg.gap_close``): the separation-side twin of :func:`_hard`."""
    if not cfg.gap_close:
        return pad_d.new_zeros(())
    return cfg.resolve_weight * (contact * w * (pad_d - cfg.gap_depth_m).clamp(min=0.0) ** 2
                                 ).sum()


def _exact_losses(model: HandObjectModel, frames: Any, pads: Any, points: Any, contact: Any,
                  point_w: Any, finger_w: Any, w: LossWeights) -> np.ndarray:
    """Per-frame contact loss (F,) with every collision point (F, S, 3) and every primitive."""
    torch = _torch()
    with torch.no_grad():
        pad_d = model.signed_distance(pads, frames)
        pt_d = model.signed_distance(points, frames) - model.radii
        return contact_loss(pad_d, contact, pt_d, point_w, finger_w, w).numpy()


def _minimize(fun: Any, z0: np.ndarray, maxiter: int, tol: float) -> Any:
    """L-BFGS-B on [-1, 1]^n with torch gradients of ``fun(z)``."""
    torch = _torch()

    def f(z: np.ndarray) -> tuple[float, np.ndarray]:
        zt = torch.tensor(z, dtype=torch.float64, requires_grad=True)
        loss = fun(zt)
        (grad,) = torch.autograd.grad(loss, zt)
        return float(loss.detach()), grad.numpy()

    box = Bounds(-np.ones(len(z0)), np.ones(len(z0)))  # arrays: a list of 9k tuples costs 10 ms
    return minimize(f, z0, jac=True, method="L-BFGS-B", bounds=box,
                    options={"maxiter": maxiter, "ftol": tol, "gtol": tol})


def _rounds(fun_of: Any, exact: Any, start: Any, z: np.ndarray, maxiter: int, tol: float,
            max_rounds: int, info: dict[str, Any]) -> np.ndarray:
    """Solve with an active set built at ``start(z)``; rebuild and re-solve until the active
    loss equals the exact loss (or ``max_rounds``). Fills ``info``."""
    for _ in range(max_rounds):
        active = start(z)
        res = _minimize(fun_of(active), z, maxiter, tol)
        z = res.x
        info["rounds"] = info.get("rounds", 0) + 1
        info["iterations"] = info.get("iterations", 0) + int(res.nit)
        info["evaluations"] = info.get("evaluations", 0) + int(res.nfev)
        info["message"] = str(res.message)
        info["active_points"] = active.n
        final = exact(z)
        if abs(final - float(res.fun)) <= 1e-6 * max(1.0, final):
            break
    info["loss_final"] = final
    return z


# --------------------------------------------------------------------------- contact helpers


def pad_distances(model: HandObjectModel, state: HandState) -> np.ndarray:
    """Pad signed distances (T, 5) of a hand trajectory to the object (metres)."""
    torch = _torch()
    with torch.no_grad():
        pads, _ = model.all_points(model.frames(*state.tensors()))
        return model.signed_distance(pads, torch.arange(model.n_frames)).numpy()


def prealign(model: HandObjectModel, state: HandState, cfg: GeometricConfig
             ) -> tuple[float, dict[str, Any]]:
    """Contact-free depth pre-alignment (see :mod:`v2p_envs.refine.contact`): the scale about
    the camera centres on the grid ``scale_bounds`` / ``prealign_step``."""
    torch = _torch()
    with torch.no_grad():
        pads, _ = model.all_points(model.frames(*state.tensors()))
        wrist = torch.as_tensor(state.wrist_pos)
        centre = torch.as_tensor(model.camera_centre)
        frames = torch.arange(model.n_frames)
        local0 = model.to_object(pads, frames)
        move = torch.einsum("fi,fij->fj", wrist - centre, model.obj_rot)[:, None]

        def at(s: float) -> np.ndarray:  # the pads move rigidly with the scaled wrist
            return model.sdf.full(local0 + (s - 1.0) * move).numpy()

        lo, hi = cfg.scale_bounds
        scales = np.round(np.arange(lo, hi + 1e-9, cfg.prealign_step), 6)
        s0, counts = prealign_scale(at, scales, cfg.prealign_band_m)
    order = np.r_[np.flatnonzero(scales == s0), np.argsort(-counts, kind="stable")]
    return s0, {"scale": s0, "pads_in_band": int(counts.max()),
                "pads_in_band_at_scale_1": int(counts[np.argmin(np.abs(scales - 1.0))]),
                "ranked_scales": [float(v) for v in scales[order[:40]]]}


# --------------------------------------------------------------------------- the problems


class _Problem:
    """Posed hand points of contact frames ``frame_idx`` (F,) under global parameters
    x = [s, dT, dR] and per-frame increments delta (F, 51), torch-differentiable:
    ``w = C + s (w0 - C) + dT + dt``, ``R = exp(dr) exp(dR) R0``, ``θ = θ0 + dθ``."""

    def __init__(self, model: HandObjectModel, state: HandState, frame_idx: np.ndarray,
                 contact: np.ndarray, cfg: GeometricConfig, points: bool = True) -> None:
        torch = _torch()
        self.model, self.cfg, self.w = model, cfg, cfg.weights
        self.use_points = points
        self.n = len(frame_idx)
        self.frames = torch.as_tensor(frame_idx)
        self.theta, self.rot, self.pos = state.tensors(self.frames)
        self.centre = torch.as_tensor(model.camera_centre[frame_idx])
        self.contact = torch.as_tensor(contact, dtype=torch.float64)
        self.finger_w = torch.as_tensor(self.w.finger_weights, dtype=torch.float64)
        self.point_w = model.point_weights(self.w.finger_weights)
        if not points:  # pads only: the paper's L_c over the fingertips v_f
            self.point_w = self.point_w * 0.0
        ext = model.demo.camera_extrinsics
        ray = self.pos - self.centre
        self.ray = ray / ray.norm(dim=-1, keepdim=True)  # unit ray to each raw wrist
        self.cam_rot = None if ext is None else torch.as_tensor(np.array(ext[frame_idx, :3, :3]))
        self.uv0 = None if ext is None else self._project(self.pos)

    def posed(self, x: Any, d: Any, active: _Active | None = None) -> tuple[Any, Any, Any]:
        """(pads, points, keypoints (F, 21, 3) world); ``x`` (7,) or None (identity), ``d``
        (F, 51) or None (zero). Without ``active``: world pads (F, 5, 3) and all collision
        points (F, S, 3); with it, the object-frame pads and active points (F 5 + A, 3) of
        :meth:`_Active.posed`, and None."""
        theta, rot, pos = self.theta, self.rot, self.pos
        if x is not None:
            pos = self.centre + x[0] * (pos - self.centre) + x[1:4]
            rot = rotations.axis_angle_to_matrix(x[4:7]) @ rot
        if d is not None:
            theta = theta + d[:, :45].reshape(self.n, 15, 3)
            rot = rotations.axis_angle_to_matrix(d[:, 45:48]) @ rot
            pos = pos + d[:, 48:]
        fr = self.model.frames(theta, rot, pos)
        if active is None:
            pads, pts = self.model.all_points(fr)
        else:
            pads, pts = active.posed(self.model, fr), None
        return pads, pts, fr.keypoints

    def contact_loss(self, pads: Any, pts: Any, active: _Active | None) -> Any:
        """Sum of the per-frame contact losses: exact (no grad) without ``active``."""
        if active is None:
            per = _exact_losses(self.model, self.frames, pads, pts, self.contact, self.point_w,
                                self.finger_w, self.w)
            return float(per.sum())
        return active.loss(active.distances(self.model, pads), self.contact,
                           self.finger_w, self.w)

    def hard(self, active: _Active, dists: tuple[Any, Any, Any]) -> Any:
        """The hard penetration term (ours, ``resolve_weight``, ``resolve_depth_m``; see
        :func:`resolve_stage`) on the pads and the active points, and its separation twin on
        the contact pads (``gap_close``, ``gap_depth_m``)."""
        pad_d, clear, _ = dists
        out = _hard(pad_d, self.finger_w, self.cfg) + _gap(pad_d, self.contact, self.finger_w,
                                                             self.cfg)
        if active.n:
            out = out + _hard(clear, active.point_w, self.cfg)
        return out + self.table(active, dists)

    def table(self, active: _Active, dists: tuple[Any, Any, Any]) -> Any:
        """The hard term on the active points' height above the table top (``table_term``,
        ours): the table is a surface like the object's, and a hand estimate that is a
        centimetre low relative to the object sinks into it wherever the object rests."""
        height = dists[2]
        if not active.n_table:
            return height.new_zeros(())
        return _hard(height, active.table_w, self.cfg)

    def table_exact(self, pts: Any) -> float:
        if not (self.cfg.table_term and self.use_points):
            return 0.0
        with _torch().no_grad():
            return float(_hard(pts[..., 2] - self.model.radii, self.point_w, self.cfg))

    def hard_exact(self, pads: Any, pts: Any) -> float:
        torch = _torch()
        if not (self.cfg.resolve or self.cfg.gap_close):
            return 0.0
        with torch.no_grad():
            pad_d = self.model.signed_distance(pads, self.frames)
            clear = self.model.signed_distance(pts, self.frames) - self.model.radii
            return float(_hard(pad_d, self.finger_w, self.cfg)
                         + _gap(pad_d, self.contact, self.finger_w, self.cfg)
                         + _hard(clear, self.point_w, self.cfg)) + self.table_exact(pts)

    def active(self, x: Any, d: Any) -> _Active:
        torch = _torch()
        with torch.no_grad():
            pads, pts, _ = self.posed(x, d)
        margin = self.cfg.active_margin_m if self.use_points else -np.inf
        return _Active(self.model, self.frames, pads, pts, self.point_w, margin,
                       self.cfg.candidates, self.cfg.table_term and self.use_points)

    def global_reg(self, x: Any) -> Any:
        """The paper's ``w_reg (|dT|^2 + |dR|^2 + (s - 1)^2)`` plus, with ``w_proj`` and known
        extrinsics, the image-consistency prior on the wrist (see :class:`GeometricConfig`)."""
        out = self.cfg.w_reg * ((x[1:4] ** 2).sum() + (x[4:7] ** 2).sum() + (x[0] - 1.0) ** 2)
        if self.cfg.w_ray > 0:  # the offset's component along each frame's ray
            out = out + self.cfg.w_ray * ((self.ray * x[1:4]).sum(-1) ** 2).sum()
        if self.cfg.w_proj > 0 and self.cam_rot is not None:
            wrist = self.centre + x[0] * (self.pos - self.centre) + x[1:4]
            out = out + self.cfg.w_proj * ((self._project(wrist) - self.uv0) ** 2).sum()
        return out

    def _project(self, p: Any) -> Any:
        """Normalised image coordinates (F, 2) of world points (F, 3)."""
        q = _torch().einsum("fji,fj->fi", self.cam_rot, p - self.centre)
        return q[:, :2] / q[:, 2:]

    def smoothness(self, kp: Any) -> Any:
        """``L_s``: squared second differences of the keypoints in the object frame over
        consecutive contact frames (metres^2)."""
        torch = _torch()
        idx = self.frames.numpy()
        mid = np.flatnonzero((idx[1:-1] - idx[:-2] == 1) & (idx[2:] - idx[1:-1] == 1)) + 1
        if len(mid) == 0:
            return kp.new_zeros(())
        local = self.model.to_object(kp, self.frames)
        m = torch.as_tensor(mid)
        acc = local[m + 1] - 2.0 * local[m] + local[m - 1]
        return (acc * acc).sum()


def _global_scaling(cfg: GeometricConfig) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = cfg.scale_bounds
    mid = np.r_[(lo + hi) / 2, np.zeros(51)]
    half = np.r_[(hi - lo) / 2, np.full(3, cfg.trans_bound_m), np.full(3, cfg.rot_bound_rad),
                 np.full(45, cfg.pose_bound_rad)]
    return mid, half


# --------------------------------------------------------------------------- global stage


def global_stage(model: HandObjectModel, state: HandState, frame_idx: np.ndarray,
                 contact: np.ndarray, cfg: GeometricConfig, x0: np.ndarray | None = None,
                 fixed_scale: float | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """Stage 1 on contact frames ``frame_idx`` (F,) with flags ``contact`` (F, 5): returns
    x = [s, dT (3), dR (3), dθ (45)] and a summary (losses, iterations, rounds).

    ``dθ`` (with ``cfg.global_fingers``; zeros otherwise) is one finger-pose offset shared by
    every frame (bounded by ``pose_bound_rad``, regularised with ``w_reg``): a monocular hand
    estimator's articulation error is largely a per-demo bias (the error model's
    ``finger_bias_rad`` is twice its per-frame jitter), and a rigid hand with biased fingers
    penetrates the object at the right alignment, so the asymmetric penalty (200 vs 10) would
    pull the whole trajectory off the object. ``cfg.global_stride`` subsamples the contact frames
    of this stage (x has 52 degrees of freedom; every frame is not needed).
    """
    torch = _torch()
    stride = max(cfg.global_stride, int(np.ceil(len(frame_idx) / cfg.global_frames)))
    sel = np.arange(0, len(frame_idx), stride)
    prob = _Problem(model, state, frame_idx[sel], contact[sel], cfg, cfg.global_points)
    n = prob.n
    mid, half = _global_scaling(cfg)
    nx = 52 if cfg.global_fingers else 7
    mid, half = mid[:nx], half[:nx]
    mid_t, half_t = torch.as_tensor(mid), torch.as_tensor(half)
    x = np.r_[1.0, np.zeros(51)] if x0 is None else np.r_[np.asarray(x0, float), np.zeros(52)][:52]
    z = np.clip((x[:nx] - mid) / half, -1.0, 1.0)

    def split(zt: Any) -> tuple[Any, Any]:
        xt = mid_t + half_t * zt
        if fixed_scale is not None:  # the scale held (the other variables free)
            xt = torch.cat([xt.new_tensor([fixed_scale]), xt[1:]])
        if nx == 7:
            return xt, None
        d = torch.cat([xt[7:], xt.new_zeros(6)])[None].expand(n, 51)
        return xt[:7], d

    def prior(xt: Any, d: Any) -> Any:
        out = prob.global_reg(xt)
        if d is None:
            return out
        return out + cfg.global_finger_w * cfg.w_reg * (d[0] * d[0]).sum()

    def exact(zv: np.ndarray) -> float:
        with torch.no_grad():
            xt, d = split(torch.as_tensor(zv))
            pads, pts, _ = prob.posed(xt, d)
            return (prob.contact_loss(pads, pts, None) + float(prior(xt, d))
                    + prob.table_exact(pts))

    def start(zv: np.ndarray) -> _Active:
        return prob.active(*split(torch.as_tensor(zv)))

    def fun_of(active: _Active) -> Any:
        def fun(zt: Any) -> Any:
            xt, d = split(zt)
            pads, _, _ = prob.posed(xt, d, active)
            dists = active.distances(model, pads)
            return (active.loss(dists, prob.contact, prob.finger_w, prob.w) + prior(xt, d)
                    + prob.table(active, dists))

        return fun

    info: dict[str, Any] = {"frames": int(len(frame_idx)), "frames_used": n,
                            "finger_offset": bool(cfg.global_fingers), "loss_initial": exact(z)}
    z = _rounds(fun_of, exact, start, z, cfg.global_maxiter, cfg.global_tol, cfg.max_rounds,
                info)
    x = np.r_[mid + half * z, np.zeros(52 - nx)]
    if fixed_scale is not None:
        x[0] = fixed_scale
        info["fixed_scale"] = fixed_scale
    return x, info


# --------------------------------------------------------------------------- local stage


def local_stage(model: HandObjectModel, state: HandState, frame_idx: np.ndarray,
                contact: np.ndarray, cfg: GeometricConfig) -> tuple[np.ndarray, dict[str, Any]]:
    """Stage 2 on contact frames ``frame_idx`` (F,): increments (F, 51) and a summary."""
    torch = _torch()
    prob = _Problem(model, state, frame_idx, contact, cfg)
    n = prob.n
    bound = local_bounds(cfg)
    bound_t = torch.as_tensor(bound)

    def objective(zt: Any, active: _Active | None) -> tuple[Any, Any]:
        d = zt.reshape(n, 51) * bound_t
        pads, pts, kp = prob.posed(None, d, active)
        extra = cfg.w_reg * (d * d).sum() + cfg.w_sm * prob.smoothness(kp)
        if active is None:
            return prob.contact_loss(pads, pts, None), extra + prob.hard_exact(pads, pts)
        dists = active.distances(model, pads)
        return (active.loss(dists, prob.contact, prob.finger_w, prob.w),
                extra + prob.hard(active, dists))

    def exact_parts(zv: np.ndarray) -> tuple[float, float]:
        with torch.no_grad():
            contact_part, extra = objective(torch.as_tensor(zv), None)
            return contact_part + float(extra), contact_part

    def start(zv: np.ndarray) -> _Active:
        return prob.active(None, torch.as_tensor(zv).reshape(n, 51) * bound_t)

    def fun_of(active: _Active) -> Any:
        def fun(zt: Any) -> Any:
            contact_part, extra = objective(zt, active)
            return contact_part + extra

        return fun

    z = np.zeros(n * 51)
    loss0, contact0 = exact_parts(z)
    info: dict[str, Any] = {"frames": n, "variables": n * 51, "loss_initial": loss0,
                            "contact_loss_initial": contact0}
    z = _rounds(fun_of, lambda zv: exact_parts(zv)[0], start, z, cfg.local_maxiter,
                cfg.local_tol * n, cfg.max_rounds, info)
    delta = z.reshape(n, 51) * bound
    info["contact_loss_final"] = exact_parts(z)[1]
    info["max_abs"] = {"finger_rad": float(np.abs(delta[:, :45]).max(initial=0)),
                       "root_rad": float(np.abs(delta[:, 45:48]).max(initial=0)),
                       "trans_m": float(np.abs(delta[:, 48:]).max(initial=0))}
    info["at_bound_fraction"] = float((np.abs(z) >= 1 - 1e-9).mean())
    return delta, info


# --------------------------------------------------------------------------- resolution pass


def resolve_stage(model: HandObjectModel, state: HandState, frame_idx: np.ndarray,
                  contact: np.ndarray, cfg: GeometricConfig
                  ) -> tuple[np.ndarray, dict[str, Any]]:
    """Penetration resolution (ours) on frames ``frame_idx`` (F,) with flags ``contact``:
    increments (F, 51) in the local stage's bounds minimising ``sum_t L_c,t + w_reg |delta|^2 +
    resolve_weight * sum_points w_p relu(-clear - resolve_depth_m)^2`` over every collision
    point and pad. The paper's ``L_c`` lets a point sink ``d_pen`` = 3 mm for free and prices
    deeper penetration in metres^2 against a regulariser in radians^2, so a finger that the
    estimator curled 0.2 rad into the object stays 5-10 mm inside it; this pass is the hard
    version of the same constraint, and only runs on frames that still penetrate deeper than
    ``resolve_trigger_m`` after propagation."""
    torch = _torch()
    prob = _Problem(model, state, frame_idx, contact, cfg)
    n = prob.n
    bound = local_bounds(cfg)
    bound_t = torch.as_tensor(bound)

    def objective(zt: Any, active: _Active | None) -> Any:
        d = zt.reshape(n, 51) * bound_t
        pads, pts, _ = prob.posed(None, d, active)
        reg = cfg.w_reg * (d * d).sum()
        if active is None:
            return prob.contact_loss(pads, pts, None) + prob.hard_exact(pads, pts) + float(reg)
        dists = active.distances(model, pads)
        return (active.loss(dists, prob.contact, prob.finger_w, prob.w) + reg
                + prob.hard(active, dists))

    def exact(zv: np.ndarray) -> float:
        with torch.no_grad():
            return float(objective(torch.as_tensor(zv), None))

    def start(zv: np.ndarray) -> _Active:
        return prob.active(None, torch.as_tensor(zv).reshape(n, 51) * bound_t)

    z = np.zeros(n * 51)
    info: dict[str, Any] = {"frames": n, "loss_initial": exact(z)}
    z = _rounds(lambda active: (lambda zt: objective(zt, active)), exact, start, z,
                cfg.local_maxiter, cfg.local_tol * n, cfg.max_rounds, info)
    return z.reshape(n, 51) * bound, info


def clearance_min(model: HandObjectModel, state: HandState, table: bool = False) -> np.ndarray:
    """The smallest collision-point clearance (T,) of each frame (metres; < 0 penetrates), to
    the object and, with ``table``, to the table top (world z = 0)."""
    torch = _torch()
    with torch.no_grad():
        pads, pts = model.all_points(model.frames(*state.tensors()))
        frames = torch.arange(model.n_frames)
        clear = model.signed_distance(pts, frames) - model.radii
        if table:  # the table top too
            clear = torch.minimum(clear, pts[..., 2] - model.radii)
        pad_d = model.signed_distance(pads, frames)
        return torch.minimum(clear.min(-1).values, pad_d.min(-1).values).numpy()
