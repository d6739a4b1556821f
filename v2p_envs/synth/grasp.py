"""Grasp synthesis: a MANO-convention hand pose that holds a task object, in the object frame.

:func:`synthesize_grasp` optimises the 22 Arti-MANO hinge angles
(:mod:`~v2p_envs.hand_geometry`, inside their limits by projection), the wrist rotation and
the wrist position with Adam on a smooth penalty objective (all distance terms in
millimetres, squared):

* *contact*: each contact finger's pad (:mod:`~v2p_envs.hand_geometry`) at signed distance
  ``-squeeze_m``; for power and handle grasps a weak one-sided pull of the palm points onto
  the surface;
* *envelop* (power grasps of the tasks in ``_TASK_ENVELOP``): a strong palm pull and the thumb
  opposing the fingers (its pad's surface normal against their mean normal), a hollow object
  wrapped on its outside (:func:`solid_hull`, a mug's handle kept as an obstacle); with *thumb on
  the rim* (``_TASK_THUMB_RIM``) the thumb's pad targets the vessel itself (its rim) instead of
  the filled outside, without the opposition term;
* *wrap* (``_TASK_WRAP``): every finger phalanx pulled onto the surface, one-sided;
* *penetration*: every capsule axis sample's ``sdf - radius`` below 0 (torch analytic SDF of the
  object's primitives, :class:`~v2p_envs.hand_geometry.ObjectSDF`), heavily weighted; likewise
  the table plane (z = 0 of the world with the object at rest) when a table pose is given;
* *approach*: the wrist on the approach side of the grasp site, and the palm facing the object
  against the approach direction (handle grasps: the fingers pointing against it), free within
  :data:`APPROACH_TOLERANCE_RAD`;
* *site*: power, handle and tripod grasps centred on the object's grasp site along its handle axis
  (:data:`GRASP_SITES`, e.g. the hammer near its butt);
* *prior*: hinge angles near the grasp type's synergy (:data:`SYNERGIES`).

Restarts (batched) start from a hand frame built from the approach, the site and the handle axis,
rotated and offset at random with the caller's ``np.random.Generator``; the best is kept and
checked with the object's own numpy ``signed_distance`` on densely sampled capsules. When the
approach is near horizontal and the object lies low, the approach is tilted up just enough for
the initial hand to clear the table; the tilted direction is the one stored in the grasp.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from v2p_envs import rotations
from v2p_envs.hand_geometry import (
    HINGE_LIMITS,
    HandGeometry,
    ObjectSDF,
    Obstacle,
    ObstacleSDF,
    evaluate_pose,
    hinges_to_pose,
)
from v2p_envs.human import FINGERS
from v2p_envs.objects import get_object
from v2p_envs.tasks import get_task

GRASP_FINGERS: dict[str, tuple[str, ...]] = {
    "power": FINGERS, "top": FINGERS, "pinch": ("thumb", "index"),
    "tripod": ("thumb", "index", "middle"), "side": ("thumb", "index"),
    "handle": ("thumb", "index", "middle"),
}  # fmt: skip
_TASK_FINGERS = {"stack_blocks": ("thumb", "index", "middle", "ring")}  # 5 cm block: 4 fit


def _syn(mcp: float, pip: float, dip: float, thumb: tuple[float, ...], abd: float = 0.0,
         outer: tuple[float, float, float] | None = None) -> np.ndarray:
    """Hinge vector (22,): index/middle at (mcp, pip, dip), ring/little at ``outer`` (or the
    same), abduction spread ``abd`` (rad, index +, little -), and the thumb's six hinges."""
    o = outer or (mcp, pip, dip)
    f = [abd, mcp, pip, dip, 0.0, mcp, pip, dip, -abd, *o, -2 * abd, *o]
    return np.array(f + list(thumb))


# Natural per-type priors (rad, HINGE_NAMES order); the optimisation moves away as contacts need.
SYNERGIES: dict[str, np.ndarray] = {
    "open": _syn(0.1, 0.1, 0.05, (0.1, 0.0, 0.0, 0.0, 0.05, 0.05)),
    "power": _syn(0.9, 1.1, 0.7, (0.3, 0.2, 0.6, 0.0, 0.5, 0.4)),
    "top": _syn(0.5, 0.5, 0.3, (0.3, 0.2, 0.6, 0.0, 0.3, 0.2), abd=0.1),
    "pinch": _syn(0.6, 0.7, 0.4, (0.3, 0.2, 0.7, 0.0, 0.4, 0.3), outer=(0.8, 1.0, 0.6)),
    "tripod": _syn(0.6, 0.7, 0.4, (0.3, 0.2, 0.7, 0.0, 0.4, 0.3), outer=(0.9, 1.1, 0.7)),
    "side": _syn(0.9, 1.0, 0.6, (0.2, 0.0, 0.3, 0.0, 0.3, 0.2)),
    "handle": _syn(1.0, 1.3, 0.8, (0.2, 0.1, 0.4, 0.0, 0.3, 0.3)),
}
_Site = tuple[tuple[float, float, float], tuple[float, float, float] | None, tuple[int, ...] | None]
# Per object: grasp site (object frame, m), handle axis (None: compact object) and the primitives
# the pads must touch (None: any), e.g. the mug's three handle capsules, the hammer's handle.
GRASP_SITES: dict[str, _Site] = {
    "block": ((0.0, 0.0, 0.025), None, None), "orange": ((0.0, 0.0, 0.0), None, None),
    "cup": ((0.0, 0.0, 0.06), (0.0, 0.0, 1.0), None),
    "mug": ((0.066, 0.0, 0.051), (0.0, 0.0, 1.0), (25, 26, 27)),
    "brush": ((0.06, 0.0, 0.0), (1.0, 0.0, 0.0), (0,)),
    "hammer": ((0.16, 0.0, 0.0), (1.0, 0.0, 0.0), (0,)),  # task_motion.HAMMER_GRIP_X
    "toothbrush": ((0.04, 0.0, 0.0), (1.0, 0.0, 0.0), (0,)),
    "microphone": ((0.0, 0.0, 0.065), (0.0, 0.0, 1.0), (0, 1)),
}  # fmt: skip
APPROACH_TOLERANCE_RAD = np.radians(35.0)
_Q_NOISE = np.r_[np.full(16, 0.08), np.full(6, 0.25)]  # restart hinge noise (rad)
_YAW_SPAN = 25.0
_LR = (0.06, 0.04, 0.004)  # Adam step sizes: hinges (rad), wrist rotvec (rad), wrist position (m)
_PALM_CENTRE = (-0.06, -0.017, -0.012)  # canonical palm surface centre, relative to the wrist
_W = {"contact": 1.0, "pull": 0.01, "pen": 30.0, "table": 30.0, "approach": 400.0,
      "side": 1.0, "site": 0.05, "prior": 2.0, "oppose": 100.0, "wrap": 1.0}  # fmt: skip
