"""Retargeting: round trip on the robot's own motion, limits/couplings, keypoint-only input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from v2p_envs.demo import HumanDemo, RobotDemo
from v2p_envs.hands import HAND_NAMES
from v2p_envs.human import HumanHand
from v2p_envs.retarget import Retargeter, RetargetError, repair_glitches, retarget
from v2p_envs.rotations import axis_angle_to_matrix, matrix_to_quat


def _wrist_path(n: int) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) / 30.0
    rotvec = np.stack([0.3 * np.sin(t), 0.2 * np.cos(0.7 * t), 0.5 * np.sin(0.3 * t)], 1)
    pos = np.stack([0.1 * np.sin(t), 0.02 * t, 0.2 + 0.05 * np.cos(t)], 1)
    return axis_angle_to_matrix(rotvec), pos


def robot_motion_demo(rt: Retargeter, n: int = 120, seed: int = 0):
    """A human demo whose mapped keypoints are exactly reachable: made from the robot's own FK."""
    rng = np.random.default_rng(seed)
    lo, hi = rt._lower.numpy(), rt._upper.numpy()
    t = np.arange(n) / 30.0
    phase = rng.uniform(0, 2 * np.pi, size=lo.size)
    freq = rng.uniform(0.2, 0.8, size=lo.size)
    u = lo + (hi - lo) * (0.5 + 0.4 * np.sin(2 * np.pi * freq * t[:, None] + phase))
    q = rt.joints_from_u(torch.as_tensor(u))
    h = rt.hand.human_to_robot_wrist
    sites = rt.fk.forward(q).numpy() @ h[:3, :3].T + h[:3, 3]
    c = rt._knuckle_centre
    local = np.tile(np.asarray(rt._human.rest_keypoints()), (n, 1, 1))
    local[:, rt._human_idx] = c + (sites - c) / rt.keypoint_scale[:, None]
    rot, pos = _wrist_path(n)
    world = np.einsum("tij,tkj->tki", rot, local) + pos[:, None]
    demo = HumanDemo(task="", fps=30.0, wrist_pos=pos, wrist_quat=matrix_to_quat(rot),
                     keypoints=world, side=rt.hand.side)
    return demo, q.numpy()


def random_human_demo(n: int = 40, seed: int = 1, side: str = "right") -> HumanDemo:
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-0.6, 0.9, size=(n, 15, 3))
    rot, pos = _wrist_path(n)
    kp = HumanHand(side=side, use_env=False).forward(theta, wrist_rot=rot, wrist_pos=pos)
    return HumanDemo(task="", fps=30.0, wrist_pos=pos, wrist_quat=matrix_to_quat(rot),
                     keypoints=kp, hand_pose=theta, side=side)


@pytest.fixture(scope="module", params=HAND_NAMES)
def retargeter(request) -> Retargeter:
    return Retargeter(request.param)


def test_round_trip_recovers_the_robot_motion(retargeter):
    demo, _ = robot_motion_demo(retargeter)
    out = retargeter(demo)
    assert isinstance(out, RobotDemo) and out.hand == retargeter.hand.name
    quality = out.quality["retarget"]
    assert quality["tip_error_mean_mm"] < 1.0
    assert max(f["max"] for f in quality["tip_error_mm"].values()) < 4.0
    assert quality["max_joint_step_rad"] < 0.3
    # the wrist follows the human wrist through the hand's transform
    assert out.tip_pos.shape == (demo.n_frames, len(retargeter.hand.fingers), 3)
    assert out.keypoint_pos.shape[1] == sum(
        1 for _, _, level in retargeter.hand.keypoint_sites if level != "tip")


def test_limits_and_couplings_hold_on_random_human_poses(retargeter):
    out = retargeter(random_human_demo())
    q = out.joint_qpos
    lo, hi = retargeter.hand.joint_limits.T
    assert (q >= lo - 1e-9).all() and (q <= hi + 1e-9).all()
    np.testing.assert_allclose(retargeter.hand.enforce_couplings(q), q, atol=1e-9)
    assert out.quality["retarget"]["joint_limit_margin_rad"] >= -1e-9
    assert out.quality["retarget"]["coupling_violation_rad"] < 1e-9


def test_tendon_split_is_even_for_shadow():
    rt = Retargeter("shadow")
    out = rt(random_human_demo(n=10))
    names = list(rt.hand.joint_names)
    for finger in ("FF", "MF", "RF", "LF"):
        j1 = [i for i, n in enumerate(names) if n.endswith(f"{finger}J1")][0]
        j2 = [i for i, n in enumerate(names) if n.endswith(f"{finger}J2")][0]
        np.testing.assert_allclose(out.joint_qpos[:, j1], out.joint_qpos[:, j2])


