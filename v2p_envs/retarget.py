"""Retargeting: human hand motion (HumanDemo or bare 21-keypoint tracks) -> RobotDemo per hand.

The paper's objective (after AnyTeleop): min over q of sum_i w_i ||FK(q)_i - P_i||^2, over the
hand's keypoint map (tips, level-1 and level-2 joints) with higher weights on thumb and index.
The RobotDemo has ``qpos`` (floating wrist + joints, world frame, metres / radians), tip and
keypoint sites, and ``quality["retarget"]`` (tip errors in mm, limit margin, joint steps, glitches).

* **Wrist.** The robot root follows the human wrist, ``T_world_root = T_world_wrist @
  hand.human_to_robot_wrist``, up to a bounded, penalised correction (``wrist_correction``).
* **Targets.** Human keypoints in the wrist frame are scaled by the per-hand factor ``s`` (robot
  finger length / human finger length, from the models; ``RetargetConfig.scale`` overrides it)
  about the human knuckle centre, then expressed in the robot root frame; the tips keep the
  human's positions unless ``scale_tips``.
* **Variables.** One per actuator (couplings hold by construction: mimic joints follow their
  master, a tendon splits its length equally), bounded by the joint limits mapped through the
  couplings, so no limit can be violated.
* **Solver.** Levenberg-Marquardt on all frames at once (coarse frames first, batched analytic
  Jacobians from :class:`~v2p_envs.kinematics.HandKinematics`), projected onto the bounds, with
  a temporal smoothness term and a weak pull to the open pose; stuck frames are re-solved from
  several starts. :meth:`Retargeter.step` is the online form (one frame, warm-started).
* **Glitches.** Frames whose keypoints leave a 5-frame running median by more than
  ``glitch_threshold_m`` are replaced by interpolation first and reported in ``quality``.

Rationale and measurements: docs/retargeting.md.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from .bimanual import BimanualDemo
from .demo import HumanDemo, RobotDemo
from .hands import HandModel, load_hand
from .human import FINGERS, TIP_INDICES
from .kinematics import HandKinematics
from .retarget_solver import LeastSquares
from .retarget_solver import solve as lm_solve
from .rotations import axis_angle_to_matrix
from .sim.floating_base import unwrap_euler, wrist_qpos_from_pose

MCP_INDICES = (5, 9, 13, 17)
GLITCH_THRESHOLD_M = 0.03
SCALE_RANGE = (0.1, 10.0)  # robot / human size factors a retargeting can mean (models: ~1-1.5)
# wrist -> middle-finger MCP of a human hand, in metres (MANO mean hand: 0.095); outside this
# the track is in another unit or not a hand
HAND_SPAN_RANGE_M = (0.05, 0.15)
FINGER_L1 = {"thumb": 1, "index": 5, "middle": 9, "ring": 13, "little": 17}
FINGER_TIP = dict(zip(FINGERS, TIP_INDICES, strict=True))


@dataclass(frozen=True)
class RetargetConfig:
    """Retargeting settings; override with ``dataclasses.replace``.

    Weights are relative to the hand's keypoint weights normalised to sum 1 (so the data term is
    a weighted mean squared distance in m^2); ``smooth_weight`` is per rad^2 of frame-to-frame
    change, ``rest_weight`` per rad^2 of distance from the open pose; the wrist-correction weights
    are per m^2 (shift) and rad^2 (rotation vector).
    """

    scale: float | None = None  # robot / human size; None = from the models
    scale_tips: bool = False  # False: tips keep the human's positions (the object's contacts)
    smooth_weight: float = 2e-5
    # detector tracks (bare keypoints, or source "video") jitter by millimetres per frame, which
    # on 2-3 cm phalanges is ~0.1 rad: smooth them harder (measured: max joint step 0.42 -> 0.26
    # rad on XHand at 3 mm jitter, tip error unchanged)
    detector_smooth_weight: float = 1e-4
    rest_weight: float = 1e-7
    wrist_correction: bool = True  # free-floating base: a bounded, penalised root correction
    wrist_shift_max_m: float = 0.05
    wrist_rot_max_rad: float = 0.3
    wrist_shift_weight: float = 0.3
    wrist_rot_weight: float = 3e-3
    wrist_shift_smooth: float = 0.05
    wrist_rot_smooth: float = 5e-4
    # coarse-stage iterations; 25 gave the same tips (< 0.1 mm) except Shadow (0.9 mm better)
    # at 25-30% more time
    iterations: int = 15
    coarse_stride: int = 8  # > 1: first solve every k-th frame, then refine all from it
    fine_iterations: int = 6
    step_tol_rad: float = 1e-4  # stop when no variable moves more than this
    restart_threshold_m: float = 0.01  # frames with a larger weighted RMS error: multi-start
    repair_glitches: bool = True
    glitch_threshold_m: float = GLITCH_THRESHOLD_M
    threads: int = 1  # torch threads during the solve; tiny batched ops run fastest on one

    def __post_init__(self) -> None:
        lo, hi = SCALE_RANGE
        if self.scale is not None and not (np.isfinite(self.scale) and lo <= self.scale <= hi):
            raise RetargetError(f"RetargetConfig.scale: expected None (from the models) or a "
                                f"finite number in [{lo:g}, {hi:g}], got {self.scale!r}")


class RetargetError(ValueError):
    """Bad retargeting input (shape, NaN, unit, unknown hand); the message names the problem."""


def check_keypoint_units(keypoints: np.ndarray) -> float:
    """Check that a (T, 21, 3) track is a hand in metres: the median wrist -> middle-MCP distance
    must lie in :data:`HAND_SPAN_RANGE_M`. Returns it; raises :class:`RetargetError` saying
    which unit was probably given otherwise."""
    kp = np.asarray(keypoints, dtype=float)
    span = float(np.median(np.linalg.norm(kp[:, 9] - kp[:, 0], axis=-1)))
    lo, hi = HAND_SPAN_RANGE_M
    if lo <= span <= hi:
        return span
    guess = next((f" (probably {unit}: divide by {div})" for unit, div in
                  (("millimetres", 1000), ("centimetres", 100), ("inches", 39.37))
                  if lo <= span / div <= hi), "")
    raise RetargetError(f"keypoints: expected a hand in metres (wrist to middle-finger MCP "
                        f"{lo:g}-{hi:g} m), got {span:.4g}{guess}")


def repair_glitches(points: np.ndarray, threshold_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Replace glitch frames of a (T, N, 3) track by linear interpolation of the good ones.

    A frame is a glitch when some point is farther than ``threshold_m`` from the running median
    of a 5-frame window (the median of a smooth track is the track itself, so genuine fast
    motion is not flagged). Returns the repaired copy and the (T,) glitch mask.
    """
    pts = np.asarray(points, dtype=float)
    n = pts.shape[0]
    if n < 5:
        return pts.copy(), np.zeros(n, dtype=bool)
    pad = np.concatenate([pts[:1].repeat(2, 0), pts, pts[-1:].repeat(2, 0)])
    windows = np.stack([pad[i : i + n] for i in range(5)])  # (5, T, N, 3)
    median = np.median(windows, axis=0)
    dev = np.linalg.norm(pts - median, axis=-1).max(axis=-1)
    bad = dev > threshold_m
    out = pts.copy()
    if bad.any() and (~bad).sum() >= 2:
        good = np.flatnonzero(~bad)
        flat = out.reshape(n, -1)
        for k in range(flat.shape[1]):
            flat[bad, k] = np.interp(np.flatnonzero(bad), good, flat[good, k])
    return out, bad