# Enveloping power grasps (``envelop=True``): the palm pulled onto the surface with this weight
# (instead of ``_W["pull"]``), and the thumb pad's surface normal within acos(0.5) = 60 degrees of
# the opposite of the fingers' mean normal, so the thumb pushes against the fingers and the palm
# closes the grip (force closure) instead of all pads pressing from one side.
ENVELOP_PULL = 1.0
OPPOSITION_COS = 0.5
# Tasks whose power grasp envelops: the brush's fingertip-only grip let the handle roll out of
# the hand during the strokes (lost at frame 88); with palm contact and an opposing thumb it holds.
# The cup's plain grasp (fingertips only) let it slide out of the hand in the pour's tilt (lost at
# frame 119); wrapped with the palm on its side it holds (its thumb: ``_TASK_THUMB_RIM``). The
# other power grasps keep the plain objective: on the microphone it moved the thumb pad 2-4 mm off
# the surface and its replay became fragile. The mug is held by its body like the cup (its
# handle turned away from the hand; pinched from outside, the handle's bar slipped out of the
# fingertips at the lift), its 350 g with the thumb opposing on the other side (below).
_TASK_ENVELOP = frozenset({"use_brush", "pour_cup", "pour_mug", "hammer"})
# Enveloping grasps of a vessel whose thumb rests on the rim (``thumb_on_rim``): on the 7.5 cm
# tumbler the thumb cannot reach round the near side from a hand that wraps it below the rim (the
# thumb's workspace from there only covers the top), and with the opposition term it hovered 21
# mm above the rim; on the rim it presses the cup down into the fingers' wrap, which keeps it
# from sliding out along its axis while it is tilted.
_TASK_THUMB_RIM = frozenset({"pour_cup"})
# Per-task grasp sites replacing the object's (:data:`GRASP_SITES`): the mug held by its body,
# the pads on its vessel (bottom disc and wall ring, primitives 0-24; the hull keeps the handle as
# an obstacle), centred 4.5 cm up its axis, low enough for the thumb to reach the side below the
# rim.
_TASK_SITES: dict[str, _Site] = {
    "pour_mug": ((0.0, 0.0, 0.045), (0.0, 0.0, 1.0), tuple(range(25))),
}
# Power grasps whose finger phalanges are all pulled onto the surface (``wrap=True``: each
# index-little capsule's distance one-sidedly, weight ``_W["wrap"]``), so the fingers wrap
# instead of touching with the pads only (on the 8.2 cm mug the pads alone landed 90 degrees
# round from the palm, the fingers' C open wide enough for the mug to slide out in the carry).
_TASK_WRAP = frozenset({"pour_mug"})
# Thumb hinges (thumb1x, 1y, 1z, 2y, 2z, 3) of the restarts' start pose, instead of the synergy's:
# the mug's opposing thumb. From the synergy the thumb starts above the mouth and the hull keeps
# it there (it hovered 17 mm above the rim); started wrapped round the side opposite the fingers
# (a pose found by a scan of the thumb's hinges with the wrapped fingers fixed) it settles on the
# wall 90 degrees round from the palm, opposing the fingertips.
_TASK_THUMB_START: dict[str, tuple[float, ...]] = {"pour_mug": (0.7, 1.0, -0.7, 0.0, 0.8, 0.2)}
# Opposed precision grasps (``oppose=True``, tripod/pinch): the thumb pad's surface normal within
# acos(TRIPOD_OPPOSITION_COS) of the opposite of the fingers' mean normal, weighted
# ``TRIPOD_OPPOSITION_W`` (instead of ``_W["oppose"]``), so that the squeeze forces of thumb and
# fingers cancel. The toothbrush's unconstrained tripod put the thumb on the butt's corner and
# index and middle on one side: the squeeze pushed the 18 g handle out of the grasp at the lift.
TRIPOD_OPPOSITION_COS = 0.97
TRIPOD_OPPOSITION_W = 3000.0
TRIPOD_LEVER_W = 1.0  # weight of the pinch line's offsets from the handle's axis (mm^-2)
_TASK_OPPOSE = frozenset({"use_toothbrush"})
# Roll-free grasps of a tool's handle (``roll_free=True``): each contact pad's normal (squeeze)
# force has no moment about the handle axis, its moment arm (mm) weighted ``ROLL_FREE_W``. The
# hammer's plain enveloping grasp hooked the four fingertips under one bottom edge of the handle
# and the thumb under the other: the fingers' squeeze outweighed the thumb's and rolled the
# hammer about its handle by 20-35 degrees in the replay. With the pads pressing through the axis
# the imbalance only pushes the handle sideways, against the palm.
ROLL_FREE_W = 1.0
ROLL_FREE_PULL = 5.0  # their palm pull (instead of ENVELOP_PULL): the palm takes the net squeeze
# Optionally the fingers' mean surface normal within acos(ROLL_FREE_WRAP_COS) of the palm's
# facing direction (weighted TRIPOD_OPPOSITION_W): the fingers press the handle into the palm.
# Off (None): at 0.8 two fingers went under the handle, the thumb could not reach (11 mm off)
# and the hammer rolled 70 degrees at the lift.
ROLL_FREE_WRAP_COS: float | None = None
_TASK_ROLL_FREE = frozenset({"hammer"})


