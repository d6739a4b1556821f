"""Tests for v2p_envs.synth.noise: the monocular-error model and its error figures."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from v2p_envs import rotations
from v2p_envs.camera import fallback_camera_extrinsics
from v2p_envs.demo import HumanDemo
from v2p_envs.human import HumanHand
from v2p_envs.synth.noise import (
    FAILURE_THRESHOLD_M,
    OBJECT_ERROR_KEYS,
    NoiseParams,
    estimate_errors,
    monocular_estimate,
)
from v2p_envs.tasks import manipulated_object_index

HAND = HumanHand(use_env=False)
ARRAYS = ("wrist_pos", "wrist_quat", "hand_pose", "keypoints", "object_pose", "hand_shape")
ARRAYS += ("camera_K", "camera_extrinsics")
TACO_RTE_MM, TACO_RRE_RAD = 9.26, 0.052  # the paper's TACO table, FoundationPose row


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    out = np.eye(4)
    out[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    out[:3, 3] = eye
    return out


def make_gt(
    n: int = 120,
    fps: float = 30.0,
    *,
    pose: bool = True,
    n_obj: int = 2,
    camera: bool = True,
) -> HumanDemo:
    """A hand hovering over a moving cube (and a static second object), seen by a swaying camera."""
    t = np.arange(n) / fps
    theta = np.zeros((n, 15, 3))
    theta[..., 2] = 0.4 + 0.2 * np.sin(2 * t)[:, None]  # all joints flex and relax
    wrist_quat = rotations.axis_angle_to_quat(np.tile([math.pi, 0.0, 0.0], (n, 1)))  # palm down
    cube = np.stack([0.05 * np.sin(t), 0.03 * np.cos(0.7 * t), 0.03 + 0.02 * np.sin(0.5 * t)], 1)
    wrist_pos = cube + [0.0, 0.0, 0.08]
    quat = rotations.axis_angle_to_quat(np.stack([0 * t, 0 * t, 0.5 * t], 1))
    poses = [np.concatenate([cube, quat], 1)]
    poses += [np.tile([0.15, 0.1, 0.02, 1.0, 0.0, 0.0, 0.0], (n, 1))] * (n_obj - 1)
    ext = np.stack(
        [_look_at(np.array([0.1 + 0.05 * np.sin(s), -0.5, 0.33]), np.zeros(3)) for s in t]
    )
    return HumanDemo(
        task="",
        fps=fps,
        wrist_pos=wrist_pos,
        wrist_quat=wrist_quat,
        keypoints=HAND.forward(theta, None, wrist_quat, wrist_pos),
        hand_pose=theta if pose else None,
        object_names=("cube", "plate")[:n_obj],
        object_pose=np.stack(poses, 1)[:, :n_obj],
        camera_K=np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]]) if camera else None,
        camera_extrinsics=ext if camera else None,
        contact=np.zeros((n, 5), dtype=bool),
    )


def _realised(demo: HumanDemo) -> dict:
    return demo.history[-1]["realised"]


def _only(*keep: str) -> NoiseParams:
    """NoiseParams with every magnitude and rate zero except ``keep`` (lengths stay default)."""
    zero: dict[str, object] = {}
    for f in dataclasses.fields(NoiseParams):
        if f.name in keep or f.name == "object_drift_time_s" or f.name.endswith("frames"):
            continue
        zero[f.name] = (0.0, 0.0) if isinstance(f.default, tuple) else 0.0
    return NoiseParams(**zero)


@pytest.mark.parametrize("pose", [True, False])
@pytest.mark.parametrize("camera", [True, False])
def test_strength_zero_is_identity(pose: bool, camera: bool) -> None:
    gt = make_gt(pose=pose, camera=camera)
    raw = monocular_estimate(gt, 3, strength=0.0, hand=HAND)
    for name in ARRAYS:
        want, got = getattr(gt, name), getattr(raw, name)
        assert (want is None and got is None) or np.array_equal(want, got), name
    assert raw.source == "synthetic-estimate" and raw.contact is None
    assert (raw.object_names, raw.fps, raw.task, raw.side) == (gt.object_names, gt.fps, "", "right")
    assert _realised(raw)["jump_intervals"] == [[], []]
    assert all(v == 0.0 for v in estimate_errors(raw, gt).values())


def test_seeded_and_deterministic() -> None:
    gt = make_gt()
    a, b = monocular_estimate(gt, 7, hand=HAND), monocular_estimate(gt, 7, hand=HAND)
    c = monocular_estimate(gt, np.random.default_rng(7), hand=HAND)
    d = monocular_estimate(gt, 8, hand=HAND)
    for name in ARRAYS:
        if getattr(gt, name) is not None:
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
            assert np.array_equal(getattr(a, name), getattr(c, name)), name
    assert a.history == b.history and a.history[-1]["seed"] == 7
    assert "rng_state" in c.history[-1] and "seed" not in c.history[-1]
    assert not np.allclose(a.keypoints, d.keypoints)
    assert not np.allclose(a.object_pose, d.object_pose)


def test_errors_scale_linearly_with_strength() -> None:
    gt = make_gt(n=2000, n_obj=1)
    half, full = (monocular_estimate(gt, 11, strength=s, hand=HAND) for s in (0.5, 1.0))
    for key in ("hand", "object"):
        e_half, e_full = (_realised(d)["depth_scale_error"][key] for d in (half, full))
        assert e_half == pytest.approx(0.5 * e_full, rel=1e-12)
        o_half, o_full = (np.array(_realised(d)["offset_cam_m"][key]) for d in (half, full))
        np.testing.assert_allclose(o_half, 0.5 * o_full, rtol=1e-12)
    # The camera moves rigidly, so the root error (depth, offset, jitter) is exactly linear.
    err_half, err_full = estimate_errors(half, gt), estimate_errors(full, gt)
    assert err_half["hand_root_err_mean_mm"] == pytest.approx(
        0.5 * err_full["hand_root_err_mean_mm"]
    )
    n_jump = [sum(b - a for a, b in _realised(d)["jump_intervals"][0]) for d in (half, full)]
    assert 0 < n_jump[0] < n_jump[1]


def test_statistics_roughly_match_the_parameters() -> None:
    p, n = NoiseParams(), 6000
    gt = make_gt(n=n, n_obj=1, pose=False)
    raw = monocular_estimate(gt, 2024, params=p)
    err = estimate_errors(raw, gt)
    assert TACO_RTE_MM / 2 < err["object_rte_mm"] < TACO_RTE_MM * 2
    assert TACO_RRE_RAD / 2 < err["object_rre_rad"] < TACO_RRE_RAD * 2
    for kind, rate, lengths in (
        ("jump", p.jump_rate, p.jump_frames),
        ("drop", p.drop_rate, p.drop_frames),
    ):
        intervals = _realised(raw)[f"{kind}_intervals"][0]
        busy = rate * np.mean(lengths)
        assert busy / (1 + busy) / 2 < sum(b - a for a, b in intervals) / n < 2 * busy / (1 + busy)
        assert rate / 2 < len(intervals) / n < 2 * rate
    # Depth-scale spread over many demos (no hand_pose: no FK, fast).
    small = make_gt(n=2, pose=False, n_obj=1)
    e = np.array(
        [
            [
                _realised(monocular_estimate(small, s))["depth_scale_error"][k]
                for k in ("hand", "object")
            ]
            for s in range(300)
        ]
    )
    ratio = e.std(axis=0) / [p.hand_depth_scale_std, p.object_depth_scale_std]
    assert np.all((ratio > 0.75) & (ratio < 1.33))
    assert abs(np.corrcoef(e.T)[0, 1]) < 0.2  # independent estimators


def test_hand_and_object_get_different_depth_errors() -> None:
    gt = make_gt(n=60)
    depth_only = _only("hand_depth_scale_std", "object_depth_scale_std")
    raw = monocular_estimate(gt, 5, params=depth_only, hand=HAND)
    e = _realised(raw)["depth_scale_error"]
    assert e["hand"] != e["object"]
    # Each point slides along its camera ray: displacement parallel to (point - camera centre).
    cam = gt.camera_extrinsics[:, :3, 3]
    for est, true in (
        (raw.wrist_pos, gt.wrist_pos),
        (raw.object_pose[:, 0, :3], gt.object_pose[:, 0, :3]),
    ):
        ray = true - cam
        cross = np.linalg.norm(np.cross(est - true, ray), axis=-1) / np.linalg.norm(ray, axis=-1)
        assert cross.max() < 1e-9
    depth = np.linalg.norm(gt.wrist_pos - cam, axis=-1)
    np.testing.assert_allclose(
        np.linalg.norm(raw.wrist_pos - gt.wrist_pos, axis=-1), abs(e["hand"]) * depth, rtol=1e-9
    )
    np.testing.assert_allclose(raw.object_pose[..., 3:], gt.object_pose[..., 3:], atol=1e-12)
    assert estimate_errors(raw, gt)["hand_object_rel_err_mean_mm"] > 1.0
    # The default model too: the hand's relative placement on the object is wrong.
    assert (
        estimate_errors(monocular_estimate(gt, 5, hand=HAND), gt)["hand_object_rel_err_mean_mm"]
        > 1.0
    )


def test_hand_pose_and_keypoints_stay_consistent() -> None:
    gt = make_gt()
    raw = monocular_estimate(gt, 9, hand=HAND)
    assert not np.allclose(raw.hand_pose, gt.hand_pose)
    fk = HAND.forward(raw.hand_pose, raw.hand_shape, raw.wrist_quat, raw.wrist_pos)
    np.testing.assert_allclose(fk, raw.keypoints, atol=1e-9)
    np.testing.assert_array_equal(raw.hand_shape, gt.hand_shape)
    err = estimate_errors(raw, gt)
    assert 3.0 < err["rr_mpjpe_mm"] < 30.0  # root-relative: ~1 cm at strength 1


def test_keypoints_only_demo() -> None:
    gt = make_gt(pose=False)
    raw = monocular_estimate(gt, 4)
    assert raw.hand_pose is None
    np.testing.assert_array_equal(raw.keypoints[:, 0], raw.wrist_pos)
    assert 2.0 < estimate_errors(raw, gt)["rr_mpjpe_mm"] < 30.0


def test_output_validates_and_round_trips(tmp_path) -> None:
    gt = make_gt()
    raw = monocular_estimate(gt, 1, strength=1.5, hand=HAND)
    loaded = HumanDemo.load(raw.save(tmp_path / "raw.npz"))
    assert loaded.history == raw.history
    entry = loaded.history[-1]
    assert entry["stage"] == "monocular_estimate" and entry["strength"] == 1.5
    assert entry["params"]["jump_frames"] == list(NoiseParams().jump_frames)
    assert set(entry["realised"]) >= {"depth_scale_error", "offset_cam_m", "jump_intervals"}
    np.testing.assert_array_equal(loaded.object_pose, raw.object_pose)
    np.testing.assert_array_equal(loaded.camera_extrinsics, gt.camera_extrinsics)
    assert loaded.contact is None and gt.contact is not None


def test_errors_of_ground_truth_are_zero() -> None:
    gt = make_gt()
    errors = estimate_errors(gt, gt)
    assert set(OBJECT_ERROR_KEYS) <= set(errors)
    assert all(v == 0.0 for v in errors.values()), errors
    no_objects = make_gt(n_obj=0)
    errors = estimate_errors(no_objects, no_objects)
    assert all(math.isnan(errors[k]) for k in OBJECT_ERROR_KEYS)
    assert errors["mpjpe_mm"] == 0.0
    with pytest.raises(ValueError, match="differ"):
        estimate_errors(make_gt(n=10), make_gt(n=11))


def test_failures_are_jump_frames() -> None:
    """With only jumps (all >= 5 cm), the failure rate is the fraction of frames in a jump."""
    gt = make_gt(n=3000, n_obj=1)
    raw = monocular_estimate(gt, 6, params=_only("jump_rate", "jump_pos_m", "jump_rot_rad"))
    jumped = sum(b - a for a, b in _realised(raw)["jump_intervals"][0]) / gt.n_frames
    assert jumped > 0.01
    assert estimate_errors(raw, gt)["object_failure_rate"] == pytest.approx(jumped)
    assert FAILURE_THRESHOLD_M == 0.05


def test_drops_hold_the_last_pose() -> None:
    gt = make_gt(n=3000, n_obj=1)
    raw = monocular_estimate(gt, 12, hand=HAND)
    drops = _realised(raw)["drop_intervals"][0]
    assert drops
    for a, b in drops:
        assert a >= 1
        np.testing.assert_array_equal(
            raw.object_pose[a:b, 0], np.repeat(raw.object_pose[a - 1 : a, 0], b - a, 0)
        )


def test_fallback_camera() -> None:
    ext = fallback_camera_extrinsics()
    eye, rot = ext[:3, 3], ext[:3, :3]
    np.testing.assert_allclose(eye, [0.1, -0.5, 0.33])
    forward = np.array([0.0, 0.0, 0.03]) - eye
    np.testing.assert_allclose(rot[:, 2], forward / np.linalg.norm(forward), atol=1e-12)
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
    assert abs(rot[2, 0]) < 1e-12 and rot[2, 1] < 0  # image x horizontal, image y points down
    assert np.linalg.det(rot) == pytest.approx(1.0)
    # A demo without extrinsics is treated exactly as one seen by the fallback camera.
    gt = make_gt(camera=False)
    with_cam = gt.replace(camera_extrinsics=np.broadcast_to(ext, (gt.n_frames, 4, 4)))
    a, b = monocular_estimate(gt, 3, hand=HAND), monocular_estimate(with_cam, 3, hand=HAND)
    np.testing.assert_allclose(a.object_pose, b.object_pose, atol=1e-12)
    np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-12)
    assert (_realised(a)["camera"], _realised(b)["camera"]) == ("fallback", "extrinsics")


def test_invalid_arguments() -> None:
    with pytest.raises(ValueError, match="hand_offset_m"):
        NoiseParams(hand_offset_m=-0.01)
    with pytest.raises(ValueError, match="jump_pos_m"):
        NoiseParams(jump_pos_m=(0.2, 0.1))
    with pytest.raises(ValueError, match="at least 1 frame"):
        NoiseParams(drop_frames=(0, 2))
    with pytest.raises(ValueError, match="strength"):
        monocular_estimate(make_gt(n=5), 0, strength=-1.0)


def test_relative_error_uses_the_tasks_manipulated_object():
    """The hammer is held 16 cm from its butt, far from its origin: the nearest-origin rule
    would measure the wrist against its rest or the board; the task names the hammer."""
    from v2p_envs.paths import data_dir

    gt = HumanDemo.load(data_dir("trajectories") / "hammer" / "human_gt.npz")
    idx = manipulated_object_index(gt)
    assert idx.shape == (gt.n_frames,) and (idx == gt.object_names.index("hammer")).all()
    nearest = manipulated_object_index(dataclasses.replace(gt, task=""))
    assert (nearest != gt.object_names.index("hammer")).any()  # the fallback rule's failure
