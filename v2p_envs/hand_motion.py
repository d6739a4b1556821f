"""Natural human hand motions (MANO θ trajectories) and what a monocular hand detector reports.

**Pose parameters.** A hand pose is 21 anatomical angles (``DOF_NAMES``, radians, ranges
``DOF_RANGES``) mapped linearly to MANO axis-angle θ (15, 3) by :func:`pose_from_params`. The axes
come from the shipped template in MANO's right-hand canonical frame (fingers along -x, palm facing
-y, thumb towards +z): a finger's flexion axis is ``unit(d × -y)`` with ``d`` its rest MCP -> tip
direction, so a positive angle curls it towards the palm (checked: the index tip moves to -y);
MCP abduction is about +y (positive = towards the thumb). The thumb CMC has palmar abduction about
``unit(d_t × -y)`` (tip towards the palm), radial abduction about ``d_t × that`` (positive = away
from the index) and a roll about ``d_t``; its MCP and IP flex about the axis that bends the thumb
half-way between the palm normal and the fingers. All axes of one joint are orthonormal, so
:func:`params_from_pose` inverts the map exactly. Left hands use the mirrored pose.

**Motion.** Key poses are blends of five grasp synergies (``SYNERGIES``: open, power, pinch,
tripod, point), with small random deviations (DIP following 2/3 of the PIP's), kept only if
fingertips stay on the palm side of the palm, the thumb keeps clear of the finger bones and
neighbouring tips stay apart. Key poses are joined by minimum-jerk profiles with holds, plus a
slow sinusoidal tremor; the wrist drifts smoothly (sums of low-frequency sinusoids) about a pose
with the palm facing down (world -z) and the fingers along world +x, 15 cm above the table.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from v2p_envs import rotations
from v2p_envs.demo import HumanDemo
from v2p_envs.human import FINGER_KEYPOINTS, HumanHand, mirror_hand_pose, mirror_points

FINGERS4 = ("index", "middle", "ring", "little")
DOF_NAMES = tuple(
    f"{f}_{j}" for f in FINGERS4 for j in ("mcp_flex", "mcp_abd", "pip_flex", "dip_flex")
) + ("thumb_cmc_palmar", "thumb_cmc_radial", "thumb_cmc_roll", "thumb_mcp_flex", "thumb_ip_flex")
_FINGER_RANGE = [(-0.25, 1.45), (-0.3, 0.3), (0.0, 1.7), (0.0, 1.15)]
DOF_RANGES = np.array(_FINGER_RANGE * 4 + [(-0.2, 1.0), (-0.8, 0.5), (-0.4, 0.6), (-0.25, 0.9),
                                           (-0.25, 1.2)])  # (21, 2) rad
_MANO_ROW = {"index": 0, "middle": 1, "little": 2, "ring": 3, "thumb": 4}  # MANO chain per finger


def _finger(mcp: float, abd: float, pip: float, dip: float) -> list[float]:
    return [mcp, abd, pip, dip]


# Grasp synergies as DOF vectors; pinch/tripod/power thumbs were solved once on the template so
# that the thumb tip meets the index tip (1.2 cm apart), the index-middle pair, or wraps the
# index/middle middle phalanges.
SYNERGIES: dict[str, np.ndarray] = {
    "open": np.array(_finger(0.1, 0.08, 0.15, 0.1) + _finger(0.1, 0.0, 0.15, 0.1)
                     + _finger(0.12, -0.05, 0.15, 0.1) + _finger(0.15, -0.12, 0.15, 0.1)
                     + [0.1, 0.0, 0.0, 0.1, 0.1]),
    "power": np.array(_finger(1.05, 0.05, 1.2, 0.75) + _finger(1.1, 0.0, 1.25, 0.8)
                      + _finger(1.15, -0.05, 1.25, 0.8) + _finger(1.2, -0.1, 1.2, 0.75)
                      + [0.22, -0.47, -0.09, 0.36, 0.43]),
    "pinch": np.array(_finger(0.8, 0.05, 1.0, 0.6) + _finger(0.4, 0.0, 0.5, 0.3)
                      + _finger(0.45, 0.0, 0.55, 0.35) + _finger(0.5, 0.0, 0.6, 0.35)
                      + [0.36, -0.24, 0.04, 0.41, 0.40]),
    "tripod": np.array(_finger(0.8, 0.05, 1.0, 0.6) + _finger(0.8, -0.05, 1.0, 0.6)
                       + _finger(0.45, 0.0, 0.55, 0.35) + _finger(0.5, 0.0, 0.6, 0.35)
                       + [0.36, -0.36, -0.07, 0.43, 0.40]),
    "point": np.array(_finger(0.0, 0.05, 0.05, 0.05) + _finger(1.2, 0.0, 1.3, 0.8)
                      + _finger(1.2, -0.05, 1.3, 0.8) + _finger(1.2, -0.1, 1.25, 0.75)
                      + [0.3, -0.4, 0.0, 0.4, 0.45]),
}
GRASPS = ("power", "pinch", "tripod")
# Palm-facing-down, fingers along world +x: columns = world images of canonical x, y, z.
WRIST_BASE_ROT = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
WRIST_BASE_POS_M = np.array([0.0, 0.0, 0.15])
PALM_SKIN_M = 0.012  # palm surface below the joint centres (canonical -y), metres
THUMB_CLEARANCE_M = 0.008  # thumb tip/IP to finger bone segments, metres
TIP_SPACING_M = 0.010  # neighbouring fingertips, metres
_TREMOR_RAD = 0.02
_CUSHION_M = 0.004


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _axes() -> np.ndarray:
    """(21, 3) right-hand axis (canonical frame) of each DOF, from the template's rest pose."""
    rest = np.asarray(HumanHand("right", use_env=False).rest_keypoints(), dtype=float)
    palm_out, up = np.array([0.0, -1.0, 0.0]), np.array([0.0, 1.0, 0.0])
    axes = []
    for f in FINGERS4:
        k = FINGER_KEYPOINTS[f]
        flex = _unit(np.cross(_unit(rest[k[3]] - rest[k[0]]), palm_out))
        axes += [flex, up, flex, flex]
    d_t = _unit(rest[4] - rest[1])
    palmar = _unit(np.cross(d_t, palm_out))
    radial = np.cross(d_t, palmar)
    towards_fingers = _unit(np.cross(up, d_t))
    towards_fingers *= -np.sign(towards_fingers[2])  # fingers lie on the -z side of the thumb
    bend = _unit(np.cross(d_t, _unit(palm_out + towards_fingers)))
    return np.array(axes + [palmar, radial, d_t, bend, bend])