@dataclass(frozen=True, eq=False)
class Grasp:
    """A synthesized grasp, object frame (metres, radians).

    hand_pose (15, 3): MANO θ, MANO joint order; hinges (22,): the Arti-MANO hinge angles it
    came from (:mod:`~v2p_envs.hand_geometry`); wrist_rot (3, 3) / wrist_pos (3,): the wrist joint's
    frame as in ``HumanHand``; hand_shape (10,): β; keypoints (21, 3); approach_dir (3,): unit,
    from the object towards where the hand came from; world_from_object (4, 4) or None: the
    object pose whose table (world z = 0) was an obstacle; obstacles: fixed supports the object
    rests on, (object name, 4x4 pose in the object frame), kept clear like the table.
    Metrics: max_penetration_mm over all hand capsules (object, and table if given),
    tip_distance_mm: signed distance of each contact finger's pad (negative = squeezed), time_s.
    """

    object_name: str
    grasp_type: str
    hand_pose: np.ndarray
    hinges: np.ndarray
    wrist_rot: np.ndarray
    wrist_pos: np.ndarray
    keypoints: np.ndarray
    contact_fingers: tuple[str, ...]
    approach_dir: np.ndarray
    max_penetration_mm: float
    table_penetration_mm: float
    tip_distance_mm: dict[str, float]
    time_s: float
    world_from_object: np.ndarray | None = None
    hand_shape: np.ndarray = field(default_factory=lambda: np.zeros(10))
    obstacles: tuple[Obstacle, ...] = ()


def _unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, float) / np.linalg.norm(v)


