"""Synthetic task data: scripted object paths, GT demo assembly, shipped files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from v2p_envs.demo import HumanDemo
from v2p_envs.paths import data_dir
from v2p_envs.rotations import geodesic_angle
from v2p_envs.synth.build import gt_geometry, synthesize_task
from v2p_envs.synth.task_motion import keyframes, object_path
from v2p_envs.tasks import TASK_NAMES, get_task


@pytest.mark.parametrize("task", TASK_NAMES)
def test_object_paths_follow_the_script(task):
    spec = get_task(task)
    path = object_path(task, fps=30.0)
    assert 3.0 <= path.times_s[-1] <= 8.0
    start = spec.manipulated
    np.testing.assert_allclose(path.pose[0, :3], start.initial_pos, atol=1e-9)
    if spec.goal_pos is not None:
        np.testing.assert_allclose(path.pose[-1, :3], spec.goal_pos, atol=1e-9)
    order = [p for i, p in enumerate(path.phase) if i == 0 or p != path.phase[i - 1]]
    assert order[:2] == ["approach", "grasp"] and order[-1] == "retreat"
    # the object rests while the hand approaches and closes, and after it lets go
    rest = path.frames("approach", "grasp")
    np.testing.assert_allclose(path.pose[rest, :3], path.pose[rest[:1], :3].repeat(len(rest), 0))
    assert path.pose[:, 2].min() >= min(start.initial_pos[2], 0.0) - 1e-9
    speed = np.linalg.norm(np.diff(path.pose[:, :3], axis=0), axis=1) * 30.0
    assert speed.max() < 1.0  # m/s: hand-held objects, not thrown
    turn = np.asarray(geodesic_angle(path.pose[1:, 3:], path.pose[:-1, 3:])) * 30.0
    assert turn.max() < 6.0  # rad/s
    assert keyframes(task)[0].t_s == 0.0


def _orange_demo() -> HumanDemo:
    gt, _, _ = synthesize_task("place_orange", seed=0, check=False)
    return gt


@pytest.fixture(scope="module")
def orange() -> HumanDemo:
    return _orange_demo()


def test_gt_demo_holds_the_grasp_rigidly(orange):
    from v2p_envs.rotations import quat_to_matrix

    k = list(orange.object_names).index("orange")
    holding = np.flatnonzero(orange.contact.any(axis=1))
    assert len(holding) > 30
    obj_rot = np.asarray(quat_to_matrix(np.asarray(orange.object_pose[holding, k, 3:])))
    rel = np.einsum("tji,tj->ti", obj_rot, orange.wrist_pos[holding] - orange.object_pose[
        holding, k, :3])
    assert np.ptp(rel, axis=0).max() < 1e-9  # the wrist is fixed in the object frame


def test_gt_demo_geometry_meets_the_targets(orange):
    geo = gt_geometry(orange)
    assert geo["max_penetration_mm"] <= 2.0
    assert geo["max_table_penetration_mm"] <= 2.0
    assert geo["contact_tip_distance_max_mm"] <= 3.0


def test_gt_demo_closes_then_holds_before_lifting(orange):
    from v2p_envs.synth.task_motion import SQUEEZE_S, object_path

    phase = np.array(object_path("place_orange").phase)
    holding = orange.contact.any(axis=1)
    grasp = np.flatnonzero(phase == "grasp")
    # contact (and the squeeze) starts in the grasp phase, a squeeze hold before the lift
    held_in_grasp = holding[grasp]
    assert held_in_grasp[-1] and not held_in_grasp[0]
    assert held_in_grasp.sum() == pytest.approx(SQUEEZE_S * 30.0, abs=1.5)
    wrist = np.linalg.norm(np.diff(orange.wrist_pos, axis=0), axis=1)
    assert wrist.max() < 0.02  # m per frame: no jumps anywhere (the old clearance back-off)


def test_shipped_files_regenerate(orange):
    again = _orange_demo()  # deterministic on one machine: bit-identical
    for name in ("wrist_pos", "wrist_quat", "keypoints", "hand_pose", "object_pose"):
        np.testing.assert_array_equal(getattr(orange, name), getattr(again, name), err_msg=name)
    folder = data_dir("trajectories") / "place_orange"
    shipped = HumanDemo.load(folder / "human_gt.npz")
    # across machines within 0.5 mm / 5 mrad: the grasp closure's Adam steps turn the last bits
    # of torch's float64 kernels (AVX2 vs AVX-512) into up to 1.3e-4 m (measured, 8 tasks)
    for name, tol in (("wrist_pos", 1e-6), ("wrist_quat", 1e-6), ("keypoints", 5e-4),
                      ("hand_pose", 5e-3), ("object_pose", 1e-9)):
        np.testing.assert_allclose(getattr(orange, name), getattr(shipped, name), atol=tol,
                                   rtol=0, err_msg=name)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["seed"] == 0 and manifest["n_frames"] == orange.n_frames


@pytest.mark.parametrize("task", TASK_NAMES)
def test_every_task_ships_gt_raw_and_manifest(task):
    folder = data_dir("trajectories") / task
    gt = HumanDemo.load(folder / "human_gt.npz")
    raw = HumanDemo.load(folder / "human_raw.npz")
    assert gt.task == raw.task == task and gt.n_frames == raw.n_frames
    assert gt.source == "synthetic-gt" and raw.source == "synthetic-estimate"
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["gt_geometry"]["max_penetration_mm"] <= 2.0
    assert "replay_gt_arti_mano" in manifest and "raw_errors" in manifest


@pytest.mark.parametrize("task", ["place_orange", "hold_microphone"])
def test_retreat_releases_before_withdrawing(task):
    """In the retreat the fingers open first; the wrist starts backing off after the task's
    release lag (the microphone waits until the fingers are mostly open)."""
    from v2p_envs.synth.gt_demo import WRIST_LEAD
    from v2p_envs.synth.task_motion import RELEASE_LAG

    gt = HumanDemo.load(data_dir("trajectories") / task / "human_gt.npz")
    idx = np.flatnonzero(np.array(object_path(task).phase) == "retreat")
    opening = idx[: len(idx) // 2]  # the first half of the retreat opens the hand
    before = idx[0] - 1
    wrist = np.linalg.norm(gt.wrist_pos[opening] - gt.wrist_pos[opening[0]], axis=1)
    fingers = np.abs(gt.hand_pose[opening] - gt.hand_pose[before]).max(axis=(1, 2))
    first_wrist = int(np.argmax(wrist > 5e-4))  # the first frame the wrist has backed off
    lag = RELEASE_LAG.get(task, 1.0 - WRIST_LEAD)
    assert fingers[first_wrist - 1] > 0.0  # the fingers were opening while the wrist stayed
    assert first_wrist / len(opening) == pytest.approx(lag, abs=1.5 / len(opening))