def human_demo_from_keypoints(
    keypoints: np.ndarray, fps: float, side: str = "right", task: str = "",
    source: str = "video",
) -> HumanDemo:
    """A hand-only HumanDemo from a (T, 21, 3) keypoint track (e.g. a hand detector's output).

    The wrist frame is estimated from the wrist and the index, middle and little MCPs
    (:func:`v2p_envs.human.estimate_wrist_frame`); ``hand_pose`` stays unknown.
    """
    from .human import estimate_wrist_frame
    from .rotations import matrix_to_quat

    kp = _check_keypoints(keypoints)
    # glitches corrupt the palm keypoints the wrist frame is estimated from: repair them first
    # (wrist track and wrist-centred points separately), then smooth the estimated rotation
    wrist, bad_wrist = repair_glitches(kp[:, :1], GLITCH_THRESHOLD_M)
    rel, bad_rel = repair_glitches(kp - kp[:, :1], GLITCH_THRESHOLD_M)
    kp = rel + wrist
    rot, pos = estimate_wrist_frame(kp, side=side)
    rot = _smooth_rotations(np.asarray(rot))
    glitches = np.flatnonzero(bad_wrist | bad_rel).tolist()
    return HumanDemo(task=task, fps=fps, wrist_pos=pos, wrist_quat=matrix_to_quat(rot),
                     keypoints=kp, side=side, source=source,
                     history=({"stage": "from_keypoints", "glitch_frames": glitches},))


