"""Behaviour-cloning warm start of the imitator: its policy mean fitted to the reference actions.

The imitator's absolute actions span the whole wrist box (1.4 m) and every joint range, so
PPO from a random policy with the paper's std (log std 0: the wrist target jumps ~0.7 m a step)
spends millions of steps learning what the reference replay already does: command the next
frame's PD targets. :func:`clone_reference` rolls the batched env with the reference actions
plus Gaussian noise (DART-style: the states a slightly-off policy visits, labelled with the
reference action there), fitting the VecNormalize statistics on the way, then fits the policy's
action mean to those labels by mean-squared error (Adam, minibatches). PPO then starts from a
policy that already tracks, with a small per-group exploration std (:func:`set_log_std`).
Used by ``train.py --bc-steps N`` for a new imitator run; a resumed run starts from its
checkpoint (the warm start is part of step 0's checkpoint).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch as th


def collect(env: Any, core: Any, steps: int, noise: np.ndarray, seed: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """(raw observations, reference actions) of ``steps`` env steps of the noisy reference
    replay; ``env`` is the VecNormalize-wrapped SB3 env (its statistics update as it runs)."""
    rng = np.random.default_rng(seed)
    env.reset()
    n = env.num_envs
    obs, labels = [], []
    for _ in range(max(1, steps // n)):
        raw = env.get_original_obs()
        ref = core.reference_action().astype(np.float32)
        obs.append(np.array(raw, dtype=np.float32))
        labels.append(ref)
        act = np.clip(ref + noise * rng.standard_normal(ref.shape), -1.0, 1.0)
        env.step(act.astype(np.float32))
    return np.concatenate(obs), np.concatenate(labels)


def action_mean(policy: Any, obs: th.Tensor) -> th.Tensor:
    """The Gaussian policy's mean action for (normalised) observations."""
    features = policy.extract_features(obs, policy.pi_features_extractor)
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


def fit(policy: Any, obs: np.ndarray, labels: np.ndarray, epochs: int, batch: int = 1024,
        lr: float = 3e-3, seed: int = 0) -> list[float]:
    """MSE of the policy mean on ``labels``, cosine-annealed Adam; returns the mean loss of
    every epoch. The wrist action needs ~1e-3 of its range (1 mm): on XHand's data 30 epochs
    of 4096-sample batches at 1e-3 left a 1.5e-2 RMSE (1 cm), 60 epochs of 1024 at 3e-3
    reached 2.8e-3 (2 mm) on held-out samples."""
    gen = th.Generator().manual_seed(seed)
    x, y = th.as_tensor(obs), th.as_tensor(labels)
    params = [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters(),
              *policy.pi_features_extractor.parameters()]
    opt = th.optim.Adam(params, lr=lr)
    sched = th.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs))
    losses = []
    policy.set_training_mode(True)
    for _ in range(epochs):
        perm = th.randperm(x.shape[0], generator=gen)
        total, count = 0.0, 0
        for start in range(0, x.shape[0], batch):
            idx = perm[start:start + batch]
            loss = th.mean((action_mean(policy, x[idx]) - y[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * idx.numel()
            count += idx.numel()
        sched.step()
        losses.append(total / count)
    policy.set_training_mode(False)
    return losses


def set_log_std(policy: Any, std: np.ndarray) -> None:
    """Per-dimension exploration std of the Gaussian policy (SB3 keeps its log)."""
    with th.no_grad():
        policy.log_std.copy_(th.as_tensor(np.log(std), dtype=policy.log_std.dtype))


def clone_reference(model: Any, env: Any, core: Any, steps: int, epochs: int,
                    noise: np.ndarray, std: np.ndarray, seed: int) -> dict[str, Any]:
    """The whole warm start on ``model`` (an SB3 PPO on ``env``); returns its record for
    config.json (samples, losses, times)."""
    t0 = time.time()
    raw, labels = collect(env, core, steps, noise, seed)
    t_collect = time.time() - t0
    obs = env.normalize_obs(raw).astype(np.float32)
    losses = fit(model.policy, obs, labels, epochs, seed=seed)
    set_log_std(model.policy, std)
    with th.no_grad():
        pred = action_mean(model.policy, th.as_tensor(obs[:65536])).numpy()
    rmse = np.sqrt(np.mean((pred - labels[:65536]) ** 2, axis=0))
    env.reset()
    return {"samples": int(raw.shape[0]), "epochs": int(epochs),
            "loss_first": losses[0], "loss_last": losses[-1],
            "action_rmse_wrist_pos": float(rmse[:3].mean()),
            "action_rmse_wrist_rot": float(rmse[3:6].mean()),
            "action_rmse_fingers": float(rmse[6:].mean()),
            "collect_s": round(t_collect, 1), "fit_s": round(time.time() - t0 - t_collect, 1)}
