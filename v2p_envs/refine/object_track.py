"""Object-track consolidation (ours): a physically consistent object trajectory from the poses
a monocular object tracker reports, before C1 aligns the hand to it.

**Why.** The estimate's object jitters (the error model: 3.7 mm / 0.02 rad per frame), drifts,
jumps 5-12 cm for up to 12 frames and holds its last pose through dropped frames, and a shared
depth error can sink a resting object into the table. A simulated object at rest does none of
this, so a reference that keeps these errors loses its object at the first checked step (the
2 cm rule) while the hand is still approaching. The paper stabilises its tracker (FoundationPose
fused with SpatialTracker correspondences, its appendix "Object Pose Estimation"); on our
estimate, per object:

1. *Jumps*: frames farther than ``jump_pos_m`` / ``jump_rot_rad`` from a running median (window
   ``median_frames``, wider than the longest jump) are outliers and are re-filled from the inlier
   frames around them (linear in position, slerp in rotation).
2. *Jitter*: a Gaussian of ``sigma_frames`` over the track.
3. *Rest*: the manipulated object is at rest before it first moves and after it last moves
   (leaves its resting pose by more than ``move_m`` / ``move_rad``, beyond the tracker's drift;
   the rest ends at the foot of the displacement's monotone rise to that point, within
   ``still_m`` / ``still_rad`` of the rest); each rest takes one
   robust pose (median position, mean rotation), and the motion between the rests is corrected
   by the change at its two ends, blended linearly, so the track stays continuous. An object the
   hand does not manipulate takes one pose for the whole demo.
4. *Support*: a resting pose whose lowest point lies below the table top is lifted onto it
   (before the blend, so the motion is lifted with it).

A pure function of the estimate; the history records the outlier frames and the rests.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter1d, median_filter
from scipy.spatial.transform import Rotation, Slerp

from v2p_envs.demo import HumanDemo

STAGE_NAME = "object_track"


@dataclass(frozen=True)
class ObjectTrackConfig:
    """Settings of :func:`consolidate_objects` (metres, radians, frames)."""

    median_frames: int = 25  # > 2x the longest tracker jump of the error model (12 frames)
    jump_pos_m: float = 0.025  # ~7x the per-frame jitter, half the smallest jump
    jump_rot_rad: float = 0.08  # 4x the rotation jitter, below the smallest jump (0.1)
    sigma_frames: float = 1.5
    # moving: beyond the tracker's drift (5 mm / 0.02 rad std per axis); still: half of it
    move_m: float = 0.03
    move_rad: float = 0.25
    still_m: float = 0.015
    still_rad: float = 0.12
    rest_frames: int = 8  # frames at each end that define the resting pose
    rise_tol_m: float = 0.0005  # a smoothed track's frame-to-frame wobble on the rise

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _continuous(quat: np.ndarray) -> np.ndarray:
    """wxyz quaternions (T, 4) with signs flipped to be continuous along the track."""
    q = np.array(quat, float)
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q


def _rot(quat: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.asarray(quat)[..., [1, 2, 3, 0]])


def _wxyz(rot: Rotation) -> np.ndarray:
    return rot.as_quat()[..., [3, 0, 1, 2]]


def _mean_pose(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Robust pose of a set of frames: median position, mean rotation (7,)."""
    return np.r_[np.median(pos, axis=0), _wxyz(_rot(quat).mean())]


def _outliers(pos: np.ndarray, quat: np.ndarray, cfg: ObjectTrackConfig) -> np.ndarray:
    n = len(pos)
    w = min(cfg.median_frames, n if n % 2 else n - 1)
    if w < 3:
        return np.zeros(n, dtype=bool)
    med_p = median_filter(pos, size=(w, 1), mode="nearest")
    med_q = median_filter(_continuous(quat), size=(w, 1), mode="nearest")
    med_q /= np.linalg.norm(med_q, axis=1, keepdims=True)
    ang = (_rot(quat) * _rot(med_q).inv()).magnitude()
    return (np.linalg.norm(pos - med_p, axis=1) > cfg.jump_pos_m) | (ang > cfg.jump_rot_rad)