def _smooth_rotations(rot: np.ndarray, weights: tuple[float, ...] = (1, 4, 6, 4, 1)
                      ) -> np.ndarray:
    """(T, 3, 3) rotations averaged over a short binomial window (chordal mean, projected back
    onto SO(3)): the palm-keypoint estimate jitters by ~0.1 rad at millimetre keypoint noise."""
    if len(rot) < len(weights):
        return rot
    w = np.asarray(weights, float) / sum(weights)
    half = len(w) // 2
    pad = np.concatenate([rot[:1].repeat(half, 0), rot, rot[-1:].repeat(half, 0)])
    mean = sum(wk * pad[k : k + len(rot)] for k, wk in enumerate(w))
    u, _, vt = np.linalg.svd(mean)
    fix = np.ones((len(rot), 3))
    fix[:, 2] = np.sign(np.linalg.det(u @ vt))
    return (u * fix[:, None, :]) @ vt


def _check_keypoints(keypoints: Any) -> np.ndarray:
    kp = np.asarray(keypoints, dtype=float)
    if kp.ndim != 3 or kp.shape[1:] != (21, 3):
        raise RetargetError(f"keypoints: expected shape (T, 21, 3), got {kp.shape}")
    if not np.isfinite(kp).all():
        frame = int(np.argwhere(~np.isfinite(kp))[0][0])
        raise RetargetError(f"keypoints: NaN/inf at frame {frame}; drop or fill such frames")
    check_keypoint_units(kp)
    return kp


