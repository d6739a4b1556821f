"""Arm-mounted hands: the UR5e model, arm IK with mink, feasibility reports, replay, export."""

from __future__ import annotations

import csv
import json
import math

import mujoco
import numpy as np
import pytest
import yaml

from v2p_envs.arm_demo import ArmHandDemo
from v2p_envs.arm_export import LimitViolation, check_limits, enforce, resample, write_csv
from v2p_envs.arm_export import write_json as write_traj_json
from v2p_envs.arm_retarget import retarget_to_arm
from v2p_envs.arms import UnknownArmError, load_arm, load_arm_hand
from v2p_envs.demo import DemoValidationError, RobotDemo
from v2p_envs.hands import UnknownHandError
from v2p_envs.paths import data_dir
from v2p_envs.sim.arm_scene import build_arm_scene
from v2p_envs.sim.floating_base import wrist_qpos_from_pose

FPS = 30.0
BASE = (np.array([0.5, 0.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]))
# UR's published UR5e numbers (universal-robots.com DH page; UR5e user manual via UR's ROS
# description): what the model must carry.
UR5E_DH = [(0.0, 0.1625, math.pi / 2), (-0.425, 0.0, 0.0), (-0.3922, 0.0, 0.0),
           (0.0, 0.1333, math.pi / 2), (0.0, 0.0997, -math.pi / 2), (0.0, 0.0996, 0.0)]
UR5E_MASS = [3.761, 8.058, 2.846, 1.37, 1.3, 0.365]


def _dh_fk(q: np.ndarray) -> np.ndarray:
    """Standard DH forward kinematics (base -> flange), 4x4."""
    out = np.eye(4)
    for theta, (a, d, alpha) in zip(q, UR5E_DH, strict=True):
        ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
        out = out @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                              [0, sa, ca, d], [0, 0, 0, 1]])
    return out


@pytest.fixture(scope="module")
def arm_hand():
    return load_arm_hand("ur5e", "xhand", "right")


def _arm_path(n: int) -> np.ndarray:
    """A smooth arm joint path (rad) around the home posture, well inside the speed limits."""
    home = load_arm("ur5e").home_qpos
    phase = np.sin(2 * np.pi * np.arange(n) / n)[:, None]
    return home + 0.2 * phase * np.array([1.0, 0.5, -0.5, 0.3, 0.3, 0.5])


def _demo_from_arm(arm_hand, q_arm: np.ndarray) -> RobotDemo:
    """A hand-only RobotDemo whose wrist path is the hand root's pose for ``q_arm`` with the
    base at ``BASE``: reachable by construction."""
    spec, _ = build_arm_scene(None, arm_hand, *BASE)
    model = spec.compile()
    data = mujoco.MjData(model)
    adr = [model.jnt_qposadr[model.joint(j).id] for j in arm_hand.arm_joints]
    root = model.body(arm_hand.hand_root).id
    pos, quat = [], []
    for q in q_arm:
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        pos.append(data.xpos[root].copy())
        quat.append(data.xquat[root].copy())
    hand = arm_hand.hand
    n = len(q_arm)
    qpos = np.concatenate([wrist_qpos_from_pose(np.array(pos), np.array(quat)),
                           np.tile(hand.neutral_qpos, (n, 1))], axis=1)
    return RobotDemo(hand="xhand", task="", fps=FPS, qpos=qpos, joint_names=hand.joint_names,
                     tip_pos=np.zeros((n, 5, 3)), keypoint_pos=np.zeros((n, 1, 3)))


@pytest.fixture(scope="module")
def reachable(arm_hand):
    demo = _demo_from_arm(arm_hand, _arm_path(24))
    return demo, *retarget_to_arm(demo, arm_hand, base=BASE)


# ----------------------------------------------------------------------------- model


def test_model_carries_the_published_numbers():
    arm = load_arm("ur5e")
    meta = yaml.safe_load((data_dir("arms") / "ur5e" / "arm.yaml").read_text())
    assert "universal-robots.com" in meta["source"]["dh_and_masses"]
    np.testing.assert_allclose(arm.dh, UR5E_DH)
    np.testing.assert_allclose(arm.velocity_limits, np.radians(180.0))
    np.testing.assert_allclose(arm.torque_limits, [150, 150, 150, 28, 28, 28])
    model = arm.make_spec().compile()
    ranges = np.array([model.jnt_range[model.joint(j).id] for j in arm.joint_names])
    np.testing.assert_allclose(ranges, arm.position_limits)
    np.testing.assert_allclose(ranges[2], [-math.pi, math.pi])  # the elbow: +-180 deg
    np.testing.assert_allclose(np.abs(ranges[[0, 1, 3, 4, 5]]), 2 * math.pi)
    masses = [model.body_mass[model.jnt_bodyid[model.joint(j).id]] for j in arm.joint_names]
    np.testing.assert_allclose(masses, UR5E_MASS)


