"""Collision geometry for grasp synthesis: the human hand as capsules, the objects as torch SDFs.

**Joint angles.** ``q`` (..., 22) are the Arti-MANO hinge angles (radians, :data:`HINGE_NAMES`,
limits :data:`HINGE_LIMITS`), each about its hinge's axis in MANO's canonical frame at the flat
hand (``axis_in_root_at_q0`` of ManipTrans' Arti-MANO URDF, whose joints are the MANO template's):
fingers MCP abduction (y) then flexion (z), PIP, DIP; thumb CMC (x, y, z), MCP (y, z), IP.
:func:`hinges_to_pose` maps them to MANO θ (..., 15, 3): a single hinge is ``angle * axis``, the
co-located 2-3 hinges of an MCP/CMC are composed in chain order (product of exponentials).

**Hand model** (:class:`HandGeometry`, built from a :class:`~v2p_envs.human.HumanHand`'s rest
keypoints, so it follows β): one capsule per phalanx with the D-Grasp/ArtiGrasp radii
(:data:`PHALANX_RADII_M`; the distal capsule ends one radius short of the tip keypoint, so its cap
reaches the tip), and the palm as a fan of :data:`N_PALM` capsules (radius half the D-Grasp palm
box thickness) from a heel line near the wrist to the knuckle line, plus a heel capsule. Every
capsule is rigid to one MANO joint frame and is posed with ``HumanHand.forward(...,
return_transforms=True)``: batched, torch-differentiable.

**Contact points.** A finger's *pad* is on the palmar surface of its distal capsule, one radius
proximal of the tip keypoint (the centre of the capsule's end cap) and one radius out along the
pad normal ``unit(a × u)`` (``a`` the DIP/IP flexion axis, ``u`` the distal bone direction: the
direction in which flexion moves the tip). *Palm points* lie on the palmar surface (canonical -y)
of the central palm capsules, for power grasps.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from v2p_envs import rotations
from v2p_envs.human import FINGER_KEYPOINTS, FINGERS, MANO_JOINT_TO_KEYPOINT, HumanHand
from v2p_envs.objects import ObjectDef, get_object

# Arti-MANO hinges (ManipTrans rh_mano.urdf): name, MANO joint row 0-14 (index 0-2, middle 3-5,
# pinky 6-8, ring 9-11, thumb 12-14), axis in the canonical frame at q = 0, lower, upper (rad).
_ABD, _MCP, _PIP, _DIP = (-0.17453, 0.17453), (0.0, 1.5708), (0.0, 1.74533), (0.0, 1.39626)
_HINGES: tuple[tuple[str, int, tuple[float, float, float], tuple[float, float]], ...] = (
    ("index1y", 0, (-0.055853, 0.998353, 0.013115), _ABD),
    ("index1z", 0, (0.228591, 0.0, 0.973522), _MCP),
    ("index2", 1, (0.067688, 0.0, 0.997707), _PIP),
    ("index3", 2, (-0.00515, 0.0, 0.999987), _DIP),
    ("middle1y", 3, (-0.015602, 0.999878, -0.000553), _ABD),
    ("middle1z", 3, (-0.035447, 0.0, 0.999372), _MCP),
    ("middle2", 4, (-0.176591, 0.0, 0.984284), _PIP),
    ("middle3", 5, (-0.169716, 0.0, 0.985493), _DIP),
    ("ring1y", 9, (-0.043711, 0.998942, -0.014264), _ABD),
    ("ring1z", 9, (-0.310234, 0.0, 0.95066), _MCP),
    ("ring2", 10, (-0.177219, 0.0, 0.984171), _PIP),
    ("ring3", 11, (-0.308707, 0.0, 0.951157), _DIP),
    ("pinky1y", 6, (-0.102854, 0.992596, -0.064609), _ABD),
    ("pinky1z", 6, (-0.531923, 0.0, 0.846793), _MCP),
    ("pinky2", 7, (-0.592027, 0.0, 0.805918), _PIP),
    ("pinky3", 8, (-0.545672, 0.0, 0.837999), _DIP),
    ("thumb1x", 12, (0.624589, 0.402457, -0.669266), (0.0, 1.0472)),
    ("thumb1y", 12, (0.458215, 0.505111, 0.73137), (-0.2618, 1.0472)),
    ("thumb1z", 12, (0.632399, -0.763473, 0.131074), (-1.0472, 1.0472)),
    ("thumb2y", 13, (0.639402, 0.577159, 0.507989), _ABD),
    ("thumb2z", 13, (0.429565, -0.816119, 0.386554), _MCP),
    ("thumb3", 14, (0.442947, -0.815484, 0.372537), _DIP),
)
HINGE_NAMES: tuple[str, ...] = tuple(h[0] for h in _HINGES)
HINGE_LIMITS = np.array([h[3] for h in _HINGES])  # (22, 2) rad
_RAW_AXES = np.array([h[2] for h in _HINGES])
HINGE_AXES = _RAW_AXES / np.linalg.norm(_RAW_AXES, axis=1, keepdims=True)  # (22, 3) unit
_ROWS = np.array([h[1] for h in _HINGES])
HINGES_OF_FINGER = {f: tuple(range(4 * i, 4 * i + 4)) for i, f in enumerate(FINGERS[1:])}
HINGES_OF_FINGER["thumb"] = tuple(range(16, 22))
# D-Grasp / ArtiGrasp capsule radii (m), per finger (FINGERS order) and phalanx (prox, mid, dist)
PHALANX_RADII_M = {"thumb": (0.01, 0.01, 0.01), "index": (0.009, 0.0075, 0.0075),
                   "middle": (0.009, 0.0075, 0.0075), "ring": (0.009, 0.0075, 0.0075),
                   "little": (0.009, 0.0075, 0.0065)}  # fmt: skip
PALM_RADIUS_M = 0.0135  # half the D-Grasp palm box thickness (0.027 m)
HEEL_RADIUS_M = 0.015  # D-Grasp heel capsule
N_PALM = 8  # palm capsules: 1 mm ripple on the palm surface at the knuckles
# Heel line (canonical, relative to the wrist, m): where the palm fan starts, radial to ulnar.
_HEEL = ((-0.015, -0.004, 0.018), (-0.015, -0.004, -0.032))
_PALM_POINTS = ((2, 0.55), (4, 0.45), (4, 0.8), (6, 0.55))  # (palm capsule, fraction to MCP)
_MANO_ROW = {"index": 0, "middle": 1, "little": 2, "ring": 3, "thumb": 4}  # MANO chain per finger
SAMPLE_SPACING_M = 0.004  # capsule axis samples for the optimisation's distance terms


def _torch() -> Any:
    import torch

    return torch


def hinges_to_pose(q: Any) -> Any:
    """MANO θ (..., 15, 3) of Arti-MANO hinge angles q (..., 22), radians; numpy or torch."""
    torch = _torch()
    is_np = not rotations.is_torch(q)
    qt = torch.as_tensor(np.asarray(q, dtype=float)) if is_np else q
    axes = torch.as_tensor(HINGE_AXES, dtype=qt.dtype, device=qt.device)
    aa = qt[..., :, None] * axes  # (..., 22, 3) one rotation per hinge
    quat = rotations.axis_angle_to_quat(aa)
    rows: list[Any] = []
    for row in range(15):
        idx = np.flatnonzero(_ROWS == row)
        if len(idx) == 1:
            rows.append(aa[..., idx[0], :])
            continue
        qj = quat[..., idx[0], :]
        for i in idx[1:]:  # parent hinge first: R = exp(a1 q1) exp(a2 q2) ...
            qj = rotations.quat_multiply(qj, quat[..., i, :])
        rows.append(rotations.quat_to_axis_angle(qj))
    pose = torch.stack(rows, dim=-2)
    return pose.detach().numpy() if is_np else pose


class PosedHand(NamedTuple):
    """Posed collision model (object/world frame of the inputs, metres); torch tensors."""

    keypoints: Any  # (..., 21, 3)
    cap_a: Any  # (..., C, 3) capsule segment starts
    cap_b: Any  # (..., C, 3) capsule segment ends
    pads: Any  # (..., 5, 3) fingertip pad points, FINGERS order
    pad_normals: Any  # (..., 5, 3) outward unit normals of the pads
    palm_points: Any  # (..., P, 3) palm contact points
    palm_normal: Any  # (..., 3) outward normal of the palm (canonical -y)


class HandGeometry:
    """Capsule model of a :class:`HumanHand` of shape β (see the module docstring).

    :param hand: the kinematic hand (default: the template right hand).
    :param hand_shape: β (10,), fixed for this geometry.
    """

    def __init__(self, hand: HumanHand | None = None, hand_shape: np.ndarray | None = None):
        self.hand = hand or HumanHand("right", use_env=False)
        if self.hand.side != "right":
            raise ValueError("HandGeometry models the right hand (mirror results for the left)")
        self.hand_shape = np.zeros(10) if hand_shape is None else np.asarray(hand_shape, float)
        rest = np.asarray(self.hand.rest_keypoints(self.hand_shape), dtype=float)
        parents, a, b, radii, names = [], [], [], [], []
        pad_pts, pad_nrm, pad_parent = [], [], []
        for f in FINGERS:
            kps, row = FINGER_KEYPOINTS[f], 3 * _MANO_ROW[f]
            for k in range(3):
                p0, p1, r = rest[kps[k]], rest[kps[k + 1]], PHALANX_RADII_M[f][k]
                if k == 2:
                    u = (p1 - p0) / np.linalg.norm(p1 - p0)
                    p1 = p1 - r * u  # the end cap reaches the tip keypoint
                    flex = HINGE_AXES[HINGES_OF_FINGER[f][-1]]
                    n = np.cross(flex, u)
                    n /= np.linalg.norm(n)
                    pad_pts.append(p1 + r * n)
                    pad_nrm.append(n)
                    pad_parent.append(row + 3)
                parents.append(row + 1 + k)
                a.append(p0)
                b.append(p1)
                radii.append(r)
                names.append(f"{f}{k + 1}")
        mcps = rest[[FINGER_KEYPOINTS[f][0] for f in FINGERS[1:]]]
        seg = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(mcps, axis=0), axis=1))]
        heel = np.array(_HEEL)
        self.palm_first = len(a)
        for i, t in enumerate(np.linspace(0.0, 1.0, N_PALM)):
            end = np.array([np.interp(t * seg[-1], seg, mcps[:, c]) for c in range(3)])
            a.append(heel[0] + t * (heel[1] - heel[0]))
            b.append(end)
            parents.append(0)
            radii.append(PALM_RADIUS_M)
            names.append(f"palm{i}")
        a.append(heel[0])
        b.append(heel[1])
        parents.append(0)
        radii.append(HEEL_RADIUS_M)
        names.append("heel")
        self.capsule_names: tuple[str, ...] = tuple(names)
        self.capsule_parents = np.array(parents)  # MANO joint index 0-15 of each capsule
        self.radii = np.array(radii)
        a_arr, b_arr = np.array(a), np.array(b)
        palm_pts = [a_arr[self.palm_first + i] + t * (b_arr - a_arr)[self.palm_first + i]
                    + np.array([0.0, -PALM_RADIUS_M, 0.0]) for i, t in _PALM_POINTS]  # fmt: skip
        joints = rest[list(MANO_JOINT_TO_KEYPOINT)]  # (16, 3) rest joints, relative to the wrist
        # points in each parent joint's local frame (canonical axes, origin at the joint)
        self._local_a = a_arr - joints[self.capsule_parents]
        self._local_b = b_arr - joints[self.capsule_parents]
        self._pad_parent = np.array(pad_parent)
        self._local_pads = np.array(pad_pts) - joints[self._pad_parent]
        self._pad_normals = np.array(pad_nrm)
        self._local_palm = np.array(palm_pts) - joints[0]
        lengths = np.linalg.norm(b_arr - a_arr, axis=1)
        counts = np.maximum(2, np.ceil(lengths / SAMPLE_SPACING_M).astype(int) + 1)
        self.sample_capsule = np.repeat(np.arange(len(a)), counts)  # (S,) capsule of each sample
        self.sample_t = np.concatenate([np.linspace(0.0, 1.0, c) for c in counts])

    @property
    def n_capsules(self) -> int:
        return len(self.radii)

    def pose(self, hand_pose: Any, wrist_rot: Any, wrist_pos: Any) -> PosedHand:
        """Posed capsules and contact points from θ (..., 15, 3), R (..., 3, 3), t (..., 3),
        torch tensors (numpy is converted); frames and units as the inputs."""
        torch = _torch()
        ref = next((x for x in (hand_pose, wrist_rot, wrist_pos) if rotations.is_torch(x)), None)
        dtype = torch.float64 if ref is None else ref.dtype

        def as_t(x: Any) -> Any:
            return x if rotations.is_torch(x) else torch.as_tensor(np.asarray(x), dtype=dtype)

        hand_pose, wrist_rot, wrist_pos = as_t(hand_pose), as_t(wrist_rot), as_t(wrist_pos)
        beta = torch.as_tensor(np.array(self.hand_shape), dtype=dtype)  # may be read-only
        fk = self.hand.forward(hand_pose, beta, wrist_rot, wrist_pos, return_transforms=True)
        rot, trans = fk.transforms[..., :3, :3], fk.transforms[..., :3, 3]

        def place(local: np.ndarray, parents: np.ndarray) -> Any:
            loc = torch.as_tensor(local, dtype=dtype)
            return (rot[..., parents, :, :] @ loc[..., None])[..., 0] + trans[..., parents, :]

        normals = torch.as_tensor(self._pad_normals, dtype=dtype)
        pad_n = (rot[..., self._pad_parent, :, :] @ normals[..., None])[..., 0]
        palm_n = rot[..., 0, :, 1] * -1.0
        zeros = np.zeros(len(self._local_palm), dtype=int)
        return PosedHand(
            fk.keypoints, place(self._local_a, self.capsule_parents),
            place(self._local_b, self.capsule_parents), place(self._local_pads, self._pad_parent),
            pad_n, place(self._local_palm, zeros), palm_n,
        )  # fmt: skip

    def sample_points(self, posed: PosedHand) -> tuple[Any, Any]:
        """Axis samples (..., S, 3) of all capsules (spacing <= ``SAMPLE_SPACING_M``) and their
        radii (S,), for distance terms: a capsule's distance is min(sdf(sample)) - radius."""
        torch = _torch()
        a, b = posed.cap_a[..., self.sample_capsule, :], posed.cap_b[..., self.sample_capsule, :]
        t = torch.as_tensor(self.sample_t, dtype=a.dtype)[:, None]
        return a + t * (b - a), torch.as_tensor(self.radii[self.sample_capsule], dtype=a.dtype)


