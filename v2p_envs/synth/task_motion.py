"""Scripted motion of each task's manipulated object: keyframes and their interpolation.

A script is a list of segments ``(phase, duration_s, pose)``: the object moves from the previous
pose to ``pose`` during the segment with a minimum-jerk time profile (position) and a slerp with
the same profile (orientation), so it starts and stops at rest at every keyframe. The first
segments are always approach and grasp closure (the object rests at its initial pose while the
hand comes and closes), the last one the retreat (the object rests at its final pose). Poses are
world frame, metres and wxyz quaternions; the table top is z = 0.

The scripts live here rather than in ``tasks.py`` (the registry) because they are synthesis
data: the task registry stays small and free of motion code.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..squeeze import min_jerk
from ..tasks import PHASES, Keyframe, TaskSpec, get_task

Pose = tuple[np.ndarray, np.ndarray]  # position (3,), wxyz quaternion (4,)


def _rot(quat: np.ndarray) -> Rotation:
    q = np.asarray(quat, float)
    return Rotation.from_quat(q[[1, 2, 3, 0]])


def _quat(rot: Rotation) -> np.ndarray:
    xyzw = rot.as_quat()
    return xyzw[[3, 0, 1, 2]]


def shifted(pose: Pose, dxyz: tuple[float, float, float]) -> Pose:
    return pose[0] + np.asarray(dxyz, float), pose[1]


def rotated(pose: Pose, pivot: np.ndarray, axis: np.ndarray, angle_rad: float) -> Pose:
    """``pose`` rotated by ``angle_rad`` about the world ``axis`` through world point ``pivot``."""
    rot = Rotation.from_rotvec(np.asarray(axis, float) / np.linalg.norm(axis) * angle_rad)
    pos = pivot + rot.apply(pose[0] - pivot)
    return pos, _quat(rot * _rot(pose[1]))


def at(pose: Pose, xy: tuple[float, float], z: float) -> Pose:
    return np.array([xy[0], xy[1], z], float), pose[1]


# ----------------------------------------------------------------------------- task scripts
Segment = tuple[str, float, Pose]


def _pour(task: TaskSpec, tilt_rad: float, lift_m: float = 0.12,
          towards_xy: tuple[float, float] | None = None) -> list[Segment]:
    """Lift, carry next to the target, tilt towards it about the rim, hold, untilt, put back.

    ``towards_xy``: the pour's horizontal direction (world; default from the start towards the
    target): the container is carried to the target's side opposite to it."""
    init = _initial(task)
    target = np.asarray(next(o for o in task.objects if o.role == "target").initial_pos, float)
    towards = target[:2] - init[0][:2] if towards_xy is None else np.array(towards_xy, float)
    towards /= np.linalg.norm(towards)
    beside = target[:2] - 0.11 * towards  # container next to the target, rim above its edge
    carry = at(init, tuple(beside), 0.14)
    axis = np.array([-towards[1], towards[0], 0.0])  # horizontal, perpendicular to the pour
    pivot = carry[0] + np.array([*(0.03 * towards), 0.09])  # near the rim on the target side
    tilted = rotated(carry, pivot, axis, tilt_rad)
    return [("lift", 0.7, shifted(init, (0, 0, lift_m))), ("task", 0.8, carry),
            ("task", 1.0, tilted), ("task", 0.4, tilted), ("task", 0.8, carry),
            ("place", 0.9, shifted(init, (0, 0, 0.03))), ("place", 0.5, init)]


def _stack_blocks(task: TaskSpec) -> list[Segment]:
    init, goal = _initial(task), _goal(task)
    return [("lift", 0.8, shifted(init, (0, 0, 0.10))), ("task", 1.2, shifted(goal, (0, 0, 0.04))),
            ("place", 0.8, goal)]


def _place_orange(task: TaskSpec) -> list[Segment]:
    init, goal = _initial(task), _goal(task)
    return [("lift", 0.8, shifted(init, (0, 0, 0.10))), ("task", 1.2, shifted(goal, (0, 0, 0.06))),
            ("place", 0.8, goal)]


def _use_brush(task: TaskSpec) -> list[Segment]:
    init = _initial(task)
    up = shifted(init, (0, 0, 0.008))  # bristles just off the table: strokes without drag
    axis = _rot(init[1]).apply([1.0, 0.0, 0.0])  # the brush's long axis in the world
    strokes = []
    for _ in range(3):
        strokes += [("task", 0.5, shifted(up, tuple(-0.06 * axis))),
                    ("task", 0.5, shifted(up, tuple(0.04 * axis)))]
    return [("lift", 0.6, up), *strokes, ("task", 0.4, up), ("place", 0.5, init)]