def test_mjcf_kinematics_equal_the_dh_table():
    arm = load_arm("ur5e")
    model = arm.make_spec().compile()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    flange = model.body(arm.flange_body).id
    for q in [np.zeros(6), *rng.uniform(-math.pi, math.pi, (5, 6))]:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        want = _dh_fk(q)
        np.testing.assert_allclose(data.xpos[flange], want[:3, 3], atol=1e-9)
        np.testing.assert_allclose(data.xmat[flange].reshape(3, 3), want[:3, :3], atol=1e-9)
    # UR's zero pose: flange at (-(a2 + a3), -(d4 + d6), d1 - d5)
    data.qpos[:] = 0
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(data.xpos[flange], [-0.8172, -0.2329, 0.0628], atol=1e-9)


def test_arm_hand_layout_and_adapter(arm_hand):
    spec, info = build_arm_scene("place_orange", arm_hand, *BASE)
    model = spec.compile()
    names = [model.actuator(i).name for i in range(model.nu)]
    assert names == list(arm_hand.actuator_names)
    assert names[:6] == [f"arm/servo_{j}" for j in arm_hand.arm.joint_names]
    assert info.hand_prefix == "hand/"
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    flange, root = model.body(arm_hand.flange).id, model.body(arm_hand.hand_root).id
    pos, quat = arm_hand.arm.adapter(arm_hand.adapter)
    rel = data.xmat[flange].reshape(3, 3).T @ (data.xpos[root] - data.xpos[flange])
    np.testing.assert_allclose(rel, pos, atol=1e-9)
    for a in range(6):  # servo force limits are the published joint torques
        np.testing.assert_allclose(model.actuator_forcerange[a], [-1, 1] * np.array(
            [arm_hand.arm.torque_limits[a]] * 2))
    left = load_arm_hand("ur5e", "xhand", "left")
    assert left.side == "left" and left.hand.side == "left"
    build_arm_scene(None, left, *BASE)[0].compile()


def test_unknown_names_and_adapters_are_clear_errors():
    with pytest.raises(UnknownArmError, match="known arms are ur5e"):
        load_arm("ur7")
    with pytest.raises(UnknownHandError, match="unknown hand"):
        load_arm_hand("ur5e", "robotiq")
    with pytest.raises(ValueError, match="no adapter 'allegro'"):
        load_arm_hand("ur5e", "allegro")
    with pytest.raises(ValueError, match="fits hand 'xhand'"):
        load_arm_hand("ur5e", "shadow", adapter="xhand_back")


# ----------------------------------------------------------------------------- IK


def test_ik_recovers_a_reachable_path(reachable):
    demo, arm_demo, report = reachable
    assert report.reachable and report.verdict == "feasible"
    assert report.first_infeasible_frame is None
    assert arm_demo.wrist_pos_error_m.max() <= 0.005
    assert arm_demo.wrist_rot_error_rad.max() <= math.radians(3.0)
    assert min(report.min_position_margin_rad) > 0
    assert max(report.max_velocity_ratio) <= 1.0 + 1e-6
    assert all(v > 0 for v in report.min_distance_m.values())
    np.testing.assert_array_equal(arm_demo.joint_qpos, demo.joint_qpos)  # fingers copied


def test_unreachable_pose_is_reported_with_its_frame(arm_hand):
    demo = _demo_from_arm(arm_hand, _arm_path(16))
    qpos = np.array(demo.qpos)
    qpos[9:, 2] += 1.5  # 1.5 m up from frame 9 on: beyond the UR5e's 0.85 m reach
    far = demo.replace(qpos=qpos)
    arm_demo, report = retarget_to_arm(far, arm_hand, base=BASE)
    assert not report.reachable and report.verdict == "infeasible"
    assert report.first_infeasible_frame == 9
    assert any("wrist position error" in r for r in report.first_infeasible_reasons)
    assert arm_demo.wrist_pos_error_m[:9].max() <= 0.005
    text = report.markdown()
    assert "First infeasible frame: 9" in text


