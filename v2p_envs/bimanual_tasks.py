"""The bimanual task registry: four two-hand tasks built from primitive objects.

Layout (world frame, metres, z up, table top at z = 0, wxyz): the demonstrator sits on the -y
side as in :mod:`v2p_envs.tasks`; the right hand works on the +x half of the table, the left hand
on the -x half, each reaching in from its own side. What a hand holds is its
:class:`HandRole`; every object a hand moves has role "manipulated" and is scored (2 cm / 30
degrees at every frame, as the unimanual tasks).

Each task also has one single-hand view per side (:meth:`BimanualTaskSpec.hand_task`), a plain
:class:`~v2p_envs.tasks.TaskSpec` named ``<key>/<side>`` whose manipulated object is that hand's
and whose other objects are scenery (still free): :func:`v2p_envs.tasks.get_task` resolves these
names, so every single-hand stage (squeeze, C1, reports, the replay) runs unchanged on one hand
of a bimanual demonstration. Rationale: docs/bimanual.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from v2p_envs.task_spec import (
    GRASP_TYPES,
    SUCCESS_POS_M,
    SUCCESS_ROT_RAD,
    GraspType,
    TaskObject,
    TaskSpec,
    UnknownTaskError,
)

SIDES: tuple[str, ...] = ("right", "left")
# Object-frame grasp site: (site (3,), handle axis (3,) or None, primitives to touch or None), as
# ``v2p_envs.synth.grasp.GRASP_SITES``.
Site = tuple[tuple[float, float, float], tuple[float, float, float] | None,
             tuple[int, ...] | None]


@dataclass(frozen=True)
class HandRole:
    """What one hand does: ``side``; ``object`` the task-object name it grasps; ``grasp_type``
    (:data:`~v2p_envs.tasks.GRASP_TYPES`); ``approach_dir`` (3,) unit, world frame at the grasp,
    from the object towards where the hand comes from; ``site`` an object-frame grasp site
    replacing the object's default (None: the default); ``contact_fingers`` (None: the grasp
    type's); ``envelop`` / ``thumb_on_rim`` / ``wrap``: the power-grasp variants of the grasp
    synthesis (:func:`v2p_envs.synth.grasp.synthesize_grasp`); ``release_lag``: the fraction of
    the finger opening after which the wrist starts backing off (``task_motion.RELEASE_LAG``)."""

    side: str
    object: str
    grasp_type: GraspType
    approach_dir: tuple[float, float, float]
    site: Site | None = None
    contact_fingers: tuple[str, ...] | None = None
    envelop: bool = False
    thumb_on_rim: bool = False
    wrap: bool = False
    release_lag: float = 0.3

    def __post_init__(self) -> None:
        if self.side not in SIDES:
            raise ValueError(f"hand role side {self.side!r} not in {SIDES}")
        if self.grasp_type not in GRASP_TYPES:
            raise ValueError(f"hand role grasp {self.grasp_type!r} not in {GRASP_TYPES}")
        if abs(math.sqrt(sum(a * a for a in self.approach_dir)) - 1.0) > 1e-6:
            raise ValueError(f"hand role {self.side}: approach_dir must be a unit vector")


@dataclass(frozen=True)
class BimanualTaskSpec:
    """A two-hand task: scene ``objects`` (those a hand holds have role "manipulated"), one
    :class:`HandRole` per side (right first), the scripted motion in words (``description``)
    and the success thresholds (metres, radians) applied to every manipulated object."""

    name: str
    env_name: str
    title: str
    objects: tuple[TaskObject, ...]
    hands: tuple[HandRole, HandRole]
    description: str
    success_pos_m: float = SUCCESS_POS_M
    success_rot_rad: float = SUCCESS_ROT_RAD

    def __post_init__(self) -> None:
        if tuple(h.side for h in self.hands) != SIDES:
            raise ValueError(f"task {self.name!r}: hands must be (right, left) roles")
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise ValueError(f"task {self.name!r} has duplicate object names: {names}")
        for role in self.hands:
            if role.object not in names:
                raise ValueError(f"task {self.name!r}: the {role.side} hand's object "
                                 f"{role.object!r} is not in the scene {names}")
        held = {h.object for h in self.hands}
        roles = {o.name for o in self.objects if o.role == "manipulated"}
        if held != roles:
            raise ValueError(f"task {self.name!r}: manipulated objects {sorted(roles)} must be "
                             f"the held ones {sorted(held)}")

    @property
    def manipulated(self) -> tuple[TaskObject, ...]:
        """The objects the hands move (success is judged on each)."""
        return tuple(o for o in self.objects if o.role == "manipulated")

    def role(self, side: str) -> HandRole:
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {side!r}")
        return self.hands[SIDES.index(side)]

    def env_id(self, hand: str) -> str:
        """Gymnasium id of this task for ``hand``: ``V2P/<env_name>-<hand>-v0``."""
        return f"V2P/{self.env_name}-{hand}-v0"

    def hand_task(self, side: str) -> TaskSpec:
        """The single-hand view of ``side``: its held object manipulated, the rest scenery."""
        role = self.role(side)
        objects = tuple(replace(o, role="manipulated" if o.name == role.object else "static")
                        for o in self.objects)
        return TaskSpec(f"{self.name}/{side}", f"{self.env_name}/{side}",
                        f"{self.title} ({side} hand)", objects, role.grasp_type,
                        role.approach_dir, self.description, success_pos_m=self.success_pos_m,
                        success_rot_rad=self.success_rot_rad)


def _unit(x: float, y: float, z: float) -> tuple[float, float, float]:
    n = math.sqrt(x * x + y * y + z * z)
    return (x / n, y / n, z / n)


# fmt: off
_TASKS: tuple[BimanualTaskSpec, ...] = (
    BimanualTaskSpec(
        "pour_bottle", "PourBottle", "Pouring from a bottle into a held cup",
        (TaskObject("bottle", "bottle", "manipulated", (0.14, -0.06, 0.0)),
         TaskObject("cup", "cup", "manipulated", (-0.12, -0.06, 0.0))),
        (HandRole("right", "bottle", "power", _unit(1.0, -1.0, 0.0), envelop=True,
                  site=((0.0, 0.0, 0.06), (0.0, 0.0, 1.0), (0,))),
         HandRole("left", "cup", "power", _unit(-1.0, -1.0, 0.0), envelop=True,
                  thumb_on_rim=True)),
        "The right hand wraps the bottle, the left the cup; both lift them about 12 cm and meet "
        "in front of the body, the right hand tilts the bottle about 80 degrees so its neck "
        "points into the cup, holds, tilts back, and both put their objects back and let go.",
    ),
    BimanualTaskSpec(
        "open_jar", "OpenJar", "Taking the lid off a held jar",
        (TaskObject("jar", "jar", "manipulated", (-0.05, -0.04, 0.0)),
         TaskObject("lid", "jar_lid", "manipulated", (-0.05, -0.04, 0.12))),
        (HandRole("right", "lid", "top", _unit(0.3, -0.3, 1.0),
                  contact_fingers=("thumb", "index", "middle", "ring")),
         HandRole("left", "jar", "power", _unit(-1.0, -1.0, 0.0), envelop=True,
                  site=((0.0, 0.0, 0.04), (0.0, 0.0, 1.0), None))),
        "The left hand wraps the jar and holds it steady on the table; the right hand grips the "
        "lid from above, lifts it off, carries it to the right and sets it on the table; both "
        "let go.",
    ),
    BimanualTaskSpec(
        "lift_box", "LiftBox", "Lifting a box with both hands",
        (TaskObject("box", "box", "manipulated", (0.0, 0.0, 0.0)),),
        (HandRole("right", "box", "power", _unit(1.0, -0.3, 0.3),
                  site=((0.13, 0.0, 0.06), None, None)),
         HandRole("left", "box", "power", _unit(-1.0, -0.3, 0.3),
                  site=((-0.13, 0.0, 0.06), None, None))),
        "Both hands press the palms and fingers onto the box's two ends, lift it about 10 cm, "
        "carry it 5 cm away from the body, set it down and let go.",
    ),
    BimanualTaskSpec(
        "handover_bar", "HandoverBar", "Handing a bar over from the right hand to the left",
        (TaskObject("bar", "bar", "manipulated", (0.12, -0.06, 0.0)),),
        # release lag 0.8: with 0.3 or 0.6 the right hand's fingers, still round the rod as its
        # wrist backed off, dragged the rod 1.7-2.1 cm out of the left hand's grip
        (HandRole("right", "bar", "power", _unit(1.0, -1.0, 0.0), release_lag=0.8,
                  site=((0.0, 0.0, 0.06), (0.0, 0.0, 1.0), None)),
         HandRole("left", "bar", "power", _unit(-1.0, -1.0, 0.0), release_lag=0.6,
                  site=((0.0, 0.0, 0.20), (0.0, 0.0, 1.0), None))),
        "The right hand wraps the standing bar's lower half, lifts it and brings it to the "
        "middle; the left hand wraps its upper half, the right hand lets go and withdraws; the "
        "left hand carries the bar to the left and stands it on the table.",
    ),
)
# fmt: on

_BY_KEY = {t.name: t for t in _TASKS}
_BY_ENV_NAME = {t.env_name: t for t in _TASKS}
BIMANUAL_TASK_NAMES: tuple[str, ...] = tuple(_BY_KEY)
BIMANUAL_ENV_NAMES: tuple[str, ...] = tuple(_BY_ENV_NAME)


def get_bimanual_task(name: str) -> BimanualTaskSpec:
    """The bimanual task with key ``name`` ("open_jar") or env name ("OpenJar");
    :class:`~v2p_envs.tasks.UnknownTaskError` listing the known ones otherwise."""
    task = _BY_KEY.get(name) or _BY_ENV_NAME.get(name)
    if task is None:
        known = ", ".join(f"{t.name} ({t.env_name})" for t in _TASKS)
        raise UnknownTaskError(f"unknown bimanual task {name!r}; known: {known}")
    return task


def hand_task(name: str) -> TaskSpec:
    """The single-hand view called ``<task>/<side>`` (key or env name before the slash)."""
    key, _, side = name.rpartition("/")
    if side not in SIDES:
        raise UnknownTaskError(f"{name!r}: a hand view is '<bimanual task>/<right|left>'")
    return get_bimanual_task(key).hand_task(side)
