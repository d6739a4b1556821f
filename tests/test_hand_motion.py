"""Synthetic hand motion and detector tracks (v2p_envs.hand_motion)."""

from __future__ import annotations

import numpy as np
import pytest

from v2p_envs.hand_motion import (
    DOF_NAMES,
    DOF_RANGES,
    SYNERGIES,
    detector_track,
    params_from_pose,
    plausibility,
    pose_from_params,
    random_hand_motion,
)
from v2p_envs.human import HumanHand

N, FPS = 300, 30.0


@pytest.fixture(scope="module", params=[("free", "right"), ("grasp", "right"), ("free", "left")])
def demo(request):
    kind, side = request.param
    return random_hand_motion(N, FPS, rng=np.random.default_rng(7), side=side, kind=kind)


def test_determinism_and_shapes(demo) -> None:
    kind = demo.history[-1]["kind"]
    again = random_hand_motion(N, FPS, rng=np.random.default_rng(7), side=demo.side, kind=kind)
    assert np.array_equal(demo.keypoints, again.keypoints)
    assert np.array_equal(demo.hand_pose, again.hand_pose)
    other = random_hand_motion(N, FPS, rng=np.random.default_rng(8), side=demo.side, kind=kind)
    assert not np.allclose(demo.keypoints, other.keypoints)
    assert demo.keypoints.shape == (N, 21, 3) and demo.hand_pose.shape == (N, 15, 3)
    assert demo.wrist_pos.shape == (N, 3) and demo.wrist_quat.shape == (N, 4)
    assert demo.task == "" and demo.source == "synthetic-gt" and demo.fps == FPS


def test_keypoints_are_the_human_fk(demo) -> None:
    hand = HumanHand(demo.side, use_env=False)
    kp = hand.forward(demo.hand_pose, demo.hand_shape, demo.wrist_quat, demo.wrist_pos)
    np.testing.assert_allclose(kp, demo.keypoints, atol=1e-9)


def test_params_round_trip() -> None:
    p = np.random.default_rng(0).uniform(DOF_RANGES[:, 0], DOF_RANGES[:, 1], (10, len(DOF_NAMES)))
    for side in ("right", "left"):
        np.testing.assert_allclose(params_from_pose(pose_from_params(p, side), side), p, atol=1e-12)


def test_flexion_curls_towards_the_palm() -> None:
    hand = HumanHand("right", use_env=False)
    rest = hand.rest_keypoints()
    for dof in ("index_pip_flex", "little_mcp_flex", "thumb_ip_flex", "thumb_cmc_palmar"):
        p = np.zeros(len(DOF_NAMES))
        p[DOF_NAMES.index(dof)] = 0.6
        tip = {"index": 8, "little": 20, "thumb": 4}[dof.split("_")[0]]
        assert hand.forward(pose_from_params(p))[tip, 1] < rest[tip, 1] - 0.005  # palm is -y


def test_joints_inside_ranges(demo) -> None:
    p = params_from_pose(demo.hand_pose, demo.side)
    assert (p >= DOF_RANGES[:, 0] - 1e-9).all() and (p <= DOF_RANGES[:, 1] + 1e-9).all()
    # the motion really uses the hand: some finger closes by a good amount
    assert np.ptp(p[:, DOF_NAMES.index("middle_pip_flex")]) > 0.5


def test_no_obvious_self_intersection(demo) -> None:
    right = HumanHand("right", use_env=False)
    pose = demo.hand_pose if demo.side == "right" else params_from_pose(demo.hand_pose, "left")
    if demo.side == "left":
        pose = pose_from_params(pose)
    margins = plausibility(right.forward(pose))
    for name, m in margins.items():
        assert m.min() >= 0.0, name
    for p in SYNERGIES.values():
        assert min(float(m) for m in plausibility(right.forward(pose_from_params(p))).values()) > 0


def test_bone_lengths_preserved(demo) -> None:
    hand = HumanHand(demo.side, use_env=False)
    want = hand.bone_lengths(demo.hand_shape)
    kp = demo.keypoints
    chains = np.array([[0, 1, 2, 3, 4], [0, 5, 6, 7, 8], [0, 9, 10, 11, 12], [0, 13, 14, 15, 16],
                       [0, 17, 18, 19, 20]])
    got = np.linalg.norm(kp[:, chains[:, 1:]] - kp[:, chains[:, :-1]], axis=-1)
    np.testing.assert_allclose(got, np.broadcast_to(want, got.shape), atol=1e-9)


def test_smooth(demo) -> None:
    step = np.linalg.norm(np.diff(demo.keypoints, axis=0), axis=-1)
    assert step.max() < 0.025  # m per frame at 30 fps: < 0.75 m/s
    joint_step = np.abs(np.diff(params_from_pose(demo.hand_pose, demo.side), axis=0))
    assert joint_step.max() < 0.2  # rad per frame: < 6 rad/s
    accel = np.linalg.norm(np.diff(demo.keypoints, 2, axis=0), axis=-1)
    assert accel.max() < 0.005  # no kinks: < 4.5 m/s^2


def test_detector_track(demo) -> None:
    rng = np.random.default_rng(3)
    track = detector_track(demo, rng, noise_mm=3.0, glitch_rate=0.02)
    kp = np.asarray(track)
    assert kp.shape == (N, 21, 3)
    assert len(track.glitch_frames) == round(0.02 * N)
    np.testing.assert_array_equal(kp[:, 0], 0.0)  # wrist-centred
    clean = demo.keypoints - demo.keypoints[:, :1]
    err = kp - clean
    good = ~track.glitch_mask
    sigma_mm = err[good, 1:].std() * 1e3
    assert 2.8 < sigma_mm < 3.2
    jump = np.linalg.norm(err, axis=-1)  # (T, 21)
    assert (jump[track.glitch_points] > 0.06 - 0.015).all()  # 6-8 cm plus jitter
    assert (track.glitch_points.sum(1)[track.glitch_frames] >= 3).all()
    assert (jump[good] < 0.02).all()
    gaps = np.diff(track.glitch_frames)
    assert ((gaps == 1) | (gaps > 4)).all()  # events of one or two frames, apart
    again = detector_track(demo, np.random.default_rng(3), noise_mm=3.0, glitch_rate=0.02)
    np.testing.assert_array_equal(again.keypoints, kp)


def test_detector_track_world_frame(demo) -> None:
    track = detector_track(demo, np.random.default_rng(0), noise_mm=1.0, glitch_rate=0.0,
                           wrist_centred=False)
    assert len(track.glitch_frames) == 0
    err_mm = (track.keypoints - demo.keypoints) * 1e3
    assert 0.9 < err_mm.std() < 1.1 and abs(err_mm.mean()) < 0.1
