"""C2: stability validation in MuJoCo and force-closure repair."""

from __future__ import annotations

import numpy as np
import pytest

from v2p_envs.hands import load_hand
from v2p_envs.objects import get_object
from v2p_envs.references import load_reference
from v2p_envs.refine.force_closure import ForceClosureConfig, GraspModel, repair_frame
from v2p_envs.refine.physical import PhysicalConfig, refine_physical
from v2p_envs.refine.stability import contact_frames, validate
from v2p_envs.tasks import get_task


@pytest.fixture(scope="module")
def orange_arti():
    return load_reference("place_orange", "arti_mano")


def _lifted_frame(robot) -> int:
    frames = contact_frames(robot)
    k = list(robot.object_names).index(get_task(robot.task).manipulated.name)
    z = robot.object_pose[frames, k, 2]
    return int(frames[np.argmax(z)])


def test_stability_tells_a_holding_grasp_from_an_open_hand(orange_arti):
    f = _lifted_frame(orange_arti)
    held = validate(orange_arti, frames=np.array([f]))
    assert held.stable.all() and held.drift_pos_m[0] < 0.01
    opened = orange_arti.qpos.copy()
    opened[:, 6:] = load_hand("arti_mano").neutral_qpos
    loose = orange_arti.replace(qpos=opened, target_qpos=opened)
    dropped = validate(loose, frames=np.array([f]))
    assert not dropped.stable.any() and dropped.drift_pos_m[0] > 0.03  # it falls


def _grasp_model(task: str = "place_orange", hand: str = "allegro"):
    robot = load_reference(task, hand)
    spec = get_task(task)
    k = list(robot.object_names).index(spec.manipulated.name)
    f = _lifted_frame(robot)
    gm = GraspModel(load_hand(hand), get_object(spec.manipulated.object_name),
                    robot.object_pose[f, k], ForceClosureConfig())
    return gm, robot, f


def test_grasp_energy_is_zero_for_an_enveloping_grasp_and_high_for_one_sided_contacts():
    gm, *_ = _grasp_model()
    radius = float(get_object("orange").bounding_box()[1][0])
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]])
    pts = gm.com + radius * dirs  # six contacts around the sphere, normals outward
    around = gm.grasp_map(pts, dirs)
    assert gm.energy(around, gm.solve_forces(around)) < 1e-6
    one_side = gm.grasp_map(pts[[0, 0]] + [[0, 0, 0], [0, 0.001, 0]], dirs[[0, 0]])
    assert gm.energy(one_side, gm.solve_forces(one_side)) > 10.0
    lam = gm.solve_forces(around)
    # every contact pushes with at least the lower-bound normal force
    normal = lam.reshape(len(lam), len(pts), -1).sum(-1)
    assert normal.min() >= gm.cfg.k_lower - 1e-9


def test_repair_lowers_the_objective_and_respects_limits():
    gm, robot, f = _grasp_model()
    res = repair_frame(gm, robot.qpos[f])
    assert res.objective_after <= res.objective_before
    assert res.energy_after < res.energy_before
    lo, hi = gm.hand.joint_limits.T
    assert (res.x[6:] >= lo - 1e-9).all() and (res.x[6:] <= hi + 1e-9).all()
    assert res.dist_after.min() >= min(res.dist_before.min(), 0.0) - 0.0025


def test_refine_physical_makes_unstable_frames_hold_and_keeps_the_rest():
    robot = load_reference("place_orange", "allegro")
    cfg = PhysicalConfig(keyframe_stride=20)
    out = refine_physical(robot, cfg)
    q = out.quality["physical"]
    assert q["stable_fraction_before"] < 0.5 < 0.9 < q["stable_fraction_after"]
    changed = np.flatnonzero(np.abs(out.qpos - robot.qpos).max(1) > 1e-12)
    unstable = np.array(out.history[-1]["unstable_before"])
    assert len(changed) and np.isin(changed, np.arange(unstable.min() - cfg.blend_frames,
                                                       unstable.max() + cfg.blend_frames + 1)).all()
    step_before = np.abs(np.diff(robot.qpos[:, 6:], axis=0)).max()
    step_after = np.abs(np.diff(out.qpos[:, 6:], axis=0)).max()
    assert step_after < step_before + 0.1  # no jumps at the run boundaries
    np.testing.assert_allclose(out.control_qpos - out.qpos, robot.control_qpos - robot.qpos,
                               atol=1e-9)  # the squeeze offset is kept
    assert out.history[-1]["stage"] == "refine_physical"
