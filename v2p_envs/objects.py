"""Task objects as compositions of primitives: one definition, four consistent views.

An :class:`ObjectDef` is a tuple of :class:`Primitive` (box, cylinder, capsule, sphere) posed in the
object frame (metres, +z up in the object's resting pose). From it come MuJoCo geoms
(:meth:`~ObjectDef.add_to_body`), a watertight ``trimesh`` union (:meth:`~ObjectDef.mesh`), surface
samples, python-fcl shapes and analytic distances. Hollow vessels (cup, mug, bowl, glass, plate) are
a bottom disc plus a ring of N wall boxes, the same boxes in all views, so all agree the cavity is
empty. Object frame origin: on the vertical axis at the bottom face for standing objects; the
centre for the orange; for tools lying on the table (brush, hammer, toothbrush) on the handle axis
at the butt, +x along the handle towards the working end. Primitive ``size`` follows MuJoCo: box
half-extents (3), cylinder/capsule (radius, half-length along local z), sphere (radius,).
Quaternions are wxyz. :meth:`~ObjectDef.signed_distance` is positive outside, negative inside
(trimesh's ``proximity.signed_distance`` is the opposite).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

if TYPE_CHECKING:  # imported lazily where used: trimesh ~1 s, mujoco ~0.15 s, fcl ~0.08 s
    import fcl
    import mujoco
    import trimesh

PrimitiveKind = Literal["box", "cylinder", "capsule", "sphere"]
_SIZE_LEN = {"box": 3, "cylinder": 2, "capsule": 2, "sphere": 1}
_MESH_SECTIONS = 64  # cylinder/capsule facets: sagitta < 0.05 mm at r = 4 cm
_SPHERE_SUBDIV = 4  # icosphere: 5120 faces


class UnknownObjectError(ValueError):
    """Raised by :func:`get_object` for a name that is not in :data:`OBJECT_NAMES`."""


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix (3,3) of a wxyz quaternion (normalised here)."""
    q = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    w, v = q[0], q[1:]
    cross = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return (w * w - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) + 2.0 * w * cross


