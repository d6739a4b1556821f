"""Task description types: the objects of a scene, keyframes and the task spec itself.

Kept apart from the registries (:mod:`v2p_envs.tasks`, :mod:`v2p_envs.bimanual_tasks`) so that
both build on them and :func:`v2p_envs.tasks.get_task` can resolve a bimanual task's hand views
without an import cycle. World frame, metres, wxyz; see :mod:`v2p_envs.tasks` for the layout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from v2p_envs.objects import get_object

Role = Literal["manipulated", "target", "static"]
GraspType = Literal["power", "pinch", "tripod", "top", "side", "handle"]
ROLES: tuple[str, ...] = ("manipulated", "target", "static")
GRASP_TYPES: tuple[str, ...] = ("power", "pinch", "tripod", "top", "side", "handle")
PHASES: tuple[str, ...] = ("approach", "grasp", "lift", "task", "place", "retreat")
SUCCESS_POS_M = 0.02
SUCCESS_ROT_RAD = math.radians(30.0)

_IDENTITY = (1.0, 0.0, 0.0, 0.0)


class UnknownTaskError(ValueError):
    """Raised by :func:`get_task` for a name that is neither a task key nor an env name."""


def _check_unit_quat(quat: tuple[float, ...], what: str) -> None:
    if len(quat) != 4 or abs(math.sqrt(sum(q * q for q in quat)) - 1.0) > 1e-6:
        raise ValueError(f"{what}: {quat} is not a unit wxyz quaternion")


@dataclass(frozen=True)
class TaskObject:
    """One object instance in a task's scene.

    name: instance name, unique in the task (also the MuJoCo body name). object_name: the
    :class:`~v2p_envs.objects.ObjectDef` it instantiates. role: "manipulated" (the one the hand
    moves and success is judged on), "target" (what it goes to: plate, bowl, base block) or
    "static" (other scenery). initial_pos (3,): world position of the object-frame origin, metres;
    initial_quat (4,): world orientation, wxyz. free: a free joint (True) or fixed to the table.
    rgba: colour override of the object's default, or None.
    """

    name: str
    object_name: str
    role: Role
    initial_pos: tuple[float, float, float]
    initial_quat: tuple[float, float, float, float] = _IDENTITY
    free: bool = True
    rgba: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        get_object(self.object_name)  # raises UnknownObjectError for a typo
        if self.role not in ROLES:
            raise ValueError(f"task object {self.name!r}: role {self.role!r} not in {ROLES}")
        if len(self.initial_pos) != 3:
            raise ValueError(f"task object {self.name!r}: initial_pos needs 3 values")
        _check_unit_quat(self.initial_quat, f"task object {self.name!r} initial_quat")


@dataclass(frozen=True)
class Keyframe:
    """A pose of the manipulated object at time ``t_s`` (seconds from the start), in ``phase``
    (one of :data:`PHASES`); pos (3,) metres and quat (4,) wxyz in the world frame."""

    phase: str
    t_s: float
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float] = _IDENTITY

    def __post_init__(self) -> None:
        if self.phase not in PHASES:
            raise ValueError(f"keyframe phase {self.phase!r} not in {PHASES}")
        _check_unit_quat(self.quat, "keyframe quat")


@dataclass(frozen=True)
class TaskSpec:
    """One task: its scene, intended grasp, success thresholds and hooks for scripted motion.

    name: snake_case key; env_name: CamelCase, used in env ids ``V2P/<env_name>-<Hand>-v0``;
    title: the paper's name for it. objects: the scene (exactly one "manipulated").
    grasp_type: intended human grasp, one of :data:`GRASP_TYPES`. approach_dir (3,): unit vector,
    world frame, from the manipulated object towards where the hand comes from. description:
    the scripted motion in words. goal_pos (3,) / goal_quat (4,): where the manipulated object
    ends (world, m / wxyz), or None when only the reference trajectory is tracked.
    success_pos_m / success_rot_rad: object position (m) and rotation (rad) error thresholds.
    keyframes: the scripted object motion (empty until the synthesis stage fills it).
    """

    name: str
    env_name: str
    title: str
    objects: tuple[TaskObject, ...]
    grasp_type: GraspType
    approach_dir: tuple[float, float, float]
    description: str
    goal_pos: tuple[float, float, float] | None = None
    goal_quat: tuple[float, float, float, float] | None = None
    success_pos_m: float = SUCCESS_POS_M
    success_rot_rad: float = SUCCESS_ROT_RAD
    keyframes: tuple[Keyframe, ...] = ()

    def __post_init__(self) -> None:
        roles = [o.role for o in self.objects]
        if roles.count("manipulated") != 1:
            raise ValueError(f"task {self.name!r} needs exactly one manipulated object: {roles}")
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise ValueError(f"task {self.name!r} has duplicate object names: {names}")
        if self.grasp_type not in GRASP_TYPES:
            raise ValueError(f"task {self.name!r}: grasp {self.grasp_type!r} not in {GRASP_TYPES}")
        if abs(math.sqrt(sum(a * a for a in self.approach_dir)) - 1.0) > 1e-6:
            raise ValueError(f"task {self.name!r}: approach_dir must be a unit vector")
        if self.goal_quat is not None:
            _check_unit_quat(self.goal_quat, f"task {self.name!r} goal_quat")
        if self.success_pos_m <= 0 or self.success_rot_rad <= 0:
            raise ValueError(f"task {self.name!r}: success thresholds must be positive")

    @property
    def manipulated(self) -> TaskObject:
        """The object the hand moves (success is judged on it)."""
        return next(o for o in self.objects if o.role == "manipulated")

    @property
    def targets(self) -> tuple[TaskObject, ...]:
        """Objects with role "target" (may be empty)."""
        return tuple(o for o in self.objects if o.role == "target")

    def env_id(self, hand: str) -> str:
        """Gymnasium id of this task for ``hand`` (e.g. "XHand"): ``V2P/<env_name>-<hand>-v0``."""
        return f"V2P/{self.env_name}-{hand}-v0"

    def object(self, name: str) -> TaskObject:
        """The task object called ``name``; KeyError naming the known ones otherwise."""
        for obj in self.objects:
            if obj.name == name:
                return obj
        raise KeyError(
            f"task {self.name!r} has no object {name!r}: {[o.name for o in self.objects]}"
        )
