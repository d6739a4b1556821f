"""``v2p perceive`` and :func:`v2p_envs.perception.perceive.perceive` on the shipped sample clip
(place_orange, 320x240, rendered with the skinned hand) against its ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from v2p_envs.cli import main
from v2p_envs.perception import metrics

ROOT = Path(__file__).resolve().parents[1]
CLIP = ROOT / "trajectories" / "place_orange" / "sample_static"
GT_OFFSET = 30  # the clip starts 1.0 s into the GT demo (trajectories/README.md)


def _models_or_skip() -> None:
    from v2p_envs.perception.models import MODEL_FILES, ModelFilesMissing, model_path

    try:
        for key in MODEL_FILES:
            model_path(key)
    except ModelFilesMissing as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def clip():
    import imageio.v2 as imageio

    from v2p_envs.synth.video import load_gt

    gt = load_gt(f"{CLIP}_gt.npz")
    rgb = np.stack([f for f in imageio.get_reader(f"{CLIP}.mp4")])[..., :3]  # noqa: C416
    return rgb[:, :240, :320], gt


def test_perceive_recovers_hand_and_objects(clip):
    _models_or_skip()
    from v2p_envs.demo import load_demo
    from v2p_envs.perception.perceive import perceive

    rgb, gt = clip
    n = 24
    demo = perceive(rgb[:n], gt["K"], "place_orange", depth=gt["depth"][:n],
                    labels=gt["labels"][:n], label_names=gt["label_names"],
                    world_from_camera=gt["extrinsics"][:n], fps=30.0, progress=False)
    truth = load_demo(ROOT / "trajectories" / "place_orange" / "human_gt.npz")
    kp = truth.keypoints[GT_OFFSET:GT_OFFSET + n]
    assert demo.source == "video" and demo.keypoints.shape == kp.shape
    assert metrics.mpjpe(demo.keypoints, kp) < 0.025  # the target with depth
    assert demo.object_names == ("orange", "plate")
    for i, name in enumerate(demo.object_names):
        j = truth.object_names.index(name)
        err = np.linalg.norm(demo.object_pose[:, i, :3]
                             - truth.object_pose[GT_OFFSET:GT_OFFSET + n, j, :3], axis=1)
        assert err.max() < 0.01, name
    # the orange is a sphere: its spin is not seen, so none is reported (perception/symmetry.py)
    np.testing.assert_array_equal(demo.object_pose[:, 0, 3:],
                                  np.tile(demo.object_pose[0, 0, 3:], (n, 1)))
    assert demo.history[-1]["stage"] == "perception"


def test_perceive_table_frame_puts_the_table_at_z0(clip):
    from v2p_envs.perception.perceive import table_frame

    rgb, gt = clip
    scene = gt["labels"][0] == 1
    est = table_frame(gt["depth"][0], gt["K"], scene)
    from v2p_envs.perception.depth import back_project

    pts = back_project(gt["depth"][0], gt["K"], scene)
    world = pts @ est[:3, :3].T + est[:3, 3]
    assert np.abs(np.median(world[:, 2])) < 0.002
    # z up: the camera is above the table
    assert est[2, 3] > 0.1
    # the same plane as the GT extrinsics: z axes agree
    assert np.degrees(np.arccos(np.clip(est[2, :3] @ gt["extrinsics"][0][2, :3], -1, 1))) < 1.0


def test_cli_errors_name_the_problem_and_write_nothing(tmp_path, capsys):
    out = tmp_path / "human_raw.npz"
    common = ["--task", "place_orange", "--intrinsics", f"{CLIP}_gt.npz", "-o", str(out)]
    assert main(["perceive", f"{CLIP}.mp4", *common]) == 2  # no depth
    assert "depth" in capsys.readouterr().err
    assert main(["perceive", str(tmp_path / "none.mp4"), *common]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not an npz")
    assert main(["perceive", f"{CLIP}.mp4", "--depth", str(bad), *common]) == 2
    assert "npz" in capsys.readouterr().err
    assert main(["perceive", f"{CLIP}.mp4", *common[:-2], "--task", "nope", "-o",
                 str(out)]) == 2
    assert not out.exists()
