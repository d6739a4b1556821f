"""Monocular-error model: what independent hand and object estimators make of one camera's view.

:func:`monocular_estimate` turns a ground-truth :class:`~v2p_envs.demo.HumanDemo` into a
``synthetic-estimate`` one, standing in for the perception stage (the pipeline picture:
docs/README.md), and :func:`estimate_errors` scores an estimate against its ground truth.

**Error model** (all magnitudes in :class:`NoiseParams`; ``strength`` multiplies every magnitude
and every event rate, jump sizes and event lengths excepted). Camera frame = OpenCV (+z forward,
+x right, +y down) of ``camera_extrinsics`` (world-from-camera), or of the fixed fallback camera
(:func:`v2p_envs.camera.fallback_camera_extrinsics`) when the demo has none.

* *Depth scale and offset, per estimator.* The hand and the object tracker each get a depth-scale
  error ``e`` and a constant camera-frame offset ``o``: camera-frame positions ``c`` become
  ``(1 + e) c + o`` (they slide along their rays). The hand moves rigidly with its wrist; all
  objects share one ``e, o`` (one depth map). Unequal ``e`` make the hand hover beside the object
  or pass through it.
* *Hand.* Per-frame root jitter (camera frame, larger along the ray), wrist-orientation error and
  MANO θ noise (per-demo bias + per-frame jitter); keypoints are recomputed with
  :meth:`HumanHand.forward`, so ``hand_pose`` and ``keypoints`` agree. Without ``hand_pose`` the
  keypoints move rigidly with the wrist and get per-keypoint jitter. β is kept.
* *Objects.* Per-frame pose jitter, slow drift (an Ornstein-Uhlenbeck process), occasional
  *jumps* (a few frames at a wrong pose, then the tracker re-locks: the error snaps back and the
  drift restarts from zero) and *dropped frames* (the last pose is held). Pose errors are applied
  in the world frame, ``q_raw = q_err * q_gt``. Contacts are not observable: ``contact=None``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from v2p_envs import rotations
from v2p_envs.camera import fallback_camera_extrinsics
from v2p_envs.demo import HumanDemo
from v2p_envs.human import HumanHand
from v2p_envs.tasks import manipulated_object_index

FAILURE_THRESHOLD_M = 0.05  # the paper's FR threshold: ADD-S error > 5 cm is a tracking failure
OBJECT_ERROR_KEYS = tuple(
    "object_pos_err_mean_mm object_pos_err_max_mm object_rot_err_mean_rad object_rot_err_max_rad "
    "object_rte_mm object_rre_rad object_failure_rate hand_object_rel_err_mean_mm".split()
)


@dataclass(frozen=True)
class NoiseParams:
    """Error magnitudes at ``strength = 1`` (metres, radians, seconds; per-axis standard
    deviations unless noted; rates per frame and per object). Figures: "TACO table" = the paper's
    Table ``taco_results`` (FoundationPose row: ADD-S 76.98 %, FR 10.52 %, RTE 0.926 cm, RRE
    0.052 rad); "depth table" = its Table ``depth_errors`` (mean size error 0.0488 MeGo2, i.e.
    MoGe-2, and 0.0682 UniDepth, read as fractions although the header says %).

    :param hand_depth_scale_std: hand tracker's depth-scale error ``e_h``. Judgement matched to
        camera-space hand errors of a few cm: ScaleHP (arXiv 2606.25619) reports CS-MPJPE 35.8 mm
        on FreiHAND; 0.06 gives a mean root-depth error of 2.9 cm at 0.6 m.
    :param object_depth_scale_std: object tracker's ``e_o``: depth table, MeGo2 (the paper's
        choice) mean |size error| 0.0488 = std * sqrt(2/pi) for a Gaussian, std = 0.061.
    :param hand_offset_m, object_offset_m: constant camera-frame offset per estimator (judgement).
    :param hand_root_lateral_m, hand_root_depth_m: per-frame wrist jitter across / along the ray
        (judgement: monocular root depth is the noisy direction).
    :param hand_rot_bias_rad, hand_rot_rad: wrist-orientation error, axis-angle, per demo / per
        frame (judgement: with the θ noise they make the root-relative MPJPE ~1 cm, the low end of
        the 1-2 cm usually quoted for monocular trackers; not checked against one paper's table).
    :param finger_bias_rad, finger_jitter_rad: θ noise per component, per demo / per frame,
        calibrated (on the template hand) to a rotation-free, root-relative keypoint error of
        ~6.5 mm, inside published PA-MPJPE (ScaleHP 4.6 mm DexYCB, 5.9 mm HO3Dv3; HandOccNet
        9.1 mm HO3D-v3). How the error splits into bias and jitter is judgement.
    :param keypoint_jitter_m: per-frame keypoint noise when the demo has no ``hand_pose``: the
        same ~6.5 mm mean error (20 noisy keypoints, 1.6 sigma each).
    :param object_jitter_pos_m, object_jitter_rot_rad: per-frame pose jitter. TACO table RTE and
        RRE are mean inter-frame errors, 4/sqrt(pi) = 2.26 sigma for iid jitter; jumps add about
        2 * rate * mean size, so sigma = (RTE - 0.09 cm) / 2.26, (RRE - 0.003 rad) / 2.26.
    :param object_drift_pos_m, object_drift_rot_rad, object_drift_time_s: stationary std and time
        constant of the drift (judgement; adds ~2 % to RTE/RRE).
    :param jump_rate: jump onsets per frame; with lengths ``jump_frames`` (uniform, inclusive,
        mean 7.5 frames) ~4 % of frames are in a jump. Judgement splitting the TACO table's FR
        10.52 %: at a 0.45 m object distance the depth error alone fails ~7 % of frames.
    :param jump_pos_m, jump_rot_rad: uniform ranges of a jump's size; at least the 5 cm FR
        threshold, as a jump is a tracking failure (judgement).
    :param drop_rate, drop_frames: dropped-frame onsets per frame and their lengths (judgement:
        ~2.5 % of frames held; the paper gives no figure).
    """

    hand_depth_scale_std: float = 0.06
    object_depth_scale_std: float = 0.061
    hand_offset_m: float = 0.005
    object_offset_m: float = 0.005
    hand_root_lateral_m: float = 0.002
    hand_root_depth_m: float = 0.006
    hand_rot_bias_rad: float = 0.06
    hand_rot_rad: float = 0.03
    finger_bias_rad: float = 0.12
    finger_jitter_rad: float = 0.06
    keypoint_jitter_m: float = 0.0043
    object_jitter_pos_m: float = 0.0037
    object_jitter_rot_rad: float = 0.0215
    object_drift_pos_m: float = 0.005
    object_drift_rot_rad: float = 0.02
    object_drift_time_s: float = 2.0
    jump_rate: float = 0.0055
    jump_frames: tuple[int, int] = (3, 12)
    jump_pos_m: tuple[float, float] = (0.05, 0.12)
    jump_rot_rad: tuple[float, float] = (0.1, 0.5)
    drop_rate: float = 0.01
    drop_frames: tuple[int, int] = (1, 4)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            values = value if isinstance(value, tuple) else (value,)
            if not all(np.isfinite(v) and v >= 0 for v in values):
                raise ValueError(f"NoiseParams.{f.name} must be finite and >= 0, got {value!r}")
            if isinstance(value, tuple) and (len(value) != 2 or value[0] > value[1]):
                raise ValueError(f"NoiseParams.{f.name} must be a range (lo, hi), got {value!r}")
        if self.jump_frames[0] < 1 or self.drop_frames[0] < 1:
            raise ValueError("jump_frames and drop_frames must be at least 1 frame long")
        if self.object_drift_time_s <= 0:
            raise ValueError("NoiseParams.object_drift_time_s must be > 0")


def _camera(demo: HumanDemo) -> tuple[np.ndarray, np.ndarray, str]:
    """Per-frame camera rotation (T, 3, 3), position (T, 3) in the world, and which camera."""
    if demo.camera_extrinsics is not None:
        ext, kind = demo.camera_extrinsics, "extrinsics"
    else:
        ext, kind = np.broadcast_to(fallback_camera_extrinsics(), (demo.n_frames, 4, 4)), "fallback"
    return ext[:, :3, :3], ext[:, :3, 3], kind


def _along_rays(
    p: np.ndarray,
    rot: np.ndarray,
    pos: np.ndarray,
    e: float,
    o: np.ndarray,
    jitter_cam: np.ndarray | float = 0.0,
) -> np.ndarray:
    """World points p (T, ..., 3) with camera-frame positions c moved to (1 + e) c + o + jitter."""
    extra = (1,) * (p.ndim - 2)
    r, t = rot.reshape(rot.shape[:1] + extra + (3, 3)), pos.reshape(pos.shape[:1] + extra + (3,))
    cam = np.einsum("...ji,...j->...i", r, p - t)
    cam = (1.0 + e) * cam + o + jitter_cam
    return np.einsum("...ij,...j->...i", r, cam) + t


def _events(u: np.ndarray, lengths: np.ndarray, rate: float) -> np.ndarray:
    """Boolean (T,) mask of events starting where ``u < rate`` (never at frame 0, never inside
    another event) and lasting ``lengths[t]`` frames."""
    mask = np.zeros(u.shape, dtype=bool)
    t = 1
    while t < u.size:
        if u[t] < rate:
            mask[t : t + lengths[t]] = True
            t += int(lengths[t])
        else:
            t += 1
    return mask


def _intervals(mask: np.ndarray) -> list[list[int]]:
    """[start, stop) frame intervals of the True runs of a boolean (T,) mask."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return [[int(a), int(b)] for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _random_directions(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    v = rng.standard_normal(shape + (3,))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _object_track(
    gt_pose: np.ndarray, rng: np.random.Generator, s: float, p: NoiseParams, fps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tracker errors for one object's (T, 7) pose after the depth error: (raw pose, jump mask,
    drop mask). Draws a fixed set of variates whatever ``s`` is, so the errors scale with it."""
    n = gt_pose.shape[0]
    jitter_sd = np.repeat([p.object_jitter_pos_m, p.object_jitter_rot_rad], 3)
    jitter = rng.standard_normal((n, 6)) * jitter_sd
    drift_noise = rng.standard_normal((n, 6))
    jump_u, drop_u = rng.random(n), rng.random(n)
    jump_len = rng.integers(p.jump_frames[0], p.jump_frames[1] + 1, n)
    drop_len = rng.integers(p.drop_frames[0], p.drop_frames[1] + 1, n)
    jump_pos = _random_directions(rng, (n,)) * rng.uniform(*p.jump_pos_m, (n, 1))
    jump_rot = _random_directions(rng, (n,)) * rng.uniform(*p.jump_rot_rad, (n, 1))

    jumps = _events(jump_u, jump_len, min(1.0, s * p.jump_rate))
    drops = _events(drop_u, drop_len, min(1.0, s * p.drop_rate))
    # Drift: OU process x_{k+1} = a x_k + sqrt(1 - a^2) sigma n_k from 0, restarted at re-locks.
    a = math.exp(-1.0 / (fps * p.object_drift_time_s))
    sigma = s * np.array([p.object_drift_pos_m] * 3 + [p.object_drift_rot_rad] * 3)
    drift, step = np.zeros((n, 6)), math.sqrt(1 - a * a) * sigma * drift_noise
    for k in range(1, n):
        relock = jumps[k - 1] and not jumps[k]
        drift[k] = 0.0 if relock else a * drift[k - 1] + step[k]
    # A jump holds the pose error drawn at its first frame for the whole event.
    onset = np.maximum.accumulate(np.where(jumps & ~np.roll(jumps, 1), np.arange(n), 0))
    err = s * jitter + drift
    err[jumps, :3] += jump_pos[onset[jumps]]
    q_err = rotations.axis_angle_to_quat(err[:, 3:])
    q_jump = rotations.axis_angle_to_quat(np.where(jumps[:, None], jump_rot[onset], 0.0))
    quat = rotations.quat_multiply(rotations.quat_multiply(q_err, q_jump), gt_pose[:, 3:])
    raw = np.concatenate([gt_pose[:, :3] + err[:, :3], rotations.quat_normalize(quat)], axis=1)
    held = np.maximum.accumulate(np.where(drops, 0, np.arange(n)))  # last frame not dropped
    return raw[held], jumps, drops


def monocular_estimate(
    gt: HumanDemo,
    rng: np.random.Generator | int,
    strength: float = 1.0,
    params: NoiseParams | None = None,
    *,
    hand: HumanHand | None = None,
) -> HumanDemo:
    """What a monocular hand tracker and object tracker would report for ``gt``.

    :param gt: ground-truth demo (world frame).
    :param rng: the only source of randomness (an int is used as a seed and recorded as such).
    :param strength: multiplies every error magnitude and every event rate (>= 0); 0 returns the
        ground-truth arrays exactly (with ``source``, ``contact`` and ``history`` changed).
    :param params: error magnitudes, :class:`NoiseParams` by default.
    :param hand: FK model for the noisy θ (default: ``HumanHand(gt.side)``).
    :returns: the estimate, ``source="synthetic-estimate"``, ``contact=None``, with a history
        stage ``monocular_estimate`` holding the seed or generator state, strength, params and
        the realised errors (depth-scale errors, camera-frame offsets in metres, and per object,
        in ``object_names`` order, the [start, stop) frame intervals of jumps and drops).
    """
    if not (np.isfinite(strength) and strength >= 0):
        raise ValueError(f"strength must be finite and >= 0, got {strength!r}")
    params = params or NoiseParams()
    is_seed = isinstance(rng, int | np.integer)
    seed_info: dict[str, Any] = {"seed": int(rng)} if is_seed else {}  # type: ignore[arg-type]
    rng = np.random.default_rng(rng) if is_seed else rng  # type: ignore[arg-type]
    seed_info = seed_info or {"rng_state": rng.bit_generator.state}
    s, p, n = float(strength), params, gt.n_frames
    rot, pos, camera = _camera(gt)

    # Per-estimator depth scale and offset (drawn first, so they do not depend on T or n_obj).
    e_hand, e_obj = rng.standard_normal(2) * [p.hand_depth_scale_std, p.object_depth_scale_std]
    o_hand = rng.standard_normal(3) * p.hand_offset_m
    o_obj = rng.standard_normal(3) * p.object_offset_m
    e_hand, e_obj, o_hand, o_obj = s * e_hand, s * e_obj, s * o_hand, s * o_obj

    # Hand: root along the rays plus jitter, orientation jitter, θ bias + jitter, FK.
    root_sd = [p.hand_root_lateral_m, p.hand_root_lateral_m, p.hand_root_depth_m]
    root_jitter = s * rng.standard_normal((n, 3)) * root_sd
    q_rot = p.hand_rot_bias_rad * rng.standard_normal((1, 3))
    q_rot = rotations.axis_angle_to_quat(s * (q_rot + p.hand_rot_rad * rng.standard_normal((n, 3))))
    theta_noise = p.finger_bias_rad * rng.standard_normal((1, 15, 3))
    theta_noise = s * (theta_noise + p.finger_jitter_rad * rng.standard_normal((n, 15, 3)))
    kp_jitter = s * p.keypoint_jitter_m * rng.standard_normal((n, 21, 3))
    wrist_pos = _along_rays(gt.wrist_pos, rot, pos, e_hand, o_hand, root_jitter)
    wrist_quat = rotations.quat_normalize(rotations.quat_multiply(q_rot, gt.wrist_quat))
    hand_pose = None if gt.hand_pose is None else gt.hand_pose + theta_noise
    if hand_pose is not None and s > 0:
        hand = hand or HumanHand(gt.side)  # type: ignore[arg-type]
        keypoints = np.asarray(hand.forward(hand_pose, gt.hand_shape, wrist_quat, wrist_pos))
    else:
        rel = gt.keypoints - gt.wrist_pos[:, None]
        keypoints = wrist_pos[:, None] + rotations.quat_rotate(q_rot[:, None], rel) + kp_jitter
        keypoints[:, 0] = wrist_pos

    # Objects: shared depth error, then one tracker per object.
    obj = _along_rays(gt.object_pose[..., :3], rot, pos, e_obj, o_obj)
    object_pose = np.array(gt.object_pose)
    jumps, drops = [], []
    for j in range(gt.n_objects):
        start = np.concatenate([obj[:, j], gt.object_pose[:, j, 3:]], axis=1)
        object_pose[:, j], jump_mask, drop_mask = _object_track(start, rng, s, p, gt.fps)
        jumps.append(_intervals(jump_mask))
        drops.append(_intervals(drop_mask))

    if s == 0.0:  # exact ground truth (FK and frame changes would add rounding)
        wrist_pos, wrist_quat, hand_pose = gt.wrist_pos, gt.wrist_quat, gt.hand_pose
        keypoints, object_pose = gt.keypoints, gt.object_pose
    realised = {
        "depth_scale_error": {"hand": float(e_hand), "object": float(e_obj)},
        "offset_cam_m": {"hand": o_hand.tolist(), "object": o_obj.tolist()},
        "jump_intervals": jumps,
        "drop_intervals": drops,
        "camera": camera,
    }
    arrays = {"wrist_pos": wrist_pos, "wrist_quat": wrist_quat, "hand_pose": hand_pose}
    arrays |= {"keypoints": keypoints, "object_pose": object_pose}
    out = gt.replace(source="synthetic-estimate", contact=None, **arrays)
    params_json = {
        k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(p).items()
    }
    entry = {**seed_info, "strength": s, "params": params_json, "realised": realised}
    return out.with_history("monocular_estimate", **entry)


def _inter_frame(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Relative motion T_k^-1 T_k+1 of (T, n, 7) poses: translations (T-1, n, 3), quats."""
    q_inv = rotations.quat_conjugate(pose[:-1, :, 3:])
    dt = rotations.quat_rotate(q_inv, pose[1:, :, :3] - pose[:-1, :, :3])
    return dt, rotations.quat_multiply(q_inv, pose[1:, :, 3:])


