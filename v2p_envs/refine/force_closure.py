"""C2 force-closure repair of one frame: move wrist and fingers so the grasp resists any push.

:func:`repair_frame` takes a :class:`GraspModel` (the hand alone with FCL shapes for its
collision geoms, the task object at the frame's pose) and the frame's reference ``x_ref`` (wrist
6 + joints: metres, radians, world frame) and returns a :class:`RepairResult` whose ``x``
minimises, near ``x_ref`` (the paper's appendix, "Physical Constraint"),

    J(x) = w_ge E_ge + w_dist sum_i (dist_i - d)^2 + w_ref ||x - x_ref||^2_W + W_pen P(x)

* contacts i: the hand geoms within ``contact_radius_m`` of the object at ``x_ref``; ``dist_i``
  the python-fcl signed distance (negative: penetration depth), p_i the nearest point on the
  hand geom, n_i the object's surface normal there (from its analytic signed distance).
* E_ge: ``n_wrenches`` external wrenches (unit forces; torques up to 1 N x
  ``torque_arm_fraction`` of the object's half-diagonal, about its centre of mass), each met by
  friction-cone forces (``mu``, ``cone_edges`` edges, normal force >= ``k_lower``) from NNLS;
  E_ge = sum_j ||G f_j + w_j||^2. W weighs wrist translation by 1 / ``ref_trans_scale_m``^2;
  P(x) is the squared penetration beyond ``max_penetration_m`` (absolute).
* Optimiser: scipy L-BFGS-B with analytic gradients on variables scaled by ``lr_trans`` /
  ``lr_rot`` / ``lr_joint``, joint limits as bounds, couplings enforced: a pass without E_ge,
  then rounds of ``qp_interval`` iterations with the forces held, re-solved between rounds, until
  closure (``w_ge E_ge < closure_tol``, no deep penetration), a round gains less than
  ``round_rtol``, or ``max_iter``. A result worse than ``x_ref`` by J is discarded.

Rationale and measurements: docs/c2_physical.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.optimize import nnls


@dataclass(frozen=True)
class ForceClosureConfig:
    mu: float = 0.15
    w_ge: float = 100.0
    w_dist: float = 1000.0
    d: float = 0.0
    k_lower: float = 0.1
    n_wrenches: int = 64
    qp_interval: int = 5
    max_iter: int = 500
    inner_iter: int = 50
    lr_trans: float = 0.01
    lr_rot: float = 0.1
    lr_joint: float = 0.1
    tol: float = 1e-7
    w_ref: float = 1.0
    ref_trans_scale_m: float = 0.01  # 1 cm of wrist shift costs like 1 rad of joint change
    contact_radius_m: float = 0.015
    max_penetration_m: float = 0.002  # penetration beyond this is penalised hard (docstring)
    closure_tol: float = 1e-3  # stop once w_ge * E_ge is below this (the grasp resists all w_j)
    round_rtol: float = 1e-3  # stop when a force re-solve round improves J by less than this
    # external torques: |tau_j| up to this fraction of the object's half-diagonal x 1 N (a push
    # anywhere on the object, e.g. a hammer head's weight, not only at its centre of mass)
    torque_arm_fraction: float = 0.5
    cone_edges: int = 8
    seed: int = 0


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross for (..., 3) arrays without its axis bookkeeping (10x faster on small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _fcl_shape(model: mujoco.MjModel, g: int):
    import fcl

    t, s = model.geom_type[g], model.geom_size[g]
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        return fcl.Sphere(s[0])
    if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return fcl.Capsule(s[0], 2.0 * s[1])
    if t == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return fcl.Cylinder(s[0], 2.0 * s[1])
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        return fcl.Box(*(2.0 * s))
    if t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return fcl.Ellipsoid(*s)
    return None  # meshes/planes: not used as hand contact links here


_MJ_KIND = {"sphere": mujoco.mjtGeom.mjGEOM_SPHERE, "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
            "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER, "box": mujoco.mjtGeom.mjGEOM_BOX}


def _bounding_radius(kind: int, size: np.ndarray) -> float:
    """Radius of a sphere about the geom's centre that contains it (MuJoCo sizes)."""
    s = np.asarray(size, float)
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return float(s[0])
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return float(s[0] + s[1])
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return float(np.hypot(s[0], s[1]))
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return float(np.linalg.norm(s[:3]))
    return float(s[:3].max())  # ellipsoid