HAMMER_FACE = (0.27, -0.047, 0.0)  # centre of the hammer's striking face, hammer frame (m)
HAMMER_GRIP_X = 0.16  # where the hand holds the handle (choked up), from the butt (m)
# Back-swing of each stroke, about the grip. At 20 degrees (carry 1.0 s, put-back 1.45 s) the
# strokes and the put-back twisted the hammer in the hand until its butt was 2.1 cm off the path
# in the GT replay (frame 177); 15-degree strokes, a quicker carry and a slower put-back keep it
# within 1.7 cm.
HAMMER_SWING_RAD = np.deg2rad(15.0)


def _hammer(task: TaskSpec) -> list[Segment]:
    """Lift off the rest, carry the head over the nail in the first back-swing, two strokes
    (swings about the grip) that each stop with the face-down striking face 1 mm above the nail
    head, lift and lay the hammer back on its rest."""
    from ..objects import get_object

    init = _initial(task)
    board = next(o for o in task.objects if o.role == "target")
    nail_top = np.asarray(board.initial_pos, float) + [0.0, 0.0, get_object(
        board.object_name).bounding_box()[1][2]]
    rot = _rot(init[1])
    struck = (nail_top + [0.0, 0.0, 0.001] - rot.apply(HAMMER_FACE), init[1])
    grip = struck[0] + rot.apply([HAMMER_GRIP_X, 0.0, 0.0])
    axis = np.cross(rot.apply([1.0, 0.0, 0.0]), [0.0, 0.0, 1.0])  # + raises the head
    raised = rotated(struck, grip, axis, HAMMER_SWING_RAD)
    raised = shifted(raised, (0.0, 0.0, 0.01))
    return [("lift", 0.5, shifted(init, (0, 0, 0.04))), ("task", 0.7, raised),
            ("task", 0.5, struck), ("task", 0.5, raised), ("task", 0.5, struck),
            ("task", 0.3, shifted(struck, (0, 0, 0.04))),
            ("place", 1.75, shifted(init, (0, 0, 0.02))), ("place", 0.4, init)]


def _use_toothbrush(task: TaskSpec) -> list[Segment]:
    init = _initial(task)
    fwd = _rot(init[1]).apply([1.0, 0.0, 0.0])  # butt -> head, world (tilted: head on the carton)
    yaw = np.arctan2(fwd[1], fwd[0])
    level = _quat(Rotation.from_euler("z", yaw))  # held horizontally, bristles up
    up = (init[0] + np.array([0.0, 0.0, 0.15]), level)
    axis = _rot(level).apply([1.0, 0.0, 0.0])
    strokes = []
    for k in range(4):
        sign = 1.0 if k % 2 == 0 else -1.0
        moved = shifted(up, tuple(0.02 * sign * axis))
        strokes.append(("task", 0.35, rotated(moved, moved[0], axis, np.deg2rad(10.0 * sign))))
    return [("lift", 1.0, up), *strokes, ("task", 0.4, up),
            ("place", 1.0, shifted(init, (0, 0, 0.02))), ("place", 0.4, init)]


def _hold_microphone(task: TaskSpec) -> list[Segment]:
    init = _initial(task)
    raised = shifted(init, (0.0, -0.05, 0.30))  # towards the person, at about face height
    tilted = rotated(raised, raised[0], np.array([1.0, 0.0, 0.0]), np.deg2rad(-20.0))
    return [("lift", 1.4, raised), ("task", 0.6, tilted), ("task", 1.2, tilted),
            ("place", 1.4, shifted(init, (0, 0, 0.02))), ("place", 0.4, init)]


