"""The camera rigs of the synthetic monocular videos: pinhole intrinsics and per-frame extrinsics.

**Conventions.** ``K`` (3, 3) is a pinhole matrix in pixels with square pixels; pixel *centres*
sit at integer coordinates (OpenCV), so pixel ``[v, u]`` of an image covers ``u - 0.5 .. u + 0.5``
and the principal point of a centred camera is ``((W - 1) / 2, (H - 1) / 2)``. Extrinsics are
**world-from-camera** 4x4 matrices in the **OpenCV camera convention**: +z forward (the optical
axis), +x right, +y down. A world point ``p`` has camera coordinates ``R^T (p - t)`` and pixel
``K @ (x/z, y/z, 1)``; ``z`` is the metric depth that :mod:`v2p_envs.synth.video` stores.

**MuJoCo.** A MuJoCo camera looks along its -z axis with +y up (+x right), so the MuJoCo camera
frame is the OpenCV one turned 180 degrees about x: ``R_world_mj = R_world_cv @ diag(1, -1, -1)``
(:func:`mujoco_camera_pose`), same position. MuJoCo's ``fovy`` is the vertical field of view; its
principal point is the image centre and its pixels are square, so ``fovy = 2 atan(H / (2 fy))``
reproduces ``K`` exactly (:func:`fovy_deg` checks that ``K`` has that form).

**Rigs** (:func:`camera_rig`). ``static``: fixed at (0.1, -0.5, 0.33) m looking at (0, 0, 0.03),
the scene's ``front`` camera. ``ego``: an egocentric, head-mounted camera above and behind the
hand's workspace (the demonstrator sits at -y) that gazes at a look-at track (the manipulated
object or the hand) through a gaze low-pass, with slow head sway (a few cm) and rotation jitter
(a few degrees), all sums of low-frequency sinusoids drawn from the given generator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from v2p_envs import rotations
from v2p_envs.camera import look_at_extrinsic

RigKind = Literal["static", "ego"]
RIG_KINDS: tuple[str, ...] = ("static", "ego")
DEFAULT_SIZE: tuple[int, int] = (320, 240)  # (width, height), pixels
DEFAULT_HFOV_DEG = 60.0
STATIC_EYE_M = (0.1, -0.5, 0.33)
STATIC_TARGET_M = (0.0, 0.0, 0.03)
CV_TO_MJ = np.diag([1.0, -1.0, -1.0])  # camera-frame axes: OpenCV -> MuJoCo (and back)


@dataclass(frozen=True)
class EgoConfig:
    """Head motion of the ``ego`` rig (world frame, metres, degrees, hertz).

    head_offset_m: head position relative to the mean look-at point (above, behind at -y, a
    little to the hand's +x side). sway_m: per-axis bound of the head translation sway;
    sway_hz: its frequency range. jitter_deg: bounds of the rotation jitter about the camera's
    x (pitch), y (yaw) and z (roll) axes; jitter_hz: its frequency range. gaze_smooth_s: std of
    the Gaussian low-pass of the look-at track (heads follow the action with a lag, and
    smoothly). default_look_at_m: gaze point when no track is given. n_sines: sinusoids per axis.
    """

    head_offset_m: tuple[float, float, float] = (0.05, -0.32, 0.40)
    sway_m: tuple[float, float, float] = (0.03, 0.02, 0.015)
    sway_hz: tuple[float, float] = (0.05, 0.4)
    jitter_deg: tuple[float, float, float] = (2.0, 2.0, 1.5)
    jitter_hz: tuple[float, float] = (0.2, 1.0)
    gaze_smooth_s: float = 0.3
    default_look_at_m: tuple[float, float, float] = (0.05, -0.03, 0.05)
    n_sines: int = 3


def intrinsics(
    size: tuple[int, int] = DEFAULT_SIZE, hfov_deg: float = DEFAULT_HFOV_DEG
) -> np.ndarray:
    """Pinhole ``K`` (3, 3) for an image of ``size = (width, height)`` pixels with horizontal
    field of view ``hfov_deg``, square pixels and the principal point at the image centre."""
    width, height = size
    if width < 2 or height < 2 or not 0.0 < hfov_deg < 180.0:
        raise ValueError(f"need size >= (2, 2) and 0 < hfov_deg < 180, got {size}, {hfov_deg}")
    f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def fovy_deg(K: np.ndarray, size: tuple[int, int]) -> float:
    """MuJoCo's vertical field of view (degrees) that renders ``K`` at ``size = (W, H)``.

    Raises ValueError when ``K`` has non-square pixels, skew or an off-centre principal point,
    which a MuJoCo ``fovy`` camera cannot reproduce.
    """
    K = np.asarray(K, dtype=float)
    width, height = size
    centred = np.allclose(K[:2, 2], [(width - 1) / 2.0, (height - 1) / 2.0], atol=1e-6)
    if not (np.isclose(K[0, 0], K[1, 1]) and K[0, 1] == 0.0 and centred):
        raise ValueError(f"K must have fx == fy, no skew and a centred principal point: {K}")
    return float(np.degrees(2.0 * np.arctan(0.5 * height / K[1, 1])))


def _sines(
    rng: np.random.Generator, t: np.ndarray, amp: np.ndarray, hz: tuple[float, float], n: int
) -> np.ndarray:
    """(T, len(amp)) smooth noise: per column, ``n`` sinusoids of amplitude amp/n each (so |x| <=
    amp) with frequencies drawn uniformly from ``hz`` and random phases."""
    freq = rng.uniform(*hz, size=(n, len(amp)))
    phase = rng.uniform(0.0, 2.0 * np.pi, size=(n, len(amp)))
    waves = np.sin(2.0 * np.pi * freq[None] * t[:, None, None] + phase[None])  # (T, n, dims)
    return waves.sum(axis=1) * (np.asarray(amp) / n)


def _look_at_track(
    look_at: np.ndarray | None, n_frames: int, default: tuple[float, ...]
) -> np.ndarray:
    if look_at is None:
        return np.tile(np.asarray(default, dtype=float), (n_frames, 1))
    track = np.asarray(look_at, dtype=float)
    if track.shape == (3,):
        return np.tile(track, (n_frames, 1))
    if track.shape != (n_frames, 3) or not np.isfinite(track).all():
        raise ValueError(f"look_at must be (3,) or ({n_frames}, 3) finite, got {track.shape}")
    return track


def camera_rig(
    kind: RigKind,
    n_frames: int,
    fps: float,
    rng: np.random.Generator | None = None,
    look_at: np.ndarray | None = None,
    *,
    size: tuple[int, int] = DEFAULT_SIZE,
    hfov_deg: float = DEFAULT_HFOV_DEG,
    ego: EgoConfig | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The camera of a synthetic video: ``(K (3, 3), extrinsics (T, 4, 4))``.

    :param kind: "static" (fixed, see the module docstring) or "ego" (head-mounted, moving).
    :param n_frames: T; ``fps``: frames per second (sets the head motion's time scale).
    :param rng: source of the ego head motion (same state, same rig); the static rig ignores it.
        None means ``np.random.default_rng(0)``.
    :param look_at: gaze point (3,) or track (T, 3), world metres. static: the fixed target
        (the mean of a track; default (0, 0, 0.03)); ego: the track the head follows (default
        :attr:`EgoConfig.default_look_at_m`).
    :param size: (width, height) pixels; ``hfov_deg``: horizontal field of view.
    :returns: ``K`` and world-from-camera extrinsics, OpenCV convention (+z forward, +y down).
    """
    if n_frames < 1 or fps <= 0:
        raise ValueError(f"need n_frames >= 1 and fps > 0, got {n_frames}, {fps}")
    K = intrinsics(size, hfov_deg)
    if kind == "static":
        target = _look_at_track(look_at, n_frames, STATIC_TARGET_M).mean(axis=0)
        ext = look_at_extrinsic(np.asarray(STATIC_EYE_M), target)
        return K, np.tile(ext, (n_frames, 1, 1))
    if kind != "ego":
        raise ValueError(f"camera rig must be one of {RIG_KINDS}, got {kind!r}")
    cfg = ego or EgoConfig()
    rng = np.random.default_rng(0) if rng is None else rng
    t = np.arange(n_frames) / fps
    gaze = _look_at_track(look_at, n_frames, cfg.default_look_at_m)
    if n_frames > 1 and cfg.gaze_smooth_s > 0:
        from scipy.ndimage import gaussian_filter1d

        gaze = gaussian_filter1d(gaze, sigma=cfg.gaze_smooth_s * fps, axis=0, mode="nearest")
    head = gaze.mean(axis=0) + np.asarray(cfg.head_offset_m)
    head = head + _sines(rng, t, np.asarray(cfg.sway_m), cfg.sway_hz, cfg.n_sines)
    ext = look_at_extrinsic(head, gaze)
    jitter = _sines(rng, t, np.radians(cfg.jitter_deg), cfg.jitter_hz, cfg.n_sines)
    ext[:, :3, :3] = ext[:, :3, :3] @ rotations.axis_angle_to_matrix(jitter)  # camera-frame
    return K, ext


def project(
    points_world: np.ndarray, K: np.ndarray, extrinsics: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels and depths of world points.

    ``points_world (..., N, 3)`` metres; ``extrinsics`` world-from-camera (4, 4) or (..., 4, 4)
    matching the leading dimensions (e.g. (T, N, 3) with (T, 4, 4)). Returns ``uv (..., N, 2)``
    (pixel coordinates, integer = pixel centre; round to index ``image[v, u]``) and ``z (..., N)``
    (metres along the optical axis; points with z <= 0 are behind the camera).
    """
    ext = np.asarray(extrinsics, dtype=float)
    pts = np.asarray(points_world, dtype=float)
    rot, pos = ext[..., :3, :3], ext[..., :3, 3]
    cam = np.einsum("...ji,...nj->...ni", rot, pts - pos[..., None, :])  # R^T (p - t)
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        pix = np.einsum("ij,...nj->...ni", np.asarray(K, dtype=float), cam / z[..., None])
    return pix[..., :2], z


def pixel_rays(K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) camera-frame rays ``K^-1 (u, v, 1)`` of every pixel centre (unit z component)."""
    width, height = size
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    return pix @ np.linalg.inv(np.asarray(K, dtype=float)).T


def backproject(depth: np.ndarray, K: np.ndarray, extrinsic: np.ndarray) -> np.ndarray:
    """World points (H, W, 3), metres, of a z-depth image (H, W) seen with ``K`` from the
    world-from-camera ``extrinsic`` (4, 4); NaN where the depth is 0, negative or not finite."""
    depth = np.asarray(depth, dtype=float)
    ext = np.asarray(extrinsic, dtype=float)
    cam = pixel_rays(K, (depth.shape[1], depth.shape[0])) * depth[..., None]
    world = cam @ ext[:3, :3].T + ext[:3, 3]
    world[~(np.isfinite(depth) & (depth > 0))] = np.nan
    return world


def mujoco_camera_pose(extrinsic: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(pos (..., 3), quat wxyz (..., 4))`` of the MuJoCo camera (looking along -z, +y up) that
    sees what the OpenCV world-from-camera ``extrinsic`` (..., 4, 4) sees."""
    ext = np.asarray(extrinsic, dtype=float)
    return ext[..., :3, 3].copy(), rotations.matrix_to_quat(ext[..., :3, :3] @ CV_TO_MJ)
