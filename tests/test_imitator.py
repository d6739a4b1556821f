"""The base imitator's data and warm start: natural-motion references, the imitator ids, the
reference-action replay's tracking, and the behaviour-cloning fit (recipes/bc.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from recipe_modules import load_recipe

from v2p_envs.envs.evaluate import evaluate_env
from v2p_envs.envs.registration import NATURAL_MOTIONS, env_table
from v2p_envs.pipeline import NATURAL_TIP_CLEARANCE_M, natural_references


@pytest.fixture(scope="module")
def natural():
    return natural_references("xhand", 4, seed=0, n_frames=90)


def test_natural_references_are_deterministic_hand_only_and_placed(natural):
    again = natural_references("xhand", 4, seed=0, n_frames=90)
    other = natural_references("xhand", 4, seed=1, n_frames=90)
    assert [d.data_hash() for d in natural] == [d.data_hash() for d in again]
    assert natural[0].data_hash() != other[0].data_hash()
    for demo in natural:
        assert demo.task == "" and demo.n_frames == 90 and demo.hand == "xhand"
        assert demo.target_qpos is None  # no object: nothing to squeeze into
        assert np.asarray(demo.tip_pos)[..., 2].min() > 0.5 * NATURAL_TIP_CLEARANCE_M
        # the wrist hinges stay clear of their Euler singularity (middle angle +-pi/2)
        assert np.abs(np.cos(np.asarray(demo.qpos)[:, 4])).min() > 0.2
    assert {d.history[-1]["variant"] for d in natural} == {"natural_free", "natural_grasp"}
    with pytest.raises(ValueError, match="natural references"):
        natural_references("xhand", -1)


def test_imitator_ids_track_task_and_natural_references():
    assert all(kw.get("natural_motions") == NATURAL_MOTIONS
               for eid, kw in env_table().items() if "Imitate" in eid)
    from v2p_envs.envs.tracking_env import TrackingEnv

    env = TrackingEnv(None, "xhand", stage="imitator", natural_motions=2)
    assert env.core.bank.n_refs == 8 + 2
    with pytest.raises(ValueError, match="imitator stage"):
        TrackingEnv("pour_cup", "xhand", natural_motions=2)


def test_reference_replay_of_natural_motions_tracks_to_the_end():
    # hand-only PD targets are the kinematic qpos (no squeeze): the replay follows closely
    from v2p_envs.envs.tracking_env import TrackingEnv

    env = TrackingEnv(None, "xhand", stage="imitator", natural_motions=2, eval_mode=True)
    n_refs = env.core.bank.n_refs
    for ref in (n_refs - 2, n_refs - 1):  # the two natural motions
        env.reset(options={"eval": True, "reference": ref})
        steps = 0
        while True:
            _, _, term, trunc, info = env.step(env.reference_action())
            steps += 1
            if term or trunc:
                break
        assert info["success"], (ref, steps, info.get("fail_reasons"))


def test_evaluate_env_reports_hand_tracking_and_cycles_references():
    row = evaluate_env("V2P/Imitate-XHand-v0", episodes=3, natural_motions=0)
    assert row.episodes == 3 and row.reference_frames > 0
    t = row.tracking
    assert set(t) == {"wrist_pos_m", "wrist_rot_rad", "tips_m", "joints_rad"}
    assert 0 < t["wrist_pos_m"] < 0.02 and 0 < t["tips_m"] < 0.03 and 0 < t["joints_rad"] < 0.2
    # episode k starts on reference k: the mean length of the first three references
    from v2p_envs.envs.tracking_env import TrackingEnv

    lengths = TrackingEnv(None, "xhand", stage="imitator").core.bank.length[:3] - 1
    assert row.reference_frames == pytest.approx(lengths.mean())


def test_behaviour_cloning_fits_the_reference_actions():
    bc = load_recipe("bc")
    import torch as th
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from v2p_envs.envs.sb3 import SB3VecEnv

    th.manual_seed(0)
    venv = SB3VecEnv(4, task=None, hand="xhand", stage="imitator", action_mode="absolute",
                     natural_motions=1)
    env = VecNormalize(venv, norm_obs=True, norm_reward=False)
    model = PPO("MlpPolicy", env, n_steps=8, batch_size=32, seed=0, device="cpu")
    record = bc.clone_reference(model, env, venv.vector.core, steps=400, epochs=40,
                                noise=np.full(18, 0.02), std=np.full(18, 0.01), seed=0)
    assert record["samples"] == 400
    assert record["loss_last"] < 0.1 * record["loss_first"]
    np.testing.assert_allclose(th.exp(model.policy.log_std).detach().numpy(), 0.01, rtol=1e-5)
    # the same seed gives the same clone
    th.manual_seed(0)
    venv2 = SB3VecEnv(4, task=None, hand="xhand", stage="imitator", action_mode="absolute",
                      natural_motions=1)
    env2 = VecNormalize(venv2, norm_obs=True, norm_reward=False)
    model2 = PPO("MlpPolicy", env2, n_steps=8, batch_size=32, seed=0, device="cpu")
    again = bc.clone_reference(model2, env2, venv2.vector.core, steps=400, epochs=40,
                               noise=np.full(18, 0.02), std=np.full(18, 0.01), seed=0)
    assert again["loss_last"] == record["loss_last"]


def test_train_rejects_a_warm_start_for_residual_ids():
    train = load_recipe("train")
    from cli_common import UsageError

    with pytest.raises(UsageError, match="bc-steps"):
        train.resolve_config(train.parse_args(["--env", "V2P/PourCup-XHand-v0",
                                               "--bc-steps", "100"]))
    config = train.resolve_config(train.parse_args(["--env", "V2P/Imitate-XHand-v0",
                                                    "--bc-steps", "100"]))
    assert config["bc"]["steps"] == 100 and config["bc"]["epochs"] == 60
    assert config["env_kwargs"]["natural_motions"] == NATURAL_MOTIONS
    assert train.resolve_config(train.parse_args(["--env", "V2P/Imitate-XHand-v0"]))["bc"] is None


def test_freeze_actor_trains_only_the_critic_until_its_iteration():
    import torch as th
    from stable_baselines3 import PPO

    callbacks = load_recipe("callbacks")
    from v2p_envs.envs.sb3 import SB3VecEnv

    venv = SB3VecEnv(2, task=None, hand="xhand", stage="imitator", action_mode="absolute",
                     natural_motions=0)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=2, seed=0, device="cpu")
    progress = callbacks.Progress()
    actor = [p.detach().clone() for p in model.policy.action_net.parameters()]
    critic = [p.detach().clone() for p in model.policy.value_net.parameters()]
    curve_free = [callbacks.FreezeActor(progress, iterations=3)]

    class Count(callbacks._Base):
        def _on_rollout_end(self):
            self.progress.iteration += 1

    model.learn(64, callback=[Count(progress), *curve_free])  # 2 iterations, both frozen
    def same(before, module) -> bool:
        return all(th.equal(a, b) for a, b in zip(before, module.parameters(), strict=True))

    assert same(actor, model.policy.action_net)
    assert not same(critic, model.policy.value_net)
    model.learn(64, callback=[Count(progress), *curve_free], reset_num_timesteps=False)
    assert not same(actor, model.policy.action_net)


SHIPPED_IMITATOR = (Path(__file__).resolve().parents[1]
                    / "recipes/results/imitator_xhand_bc/model.zip")


def test_shipped_imitator_tracks_and_drives_a_residual_env():
    import gymnasium as gym

    from v2p_envs.envs.wrappers import SB3Base

    base = SB3Base(SHIPPED_IMITATOR)
    # the imitator alone tracks the StackBlocks hand motion (reference 0) to the end
    row = evaluate_env("V2P/Imitate-XHand-v0", episodes=1, policy=base, natural_motions=0)
    assert row.successes == 1 and row.tracking["tips_m"] < 0.01
    # as the base of a residual env: its action is the base action (hand-only prefix)
    env = gym.make("V2P/StackBlocks-XHand-v0", base=str(SHIPPED_IMITATOR))
    obs, _ = env.reset(seed=0, options={"eval": True})
    hand_dim = env.unwrapped.hand_obs_dim
    np.testing.assert_allclose(env.get_wrapper_attr("base_action"),
                               np.clip(base(obs[:hand_dim]), -1, 1), atol=1e-6)
    _, _, term, _, _ = env.step(np.zeros(env.action_space.shape, np.float32))
    assert not term