SCRIPTS: dict[str, Callable[[TaskSpec], list[Segment]]] = {
    "stack_blocks": _stack_blocks,
    # 85 degrees: the rim well below the bottom, a realistic pour; at 100 the enveloping grasp's
    # wrap (palm on the side, thumb on the rim) lets the tumbler slip 2 cm by the put-back
    "pour_cup": lambda t: _pour(t, np.deg2rad(85.0)),
    "place_orange": _place_orange,
    # held by its body like the cup, 85 degrees as well (at 90 it slips 2.1 cm), poured towards +y:
    # over the fingers, which then carry the 350 g mug from below (towards the glass from the
    # start, the palm on top, the mug slid out between thumb and fingertips in the tilt)
    "pour_mug": lambda t: _pour(t, np.deg2rad(85.0), towards_xy=(0.0, 1.0)),
    "use_brush": _use_brush,
    "hammer": _hammer,
    "use_toothbrush": _use_toothbrush,
    "hold_microphone": _hold_microphone,
}
APPROACH_S, RETREAT_S = 0.8, 0.8
# Release before withdrawal, per task: the fraction of the finger opening after which the wrist
# starts backing off (default 0.3, the closure played backwards). A microphone left standing on
# its 25 mm base is tipped by fingers still wrapped round it when the wrist pulls away
# (HoldMicrophone, Arti-MANO replay: 0.3 and 0.4 fail, 0.5-0.7 succeed). Not global: at 0.6 the
# fingers opening in place pushed the tumbler and the brush (PourCup and UseBrush with Arti-MANO
# then failed at 219/237 and 201/219; Shadow gained PlaceOrange and UseToothbrush).
RELEASE_LAG = {"hold_microphone": 0.6}
GRASP_S = 0.8  # closure: the wrist reaches the grasp pose and the fingers close on the object
SQUEEZE_S = 0.4  # then the hand holds still (contact on) while the squeeze builds up


def _initial(task: TaskSpec) -> Pose:
    m = task.manipulated
    return np.asarray(m.initial_pos, float), np.asarray(m.initial_quat, float)


def _goal(task: TaskSpec) -> Pose:
    if task.goal_pos is None:
        return _initial(task)
    quat = task.goal_quat if task.goal_quat is not None else task.manipulated.initial_quat
    return np.asarray(task.goal_pos, float), np.asarray(quat, float)


def segments(task: TaskSpec | str) -> list[Segment]:
    """The full script: approach, grasp, the task's own segments, retreat."""
    spec = get_task(task) if isinstance(task, str) else task
    init = _initial(spec)
    body = SCRIPTS[spec.name](spec)
    final = body[-1][2]
    return [("approach", APPROACH_S, init), ("grasp", GRASP_S + SQUEEZE_S, init), *body,
            ("retreat", RETREAT_S, final)]


def keyframes(task: TaskSpec | str) -> tuple[Keyframe, ...]:
    """The script as :class:`~v2p_envs.tasks.Keyframe` s: the pose reached at the end of each
    segment, labelled with the segment's phase (t = 0 holds the initial pose)."""
    spec = get_task(task) if isinstance(task, str) else task
    init = _initial(spec)
    out = [Keyframe("approach", 0.0, tuple(init[0]), tuple(init[1]))]
    t = 0.0
    for phase, duration, (pos, quat) in segments(spec):
        t += duration
        out.append(Keyframe(phase, round(t, 6), tuple(pos), tuple(quat)))
    return tuple(out)


@dataclass(frozen=True)
class ObjectPath:
    """The manipulated object's pose at every frame and the phase each frame belongs to."""

    times_s: np.ndarray  # (T,)
    pose: np.ndarray  # (T, 7) pos + wxyz
    phase: tuple[str, ...]  # (T,)

    def frames(self, *phases: str) -> np.ndarray:
        return np.array([i for i, p in enumerate(self.phase) if p in phases], dtype=int)


def object_path(task: TaskSpec | str, fps: float = 30.0) -> ObjectPath:
    """Sample the script at ``fps``: minimum-jerk position, slerp orientation per segment."""
    kf = keyframes(task)
    n = int(round(kf[-1].t_s * fps)) + 1
    times = np.arange(n) / fps
    pose = np.zeros((n, 7))
    phase: list[str] = []
    for i, t in enumerate(times):
        k = min(max(1, int(np.searchsorted([f.t_s for f in kf], t, side="right"))), len(kf) - 1)
        a, b = kf[k - 1], kf[k]
        tau = float(np.clip((t - a.t_s) / max(b.t_s - a.t_s, 1e-9), 0.0, 1.0))
        s = float(min_jerk(np.array(tau)))
        pose[i, :3] = (1 - s) * np.asarray(a.pos) + s * np.asarray(b.pos)
        slerp = Slerp([0.0, 1.0], Rotation.concatenate([_rot(a.quat), _rot(b.quat)]))
        pose[i, 3:] = _quat(slerp([s])[0])
        phase.append(b.phase)
    assert set(phase) <= set(PHASES)
    return ObjectPath(times, pose, tuple(phase))
