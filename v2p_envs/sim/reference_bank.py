"""References as flat arrays: every per-frame target the environments read, precomputed once.

Several RobotDemos (the imitator stage tracks all references of a hand) are concatenated along
time; an environment copy holds a reference index and a frame, and ``offset[ref] + frame`` indexes
every array, so a batch of copies on different references is served by one fancy-index.
Velocities are finite differences (``np.gradient``) of the reference, as used for the velocity
reward terms and the reference-state initialisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..demo import RobotDemo
from ..rotations import quat_to_matrix
from .floating_base import wrist_pose_from_qpos


def angular_velocity(rot: np.ndarray, fps: float) -> np.ndarray:
    """World angular velocity (T, 3) of a rotation sequence (T, 3, 3), central differences."""
    from scipy.spatial.transform import Rotation

    if len(rot) < 2:
        return np.zeros((len(rot), 3))
    step = Rotation.from_matrix(rot[1:] @ np.swapaxes(rot[:-1], -1, -2)).as_rotvec() * fps
    out = np.zeros((len(rot), 3))
    out[0], out[-1] = step[0], step[-1]
    out[1:-1] = 0.5 * (step[1:] + step[:-1])
    return out


def velocity(x: np.ndarray, fps: float) -> np.ndarray:
    return np.gradient(x, 1.0 / fps, axis=0) if len(x) > 1 else np.zeros_like(x)


@dataclass
class ReferenceBank:
    """Concatenated reference arrays; index with ``offset[ref] + frame``."""

    fps: float
    names: list[str]
    offset: np.ndarray  # (R,)
    length: np.ndarray  # (R,)
    qpos: np.ndarray  # (F, 6 + nj) kinematic reference
    qvel: np.ndarray  # (F, 6 + nj) its finite-difference velocity
    joint_pos: np.ndarray  # (F, nj)
    joint_vel: np.ndarray
    wrist_pos: np.ndarray  # (F, 3)
    wrist_rot: np.ndarray  # (F, 3, 3)
    wrist_linvel: np.ndarray
    wrist_angvel: np.ndarray
    tips: np.ndarray  # (F, n_tips, 3)
    level1: np.ndarray  # (F, n1, 3)
    level2: np.ndarray  # (F, n2, 3)
    ctrl: np.ndarray  # (F, nu) PD targets of the zero-residual replay
    object_pose: np.ndarray | None = None  # (F, n_obj, 7) all scene objects
    object_pos: np.ndarray | None = None  # (F, 3) manipulated object
    object_rot: np.ndarray | None = None  # (F, 3, 3)
    object_quat: np.ndarray | None = None  # (F, 4)
    object_linvel: np.ndarray | None = None
    object_angvel: np.ndarray | None = None
    tip_surface_m: np.ndarray | None = None  # (F, n_tips) signed distance of reference tips
    # Fused layouts (see TrackingCore.state): one gather and one norm serve every term.
    points: np.ndarray | None = None  # (F, P, 3) wrist, tips, level-1, level-2[, object]
    vel: np.ndarray | None = None  # (F, V) wrist lin, wrist ang, joints[, object lin, ang]
    rots: np.ndarray | None = None  # (F, Q, 3, 3) wrist[, object]
    slices: dict | None = None

    @property
    def n_refs(self) -> int:
        return len(self.offset)

    @classmethod
    def build(cls, demos: list[RobotDemo], hand: object, ctrl: list[np.ndarray],
              manipulated: str | None = None, object_def: object | None = None) -> ReferenceBank:
        """``ctrl[i]``: the PD targets (T_i, nu) of demo i; objects only with ``manipulated``."""
        fps = demos[0].fps
        if any(abs(d.fps - fps) > 1e-9 for d in demos):
            raise ValueError("all references of one environment need the same fps")
        levels = [lvl for _, _, lvl in hand.keypoint_sites if lvl != "tip"]
        l1 = [i for i, lvl in enumerate(levels) if lvl == "l1"]
        l2 = [i for i, lvl in enumerate(levels) if lvl == "l2"]
        parts: dict[str, list[np.ndarray]] = {k: [] for k in (
            "qpos", "qvel", "wrist_pos", "wrist_rot", "wrist_angvel", "tips", "l1", "l2")}
        for demo in demos:
            if demo.hand != hand.name or tuple(demo.joint_names) != tuple(hand.joint_names):
                raise ValueError(f"reference for hand {demo.hand!r} ({demo.n_joints} joints) does "
                                 f"not fit hand {hand.name!r} ({len(hand.joint_names)} joints)")
            pos, quat = wrist_pose_from_qpos(demo.qpos[:, :6])
            rot = np.asarray(quat_to_matrix(quat))
            parts["qpos"].append(demo.qpos)
            parts["qvel"].append(velocity(demo.qpos, fps))
            parts["wrist_pos"].append(pos)
            parts["wrist_rot"].append(rot)
            parts["wrist_angvel"].append(angular_velocity(rot, fps))
            parts["tips"].append(demo.tip_pos)
            parts["l1"].append(demo.keypoint_pos[:, l1])
            parts["l2"].append(demo.keypoint_pos[:, l2])
        cat = {k: np.concatenate(v) for k, v in parts.items()}
        length = np.array([d.n_frames for d in demos])
        bank = cls(
            fps=fps, names=[d.task for d in demos],
            offset=np.concatenate([[0], np.cumsum(length)[:-1]]), length=length,
            qpos=cat["qpos"], qvel=cat["qvel"], joint_pos=cat["qpos"][:, 6:],
            joint_vel=cat["qvel"][:, 6:], wrist_pos=cat["wrist_pos"], wrist_rot=cat["wrist_rot"],
            wrist_linvel=cat["qvel"][:, :3], wrist_angvel=cat["wrist_angvel"], tips=cat["tips"],
            level1=cat["l1"], level2=cat["l2"], ctrl=np.concatenate(ctrl))
        if manipulated is not None:
            bank._add_objects(demos, manipulated, object_def)
        bank._fuse()
        return bank

    def _fuse(self) -> None:
        nt, n1, n2 = self.tips.shape[1], self.level1.shape[1], self.level2.shape[1]
        nj = self.joint_pos.shape[1]
        points = [self.wrist_pos[:, None], self.tips, self.level1, self.level2]
        vel = [self.wrist_linvel, self.wrist_angvel, self.joint_vel]
        rots = [self.wrist_rot[:, None]]
        if self.object_pos is not None:
            points.append(self.object_pos[:, None])
            vel += [self.object_linvel, self.object_angvel]
            rots.append(self.object_rot[:, None])
        self.points = np.concatenate(points, axis=1)
        self.vel = np.concatenate(vel, axis=1)
        self.rots = np.concatenate(rots, axis=1)
        self.slices = {"tips": slice(1, 1 + nt), "level1": slice(1 + nt, 1 + nt + n1),
                       "level2": slice(1 + nt + n1, 1 + nt + n1 + n2),
                       "joint_vel": slice(6, 6 + nj)}

    def _add_objects(self, demos: list[RobotDemo], manipulated: str, object_def: object) -> None:
        pose = np.concatenate([d.object_pose for d in demos])
        k = list(demos[0].object_names).index(manipulated)
        self.object_pose = pose
        self.object_pos = pose[:, k, :3]
        self.object_quat = pose[:, k, 3:]
        self.object_rot = np.asarray(quat_to_matrix(self.object_quat))
        lin, ang = [], []
        for d in demos:
            p = d.object_pose[:, k]
            lin.append(velocity(p[:, :3], self.fps))
            ang.append(angular_velocity(np.asarray(quat_to_matrix(p[:, 3:])), self.fps))
        self.object_linvel = np.concatenate(lin)
        self.object_angvel = np.concatenate(ang)
        local = np.einsum("fji,fkj->fki", self.object_rot, self.tips - self.object_pos[:, None])
        sd = object_def.signed_distance(local.reshape(-1, 3))
        self.tip_surface_m = np.asarray(sd).reshape(local.shape[:2])