def _safe_norm(x: Any, dim: int = -1) -> Any:
    """Euclidean norm with a finite gradient at 0 (value off by at most 1e-9 m)."""
    return ((x * x).sum(dim) + 1e-18).sqrt()


class ObjectSDF:
    """Analytic signed distance of an :class:`ObjectDef` in torch (metres, object frame,
    positive outside): min over its primitives (or only those indexed by ``parts``), the same
    formulas as ``ObjectDef``."""

    def __init__(self, obj: ObjectDef, parts: tuple[int, ...] | None = None) -> None:
        self.name = obj.name
        self._groups: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        chosen = [p for i, p in enumerate(obj.primitives) if parts is None or i in parts]
        for kind in ("box", "cylinder", "capsule", "sphere"):
            prims = [p for p in chosen if p.kind == kind]
            if prims:
                rots = np.array([rotations.quat_to_matrix(np.array(p.quat, float)) for p in prims])
                pos = np.array([p.pos for p in prims], float)
                size = np.array([p.size for p in prims], float)
                self._groups[kind] = (rots, pos, size)

    def __call__(self, points: Any) -> Any:
        """Signed distance (...,) of object-frame points (..., 3), torch (numpy converted)."""
        torch = _torch()
        is_np = not rotations.is_torch(points)
        pts = torch.as_tensor(np.asarray(points, dtype=float)) if is_np else points
        out = []
        for kind, (rots, pos, size) in self._groups.items():
            rot, p0 = torch.as_tensor(rots, dtype=pts.dtype), torch.as_tensor(pos, dtype=pts.dtype)
            s = torch.as_tensor(size, dtype=pts.dtype)
            local = ((pts[..., None, :] - p0)[..., None, :] @ rot)[..., 0, :]  # (..., n, 3)
            if kind == "sphere":
                d = _safe_norm(local) - s[:, 0]
            elif kind == "capsule":
                z = local[..., 2] - local[..., 2].clamp(-s[:, 1], s[:, 1])
                d = _safe_norm(torch.stack([local[..., 0], local[..., 1], z], -1)) - s[:, 0]
            else:
                if kind == "box":
                    q = local.abs() - s
                else:
                    radial = _safe_norm(local[..., :2]) - s[:, 0]
                    q = torch.stack([radial, local[..., 2].abs() - s[:, 1]], -1)
                d = _safe_norm(q.clamp(min=0.0)) + q.max(-1).values.clamp(max=0.0)
            out.append(d)
        sdf = torch.cat(out, -1).min(-1).values
        return sdf.numpy() if is_np else sdf