class Retargeter:
    """Retarget human motion to one robot hand. ``Retargeter("xhand")(demo) -> RobotDemo``."""

    def __init__(self, hand: HandModel | str, config: RetargetConfig | None = None,
                 side: str = "right") -> None:
        try:
            self.hand = load_hand(hand, side=side) if isinstance(hand, str) else hand
        except ValueError as exc:
            raise RetargetError(str(exc)) from exc
        self.config = config or RetargetConfig()
        self._sites = [site for _, site, _ in self.hand.keypoint_sites]
        self._human_idx = np.array([idx for idx, _, _ in self.hand.keypoint_sites])
        w = np.asarray(self.hand.retarget_weights, dtype=float)
        self._weights = torch.as_tensor(w / w.sum())
        self.fk = HandKinematics(self.hand, self._sites)
        self._coupling, self._offset, self._lower, self._upper = _couplings(self.hand)
        self.fk.set_variables(self._coupling.numpy())
        self._u_rest = self._to_u(self.hand.neutral_qpos)
        self._u_closed = self._to_u(self.hand.closed_qpos)
        from .human import HumanHand

        self._human = HumanHand(side=self.hand.side, use_env=False)
        rest = np.asarray(self._human.rest_keypoints())
        self._knuckle_centre = rest[list(MCP_INDICES)].mean(axis=0)
        self.scale = (self._model_scale(rest) if self.config.scale is None
                      else float(self.config.scale))
        # per keypoint: the structure (level-1/2 joints) scales to the robot's size; tips keep
        # the human's positions unless scale_tips, since they are what touches the object
        self.keypoint_scale = np.array(
            [self.scale if (lvl != "tip" or self.config.scale_tips) else 1.0
             for _, _, lvl in self.hand.keypoint_sites])
        self._build_variables()
        self._last_x: torch.Tensor | None = None

    def _build_variables(self) -> None:
        """Bounds, priors and smoothness weights of x = [u (per actuator), shift, rotvec]."""
        cfg = self.config
        self._n_u = len(self._u_rest)
        t = lambda v: torch.as_tensor(np.asarray(v, dtype=float))  # noqa: E731
        lower, upper = [self._lower], [self._upper]
        rest, rest_w = [self._u_rest], [t(np.full(self._n_u, cfg.rest_weight))]
        smooth = [t(np.full(self._n_u, 1.0))]  # scaled by the input's smoothing weight
        if cfg.wrist_correction:
            bound = t([cfg.wrist_shift_max_m] * 3 + [cfg.wrist_rot_max_rad] * 3)
            lower.append(-bound)
            upper.append(bound)
            rest.append(t(np.zeros(6)))
            rest_w.append(t([cfg.wrist_shift_weight] * 3 + [cfg.wrist_rot_weight] * 3))
            smooth.append(t([cfg.wrist_shift_smooth] * 3 + [cfg.wrist_rot_smooth] * 3))
        self._x_lower, self._x_upper = torch.cat(lower), torch.cat(upper)
        self._x_rest, self._x_rest_weight = torch.cat(rest), torch.cat(rest_w)
        self._x_smooth_shape = torch.cat(smooth)

    def _smooth_for(self, detector: bool) -> torch.Tensor:
        """Smoothness weights of x: joints by the input's weight, the wrist its own."""
        cfg, out = self.config, self._x_smooth_shape.clone()
        out[: self._n_u] = cfg.detector_smooth_weight if detector else cfg.smooth_weight
        return out

    # ------------------------------------------------------------------ set-up
    def _to_u(self, q: np.ndarray) -> torch.Tensor:
        """Least-squares variables for joint positions (exact where q respects the couplings)."""
        u = np.linalg.lstsq(self._coupling.numpy(), np.asarray(q) - self._offset.numpy(),
                            rcond=None)[0]
        return torch.as_tensor(np.clip(u, self._lower.numpy(), self._upper.numpy()))

    def joints_from_u(self, u: torch.Tensor) -> torch.Tensor:
        return u @ self._coupling.T + self._offset

    def _model_scale(self, human_rest: np.ndarray) -> float:
        """Mean over fingers of robot (level-1 site -> tip) / human (MCP or CMC -> tip) length."""
        sites = {idx: s for s, idx in enumerate(self._human_idx)}
        q0 = self.joints_from_u(self._to_u(np.zeros(self.hand.n_joints)))
        pts = self.fk.forward(q0[None])[0].numpy()
        ratios = []
        for finger in self.hand.fingers:
            l1, tip = FINGER_L1[finger], FINGER_TIP[finger]
            if l1 in sites and tip in sites:
                robot = np.linalg.norm(pts[sites[tip]] - pts[sites[l1]])
                ratios.append(robot / np.linalg.norm(human_rest[tip] - human_rest[l1]))
        return float(np.mean(ratios)) if ratios else 1.0

    # ------------------------------------------------------------------ targets
    def targets(self, demo: HumanDemo) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-frame keypoint targets (T, K, 3) in the robot root frame, the root's world poses
        (T, 4, 4), and the glitch mask (T,)."""
        from .rotations import quat_to_matrix

        if demo.side != self.hand.side:
            raise RetargetError(
                f"demo is a {demo.side} hand but the robot hand is {self.hand.side}")
        check_keypoint_units(demo.keypoints)
        world_wrist = np.tile(np.eye(4), (demo.n_frames, 1, 1))
        world_wrist[:, :3, :3] = quat_to_matrix(np.asarray(demo.wrist_quat))
        world_wrist[:, :3, 3] = demo.wrist_pos
        local = np.einsum("tji,tkj->tki", world_wrist[:, :3, :3],
                          demo.keypoints - demo.wrist_pos[:, None, :])
        glitches = np.zeros(demo.n_frames, dtype=bool)
        if self.config.repair_glitches:
            local, glitches = repair_glitches(local, self.config.glitch_threshold_m)
        c = self._knuckle_centre
        scaled = c + self.keypoint_scale[None, :, None] * (local[:, self._human_idx] - c)
        root_human = np.linalg.inv(self.hand.human_to_robot_wrist)
        targets = scaled @ root_human[:3, :3].T + root_human[:3, 3]
        return targets, world_wrist @ self.hand.human_to_robot_wrist, glitches

    # ------------------------------------------------------------------ solver
    def _residual(self, x: torch.Tensor, targets: torch.Tensor, jac: bool):
        """Keypoint errors (T, K, 3) and d error / d x.

        With the wrist correction (shift d, rotation R = exp(r)) the error is taken in the
        corrected root frame, e = f(q) - R^T (y - d): the same norm as R f + d - y, but the
        joint Jacobian stays the FK's own, and the wrist columns are cheap 3x3 products.
        """
        n_u, wrist = self._n_u, self.config.wrist_correction
        out = self.fk.forward(self.joints_from_u(x[:, :n_u]), jacobian=jac,
                              extra_columns=6 if wrist else 0)
        pos, j_x = out if jac else (out, None)
        if not wrist:
            return pos - targets, j_x
        shift, rot = x[:, n_u : n_u + 3], axis_angle_to_matrix(x[:, n_u + 3 :])
        rel = targets - shift[:, None, :]  # y - d, nominal root frame
        rot_t = rot.transpose(1, 2)[:, None]  # (T, 1, 3, 3)
        err = pos - (rot_t @ rel[..., None])[..., 0]
        if not jac:
            return err, None
        # d e / d d = R^T; d e / d omega = -R^T [y - d]x for a left perturbation exp(omega) R,
        # which additive updates of the small rotation vector follow to first order
        j_x[..., n_u : n_u + 3] = rot_t
        j_x[..., n_u + 3 :] = -(rot_t @ _skew(rel))
        return err, j_x

    def _problem(self, targets: torch.Tensor, smooth: torch.Tensor) -> LeastSquares:
        return LeastSquares(
            residual=lambda x, jac: self._residual(x, targets, jac), weights=self._weights,
            lower=self._x_lower, upper=self._x_upper, rest=self._x_rest,
            rest_weight=self._x_rest_weight, smooth_weight=smooth)

    def solve(self, targets: np.ndarray, init: torch.Tensor | None = None,
              detector: bool = False) -> torch.Tensor:
        """Variables x (T, n_x) for targets (T, K, 3) in the nominal root frame: one per
        actuator, then (with ``wrist_correction``) the root shift (m) and rotation vector."""
        threads = torch.get_num_threads()
        torch.set_num_threads(self.config.threads)
        try:
            return self._solve(torch.as_tensor(targets, dtype=torch.float64), init,
                               self._smooth_for(detector))
        finally:
            torch.set_num_threads(threads)

    def _solve(self, targets: torch.Tensor, init: torch.Tensor | None,
               smooth: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        n = targets.shape[0]
        stride = cfg.coarse_stride
        if init is None and stride > 1 and n >= 4 * stride:
            # coarse to fine: solve every stride-th frame from the open pose, interpolate the
            # solution as the warm start of all frames, which then need few iterations
            coarse_t = np.unique(np.r_[np.arange(0, n, stride), n - 1])
            coarse = self._run(targets[coarse_t], None, cfg.iterations, smooth)
            coarse = self._restart_bad(targets[coarse_t], coarse, smooth)
            t = np.arange(n)
            init = torch.stack([torch.as_tensor(np.interp(t, coarse_t, c.numpy()))
                                for c in coarse.T], dim=1)
            x = self._run(targets, init, cfg.fine_iterations, smooth)
        else:
            x = self._run(targets, init, cfg.iterations, smooth)
        return self._restart_bad(targets, x, smooth)

    def _run(self, targets: torch.Tensor, init: torch.Tensor | None, iterations: int,
             smooth: torch.Tensor | None) -> torch.Tensor:
        """LM from init (default: the open pose); ``smooth`` None = frames independent."""
        x0 = self._x_rest.expand(targets.shape[0], -1) if init is None else init
        weights = torch.zeros_like(self._x_smooth_shape) if smooth is None else smooth
        return lm_solve(self._problem(targets, weights), x0, iterations, self.config.step_tol_rad,
                        smooth is not None)

    def _restart_bad(self, targets: torch.Tensor, x: torch.Tensor, smooth: torch.Tensor
                     ) -> torch.Tensor:
        """Re-solve frames stuck in a local minimum from several starts and keep, per frame,
        the start with the lowest fit + smoothness cost against its neighbours; then re-smooth.
        A frame is suspect when its weighted RMS keypoint error exceeds
        ``restart_threshold_m`` and three times the sequence's median."""
        cfg = self.config
        problem = self._problem(targets, smooth)
        rms = problem.data_cost(self._residual(x, targets, False)[0]).sqrt()
        limit = max(cfg.restart_threshold_m, 3.0 * float(rms.median()))
        bad = torch.nonzero(rms > limit)[:, 0]
        if len(bad) == 0:
            return x
        n, nb = x.shape[0], len(bad)
        rest = [self._x_rest.clone() for _ in range(3)]
        rest[1][: self._n_u] = self._u_closed
        rest[2][: self._n_u] = 0.5 * (self._lower + self._upper)
        starts = [r.expand(nb, -1) for r in rest]
        starts += [x[(bad - 1).clamp(min=0)], x[(bad + 1).clamp(max=n - 1)], x[bad]]
        tiled = targets[bad].repeat(len(starts), 1, 1)
        cand = self._run(tiled, torch.cat(starts), cfg.iterations, None)
        sub = self._problem(tiled, smooth)
        score = sub.data_cost(self._residual(cand, tiled, False)[0]) + sub.prior_cost(cand)
        score = score + problem.neighbour_cost(cand, x, bad.repeat(len(starts)))
        best = score.reshape(len(starts), nb).argmin(dim=0)
        x = x.clone()
        x[bad] = cand.reshape(len(starts), nb, -1)[best, torch.arange(nb)]
        return self._run(targets, x, cfg.fine_iterations, smooth)

    # ------------------------------------------------------------------ public API
    def __call__(self, demo: HumanDemo | np.ndarray, fps: float = 30.0) -> RobotDemo:
        """Retarget a HumanDemo, or a bare (T, 21, 3) keypoint track at ``fps``."""
        if not isinstance(demo, HumanDemo):
            demo = human_demo_from_keypoints(demo, fps=fps, side=self.hand.side)
        start = time.perf_counter()
        targets, nominal_root, glitches = self.targets(demo)
        for entry in demo.history:  # glitches already repaired when the demo was made
            if entry.get("stage") == "from_keypoints":
                glitches[entry["glitch_frames"]] = True
        x = self.solve(targets, detector=demo.source == "video")
        err = self._residual(x, torch.as_tensor(targets), False)[0].numpy()
        world_root = nominal_root @ self._correction(x)
        q = self.joints_from_u(x[:, : self._n_u]).numpy()
        sites = self.fk.forward(torch.as_tensor(q)).numpy()  # in the corrected root frame
        elapsed = time.perf_counter() - start
        return self._robot_demo(demo, q, sites, err, world_root, glitches, elapsed, x)

    def _correction(self, x: torch.Tensor) -> np.ndarray:
        """(T, 4, 4) pose of the corrected root in the nominal root frame."""
        out = np.tile(np.eye(4), (x.shape[0], 1, 1))
        if self.config.wrist_correction:
            out[:, :3, :3] = axis_angle_to_matrix(x[:, self._n_u + 3 :]).numpy()
            out[:, :3, 3] = x[:, self._n_u : self._n_u + 3].numpy()
        return out

    def step(self, keypoints: np.ndarray, wrist_pose: np.ndarray) -> np.ndarray:
        """Online retargeting of one frame: keypoints (21, 3) world, wrist pose (4, 4) world.

        Warm-starts from the previous call's solution; returns hand joint positions.
        """
        demo = HumanDemo(task="", fps=30.0, wrist_pos=wrist_pose[None, :3, 3],
                         wrist_quat=_mat_to_quat(wrist_pose[:3, :3])[None],
                         keypoints=np.asarray(keypoints)[None], side=self.hand.side,
                         source="video")
        targets, _, _ = self.targets(demo)
        x = self.solve(targets, init=self._last_x)
        self._last_x = x
        return self.joints_from_u(x[:, : self._n_u])[0].numpy()

    def _robot_demo(self, demo, q, sites, err, world_root, glitches, elapsed, x) -> RobotDemo:
        levels = [lvl for _, _, lvl in self.hand.keypoint_sites]
        world = np.einsum("tij,tkj->tki", world_root[:, :3, :3], sites) + world_root[:, None, :3, 3]
        quat = _mat_to_quat(world_root[:, :3, :3])
        wrist = unwrap_euler(wrist_qpos_from_pose(world_root[:, :3, 3], quat))
        tips = [self._sites.index(self.hand.tip_sites[f]) for f in self.hand.fingers]
        kps = [i for i, lvl in enumerate(levels) if lvl != "tip"]
        quality = self._quality(q, err, glitches, demo.fps, elapsed, x)
        entry = {"stage": "retarget", "hand": self.hand.name, "side": self.hand.side,
                 "scale": self.scale, "config": asdict(self.config),
                 "keypoint_sites": [s for i, s in enumerate(self._sites) if i in kps]}
        return RobotDemo(
            hand=self.hand.name, task=demo.task, fps=demo.fps,
            qpos=np.concatenate([wrist, q], axis=1), joint_names=self.hand.joint_names,
            tip_pos=world[:, tips], keypoint_pos=world[:, kps],
            object_names=demo.object_names, object_pose=demo.object_pose, side=self.hand.side,
            source_demo=demo.content_hash(), history=(*demo.history, entry),
            quality={"retarget": quality},
        )

    def _quality(self, q, err, glitches, fps, elapsed, x) -> dict[str, Any]:
        dist = np.linalg.norm(err, axis=-1) * 1e3  # (T, K) mm
        tips = {}
        for finger in self.hand.fingers:
            k = self._sites.index(self.hand.tip_sites[finger])
            tips[finger] = {"mean": float(dist[:, k].mean()), "max": float(dist[:, k].max())}
        lo, hi = self.hand.joint_limits.T
        margin = np.minimum(q - lo, hi - q)
        step = np.abs(np.diff(q, axis=0)) if len(q) > 1 else np.zeros((1, q.shape[1]))
        return {
            "tip_error_mm": tips,
            "tip_error_mean_mm": float(np.mean([t["mean"] for t in tips.values()])),
            "keypoint_error_mean_mm": float(dist.mean()),
            "joint_limit_margin_rad": float(margin.min()),
            "coupling_violation_rad": float(
                np.abs(self.hand.enforce_couplings(q) - q).max()),
            "max_joint_step_rad": float(step.max()),
            "max_joint_speed_rad_s": float(step.max() * fps),
            "glitch_frames": np.flatnonzero(glitches).tolist(),
            "scale": self.scale,
            "wrist_shift_max_mm": float(self._correction(x)[:, :3, 3].__abs__().max() * 1e3),
            "frames_per_s": float(len(q) / max(elapsed, 1e-9)),
        }