_AXES = _axes()
# (joint row in MANO's 15, DOF index) of every DOF; thumb rows 12-14
_JOINT_OF_DOF = np.array(
    [3 * _MANO_ROW[f] + j for f in FINGERS4 for j in (0, 0, 1, 2)] + [12, 12, 12, 13, 14]
)


def pose_from_params(params: np.ndarray, side: Literal["right", "left"] = "right") -> np.ndarray:
    """MANO axis-angle θ (..., 15, 3) from DOF angles (..., 21), radians (flat-hand relative)."""
    params = np.asarray(params, dtype=float)
    pose = np.zeros(params.shape[:-1] + (15, 3))
    for dof, joint in enumerate(_JOINT_OF_DOF):
        pose[..., joint, :] += params[..., dof, None] * _AXES[dof]
    return mirror_hand_pose(pose) if side == "left" else pose


def params_from_pose(hand_pose: np.ndarray, side: Literal["right", "left"] = "right") -> np.ndarray:
    """DOF angles (..., 21) of θ (..., 15, 3): its projections on the DOF axes (the exact inverse
    of :func:`pose_from_params` on its image)."""
    pose = np.asarray(hand_pose, dtype=float)
    pose = mirror_hand_pose(pose) if side == "left" else pose
    return np.einsum("...dc,dc->...d", pose[..., _JOINT_OF_DOF, :], _AXES)


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (...,) of points p (..., 3) to segments a-b (..., 3)."""
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    return np.linalg.norm(p - a - t[..., None] * ab, axis=-1)


def plausibility(local_kp: np.ndarray) -> dict[str, np.ndarray]:
    """Self-intersection margins (metres, (...,) each; >= 0 is plausible) of right-hand keypoints
    (..., 21, 3) in MANO's canonical frame relative to the wrist.

    ``palm``: how far tips and DIPs over the palm (between wrist and knuckles) stay on the palm
    side of its skin; ``thumb``: thumb tip/IP clearance of the finger bones beyond
    ``THUMB_CLEARANCE_M``; ``spacing``: neighbouring fingertip distance beyond ``TIP_SPACING_M``.
    """
    kp = np.asarray(local_kp, dtype=float)
    pts = kp[..., [4, 7, 8, 11, 12, 15, 16, 19, 20], :]
    over = (pts[..., 0] > -0.085) & (pts[..., 0] < 0.0) & (np.abs(pts[..., 2] + 0.01) < 0.04)
    palm = np.where(over, -PALM_SKIN_M - pts[..., 1], np.inf).min(-1)
    bones = [(k[i], k[i + 1]) for f in FINGERS4 for k in [FINGER_KEYPOINTS[f]] for i in range(3)]
    a, b = kp[..., [s for s, _ in bones], :], kp[..., [e for _, e in bones], :]
    thumb = np.minimum(*(_seg_dist(kp[..., [j], :], a, b).min(-1) for j in (3, 4)))
    thumb = thumb - THUMB_CLEARANCE_M
    tips = kp[..., [8, 12, 16, 20], :]
    spacing = np.linalg.norm(np.diff(tips, axis=-2), axis=-1).min(-1) - TIP_SPACING_M
    return {"palm": palm, "thumb": thumb, "spacing": spacing}


def _margin(hand: HumanHand, params: np.ndarray) -> float:
    """Smallest plausibility margin (metres) over poses (..., 21); key poses and the blends
    between them keep ``_CUSHION_M`` of it, room for the tremor."""
    margins = plausibility(hand.forward(pose_from_params(params)))
    return min(float(np.min(m)) for m in margins.values())


_THUMB_AWAY = np.array([0.8, 0.0, 0.2, 0.0, 0.0])  # abducted off the palm, extended


def _via_poses(hand: HumanHand, a: np.ndarray, b: np.ndarray) -> list[np.ndarray]:
    """Poses to insert between key poses a and b so that no blend on the way intersects (e.g. a
    thumb moving from a power grasp to a pinch goes round the fingers, not through them): the
    first clear path of: direct; one via (fingers half-way, at a's or at b's pose, the thumb open
    or abducted away from the palm); two vias (the thumb moves away, the fingers move, the thumb
    comes back); else the path with the largest smallest margin."""
    tau = np.linspace(0.0, 1.0, 11)[:, None]

    def worst(path: list[np.ndarray]) -> float:
        legs = zip(path[:-1], path[1:], strict=True)
        return min(_margin(hand, p + tau * (q - p)) for p, q in legs)

    def with_thumb(fingers: np.ndarray, thumb: np.ndarray) -> np.ndarray:
        return np.r_[fingers[:16], thumb]

    thumbs = (SYNERGIES["open"][16:], _THUMB_AWAY)
    candidates: list[list[np.ndarray]] = [[]]
    candidates += [[with_thumb(f, t)] for t in thumbs for f in (0.5 * (a + b), b, a)]
    candidates += [[with_thumb(a, t), with_thumb(b, t)] for t in thumbs]
    best, best_margin = candidates[-1], -np.inf
    for vias in candidates:
        margin = worst([a, *vias, b])
        if margin >= _CUSHION_M:
            return vias
        if margin > best_margin:
            best, best_margin = vias, margin
    return best


def _key_pose(rng: np.random.Generator, hand: HumanHand, names: tuple[str, ...],
              deviation_rad: float) -> np.ndarray:
    """A plausible blend of two synergies (the first drawn from ``names``) with deviations."""
    lo, hi = DOF_RANGES[:, 0] + _TREMOR_RAD, DOF_RANGES[:, 1] - _TREMOR_RAD
    main = SYNERGIES[names[rng.integers(len(names))]]
    for _ in range(20):
        other = SYNERGIES[list(SYNERGIES)[rng.integers(len(SYNERGIES))]]
        mix = (1.0 - 0.35 * rng.random()) * main + 0.35 * rng.random() * other
        amount = rng.uniform(0.6, 1.0) if main is not SYNERGIES["open"] else 1.0
        params = SYNERGIES["open"] + amount * (mix - SYNERGIES["open"])
        dev = rng.normal(0.0, deviation_rad, len(DOF_NAMES))
        dev[3:16:4] = 0.67 * dev[2:16:4] + 0.3 * dev[3:16:4]  # DIP follows the PIP
        dev[1:16:4] *= 0.4  # little abduction
        params = np.clip(params + dev, lo, hi)
        if _margin(hand, params) >= _CUSHION_M:
            return params
    return np.clip(main, lo, hi)


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile 10τ³ - 15τ⁴ + 6τ⁵ on τ in [0, 1] (clipped)."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def _interpolate(times: np.ndarray, keys: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Minimum-jerk interpolation of keys (K, D) at increasing ``times`` (K,), sampled at t."""
    seg = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    tau = (t - times[seg]) / (times[seg + 1] - times[seg])
    s = min_jerk(tau)[:, None]
    return keys[seg] + s * (keys[seg + 1] - keys[seg])


