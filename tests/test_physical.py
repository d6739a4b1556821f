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
    return load_reference("place_orange", "arti_mano", "gt_no_c2")


def _lifted_frame(robot) -> int:
    frames = contact_frames(robot)
    k = list(robot.object_names).index(get_task(robot.task).manipulated.name)
    z = robot.object_pose[frames, k, 2]
    return int(frames[np.argmax(z)])


def test_stability_tells_a_holding_grasp_from_an_open_hand(orange_arti):
    f = _lifted_frame(orange_arti)
    held = validate(orange_arti, frames=np.array([f]))
    assert held.stable.all() and held.drift_pos_m[0] < held_tol(held)
    assert held.seated_pose.shape == (1, 7) and held.seat_pos_m[0] < 0.02
    opened = orange_arti.qpos.copy()
    opened[:, 6:] = load_hand("arti_mano").neutral_qpos
    loose = orange_arti.replace(qpos=opened, target_qpos=opened)
    dropped = validate(loose, frames=np.array([f]))
    assert not dropped.stable.any() and dropped.seat_pos_m[0] > 0.03  # it falls (onto the table)


def test_validation_cache_resimulates_only_changed_frames(orange_arti):
    """A cached validation equals an uncached one, and only frames whose state changed are
    simulated again (a frame is its own rollout)."""
    frames = contact_frames(orange_arti)[::10]
    cache: dict = {}
    first = validate(orange_arti, frames=frames, cache=cache)
    assert len(cache) == len(frames)
    plain = validate(orange_arti, frames=frames)
    np.testing.assert_array_equal(first.drift_pos_m, plain.drift_pos_m)
    np.testing.assert_array_equal(first.seated_pose, plain.seated_pose)
    opened, target = orange_arti.qpos.copy(), orange_arti.control_qpos.copy()
    opened[frames[1], 6:] = target[frames[1], 6:] = load_hand("arti_mano").neutral_qpos
    loose = orange_arti.replace(qpos=opened, target_qpos=target)
    again = validate(loose, frames=frames, cache=cache)
    assert len(cache) == len(frames) + 1  # the changed frame only
    fresh = validate(loose, frames=frames)
    np.testing.assert_array_equal(again.stable, fresh.stable)
    np.testing.assert_array_equal(again.drift_rot_rad, fresh.drift_rot_rad)


def held_tol(report) -> float:
    return 0.005  # StabilityConfig.tol_pos_m: the hold phase drift bound


def _grasp_model(task: str = "place_orange", hand: str = "allegro"):
    robot = load_reference(task, hand, "gt_no_c2")
    spec = get_task(task)
    k = list(robot.object_names).index(spec.manipulated.name)
    f = _lifted_frame(robot)
    gm = GraspModel(load_hand(hand), get_object(spec.manipulated.object_name),
                    robot.object_pose[f, k], ForceClosureConfig())
    return gm, robot, f


def test_culled_fcl_distances_equal_the_full_primitive_loop():
    import fcl

    robot = load_reference("pour_mug", "xhand", "gt_no_c2")  # a mug: 28 primitives
    spec = get_task("pour_mug")
    k = list(robot.object_names).index(spec.manipulated.name)
    f = _lifted_frame(robot)
    gm = GraspModel(load_hand("xhand"), get_object(spec.manipulated.object_name),
                    robot.object_pose[f, k], ForceClosureConfig())
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(4):
        n_joint = robot.qpos.shape[1] - 3
        x = robot.qpos[f] + np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.05, n_joint)]
        gm.set_qpos(x)
        for j, g in enumerate(gm.geoms):
            tf = fcl.Transform(gm.data.geom_xmat[g].reshape(3, 3), gm.data.geom_xpos[g])
            gm.shapes[j].setTransform(tf)
            values = []
            for prim in gm.obj_prims:  # every primitive, collision first: the reference loop
                res = fcl.CollisionResult()
                if fcl.collide(gm.shapes[j], prim, gm._creq, res) and res.contacts:
                    values.append(-res.contacts[0].penetration_depth)
                else:
                    values.append(fcl.distance(gm.shapes[j], prim, gm._dreq, fcl.DistanceResult()))
            assert gm._distance(j)[0] == pytest.approx(min(values), abs=1e-12)
            checked += min(values) < 0.02
    assert checked > 10  # links near the mug, penetrating or close, were compared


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
    robot = load_reference("place_orange", "allegro", "gt_no_c2")
    cfg = PhysicalConfig(keyframe_stride=20, rigid_holds=False)  # the repairs alone
    out = refine_physical(robot, cfg)
    q = out.quality["physical"]
    assert q["stable_fraction_before"] < 0.5 < 0.9 < q["stable_fraction_after"]
    changed = np.flatnonzero(np.abs(out.qpos - robot.qpos).max(1) > 1e-12)
    unstable = np.array(out.history[-1]["unstable_before"])
    repaired = np.arange(unstable.min() - cfg.blend_frames, unstable.max() + cfg.blend_frames + 1)
    table = np.array(out.history[-1]["table_frames"], int)
    assert len(changed) and np.isin(changed, np.union1d(repaired, table)).all()
    assert q["max_table_penetration_after_m"] <= PhysicalConfig().table_tolerance_m + 1e-4
    step_before = np.abs(np.diff(robot.qpos[:, 6:], axis=0)).max()
    step_after = np.abs(np.diff(out.qpos[:, 6:], axis=0)).max()
    assert step_after < step_before + 0.1  # no jumps at the run boundaries
    np.testing.assert_allclose(out.control_qpos - out.qpos, robot.control_qpos - robot.qpos,
                               atol=1e-9)  # the squeeze offset is kept
    assert out.history[-1]["stage"] == "refine_physical"


