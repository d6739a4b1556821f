"""Object-track consolidation: jumps re-filled, rests held still and lifted, motion continuous."""

from __future__ import annotations

import numpy as np
import pytest

from v2p_envs.demo import HumanDemo
from v2p_envs.paths import data_dir
from v2p_envs.refine.object_track import ObjectTrackConfig, consolidate_objects


@pytest.fixture(scope="module")
def gt() -> HumanDemo:
    return HumanDemo.load(data_dir("trajectories") / "place_orange" / "human_gt.npz")


def _with_track(demo: HumanDemo, pos: np.ndarray) -> HumanDemo:
    pose = np.array(demo.object_pose)
    pose[:, 0, :3] = pos
    return demo.replace(object_pose=pose)


def _refilled_rest(pos: np.ndarray) -> np.ndarray:
    keep = np.ones(len(pos), bool)
    keep[40:48] = False  # the jump
    return pos[keep]


def test_jittery_jumping_rest_becomes_one_pose_and_a_sunk_object_is_lifted(gt):
    rng = np.random.default_rng(0)
    n = gt.n_frames
    pos = np.tile(gt.object_pose[0, 0, :3], (n, 1)) + rng.normal(0, 0.0037, (n, 3))
    pos[:, 2] -= 0.01  # a shared depth error sinks the orange 1 cm into the table
    pos[40:48] += [0.08, 0.0, 0.0]  # an 8-frame tracker jump
    out, info = consolidate_objects(_with_track(gt, pos))
    track = out.object_pose[:, 0, :3]
    assert info["objects"]["orange"]["rests"] == [[0, n - 1]]  # it never moved
    assert np.ptp(track, axis=0).max() == 0.0  # one pose for the whole demo
    assert info["objects"]["orange"]["outlier_frames"] >= 8
    radius = 0.036
    assert track[0, 2] == pytest.approx(radius, abs=1e-3)  # resting on the table top
    # moved along the camera ray through the (robust) estimate, as a depth error moves it
    estimate = np.median(_refilled_rest(pos), axis=0)
    centre = np.median(np.asarray(gt.camera_extrinsics)[:, :3, 3], axis=0)
    ray, move = estimate - centre, track[0] - estimate
    cos = ray @ move / (np.linalg.norm(ray) * np.linalg.norm(move))
    assert abs(cos) > 0.999 and 0.005 < np.linalg.norm(move) < 0.05


def test_motion_between_rests_is_kept_and_continuous(gt):
    rng = np.random.default_rng(1)
    noisy = gt.object_pose[:, 0, :3] + rng.normal(0, 0.0037, (gt.n_frames, 3))
    out, info = consolidate_objects(_with_track(gt, noisy))
    track = out.object_pose[:, 0, :3]
    first, last = info["objects"]["orange"]["rests"][0][1], info["objects"]["orange"]["rests"][1][0]
    assert first < last
    step = np.linalg.norm(np.diff(track, axis=0), axis=1)
    gt_step = np.linalg.norm(np.diff(gt.object_pose[:, 0, :3], axis=0), axis=1)
    assert step.max() < gt_step.max() + 0.006  # no jump at the rests' ends
    err = np.linalg.norm(track - gt.object_pose[:, 0, :3], axis=1)
    assert err.max() < 0.02 and err.mean() < 0.006  # the lift and placement are kept
    assert np.abs(np.linalg.norm(out.object_pose[:, 0, 3:], axis=1) - 1.0).max() < 1e-9


def test_consolidation_is_deterministic_and_recorded(gt):
    a, _ = consolidate_objects(gt, ObjectTrackConfig())
    b, _ = consolidate_objects(gt, ObjectTrackConfig())
    np.testing.assert_array_equal(a.object_pose, b.object_pose)
    assert a.history[-1]["stage"] == "object_track"


def test_c1_and_its_ablation_run_on_the_consolidated_track():
    from v2p_envs.refine import refine_geometric
    from v2p_envs.refine.config import GeometricConfig

    raw = HumanDemo.load(data_dir("trajectories") / "hammer" / "human_raw.npz")
    expected, _ = consolidate_objects(raw)
    ablation = refine_geometric(raw, GeometricConfig(stages=())).demo  # "w/o C1" keeps it
    np.testing.assert_array_equal(ablation.object_pose, expected.object_pose)
    np.testing.assert_array_equal(ablation.wrist_pos, raw.wrist_pos)
    shipped = HumanDemo.load(data_dir("trajectories") / "hammer" / "human_refined.npz")
    # the shipped file was made on another CPU: float64 kernels differ in the last bits
    np.testing.assert_allclose(shipped.object_pose, expected.object_pose, atol=1e-12, rtol=0)


def test_a_rest_on_another_object_touches_it_and_nothing_interpenetrates():
    """The estimate sank the orange 3.9 mm into the plate at its last rest and the hammer's
    handle 3.8 mm into its rest; consolidated, each touches (within 0.5 mm, MuJoCo's gap)."""
    from v2p_envs.objects import get_object
    from v2p_envs.refine.object_track import _Pair
    from v2p_envs.tasks import get_task

    last = {}
    for task, a, b in (("place_orange", "orange", "plate"), ("hammer", "hammer", "rest")):
        raw = HumanDemo.load(data_dir("trajectories") / task / "human_raw.npz")
        out, _ = consolidate_objects(raw)
        names = {o.name: o.object_name for o in get_task(task).objects}
        pair = _Pair((get_object(names[a]), get_object(names[b])))
        i, j = list(out.object_names).index(a), list(out.object_names).index(b)
        pose = np.asarray(out.object_pose)
        gaps = [pair.gap((pose[f, i], pose[f, j])) for f in (0, out.n_frames - 1)]
        assert min(gaps) >= -5e-4, (task, gaps)
        last[task] = gaps[1]
    assert abs(last["place_orange"]) <= 5e-4  # put down on the plate: in touch, not floating


def test_an_accurate_track_keeps_its_rests_and_a_stacked_block_stays_stacked():
    """A track as exact as the GT (an accurate tracker): each rest lasts until the take-off
    (not one frame), and the block put down exactly on its twin stays on it, not on the
    table 5 cm below."""
    gt = HumanDemo.load(data_dir("trajectories") / "stack_blocks" / "human_gt.npz")
    out, info = consolidate_objects(gt)
    (a0, a1), (b0, b1) = info["objects"]["block"]["rests"]
    assert a0 == 0 and a1 > 40 and b1 == gt.n_frames - 1 and b0 < gt.n_frames - 20
    k = list(gt.object_names).index("block")
    err = np.linalg.norm(out.object_pose[:, k, :3] - gt.object_pose[:, k, :3], axis=1)
    assert err.max() < 0.002
