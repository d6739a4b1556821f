"""The hand-object geometry that the geometric refinement scores: contact pads, collision points,
the manipulated object's pose and signed distance, and the camera centres.

**Hand points** come from :class:`v2p_envs.hand_geometry.HandGeometry` (the capsule model
that grasp synthesis and the GT checks use), posed by the MANO-convention FK of
:class:`v2p_envs.human.HumanHand` (batched, torch-differentiable):

* *pads* (T, 5, 3): each finger's contact point on the palmar surface of its distal capsule
  (thumb..little). These are the paper's ``v_f``: the fingertip site that touches an object, on
  the skin, rather than the tip joint (inside the finger) or the tip vertex (the nail end).
* *collision points* (T, S, 3) with radii (S,): axis samples of every capsule (fingers, palm fan,
  heel) every ``spacing_m``; a point's clearance is ``sdf - radius`` (negative = penetration).

A left hand is handled by mirroring: ``FK_left(mirror θ, M R M, M t) = M FK_right(θ, R, t)`` with
``M = diag(-1, 1, 1)`` (see :mod:`v2p_envs.human`), applied to the right-hand capsule model.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from v2p_envs import rotations
from v2p_envs.demo import HumanDemo
from v2p_envs.human import FINGERS, HumanHand, mirror_hand_pose, mirror_wrist_rot
from v2p_envs.objects import get_object
from v2p_envs.refine.sdf import PrimitiveSDF
from v2p_envs.tasks import get_task

PALM_WEIGHT = 20.0  # penetration weight of palm/heel points (fingers use their finger weight)
_MIRROR = np.array([-1.0, 1.0, 1.0])


def _torch() -> Any:
    import torch

    return torch


class JointFrames(NamedTuple):
    """Posed joint frames of a hand trajectory (torch): every hand point is rigid in one."""

    rot: Any  # (F, 16, 3, 3) world rotation of each MANO joint frame
    trans: Any  # (F, 16, 3) world origin of each MANO joint frame
    keypoints: Any  # (F, 21, 3) world keypoints


class HandObjectModel:
    """Geometry of one demo's hand and manipulated object (see the module docstring).

    :param demo: a HumanDemo with a task whose manipulated object is in ``object_names``.
    :param spacing_m: spacing of the capsule axis samples used as collision points.
    :raises ValueError: the demo has no task / objects, or the manipulated object is missing.
    """

    def __init__(self, demo: HumanDemo, spacing_m: float = 0.006) -> None:
        from v2p_envs.hand_geometry import HandGeometry

        torch = _torch()
        if not demo.task:
            raise ValueError("geometric refinement needs a task demo (task is '': hand only)")
        spec = get_task(demo.task)
        name = spec.manipulated.name
        if name not in demo.object_names:
            raise ValueError(
                f"demo of task {demo.task!r} has no pose of its manipulated object {name!r} "
                f"(object_names {list(demo.object_names)})"
            )
        self.demo = demo
        self.side = demo.side
        self.object_index = list(demo.object_names).index(name)
        self.object_def = get_object(spec.manipulated.object_name)
        # A vessel is its outer hull here: a watertight reconstruction from one view does not
        # see the cavity's depth, and the thin-walled cavity is a trap for the solver (a finger
        # an estimate put through the wall sits inside, between wall, bottom and table).
        shape = (self.object_def.solid_hull(self.object_def.vessel_parts())
                 if self.object_def.hollow else self.object_def)
        self.sdf = PrimitiveSDF(shape)
        self.geo = HandGeometry(HumanHand("right", use_env=False), np.asarray(demo.hand_shape))
        pose = np.array(demo.object_pose[:, self.object_index])
        self.obj_pos = torch.as_tensor(pose[:, :3])
        self.obj_rot = torch.as_tensor(np.asarray(rotations.quat_to_matrix(pose[:, 3:])))
        # Collision points: capsule axis samples every spacing_m, each rigid in its capsule's
        # joint frame (a and b are), then the five pads; local offsets from the joint origin.
        geo = self.geo
        a, b = np.asarray(geo._local_a), np.asarray(geo._local_b)
        counts = np.maximum(2, np.ceil(np.linalg.norm(b - a, axis=1) / spacing_m).astype(int) + 1)
        cap = np.repeat(np.arange(geo.n_capsules), counts)
        t = np.concatenate([np.linspace(0, 1, c) for c in counts])[:, None]
        local = np.concatenate([a[cap] + t * (b - a)[cap], np.asarray(geo._local_pads)])
        self.local = torch.as_tensor(local)  # (S + 5, 3)
        self.parent = torch.as_tensor(np.r_[geo.capsule_parents[cap], geo._pad_parent])
        self.n_points = len(cap)  # S collision points; pads are points S..S+4
        self.radii = torch.as_tensor(geo.radii[cap])
        names = [n.rstrip("0123456789") for n in geo.capsule_names]
        finger_of = np.array([FINGERS.index(n) if n in FINGERS else -1 for n in names])
        self.point_finger = finger_of[cap]  # -1: palm / heel
        self.pad_ids = torch.arange(self.n_points, self.n_points + 5)
        self.camera_centre, self.pivot = _pivots(demo)

    @property
    def n_frames(self) -> int:
        return self.demo.n_frames

    def point_weights(self, finger_weights: tuple[float, ...]) -> Any:
        """Penetration weight (S,) of each collision point: its finger's weight, palm 20."""
        w = [finger_weights[f] if f >= 0 else PALM_WEIGHT for f in self.point_finger]
        return _torch().as_tensor(np.array(w, dtype=float))

    def frames(self, hand_pose: Any, wrist_rot: Any, wrist_pos: Any) -> JointFrames:
        """Joint frames (torch, differentiable) of θ (F, 15, 3), R (F, 3, 3), t (F, 3)."""
        beta = _torch().as_tensor(np.array(self.geo.hand_shape), dtype=wrist_pos.dtype)
        if self.side == "left":  # FK_left(θ', M R M, M t) = M FK_right(θ, R, t): pose mirrored
            hand_pose, wrist_rot = mirror_hand_pose(hand_pose), mirror_wrist_rot(wrist_rot)
            wrist_pos = wrist_pos * _torch().as_tensor(_MIRROR, dtype=wrist_pos.dtype)
        if hand_pose.dim() == 3 and wrist_rot.dim() == 3:  # (F, ...): the fused chain
            from v2p_envs.refine.fused import hand_frames

            rot, trans, kp = hand_frames(self.geo.hand, hand_pose, beta, wrist_rot, wrist_pos)
        else:
            fk = self.geo.hand.forward(hand_pose, beta, wrist_rot, wrist_pos,
                                       return_transforms=True)
            rot, trans, kp = fk.transforms[..., :3, :3], fk.transforms[..., :3, 3], fk.keypoints
        if self.side == "left":
            kp = kp * _torch().as_tensor(_MIRROR, dtype=kp.dtype)
        return JointFrames(rot, trans, kp)

    def points(self, fr: JointFrames, rows: Any, ids: Any) -> Any:
        """World positions (...,) + (3,) of hand points ``ids`` at frame rows ``rows`` (index
        tensors of one shape; ids < S collision points, S..S+4 the pads)."""
        par = self.parent[ids]
        rot, org, loc = fr.rot[rows, par], fr.trans[rows, par], self.local[ids]
        out = (rot * loc[..., None, :]).sum(-1) + org
        if self.side == "left":
            out = out * _torch().as_tensor(_MIRROR, dtype=out.dtype)
        return out

    def object_table(self, fr: JointFrames, frames: Any) -> Any:
        """(F * 16, 12) rows ``[R e_x, R e_y, R e_z, t]`` (the columns of R, then t) of every
        joint frame in the manipulated object's frame at ``frames`` (F,): a point rigid in joint
        j of row f is at ``R p_local + t`` in object coordinates (a left hand's mirror folded
        in). Gathering one row per point is the cheapest differentiable way to pose a sparse set
        of points (:func:`v2p_envs.refine.fused.table_points`)."""
        torch = _torch()
        rot, org = fr.rot, fr.trans
        if self.side == "left":
            m = torch.as_tensor(_MIRROR, dtype=rot.dtype)
            rot, org = rot * m[:, None], org * m
        orot, opos = self.obj_rot[frames], self.obj_pos[frames]
        cols = torch.einsum("fji,fkjl->fkli", orot, rot)  # (R_obj^T R_j)^T: rows are columns
        t = torch.einsum("fji,fkj->fki", orot, org - opos[:, None])
        return torch.cat([cols.flatten(-2), t], -1).reshape(-1, 12)

    def table_rows(self, rows: Any, ids: Any) -> tuple[Any, Any]:
        """For :meth:`object_table`: the table row of each point (flat) and its local offset."""
        flat_rows, flat_ids = rows.reshape(-1), ids.reshape(-1)
        return flat_rows * 16 + self.parent[flat_ids], self.local[flat_ids]

    def all_points(self, fr: JointFrames) -> tuple[Any, Any]:
        """(pads (F, 5, 3), collision points (F, S, 3)), world."""
        torch = _torch()
        n = fr.rot.shape[0]
        rows = torch.arange(n)[:, None].expand(n, self.n_points + 5)
        ids = torch.arange(self.n_points + 5)[None].expand(n, -1)
        pts = self.points(fr, rows, ids)
        return pts[:, self.n_points:], pts[:, : self.n_points]

    def to_object(self, points: Any, frames: Any) -> Any:
        """World points (F, N, 3) at ``frames`` (F,) into the manipulated object's frame."""
        rot, pos = self.obj_rot[frames], self.obj_pos[frames]
        return _torch().einsum("fni,fij->fnj", points - pos[:, None], rot)

    def signed_distance(self, points: Any, frames: Any, prims: Any = None) -> Any:
        """Signed distance (F, N) of world points (F, N, 3) at ``frames`` to the object."""
        local = self.to_object(points, frames)
        return self.sdf(local, prims) if prims is not None else self.sdf.full(local)


def _pivots(demo: HumanDemo) -> tuple[np.ndarray, str]:
    """Per-frame camera centre (T, 3), the pivot of the depth scale, and where it came from:
    the demo's ``camera_extrinsics`` (world-from-camera) or the synthetic rig's fallback camera
    that the monocular-error model assumes when a demo has none."""
    if demo.camera_extrinsics is not None:
        return np.array(demo.camera_extrinsics[:, :3, 3]), "camera_extrinsics"
    from v2p_envs.camera import fallback_camera_extrinsics

    centre = fallback_camera_extrinsics()[:3, 3]
    return np.tile(centre, (demo.n_frames, 1)), "fallback_camera"