def capsule_clearance(
    obj: ObjectDef, cap_a: np.ndarray, cap_b: np.ndarray, radii: np.ndarray, step_m: float = 5e-4
) -> np.ndarray:
    """Signed clearance (C,) of capsules (C, 3)-(C, 3) with radii (C,) from ``obj`` with its own
    numpy ``signed_distance``, sampling each axis every ``step_m``: negative = penetration (m)."""
    a, b = np.asarray(cap_a, float), np.asarray(cap_b, float)
    n = int(np.ceil(np.linalg.norm(b - a, axis=1).max() / step_m)) + 1
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    pts = a[:, None] + t * (b - a)[:, None]
    return obj.signed_distance(pts.reshape(-1, 3)).reshape(len(a), n).min(1) - radii


Obstacle = tuple[str, np.ndarray]  # (object name, 4x4 pose in the grasped object's frame)


def obstacle_clearance(obstacles: tuple[Obstacle, ...], cap_a: np.ndarray, cap_b: np.ndarray,
                       radii: np.ndarray) -> float:
    """Smallest signed clearance (m) of capsules (object frame) from fixed ``obstacles`` (the
    supports a tool rests on), +inf without obstacles."""
    out = np.inf
    for name, pose in obstacles:
        tf = np.asarray(pose, float)
        local_a = (np.asarray(cap_a) - tf[:3, 3]) @ tf[:3, :3]
        local_b = (np.asarray(cap_b) - tf[:3, 3]) @ tf[:3, :3]
        out = min(out, float(capsule_clearance(get_object(name), local_a, local_b, radii).min()))
    return out


