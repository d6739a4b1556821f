"""The task registry: the paper's eight synthesized manipulation tasks (ablation table).

Layout convention (world frame, metres, z up, table top at z = 0, quaternions wxyz): the
demonstrator, and the robot hand (a right hand), works from the -y side and slightly from +x,
reaching towards +y. The manipulated object therefore starts near the hand, at x > 0, y < 0; a
target sits further away at x < 0, y > 0; everything lies within about 0.3 m of the origin. Tool
handles point towards the hand: tools lying on the table (brush, hammer, toothbrush) have their
butt on the +x side and their working end towards -x (yaw 180 degrees). The mug is held by its
body, so its handle (its +x) is turned away from the hand, to the (-x, +y) diagonal (yaw 135
degrees). Targets are fixed to the table (``free=False``) so success is judged against a
stationary goal; ``dataclasses.replace`` makes one free.

Success (the paper's evaluation values, as given in the project issue): object position error at
most 2 cm and rotation error at most 30 degrees with respect to the reference trajectory. Scripted
object motion is written by the synthesis stage: each task has a natural-language ``description``
of it and an empty ``keyframes`` slot for the phases in :data:`PHASES`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from v2p_envs.task_spec import (  # noqa: F401  (re-exported: the task types live there)
    GRASP_TYPES,
    PHASES,
    ROLES,
    SUCCESS_POS_M,
    SUCCESS_ROT_RAD,
    GraspType,
    Keyframe,
    Role,
    TaskObject,
    TaskSpec,
    UnknownTaskError,
    _check_unit_quat,
)

if TYPE_CHECKING:  # demo.py imports this module
    from v2p_envs.demo import HumanDemo


_IDENTITY = (1.0, 0.0, 0.0, 0.0)
_YAW_180 = (0.0, 0.0, 0.0, 1.0)
_YAW_135 = (math.cos(math.radians(67.5)), 0.0, 0.0, math.sin(math.radians(67.5)))
_YAW_90 = (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))
# The hammer rests face down, ready to strike: its striking face on the table, the handle level
# with the butt end on a 3.25 cm pine offcut, so the fingers close under the handle between the
# rest and the head. Lying flat on its side, the fingertip grasp could not get under the 2.2 cm
# handle and the head's weight dropped it at the lift. Yaw 180 then roll +90 deg about the
# handle (object -y, the face, to world -z; the claw up).
_FACE_DOWN = (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5))
_HAMMER_AXIS_Z = 0.047  # handle axis height: the face's distance from it
# The toothbrush lies with its head on the top edge of a toothpaste carton (3.5 cm, its long side
# across the brush) 14 cm from the butt, the butt's lower edge on the table: tilted by asin(0.25)
# (14.5 deg), its grip 1.3-2.3 cm above the table, where thumb and fingers reach its sides. Lying
# flat, its 11 mm handle left no room for the thumb's side (only the edges: the grip rolled it).
_TB_TILT = math.asin(0.035 / 0.14)
_TB_QUAT = (0.0, math.sin(_TB_TILT / 2.0), 0.0, math.cos(_TB_TILT / 2.0))  # yaw 180, head up
_TB_CARTON_X = 0.12 - (0.14 * math.cos(_TB_TILT) + 0.0055 * math.sin(_TB_TILT)) - 0.0225


def _unit(x: float, y: float, z: float) -> tuple[float, float, float]:
    n = math.sqrt(x * x + y * y + z * z)
    return (x / n, y / n, z / n)


_FROM_HAND_SIDE = _unit(1.0, -1.0, 0.0)  # horizontal approach from the (+x, -y) diagonal
_FROM_ABOVE = _unit(0.3, -0.3, 1.0)  # mostly from above, leaning towards the hand's side

# fmt: off
_TASKS: tuple[TaskSpec, ...] = (
    TaskSpec(
        "stack_blocks", "StackBlocks", "Stacking Blocks",
        (TaskObject("block", "block", "manipulated", (0.08, -0.08, 0.0)),
         TaskObject("base_block", "block", "target", (-0.06, 0.06, 0.0), free=False,
                    rgba=(0.2, 0.4, 0.85, 1.0))),
        "top", _FROM_ABOVE,
        "Grasp the red block from above with the fingertips, lift it about 10 cm, carry it over "
        "the blue base block, lower it onto the base block's top face (edges aligned) and release.",
        goal_pos=(-0.06, 0.06, 0.05), goal_quat=_IDENTITY,
    ),
    TaskSpec(
        "pour_cup", "PourCup", "Pouring water (cup)",
        (TaskObject("cup", "cup", "manipulated", (0.08, -0.08, 0.0)),
         TaskObject("bowl", "bowl", "target", (-0.09, 0.09, 0.0), free=False)),
        "power", _FROM_HAND_SIDE,
        "Wrap the hand around the cup's side (palm on it, thumb on the rim), lift it about 12 cm, "
        "move it beside and above the bowl, tilt it about 85 degrees about a horizontal axis so "
        "the rim points into the bowl, hold, tilt back upright and put the cup back at its start.",
        goal_pos=(0.08, -0.08, 0.0), goal_quat=_IDENTITY,
    ),
    TaskSpec(
        "place_orange", "PlaceOrange", "Placing orange",
        (TaskObject("orange", "orange", "manipulated", (0.10, -0.10, 0.036)),
         TaskObject("plate", "plate", "target", (-0.08, 0.08, 0.0), free=False)),
        "top", _FROM_ABOVE,
        "Cage the orange from above with all fingers, lift it about 10 cm, carry it over the plate "
        "and set it down at the plate's centre, then open the hand.",
        goal_pos=(-0.08, 0.08, 0.041),
    ),
    TaskSpec(
        "pour_mug", "PourMug", "Pouring water (mug)",
        (TaskObject("mug", "mug", "manipulated", (0.08, -0.08, 0.0), _YAW_135),
         TaskObject("glass", "glass", "target", (-0.08, 0.08, 0.0), free=False)),
        "power", _FROM_HAND_SIDE,
        "Wrap the hand around the mug's body (palm on its side, fingers round it, the thumb "
        "opposing them on the other side below the rim, the handle pointing away from the hand), "
        "lift it about 12 cm, move it in front of the glass (on its -y side), tilt it about 85 "
        "degrees towards +y (over the fingers) so the rim points into the glass, hold, tilt back "
        "and put the mug back at its start.",
        goal_pos=(0.08, -0.08, 0.0), goal_quat=_YAW_135,
    ),
    TaskSpec(
        "use_brush", "UseBrush", "Using brush",
        (TaskObject("brush", "brush", "manipulated", (0.15, -0.05, 0.042), _YAW_180),),
        "power", _FROM_HAND_SIDE,
        "Grip the brush handle in the fist, lift the bristles about 2 cm, sweep them back and "
        "forth along x over the table three times (about 12 cm strokes, bristles just touching), "
        "then put the brush down where it was.",
        goal_pos=(0.15, -0.05, 0.042), goal_quat=_YAW_180,
    ),
    TaskSpec(
        "hammer", "Hammer", "Hammering",
        (TaskObject("hammer", "hammer", "manipulated", (0.22, -0.01, _HAMMER_AXIS_Z), _FACE_DOWN),
         TaskObject("board", "board", "target", (-0.05, 0.14, 0.0), free=False),
         TaskObject("rest", "hammer_rest", "static", (0.185, -0.01, 0.0), free=False)),
        "power", _FROM_HAND_SIDE,
        "Grip the handle of the hammer (resting face down, its butt on a wooden rest) choked up "
        "between rest and head, lift it, carry the head over the nail in the board, strike the "
        "nail head twice with 15 degree swings about the grip, then lay the hammer back on its "
        "rest.",
    ),
    TaskSpec(
        "use_toothbrush", "UseToothbrush", "Using Toothbrush",
        (TaskObject("toothbrush", "toothbrush", "manipulated",
                    (0.12, -0.06, 0.0055 * math.cos(_TB_TILT)), _TB_QUAT),
         TaskObject("toothpaste", "toothpaste", "static", (_TB_CARTON_X, -0.06, 0.0), _YAW_90,
                    free=False)),
        "tripod", _FROM_ABOVE,
        "Pick the toothbrush (lying with its head on a toothpaste carton) up by its handle, the "
        "thumb opposing index and middle finger, raise it about 15 cm, level it and make small "
        "brushing strokes (about 2 cm, a few per second), then put it back on the carton.",
    ),
    TaskSpec(
        "hold_microphone", "HoldMicrophone", "Holding Microphone",
        (TaskObject("microphone", "microphone", "manipulated", (0.06, -0.06, 0.0)),),
        "power", _FROM_HAND_SIDE,
        "Wrap the hand around the upright microphone's handle, lift it to about 0.3 m, tilt the "
        "grille towards the speaker (-y), hold it still as if speaking, then set it back upright.",
    ),
)
# fmt: on

_BY_KEY = {t.name: t for t in _TASKS}
_BY_ENV_NAME = {t.env_name: t for t in _TASKS}
TASK_NAMES: tuple[str, ...] = tuple(_BY_KEY)
TASK_ENV_NAMES: tuple[str, ...] = tuple(_BY_ENV_NAME)


def get_task(name: str) -> TaskSpec:
    """The task with key ``name`` ("place_orange") or env name ("PlaceOrange"), or one hand's
    view of a bimanual task ("open_jar/left", :mod:`v2p_envs.bimanual_tasks`).

    Raises :class:`UnknownTaskError` (a ValueError) listing the known names otherwise."""
    task = _BY_KEY.get(name) or _BY_ENV_NAME.get(name)
    if task is None and "/" in name:  # one hand of a bimanual task, "<task>/<side>"
        from v2p_envs.bimanual_tasks import hand_task  # lazy: that module builds on this one

        try:
            return hand_task(name)
        except UnknownTaskError:
            pass
    if task is None:
        known = ", ".join(f"{t.name} ({t.env_name})" for t in _TASKS)
        raise UnknownTaskError(f"unknown task {name!r}; known tasks: {known}")
    return task


def manipulated_object_index(demo: HumanDemo) -> np.ndarray:
    """(T,) index into ``demo.object_names`` of the object the hand manipulates, per frame: the
    task's manipulated object when the demo names a known task that has it, else the object
    whose origin is nearest any keypoint. (The nearest-origin rule alone picks a hammer's rest
    or a board over a 28 cm hammer held far from its origin.)"""
    try:
        name = get_task(demo.task).manipulated.name if demo.task else None
    except UnknownTaskError:
        name = None
    if name in demo.object_names:
        return np.full(demo.n_frames, demo.object_names.index(name), dtype=int)
    dist = np.linalg.norm(demo.keypoints[:, None] - demo.object_pose[:, :, None, :3],
                          axis=-1).min(-1)
    return dist.argmin(axis=1)