def retarget(demo: HumanDemo | np.ndarray, hand: str | HandModel,
             config: RetargetConfig | None = None, fps: float = 30.0) -> RobotDemo:
    """One-call form: ``retarget(human_demo, "xhand") -> RobotDemo``."""
    side = demo.side if isinstance(demo, HumanDemo) else "right"
    return Retargeter(hand, config, side=side)(demo, fps=fps)


def retarget_bimanual(pair: BimanualDemo[HumanDemo], hand: str,
                      config: RetargetConfig | None = None) -> BimanualDemo[RobotDemo]:
    """Both hands of ``pair`` to the robot hand ``hand``: the right block to its right model,
    the left block to the mirrored left model; the result shares the pair's objects."""
    robots = [Retargeter(hand, config, side=s)(pair.hand(s)) for s in ("right", "left")]
    return BimanualDemo(*robots)


def _couplings(hand: HandModel) -> tuple[torch.Tensor, ...]:
    """Joint positions q = C u + d from one variable per actuator, and the bounds on u."""
    names = list(hand.joint_names)
    index = {n: i for i, n in enumerate(names)}
    lo, hi = hand.joint_limits[:, 0], hand.joint_limits[:, 1]
    act = hand.ctrl_matrix  # (n_act, n_joints): ctrl = A q (joint or fixed-tendon actuators)
    c = np.zeros((len(names), act.shape[0]))
    d = np.zeros(len(names))
    for k, row in enumerate(act):
        c[:, k] = row / (row @ row)  # least-norm split of a tendon; one-hot for a joint
    for m in hand.mimic:
        j, master = index[m["joint"]], index[m["master"]]
        c[j] = m["ratio"] * c[master]
        d[j] = m["offset"] + m["ratio"] * d[master]
    u_lo, u_hi = np.full(act.shape[0], -np.inf), np.full(act.shape[0], np.inf)
    for j in range(len(names)):
        for k in np.flatnonzero(c[j]):
            a, b = sorted(((lo[j] - d[j]) / c[j, k], (hi[j] - d[j]) / c[j, k]))
            u_lo[k], u_hi[k] = max(u_lo[k], a), min(u_hi[k], b)
    free = ~c.any(axis=1)
    if free.any():
        raise ValueError(f"{hand.name}: joints {np.array(names)[free].tolist()} have no actuator")
    t = lambda x: torch.as_tensor(x, dtype=torch.float64)  # noqa: E731
    return t(c), t(d), t(u_lo), t(u_hi)


def _skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*v.shape, 3)


def _mat_to_quat(mat: np.ndarray) -> np.ndarray:
    from .rotations import matrix_to_quat

    return np.asarray(matrix_to_quat(np.asarray(mat)))