def test_keypoints_only_input_matches_the_full_demo():
    from v2p_envs.retarget import RetargetConfig

    cfg = RetargetConfig()
    rt = Retargeter("xhand", RetargetConfig(detector_smooth_weight=cfg.smooth_weight))
    from v2p_envs.hand_motion import random_hand_motion

    demo = random_hand_motion(30, rng=np.random.default_rng(3))  # natural, smooth human motion
    full = rt(demo)
    bare = rt(np.asarray(demo.keypoints), fps=30.0)  # no MANO parameters, no wrist pose
    assert bare.history[-1]["config"]["detector_smooth_weight"] == cfg.smooth_weight
    assert bare.task == "" and bare.n_frames == demo.n_frames
    np.testing.assert_allclose(bare.tip_pos, full.tip_pos, atol=2e-3)


def test_glitch_frames_are_repaired():
    demo, _ = robot_motion_demo(Retargeter("arti_mano"), n=60)
    kp = np.array(demo.keypoints)
    kp[30, 5:13] += np.array([0.0, 0.07, 0.0])  # a detector glitch: 7 cm for one frame
    out = Retargeter("arti_mano")(kp, fps=30.0)
    quality = out.quality["retarget"]
    assert quality["glitch_frames"] == [30]
    assert quality["max_joint_step_rad"] < 0.3


def test_repair_glitches_leaves_fast_smooth_motion_alone():
    t = np.arange(60)[:, None, None] / 30.0
    # 2 m/s (6.7 cm per frame) plus a 3 Hz, 5 cm oscillation (peak acceleration 18 m/s^2)
    wave = 0.05 * np.sin(2 * np.pi * 3.0 * t)
    track = np.concatenate([2.0 * t, wave, 0 * t], axis=-1).repeat(3, axis=1)
    repaired, bad = repair_glitches(track, 0.03)
    assert not bad.any()
    np.testing.assert_array_equal(repaired, track)


def test_left_hand_mirrors_the_right():
    right = retarget(random_human_demo(n=12, seed=5), "inspire")
    left_demo = random_human_demo(n=12, seed=5, side="left")
    left = retarget(left_demo, "inspire")
    assert left.side == "left"
    for key in ("tip_error_mean_mm", "max_joint_step_rad"):
        assert left.quality["retarget"][key] == pytest.approx(right.quality["retarget"][key],
                                                               rel=0.3, abs=0.5)


def test_same_input_same_output():
    demo = random_human_demo(n=20, seed=7)
    a, b = retarget(demo, "allegro"), retarget(demo, "allegro")
    np.testing.assert_array_equal(a.qpos, b.qpos)
    assert a.source_demo == demo.content_hash()
    assert a.history[-1]["stage"] == "retarget"


def test_online_step_tracks_the_batch_solution():
    rt = Retargeter("xhand")
    demo, _ = robot_motion_demo(rt, n=10)
    batch = rt(demo).joint_qpos
    for t in range(demo.n_frames):  # one frame at a time, warm-started from the previous one
        pose = np.eye(4)
        pose[:3, :3] = _quat_mat(demo, t)
        pose[:3, 3] = demo.wrist_pos[t]
        q = rt.step(demo.keypoints[t], pose)
    online, offline = (rt.fk.forward(torch.tensor(x)[None])[0] for x in (q, batch[-1]))
    assert float((online - offline).norm(dim=-1).max()) < 3e-3


def _quat_mat(demo: HumanDemo, t: int) -> np.ndarray:
    from v2p_envs.rotations import quat_to_matrix

    return np.asarray(quat_to_matrix(np.asarray(demo.wrist_quat[t])))


@pytest.mark.parametrize(
    ("keypoints", "words"),
    [
        (np.zeros((10, 20, 3)), "(T, 21, 3)"),
        (np.zeros((10, 21)), "(T, 21, 3)"),
        (np.where(np.arange(10)[:, None, None] == 4, np.nan, np.ones((10, 21, 3))), "frame 4"),
    ],
)
def test_bad_keypoints_raise_clear_errors(keypoints, words):
    with pytest.raises(RetargetError, match=words.replace("(", r"\(").replace(")", r"\)")):
        Retargeter("xhand")(keypoints, fps=30.0)


def test_unknown_hand():
    with pytest.raises(RetargetError, match="xhand"):
        Retargeter("robohand")


def test_wrist_correction_is_bounded():
    rt = Retargeter("allegro")
    out = rt(random_human_demo(n=20, seed=11))
    assert 0.0 <= out.quality["retarget"]["wrist_shift_max_mm"] <= 1e3 * rt.config.wrist_shift_max_m


def test_without_wrist_correction_the_root_follows_the_human_wrist():
    from v2p_envs.retarget import RetargetConfig
    from v2p_envs.sim.floating_base import wrist_pose_from_qpos

    demo = random_human_demo(n=6, seed=13)
    rt = Retargeter("xhand", RetargetConfig(wrist_correction=False))
    out = rt(demo)
    pos, quat = wrist_pose_from_qpos(out.wrist_qpos)
    _, nominal, _ = rt.targets(demo)
    np.testing.assert_allclose(pos, nominal[:, :3, 3], atol=1e-9)
    assert out.quality["retarget"]["wrist_shift_max_mm"] == 0.0