class ObstacleSDF:
    """Torch signed distance (..., ) of object-frame points to the union of fixed obstacles."""

    def __init__(self, obstacles: tuple[Obstacle, ...]) -> None:
        self.parts = [(ObjectSDF(get_object(name)), np.asarray(pose, float))
                      for name, pose in obstacles]

    def __call__(self, points: Any) -> Any:
        torch = _torch()
        out = []
        for sdf, tf in self.parts:
            rot, t = torch.as_tensor(tf[:3, :3], dtype=points.dtype), torch.as_tensor(
                tf[:3, 3], dtype=points.dtype)
            out.append(sdf((points - t) @ rot))
        return torch.stack(out, -1).min(-1).values


def evaluate_pose(object_name: str, geo: HandGeometry, hand_pose: np.ndarray,
                  wrist_rot: np.ndarray, wrist_pos: np.ndarray,
                  world_from_object: np.ndarray | None = None,
                  obstacles: tuple[Obstacle, ...] = ()) -> dict[str, Any]:
    """Exact-check metrics of a hand pose (object frame): ``clearance_mm`` (smallest capsule
    clearance from the object, negative inside), ``penetration_mm`` (max over capsules, object,
    table and obstacles), ``table_mm``, ``pads_mm`` (5,) pad signed distances, ``keypoints``;
    with ``obstacles`` (fixed supports, see :func:`obstacle_clearance`) also ``support_mm``."""
    obj = get_object(object_name)
    posed = geo.pose(hand_pose, wrist_rot, wrist_pos)
    a, b = posed.cap_a.numpy(), posed.cap_b.numpy()
    clearance = float(capsule_clearance(obj, a, b, geo.radii).min())
    pen = max(0.0, -clearance)
    table = 0.0
    if world_from_object is not None:
        tf = np.asarray(world_from_object, float)
        z = np.minimum(a @ tf[2, :3], b @ tf[2, :3]) + tf[2, 3] - geo.radii
        table = max(0.0, -float(z.min()))
    pads = obj.signed_distance(posed.pads.numpy())
    out = {"clearance_mm": 1000.0 * clearance, "penetration_mm": 1000.0 * max(pen, table),
           "table_mm": 1000.0 * table, "pads_mm": [float(x) for x in 1000.0 * pads],
           "keypoints": posed.keypoints.numpy()}
    if obstacles:
        support = max(0.0, -obstacle_clearance(obstacles, a, b, geo.radii))
        out["support_mm"] = 1000.0 * support
        out["penetration_mm"] = max(out["penetration_mm"], 1000.0 * support)
    return out