def test_table_blocks_the_arm_and_the_report_says_so(arm_hand):
    demo = _demo_from_arm(arm_hand, _arm_path(40))
    qpos = np.array(demo.qpos)
    # the hand root lowered steadily to 15 cm under the table top, where the wrist links above
    # it would be in the table: the IK holds them off and the wrist falls behind
    qpos[:, 2] = np.linspace(qpos[0, 2], -0.15, len(qpos))
    arm_demo, report = retarget_to_arm(demo.replace(qpos=qpos), arm_hand, base=BASE)
    assert report.first_infeasible_frame is not None
    first = report.first_infeasible_frame
    assert arm_demo.wrist_pos_error_m[:first].max() <= 0.005
    assert any("collision avoidance" in r and "table" in r
               for r in report.first_infeasible_reasons), report.first_infeasible_reasons
    assert report.min_distance_m["static"] > -0.002  # avoided, not driven through
    assert report.collision_frames["self"] == 0


def test_base_rule_places_the_base_behind_the_workspace(arm_hand):
    from v2p_envs.rotations import quat_to_matrix
    from v2p_envs.sim.arm_scene import ArmSceneConfig, base_pose, forearm_axis
    from v2p_envs.sim.floating_base import wrist_pose_from_qpos

    demo = _short_reference("hammer", 40)
    cfg = ArmSceneConfig(base_distance_m=0.5, base_height_m=0.02)
    pos, quat = base_pose(demo, arm_hand, cfg)
    wrist, wquat = wrist_pose_from_qpos(demo.wrist_qpos)
    centre = wrist.mean(axis=0)
    offset = pos[:2] - centre[:2]
    assert np.linalg.norm(offset) == pytest.approx(0.5) and pos[2] == pytest.approx(0.02)
    forearm = (np.asarray(quat_to_matrix(wquat)) @ forearm_axis(arm_hand)).mean(axis=0)[:2]
    assert np.dot(offset, forearm) / (np.linalg.norm(forearm) * 0.5) == pytest.approx(1.0)
    reach = np.asarray(quat_to_matrix(quat)) @ np.array([-1.0, 0.0, 0.0])  # UR zero-angle reach
    np.testing.assert_allclose(reach[:2], -offset / 0.5, atol=1e-9)
    with pytest.raises(ValueError, match="base_distance_m"):
        ArmSceneConfig(base_distance_m=-1.0)


def test_report_and_demo_files_round_trip(tmp_path, reachable):
    _, arm_demo, report = reachable
    path = arm_demo.save(tmp_path / "a.npz")
    loaded = ArmHandDemo.load(path)
    np.testing.assert_array_equal(loaded.qpos, arm_demo.qpos)
    assert loaded.arm_joint_names == arm_demo.arm_joint_names
    assert loaded.adapter == "xhand"
    report.write(tmp_path / "r.json", tmp_path / "r.md")
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["verdict"] == "feasible" and data["first_infeasible_frame"] is None
    assert (tmp_path / "r.md").read_text().startswith("# Arm feasibility")


def test_bad_inputs_are_clear_errors(arm_hand, reachable):
    demo, arm_demo, _ = reachable
    with pytest.raises(ValueError, match="carries 'xhand'"):
        retarget_to_arm(demo.replace(hand="allegro", joint_names=load_arm_hand(
            "ur5e", "xhand").hand.joint_names), arm_hand, base=BASE)
    with pytest.raises(ValueError, match="base pose"):
        retarget_to_arm(demo, arm_hand, base=(np.array([np.nan, 0, 0]), BASE[1]))
    with pytest.raises(TypeError, match="RobotDemo"):
        retarget_to_arm(arm_demo, arm_hand)
    bad = np.array(arm_demo.qpos)
    bad[3, 1] = np.nan
    with pytest.raises(DemoValidationError, match="'qpos': expected finite"):
        arm_demo.replace(qpos=bad)
    with pytest.raises(DemoValidationError, match="'qpos': expected shape"):
        arm_demo.replace(qpos=arm_demo.qpos[:, :-1])
    with pytest.raises(DemoValidationError, match="arm"):
        arm_demo.replace(arm="ur7")


# ----------------------------------------------------------------------------- export


