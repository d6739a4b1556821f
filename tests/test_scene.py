"""Scene assembly: table, task objects, floating-wrist hand; the wrist pose <-> qpos mapping."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from v2p_envs.hands import HAND_NAMES, load_hand
from v2p_envs.render import hand_picture_qpos
from v2p_envs.sim import SceneConfig, build_scene
from v2p_envs.sim.floating_base import wrist_pose_from_qpos, wrist_qpos_from_pose
from v2p_envs.tasks import TASK_NAMES, get_task


def test_table_top_is_at_zero():
    model = build_scene()[0].compile()
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table")
    assert model.geom_pos[gid][2] + model.geom_size[gid][2] == pytest.approx(0.0)
    assert model.geom_friction[gid][0] == pytest.approx(SceneConfig().table_friction)
    assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC


@pytest.mark.parametrize("task", TASK_NAMES)
def test_task_objects_rest_on_the_table(task):
    spec, info = build_scene(task)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    start = {name: data.body(name).xpos.copy() for name in info.object_bodies}
    assert set(start) == {obj.name for obj in get_task(task).objects}
    for _ in range(250):  # 0.5 s
        mujoco.mj_step(model, data)
    for name, pos in start.items():
        moved = np.linalg.norm(data.body(name).xpos - pos)
        assert moved < 0.01, f"{task}/{name} moved {moved:.3f} m while resting"


def test_wrist_pose_round_trip():
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(50, 3))
    quat = Rotation.random(50, random_state=1).as_quat()[:, [3, 0, 1, 2]]
    qpos = wrist_qpos_from_pose(pos, quat)
    pos2, quat2 = wrist_pose_from_qpos(qpos)
    np.testing.assert_allclose(pos2, pos)
    np.testing.assert_allclose(np.abs(np.sum(quat2 * quat, axis=1)), 1.0, atol=1e-9)


@pytest.mark.parametrize("name", HAND_NAMES)
def test_hand_in_scene_follows_wrist_qpos(name):
    hand = load_hand(name)
    spec, info = build_scene("place_orange", hand=hand)
    model = spec.compile()
    assert model.nu == hand.n_actuators + 6
    data = mujoco.MjData(model)
    quat = Rotation.from_rotvec([0.3, -0.5, 1.2]).as_quat()[[3, 0, 1, 2]]
    q6 = wrist_qpos_from_pose(np.array([0.1, -0.2, 0.3]), quat)
    for joint, value in zip(hand.wrist_joint_names, q6, strict=True):
        data.joint(info.hand_prefix + joint).qpos[0] = value
    mujoco.mj_kinematics(model, data)
    root = data.body(info.hand_prefix + hand.root_body)
    np.testing.assert_allclose(root.xpos, [0.1, -0.2, 0.3], atol=1e-9)
    assert abs(np.dot(root.xquat, quat)) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("name", HAND_NAMES)
def test_picture_pose_shows_an_upright_hand(name, side):
    """Every hand's human->robot wrist transform puts it the same way: fingers up, palm to the
    camera, so the thumb is on the viewer's right for a right hand and left for a left hand."""
    hand = load_hand(name, side=side)
    model = hand.compile()
    data = mujoco.MjData(model)
    q = hand_picture_qpos(hand, hand.neutral_qpos)
    for joint, value in zip([*hand.wrist_joint_names, *hand.joint_names], q, strict=True):
        data.joint(joint).qpos[0] = value
    mujoco.mj_kinematics(model, data)
    tips = {f: data.site(site).xpos.copy() for f, site in hand.tip_sites.items()}
    wrist_z = 0.25
    assert all(tip[2] > wrist_z + 0.05 for f, tip in tips.items() if f != "thumb")
    last = "little" if "little" in tips else "ring"
    sign = 1.0 if side == "right" else -1.0
    assert sign * tips["thumb"][0] > sign * tips["index"][0] > sign * tips[last][0]


def test_rotation_error_respects_object_symmetry():
    from v2p_envs.sim.replay import symmetric_rotation_error

    ident = np.array([[1.0, 0, 0, 0]])
    spin_z = Rotation.from_rotvec([0, 0, 1.0]).as_quat()[None, [3, 0, 1, 2]]
    tilt_x = Rotation.from_rotvec([0.5, 0, 0]).as_quat()[None, [3, 0, 1, 2]]
    assert symmetric_rotation_error(spin_z, ident, "none")[0] == pytest.approx(1.0)
    assert symmetric_rotation_error(spin_z, ident, "axial_z")[0] == pytest.approx(0.0, abs=1e-7)
    assert symmetric_rotation_error(tilt_x, ident, "axial_z")[0] == pytest.approx(0.5)
    assert symmetric_rotation_error(tilt_x, ident, "spherical")[0] == 0.0


@pytest.mark.parametrize("hand_name", HAND_NAMES)
def test_wrist_pd_carries_a_payload_critically_damped(hand_name):
    from v2p_envs.sim.scene import wrist_gains

    hand = load_hand(hand_name)
    cfg = SceneConfig()
    gains = wrist_gains(hand, cfg)
    own = hand.wrist_gains()
    mass = own["kv_pos"] ** 2 / (4 * own["kp_pos"])  # the hand's own gains: critically damped
    assert mass == pytest.approx(hand.total_mass_kg, rel=1e-6)
    moved = mass + cfg.wrist_payload_kg
    assert gains["kp"][0] == pytest.approx(moved * cfg.wrist_omega_rad_s**2)
    for kp, kv in zip(gains["kp"], gains["kv"], strict=True):
        assert kv == pytest.approx(2 * np.sqrt(kp * kp / cfg.wrist_omega_rad_s**2))
    spec, info = build_scene("hold_microphone", hand, cfg)
    model = spec.compile()
    for k, name in enumerate(hand.wrist_actuator_names):
        a = model.actuator(info.hand_prefix + name).id
        assert model.actuator_gainprm[a, 0] == pytest.approx(gains["kp"][k])
        assert -model.actuator_biasprm[a, 2] == pytest.approx(gains["kv"][k])
    # a 1 kg payload hanging on the wrist sags it by g / omega^2 at most (4 mm)
    data = mujoco.MjData(model)
    z = model.joint(info.hand_prefix + "wrist_z")
    data.qpos[z.qposadr[0]] = data.ctrl[model.actuator(info.hand_prefix + "a_wrist_z").id] = 0.3
    for _ in range(400):
        data.xfrc_applied[model.body(info.hand_prefix + hand.root_body).id, 2] = -9.81
        mujoco.mj_step(model, data)
    assert 0.3 - data.qpos[z.qposadr[0]] < 9.81 / cfg.wrist_omega_rad_s**2 + 1e-3
    legacy = build_scene("hold_microphone", hand, SceneConfig(wrist_omega_rad_s=None))[0].compile()
    a = legacy.actuator(info.hand_prefix + "a_wrist_x").id
    assert legacy.actuator_gainprm[a, 0] == pytest.approx(own["kp_pos"])