def _wrist_in_object(robot, k):
    from v2p_envs.refine.hold import _matrix
    from v2p_envs.sim.floating_base import wrist_pose_from_qpos

    return np.array([(np.linalg.inv(_matrix(o[:3], o[3:])) @ _matrix(*wrist_pose_from_qpos(q[:6])))
                     [:3, 3] for o, q in zip(robot.object_pose[:, k], robot.qpos, strict=True)])


def test_rigid_holds_fix_the_wrist_in_the_object_frame_over_each_contact_run(orange_arti):
    """A wrist that wanders 15 mm relative to the object over the hold gets one object-frame
    pose there, blended in over the frames beside the run; far frames and fingers are kept; a
    GT hold, rigid already, is left alone."""
    from v2p_envs.refine.hold import rigid_holds

    robot = orange_arti
    k = list(robot.object_names).index(get_task(robot.task).manipulated.name)
    frames = contact_frames(robot)
    same, info = rigid_holds(robot, k, frames)
    assert info["max_wrist_change_m"] < 0.005 and info["rigid_already"] and not info["runs"]
    wander = robot.qpos.copy()
    t = np.arange(robot.n_frames)
    wander[:, 0] += 0.015 * np.sin(np.pi * (t - frames[0]) / (frames[-1] - frames[0])) * (
        (t >= frames[0]) & (t <= frames[-1]))
    moved = robot.replace(qpos=wander, target_qpos=wander + robot.control_qpos - robot.qpos)
    out, info = rigid_holds(moved, k, frames, blend_frames=8)
    rel = _wrist_in_object(out, k)
    runs = info["runs"]
    assert runs and all(b - a >= 5 for a, b in runs)
    for a, b in runs:
        assert np.ptp(rel[a:b], axis=0).max() < 1e-6
    far = np.ones(robot.n_frames, bool)
    for a, b in runs:
        far[max(0, a - 8):b + 8] = False
    np.testing.assert_allclose(out.qpos[far], moved.qpos[far], atol=1e-12)
    np.testing.assert_allclose(out.qpos[:, 6:], moved.qpos[:, 6:], atol=0)
    np.testing.assert_allclose(out.control_qpos - out.qpos, moved.control_qpos - moved.qpos,
                               atol=1e-9)
    step = np.linalg.norm(np.diff(out.qpos[:, :3], axis=0), axis=1).max()
    assert step < np.linalg.norm(np.diff(moved.qpos[:, :3], axis=0), axis=1).max() + 0.003


