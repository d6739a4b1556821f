"""The arm-mounted environments V2P/<Task>-UR5e-XHand-v0: the floating env's task on an arm."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import v2p_envs  # noqa: F401  (registers the ids)
from v2p_envs.envs import TrackingEnv
from v2p_envs.envs.vector_env import TrackingVectorEnv

ID = "V2P/PlaceOrange-UR5e-XHand-v0"


@pytest.fixture(scope="module")
def envs():
    arm = TrackingEnv("place_orange", "xhand", arm="ur5e", randomization=None)
    floating = TrackingEnv("place_orange", "xhand", randomization=None)
    yield arm, floating
    arm.close()
    floating.close()


def test_same_task_rewards_and_thresholds_as_the_floating_env(envs):
    arm, floating = envs
    a, f = arm.core, floating.core
    assert a.terms == f.terms and a.error_columns == f.error_columns
    np.testing.assert_array_equal(a._check_thr, f._check_thr)
    np.testing.assert_array_equal(a.bank.points, f.bank.points)  # the same tracking targets
    # action: six arm joint targets + the hand's actuators (no floating wrist)
    assert arm.action_space.shape == floating.action_space.shape
    names = [a.model.actuator(int(i)).name for i in a.ids.act]
    assert all(n.startswith("arm/servo_") for n in names[:6]) and a.ids.n_base == 6
    assert all(n.startswith("hand/") for n in names[6:])
    free = [a.model.joint(j).name for j in range(a.model.njnt) if a.model.jnt_type[j] == 0]
    assert not any(n.startswith("hand/") for n in free)  # no floating wrist
    # the floating env's observation is a prefix; the arm's joints are appended, named
    assert arm.obs_blocks[:len(floating.obs_blocks)] == floating.obs_blocks
    assert [n for n, _ in arm.obs_blocks[len(floating.obs_blocks):]] == [
        "arm_joint_pos", "arm_joint_vel", "ref_arm_joint_pos"]
    assert arm.observation_space.shape[0] == sum(s for _, s in arm.obs_blocks)


def test_zero_residual_replay_carries_the_hand_and_the_orange(envs):
    arm, _ = envs
    obs, info = arm.reset(seed=0, options={"eval": True})
    errors = []
    for _ in range(100):
        *_, term, trunc, info = arm.step(arm.reference_action())
        assert not (term or trunc), info.get("fail_reasons")
        errors.append(info["error/wrist_pos"])
    # the servos hold the hand root on the reference wrist path (the IK error is ~2 mm)
    assert max(errors) < 0.02 and info["error/object_pos"] < 0.02


def test_wrist_velocity_comes_from_the_arm_motion(envs):
    import mujoco
    from scipy.spatial.transform import Rotation

    arm, _ = envs
    core = arm.core
    fastest = int(np.argmax(np.linalg.norm(core.bank.wrist_linvel[:-4], axis=1)))
    arm.reset(seed=0, options={"eval": True, "start_frame": fastest})
    for _ in range(3):
        arm.step(arm.reference_action())
    s = core.state()
    np.testing.assert_array_equal(s["arm_vel"][0], core.qvel[0, core.ids.dadr[:6]])
    # the observed wrist velocity (sensors) against one physics step's finite difference
    m, d = core.model, core.render_data(0)
    site = m.site("track/wrist").id
    p0, r0 = d.site_xpos[site].copy(), d.site_xmat[site].reshape(3, 3).copy()
    np.testing.assert_allclose(d.site_xpos[site], s["points"][0, 0])
    v0 = s["vel"][0, :6].copy()
    mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)
    dt = m.opt.timestep
    lin = (d.site_xpos[site] - p0) / dt
    ang = Rotation.from_matrix(d.site_xmat[site].reshape(3, 3) @ r0.T).as_rotvec() / dt
    v1 = d.sensordata[core.ids.wrist_vel_adr]
    assert np.linalg.norm(lin) > 0.05  # the wrist moves here
    np.testing.assert_allclose(0.5 * (v0 + v1), np.r_[lin, ang],
                               atol=0.05 * np.linalg.norm(np.r_[lin, ang]))


def test_reset_state_and_residual_groups(envs):
    arm, _ = envs
    core = arm.core
    arm.reset(seed=3)  # RSI: a random frame, the arm at its IK angles there
    g = core._g()[0]
    np.testing.assert_allclose(core.qpos[0, core.ids.qadr], core.bank.qpos[g])
    assert core.action_groups == {"arm": slice(0, 6), "fingers": slice(6, core.model.nu)}
    env = gym.make(ID, residual_scale={"arm": 0.02, "fingers": 0.1})
    scale = env.get_wrapper_attr("scale")
    assert scale[:6].tolist() == [0.02] * 6 and scale[6] == 0.1
    env.close()
    with pytest.raises(ValueError, match="expected the keys"):
        gym.make(ID, residual_scale={"wrist_pos": 0.1, "wrist_rot": 0.1, "fingers": 0.1})


def test_vector_copy_steps_like_the_single_env(envs):
    arm, _ = envs
    vec = TrackingVectorEnv(2, "place_orange", "xhand", arm="ur5e", randomization=None,
                            eval_mode=True)
    obs_v, _ = vec.reset(seed=0)
    obs_s, _ = arm.reset(seed=0, options={"eval": True})
    np.testing.assert_array_equal(obs_v[0], obs_s)
    for _ in range(5):
        a = vec.core.reference_action().astype(np.float32)
        obs_v, *_ = vec.step(a)
        obs_s, *_ = arm.step(a[0])
    np.testing.assert_array_equal(obs_v[0], obs_s)
    vec.close()


def test_wrong_arm_reference_and_stage_are_clear_errors(envs):
    arm, _ = envs
    other = arm.core.scene.arm_demos[0]
    with pytest.raises(ValueError, match="another reference"):
        TrackingEnv("place_orange", "xhand", reference="gt", arm="ur5e", arm_reference=other)
    with pytest.raises(ValueError, match="adapter"):
        TrackingEnv("place_orange", "xhand", arm="ur5e", adapter="xhand_back",
                    arm_reference=other)
    with pytest.raises(ValueError, match="residual-stage"):
        TrackingEnv(None, "xhand", stage="imitator", arm="ur5e")
    with pytest.raises(ValueError, match="only with an arm"):
        TrackingEnv("place_orange", "xhand", adapter="xhand_back")


def _yield_under_push(core, force_n: float = 20.0, steps: int = 400) -> float:
    """How far (m) a steady push on the hand root moves it, the controls held."""
    import mujoco

    m, root = core.model, core.ids.root
    site = m.site("track/wrist").id
    ends = []
    for push in (0.0, force_n):
        d = core.render_data(0)
        d.xfrc_applied[root, :3] = [push, 0.0, 0.0]
        for _ in range(steps):
            mujoco.mj_step(m, d)
        ends.append(d.site_xpos[site].copy())
    core._render_data = None
    return float(np.linalg.norm(ends[1] - ends[0]))


def test_hand_impedance_yields_like_the_floating_wrist(envs):
    arm, floating = envs
    soft = TrackingEnv("place_orange", "xhand", arm="ur5e", randomization=None,
                       arm_control="impedance")
    assert soft.action_space == arm.action_space  # still arm joint targets + hand
    moved = {}
    for name, env in (("floating", floating), ("joint", arm), ("impedance", soft)):
        env.reset(seed=0, options={"eval": True})
        moved[name] = _yield_under_push(env.core)
    # 20 N on the floating wrist's 5.3 kN/m PD: ~4 mm; the joint servos are several times
    # stiffer at the hand; the impedance gives way as the floating wrist does
    assert moved["floating"] > 0.002
    assert moved["joint"] < 0.5 * moved["floating"]
    assert moved["impedance"] == pytest.approx(moved["floating"], rel=0.05)
    # the zero-residual replay keeps the hand on the reference path under impedance too
    soft.reset(seed=0, options={"eval": True})
    for _ in range(60):
        *_, term, trunc, info = soft.step(soft.reference_action())
        assert not term, info.get("fail_reasons")
    assert info["error/wrist_pos"] < 0.02
    soft.close()
