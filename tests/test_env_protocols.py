"""Observation safety (saturated, NaN/inf, wrongly shaped actions) and the evaluation protocols."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import v2p_envs  # noqa: F401  (registers the ids)


@pytest.mark.parametrize("env_id", ["V2P/PlaceOrange-XHand-v0", "V2P/Hammer-Shadow-v0"])
def test_saturated_actions_keep_observations_finite_and_bounded(env_id):
    env = gym.make(env_id, action_mode="absolute", randomization=None)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    space, lim = env.observation_space, env.unwrapped.core.cfg.obs_limit
    worst = 0.0
    for _ in range(80):  # bang-bang: every actuator at a random end of its range
        action = np.where(rng.random(env.action_space.shape) < 0.5, -1.0, 1.0).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        assert np.isfinite(obs).all() and np.isfinite(reward)
        assert space.contains(obs) and np.abs(obs).max() <= lim
        worst = max(worst, float(np.abs(obs).max()))
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    assert worst > 0.0


def test_a_diverging_copy_terminates_on_that_step_with_reason_physics(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo's own handler would write MUJOCO_LOG.TXT here
    env = gym.make("V2P/PlaceOrange-XHand-v0", action_mode="absolute", randomization=None)
    env.reset(seed=0)
    core = env.unwrapped.core
    core.qvel[0, core.ids.dadr[6]] = 10 * core.cfg.max_speed  # a joint blown up by a solver
    obs, reward, terminated, _, info = env.step(env.unwrapped.reference_action())
    assert terminated and "physics" in info["fail_reasons"] and reward == 0.0
    assert np.isfinite(obs).all() and np.abs(obs).max() <= core.cfg.obs_limit
    core.qvel[0, core.ids.dadr[6]] = 1e12  # MuJoCo's own divergence check fires (a warning)
    env.step(env.unwrapped.reference_action())
    env.close()
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()  # its warnings go to logging


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_actions_are_refused_the_same_way(bad):
    for mode in ("absolute", "residual"):
        env = gym.make("V2P/PlaceOrange-XHand-v0", action_mode=mode, randomization=None)
        env.reset(seed=0)
        action = np.zeros(env.action_space.shape, np.float32)
        action[3] = bad
        with pytest.raises(ValueError, match="finite"):
            env.step(action)
        env.close()


def test_wrong_action_shape_names_the_expected_shape():
    for mode in ("absolute", "residual"):
        env = gym.make("V2P/PlaceOrange-XHand-v0", action_mode=mode, randomization=None)
        env.reset(seed=0)
        with pytest.raises(ValueError, match="expected"):
            env.step(np.zeros(env.action_space.shape[0] + 1, np.float32))
        env.close()


def test_robust_protocol_is_reproducible_from_its_seeds_and_differs_across_episodes():
    from v2p_envs.envs.evaluate import evaluate_env

    env = gym.make("V2P/PlaceOrange-XHand-v0")
    starts = []
    for seed in (0, 1, 0):
        env.reset(seed=seed, options={"eval": True, "perturb": True})
        core = env.unwrapped.core
        adr = core.ids.obj_qadr
        starts.append((core.qpos[0, adr:adr + 7].copy(), core.params["body_mass"][0].copy()))
    env.close()
    np.testing.assert_array_equal(starts[0][0], starts[2][0])  # same seed, same draw
    np.testing.assert_array_equal(starts[0][1], starts[2][1])
    shift = np.linalg.norm(starts[0][0][:2] - starts[1][0][:2])
    assert 0 < shift <= 0.01  # a few millimetres, different per episode
    assert not np.array_equal(starts[0][1], starts[1][1])
    a = evaluate_env("V2P/PlaceOrange-XHand-v0", episodes=3, protocol="robust", seed=5)
    b = evaluate_env("V2P/PlaceOrange-XHand-v0", episodes=3, protocol="robust", seed=5)
    assert a == b and a.protocol == "robust" and a.seeds == (5, 7)
