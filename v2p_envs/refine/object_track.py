"""Object-track consolidation (ours): a physically consistent object trajectory from the poses
a monocular object tracker reports, before C1 aligns the hand to it.

:func:`consolidate_objects` takes a HumanDemo and returns it with every object track
(``object_pose`` (T, n_obj, 7): world frame, metres, wxyz) consolidated, and a summary that the
history records (outlier frames, rests). Per object, with :class:`ObjectTrackConfig`:

1. *Jumps*: frames farther than ``jump_pos_m`` / ``jump_rot_rad`` from a running median (window
   ``median_frames``) are re-filled from the inlier frames around them (lerp / slerp).
2. *Jitter*: a Gaussian of ``sigma_frames`` over the track.
3. *Rest*: the manipulated object is at rest before it first moves and after it last moves
   (``move_m`` / ``move_rad``; the rest ends within ``still_m`` / ``still_rad``). Each rest takes
   one robust pose (median position, mean rotation); the motion between the rests is corrected
   by the change at its two ends, blended linearly. Any other object takes one pose throughout.
4. *Support*: a rest over the bare table is put on the table, one on another object in touch
   with it, each moved along its camera ray (as the depth error moved it), never into the table
   or another object (gaps as MuJoCo's ``mj_geomDistance`` computes them). Supports first;
   before the blend, so the motion moves with its rests.

A pure function of the estimate. Rationale and measurements: docs/c1_geometric.md.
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
    # a rest lasts at least this long: the task demos rest >= 24 frames at each end, while a hand
    # holding an object still in the air (a clip cut there) must not make it a rest on the table
    min_rest_frames: int = 16
    # the farthest a resting object's estimate floats above the table (the depth error along the
    # rays: 7.4 cm measured for a carton); higher and still, the hand is holding it
    max_float_m: float = 0.09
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
    """Last frame of the rest at the start of the track (the whole track if it never moves;
    -1 if the track starts moving)."""
    k = min(cfg.rest_frames, len(pos))
    rest = _mean_pose(pos[:k], quat[:k])
    d = np.linalg.norm(pos - rest[:3], axis=1)
    a = (_rot(quat) * _rot(rest[3:]).inv()).magnitude()
    m = min(cfg.min_rest_frames, len(pos))
    if d[:m].max() > cfg.still_m or a[:m].max() > cfg.still_rad:
        return -1  # moving at this end, or held still too briefly (a clip cut mid-task)
    moved = np.flatnonzero((d > cfg.move_m) | (a > cfg.move_rad))
    if len(moved) == 0:
        return len(pos) - 1
    # walk back from the first moving frame down the monotone rise of the displacement (its
    # foot is the take-off; the tracker's drift only makes the rest wander slowly), and stop
    # where it is back at the rest pose: a still track (an accurate tracker) is flat all the
    # way back, and walking on would end the rest at frame 0
    t = int(moved[0])
    while t > 0 and d[t] > cfg.rise_tol_m and d[t - 1] <= d[t] + cfg.rise_tol_m:
        t -= 1
    still = np.flatnonzero((d[: t + 1] <= cfg.still_m) & (a[: t + 1] <= cfg.still_rad))
    return int(still[-1]) if len(still) else 0


def _shift_motion(track: np.ndarray, rest_span: tuple[int, int], rest: np.ndarray,
                  at_start: bool) -> np.ndarray:
    """The motion on the other side of a single rest, moved by that rest's change of its
    boundary pose (position and rotation), so the track stays continuous."""
    a, b = rest_span
    edge = b if at_start else a
    out = track.copy()
    dp = rest[:3] - track[edge, :3]
    dr = _rot(rest[3:]) * _rot(track[edge, 3:]).inv()
    span = slice(b + 1, None) if at_start else slice(0, a)
    out[span, :3] += dp
    out[span, 3:] = _wxyz(dr * _rot(track[span, 3:]))
    return out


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


def _footprint(vertices: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    xy = _rot(pose[3:]).apply(vertices)[:, :2] + pose[:2]
    return xy.min(axis=0), xy.max(axis=0)


def _under(vertices: np.ndarray, pose: np.ndarray, others: list[tuple[int, np.ndarray, np.ndarray]],
           margin: float = 0.005) -> int | None:
    """The first other object (index) with a vertex of this one over its xy bounds (shrunk by
    ``margin``), or with this one's centre over them and its bottom above the other's middle
    (a block stacked exactly on its twin has every corner on the edge of the bounds): what the
    object may rest on; None over the bare table."""
    world = _rot(pose[3:]).apply(vertices) + pose[:3]
    xy, centre, bottom = world[:, :2], world[:, :2].mean(axis=0), world[:, 2].min()
    for j, verts, other in others:
        olo, ohi = _footprint(verts, other)
        if ((xy > olo + margin) & (xy < ohi - margin)).all(axis=1).any():
            return j
        oz = _rot(other[3:]).apply(verts)[:, 2] + other[2]
        inside = ((centre > olo + margin) & (centre < ohi - margin)).all()
        if inside and bottom > 0.5 * (oz.min() + oz.max()):
            return j
    return None


def _along_ray(point: np.ndarray, centre: np.ndarray | None, dz: float,
               max_move_m: float = 0.3) -> np.ndarray:
    """The displacement along the camera ray through ``point`` that changes its height by
    ``dz`` (vertical without a camera, or when the ray is too flat for it)."""
    if centre is not None:
        ray = point - centre
        ray = ray / max(np.linalg.norm(ray), 1e-9)
        if abs(ray[2]) > 1e-3 and abs(dz / ray[2]) <= max_move_m:
            return ray * (dz / ray[2])
    return np.array([0.0, 0.0, dz])


def _lowest_z(vertices: np.ndarray, pose: np.ndarray) -> float:
    return float((_rot(pose[3:]).apply(vertices)[:, 2] + pose[2]).min())


class _Pair:
    """Two objects as MuJoCo mocap bodies, for their signed gap as the simulator sees it."""

    def __init__(self, defs: tuple[Any, Any]) -> None:
        import mujoco

        spec = mujoco.MjSpec()
        self.geoms: list[list[str]] = []
        for i, d in enumerate(defs):
            body = spec.worldbody.add_body(name=f"o{i}", mocap=True)
            self.geoms.append([g.name for g in d.add_to_body(body, prefix=f"o{i}_")])
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        ids = [[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in g]
               for g in self.geoms]
        self.pairs = [(a, b) for a in ids[0] for b in ids[1]]

    def gap(self, poses: tuple[np.ndarray, np.ndarray], reach: float = 0.05) -> float:
        """Smallest signed distance (m; < 0: penetration depth) between the geoms, capped at
        ``reach``."""
        import mujoco

        for i in (0, 1):
            self.data.mocap_pos[i], self.data.mocap_quat[i] = poses[i][:3], poses[i][3:]
        mujoco.mj_kinematics(self.model, self.data)
        return min(mujoco.mj_geomDistance(self.model, self.data, a, b, reach, None)
                   for a, b in self.pairs)


def _seat(rest: np.ndarray, centre: np.ndarray | None, pair: _Pair,
          support: np.ndarray) -> np.ndarray:
    """The displacement along the camera ray that puts a rest in touch with its support: the
    estimate's relative depth error leaves one sunk into (or floating over) the other."""
    move = np.zeros(3)
    for _ in range(4):  # the gap is not exactly linear in the height (a sphere in a dish)
        gap = pair.gap((np.r_[rest[:3] + move, rest[3:]], support))
        if abs(gap) < 2e-4:
            break
        move = move + _along_ray(rest[:3] + move, centre, -gap)
    return move


