"""Tests for v2p_envs.hand_geometry and v2p_envs.synth.grasp (few restarts: fast)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from v2p_envs.hand_geometry import (
    HINGE_AXES,
    HINGE_LIMITS,
    HandGeometry,
    ObjectSDF,
    capsule_clearance,
    evaluate_pose,
    hinges_to_pose,
)
from v2p_envs.human import FINGER_KEYPOINTS, FINGERS
from v2p_envs.objects import OBJECT_NAMES, get_object
from v2p_envs.synth import grasp as grasp_mod
from v2p_envs.synth.grasp import Grasp, pregrasp, synthesize_task_grasp

FAST = {"n_restarts": 4, "n_iters": 250}


@pytest.fixture(scope="module")
def geo() -> HandGeometry:
    return HandGeometry()


@pytest.fixture(scope="module")
def grasps() -> dict[str, Grasp]:
    # the brush's enveloping grasp (palm and opposing thumb) needs the full restarts to settle
    return {t: synthesize_task_grasp(t, np.random.default_rng(1), **({} if t == "use_brush"
                                                                      else FAST))
            for t in ("stack_blocks", "use_brush", "hold_microphone")}  # fmt: skip


def _random_hinges(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(HINGE_LIMITS[:, 0], HINGE_LIMITS[:, 1], (n, 22))


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_torch_sdf_matches_object(name: str) -> None:
    obj = get_object(name)
    lo, hi = obj.bounding_box()
    pts = np.random.default_rng(0).uniform(lo - 0.03, hi + 0.03, (2000, 3))
    torch_sdf = ObjectSDF(obj)(torch.as_tensor(pts)).numpy()
    np.testing.assert_allclose(torch_sdf, obj.signed_distance(pts), atol=1e-8)
    assert (torch_sdf < 0).any() and (torch_sdf > 0).any()


def test_torch_sdf_gradient_is_finite() -> None:
    pts = torch.tensor([[0.0, 0.0, 0.025], [0.03, 0.0, 0.01]], dtype=torch.float64,
                       requires_grad=True)  # fmt: skip
    ObjectSDF(get_object("block"))(pts).sum().backward()
    assert torch.isfinite(pts.grad).all()


def test_hinges_to_pose_single_and_composed() -> None:
    q = np.zeros(22)
    q[2] = 0.7  # index PIP, a single hinge
    pose = hinges_to_pose(q)
    np.testing.assert_allclose(pose[1], 0.7 * HINGE_AXES[2], atol=1e-12)
    assert np.abs(np.delete(pose, 1, axis=0)).max() == 0.0
    q = _random_hinges(np.random.default_rng(0), 1)[0]
    rots = [Rotation.from_rotvec(q[i] * HINGE_AXES[i]) for i in (16, 17, 18)]
    want = rots[0] * rots[1] * rots[2]  # thumb CMC: x, then y, then z
    np.testing.assert_allclose(hinges_to_pose(q)[12], want.as_rotvec(), atol=1e-10)


def test_flexion_curls_towards_the_palm(geo: HandGeometry) -> None:
    q = np.zeros(22)
    q[[1, 2, 3]] = 0.5
    kp0 = geo.hand.forward(hinges_to_pose(np.zeros(22)))
    kp = geo.hand.forward(hinges_to_pose(q))
    assert kp[8, 1] < kp0[8, 1] - 0.02  # index tip moves to canonical -y (palmar)


def test_capsules_follow_the_pose(geo: HandGeometry) -> None:
    rng = np.random.default_rng(3)
    q = _random_hinges(rng, 5)
    rot = Rotation.random(5, random_state=4).as_matrix()
    pos = rng.normal(0.0, 0.1, (5, 3))
    rest = geo.pose(np.zeros((15, 3)), np.eye(3), np.zeros(3))
    posed = geo.pose(torch.as_tensor(hinges_to_pose(q)), torch.as_tensor(rot),
                     torch.as_tensor(pos))  # fmt: skip
    lengths = (posed.cap_b - posed.cap_a).norm(dim=-1)
    np.testing.assert_allclose(lengths, (rest.cap_b - rest.cap_a).norm(dim=-1).expand(5, -1),
                               atol=1e-12)  # fmt: skip
    kp = posed.keypoints.numpy()
    for i, f in enumerate(FINGERS):  # proximal capsule from the first finger joint to the second
        k = FINGER_KEYPOINTS[f]
        np.testing.assert_allclose(posed.cap_a[:, 3 * i].numpy(), kp[:, k[0]], atol=1e-12)
        np.testing.assert_allclose(posed.cap_b[:, 3 * i].numpy(), kp[:, k[1]], atol=1e-12)
        tip_gap = np.linalg.norm(posed.cap_b[:, 3 * i + 2].numpy() - kp[:, k[3]], axis=-1)
        np.testing.assert_allclose(tip_gap, geo.radii[3 * i + 2], atol=1e-12)
    pad_r = np.linalg.norm(posed.pads.numpy() - posed.cap_b[:, 2:15:3].numpy(), axis=-1)
    np.testing.assert_allclose(pad_r, np.broadcast_to(geo.radii[2:15:3], pad_r.shape), atol=1e-12)


def test_pose_is_differentiable(geo: HandGeometry) -> None:
    q = torch.tensor(_random_hinges(np.random.default_rng(0), 1)[0], requires_grad=True)
    posed = geo.pose(hinges_to_pose(q), torch.eye(3, dtype=torch.float64),
                     torch.zeros(3, dtype=torch.float64))  # fmt: skip
    pts, radii = geo.sample_points(posed)
    (ObjectSDF(get_object("orange"))(pts) - radii).sum().backward()
    assert torch.isfinite(q.grad).all() and q.grad.abs().sum() > 0


@pytest.mark.parametrize("task", ["stack_blocks", "use_brush", "hold_microphone"])
def test_task_grasp_meets_targets(task: str, grasps: dict[str, Grasp], geo: HandGeometry) -> None:
    g = grasps[task]
    assert g.max_penetration_mm <= 2.0
    assert g.table_penetration_mm == 0.0
    assert max(g.tip_distance_mm.values()) <= 3.0
    assert set(g.tip_distance_mm) == set(g.contact_fingers)
    assert np.all(g.hinges >= HINGE_LIMITS[:, 0] - 1e-12)
    assert np.all(g.hinges <= HINGE_LIMITS[:, 1] + 1e-12)
    np.testing.assert_allclose(g.hand_pose, hinges_to_pose(g.hinges), atol=1e-12)
    np.testing.assert_allclose(g.wrist_rot @ g.wrist_rot.T, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(g.keypoints, geo.hand.forward(g.hand_pose, None, g.wrist_rot,
                                                             g.wrist_pos), atol=1e-9)
    # an independent check of the same capsules with FCL-free dense numpy sampling, finer step
    posed = geo.pose(g.hand_pose, g.wrist_rot, g.wrist_pos)
    clear = capsule_clearance(get_object(g.object_name), posed.cap_a.numpy(),
                              posed.cap_b.numpy(), geo.radii, step_m=2e-4)  # fmt: skip
    assert -1000.0 * clear.min() <= 2.0
    assert _fcl_depth_mm(g, posed.cap_a.numpy(), posed.cap_b.numpy(), geo.radii) <= 2.0
    world_z = g.keypoints @ g.world_from_object[2, :3] + g.world_from_object[2, 3]
    assert world_z.min() > 0.0
    approach = g.approach_dir
    assert (g.wrist_pos - g.keypoints.mean(0)) @ approach > 0.0  # wrist on the approach side


def test_enveloping_power_grasp(grasps: dict[str, Grasp], geo: HandGeometry) -> None:
    """The brush's power grasp envelops the handle: palm on the surface, thumb against fingers."""
    g = grasps["use_brush"]
    posed = geo.pose(g.hand_pose, g.wrist_rot, g.wrist_pos)
    sd = get_object(g.object_name).signed_distance
    assert 1000.0 * sd(posed.palm_points.numpy()).min() <= 2.0
    pads, eps = posed.pads.numpy(), 1e-4
    grad = np.stack([(sd(pads + eps * e) - sd(pads - eps * e)) / (2 * eps) for e in np.eye(3)], -1)
    fingers = grad[1:].mean(0)
    assert grad[0] @ fingers / np.linalg.norm(fingers) < -0.1  # the thumb pushes against them