def estimate_errors(
    raw: HumanDemo, gt: HumanDemo, *, failure_threshold_m: float = FAILURE_THRESHOLD_M
) -> dict[str, float]:
    """Per-demo error figures of an estimate against its ground truth (same frames, objects).

    Keys (mm = millimetres, rad = radians; means over frames, and objects where there are any):
    ``hand_root_err_mean_mm`` / ``_max_mm`` wrist position; ``mpjpe_mm`` 21 keypoints, world;
    ``rr_mpjpe_mm`` the same after subtracting each wrist (root-relative);
    ``object_pos_err_mean_mm`` / ``_max_mm``; ``object_rot_err_mean_rad`` / ``_max_rad`` geodesic
    angle; ``object_rte_mm``, ``object_rre_rad``: the TACO inter-frame relative errors, from
    (ΔT)^-1 ΔT̂ with ΔT = T_k^-1 T_k+1;
    ``object_failure_rate``: fraction of object-frames whose ADD-S-like error, the object-origin
    position error, exceeds ``failure_threshold_m`` (5 cm as the paper's FR; ADD-S of a pure
    translation t is at most |t|, and ADD-S barely sees rotation errors of compact, near-symmetric
    objects); ``hand_object_rel_err_mean_mm``: the wrist expressed in the manipulated object's
    frame (:func:`manipulated_object_index`), estimate vs GT. Object figures are NaN
    for a demo without objects.
    """
    if raw.n_frames != gt.n_frames or raw.object_names != gt.object_names:
        raise ValueError(
            f"raw and gt differ: {raw.n_frames} vs {gt.n_frames} frames, "
            f"objects {raw.object_names} vs {gt.object_names}"
        )
    mm = 1000.0
    root = np.linalg.norm(raw.wrist_pos - gt.wrist_pos, axis=-1)
    kp = np.linalg.norm(raw.keypoints - gt.keypoints, axis=-1)
    rel = (raw.keypoints - raw.wrist_pos[:, None]) - (gt.keypoints - gt.wrist_pos[:, None])
    out = {
        "hand_root_err_mean_mm": mm * float(root.mean()),
        "hand_root_err_max_mm": mm * float(root.max()),
        "mpjpe_mm": mm * float(kp.mean()),
        "rr_mpjpe_mm": mm * float(np.linalg.norm(rel, axis=-1).mean()),
    }
    if gt.n_objects == 0:
        return out | dict.fromkeys(OBJECT_ERROR_KEYS, math.nan)
    pr, pg = raw.object_pose, gt.object_pose
    pos = np.linalg.norm(pr[..., :3] - pg[..., :3], axis=-1)
    ang = rotations.geodesic_angle(pr[..., 3:], pg[..., 3:])
    out |= {
        "object_pos_err_mean_mm": mm * float(pos.mean()),
        "object_pos_err_max_mm": mm * float(pos.max()),
        "object_rot_err_mean_rad": float(ang.mean()),
        "object_rot_err_max_rad": float(ang.max()),
        "object_failure_rate": float((pos > failure_threshold_m).mean()),
    }
    if gt.n_frames > 1:
        (dt_r, dq_r), (dt_g, dq_g) = _inter_frame(pr), _inter_frame(pg)
        inv_g = rotations.quat_conjugate(dq_g)
        rte = np.linalg.norm(rotations.quat_rotate(inv_g, dt_r - dt_g), axis=-1)
        out["object_rte_mm"] = mm * float(rte.mean())
        out["object_rre_rad"] = float(rotations.geodesic_angle(dq_g, dq_r).mean())
    else:
        out["object_rte_mm"] = out["object_rre_rad"] = 0.0
    idx = manipulated_object_index(gt)[:, None]  # (T, 1)
    frames = np.arange(gt.n_frames)[:, None]

    def wrist_in_object(demo: HumanDemo) -> np.ndarray:
        o = demo.object_pose[frames, idx][:, 0]
        return rotations.quat_rotate(rotations.quat_conjugate(o[:, 3:]), demo.wrist_pos - o[:, :3])

    rel_err = np.linalg.norm(wrist_in_object(raw) - wrist_in_object(gt), axis=-1)
    out["hand_object_rel_err_mean_mm"] = mm * float(rel_err.mean())
    return out