def _frame(f: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Wrist rotation whose fingers (canonical -x) point along f and palm (-y) faces p."""
    p = _unit(p)
    f = _unit(f - (f @ p) * p)
    return np.stack([-f, -p, np.cross(f, p)], axis=1)


def _rot_about(axis: np.ndarray, angle: float) -> np.ndarray:
    return rotations.axis_angle_to_matrix(_unit(axis) * angle)


def _initial_frame(grasp_type: str, a: np.ndarray, axis: np.ndarray | None,
                   across: bool = False) -> np.ndarray:
    """Nominal wrist rotation for approach a (object frame) and the handle axis; ``across``:
    pinch/tripod fingers across the handle (thumb and fingers on opposite sides of it)."""
    if across and grasp_type in ("pinch", "tripod") and axis is not None:
        return _frame(np.cross(axis, a), -a)
    if grasp_type == "handle" and axis is not None:
        f = -(a - (a @ axis) * axis)
        return _frame(f, np.cross(axis, f))  # thumb side (canonical +z) along +axis
    if grasp_type in ("power", "side") and axis is not None:
        p = -(a - (a @ axis) * axis)
        return _frame(np.cross(p, axis), p)
    forward = -a * np.array([1.0, 1.0, 0.0])  # horizontal, away from where the hand comes
    ref = axis if axis is not None and abs(axis @ a) < 0.9 else np.array([1.0, 0.0, 0.0])
    f = ref if grasp_type in ("pinch", "tripod") else forward
    if np.linalg.norm(f) < 1e-6 or abs(_unit(f) @ a) > 0.95:
        f = np.cross(a, [0.0, 1.0, 0.0]) if abs(a[1]) < 0.9 else np.cross(a, [1.0, 0.0, 0.0])
    return _frame(f, -a)


class _Problem:
    """Torch objective over a batch of (hinges, wrist rotvec, wrist position)."""

    def __init__(self, geo: HandGeometry, sdf: ObjectSDF, target: ObjectSDF, grasp_type: str,
                 fingers: tuple[str, ...], a: np.ndarray, site: np.ndarray,
                 axis: np.ndarray | None, table: np.ndarray | None, squeeze_m: float,
                 envelop: bool = False, thumb_target: ObjectSDF | None = None,
                 oppose: bool = False, obstacles: tuple[Obstacle, ...] = (),
                 roll_free: bool = False, wrap: bool = False) -> None:
        import torch

        def tensor(x: Any) -> Any:
            return None if x is None else torch.as_tensor(x)

        self.geo, self.sdf, self.target, self.type = geo, sdf, target, grasp_type
        self.fingers = [FINGERS.index(f) for f in fingers]
        self.a, self.site, self.axis, self.table = map(tensor, (a, site, axis, table))
        self.squeeze_mm = 1000.0 * squeeze_m
        self.prior = torch.as_tensor(SYNERGIES[grasp_type])
        self.cos_tol = float(np.cos(APPROACH_TOLERANCE_RAD))
        self.envelop = envelop and grasp_type == "power"
        self.pull_w = ENVELOP_PULL if self.envelop else _W["pull"]
        # the thumb's own contact target (a vessel's rim), replacing ``target`` and opposition
        self.thumb_target = thumb_target if self.fingers[:1] == [0] else None
        self.obstacles = ObstacleSDF(obstacles) if obstacles else None
        self.roll_free = roll_free and axis is not None
        self.oppose_cos = (None if self.thumb_target is not None else OPPOSITION_COS
                           if self.envelop else TRIPOD_OPPOSITION_COS if oppose else None)
        if self.roll_free and self.envelop:  # the palm takes the fingers' squeeze
            self.pull_w = ROLL_FREE_PULL
        self.wrap = None  # per finger phalanx (index..little): its capsule's axis samples
        if wrap:
            caps = [i for i, n in enumerate(geo.capsule_names) if n[:-1] in FINGERS[1:]]
            rows = [np.flatnonzero(geo.sample_capsule == c) for c in caps]
            width = max(len(r) for r in rows)
            self.wrap = torch.as_tensor(np.array([np.resize(r, width) for r in rows]))

    def _normals(self, pts: Any) -> Any:
        """Outward unit normals (..., 3) of the object's surface near points (..., 3): central
        differences of the signed distance (differentiable in the points)."""
        import torch

        eps = 1e-4
        grad = torch.stack([(self.sdf(pts + eps * e) - self.sdf(pts - eps * e)) / (2 * eps)
                            for e in torch.eye(3, dtype=pts.dtype)], dim=-1)
        return grad / (grad.norm(dim=-1, keepdim=True) + 1e-9)

    def wrist(self, rotvec: Any, rot0: Any) -> Any:
        return rotations.axis_angle_to_matrix(rotvec) @ rot0

    def energy(self, q: Any, rotvec: Any, pos: Any, rot0: Any) -> Any:
        """Per-restart energy (R,) in mm² and its terms."""
        rot = self.wrist(rotvec, rot0)
        posed = self.geo.pose(hinges_to_pose(q), rot, pos)
        pts, radii = self.geo.sample_points(posed)
        clear = 1000.0 * (self.sdf(pts) - radii)  # (R, S) mm
        terms = {"pen": ((clear + self.squeeze_mm).clamp(max=0.0) ** 2).sum(-1)}  # squeeze free
        pads = 1000.0 * self.target(posed.pads[:, self.fingers])
        if self.thumb_target is not None:
            import torch

            thumb = 1000.0 * self.thumb_target(posed.pads[:, :1])
            pads = torch.cat([thumb, pads[..., 1:]], -1)
        terms["contact"] = ((pads + self.squeeze_mm) ** 2).sum(-1)
        if self.type in ("power", "handle"):
            palm = 1000.0 * self.sdf(posed.palm_points)
            terms["pull"] = (palm.clamp(min=0.0) ** 2).sum(-1)
        if self.wrap is not None:  # every finger phalanx onto the surface: the fingers wrap
            gap = 1000.0 * (self.target(pts) - radii)[..., self.wrap].min(-1).values
            terms["wrap"] = (gap.clamp(min=0.0) ** 2).sum(-1)
        if self.oppose_cos is not None and 0 in self.fingers and len(self.fingers) > 1:
            normals = self._normals(posed.pads[:, self.fingers])  # outward, object surface
            others = normals[..., 1:, :].mean(-2)
            others = others / (others.norm(dim=-1, keepdim=True) + 1e-9)
            cos = (normals[..., 0, :] * others).sum(-1)
            terms["oppose"] = (cos + self.oppose_cos).clamp(min=0.0) ** 2
            if not self.envelop:
                terms["oppose"] = terms["oppose"] * (TRIPOD_OPPOSITION_W / _W["oppose"])
        if self.roll_free:  # moment arm of each pad's normal force about the handle axis
            pads_xyz = posed.pads[:, self.fingers]
            arm = 1000.0 * (torch_cross(pads_xyz - self.site, self._normals(pads_xyz)) @ self.axis)
            terms["roll"] = (arm**2).sum(-1)
            if self.envelop and ROLL_FREE_WRAP_COS is not None:  # fingers press into the palm
                others = self._normals(posed.pads[:, [f for f in self.fingers if f != 0]]).mean(-2)
                others = others / (others.norm(dim=-1, keepdim=True) + 1e-9)
                cos = (others * posed.palm_normal).sum(-1)
                terms["palm_wrap"] = (ROLL_FREE_WRAP_COS - cos).clamp(min=0.0) ** 2
        if self.table is not None:
            z = 1000.0 * (pts @ self.table[:3] + self.table[3] - radii) - 1.0  # 1 mm clearance
            terms["table"] = (z.clamp(max=0.0) ** 2).sum(-1)
        if self.obstacles is not None:  # supports: kept clear like the table, 1 mm
            z = 1000.0 * (self.obstacles(pts) - radii) - 1.0
            terms["table"] = terms.get("table", 0.0) + (z.clamp(max=0.0) ** 2).sum(-1)
        side = 1000.0 * ((pos - self.site) * self.a).sum(-1)
        terms["side"] = ((20.0 - side).clamp(min=0.0) ** 2)
        facing = -rot[..., :, 0] if self.type == "handle" else posed.palm_normal
        cos = -(facing * self.a).sum(-1)
        terms["approach"] = (self.cos_tol - cos).clamp(min=0.0) ** 2
        if self.axis is not None and self.type in ("power", "handle", "tripod"):
            centre = posed.pads[:, self.fingers].mean(-2)
            terms["site"] = (1000.0 * ((centre - self.site) @ self.axis)) ** 2
            if self.oppose_cos is not None and not self.envelop and 0 in self.fingers:
                # the thumb pushes between the fingers (no twist about the pinch line) and the
                # pinch line passes through the handle's axis (no roll about the handle)
                others = posed.pads[:, [f for f in self.fingers if f != 0]].mean(-2)
                lever = 1000.0 * ((posed.pads[:, 0] - others) @ self.axis)
                radial = 1000.0 * (posed.pads[:, 0] + others - 2.0 * self.site)
                radial = radial - (radial @ self.axis)[..., None] * self.axis
                offset = lever**2 + (radial**2).sum(-1)
                terms["site"] = terms["site"] + TRIPOD_LEVER_W / _W["site"] * offset
        terms["prior"] = ((q - self.prior) ** 2).sum(-1)
        weights = {**_W, "pull": self.pull_w, "roll": ROLL_FREE_W,
                   "palm_wrap": TRIPOD_OPPOSITION_W}  # not the mug's finger "wrap" (_W)
        total = sum(weights[k] * v for k, v in terms.items())
        return total, terms


def torch_cross(a: Any, b: Any) -> Any:
    """Cross product of torch tensors (..., 3) along the last axis."""
    import torch

    return torch.linalg.cross(a, b, dim=-1)


def solid_hull(obj: Any, body: tuple[int, ...] | None = None) -> Any:
    """The object with its cavity filled (:meth:`~v2p_envs.objects.ObjectDef.solid_hull`), for
    grasps that wrap its outside (a thumb must not hook over the rim into it)."""
    return obj.solid_hull(body)


def synthesize_grasp(
    object_name: str,
    grasp_type: str,
    rng: np.random.Generator,
    approach_dir: np.ndarray | None = None,
    n_restarts: int = 16,
    n_iters: int = 400,
    *,
    contact_fingers: tuple[str, ...] | None = None,
    world_from_object: np.ndarray | None = None,
    squeeze_m: float = 0.001,
    hand_shape: np.ndarray | None = None,
    envelop: bool = False,
    thumb_on_rim: bool = False,
    oppose: bool = False,
    obstacles: tuple[Obstacle, ...] = (),
    roll_free: bool = False,
    site: _Site | None = None,
    wrap: bool = False,
    thumb_start: tuple[float, ...] | None = None,
) -> Grasp:
    """Best of ``n_restarts`` optimised grasps of ``object_name`` with ``grasp_type``.

    :param rng: the only source of randomness (restart initialisations).
    :param approach_dir: object-frame unit vector from the object to where the hand comes from
        (default: above for top/pinch/tripod, else +x).
    :param contact_fingers: fingers whose pads must touch (default :data:`GRASP_FINGERS`).
    :param world_from_object: 4x4 object pose; its world z = 0 plane becomes an obstacle.
    :param squeeze_m: target pad signed distance below the surface (m).
    :param envelop: power grasps only: palm on the surface and the thumb opposing the fingers
        (:data:`ENVELOP_PULL`, :data:`OPPOSITION_COS`); a hollow object is wrapped on the outside
        (:func:`solid_hull`).
    :param thumb_on_rim: with ``envelop`` on a hollow object: the thumb's pad touches the vessel
        itself (its rim; the hull still keeps every capsule out of the cavity) and the thumb is
        not asked to oppose the fingers.
    :param oppose: precision grasps: the thumb opposing the fingers (:data:`TRIPOD_OPPOSITION_COS`),
        the restarts starting with the fingers across the handle axis.
    :param obstacles: fixed supports (object name, 4x4 pose in the object frame) the hand keeps
        clear of, like the table.
    :param roll_free: objects with a handle axis: each contact pad's normal force passes through
        the axis (no rolling moment about the handle, :data:`ROLL_FREE_W`).
    :param site: (site, handle axis, contact parts) replacing the object's :data:`GRASP_SITES`
        entry (e.g. a mug held by its body, :data:`_TASK_SITES`); with ``envelop`` on a hollow
        object the parts are the vessel's own primitives, the others stay obstacles.
    :param wrap: every index-little phalanx capsule pulled onto the (target) surface, one-sided.
    :param thumb_start: the thumb's six hinges in the restarts' start pose (default: half-way
        between the grasp type's synergy and the open hand, as the other hinges).
    """
    import torch

    start = time.perf_counter()
    if grasp_type not in SYNERGIES or grasp_type == "open":
        raise ValueError(f"unknown grasp type {grasp_type!r}; known: {tuple(GRASP_FINGERS)}")
    obj = get_object(object_name)
    lo, hi = obj.bounding_box()
    default_site = GRASP_SITES.get(object_name, (tuple((lo + hi) / 2), None, None))
    site_t, axis_t, parts = site or default_site
    site = np.array(site_t, float)
    axis = None if axis_t is None else _unit(np.array(axis_t))
    default_a = [0.0, 0.0, 1.0] if grasp_type in ("top", "pinch", "tripod") else [1.0, 0.0, 0.0]
    a = _unit(np.array(default_a if approach_dir is None else approach_dir, float))
    fingers = contact_fingers or GRASP_FINGERS[grasp_type]
    table = None
    if world_from_object is not None:
        tf = np.asarray(world_from_object, float)
        table = np.r_[tf[2, :3], tf[2, 3]]  # world z of object-frame p: table[:3] @ p + table[3]
    geo, sdf, target = HandGeometry(hand_shape=hand_shape), ObjectSDF(obj), ObjectSDF(obj, parts)
    thumb_target = None
    if envelop and grasp_type == "power" and obj.hollow:  # wrap the outside, not the cavity
        hull = solid_hull(obj, parts)  # parts: the vessel's own primitives (None: all)
        sdf = ObjectSDF(hull)
        target = sdf if parts is None else ObjectSDF(hull, (0,))  # the pads: not the handle
        thumb_target = ObjectSDF(obj, parts) if thumb_on_rim else None
    q0 = np.clip(0.5 * (SYNERGIES[grasp_type] + SYNERGIES["open"]), *HINGE_LIMITS.T)
    if thumb_start is not None:
        q0[16:] = np.clip(thumb_start, *HINGE_LIMITS[16:].T)
    extent = 0.5 * np.abs(hi - lo) @ np.abs(a) + 0.01
    noms = _tilted_starts(geo, grasp_type, a, axis, site, extent, q0, table, oppose)

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny ops: threading only adds overhead
    try:
        q, rotvec, pos, rot0, app = _starts(rng, n_restarts, q0, noms, grasp_type, axis)
        prob = _Problem(geo, sdf, target, grasp_type, fingers, app, site, axis, table, squeeze_m,
                        envelop, thumb_target, oppose, tuple(obstacles), roll_free, wrap)
        q, rotvec, pos, total = _optimise(prob, q, rotvec, pos, rot0, n_iters)
        best = int(np.argmin(total))
        with torch.no_grad():
            rot = prob.wrist(rotvec[best], rot0[best]).numpy()
    finally:
        torch.set_num_threads(threads)
    return _graded(obj.name, grasp_type, geo, q[best].numpy(), rot, pos[best].numpy(), fingers,
                   app[best].numpy(), world_from_object, start, tuple(obstacles))  # fmt: skip


def _tilted_starts(geo: HandGeometry, grasp_type: str, a: np.ndarray, axis: np.ndarray | None,
                   site: np.ndarray, extent: float, q0: np.ndarray, table: np.ndarray | None,
                   across: bool = False) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Nominal starts (approach, wrist rotation, wrist position): the approach tilted towards
    the table normal in 15 degree steps until the start hand clears the table by 1 cm; when a
    tilt was needed, the next steeper one too (the optimisation picks)."""
    up = np.array([0.0, 0.0, 1.0]) if table is None else _unit(table[:3])
    pose, found = hinges_to_pose(q0), []
    for tilt in np.radians(np.arange(0.0, 76.0, 15.0)):
        side = np.cross(a, up)  # rotating about it by +tilt turns a towards up
        at = a if np.linalg.norm(side) < 1e-6 or tilt == 0 else _unit(_rot_about(side, tilt) @ a)
        rot = _initial_frame(grasp_type, at, axis, across)
        pos = site + at * (extent + 0.02) - rot @ np.array(_PALM_CENTRE)
        if table is not None and not found:
            posed = geo.pose(pose, rot, pos)
            pts = np.concatenate([posed.cap_a.numpy(), posed.cap_b.numpy()])
            if (pts @ table[:3] + table[3]).min() - 0.015 < 0.01:
                continue
        found.append((at, rot, pos))
        if tilt == 0 or len(found) == 3:
            break
    return found or [(at, rot, pos)]


def _starts(rng: np.random.Generator, n: int, q0: np.ndarray,
            noms: list[tuple[np.ndarray, np.ndarray, np.ndarray]], grasp_type: str,
            axis: np.ndarray | None) -> tuple[Any, ...]:
    """Batched restart variables: hinges, zero rotvecs, positions, base rotations, approaches;
    restart i perturbs nominal start ``i % len(noms)`` (restart 0 is the nominal one)."""
    import torch

    yaw_span = np.radians(60.0 if axis is None or grasp_type in ("pinch", "tripod") else _YAW_SPAN)
    q, rots, pos, app = [], [], [], []
    for i in range(n):
        a, rot_nom, pos_nom = noms[i % len(noms)]
        yaw = (2.0 * i / max(n - 1, 1) - 1.0) * yaw_span if n > 1 else 0.0
        yaw += rng.normal(0.0, np.radians(5.0))
        tilt = rng.normal(0.0, np.radians(8.0), 2)
        rot = _rot_about(a, yaw) @ rot_nom
        rot = rotations.axis_angle_to_matrix(np.r_[tilt, 0.0] @ rot.T) @ rot
        shift = rng.normal(0.0, 0.006, 3) if i else np.zeros(3)
        centre = pos_nom + rot_nom @ np.array(_PALM_CENTRE)  # keep the palm centre in place
        pos.append(centre - rot @ np.array(_PALM_CENTRE) + shift)
        rots.append(rot)
        app.append(a)
        q.append(np.clip(q0 + rng.normal(0.0, 1.0, 22) * _Q_NOISE * (i > 0), *HINGE_LIMITS.T))
    return tuple(torch.tensor(np.array(x)) for x in (q, np.zeros((n, 3)), pos, rots, app))


def _optimise(prob: _Problem, q: Any, rotvec: Any, pos: Any, rot0: Any,
              n_iters: int) -> tuple[Any, Any, Any, np.ndarray]:
    """Projected Adam on the batched energy with a cosine learning-rate decay; returns the
    variables and each restart's ranking energy."""
    import torch

    lo, hi = (torch.as_tensor(HINGE_LIMITS[:, i]) for i in (0, 1))
    for x in (q, rotvec, pos):
        x.requires_grad_(True)
    opt = torch.optim.Adam([{"params": [q], "lr": _LR[0]}, {"params": [rotvec], "lr": _LR[1]},
                            {"params": [pos], "lr": _LR[2]}])  # fmt: skip
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: 0.05 + 0.95 * 0.5 * (1.0 + np.cos(np.pi * k / n_iters)))
    for _ in range(n_iters):
        opt.zero_grad()
        total, _ = prob.energy(q, rotvec, pos, rot0)
        total.sum().backward()
        opt.step()
        sched.step()
        with torch.no_grad():
            q.copy_(torch.minimum(torch.maximum(q, lo), hi))
    with torch.no_grad():  # rank without the palm pull: it shapes the search, contacts decide
        total, terms = prob.energy(q, rotvec, pos, rot0)
        total = total - prob.pull_w * terms.get("pull", 0.0)
    return q.detach(), rotvec.detach(), pos.detach(), total.numpy()


def _graded(object_name: str, grasp_type: str, geo: HandGeometry, hinges: np.ndarray,
            rot: np.ndarray, pos: np.ndarray, fingers: tuple[str, ...], a: np.ndarray,
            world_from_object: np.ndarray | None, start: float | None,
            obstacles: tuple[Obstacle, ...] = ()) -> Grasp:
    """Grasp with metrics checked by the object's own numpy signed distance; ``start``: its
    ``time.perf_counter()`` start (None: time 0)."""
    pose = hinges_to_pose(hinges)
    m = evaluate_pose(object_name, geo, pose, rot, pos, world_from_object, obstacles)
    tips = {f: m["pads_mm"][FINGERS.index(f)] for f in fingers}
    tf = None if world_from_object is None else np.asarray(world_from_object, float)
    elapsed = 0.0 if start is None else time.perf_counter() - start
    return Grasp(object_name, grasp_type, pose, hinges, rot, pos, m["keypoints"], tuple(fingers),
                 a, m["penetration_mm"], m["table_mm"], tips, elapsed, tf, geo.hand_shape.copy(),
                 tuple(obstacles))


def task_object_pose(task_name: str) -> np.ndarray:
    """4x4 world pose of a task's manipulated object at rest (its initial pose)."""
    obj = get_task(task_name).manipulated
    tf = np.eye(4)
    tf[:3, :3] = rotations.quat_to_matrix(np.array(obj.initial_quat, float))
    tf[:3, 3] = obj.initial_pos
    return tf


def task_obstacles(task_name: str) -> tuple[Obstacle, ...]:
    """The task's fixed "static" objects (the supports a tool rests on) as grasp obstacles:
    (object name, 4x4 pose in the manipulated object's frame at rest)."""
    task = get_task(task_name)
    inv = np.linalg.inv(task_object_pose(task.name))
    out = []
    for item in task.objects:
        if item.role == "static" and not item.free:
            tf = np.eye(4)
            tf[:3, :3] = rotations.quat_to_matrix(np.array(item.initial_quat, float))
            tf[:3, 3] = item.initial_pos
            out.append((item.object_name, inv @ tf))
    return tuple(out)


def synthesize_task_grasp(task_name: str, rng: np.random.Generator, **kwargs: Any) -> Grasp:
    """:func:`synthesize_grasp` with a task's object, grasp type, approach (converted to the
    object frame) and table; ``kwargs`` go to :func:`synthesize_grasp`."""
    task = get_task(task_name)
    tf = task_object_pose(task.name)
    kwargs.setdefault("obstacles", task_obstacles(task.name))
    kwargs.setdefault("contact_fingers", _TASK_FINGERS.get(task.name))
    kwargs.setdefault("envelop", task.name in _TASK_ENVELOP)
    kwargs.setdefault("thumb_on_rim", task.name in _TASK_THUMB_RIM)
    if task.name in _TASK_OPPOSE:
        kwargs.setdefault("oppose", True)
    if task.name in _TASK_ROLL_FREE:
        kwargs.setdefault("roll_free", True)
    if task.name in _TASK_SITES:
        kwargs.setdefault("site", _TASK_SITES[task.name])
    kwargs.setdefault("wrap", task.name in _TASK_WRAP)
    kwargs.setdefault("thumb_start", _TASK_THUMB_START.get(task.name))
    approach = tf[:3, :3].T @ np.array(task.approach_dir)
    return synthesize_grasp(task.manipulated.object_name, task.grasp_type, rng, approach,
                            world_from_object=tf, **kwargs)  # type: ignore[arg-type]


def pregrasp(grasp: Grasp, opening: float = 0.7, backoff_m: float = 0.04,
             margin_m: float = 0.005, max_backoff_m: float = 0.2) -> Grasp:
    """Opened version of ``grasp`` for approach motions: hinges moved ``opening`` of the way to
    the open synergy (near flat) and the wrist backed off ``backoff_m`` along the approach, then
    further in 1 cm steps until every capsule clears the object by ``margin_m`` and the table.
    Metrics are recomputed (``time_s`` 0)."""
    geo = HandGeometry(hand_shape=grasp.hand_shape)
    hinges = np.clip(grasp.hinges + opening * (SYNERGIES["open"] - grasp.hinges), *HINGE_LIMITS.T)
    pose = hinges_to_pose(hinges)
    for back in np.arange(backoff_m, max_backoff_m + 1e-9, 0.01):
        pos = grasp.wrist_pos + back * grasp.approach_dir
        tf = grasp.world_from_object
        m = evaluate_pose(grasp.object_name, geo, pose, grasp.wrist_rot, pos, tf, grasp.obstacles)
        if (m["clearance_mm"] >= 1000.0 * margin_m and m["table_mm"] == 0.0
                and m.get("support_mm", 0.0) == 0.0):
            return _graded(grasp.object_name, grasp.grasp_type, geo, hinges, grasp.wrist_rot, pos,
                           grasp.contact_fingers, grasp.approach_dir, grasp.world_from_object,
                           None, grasp.obstacles)  # fmt: skip
    raise RuntimeError(f"no collision-free pregrasp within {max_backoff_m} m of the grasp")


CLOSURE_MARGIN_M = 0.005  # clearance kept by a closing hand at the start of closure


def closure_path(grasp: Grasp, wrist_rel: np.ndarray, hinges: np.ndarray, closed: np.ndarray,
                 before: np.ndarray, after: np.ndarray, margin_m: float = CLOSURE_MARGIN_M,
                 n_iters: int = 150) -> np.ndarray:
    """Collision-free hinge angles (N, 22) for a hand moving through ``wrist_rel`` (N, 4, 4,
    object frame) while its fingers close (or open) along the nominal ``hinges`` (N, 22).

    ``closed`` (N,) in [0, 1] is each frame's closure progress: the clearance demanded of every
    capsule (object and table) shrinks from ``margin_m`` when open to the grasp's own squeeze
    (``-1 mm``) when closed, so the fingers reach the surface together near the end, not during
    the reach. Projected Adam over all frames at once on penetration + distance to the nominal
    path + second differences of the sequence ``before, q_1..q_N, after`` (the fixed neighbour
    poses), so the repaired path stays smooth and joins the frames around it. Penetration, not
    the nominal path, is what a straight hinge interpolation gets wrong: a closing finger sweeps
    through a handle it is wrapping (up to 15 mm for the microphone's power grasp).
    """
    import torch

    obj = get_object(grasp.object_name)
    geo = HandGeometry(hand_shape=grasp.hand_shape)
    sdf = ObjectSDF(obj)
    table = None
    if grasp.world_from_object is not None:
        tf = np.asarray(grasp.world_from_object, float)
        table = torch.as_tensor(np.r_[tf[2, :3], tf[2, 3]])
    obstacles = ObstacleSDF(grasp.obstacles) if grasp.obstacles else None
    rot = torch.as_tensor(np.asarray(wrist_rel)[:, :3, :3])
    pos = torch.as_tensor(np.asarray(wrist_rel)[:, :3, 3])
    nominal = torch.as_tensor(np.asarray(hinges, float))
    c = torch.as_tensor(np.asarray(closed, float))
    margin = 1000.0 * margin_m * (1.0 - c) - 1.0 * c  # mm
    ends = [torch.as_tensor(np.asarray(x, float))[None] for x in (before, after)]
    lo, hi = (torch.as_tensor(HINGE_LIMITS[:, i]) for i in (0, 1))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        q = nominal.clone().requires_grad_(True)
        opt = torch.optim.Adam([q], lr=0.03)
        for _ in range(n_iters):
            opt.zero_grad()
            posed = geo.pose(hinges_to_pose(q), rot, pos)
            pts, radii = geo.sample_points(posed)
            clear = 1000.0 * (sdf(pts) - radii)
            energy = _W["pen"] * ((clear - margin[:, None]).clamp(max=0.0) ** 2).sum()
            if table is not None:
                z = 1000.0 * (pts @ table[:3] + table[3] - radii) - 1.0
                energy = energy + _W["table"] * (z.clamp(max=0.0) ** 2).sum()
            if obstacles is not None:
                z = 1000.0 * (obstacles(pts) - radii) - 1.0
                energy = energy + _W["table"] * (z.clamp(max=0.0) ** 2).sum()
            seq = torch.cat([ends[0], q, ends[1]])
            smooth = ((seq[2:] - 2.0 * seq[1:-1] + seq[:-2]) ** 2).sum()
            energy = energy + _W["prior"] * ((q - nominal) ** 2).sum() + 400.0 * smooth
            energy.backward()
            opt.step()
            with torch.no_grad():
                q.copy_(torch.minimum(torch.maximum(q, lo), hi))
    finally:
        torch.set_num_threads(threads)
    return q.detach().numpy()
