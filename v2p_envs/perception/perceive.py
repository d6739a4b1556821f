"""Video -> HumanDemo(raw): the hand tracker, the object tracker of every task object seen in the
masks, and the world frame, assembled into the contract the refinement chain takes.

Inputs per frame: ``rgb`` (T, H, W, 3) uint8; ``depth`` (T, H, W) z-depth metres (needed for the
objects: their metric pose comes from depth; without it only the hand is tracked and the call
fails naming the option); ``labels`` (T, H, W) integer ids with ``label_names`` {id: task object
instance name} (masks from a file: the synthetic videos' ``*_gt.npz`` hold them); ``K`` (3, 3).

World frame: ``world_from_camera`` (4, 4) or (T, 4, 4), OpenCV camera axes (the synthetic
videos' ``extrinsics``); without it, a static camera is assumed and the table plane fixes the
frame: a RANSAC plane through the frame-0 depth pixels that are neither hand nor object, z along
its normal towards the camera, origin under the camera centre, x along the camera's x projected
onto the plane (rule of :func:`table_frame`). The manipulated object is tracked with the paper's
fusion, the other objects (targets, scenery) with ICP alone (they rarely move, and ICP is 3-4x
cheaper). A symmetric object's track keeps only its observable rotation
(:mod:`v2p_envs.perception.symmetry`: a sphere's first rotation, an axial object's axis).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from v2p_envs.demo import HumanDemo
from v2p_envs.perception import fusion, icp
from v2p_envs.perception.depth import back_project

STAGE = "perception"


def table_frame(depth: np.ndarray, K: np.ndarray, mask: np.ndarray, seed: int = 0,
                iterations: int = 300, tol_m: float = 0.004) -> np.ndarray:
    """World-from-camera (4, 4) of a static camera from the table plane seen in ``depth``
    (pixels where ``mask`` is True): see the module docstring for the axes."""
    pts = back_project(depth, K, mask)
    if len(pts) < 100:
        raise ValueError(f"only {len(pts)} table depth pixels: cannot fit the table plane; "
                         "pass the camera extrinsics instead")
    rng = np.random.default_rng(seed)
    sample = pts[rng.choice(len(pts), min(len(pts), 20000), replace=False)]
    best, best_n = None, -1
    for _ in range(iterations):
        a, b, c = sample[rng.choice(len(sample), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-9:
            continue
        n /= np.linalg.norm(n)
        inliers = np.abs((sample - a) @ n) < tol_m
        if inliers.sum() > best_n:
            best, best_n = inliers, int(inliers.sum())
    assert best is not None
    plane = sample[best]
    centre = plane.mean(axis=0)
    normal = np.linalg.svd(plane - centre, full_matrices=False)[2][2]
    if normal @ -centre < 0:  # towards the camera (the camera sits at the origin)
        normal = -normal
    x = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
    x /= np.linalg.norm(x)
    y = np.cross(normal, x)
    cam_from_world = np.eye(4)
    cam_from_world[:3, :3] = np.stack([x, y, normal], axis=1)
    cam_from_world[:3, 3] = -(normal @ -centre) * normal  # the camera centre's foot on the plane
    return np.linalg.inv(cam_from_world)


def _world(world_from_camera: Any, n: int) -> np.ndarray:
    ext = np.asarray(world_from_camera, dtype=float)
    if ext.shape == (4, 4):
        return np.tile(ext, (n, 1, 1))
    if ext.shape != (n, 4, 4):
        raise ValueError(f"camera extrinsics: expected (4, 4) or ({n}, 4, 4), got {ext.shape}")
    return ext


def perceive(rgb: np.ndarray, K: np.ndarray, task: str, *, depth: np.ndarray | None,
             labels: np.ndarray | None, label_names: Mapping[int, str] | None,
             world_from_camera: Any = None, fps: float = 30.0, side: str | None = None,
             hand_config: Any = None, object_config: fusion.FusionConfig | None = None,
             progress: bool = True) -> HumanDemo:
    """HumanDemo(raw) (source "video") of one video; module docstring for the inputs.
    Every check runs before the (long) tracking starts; nothing is written here."""
    from v2p_envs.objects import get_object
    from v2p_envs.perception.hand import track_hand
    from v2p_envs.perception.hand_demo import camera_hand_demo
    from v2p_envs.perception.symmetry import observable_rotations
    from v2p_envs.rotations import matrix_to_quat
    from v2p_envs.tasks import get_task

    spec = get_task(task)
    rgb = np.asarray(rgb)
    if rgb.ndim != 4 or rgb.shape[-1] != 3 or rgb.dtype != np.uint8 or len(rgb) == 0:
        raise ValueError(f"video: expected (T, H, W, 3) uint8 frames, got {rgb.shape} "
                         f"{rgb.dtype}")
    n, h, w = rgb.shape[:3]
    if depth is None:
        raise ValueError("object poses need a depth stream (--depth): monocular depth networks "
                         "are not available here")
    depth = np.asarray(depth, dtype=np.float32)
    if depth.shape != (n, h, w):
        raise ValueError(f"depth: expected ({n}, {h}, {w}) to match the video, got "
                         f"{depth.shape}")
    if labels is None or label_names is None:
        raise ValueError("object masks are needed (--masks: an npz with labels (T, H, W) and "
                         "label ids/names)")
    labels = np.asarray(labels)
    if labels.shape != (n, h, w):
        raise ValueError(f"masks: expected ({n}, {h}, {w}) to match the video, got "
                         f"{labels.shape}")
    by_name = {name: int(i) for i, name in label_names.items()}
    objects = [o for o in spec.objects if o.name in by_name]
    if spec.manipulated.name not in by_name:
        raise ValueError(f"masks: no label for {task}'s manipulated object "
                         f"{spec.manipulated.name!r}; labels: {sorted(by_name)}")
    from_table = world_from_camera is None
    if from_table:
        hand_or_obj = np.isin(labels[0], [by_name[o.name] for o in objects])
        if "hand" in by_name:
            hand_or_obj |= labels[0] == by_name["hand"]
        table = (labels[0] == by_name["scene"]) if "scene" in by_name else ~hand_or_obj
        world_from_camera = table_frame(depth[0], K, table)
    ext = _world(world_from_camera, n)

    est = track_hand(rgb, K, depth, side, fps, hand_config)
    demo = camera_hand_demo(est, task, world_from_camera=ext)
    config = object_config or fusion.FusionConfig()
    poses, notes = [], []
    for obj in objects:
        mode = "fusion" if obj.role == "manipulated" else "icp"
        obj_def = get_object(obj.object_name)
        res = fusion.track_object(rgb, depth, labels == by_name[obj.name], K,
                                  icp.object_model(obj.object_name), mode, config,
                                  progress=progress)
        world = ext @ res.poses
        # the spin of a symmetric model is unobservable: keep only what was seen (symmetry.py)
        world[:, :3, :3] = observable_rotations(world[:, :3, :3], obj_def.symmetry)
        poses.append(np.concatenate([world[:, :3, 3], matrix_to_quat(world[:, :3, :3])], 1))
        notes.append({"object": obj.name, "mode": mode, "eta": res.eta,
                      "mean_score": float(res.score.mean()), "seconds": round(res.seconds, 2)})
    history = {"stage": STAGE, "objects": notes, "frames": n, "table_frame": from_table}
    return demo.replace(object_names=tuple(o.name for o in objects),
                        object_pose=np.stack(poses, axis=1),
                        history=(*demo.history, history))