def test_squeeze_adaptation_gives_an_overpressed_hold_back_its_grip():
    import dataclasses

    from v2p_envs.refine.physical import _adapt_squeeze
    from v2p_envs.refine.stability import stability_scene

    robot = load_reference("stack_blocks", "arti_mano", "gt")  # every contact frame holds
    # a ladder with 1/3 on it: a third of three times the squeeze is the original squeeze
    cfg = dataclasses.replace(PhysicalConfig(), squeeze_scales=(2 / 3, 1 / 3))
    core, cache = stability_scene(robot), {}
    over = robot.replace(target_qpos=robot.qpos + 3.0 * (robot.control_qpos - robot.qpos))
    report = validate(over, cfg.stability, core=core, cache=cache)
    assert report.stable_fraction < 0.5  # three times the squeeze pushes the block out
    out, after, info = _adapt_squeeze(over, report, cfg, core, cache)
    (hold,) = [h for h in info if h["scale"] < 1.0]
    assert hold["scale"] == pytest.approx(1 / 3)  # 2/3 was tried first and did not hold
    assert hold["tried"] == pytest.approx([2 / 3, 1 / 3])
    assert after.stable_fraction >= 0.95 and hold["held_after"] >= 0.95 * hold["of"]
    np.testing.assert_array_equal(out.qpos, over.qpos)  # poses untouched, only the targets
    a, b = hold["frames"]
    np.testing.assert_allclose(out.control_qpos[a:b + 1], robot.control_qpos[a:b + 1],
                               atol=1e-12)  # inside the hold: the original squeeze again
    far = np.ones(robot.n_frames, bool)
    far[max(a - cfg.blend_frames, 0):b + cfg.blend_frames + 1] = False
    np.testing.assert_array_equal(out.control_qpos[far], over.control_qpos[far])
    # the chunked check that gives a trial up early decides as the full validation does
    from v2p_envs.refine.physical import _held_within

    run = np.arange(a, b + 1)
    full = validate(robot, cfg.stability, frames=run, core=core, cache=cache).stable.sum()
    assert full >= 0.95 * len(run) and _held_within(robot, run, cfg, core, cache) == full
    assert _held_within(over, run, cfg, core, cache) is None
    # a scale that fixes only part of a hold is not taken (it would trade grip for the check)
    strict = dataclasses.replace(cfg, squeeze_min_held=1.01)
    same, _, info = _adapt_squeeze(over, report, strict, core, cache)
    assert same is over and all(h["scale"] == 1.0 for h in info)


def test_energy_gradient_matches_finite_differences():
    gm, robot, f = _grasp_model()
    d, p, n = gm.contacts(robot.qpos[f], list(range(len(gm.geoms))))
    links = [k for k in range(len(gm.geoms)) if d[k] <= gm.cfg.contact_radius_m]
    d, p, n = gm.contacts(robot.qpos[f], links)
    lam = gm.solve_forces(gm.grasp_map(p, n))
    e, d_p, d_n = gm.energy_grad(p, n, lam)
    assert e == pytest.approx(gm.energy(gm.grasp_map(p, n), lam), rel=1e-9)
    rng, h = np.random.default_rng(0), 1e-6
    for which, grad in ((0, d_p), (1, d_n)):
        v = rng.normal(size=p.shape)
        args = [[p, n], [p, n]]
        args[0][which] = args[0][which] + h * v
        args[1][which] = args[1][which] - h * v
        fd = (gm.energy(gm.grasp_map(*args[0]), lam) - gm.energy(gm.grasp_map(*args[1]), lam))
        assert fd / (2 * h) == pytest.approx(float((grad * v).sum()), rel=1e-4, abs=1e-6)


def test_table_clearance_lifts_every_link_and_keeps_the_grasp():
    from v2p_envs.refine.table_clearance import clear_table, table_violation

    robot = load_reference("place_orange", "xhand", "gt_no_c2")  # links 6 mm into the table
    spec = get_task("place_orange")
    k = list(robot.object_names).index(spec.manipulated.name)
    gm = GraspModel(load_hand("xhand"), get_object(spec.manipulated.object_name),
                    robot.object_pose[0, k], ForceClosureConfig())
    f = next(int(f) for f in contact_frames(robot) if table_violation(gm, robot.qpos[f]) > 0.005)
    gm.set_object_pose(robot.object_pose[f, k])
    d_ref, _, _ = gm.contacts(robot.qpos[f], list(range(len(gm.geoms))))
    x = clear_table(gm, robot.qpos[f])
    assert table_violation(gm, x) <= 1e-4
    d_new, _, _ = gm.contacts(x, list(range(len(gm.geoms))))
    near = d_ref <= gm.cfg.contact_radius_m
    kept = np.maximum(d_ref[near], -gm.cfg.max_penetration_m)
    assert np.abs(d_new[near] - kept).max() < 0.003  # the grasp's contacts stay contacts
    lo, hi = gm.hand.joint_limits.T
    assert (x[6:] >= lo - 1e-9).all() and (x[6:] <= hi + 1e-9).all()


def test_refine_physical_rejects_bad_input():
    from v2p_envs.demo import HumanDemo
    from v2p_envs.paths import data_dir

    human = HumanDemo.load(data_dir("trajectories") / "place_orange" / "human_gt.npz")
    with pytest.raises(TypeError, match="RobotDemo"):
        refine_physical(human)
