"""Scripted motion of the bimanual tasks: every object's path and what each hand does when.

A script is a list of segments ``(phase, duration_s, poses, hands)``: during the segment each
object named in ``poses`` moves from its previous pose to the given one (minimum-jerk position,
slerp orientation with the same profile, as :mod:`v2p_envs.synth.task_motion`), the others rest;
``hands`` gives each hand's state: "far" (waiting, opened, backed off), "approach" (to the
pre-grasp), "close" (closure then squeeze hold; ``GRASP_S + SQUEEZE_S``), "hold" (rigid in the
object frame), "release" (fingers open, then the wrist backs off; ``RETREAT_S``) or "away" (rests
where the release left it). A hand's object must rest while the hand approaches, closes or
releases. World frame, metres, wxyz.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..bimanual_tasks import BimanualTaskSpec, get_bimanual_task
from ..squeeze import min_jerk
from .task_motion import APPROACH_S, GRASP_S, RETREAT_S, SQUEEZE_S, Pose, rotated, shifted

HAND_STATES = ("far", "approach", "close", "hold", "release", "away")
Segment = tuple[str, float, dict[str, Pose], tuple[str, str]]  # hands: (right, left)
CLOSE_S = GRASP_S + SQUEEZE_S
POUR_TILT_RAD = np.deg2rad(70.0)
# The right hand's release in the hand-over, slower than a retreat: in 0.8 s its opening fingers
# pulled the rod 1.7-2.1 cm out of the left hand's grip.
HANDOVER_RELEASE_S = 1.4


def _init(task: BimanualTaskSpec, name: str) -> Pose:
    o = next(o for o in task.objects if o.name == name)
    return np.asarray(o.initial_pos, float), np.asarray(o.initial_quat, float)


def _at(pose: Pose, xyz: tuple[float, float, float]) -> Pose:
    return np.asarray(xyz, float), pose[1]


def _both(state: str) -> tuple[str, str]:
    return (state, state)


def _start() -> list[Segment]:
    return [("approach", APPROACH_S, {}, _both("approach")), ("grasp", CLOSE_S, {}, _both("close"))]


def _pour_bottle(task: BimanualTaskSpec) -> list[Segment]:
    """Both lift; the cup waits in front, the bottle tilts about its body so that its neck ends
    6 cm above the cup's mouth, 1.5 cm in from its centre, tilts back; both go back. (With the
    neck 3 cm above the mouth's centre the bottle's shoulder hit the rim and knocked the cup out
    of the hand.)"""
    b0, c0 = _init(task, "bottle"), _init(task, "cup")
    cup = _at(c0, (-0.06, -0.02, 0.10))
    neck_target = cup[0] + [0.015, 0.0, 0.10 + 0.06]  # cup mouth (10 cm tall) + 6 cm
    pivot_up = np.array([0.0, 0.0, 0.08])  # bottle frame: the body's upper half
    tilt = Rotation.from_rotvec([0.0, -POUR_TILT_RAD, 0.0])  # the neck towards -x, the cup
    pivot = neck_target - tilt.apply([0.0, 0.0, 0.17] - pivot_up)
    bottle = (pivot - pivot_up, b0[1])
    tilted = rotated(bottle, pivot, np.array([0.0, 1.0, 0.0]), -POUR_TILT_RAD)
    hold = _both("hold")
    return [*_start(),
            ("lift", 0.7, {"bottle": shifted(b0, (0, 0, 0.12)), "cup": shifted(c0, (0, 0, 0.10))},
             hold),
            ("task", 0.9, {"bottle": bottle, "cup": cup}, hold),
            ("task", 1.4, {"bottle": tilted}, hold), ("task", 0.5, {}, hold),
            ("task", 1.4, {"bottle": bottle}, hold),
            ("place", 0.9, {"bottle": shifted(b0, (0, 0, 0.03)), "cup": shifted(c0, (0, 0, 0.03))},
             hold),
            ("place", 0.5, {"bottle": b0, "cup": c0}, hold),
            ("retreat", RETREAT_S, {}, _both("release"))]


def _open_jar(task: BimanualTaskSpec) -> list[Segment]:
    """The left hand steadies the jar on the table (lifted 3 cm, the 0.3 kg jar slid down
    through the wrap by 2 cm), the right hand lifts the lid off and sets it aside. (A 60 degree
    turn of the lid first brought the right hand's fingers onto the left's and flipped the lid;
    the lid is a free body without a thread, so a turn does nothing a lift does not.)"""
    lid0 = _init(task, "lid")
    off = shifted(lid0, (0.0, 0.0, 0.06))
    aside = _at(lid0, (0.12, -0.04, 0.0))
    hold = _both("hold")
    # aside at the lifted height, then down: a straight diagonal swept the lid and the right
    # hand's fingers through the jar's rim and tipped the jar over
    return [*_start(),
            ("lift", 0.8, {"lid": off}, hold),
            ("task", 1.0, {"lid": _at(aside, tuple(aside[0][:2]) + (off[0][2],))}, hold),
            ("place", 1.0, {"lid": shifted(aside, (0, 0, 0.02))}, hold),
            ("place", 0.5, {"lid": aside}, hold),
            ("retreat", RETREAT_S, {}, _both("release"))]


def _lift_box(task: BimanualTaskSpec) -> list[Segment]:
    box0 = _init(task, "box")
    hold = _both("hold")
    return [*_start(),
            ("lift", 0.9, {"box": shifted(box0, (0, 0, 0.10))}, hold),
            ("task", 0.8, {"box": shifted(box0, (0, 0.05, 0.10))}, hold), ("task", 0.4, {}, hold),
            ("place", 0.9, {"box": shifted(box0, (0, 0.05, 0.0))}, hold),
            ("retreat", RETREAT_S, {}, _both("release"))]


def _handover_bar(task: BimanualTaskSpec) -> list[Segment]:
    bar0 = _init(task, "bar")
    middle = _at(bar0, (0.0, -0.02, 0.08))
    goal = _at(bar0, (-0.12, -0.06, 0.0))
    return [("approach", APPROACH_S, {}, ("approach", "far")),
            ("grasp", CLOSE_S, {}, ("close", "far")),
            ("lift", 0.7, {"bar": shifted(bar0, (0, 0, 0.06))}, ("hold", "far")),
            ("task", 1.0, {"bar": middle}, ("hold", "far")),
            ("task", APPROACH_S, {}, ("hold", "approach")),
            ("task", CLOSE_S, {}, ("hold", "close")),
            ("task", HANDOVER_RELEASE_S, {}, ("release", "hold")),
            ("task", 1.0, {"bar": shifted(goal, (0, 0, 0.03))}, ("away", "hold")),
            ("place", 0.8, {"bar": goal}, ("away", "hold")),
            ("retreat", RETREAT_S, {}, ("away", "release"))]


SCRIPTS: dict[str, Callable[[BimanualTaskSpec], list[Segment]]] = {
    "pour_bottle": _pour_bottle, "open_jar": _open_jar, "lift_box": _lift_box,
    "handover_bar": _handover_bar,
}


@dataclass(frozen=True)
class BimanualPath:
    """Every object's pose per frame and, per hand, its state and the progress through it."""

    times_s: np.ndarray  # (T,)
    object_names: tuple[str, ...]
    pose: np.ndarray  # (T, n_obj, 7) pos + wxyz
    phase: tuple[str, ...]  # (T,)
    state: dict[str, tuple[str, ...]]  # side -> (T,) hand state
    elapsed_s: np.ndarray  # (T,) time since the start of the frame's segment
    duration_s: np.ndarray  # (T,) that segment's duration