def _sinusoids(rng: np.random.Generator, t: np.ndarray, dims: int, amp: np.ndarray,
               freq_hz: tuple[float, float]) -> np.ndarray:
    """Smooth (T, dims) signal, |x| <= amp: three random sinusoids per dimension."""
    f = rng.uniform(*freq_hz, size=(3, dims))
    phase = rng.uniform(0.0, 2 * np.pi, size=(3, dims))
    w = rng.dirichlet(np.ones(3), size=dims).T  # (3, dims), sums to 1 -> |x| <= amp
    return amp * (w[None] * np.sin(2 * np.pi * f[None] * t[:, None, None] + phase[None])).sum(1)


def _schedule(rng: np.random.Generator, hand: HumanHand, kind: str, duration_s: float,
              deviation_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Key times (K,), key poses (K, 21) and key wrist heights (K,) covering ``duration_s``."""
    times, keys, heights = [0.0], [_key_pose(rng, hand, ("open",), deviation_rad)], [0.0]
    step = 0
    while times[-1] < duration_s:
        if kind == "grasp":  # open -> preshape -> grasp -> hold (lift) -> release
            phase = step % 4
            if phase == 0:
                grasp = GRASPS[rng.integers(len(GRASPS))]
                pose = SYNERGIES["open"] + 0.45 * (SYNERGIES[grasp] - SYNERGIES["open"])
                pose, height = np.clip(pose, *DOF_RANGES.T), -0.04
            elif phase == 1:
                pose, height = _key_pose(rng, hand, (grasp,), 0.5 * deviation_rad), -0.05
            elif phase == 2:
                pose, height = keys[-1], 0.02  # hold while lifting
            else:
                pose, height = _key_pose(rng, hand, ("open",), deviation_rad), 0.0
            move = rng.uniform(0.7, 1.3)
        else:
            pose, height = _key_pose(rng, hand, tuple(SYNERGIES), deviation_rad), 0.0
            move = rng.uniform(0.6, 1.4)
        for via in _via_poses(hand, keys[-1], pose):
            times.append(times[-1] + max(0.7 * move, 0.5))
            keys.append(via)
            heights.append(0.5 * (heights[-1] + height))
        hold = rng.uniform(0.1, 0.8)
        times += [times[-1] + move, times[-1] + move + hold]
        keys += [pose, pose]
        heights += [height, height]
        step += 1
    return np.array(times), np.array(keys), np.array(heights)


def random_hand_motion(
    n_frames: int,
    fps: float = 30.0,
    *,
    rng: np.random.Generator,
    side: Literal["right", "left"] = "right",
    kind: Literal["free", "grasp"] = "free",
    hand_shape: np.ndarray | None = None,
    deviation_rad: float = 0.08,
    wrist_travel_m: tuple[float, float, float] = (0.08, 0.08, 0.04),
    wrist_turn_rad: tuple[float, float, float] = (0.35, 0.35, 0.5),
) -> HumanDemo:
    """A hand-only ground-truth HumanDemo (task '', source 'synthetic-gt') of natural motion.

    :param n_frames: frames T; ``fps``: frames per second.
    :param rng: the only source of randomness (same generator state, same demo).
    :param kind: "free" wanders between synergy blends; "grasp" cycles open -> preshape ->
        grasp (power / pinch / tripod) -> hold while lifting -> release, the wrist descending
        5 cm to grasp and rising 2 cm above its start while holding.
    :param hand_shape: MANO β (10,); zeros by default.
    :param deviation_rad: std of the per-DOF deviation of key poses from their synergy blend.
    :param wrist_travel_m: wrist position drift amplitude per world axis (metres).
    :param wrist_turn_rad: wrist rotation-vector drift amplitude per world axis (radians).
    :returns: a HumanDemo with ``hand_pose`` (T, 15, 3) inside :data:`DOF_RANGES` (via
        :func:`params_from_pose`), world keypoints from :meth:`HumanHand.forward`.
    """
    if n_frames < 1 or fps <= 0:
        raise ValueError(f"need n_frames >= 1 and fps > 0, got {n_frames}, {fps}")
    if kind not in ("free", "grasp"):
        raise ValueError(f"kind must be 'free' or 'grasp', got {kind!r}")
    right = HumanHand("right", use_env=False)
    t = np.arange(n_frames) / fps
    times, keys, heights = _schedule(rng, right, kind, float(t[-1]) + 1e-6, deviation_rad)
    params = _interpolate(times, keys, t)
    params += _sinusoids(rng, t, len(DOF_NAMES), np.full(len(DOF_NAMES), _TREMOR_RAD), (0.2, 1.0))
    hand_pose = pose_from_params(params)
    pos = WRIST_BASE_POS_M + _sinusoids(rng, t, 3, np.asarray(wrist_travel_m), (0.05, 0.3))
    pos[:, 2] += _interpolate(times, heights[:, None], t)[:, 0]
    turn = _sinusoids(rng, t, 3, np.asarray(wrist_turn_rad), (0.05, 0.3))
    rot = rotations.axis_angle_to_matrix(turn) @ WRIST_BASE_ROT
    if side == "left":
        m = np.diag([-1.0, 1.0, 1.0])
        hand_pose, rot, pos = mirror_hand_pose(hand_pose), m @ rot @ m, mirror_points(pos)
    beta = np.zeros(10) if hand_shape is None else np.asarray(hand_shape, dtype=float)
    keypoints = HumanHand(side, use_env=False).forward(hand_pose, beta, rot, pos)
    return HumanDemo(
        task="", fps=fps, wrist_pos=pos, wrist_quat=rotations.matrix_to_quat(rot),
        keypoints=keypoints, hand_shape=beta, hand_pose=hand_pose, side=side, source="synthetic-gt",
        history=({"stage": "synth.random_hand_motion", "kind": kind, "n_frames": n_frames,
                  "fps": fps, "deviation_rad": deviation_rad},),
    )


@dataclass(frozen=True)
class DetectorTrack:
    """Output of :func:`detector_track`; ``np.asarray(track)`` gives ``keypoints``.

    ``keypoints (T, 21, 3)`` metres; ``glitch_frames`` sorted frame indices with glitches;
    ``glitch_points`` (T, 21) which keypoints jumped; ``noise_mm`` per-axis jitter std.
    """

    keypoints: np.ndarray
    glitch_frames: np.ndarray
    glitch_points: np.ndarray
    noise_mm: float
    wrist_centred: bool
    meta: dict[str, object] = field(default_factory=dict)

    def __array__(self, dtype: object = None, copy: object = None) -> np.ndarray:
        return self.keypoints if dtype is None else self.keypoints.astype(dtype)

    @property
    def glitch_mask(self) -> np.ndarray:
        mask = np.zeros(len(self.keypoints), dtype=bool)
        mask[self.glitch_frames] = True
        return mask


def detector_track(
    demo: HumanDemo,
    rng: np.random.Generator,
    noise_mm: float = 3.0,
    glitch_rate: float = 0.01,
    glitch_size_m: tuple[float, float] = (0.06, 0.08),
    wrist_centred: bool = True,
    double_glitch_prob: float = 0.25,
) -> DetectorTrack:
    """What a monocular 3D hand detector reports for ``demo``: noisy keypoints with glitches.

    Frame: with ``wrist_centred`` (the usual root-relative detector output) the keypoints are
    ``keypoints - wrist`` in camera-aligned axes, which here are the world axes: the wrist is
    exactly the origin and the hand's orientation is only in the keypoint geometry. Otherwise
    world keypoints, the wrist jittering too. Jitter: isotropic Gaussian, ``noise_mm`` std per
    axis, independent per keypoint and frame (the wrist excluded when centred). Glitches:
    ``round(glitch_rate * T)`` glitch frames in events of one frame (two with
    ``double_glitch_prob``) at least 4 frames apart, each moving 3-8 random keypoints (never the
    centred wrist) along one random direction by sizes drawn from ``glitch_size_m`` (metres).
    """
    kp = np.array(demo.keypoints, dtype=float)
    n = len(kp)
    if wrist_centred:
        kp = kp - kp[:, :1]
    first = 1 if wrist_centred else 0
    noise = rng.normal(0.0, noise_mm * 1e-3, size=kp.shape)
    noise[:, :first] = 0.0
    out = kp + noise
    want = int(round(glitch_rate * n))
    frames: list[int] = []
    points = np.zeros((n, 21), dtype=bool)
    taken = np.zeros(n + 8, dtype=bool)
    for _ in range(100 * max(want, 1)):
        if len(frames) >= want:
            break
        start = int(rng.integers(2, max(n - 3, 3)))
        length = 2 if (want - len(frames) >= 2 and rng.random() < double_glitch_prob) else 1
        if start + length > n or taken[max(start - 4, 0) : start + length + 4].any():
            continue
        taken[start : start + length] = True
        idx = rng.choice(np.arange(first, 21), size=int(rng.integers(3, 9)), replace=False)
        direction = _unit(rng.normal(size=3))
        size = rng.uniform(*glitch_size_m, size=len(idx))
        for f in range(start, start + length):
            out[f, idx] += size[:, None] * direction
            points[f, idx] = True
            frames.append(f)
    return DetectorTrack(
        keypoints=out, glitch_frames=np.array(sorted(frames), dtype=int), glitch_points=points,
        noise_mm=float(noise_mm), wrist_centred=wrist_centred,
        meta={"glitch_rate": glitch_rate, "glitch_size_m": tuple(glitch_size_m)},
    )