def test_export_respects_the_limits(tmp_path, reachable):
    _, arm_demo, _ = reachable
    arm = load_arm("ur5e")
    traj = resample(arm_demo, rate_hz=150.0)  # 5 points per reference frame
    np.testing.assert_allclose(np.diff(traj.time_s), 1 / 150.0)
    np.testing.assert_allclose(traj.positions[::5], arm_demo.arm_qpos,
                               atol=1e-9)  # the points pass through the frames
    check = check_limits(traj, arm)
    scaled = resample(arm_demo, rate_hz=500.0, time_scale=check["min_time_scale"])
    ok = check_limits(scaled, arm)
    assert ok["within_limits"], ok["violations"]
    assert (np.abs(scaled.velocities) <= arm.velocity_limits * (1 + 1e-9)).all()
    assert (np.abs(scaled.accelerations) <= arm.accel_limits * (1 + 1e-9)).all()
    enforce(ok)
    fast = resample(arm_demo, rate_hz=500.0, time_scale=0.05)  # 20x faster than recorded
    flagged = check_limits(fast, arm)
    assert not flagged["within_limits"]
    with pytest.raises(LimitViolation, match="exceeds its limit"):
        enforce(flagged)
    write_csv(scaled, tmp_path / "t.csv")
    rows = list(csv.reader((tmp_path / "t.csv").open()))
    assert rows[0][:2] == ["time_s", "q_shoulder_pan_joint"] and len(rows) == len(scaled.time_s) + 1
    write_traj_json(scaled, tmp_path / "t.json", ok)
    data = json.loads((tmp_path / "t.json").read_text())
    assert data["joint_names"] == list(arm.joint_names)
    assert len(data["points"]) == len(scaled.time_s) and data["limit_check"]["within_limits"]
    with pytest.raises(ValueError, match="rate_hz"):
        resample(arm_demo, rate_hz=0.0)


# ----------------------------------------------------------------------------- replay + CLI


def _short_reference(task: str, n: int) -> RobotDemo:
    demo = RobotDemo.load(data_dir("trajectories") / task / "xhand.npz")
    return demo.replace(qpos=demo.qpos[:n], tip_pos=demo.tip_pos[:n],
                        keypoint_pos=demo.keypoint_pos[:n], object_pose=demo.object_pose[:n],
                        target_qpos=demo.target_qpos[:n])


def test_arm_replay_carries_the_hand(arm_hand):
    from v2p_envs.sim.arm_replay import replay_arm
    from v2p_envs.sim.replay import replay

    demo = _short_reference("place_orange", 30)
    arm_demo, report = retarget_to_arm(demo, arm_hand)
    assert report.reachable
    arm = replay_arm(arm_demo, arm_hand=arm_hand, targets="control")
    floating = replay(demo, targets="control")
    assert len(arm.pos_error_m) == len(floating.pos_error_m) == 30
    assert arm.extra["wrist_pos_error_m"].max() < 0.01  # the servos carry the hand
    assert arm.success == floating.success  # the object rests in both over these frames
    # the hand impedance (floating wrist's Cartesian PD at the FK of the arm targets) too
    soft = replay_arm(arm_demo, arm_hand=arm_hand, targets="control", arm_control="impedance")
    assert soft.extra["wrist_pos_error_m"].max() < 0.01 and soft.success == floating.success
    with pytest.raises(ValueError, match="targets"):
        replay_arm(arm_demo, arm_hand=arm_hand, targets="squeeze")
    with pytest.raises(ValueError, match="arm_control"):
        replay_arm(arm_demo, arm_hand=arm_hand, arm_control="torque")


def test_cli_arm_writes_the_reports(tmp_path):
    from v2p_envs.cli import main

    ref = _short_reference("place_orange", 12).save(tmp_path / "ref.npz")
    out = tmp_path / "out"
    assert main(["arm", str(ref), "--arm", "ur5e", "-o", str(out), "--rate-hz", "125"]) == 0
    stem = out / "place_orange_xhand_ur5e"
    for suffix in (".npz", "_feasibility.json", "_feasibility.md", "_trajectory.csv",
                   "_trajectory.json"):
        assert (stem.parent / (stem.name + suffix)).is_file()
    rows = json.loads((out / "feasibility.json").read_text())
    assert rows[0]["verdict"] in ("feasible", "infeasible")
    assert main(["arm", str(ref), "-o", str(out)]) == 2  # existing files without --force
    assert main(["arm", str(ref), "-o", str(out), "--force", "--time-scale", "auto"]) == 0
    rows = json.loads((out / "feasibility.json").read_text())
    assert rows[0]["export_within_limits"] and rows[0]["export_time_scale"] >= 1.0
    assert main(["arm", str(ref), "-o", str(out), "--force", "--time-scale", "0"]) == 2
    assert main(["arm", str(ref), "--arm", "ur7", "-o", str(out)]) == 2
    assert main(["arm", "-o", str(out)]) == 2  # neither files nor --all
    assert main(["arm", str(tmp_path / "missing.npz"), "-o", str(out)]) == 2
    # the replay with the hand impedance is recorded as such
    assert main(["arm", str(ref), "-o", str(out), "--force", "--replay",
                 "--arm-control", "impedance"]) == 0
    report = json.loads((stem.parent / (stem.name + "_feasibility.json")).read_text())
    assert report["replay"]["arm_control"] == "impedance"
    assert json.loads((out / "feasibility.json").read_text())[0]["arm_frames"] > 0
    assert main(["arm", str(ref), "-o", str(out), "--arm-control", "torque"]) == 2
