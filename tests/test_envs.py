"""The tracking environments: spaces, rewards, termination, resets, residual actions, batching."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import v2p_envs  # noqa: F401  (registers the ids)
from v2p_envs.envs import CoreConfig, Curriculum, TrackingEnv
from v2p_envs.envs import rewards as R
from v2p_envs.envs.registration import ARM_ENV_NAMES, HAND_ENV_NAMES, TASK_ENV_NAMES, env_table
from v2p_envs.envs.termination import GRACE_STEPS
from v2p_envs.envs.vector_env import TrackingVectorEnv
from v2p_envs.envs.wrappers import ResidualAction
from v2p_envs.references import MissingReferenceError, load_reference, reference_path


@pytest.fixture(scope="module")
def orange_xhand():
    env = TrackingEnv("place_orange", "xhand")
    yield env
    env.close()


def test_registry_has_53_ids_matching_the_task_hand_and_arm_registries():
    from v2p_envs.arms import load_arm
    from v2p_envs.hands import load_hand
    from v2p_envs.tasks import TASK_NAMES, get_task

    ids = [k for k in gym.registry if k.startswith("V2P/")]
    # 8 tasks x 5 hands + 5 imitator ids + 8 tasks on the UR5e with the XHand
    assert len(ids) == 53 and set(ids) == set(env_table())
    assert sum("-UR5e-XHand-" in k for k in ids) == 8
    for arm, (name, hands) in ARM_ENV_NAMES.items():
        meta = load_arm(arm)
        assert name == meta.env_name
        assert set(hands) == {a.get("hand", k) for k, a in meta.adapters.items()}
    assert TASK_ENV_NAMES == {t: get_task(t).env_name for t in TASK_NAMES}
    assert HAND_ENV_NAMES == {h: load_hand(h).metadata["env_name"] for h in HAND_ENV_NAMES}


def test_reward_is_the_sum_of_the_logged_terms_and_matches_the_paper_table(orange_xhand):
    env = orange_xhand
    env.reset(seed=1)
    _, reward, *_, info = env.step(env.reference_action())
    terms = {k[7:]: v for k, v in info.items() if k.startswith("reward/")}
    assert set(terms) == set(R.terms_for(("thumb", "index", "middle", "ring", "little"), True))
    assert reward == pytest.approx(sum(terms.values()), rel=1e-12)
    # a term is w * exp(-alpha * error): recompute one from the logged error
    term = R.REWARD_TABLE["tip_thumb"]
    assert terms["tip_thumb"] == pytest.approx(
        term.weight * np.exp(-term.alpha * info["error/tip_thumb"]))
    assert R.REWARD_TABLE["object_pos"] == R.Term(80.0, 5.0, "residual")


def test_four_finger_hand_has_no_little_finger_term():
    env = TrackingEnv("stack_blocks", "allegro")
    env.reset(seed=0)
    *_, info = env.step(env.reference_action())
    assert "reward/tip_little" not in info and "reward/tip_ring" in info
    assert "tip_little" not in env.core.terms
    env.close()


def test_imitator_stage_has_no_object_terms_and_a_shorter_observation():
    env = TrackingEnv(None, "xhand", stage="imitator")
    obs, info = env.reset(seed=0)
    assert obs.shape == (env.hand_obs_dim,)
    assert env.core.bank.n_refs == 8  # every task's reference of the hand
    *_, info = env.step(env.reference_action())
    assert not any(k.startswith("reward/object") or k == "reward/contact" for k in info)
    assert env.core.cfg.friction_hand == 4.0  # the paper's imitator-stage hand friction
    env.close()


def test_same_seed_same_rollout():
    def rollout(seed: int) -> np.ndarray:
        env = TrackingEnv("pour_mug", "inspire")
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        out = [obs]
        for _ in range(12):
            a = env.reference_action() + 0.05 * rng.standard_normal(env.action_space.shape)
            obs, r, term, trunc, _ = env.step(np.clip(a, -1, 1).astype(np.float32))
            out.append(np.append(obs, r))
            if term or trunc:
                break
        env.close()
        return np.concatenate(out)

    np.testing.assert_array_equal(rollout(3), rollout(3))
    assert not np.array_equal(rollout(3), rollout(4))


def test_reference_state_initialisation_and_eval_reset(orange_xhand):
    env = orange_xhand
    core = env.core
    starts = set()
    for seed in range(6):
        env.reset(seed=seed)
        starts.add(int(core.frame[0]))
        g = core.bank.offset[0] + core.frame[0]
        np.testing.assert_allclose(core.qpos[0, core.ids.qadr], core.bank.qpos[g])
    assert len(starts) > 1
    _, info = env.reset(seed=0, options={"eval": True})
    assert info["frame"] == 0
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"bogus": 1})


def test_truncation_at_the_end_of_the_reference_and_success_flag():
    env = TrackingEnv("place_orange", "arti_mano")
    last = int(env.core.bank.length[0]) - 1
    env.reset(seed=0, options={"eval": True, "start_frame": last - 3})
    flags = []
    for _ in range(3):
        *_, term, trunc, info = env.step(env.reference_action())
        flags.append((term, trunc))
    assert flags[-1] == (False, True) and not any(t for t, _ in flags[:-1])
    assert info["frame"] == last and info["success"] is True and info["is_success"] is True
    env.close()


def test_termination_when_tracking_is_lost_only_after_the_grace_steps(orange_xhand):
    env = orange_xhand
    env.reset(seed=0, options={"eval": True, "start_frame": 0})
    away = env.reference_action()
    away[:3] = -1.0  # wrist target to a corner of the workspace box
    for step in range(1, GRACE_STEPS + 5):
        *_, term, trunc, info = env.step(away)
        if step < GRACE_STEPS:
            assert not term
        if term:
            break
    assert term and step == GRACE_STEPS and "tips" in info["fail_reasons"]
    assert info["success"] is False


def test_curriculum_factor_tightens_to_the_evaluation_thresholds():
    c = Curriculum(start=3.0, steps=100)
    assert c.factor(0) == 3.0 and c.factor(50) == 2.0 and c.factor(100) == c.factor(10**6) == 1.0
    env = TrackingEnv("place_orange", "xhand", curriculum=Curriculum(3.0, 10))
    env.reset(seed=0)
    for _ in range(5):
        env.step(env.reference_action())
    assert env.core.curriculum_factor() == pytest.approx(2.0)
    env.set_curriculum_factor(1.5)
    assert env.core.curriculum_factor() == 1.5
    env.close()


def test_domain_randomisation_changes_parameters_in_training_not_in_eval():
    env = TrackingEnv("hammer", "xhand")
    nominal, params = env.core.model, env.core.params
    env.reset(seed=0)
    obj = env.core.ids.obj_body
    assert params["body_mass"][0, obj] != nominal.body_mass[obj]
    assert not np.allclose(params["gravity"][0], nominal.opt.gravity)
    env.reset(seed=0, options={"eval": True})
    assert params["body_mass"][0, obj] == nominal.body_mass[obj]
    np.testing.assert_array_equal(params["geom_friction"][0], nominal.geom_friction)
    env.close()
    off = TrackingEnv("hammer", "xhand", randomization=None)
    assert off.core.params is None
    off.close()


def test_randomised_mass_changes_the_physics():
    def drop(mass_scale: float) -> float:
        from dataclasses import replace

        from v2p_envs.envs import Randomization

        rand = Randomization(gravity_scale=(1, 1), gravity_tilt_rad=0.0,
                             friction_scale=(1, 1), object_mass_scale=(mass_scale, mass_scale))
        env = TrackingEnv("place_orange", "xhand", randomization=replace(rand))
        env.reset(seed=0, options={"start_frame": 120})
        for _ in range(10):
            *_, info = env.step(env.reference_action())
        env.close()
        return info["error/object_pos"]

    assert drop(1.0) != drop(3.0)


def test_residual_wrapper_with_zero_residual_reproduces_the_base():
    plain = TrackingEnv("use_brush", "xhand")
    wrapped = ResidualAction(TrackingEnv("use_brush", "xhand"), base="reference")
    obs_a, _ = plain.reset(seed=7)
    obs_b, _ = wrapped.reset(seed=7)
    nu = plain.action_space.shape[0]
    assert wrapped.observation_space.shape == (plain.observation_space.shape[0] + nu,)
    for _ in range(10):
        base = plain.reference_action()
        np.testing.assert_allclose(obs_b[-nu:], base, atol=1e-6)
        obs_a, r_a, *_ = plain.step(base)
        obs_b, r_b, *_ = wrapped.step(np.zeros(nu, np.float32))
        np.testing.assert_allclose(obs_b[:-nu], obs_a, atol=1e-6)
        assert r_a == pytest.approx(r_b)
    calls = []
    custom = ResidualAction(TrackingEnv("use_brush", "xhand"),
                            base=lambda o: calls.append(o.shape) or np.zeros(nu))
    custom.reset(seed=0)
    assert calls == [plain.observation_space.shape]
    for env in (plain, wrapped, custom):
        env.close()


def test_missing_reference_or_checkpoint_and_bad_input_raise_clear_errors(tmp_path):
    with pytest.raises(MissingReferenceError, match="v2p build"):
        TrackingEnv("place_orange", "xhand", reference="nonexistent_variant")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        TrackingEnv("place_orange", "xhand", reference=str(tmp_path / "missing.npz"))
    with pytest.raises(ValueError, match="hand 'allegro'"):
        TrackingEnv("place_orange", "xhand",
                    reference=str(reference_path("place_orange", "allegro")))
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        gym.make("V2P/PlaceOrange-XHand-v0", base=str(tmp_path / "nope.zip"))
    with pytest.raises(ValueError, match="unknown hand"):
        TrackingEnv("place_orange", "robotiq")
    with pytest.raises(ValueError, match="unknown"):
        TrackingEnv("juggle", "xhand")
    with pytest.raises(TypeError, match="unknown environment option"):
        TrackingEnv("place_orange", "xhand", frobnicate=1)
    env = TrackingEnv("place_orange", "xhand")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(env.action_space.shape, np.nan))
    env.close()


def test_vector_env_copies_equal_single_envs_seeded_seed_plus_i():
    vec = TrackingVectorEnv(2, "place_orange", "xhand")
    singles = [TrackingEnv("place_orange", "xhand") for _ in range(2)]
    obs, _ = vec.reset(seed=5)
    ref = np.stack([e.reset(seed=5 + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(obs, ref)
    rng = np.random.default_rng(0)
    for _ in range(15):
        a = np.clip(vec.core.reference_action() + 0.05 * rng.standard_normal(
            vec.action_space.shape), -1, 1).astype(np.float32)
        obs, rew, term, trunc, infos = vec.step(a)
        for i, env in enumerate(singles):
            o, r, te, tr, _ = env.step(a[i])
            assert r == rew[i] and te == term[i] and tr == trunc[i]
            if te or tr:
                np.testing.assert_array_equal(infos["final_obs"][i], o)
                env.reset()
            else:
                np.testing.assert_array_equal(obs[i], o)
    vec.close()


def test_vector_env_residual_mode_zero_action_is_the_reference_replay():
    vec = TrackingVectorEnv(2, "place_orange", "arti_mano", action_mode="residual",
                            eval_mode=True, randomization=None)
    obs, _ = vec.reset(seed=0)
    nu = vec.single_action_space.shape[0]
    np.testing.assert_allclose(obs[:, -nu:], vec.core.reference_action(), atol=1e-6)
    for _ in range(20):
        obs, _, term, trunc, _ = vec.step(np.zeros((2, nu), np.float32))
    np.testing.assert_array_equal(obs[0], obs[1])  # same frame-0 start, no randomisation
    vec.close()


def test_rgb_array_render(orange_xhand):
    env = TrackingEnv("place_orange", "xhand", render_mode="rgb_array", render_size=(160, 120))
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()


def test_reference_actions_stay_inside_the_action_box():
    for hand in HAND_ENV_NAMES:
        core = TrackingEnv(None, hand, stage="imitator").core
        act = core.action_from_ctrl(core.bank.ctrl)
        wrist = act[:, :6]
        assert np.abs(wrist).max() < 1.0, hand  # wrist targets never clipped
        core.close()


@pytest.mark.parametrize("env_id", sorted(env_table()))
def test_check_env_on_every_registered_id(env_id):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, config=CoreConfig(curriculum=Curriculum(2.0, 1000)))
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env, warn=True, skip_render_check=True)
    env.close()


def test_a_diverged_simulation_ends_the_episode_with_zero_reward(orange_xhand):
    import mujoco

    env = orange_xhand
    env.reset(seed=0, options={"eval": True})
    core = env.core
    # Make the next step blow up: a NaN velocity makes MuJoCo reset the data mid-step.
    core.qvel[0, core.ids.dadr[0]] = np.nan
    *_, reward, term, trunc, info = env.step(env.reference_action())
    assert term and reward == 0.0 and "physics" in info["fail_reasons"]
    assert np.isfinite(core.qpos).all()
    warnings = core.batch.bind("warning")[0]
    assert warnings[mujoco.mjtWarning.mjWARN_BADQVEL, 0] >= 1


def test_sb3_vec_env_adapter_reports_episodes_like_monitor():
    from stable_baselines3.common.vec_env import VecNormalize

    from v2p_envs.envs.sb3 import SB3VecEnv

    env = SB3VecEnv(2, task="place_orange", hand="xhand", action_mode="residual")
    env.seed(3)
    venv = VecNormalize(env)
    obs = venv.reset()
    assert obs.shape == (2, env.observation_space.shape[0])
    done_infos = []
    for _ in range(60):
        actions = np.ones((2, env.action_space.shape[0]), np.float32)  # drive off the reference
        obs, reward, done, infos = venv.step(actions)
        done_infos += [info for d, info in zip(done, infos, strict=True) if d]
        if len(done_infos) >= 2:
            break
    assert done_infos, "a full-scale residual must lose the reference and end episodes"
    info = done_infos[0]
    assert {"terminal_observation", "episode", "is_success", "TimeLimit.truncated"} <= set(info)
    assert info["episode"]["l"] >= GRACE_STEPS and info["is_success"] is False
    venv.close()


def test_sb3_imitator_checkpoint_as_the_base_of_a_task_env(tmp_path):
    from stable_baselines3 import PPO

    imitate = TrackingEnv(None, "allegro", stage="imitator")
    model = PPO("MlpPolicy", imitate, n_steps=16, batch_size=16, n_epochs=1, seed=0,
                device="cpu")
    model.learn(16)
    model.save(tmp_path / "imitator.zip")
    imitate.close()
    env = gym.make("V2P/StackBlocks-Allegro-v0", base=str(tmp_path / "imitator.zip"))
    obs, _ = env.reset(seed=0)
    inner = env.unwrapped
    nu = env.action_space.shape[0]
    prefix = obs[: inner.hand_obs_dim]
    expected, _ = model.predict(prefix, deterministic=True)
    np.testing.assert_allclose(obs[-nu:], np.clip(expected, -1, 1), atol=1e-6)
    env.close()


def test_record_video_wrapper_writes_an_mp4(tmp_path):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = gym.make("V2P/PlaceOrange-XHand-v0", render_mode="rgb_array",
                   render_size=(160, 120))
    env = RecordVideo(env, str(tmp_path), episode_trigger=lambda ep: True,
                      disable_logger=True)
    env.reset(seed=0, options={"eval": True, "start_frame": 150})
    for _ in range(6):
        *_, term, trunc, _ = env.step(np.zeros(env.action_space.shape, np.float32))
        if term or trunc:
            break
    env.close()
    assert list(tmp_path.glob("*.mp4"))


def test_control_decimation_interpolates_the_reference():
    env = TrackingEnv("place_orange", "arti_mano", control_decimation=2, randomization=None)
    core = env.core
    frames = load_reference("place_orange", "arti_mano").n_frames
    assert core.bank.length[0] == 2 * (frames - 1) + 1
    assert core.dt == pytest.approx(1 / 60)
    env.reset(seed=0, options={"eval": True})
    for _ in range(20):
        *_, term, trunc, info = env.step(env.reference_action())
    assert not term and info["error/wrist_pos"] < 0.01
    env.close()


def test_evaluation_with_randomisation_differs_between_episodes():
    from v2p_envs.envs.evaluate import evaluate_env

    plain = evaluate_env("V2P/PlaceOrange-ArtiMano-v0", episodes=2)
    assert plain.successes in (0, 2)  # deterministic: both episodes alike
    noisy = evaluate_env("V2P/PlaceOrange-ArtiMano-v0", episodes=2, randomize=True)
    assert noisy.e_t_m != plain.e_t_m
    assert plain.reference_frames == load_reference("place_orange", "arti_mano").n_frames - 1


def test_fixed_objects_are_placed_where_the_reference_has_them():
    """A reference from an estimate has its own layout: the glass (fixed) goes where it says."""
    import gymnasium as gym

    from v2p_envs.references import load_reference

    ref = load_reference("pour_mug", "xhand", "gt")
    k = ref.object_names.index("glass")
    pose = np.array(ref.object_pose)
    pose[:, k, :3] += [0.03, -0.02, 0.0]
    moved = ref.replace(object_pose=pose)
    env = gym.make("V2P/PourMug-XHand-v0", reference=moved)
    model = env.unwrapped.core.model
    np.testing.assert_allclose(model.body_pos[model.body("glass").id], pose[0, k, :3])
    gt = gym.make("V2P/PourMug-XHand-v0", reference="gt").unwrapped.core.model  # task layout
    np.testing.assert_allclose(gt.body_pos[gt.body("glass").id], ref.object_pose[0, k, :3],
                               atol=1e-9)
    # the default reference is the paper's chain on the estimate, with the estimate's layout
    full = load_reference("pour_mug", "xhand")
    assert full.history[-1]["variant"] == "full"
    default = gym.make("V2P/PourMug-XHand-v0").unwrapped.core.model
    np.testing.assert_allclose(default.body_pos[default.body("glass").id],
                               full.object_pose[0, k, :3], atol=1e-9)


# ---------------------------------------------------------------- object assist (training only)
def _replay_frames(env) -> tuple[int, bool]:
    n = 0
    while True:
        _, _, term, trunc, info = env.step(np.zeros(env.action_space.shape, np.float32))
        n += 1
        if term or trunc:
            return n, bool(info.get("success", False))


def test_object_assist_carries_the_object_and_fades_out():
    import gymnasium as gym

    plain = gym.make("V2P/PourCup-XHand-v0", randomization=None)
    helped = gym.make("V2P/PourCup-XHand-v0", randomization=None, assist_steps=10**9)
    for env in (plain, helped):
        env.unwrapped.set_curriculum_factor(1.0)  # the evaluation thresholds
        env.reset(seed=0, options={"start_frame": 0})
    core = helped.unwrapped.core
    assert core.assist_weight()[0] == pytest.approx(1.0)
    n_plain, _ = _replay_frames(plain)
    n_helped, ok = _replay_frames(helped)
    assert n_helped > n_plain + 50  # the replay drops the cup at lift-off; the assist holds it
    # never in evaluation mode, and nothing applied once the weight has reached 0
    helped.reset(seed=0, options={"eval": True})
    assert core.assist_weight()[0] == 0.0
    helped.step(np.zeros(helped.action_space.shape, np.float32))
    assert not core._xfrc.any()
    fading = gym.make("V2P/PourCup-XHand-v0", randomization=None, assist_steps=10)
    fading.reset(seed=0, options={"start_frame": 0})
    weights = []
    for _ in range(12):
        weights.append(float(fading.unwrapped.core.assist_weight()[0]))
        fading.step(np.zeros(fading.action_space.shape, np.float32))
    assert weights[0] == 1.0 and weights[5] == pytest.approx(0.5) and weights[10:] == [0.0, 0.0]
    assert not fading.unwrapped.core._xfrc.any()