def consolidate_objects(demo: HumanDemo, config: ObjectTrackConfig | None = None
                        ) -> tuple[HumanDemo, dict[str, Any]]:
    """The demo with its object tracks consolidated (module docstring) and the summary."""
    from v2p_envs.objects import get_object
    from v2p_envs.tasks import get_task, manipulated_object_index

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
    meshes = {name: np.asarray(get_object(objects[name]).mesh().vertices)
              for name in demo.object_names if name in objects}
    defs = {name: get_object(objects[name]) for name in demo.object_names if name in objects}
    order = [manipulated] + [k for k in range(demo.n_objects) if k != manipulated]
    dz_of: dict[int, np.ndarray] = {}  # each object's first rest's displacement
    est_rest: dict[int, np.ndarray] = {}  # and that rest's estimated pose
    done: set[int] = set()  # objects whose track is final
    ext = demo.camera_extrinsics
    centres = None if ext is None else np.asarray(ext)[:, :3, 3]  # world-from-camera
    for k in reversed(order):  # the others first: the manipulated object's rests need them
        name = demo.object_names[k]
        pos, quat = poses[:, k, :3], poses[:, k, 3:]
        bad = _outliers(pos, quat, cfg)
        pos, quat = _refill(pos, quat, bad)
        pos, quat = _smooth(pos, quat, cfg.sigma_frames)
        if k == manipulated:
            first = _rest_end(pos, quat, cfg)
            last = n - 1 - _rest_end(pos[::-1], quat[::-1], cfg)
            rests = ([(0, first)] if first >= 0 else []) + (
                [(last, n - 1)] if last < n and last > max(first, 0) else [])
            if first == n - 1:
                rests = [(0, n - 1)]
        else:
            rests = [(0, n - 1)]
        track = np.concatenate([pos, quat], axis=1)
        lifted, rest_poses = [], []
        vertices = meshes.get(name)
        # the others at their estimated rests: the estimate's layout is self-consistent (one
        # depth error), so what lies under what is decided before anything is moved
        others = [(j, meshes[n], est_rest[j]) for j, n in enumerate(demo.object_names)
                  if j != k and n in meshes and j in dz_of]
        if k == manipulated and vertices is not None:
            # a rest is on a support: still, but higher above the table than the depth error
            # reaches, is the hand holding it still (a clip cut at the top of a lift)
            rests = [(a, b) for a, b in rests if (a, b) == (0, n - 1) or _under(
                vertices, _mean_pose(pos[a:b + 1], quat[a:b + 1]), others) is not None
                or _lowest_z(vertices, _mean_pose(pos[a:b + 1], quat[a:b + 1]))
                <= cfg.max_float_m]
        for a, b in rests:
            rest = _mean_pose(pos[a:b + 1], quat[a:b + 1])
            if vertices is not None:
                z = _lowest_z(vertices, rest)
                under = _under(vertices, rest, others)
                # with nothing under it, onto the table; on another object, moved with that
                # object (the same depth error); never into the table. Along the camera ray:
                # the depth error moves objects along the rays (and C1 then finds the hand's
                # own depth error along the rays too)
                centre = None if centres is None else np.median(centres[a:b + 1], axis=0)
                move = (_along_ray(rest[:3], centre, -z) if under is None
                        else dz_of[under].copy())
                if under is not None and under in done:  # in touch with it, as at rest
                    sup = demo.object_names[under]
                    move = move + _seat(np.r_[rest[:3] + move, rest[3:]], centre,
                                        _Pair((defs[name], defs[sup])), poses[a, under])
                if _lowest_z(vertices, rest) + move[2] < 0.0:
                    move = move + _along_ray(rest[:3] + move, centre,
                                             -(_lowest_z(vertices, rest) + move[2]))
                for j in sorted(done):  # out of any object it would sink into (a tool lying
                    # on the table with its handle on a rest: the rotation error tilts it in)
                    if j == k or demo.object_names[j] not in defs:
                        continue
                    pair = _Pair((defs[name], defs[demo.object_names[j]]))
                    here = np.r_[rest[:3] + move, rest[3:]]
                    if pair.gap((here, poses[a, j])) < -2e-4:
                        move = move + _seat(here, centre, pair, poses[a, j])
                if np.any(move != 0.0):
                    rest[:3] += move
                    lifted.append(float(move[2]))
                dz_of.setdefault(k, move)
                est_rest.setdefault(k, rest - np.r_[move, np.zeros(4)])
            rest_poses.append(rest)
        if k == manipulated and len(rests) == 1 and rests[0] != (0, n - 1):
            # one rest (a clip cut mid-motion): the motion takes its correction unchanged
            track = _shift_motion(track, rests[0], rest_poses[0], at_start=rests[0][0] == 0)
        if len(rests) == 2:
            track = _blend_motion(track, rests, rest_poses)
        for (a, b), rest in zip(rests, rest_poses, strict=True):
            track[a:b + 1] = rest
        poses[:, k] = track
        done.add(k)
        info["objects"][name] = {"outlier_frames": int(bad.sum()),
                                 "rests": [[int(a), int(b)] for a, b in rests],
                                 "moved_up_m": [float(v) for v in lifted]}
    out = demo.replace(object_pose=poses).with_history(STAGE_NAME, **info)
    return out, info