def _fcl_depth_mm(g: Grasp, a: np.ndarray, b: np.ndarray, radii: np.ndarray) -> float:
    """Deepest FCL contact (mm) between the hand capsules and the object's primitives."""
    import fcl

    depth = 0.0
    objs = get_object(g.object_name).fcl_objects()
    for p0, p1, r in zip(a, b, radii, strict=True):
        d = (p1 - p0) / np.linalg.norm(p1 - p0)
        rot = Rotation.align_vectors([d], [[0.0, 0.0, 1.0]])[0].as_matrix()
        cap = fcl.CollisionObject(fcl.Capsule(r, np.linalg.norm(p1 - p0)),
                                  fcl.Transform(rot, (p0 + p1) / 2))  # fmt: skip
        for o in objs:
            res = fcl.CollisionResult()
            fcl.collide(cap, o, fcl.CollisionRequest(enable_contact=True, num_max_contacts=4), res)
            depth = max([depth] + [c.penetration_depth for c in res.contacts])
    return 1000.0 * depth


def test_same_seed_same_grasp() -> None:
    kw = {"n_restarts": 2, "n_iters": 40}
    a = grasp_mod.synthesize_grasp("orange", "top", np.random.default_rng(7), **kw)
    b = grasp_mod.synthesize_grasp("orange", "top", np.random.default_rng(7), **kw)
    c = grasp_mod.synthesize_grasp("orange", "top", np.random.default_rng(8), **kw)
    np.testing.assert_array_equal(a.hand_pose, b.hand_pose)
    np.testing.assert_array_equal(a.wrist_pos, b.wrist_pos)
    assert not np.array_equal(a.wrist_pos, c.wrist_pos)


def test_pregrasp_is_open_clear_and_farther(grasps: dict[str, Grasp], geo: HandGeometry) -> None:
    for g in grasps.values():
        pre = pregrasp(g, opening=0.7)
        m = evaluate_pose(pre.object_name, geo, pre.hand_pose, pre.wrist_rot, pre.wrist_pos,
                     pre.world_from_object)  # fmt: skip
        assert m["penetration_mm"] == 0.0 and min(m["pads_mm"]) > 0.0
        assert min(pre.tip_distance_mm.values()) > max(g.tip_distance_mm.values())
        assert np.all(np.abs(pre.hinges) <= np.abs(g.hinges) + 0.2)  # opened towards flat
        assert (pre.wrist_pos - g.wrist_pos) @ g.approach_dir > 0.0


def test_unknown_grasp_type() -> None:
    with pytest.raises(ValueError, match="grasp type"):
        grasp_mod.synthesize_grasp("orange", "karate", np.random.default_rng(0))
