"""C2 table clearance: no hand link below the table top (world z = 0) in any frame of a reference.

:func:`clear_table` re-solves one frame ``x_ref`` (wrist 6 + joints: metres, radians) for the
smallest change of wrist pose and joints (the C2 reference term) that lifts every link
``margin_m`` above the table, while the hand links near the manipulated object keep their
distances to it (so a grasp stays a grasp); :func:`table_violation` is the depth (m) of the
lowest link below the table. The problem, solved with scipy L-BFGS-B:

    min  w_ref ||x - x_ref||^2_W + W_pen sum_g min(z_g - margin, 0)^2
         + w_keep sum_i (dist_i - max(dist_i,ref, -max_pen))^2
         + W_pen sum_i min(dist_i + max_pen, 0)^2

z_g is the lowest point of hand geom g (exact for spheres, capsules, boxes and ellipsoids), its
gradient the z row of that point's Jacobian (the envelope theorem makes the lowest point's own
motion irrelevant); dist_i and its gradient n_i . J_i as in :mod:`.force_closure`.

Rationale and measurements: docs/c2_physical.md.
"""

from __future__ import annotations

import mujoco
import numpy as np

from .force_closure import _W_PEN, GraspModel, _couple, _coupling_matrix

W_KEEP = 1e5  # J per m^2 of change in a near-object link's distance (5 mm costs 2.5)
_BOX_SIGNS = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T.astype(float)
_SPHERE, _BOX = mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_BOX
_CAPSULES = (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER)


def lowest_points(gm: GraspModel) -> tuple[np.ndarray, np.ndarray]:
    """(z (G,), points (G, 3)) of the lowest point of every hand collision geom at gm's qpos."""
    m, d = gm.model, gm.data
    zs, pts = np.empty(len(gm.geoms)), np.empty((len(gm.geoms), 3))
    down = np.array([0.0, 0.0, -1.0])
    for k, g in enumerate(gm.geoms):
        t, size = m.geom_type[g], m.geom_size[g]
        c, rot = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)
        if t == _SPHERE:
            p = c + size[0] * down
        elif t in _CAPSULES:  # a cylinder as its capsule hull
            axis = size[1] * rot[:, 2]
            p = (c - axis if axis[2] > 0 else c + axis) + size[0] * down
        elif t == _BOX:
            corners = c + (_BOX_SIGNS * size) @ rot.T
            p = corners[np.argmin(corners[:, 2])]
        else:  # ellipsoid: lowest point of x^T A^-1 x = 1 with A = R diag(s^2) R^T
            a = rot @ np.diag(size**2) @ rot.T
            p = c - a[:, 2] / np.sqrt(a[2, 2])
        zs[k], pts[k] = p[2], p
    return zs, pts


def table_violation(gm: GraspModel, x: np.ndarray) -> float:
    """Depth (m, >= 0) of the hand's lowest link below the table top at x."""
    gm.set_qpos(x)
    return float(max(0.0, -lowest_points(gm)[0].min()))


def clear_table(gm: GraspModel, x_ref: np.ndarray, margin_m: float = 0.001,
                x_init: np.ndarray | None = None) -> np.ndarray:
    """The smallest change of frame x_ref that lifts every link ``margin_m`` above the table."""
    from scipy.optimize import minimize

    cfg = gm.cfg
    d_ref, _, _ = gm.contacts(x_ref, list(range(len(gm.geoms))))
    links = [k for k in range(len(gm.geoms)) if d_ref[k] <= cfg.contact_radius_m]
    keep = np.maximum(d_ref[links], -cfg.max_penetration_m)
    scale = np.concatenate([np.full(3, cfg.lr_trans), np.full(3, cfg.lr_rot),
                            np.full(len(x_ref) - 6, cfg.lr_joint)])
    lo = np.concatenate([np.full(6, -np.inf), gm.hand.joint_limits[:, 0]])
    hi = np.concatenate([np.full(6, np.inf), gm.hand.joint_limits[:, 1]])
    bounds = list(zip((lo - x_ref) / scale, (hi - x_ref) / scale, strict=True))
    weight = np.concatenate([np.full(3, 1.0 / cfg.ref_trans_scale_m**2), np.ones(len(x_ref) - 3)])
    couple = _coupling_matrix(gm.hand, len(x_ref))

    def fun(u: np.ndarray) -> tuple[float, np.ndarray]:
        x = _couple(gm.hand, x_ref + u * scale)
        dx = x - x_ref
        j = cfg.w_ref * float((weight * dx * dx).sum())
        g = 2 * cfg.w_ref * weight * dx
        gm.set_qpos(x)
        z, low = lowest_points(gm)
        under = np.minimum(z - margin_m, 0.0)
        j += _W_PEN * float((under * under).sum())
        for k in np.flatnonzero(under < 0):
            g = g + 2 * _W_PEN * under[k] * gm.point_jacobian(int(k), low[k])[2]
        if links:
            d, p, n = gm.contacts(x, links)
            pen = np.minimum(d + cfg.max_penetration_m, 0.0)
            j += W_KEEP * float(((d - keep) ** 2).sum()) + _W_PEN * float((pen * pen).sum())
            per = 2 * (W_KEEP * (d - keep) + _W_PEN * pen)
            for c, k in enumerate(links):
                g = g + per[c] * (n[c] @ gm.point_jacobian(k, p[c]))
        return j, (couple.T @ g) * scale

    x0 = x_ref if x_init is None else np.asarray(x_init, float)
    res = minimize(fun, (x0 - x_ref) / scale, jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": cfg.max_iter, "maxls": cfg.inner_iter, "ftol": cfg.tol,
                            "gtol": 1e-9})
    return _couple(gm.hand, x_ref + res.x * scale)