class GraspModel:
    """The hand alone (floating wrist + joints) with FCL shapes for its collision geoms, and the
    task object with FCL primitives, at a fixed object pose."""

    def __init__(self, hand: object, object_def: object, object_pose: np.ndarray,
                 cfg: ForceClosureConfig) -> None:
        import fcl

        self.hand, self.obj, self.cfg = hand, object_def, cfg
        self.model = hand.compile()
        self.data = mujoco.MjData(self.model)
        names = (*hand.wrist_joint_names, *hand.joint_names)
        self.qadr = np.array([self.model.jnt_qposadr[self.model.joint(n).id] for n in names])
        self.dadr = np.array([self.model.jnt_dofadr[self.model.joint(n).id] for n in names])
        self.geoms, self.shapes = [], []
        # a root body that is not the palm (Shadow's forearm) has no collisions in the scene
        stub = (self.model.body(hand.root_body).id if hand.root_body != hand.palm_body else -1)
        for g in range(self.model.ngeom):
            if self.model.geom_contype[g] == 0 and self.model.geom_conaffinity[g] == 0:
                continue
            if self.model.geom_bodyid[g] == stub:
                continue
            shape = _fcl_shape(self.model, g)
            if shape is not None:
                self.geoms.append(g)
                self.shapes.append(fcl.CollisionObject(shape, fcl.Transform()))
        self.geom_radii = np.array([_bounding_radius(self.model.geom_type[g],
                                                     self.model.geom_size[g])
                                    for g in self.geoms])
        self.prim_radii = np.array([_bounding_radius(_MJ_KIND[p.kind], np.r_[p.size, 0, 0])
                                    for p in object_def.primitives])
        self.set_object_pose(object_pose)
        rng = np.random.default_rng(cfg.seed)
        f = rng.normal(size=(cfg.n_wrenches, 3))
        tau = rng.normal(size=(cfg.n_wrenches, 3))
        tau *= (rng.uniform(size=(cfg.n_wrenches, 1)) ** (1 / 3)) / np.linalg.norm(
            tau, axis=1, keepdims=True)  # uniform in the unit ball
        lo, hi = object_def.bounding_box()
        arm = cfg.torque_arm_fraction * 0.5 * float(np.linalg.norm(np.asarray(hi) - np.asarray(lo)))
        self.wrenches = np.concatenate([f / np.linalg.norm(f, axis=1, keepdims=True),
                                        arm * tau], axis=1)
        k = np.arange(cfg.cone_edges) * 2 * np.pi / cfg.cone_edges
        self._cone = np.stack([np.cos(k), np.sin(k)], axis=1)  # tangent-plane directions
        eye = np.eye(3)
        self._h = 1e-3  # metres: above float noise, below any primitive's curvature radius
        self._stencil = np.concatenate([[np.zeros(3)], self._h * eye, -self._h * eye,
                                        self._h * (eye[:, None] + eye[None]).reshape(-1, 3)])
        self._creq = fcl.CollisionRequest(enable_contact=True, num_max_contacts=1)
        self._dreq = fcl.DistanceRequest(enable_nearest_points=True)

    def set_object_pose(self, object_pose: np.ndarray) -> None:
        """Move the object (position + wxyz quaternion); the hand model is kept."""
        from ..rotations import quat_to_matrix

        self.obj_rot = np.asarray(quat_to_matrix(object_pose[3:]))
        self.obj_pos = np.asarray(object_pose[:3], float)
        self.obj_prims = self.obj.fcl_objects((self.obj_pos, object_pose[3:]))
        self.prim_centres = np.array([np.asarray(p.getTranslation()) for p in self.obj_prims])
        self.com = self.obj_pos + self.obj_rot @ np.asarray(self.obj.center_of_mass())

    # ------------------------------------------------------------------ geometry
    def set_qpos(self, x: np.ndarray) -> None:
        self.data.qpos[self.qadr] = x
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def _distance(self, k: int) -> tuple[float, np.ndarray]:
        """Signed distance of hand geom k to the object and the point on the hand geom."""
        import fcl

        g = self.geoms[k]
        obj = self.shapes[k]
        obj.setTransform(fcl.Transform(self.data.geom_xmat[g].reshape(3, 3),
                                       self.data.geom_xpos[g]))
        best, point, best_i = np.inf, self.data.geom_xpos[g].copy(), -1
        # primitives nearest first by their bounding spheres; one whose sphere bound is not
        # below the best so far can neither touch nor be nearer (measured: a mug's 28
        # primitives made the FCL loop a third of C2's time). Ties go to the lower primitive
        # index, as in a loop over all of them (a cup's wall segments meet at equal distances)
        bound = (np.linalg.norm(self.prim_centres - point, axis=1) - self.prim_radii
                 - self.geom_radii[k])
        for i in np.argsort(bound, kind="stable"):
            if bound[i] > best:
                break
            prim = self.obj_prims[i]
            if bound[i] <= 0.0:  # bounding spheres apart: no contact to test for
                res = fcl.CollisionResult()
                if fcl.collide(obj, prim, self._creq, res) and res.contacts:
                    c = res.contacts[0]
                    value = -float(c.penetration_depth)
                    if value < best or (value == best and i < best_i):
                        best, point, best_i = value, np.asarray(c.pos, float), i
                    continue
            dres = fcl.DistanceResult()
            dist = float(fcl.distance(obj, prim, self._dreq, dres))
            if dist < best or (dist == best and i < best_i):
                best, point, best_i = dist, np.asarray(dres.nearest_points[0], float), i
        return best, point

    def normals(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Outward unit normals (C, 3) of the object at world points and their derivatives
        dn/dp (C, 3, 3), from central differences of the analytic signed distance."""
        local = (points - self.obj_pos) @ self.obj_rot  # world -> object frame
        h, eye = self._h, np.eye(3)
        sd = self.obj.signed_distance((local[:, None] + self._stencil[None]).reshape(-1, 3))
        sd = sd.reshape(len(points), -1)
        s0, sp, sm = sd[:, 0], sd[:, 1:4], sd[:, 4:7]
        spp = sd[:, 7:].reshape(-1, 3, 3)  # s(x + h e_a + h e_b)
        grad = (sp - sm) / (2 * h)
        hess = (spp - sp[:, :, None] - sp[:, None, :] + s0[:, None, None]) / (h * h)
        norm = np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-9)
        n_local = grad / norm
        proj = eye[None] - n_local[:, :, None] * n_local[:, None, :]
        dn_local = proj @ hess / norm[:, :, None]
        n = n_local @ self.obj_rot.T
        dn = self.obj_rot[None] @ dn_local @ self.obj_rot.T[None]
        return n, dn

    def contacts(self, x: np.ndarray, links: list[int]) -> tuple[np.ndarray, np.ndarray,
                                                                  np.ndarray]:
        """(dist (C,), points (C, 3), outward normals (C, 3)) for the contact links at x."""
        self.set_qpos(x)
        out = [self._distance(k) for k in links]
        dist = np.array([o[0] for o in out])
        pts = np.array([o[1] for o in out])
        self.last_dn = None
        normals, self.last_dn = self.normals(pts)
        return dist, pts, normals

    def point_jacobian(self, k: int, point: np.ndarray) -> np.ndarray:
        """(3, n_x) Jacobian of a point fixed to hand geom k's body w.r.t. the variables x."""
        jacp = np.zeros((3, self.model.nv))
        mujoco.mj_jac(self.model, self.data, jacp, None, point,
                      int(self.model.geom_bodyid[self.geoms[k]]))
        return jacp[:, self.dadr]

    # ------------------------------------------------------------------ grasp energy
    def grasp_map(self, pts: np.ndarray, normals_out: np.ndarray) -> np.ndarray:
        """(6, C * edges) wrench of unit edge forces: friction-cone edges n + mu t at p_i."""
        n = -normals_out  # the finger pushes into the object
        helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        t1 = _cross(n, np.broadcast_to(helper, n.shape))
        t1 /= np.maximum(np.sqrt((t1 * t1).sum(1, keepdims=True)), 1e-12)  # n = 0: no normal
        t2 = _cross(n, t1)
        c, s = self._cone[:, 0], self._cone[:, 1]
        edges = n[:, None] + self.cfg.mu * (c[None, :, None] * t1[:, None]
                                            + s[None, :, None] * t2[:, None])  # (C, E, 3)
        torque = _cross(np.broadcast_to((pts - self.com)[:, None], edges.shape), edges)
        return np.concatenate([edges, torque], axis=2).reshape(-1, 6).T

    def solve_forces(self, grasp: np.ndarray) -> np.ndarray:
        """(n_wrenches, C * edges) cone coefficients: each edge >= k_lower / edges, so every
        contact pushes with a normal force >= k_lower; NNLS on the remainder."""
        lam0 = np.full(grasp.shape[1], self.cfg.k_lower / self.cfg.cone_edges)
        base = grasp @ lam0
        out = np.empty((len(self.wrenches), grasp.shape[1]))
        for j, w in enumerate(self.wrenches):
            mu, _ = nnls(grasp, -(base + w), maxiter=20 * grasp.shape[1])
            out[j] = lam0 + mu
        return out

    def energy(self, grasp: np.ndarray, lam: np.ndarray) -> float:
        r = lam @ grasp.T + self.wrenches
        return float((r * r).sum())

    def energy_grad(self, pts: np.ndarray, normals_out: np.ndarray, lam: np.ndarray
                    ) -> tuple[float, np.ndarray, np.ndarray]:
        """E_ge with the forces ``lam`` held, and its gradients (C, 3) with respect to the contact
        points and the outward normals (the same cone frames as :meth:`grasp_map`)."""
        mu = self.cfg.mu
        n = -normals_out
        helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        u = _cross(n, np.broadcast_to(helper, n.shape))
        un = np.maximum(np.sqrt((u * u).sum(1, keepdims=True)), 1e-12)
        t1 = u / un
        t2 = _cross(n, t1)
        lam = lam.reshape(len(lam), len(pts), -1)  # (J, C, E)
        a, b, c = lam.sum(-1), lam @ self._cone[:, 0], lam @ self._cone[:, 1]
        f = a[..., None] * n + mu * (b[..., None] * t1 + c[..., None] * t2)  # (J, C, 3)
        arm = pts - self.com
        r_f = f.sum(1) + self.wrenches[:, :3]
        r_t = _cross(np.broadcast_to(arm, f.shape), f).sum(1) + self.wrenches[:, 3:]
        energy = float((r_f * r_f).sum() + (r_t * r_t).sum())
        g = 2.0 * (r_f[:, None] + _cross(np.broadcast_to(r_t[:, None], f.shape),
                                         np.broadcast_to(arm, f.shape)))  # dE/df (J, C, 3)
        d_arm = 2.0 * _cross(f, np.broadcast_to(r_t[:, None], f.shape)).sum(0)
        va, vb, vc = ((w[..., None] * g).sum(0) for w in (a, b, c))

        def vjp_t1(v: np.ndarray) -> np.ndarray:  # v^T d t1 / d n
            pv = v - (v * t1).sum(1, keepdims=True) * t1
            return _cross(helper, pv) / un

        d_n = va + mu * (vjp_t1(vb) + _cross(t1, vc) + vjp_t1(_cross(vc, n)))
        return energy, d_arm, -d_n


@dataclass
class RepairResult:
    x: np.ndarray
    objective_before: float
    objective_after: float
    energy_before: float
    energy_after: float
    dist_before: np.ndarray
    dist_after: np.ndarray
    iterations: int


def repair_frame(gm: GraspModel, x_ref: np.ndarray, x_init: np.ndarray | None = None
                 ) -> RepairResult:
    """Minimise J near the reference frame x_ref (wrist 6 + joints); see the module docstring.
    ``x_init`` warm-starts (e.g. from the previous repaired frame)."""
    from scipy.optimize import minimize

    cfg = gm.cfg
    dist, _, _ = gm.contacts(x_ref, list(range(len(gm.geoms))))
    links = [k for k in range(len(gm.geoms)) if dist[k] <= cfg.contact_radius_m]
    if len(links) < 2:
        empty = np.zeros(len(links))
        return RepairResult(x_ref.copy(), 0.0, 0.0, 0.0, 0.0, empty, empty, 0)
    # optimise u = (x - x_ref) / scale: the paper's per-group step scales make every variable
    # O(1) for L-BFGS (1 unit = 1 cm of wrist shift, 0.1 rad of rotation or joint angle)
    scale = np.concatenate([np.full(3, cfg.lr_trans), np.full(3, cfg.lr_rot),
                            np.full(len(x_ref) - 6, cfg.lr_joint)])
    lo = np.concatenate([np.full(6, -np.inf), gm.hand.joint_limits[:, 0]])
    hi = np.concatenate([np.full(6, np.inf), gm.hand.joint_limits[:, 1]])
    bounds = list(zip((lo - x_ref) / scale, (hi - x_ref) / scale, strict=True))
    weight = np.concatenate([np.full(3, 1.0 / cfg.ref_trans_scale_m**2), np.ones(len(x_ref) - 3)])
    floor = -cfg.max_penetration_m  # absolute: a retargeted link sunk 1-2 cm in must come out

    def terms(x: np.ndarray, lam: np.ndarray | None):
        d, p, n = gm.contacts(x, links)
        grasp = gm.grasp_map(p, n)
        lam = gm.solve_forces(grasp) if lam is None else lam
        e = gm.energy(grasp, lam)
        dx = x - x_ref
        pen = np.minimum(d - floor, 0.0)
        j = (cfg.w_ge * e + cfg.w_dist * float(((d - cfg.d) ** 2).sum())
             + cfg.w_ref * float((weight * dx * dx).sum()) + _W_PEN * float((pen * pen).sum()))
        return j, e, d, grasp, lam

    x = x_ref.copy() if x_init is None else np.asarray(x_init, float).copy()
    j0, e0, d0, _, _ = terms(x_ref, None)
    couple = _coupling_matrix(gm.hand, len(x_ref))
    x, iterations = _distance_pass(gm, x_ref, x, links, floor, weight, scale, bounds, couple)
    j_prev = np.inf
    while iterations < cfg.max_iter:
        _, e_now, d_now, _, lam = terms(x, None)  # the force QP, re-solved every qp_interval
        if cfg.w_ge * e_now < cfg.closure_tol and d_now.min() >= floor - 1e-4:
            break  # force closure without deep penetration: the rest would only trade mm

        def fun(u: np.ndarray, lam=lam) -> tuple[float, np.ndarray]:
            return _objective_grad(gm, _couple(gm.hand, x_ref + u * scale), x_ref, links, lam,
                                   floor, weight, couple, scale)

        res = minimize(fun, (x - x_ref) / scale, jac=True, method="L-BFGS-B", bounds=bounds,
                       options={"maxiter": cfg.qp_interval, "maxls": cfg.inner_iter,
                                "ftol": cfg.tol, "gtol": 1e-9})
        x = _couple(gm.hand, x_ref + res.x * scale)
        iterations += max(1, int(res.nit))
        if j_prev - res.fun < max(cfg.tol, cfg.round_rtol * abs(j_prev)) or res.nit == 0:
            break  # a round of qp_interval steps gained < 0.1%: stuck (e.g. an unreachable floor)
        j_prev = res.fun
    j1, e1, d1, _, _ = terms(x, None)
    if j1 > j0:  # never return a frame worse than the reference by the objective
        x, j1, e1, d1 = x_ref.copy(), j0, e0, d0
    return RepairResult(x, j0, j1, e0, e1, d0, d1, iterations)


def _coupling_matrix(hand: object, n_x: int) -> np.ndarray:
    """(n_x, n_x) Jacobian of :func:`_couple` (mimic joints are affine in their masters)."""
    eye = np.eye(n_x)
    zero = _couple(hand, np.zeros(n_x))
    return np.stack([_couple(hand, e) - zero for e in eye], axis=1)


def _objective_grad(gm: GraspModel, x: np.ndarray, x_ref: np.ndarray, links: list[int],
                    lam: np.ndarray, floor: float, weight: np.ndarray, couple: np.ndarray,
                    scale: np.ndarray) -> tuple[float, np.ndarray]:
    """J at x with the forces held, and its analytic gradient in the scaled variables. The
    contact points are treated as fixed to their links over a step (exact for the distances by
    the envelope theorem; for E_ge it drops the points' sliding on the link surfaces)."""
    cfg = gm.cfg
    d, p, n = gm.contacts(x, links)
    e, d_p, d_n = gm.energy_grad(p, n, lam)
    d_p = d_p + np.einsum("cab,ca->cb", gm.last_dn, d_n)  # normals turn as the points move
    dx = x - x_ref
    pen = np.minimum(d - floor, 0.0)
    j = (cfg.w_ge * e + cfg.w_dist * float(((d - cfg.d) ** 2).sum())
         + cfg.w_ref * float((weight * dx * dx).sum()) + _W_PEN * float((pen * pen).sum()))
    per_point = (2 * (cfg.w_dist * (d - cfg.d) + _W_PEN * pen))[:, None] * n + cfg.w_ge * d_p
    g = sum(per_point[c] @ gm.point_jacobian(k, p[c]) for c, k in enumerate(links))
    g = g + 2 * cfg.w_ref * weight * dx
    return j, (couple.T @ g) * scale


def _distance_pass(gm: GraspModel, x_ref: np.ndarray, x: np.ndarray, links: list[int],
                   floor: float, weight: np.ndarray, scale: np.ndarray, bounds: list,
                   couple: np.ndarray) -> tuple[np.ndarray, int]:
    """J without the grasp energy (distance, penetration and reference terms), with its analytic
    gradient: d dist_i / dx = n_i . J_i(p_i) (outward object normal at the contact point, the
    point's Jacobian on its hand link). Most unstable retargeted frames already reach closure in
    the model (E_ge ~ 0 with a few contacts and mu = 0.15) and fail only by penetration; this
    pass fixes those in tens of evaluations instead of the finite-difference loop's ~20 per
    gradient. The caller then runs the full J where closure is still missing."""
    from scipy.optimize import minimize

    cfg = gm.cfg

    def fun_grad(u: np.ndarray) -> tuple[float, np.ndarray]:
        xx = _couple(gm.hand, x_ref + u * scale)
        d, p, n = gm.contacts(xx, links)
        dd = np.stack([n[c] @ gm.point_jacobian(k, p[c]) for c, k in enumerate(links)])
        dx = xx - x_ref
        pen = np.minimum(d - floor, 0.0)
        j = (cfg.w_dist * float(((d - cfg.d) ** 2).sum()) + _W_PEN * float((pen * pen).sum())
             + cfg.w_ref * float((weight * dx * dx).sum()))
        g = 2 * (cfg.w_dist * (d - cfg.d) + _W_PEN * pen) @ dd + 2 * cfg.w_ref * weight * dx
        return j, (couple.T @ g) * scale

    res = minimize(fun_grad, (x - x_ref) / scale, jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": cfg.max_iter, "maxls": cfg.inner_iter, "ftol": cfg.tol,
                            "gtol": 1e-9})
    return _couple(gm.hand, x_ref + res.x * scale), int(res.nit)


_W_PEN = 1e9  # J per m^2 beyond the penetration floor: 1 mm over costs 1000 (w_ge * E is <= ~6400)


def _couple(hand: object, x: np.ndarray) -> np.ndarray:
    out = x.copy()
    out[6:] = hand.enforce_couplings(x[6:])
    return out