def _pose_matrix(pose: np.ndarray | tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """4x4 transform from ``None`` (identity), a 4x4 matrix, or ``(pos (3,), quat wxyz (4,))``."""
    if pose is None:
        return np.eye(4)
    if isinstance(pose, np.ndarray) and pose.shape == (4, 4):
        return pose.astype(float)
    mat = np.eye(4)
    mat[:3, :3], mat[:3, 3] = _quat_to_mat(np.asarray(pose[1])), np.asarray(pose[0], dtype=float)
    return mat


@dataclass(frozen=True)
class Primitive:
    """One convex solid in the object frame.

    kind: "box" | "cylinder" | "capsule" | "sphere"; size: MuJoCo convention, metres; pos: centre,
    metres; quat: wxyz (local z is the axis of cylinders and capsules). density_kg_m3: nominal
    material density, only a relative weight to split the object's mass over its primitives.
    friction (MuJoCo sliding, torsional, rolling) and rgba override the object's values.
    """

    kind: PrimitiveKind
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    density_kg_m3: float = 1000.0
    friction: tuple[float, float, float] | None = None
    rgba: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        n = _SIZE_LEN.get(self.kind)
        if n is None or len(self.size) != n or min(self.size) <= 0:
            raise ValueError(f"bad primitive {self.kind!r} size {self.size}: see _SIZE_LEN, > 0")
        if abs(math.hypot(*self.quat) - 1.0) > 1e-6:
            raise ValueError(f"primitive quat {self.quat} is not a unit quaternion")

    @property
    def volume(self) -> float:
        """Analytic volume, m^3."""
        s = self.size
        if self.kind == "box":
            return 8.0 * s[0] * s[1] * s[2]
        ball = 4.0 / 3.0 * math.pi * s[0] ** 3
        if self.kind == "sphere":
            return ball
        return math.pi * s[0] ** 2 * 2.0 * s[1] + (ball if self.kind == "capsule" else 0.0)

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact axis-aligned bounds (lo (3,), hi (3,)), metres, object frame."""
        rot, s = _quat_to_mat(np.array(self.quat)), self.size
        if self.kind == "box":
            half = np.abs(rot) @ np.array(s)
        elif self.kind == "sphere":
            half = np.full(3, s[0])
        else:  # a disc of radius r normal to axis a spans r * sqrt(1 - a_k^2) along world axis k
            axis = np.abs(rot[:, 2])
            disc = np.sqrt(np.clip(1.0 - axis**2, 0.0, 1.0)) if self.kind == "cylinder" else 1.0
            half = s[1] * axis + s[0] * disc
        return np.array(self.pos) - half, np.array(self.pos) + half

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance (n,), metres, positive outside, of (n,3) object-frame points."""
        rot = _quat_to_mat(np.array(self.quat))
        local, s = (np.asarray(points, dtype=float) - np.array(self.pos)) @ rot, self.size
        if self.kind == "sphere":
            return np.linalg.norm(local, axis=1) - s[0]
        if self.kind == "capsule":
            local[:, 2] -= np.clip(local[:, 2], -s[1], s[1])
            return np.linalg.norm(local, axis=1) - s[0]
        if self.kind == "box":
            q = np.abs(local) - np.array(s)
        else:
            radial = np.linalg.norm(local[:, :2], axis=1) - s[0]
            q = np.stack([radial, np.abs(local[:, 2]) - s[1]], axis=1)
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)

    def trimesh(self) -> trimesh.Trimesh:
        """Closed triangle mesh of the primitive, object frame (vertices on the true surface)."""
        import trimesh

        s, tf, n = self.size, _pose_matrix((self.pos, self.quat)), _MESH_SECTIONS
        if self.kind == "box":
            return trimesh.creation.box(extents=2.0 * np.array(s), transform=tf)
        if self.kind == "cylinder":
            return trimesh.creation.cylinder(s[0], 2.0 * s[1], sections=n, transform=tf)
        if self.kind == "capsule":  # count = (latitude rings, around); (64, 32) is not a volume
            return trimesh.creation.capsule(2.0 * s[1], s[0], count=[n // 4, n], transform=tf)
        return trimesh.creation.icosphere(_SPHERE_SUBDIV, s[0]).apply_transform(tf)

    def fcl_geometry(self) -> fcl.CollisionGeometry:
        """The matching python-fcl shape (fcl takes full lengths)."""
        import fcl

        s = self.size
        if self.kind == "box":
            return fcl.Box(*(2.0 * np.array(s)))
        if self.kind == "sphere":
            return fcl.Sphere(s[0])
        return (fcl.Cylinder if self.kind == "cylinder" else fcl.Capsule)(s[0], 2.0 * s[1])


@dataclass(frozen=True)
class ObjectDef:
    """A rigid task object: primitives (object frame, metres) plus physical properties.

    mass_kg: total mass, split over the geoms by density x volume (so the centre of mass
    follows). friction: MuJoCo (sliding, torsional, rolling) of the surface material; MuJoCo
    combines two geoms by the per-component max, so a hand-object contact gets the larger value.
    rgba: default colour. hollow: has an open cavity, and then ``cavity_point`` is an object-frame
    point inside it (outside the solid). symmetry: "none", "axial_z" or "spherical", for rotation
    errors of symmetric objects.
    """

    name: str
    primitives: tuple[Primitive, ...]
    mass_kg: float
    friction: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    description: str
    hollow: bool = False
    cavity_point: tuple[float, float, float] | None = None
    symmetry: Literal["none", "axial_z", "spherical"] = "none"

    def __post_init__(self) -> None:
        if not self.primitives or self.mass_kg <= 0:
            raise ValueError(f"object {self.name!r} needs primitives and a positive mass")
        if self.hollow != (self.cavity_point is not None):
            raise ValueError(f"object {self.name!r}: hollow objects (only) need a cavity_point")

    def geom_masses(self) -> np.ndarray:
        """Mass of each primitive's geom (n_prim,), kg, summing to ``mass_kg``."""
        weights = np.array([p.density_kg_m3 * p.volume for p in self.primitives])
        return self.mass_kg * weights / weights.sum()

    def center_of_mass(self) -> np.ndarray:
        """Centre of mass (3,), metres, object frame (what MuJoCo computes from the geoms)."""
        return self.geom_masses() @ np.array([p.pos for p in self.primitives]) / self.mass_kg

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact axis-aligned bounds (lo (3,), hi (3,)), metres, object frame."""
        boxes = [p.aabb() for p in self.primitives]
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)

    def vessel_parts(self) -> tuple[int, ...]:
        """A hollow object's vessel: its bottom disc (primitive 0) and every primitive centred
        within 1.15 x the disc's radius plus 2 mm (the wall ring); the rest (a mug's handle at
        1.6 x) is not."""
        if not self.hollow:
            raise ValueError(f"object {self.name!r} is not hollow: it has no vessel")
        base = self.primitives[0]
        if base.kind != "cylinder":
            raise ValueError(f"object {self.name!r}: a vessel's primitive 0 is its bottom disc "
                             f"(a cylinder), got {base.kind!r}")
        reach = 1.15 * base.size[0] + 0.002  # a plate's rim leans out past its disc
        centre = np.asarray(base.pos[:2], float)
        return tuple(i for i, p in enumerate(self.primitives)
                     if np.linalg.norm(np.asarray(p.pos[:2], float) - centre) <= reach)

    def solid_hull(self, body: tuple[int, ...] | None = None) -> ObjectDef:
        """The object with its cavity filled: the vessel's (bottom disc + wall ring) outer
        cylinder. ``body``: the vessel's primitives (None: all); the others (a mug's handle) are
        kept as they are, after the cylinder (primitive 0). What a watertight reconstruction of
        a vessel from one view looks like, and what a grasp that wraps its outside sees."""
        from dataclasses import replace

        if body is None:
            lo, hi, rest = *self.bounding_box(), ()
        else:
            vessel = replace(self, primitives=tuple(self.primitives[i] for i in body))
            lo, hi = vessel.bounding_box()
            rest = tuple(p for i, p in enumerate(self.primitives) if i not in body)
        radius = float(min(hi[0] - lo[0], hi[1] - lo[1])) / 2.0
        centre = (float(lo[0] + hi[0]) / 2, float(lo[1] + hi[1]) / 2, float(lo[2] + hi[2]) / 2)
        solid = Primitive("cylinder", (radius, float(hi[2] - lo[2]) / 2.0), centre)
        return replace(self, name=f"{self.name}_hull", primitives=(solid, *rest), hollow=False,
                       cavity_point=None)

    @property
    def rest_height(self) -> float:
        """z (m) of the origin that puts the lowest point on the table (identity orientation)."""
        return float(0.0 - self.bounding_box()[0][2])  # 0.0 - 0.0 is +0.0, unlike -0.0

    @property
    def primitive_volume_sum(self) -> float:
        """Sum of the primitives' volumes, m^3 (overlaps counted twice)."""
        return sum(p.volume for p in self.primitives)

    def add_to_body(
        self, body: mujoco.MjsBody, prefix: str = "", rgba: tuple[float, ...] | None = None
    ) -> list[mujoco.MjsGeom]:
        """Add one geom per primitive to ``body`` (an ``MjSpec`` body whose frame is the object
        frame), named ``f"{prefix}{name}_{i}"``, with explicit masses, so the body's mass and
        centre of mass are right. ``rgba`` overrides the object colour (not per-primitive ones)."""
        import mujoco

        geoms = []
        for i, (prim, mass) in enumerate(zip(self.primitives, self.geom_masses(), strict=True)):
            geoms.append(body.add_geom(
                name=f"{prefix}{self.name}_{i}",
                type=getattr(mujoco.mjtGeom, f"mjGEOM_{prim.kind.upper()}"),
                size=[*prim.size, *[0.0] * (3 - len(prim.size))], pos=list(prim.pos),
                quat=list(prim.quat), mass=float(mass), rgba=list(prim.rgba or rgba or self.rgba),
                friction=list(prim.friction or self.friction)))  # fmt: skip
        return geoms

    def mesh(self) -> trimesh.Trimesh:
        """Watertight union of the primitives (manifold3d boolean), object frame, metres; built
        once per object and cached, returned as a copy the caller may modify."""
        return _union_mesh(self).copy()

    def sample_surface(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` area-uniform points on the mesh surface and their outward unit normals, (n,3)
        each, object frame, drawn with ``rng``."""
        mesh = _union_mesh(self)
        faces = rng.choice(len(mesh.faces), size=n, p=mesh.area_faces / mesh.area)
        u, v = rng.random((2, n))
        flip = u + v > 1.0
        u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
        a, b, c = np.moveaxis(mesh.triangles[faces], 1, 0)
        return a + u[:, None] * (b - a) + v[:, None] * (c - a), mesh.face_normals[faces].copy()

    def fcl_objects(
        self, pose: np.ndarray | tuple[np.ndarray, np.ndarray] | None = None
    ) -> list[fcl.CollisionObject]:
        """One python-fcl primitive per geom, placed at ``pose`` (object -> world: None, a 4x4
        matrix or (pos, quat wxyz)). Primitives rather than a mesh BVH: exact, one-to-one with
        MuJoCo's geoms, hollow where the object is hollow, and no mesh build needed."""
        import fcl

        world = _pose_matrix(pose)
        tfs = [world @ _pose_matrix((p.pos, p.quat)) for p in self.primitives]
        return [fcl.CollisionObject(p.fcl_geometry(), fcl.Transform(tf[:3, :3], tf[:3, 3]))
                for p, tf in zip(self.primitives, tfs, strict=True)]  # fmt: skip

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (n,), metres, of object-frame points (n,3): positive outside, negative
        inside. Analytic min over the primitives: exact outside; inside, the magnitude is the
        depth in the deepest-containing primitive (a lower bound of the depth in the union)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        best = None
        for kind, rot, pos, s in self._sdf_groups:  # the primitives of a kind at once
            # components as (P, n) arrays: numpy reductions over a last axis of 2-3 are slow
            x, y, z = np.moveaxis(np.matmul(pts[None] - pos[:, None], rot), -1, 0)
            if kind in ("sphere", "capsule"):
                if kind == "capsule":
                    z = z - np.clip(z, -s[:, 1:2], s[:, 1:2])
                d = np.sqrt(x * x + y * y + z * z) - s[:, :1]
            else:
                if kind == "box":
                    q = (np.abs(x) - s[:, :1], np.abs(y) - s[:, 1:2], np.abs(z) - s[:, 2:3])
                else:
                    q = (np.sqrt(x * x + y * y) - s[:, :1], np.abs(z) - s[:, 1:2])
                out = [np.maximum(c, 0.0) for c in q]
                top = q[0]
                for c in q[1:]:
                    top = np.maximum(top, c)
                d = np.sqrt(sum(c * c for c in out)) + np.minimum(top, 0.0)
            d = d.min(0)
            best = d if best is None else np.minimum(best, d)
        return best

    @functools.cached_property
    def _sdf_groups(self) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
        """(kind, rotations (P, 3, 3), centres (P, 3), sizes (P, k)) per primitive kind: the
        batched form of :meth:`Primitive.signed_distance` (measured: C2's contact normals
        spent 8 of 64 s rebuilding each primitive's rotation per query)."""
        out = []
        for kind in ("box", "cylinder", "capsule", "sphere"):
            ps = [p for p in self.primitives if p.kind == kind]
            if ps:
                out.append((kind, np.stack([_quat_to_mat(np.array(p.quat)) for p in ps]),
                            np.array([p.pos for p in ps], dtype=float),
                            np.array([p.size for p in ps], dtype=float)))
        return out

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance (n,), metres, from object-frame points (n,3) to the solid; 0 inside."""
        return np.maximum(self.signed_distance(points), 0.0)


@functools.cache
def _union_mesh(obj: ObjectDef) -> trimesh.Trimesh:
    import trimesh

    parts = [p.trimesh() for p in obj.primitives]
    mesh = parts[0] if len(parts) == 1 else trimesh.boolean.union(parts, engine="manifold")
    if not mesh.is_watertight:  # a bad definition must fail loudly, not give a leaky mesh
        raise RuntimeError(f"union mesh of object {obj.name!r} is not watertight")
    return mesh


# ---- builders used by the catalogue ----------------------------------------------------------
_Z_TO_X = (math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0)  # quat taking local z to object +x
_Z_TO_Y = (math.sqrt(0.5), -math.sqrt(0.5), 0.0, 0.0)  # quat taking local z to object +y


def _box(half: tuple[float, ...], pos: tuple[float, ...], rho: float, **kw: Any) -> Primitive:
    return Primitive("box", half, pos, density_kg_m3=rho, **kw)


def _cyl(r: float, half: float, pos: tuple[float, ...], rho: float, **kw: Any) -> Primitive:
    return Primitive("cylinder", (r, half), pos, density_kg_m3=rho, **kw)


def _ring(r_out: float, thick: float, z0: float, z1: float, n: int, rho: float) -> tuple:
    """Wall of ``n`` boxes from z0 to z1 whose outer faces form a regular n-gon of apothem
    ``r_out`` (m); 0.2 mm of extra width makes neighbours overlap so the union is one solid."""
    half_w, r = r_out * math.tan(math.pi / n) + 2e-4, r_out - thick / 2.0
    zc, hz = (z0 + z1) / 2.0, (z1 - z0) / 2.0
    return tuple(
        _box((thick / 2.0, half_w, hz), (r * math.cos(a), r * math.sin(a), zc), rho,
             quat=(math.cos(a / 2.0), 0.0, 0.0, math.sin(a / 2.0)))
        for a in (2.0 * math.pi * i / n for i in range(n))
    )  # fmt: skip


def _vessel(r_out: float, h: float, wall: float, bottom: float, n: int, rho: float) -> tuple:
    """Open vessel: a bottom disc (z in [0, bottom]) reaching half-way into an n-box wall ring
    that starts at z = bottom / 2, so only the disc touches the table (3 contacts, not ~100) and
    no faces are tangent for the boolean union; the 1-3 mm inset at the foot is like a real one."""
    return (_cyl(r_out - wall / 2.0, bottom / 2.0, (0, 0, bottom / 2.0), rho),
            *_ring(r_out, wall, bottom / 2.0, h, n, rho))  # fmt: skip


def _capsule(p0: tuple[float, ...], p1: tuple[float, ...], r: float, rho: float) -> Primitive:
    """Capsule of radius r (m) whose segment runs from p0 to p1 (object frame)."""
    a, b = np.array(p0, dtype=float), np.array(p1, dtype=float)
    d = (b - a) / np.linalg.norm(b - a)
    d = -d if d[2] < 0 else d  # a capsule is symmetric: keep the rotation from z below 90 deg
    axis = np.cross([0.0, 0.0, 1.0], d)
    half_angle = math.acos(float(np.clip(d[2], -1.0, 1.0))) / 2.0
    axis = axis / max(float(np.linalg.norm(axis)), 1e-12) * math.sin(half_angle)
    quat = (math.cos(half_angle), *map(float, axis))
    centre = tuple(float(x) for x in (a + b) / 2.0)
    return Primitive("capsule", (r, float(np.linalg.norm(b - a)) / 2.0), centre, quat, rho)


def _fr(sliding: float) -> tuple[float, float, float]:
    return (sliding, 0.005, 0.0001)  # MuJoCo's default torsional and rolling coefficients


_STEEL = {"rgba": (0.55, 0.57, 0.6, 1.0), "friction": _fr(0.4)}
_WHITE = {"rgba": (0.95, 0.95, 0.98, 1.0)}
_BRISTLE = {"rgba": (0.15, 0.12, 0.1, 1.0), "friction": _fr(0.6)}

# Sizes and masses (typical real objects): 5 cm beech toy block ~85 g; polypropylene tumbler
# 7.5 x 10 cm, 2 mm wall ~50 g (empty: water is not simulated); ceramic mug 8.2 x 9.5 cm, 6 mm
# wall ~350 g; orange 7.2 cm ~150 g; porcelain dinner plate 26 cm ~600 g; straight-walled ceramic
# bowl 15 x 6.5 cm; drinking glass 7 x 11 cm ~250 g; hand (dust) brush 27 cm ~150 g; 8 oz
# (tack / light claw) hammer 28 cm, 227-240 g steel head + hickory handle ~0.33 kg (a 16 oz
# framing hammer, 0.6 kg and 33 cm, rolled out of the hand in the strikes); its rest: a pine
# offcut 6 x 9 x 3.25 cm ~80 g under the butt; manual toothbrush 19 cm ~18 g; Shure
# SM58-like microphone 162 mm, 298 g (datasheet); pine board with a nail as the hammering target;
# a toothpaste carton 16 x 4.5 x 3.5 cm ~0.13 kg, the toothbrush's rest (its head on the carton).
# Bimanual tasks (v2p_envs.bimanual_tasks): a 0.5 l PET bottle 6.4 x 17 cm a quarter full ~0.15
# kg; a glass jar 8 x 12 cm ~0.3 kg and its lid 8.4 x 2.5 cm ~30 g (a free body resting on it);
# a packed cardboard box 26 x 12 x 10 cm ~0.35 kg; a wooden rod 3.5 x 26 cm ~0.1 kg.
# Sliding friction by material: wood/ceramic 0.5, glass/plastic/steel 0.4, peel 0.8, grips 0.6-0.7.
# fmt: off
_CATALOGUE: tuple[ObjectDef, ...] = (
    ObjectDef("block", (_box((0.025, 0.025, 0.025), (0, 0, 0.025), 700),), 0.085, _fr(0.5),
              (0.85, 0.25, 0.2, 1.0), "5 cm wooden toy block"),
    ObjectDef("cup", _vessel(0.0375, 0.10, 0.002, 0.003, 24, 900), 0.05, _fr(0.4),
              (0.35, 0.6, 0.9, 1.0), "plastic tumbler 7.5 x 10 cm, 2 mm wall", hollow=True,
              cavity_point=(0, 0, 0.05), symmetry="axial_z"),
    ObjectDef("mug", _vessel(0.041, 0.095, 0.006, 0.008, 24, 2300) + (
                  _capsule((0.042, 0, 0.078), (0.066, 0, 0.072), 0.0065, 2300),
                  _capsule((0.066, 0, 0.072), (0.066, 0, 0.030), 0.0065, 2300),
                  _capsule((0.066, 0, 0.030), (0.042, 0, 0.024), 0.0065, 2300)),
              0.35, _fr(0.5), (0.93, 0.92, 0.88, 1.0), "ceramic mug 8.2 x 9.5 cm, handle on +x",
              hollow=True, cavity_point=(0, 0, 0.05)),
    ObjectDef("orange", (Primitive("sphere", (0.036,), density_kg_m3=770),), 0.15, _fr(0.8),
              (1.0, 0.55, 0.05, 1.0), "orange, 7.2 cm diameter", symmetry="spherical"),
    ObjectDef("plate", (_cyl(0.12, 0.0025, (0, 0, 0.0025), 2300),           # base on the table
                        *_ring(0.13, 0.012, 0.0025, 0.018, 32, 2300)),         # rim
              0.6, _fr(0.5), (0.97, 0.97, 0.95, 1.0), "porcelain plate 26 cm, 1.8 cm rim",
              hollow=True, cavity_point=(0, 0, 0.012), symmetry="axial_z"),
    ObjectDef("bowl", _vessel(0.075, 0.065, 0.005, 0.006, 32, 2300), 0.45, _fr(0.5),
              (0.75, 0.85, 0.8, 1.0), "straight-walled ceramic bowl 15 x 6.5 cm", hollow=True,
              cavity_point=(0, 0, 0.035), symmetry="axial_z"),
    ObjectDef("glass", _vessel(0.035, 0.11, 0.003, 0.008, 24, 2500), 0.25, _fr(0.4),
              (0.8, 0.9, 0.95, 0.45), "drinking glass 7 x 11 cm", hollow=True,
              cavity_point=(0, 0, 0.06), symmetry="axial_z"),
    ObjectDef("brush", (_cyl(0.012, 0.06, (0.06, 0, 0), 650, quat=_Z_TO_X),        # handle
                        _box((0.08, 0.025, 0.009), (0.19, 0, 0), 650),               # wooden back
                        _box((0.075, 0.0225, 0.0175), (0.19, 0, -0.0245), 350, **_BRISTLE)),
              0.15, _fr(0.5), (0.72, 0.5, 0.3, 1.0), "hand brush 27 cm, resting on its bristles"),
    ObjectDef("hammer", (_box((0.14, 0.0145, 0.011), (0.14, 0, 0), 750),             # handle
                         _box((0.012, 0.027, 0.011), (0.27, 0, 0), 7850, **_STEEL),  # head
                         _cyl(0.011, 0.01, (0.27, -0.037, 0), 7850, quat=_Z_TO_Y, **_STEEL),
                         _box((0.008, 0.018, 0.007), (0.27, 0.045, 0), 7850, **_STEEL)),  # claw
              0.33, _fr(0.6), (0.8, 0.62, 0.4, 1.0),
              "8 oz claw hammer 0.28 m, striking face towards -y"),
    ObjectDef("toothbrush", (_box((0.0825, 0.0065, 0.0055), (0.0825, 0, 0), 1000),  # handle
                             _box((0.015, 0.0055, 0.0025), (0.175, 0, 0), 1000),     # head
                             _box((0.0125, 0.005, 0.0055), (0.176, 0, 0.0075), 400, **_WHITE)),
              0.018, _fr(0.7), (0.2, 0.45, 0.85, 1.0), "manual toothbrush 19 cm, bristles up"),
    ObjectDef("microphone", (_cyl(0.0125, 0.03, (0, 0, 0.03), 2500),
                             _cyl(0.0165, 0.025, (0, 0, 0.08), 2500),
                             _cyl(0.021, 0.0125, (0, 0, 0.1125), 2500),
                             Primitive("sphere", (0.0255,), (0, 0, 0.137), density_kg_m3=1500,
                                       rgba=_STEEL["rgba"])),                         # grille
              0.298, _fr(0.6), (0.12, 0.12, 0.13, 1.0), "SM58-like microphone standing upright",
              symmetry="axial_z"),
    ObjectDef("board", (_box((0.08, 0.05, 0.0125), (0, 0, 0.0125), 450),
                        _cyl(0.0015, 0.015, (0, 0, 0.03), 7850, **_STEEL),            # nail shank
                        _cyl(0.0045, 0.00075, (0, 0, 0.045), 7850, **_STEEL)),        # nail head
              0.2, _fr(0.5), (0.85, 0.7, 0.5, 1.0), "pine board 16 x 10 x 2.5 cm with a nail"),
    ObjectDef("hammer_rest", (_box((0.03, 0.045, 0.01625), (0, 0, 0.01625), 450),), 0.08,
              _fr(0.5), (0.55, 0.42, 0.3, 1.0), "pine offcut 6 x 9 x 3.25 cm, the hammer's rest"),
    ObjectDef("toothpaste", (_box((0.08, 0.0225, 0.0175), (0, 0, 0.0175), 300),), 0.13,
              _fr(0.4), (0.9, 0.92, 0.95, 1.0), "toothpaste carton 16 x 4.5 x 3.5 cm"),
    ObjectDef("bottle", (_cyl(0.032, 0.065, (0, 0, 0.065), 1000),
                         _cyl(0.013, 0.022, (0, 0, 0.148), 1000)),
              0.15, _fr(0.4), (0.3, 0.75, 0.55, 1.0), "0.5 l PET bottle 6.4 x 17 cm, 1/4 full",
              symmetry="axial_z"),
    ObjectDef("jar", (_cyl(0.04, 0.06, (0, 0, 0.06), 2500),), 0.3, _fr(0.4),
              (0.85, 0.9, 0.88, 1.0), "glass jar 8 x 12 cm (filled: a solid)", symmetry="axial_z"),
    ObjectDef("jar_lid", (_cyl(0.042, 0.0125, (0, 0, 0.0125), 1000),), 0.03, _fr(0.6),
              (0.8, 0.2, 0.15, 1.0), "jar lid 8.4 x 2.5 cm", symmetry="axial_z"),
    ObjectDef("box", (_box((0.13, 0.06, 0.05), (0, 0, 0.05), 100),), 0.35, _fr(0.5),
              (0.78, 0.62, 0.42, 1.0), "packed cardboard box 26 x 12 x 10 cm"),
    ObjectDef("bar", (_cyl(0.0175, 0.13, (0, 0, 0.13), 600),), 0.1, _fr(0.5),
              (0.9, 0.55, 0.2, 1.0), "wooden rod 3.5 x 26 cm standing on end",
              symmetry="axial_z"),
)
# fmt: on

_BY_NAME = {o.name: o for o in _CATALOGUE}
OBJECT_NAMES: tuple[str, ...] = tuple(_BY_NAME)


def get_object(name: str) -> ObjectDef:
    """The object called ``name`` (in :data:`OBJECT_NAMES`), else :class:`UnknownObjectError`."""
    try:
        return _BY_NAME[name]
    except KeyError:
        known = ", ".join(OBJECT_NAMES)
        raise UnknownObjectError(f"unknown object {name!r}; known objects: {known}") from None
