"""Rigid holds (ours, C2's first step): the wrist keeps one pose in the object's frame over each
run of contact frames.

:func:`rigid_holds` takes a RobotDemo, the manipulated object's index and the contact frames, and
returns the demo and a summary (runs changed, runs rigid already, largest wrist change in m).
Each run of at least ``min_frames`` contact frames takes one wrist pose in the object frame
(median position, mean orientation over the run), blended in and out over ``blend_frames``
frames beside the run (translation linearly, rotation along the geodesic); the finger joints and
the PD targets' squeeze offsets are kept. A run that is rigid already (90 % of its frames within
``rigid_m`` of the median pose, as a ground-truth hold) is left alone.

Rationale and measurements: docs/c2_physical.md.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..demo import RobotDemo
from ..runs import index_runs
from ..sim.floating_base import wrist_pose_from_qpos, wrist_qpos_from_pose


def _matrix(pos: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(np.asarray(quat_wxyz)[[1, 2, 3, 0]]).as_matrix()
    m[:3, 3] = pos
    return m


def rigid_holds(robot: RobotDemo, k_obj: int, frames: np.ndarray, blend_frames: int = 8,
                min_frames: int = 5, rigid_m: float = 0.003) -> tuple[RobotDemo, dict]:
    """``robot`` with the wrist rigid in the object frame over each run of ``frames`` (contact
    frames) of at least ``min_frames``; returns it and a summary (runs, largest wrist change).
    A run that is rigid already (90 % of its frames within ``rigid_m`` of the median pose:
    a ground-truth hold, whose only moving frames are the first, the hand still approaching)
    is left as it is."""
    n = robot.n_frames
    obj = [_matrix(p[:3], p[3:]) for p in robot.object_pose[:, k_obj]]
    wrist = [_matrix(*wrist_pose_from_qpos(q[:6])) for q in robot.qpos]
    rel = [np.linalg.inv(o) @ w for o, w in zip(obj, wrist, strict=True)]
    target = {}  # frame -> (new world wrist matrix, weight)
    runs, kept = [r for r in index_runs(np.asarray(frames, int)) if len(r) >= min_frames], []
    for run in runs:
        pos = np.median([rel[f][:3, 3] for f in run], axis=0)
        off = np.linalg.norm([rel[f][:3, 3] - pos for f in run], axis=1)
        if np.quantile(off, 0.9) <= rigid_m:
            kept.append([int(run[0]), int(run[-1]) + 1])
            continue
        rot = Rotation.from_matrix([rel[f][:3, :3] for f in run]).mean().as_matrix()
        fixed = np.eye(4)
        fixed[:3, :3], fixed[:3, 3] = rot, pos
        for f in run:
            target[f] = (fixed, 1.0)
        for side, edge in ((-1, run[0]), (1, run[-1])):
            for step in range(1, blend_frames + 1):
                f = edge + side * step
                w = 1.0 - step / (blend_frames + 1)
                if 0 <= f < n and target.get(f, (None, 0.0))[1] < w:
                    target[f] = (fixed, w)
    qpos, moved = robot.qpos.copy(), 0.0
    for f, (fixed, w) in target.items():
        # blend the relative pose: translation linearly, rotation along the geodesic
        p = (1 - w) * rel[f][:3, 3] + w * fixed[:3, 3]
        r0 = Rotation.from_matrix(rel[f][:3, :3])
        step = Rotation.from_matrix(fixed[:3, :3]) * r0.inv()
        r = Rotation.from_rotvec(w * step.as_rotvec()) * r0
        new = np.eye(4)
        new[:3, :3], new[:3, 3] = r.as_matrix(), p
        world = obj[f] @ new
        quat = Rotation.from_matrix(world[:3, :3]).as_quat()[[3, 0, 1, 2]]
        q6 = wrist_qpos_from_pose(world[:3, 3], quat)
        q6[3:] += 2 * np.pi * np.round((robot.qpos[f, 3:6] - q6[3:]) / (2 * np.pi))
        moved = max(moved, float(np.linalg.norm(world[:3, 3] - wrist[f][:3, 3])))
        qpos[f, :6] = q6
    out = robot.replace(qpos=qpos, target_qpos=qpos + (robot.control_qpos - robot.qpos))
    done = [[int(r[0]), int(r[-1]) + 1] for r in runs]
    return out, {"runs": [r for r in done if r not in kept], "rigid_already": kept,
                 "max_wrist_change_m": moved, "blend_frames": blend_frames}
