"""The perceived demo of a task: its GT demo rendered, then perceived (``human_perceived.npz``).

:func:`perceive_task` renders ``human_gt`` from the static camera at :data:`VIDEO_SIZE` with the
skinned hand (depth, masks, K and extrinsics from the renderer) and runs
:func:`v2p_envs.perception.perceive.perceive` on it: HumanDemo(raw), source "video", the input
of the ``perceived`` reference variant (:mod:`v2p_envs.references`; ``v2p build --variant
perceived`` calls it where ``human_perceived.npz`` is missing). Deterministic for a given
machine (seeded trackers; float kernels may differ in the last bits across CPUs).
"""

from __future__ import annotations

from ..demo import HumanDemo

VIDEO_SIZE = (320, 240)  # what benchmarks/bench_perception_chain.py measured
CAMERA = "static"


def perceive_task(gt: HumanDemo, progress: bool = False) -> HumanDemo:
    """HumanDemo(raw) perceived from the rendered video of the GT demo ``gt``."""
    from ..perception.perceive import perceive
    from .video import render_video

    frames = render_video(gt, camera=CAMERA, size=VIDEO_SIZE)
    demo = perceive(frames.rgb, frames.K, gt.task, depth=frames.depth, labels=frames.labels,
                    label_names=frames.label_names, world_from_camera=frames.extrinsics,
                    fps=gt.fps, progress=progress)
    return demo.with_history("perceived_video", camera=CAMERA, size=list(VIDEO_SIZE),
                             gt_content_hash=gt.content_hash())