def _rot(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.asarray(q, float)[[1, 2, 3, 0]])


def bimanual_path(task: BimanualTaskSpec | str, fps: float = 30.0) -> BimanualPath:
    """Sample the task's script at ``fps``."""
    spec = get_bimanual_task(task) if isinstance(task, str) else task
    segs = SCRIPTS[spec.name](spec)
    for seg in segs:
        bad = [s for s in seg[3] if s not in HAND_STATES]
        if bad:
            raise ValueError(f"{spec.name}: unknown hand states {bad}")
    names = tuple(o.name for o in spec.objects)
    ends = [{n: _init(spec, n) for n in names}]
    for _, _, poses, _ in segs:
        ends.append({**ends[-1], **poses})
    t_end = np.cumsum([0.0] + [s[1] for s in segs])
    n = int(round(t_end[-1] * fps)) + 1
    times = np.arange(n) / fps
    pose = np.zeros((n, len(names), 7))
    k = np.clip(np.searchsorted(t_end, times, side="right"), 1, len(segs))  # segment k-1
    elapsed = times - t_end[k - 1]
    duration = t_end[k] - t_end[k - 1]
    s = np.clip(min_jerk(np.clip(elapsed / duration, 0.0, 1.0)), 0.0, 1.0)
    for j, name in enumerate(names):
        for seg in np.unique(k):
            idx = np.flatnonzero(k == seg)
            (p0, q0), (p1, q1) = ends[seg - 1][name], ends[seg][name]
            pose[idx, j, :3] = (1 - s[idx, None]) * p0 + s[idx, None] * p1
            slerp = Slerp([0.0, 1.0], Rotation.concatenate([_rot(q0), _rot(q1)]))
            pose[idx, j, 3:] = slerp(s[idx]).as_quat()[:, [3, 0, 1, 2]]
    state = {side: tuple(segs[i - 1][3][h] for i in k) for h, side in enumerate(("right", "left"))}
    return BimanualPath(times, names, pose, tuple(segs[i - 1][0] for i in k), state, elapsed,
                        duration)
