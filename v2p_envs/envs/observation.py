"""The tracking environments' observation: proprioception, object state and reference targets.

Layout (:attr:`Observation.blocks`, (name, size) in order): ``joint_pos, joint_vel`` (hand
joints), ``wrist_pos (3), wrist_rot6 (6)`` (first two columns of the rotation matrix),
``wrist_linvel, wrist_angvel`` (world), then for each lookahead frame the reference relative
to the current state: ``ref_wrist_pos`` (world delta), ``ref_wrist_rot6`` (R_wrist^T R_ref),
``ref_tips`` (world deltas of every fingertip), ``ref_joint_pos`` (joint deltas), then
``phase`` (frame / last frame): the hand-only prefix (``hand_dim``), the imitator's whole
observation. With a task: ``object_pos_rel`` (object minus wrist), ``object_rot6``,
``object_linvel``, ``object_angvel``, ``tip_force`` (N, net contact force of each fingertip link
on the object), ``shape`` (basis-point-set distances, m) and per lookahead ``ref_object_pos`` /
``ref_object_rot6``. An arm-mounted hand (``n_arm`` arm joints) appends ``arm_joint_pos``,
``arm_joint_vel`` and per lookahead ``ref_arm_joint_pos`` (joint deltas): its actions are arm
joint targets. Every entry is clipped to +-``obs_limit`` and NaN becomes 0 (a diverged
copy, terminated on that step, is the only source of such values).
"""

from __future__ import annotations

import numpy as np

from ..sim.reference_bank import ReferenceBank

SHAPE_POINTS = 32
SHAPE_RADIUS_M = 0.15


def shape_encoding(object_def: object, n: int = SHAPE_POINTS, radius: float = SHAPE_RADIUS_M
                   ) -> np.ndarray:
    """Basis-point-set encoding: distances (m) from fixed points in a ball to the surface."""
    rng = np.random.default_rng(0)  # fixed basis: the same points for every object and run
    pts = rng.normal(size=(n, 3))
    pts *= (radius * rng.uniform(size=(n, 1)) ** (1 / 3)) / np.linalg.norm(pts, axis=1,
                                                                             keepdims=True)
    return np.abs(np.asarray(object_def.signed_distance(pts), dtype=float))


class Observation:
    """Builds the (n, dim) observation of a batch from its state (see the module docstring)."""

    def __init__(self, bank: ReferenceBank, hand: object, task: object | None,
                 object_def: object | None, lookahead: tuple[int, ...], n: int,
                 obs_limit: float, n_arm: int = 0) -> None:
        self.bank, self.task, self.n, self.limit = bank, task, n, float(obs_limit)
        self.n_arm = int(n_arm)
        self.shape = shape_encoding(object_def) if object_def is not None else None
        self._shape_rows = None if self.shape is None else np.tile(self.shape, (n, 1))
        self._lookahead = np.array(lookahead)[None]
        self._last_row = bank.offset + bank.length - 1
        self._phase_den = np.maximum(bank.length - 1, 1)
        n_pts = bank.points.shape[1]
        self._points = np.r_[0, np.arange(n_pts)[bank.slices["tips"]],
                             [n_pts - 1] if task is not None else []].astype(int)
        self._ref_points = np.ascontiguousarray(bank.points[:, self._points])
        self._ref_rot2 = np.ascontiguousarray(bank.rots[..., :2])
        nj, nt, k = len(hand.joint_names), len(hand.fingers), len(lookahead)
        blocks = [("joint_pos", nj), ("joint_vel", nj), ("wrist_pos", 3), ("wrist_rot6", 6),
                  ("wrist_linvel", 3), ("wrist_angvel", 3),
                  ("ref_wrist_pos", 3 * k), ("ref_wrist_rot6", 6 * k), ("ref_tips", 3 * nt * k),
                  ("ref_joint_pos", nj * k), ("phase", 1)]
        self.hand_dim = sum(size for _, size in blocks)
        if task is not None:
            blocks += [("object_pos_rel", 3), ("object_rot6", 6), ("object_linvel", 3),
                       ("object_angvel", 3), ("tip_force", nt), ("shape", SHAPE_POINTS),
                       ("ref_object_pos", 3 * k), ("ref_object_rot6", 6 * k)]
        if self.n_arm:
            blocks += [("arm_joint_pos", self.n_arm), ("arm_joint_vel", self.n_arm),
                       ("ref_arm_joint_pos", self.n_arm * k)]
        self.blocks = blocks
        self.dim = sum(size for _, size in blocks)

    def __call__(self, s: dict[str, np.ndarray], g: np.ndarray, ref: np.ndarray,
                 frame: np.ndarray) -> np.ndarray:
        """``s``: the batch state (:meth:`TrackingCore.state`); ``g``: each copy's bank row;
        ``ref`` / ``frame``: each copy's reference index and frame."""
        b, n, sl = self.bank, self.n, self.bank.slices
        ahead = np.minimum(g[:, None] + self._lookahead, self._last_row[ref][:, None])
        pts, rots, vel, joint_pos = s["points"], s["rots"], s["vel"], s["joint_pos"]
        ref_pts = self._ref_points[ahead] - pts[:, None, self._points]  # (n, k, S, 3)
        # reference rotations in the current wrist / object frame, first two columns (rot6),
        # for both bodies in one stacked product: (n, k, Q, 3, 2)
        rel = np.swapaxes(rots, -1, -2)[:, None] @ self._ref_rot2[ahead]
        rot6 = rots[..., :2].reshape(n, -1, 6)
        n_tips = self._points.size - 1 - (self.task is not None)
        parts = [
            joint_pos, vel[:, sl["joint_vel"]], pts[:, 0], rot6[:, 0], vel[:, 0:6],
            ref_pts[:, :, 0].reshape(n, -1),
            rel[:, :, 0].reshape(n, -1),
            ref_pts[:, :, 1:1 + n_tips].reshape(n, -1),
            (b.joint_pos[ahead] - joint_pos[:, None]).reshape(n, -1),
            (frame / self._phase_den[ref])[:, None],
        ]
        if self.task is not None:
            parts += [
                pts[:, -1] - pts[:, 0], rot6[:, 1], vel[:, -6:],
                s["tip_force"], self._shape_rows,
                ref_pts[:, :, -1].reshape(n, -1),
                rel[:, :, 1].reshape(n, -1),
            ]
        if self.n_arm:
            arm = s["arm_pos"]
            parts += [arm, s["arm_vel"],
                      (b.qpos[ahead, :self.n_arm] - arm[:, None]).reshape(n, -1)]
        obs = np.minimum(np.maximum(np.concatenate(parts, axis=1), -self.limit), self.limit)
        return np.nan_to_num(obs, nan=0.0).astype(np.float32)