def _refill(pos: np.ndarray, quat: np.ndarray, bad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outlier frames re-filled from the inliers: lerp / slerp, the nearest inlier at the ends."""
    good = np.flatnonzero(~bad)
    if len(good) == 0 or not bad.any():
        return pos, quat
    t = np.arange(len(pos), dtype=float)
    pos = np.stack([np.interp(t, good, pos[good, i]) for i in range(3)], axis=1)
    if len(good) == 1:
        return pos, np.tile(quat[good[0]], (len(quat), 1))
    tc = np.clip(t, good[0], good[-1])
    return pos, _wxyz(Slerp(good.astype(float), _rot(quat[good]))(tc))


def _smooth(pos: np.ndarray, quat: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    if sigma <= 0 or len(pos) < 2:
        return pos, quat
    pos = gaussian_filter1d(pos, sigma, axis=0, mode="nearest")
    q = gaussian_filter1d(_continuous(quat), sigma, axis=0, mode="nearest")
    return pos, q / np.linalg.norm(q, axis=1, keepdims=True)


def _rest_end(pos: np.ndarray, quat: np.ndarray, cfg: ObjectTrackConfig) -> int:
    """Last frame of the rest at the start of the track (the whole track if it never moves)."""
    k = min(cfg.rest_frames, len(pos))
    rest = _mean_pose(pos[:k], quat[:k])
    d = np.linalg.norm(pos - rest[:3], axis=1)
    a = (_rot(quat) * _rot(rest[3:]).inv()).magnitude()
    moved = np.flatnonzero((d > cfg.move_m) | (a > cfg.move_rad))
    if len(moved) == 0:
        return len(pos) - 1
    # walk back from the first moving frame down the monotone rise of the displacement (its
    # foot is the take-off; the tracker's drift only makes the rest wander slowly)
    t = int(moved[0])
    while t > 0 and d[t - 1] <= d[t] + cfg.rise_tol_m:
        t -= 1
    still = np.flatnonzero((d[: t + 1] <= cfg.still_m) & (a[: t + 1] <= cfg.still_rad))
    return int(still[-1]) if len(still) else 0


def _blend_motion(track: np.ndarray, rests: list[tuple[int, int]], rest_poses: list[np.ndarray]
                  ) -> np.ndarray:
    """The motion between two rests, corrected by each rest's change of its boundary pose
    (position and rotation vector), blended linearly from one end to the other."""
    (_, first), (last, _) = rests
    out = track.copy()
    if last - first < 2:
        return out
    dp = [rest_poses[0][:3] - track[first, :3], rest_poses[1][:3] - track[last, :3]]
    dr = [(_rot(rest_poses[0][3:]) * _rot(track[first, 3:]).inv()).as_rotvec(),
          (_rot(rest_poses[1][3:]) * _rot(track[last, 3:]).inv()).as_rotvec()]
    s = ((np.arange(first + 1, last) - first) / (last - first))[:, None]
    mid = slice(first + 1, last)
    out[mid, :3] += (1 - s) * dp[0] + s * dp[1]
    out[mid, 3:] = _wxyz(Rotation.from_rotvec((1 - s) * dr[0] + s * dr[1]) * _rot(track[mid, 3:]))
    return out


def _lowest_z(vertices: np.ndarray, pose: np.ndarray) -> float:
    return float((_rot(pose[3:]).apply(vertices)[:, 2] + pose[2]).min())


def consolidate_objects(demo: HumanDemo, config: ObjectTrackConfig | None = None
                        ) -> tuple[HumanDemo, dict[str, Any]]:
    """The demo with its object tracks consolidated (module docstring) and the summary."""
    from v2p_envs.objects import get_object
    from v2p_envs.synth.noise import manipulated_object_index
    from v2p_envs.tasks import get_task

    cfg = config or ObjectTrackConfig()
    if demo.object_pose is None or demo.n_objects == 0:
        return demo, {"skipped": "no objects"}
    poses = np.array(demo.object_pose, float)
    n = len(poses)
    manipulated = int(manipulated_object_index(demo)[0]) if n else 0
    objects = {}
    if demo.task:
        spec = get_task(demo.task)
        objects = {o.name: o.object_name for o in spec.objects}
    info: dict[str, Any] = {"config": cfg.as_dict(), "manipulated": demo.object_names[
        manipulated], "objects": {}}
    for k, name in enumerate(demo.object_names):
        pos, quat = poses[:, k, :3], poses[:, k, 3:]
        bad = _outliers(pos, quat, cfg)
        pos, quat = _refill(pos, quat, bad)
        pos, quat = _smooth(pos, quat, cfg.sigma_frames)
        if k == manipulated:
            first = _rest_end(pos, quat, cfg)
            last = n - 1 - _rest_end(pos[::-1], quat[::-1], cfg)
            rests = [(0, first)] + ([(last, n - 1)] if last > first else [])
        else:
            rests = [(0, n - 1)]
        track = np.concatenate([pos, quat], axis=1)
        lifted, rest_poses = [], []
        vertices = (np.asarray(get_object(objects[name]).mesh().vertices)
                    if name in objects else None)
        for a, b in rests:
            rest = _mean_pose(pos[a:b + 1], quat[a:b + 1])
            if vertices is not None and (z := _lowest_z(vertices, rest)) < 0.0:
                rest[2] -= z  # sunk into the table by the depth error: onto its top
                lifted.append(-z)
            rest_poses.append(rest)
        if len(rests) == 2:
            track = _blend_motion(track, rests, rest_poses)
        for (a, b), rest in zip(rests, rest_poses, strict=True):
            track[a:b + 1] = rest
        poses[:, k] = track
        info["objects"][name] = {"outlier_frames": int(bad.sum()),
                                 "rests": [[int(a), int(b)] for a, b in rests],
                                 "lifted_m": [float(v) for v in lifted]}
    out = demo.replace(object_pose=poses).with_history(STAGE_NAME, **info)
    return out, info
