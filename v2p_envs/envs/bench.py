"""Throughput of the environments against raw MuJoCo physics of the same model and substeps.

Workload: every copy replays the reference from frame 0 (the zero-residual actions, eval resets,
no randomisation), so environments and raw physics integrate the same contact-rich states. Raw
rates: the recorded control sequence stepped with ``mj_step`` in a Python loop (one thread), and
by ``mjbatch`` over N copies on the machine's threads without any Python per step but setting
the controls (the best case for batched physics). Ratios: env control steps/s x substeps over
raw physics steps/s. The single env's Python overhead is its non-physics CPU time over its
physics CPU time, both measured inside the same run.
"""

from __future__ import annotations

import time
from typing import Any

import mujoco
import numpy as np

from .tracking_env import TrackingEnv
from .vector_env import TrackingVectorEnv


def _episode_controls(env: TrackingEnv) -> tuple[np.ndarray, np.ndarray, int]:
    """(initial integration state, full ctrl vectors (T, nu)) of the eval reference replay."""
    core = env.core
    env.reset(seed=0, options={"eval": True})
    state = core.batch.bind("state")[0].copy()
    ctrls = []
    while True:
        a = env.reference_action()
        full = core.ctrl[0].copy()
        full[core.ids.act] = core.ctrl_from_action(a[None])[0]
        ctrls.append(full)
        *_, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    return state, np.array(ctrls), core.substeps


def raw_rates(env: TrackingEnv, n_copies: int, threads: int) -> dict[str, float]:
    """Raw physics steps/s: one thread (Python ``mj_step`` loop) and ``threads`` threads
    (``mjbatch``, ``n_copies`` copies, controls set once per control step)."""
    import mjbatch

    model = env.core.model
    state, ctrls, sub = _episode_controls(env)
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
    t = time.perf_counter()
    for u in ctrls:
        data.ctrl[:] = u
        for _ in range(sub):
            mujoco.mj_step(model, data)
    one = len(ctrls) * sub / (time.perf_counter() - t)
    batch = mjbatch.Batch(model, n_copies, num_threads=threads)
    rows, ctrl = batch.bind("state"), batch.bind("ctrl")
    rows[:] = state
    batch.step(nstep=1)  # load the states (and warm the pool)
    rows[:] = state
    t = time.perf_counter()
    for u in ctrls:
        ctrl[:] = u
        batch.step(nstep=sub)
    multi = n_copies * len(ctrls) * sub / (time.perf_counter() - t)
    return {"raw_1thread": one, f"raw_{threads}threads": multi, "substeps": sub,
            "episode_steps": len(ctrls)}


def _time_single(env: TrackingEnv, steps: int) -> tuple[float, float]:
    """(control steps/s, Python time / physics time): physics = the wall time spent in the
    core's ``physics`` (substeps + the closing ``mj_forward``), measured inside the same run
    (wall time: mjbatch may step on a worker thread, which the caller's CPU clock misses)."""
    core = env.core
    inner, spent = core.physics, [0.0]

    def timed(ctrl: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        out = inner(ctrl)
        spent[0] += time.perf_counter() - t0
        return out

    core.physics = timed
    try:
        env.reset(seed=0, options={"eval": True})
        t = time.perf_counter()
        for _ in range(steps):
            *_, term, trunc, _ = env.step(env.reference_action())
            if term or trunc:
                env.reset(options={"eval": True})
        total = time.perf_counter() - t
    finally:
        core.physics = inner
    return steps / total, (total - spent[0]) / spent[0]


def _time_vector(vec: Any, steps: int, actions: Any) -> float:
    vec.reset(seed=0, options={"eval": True})
    t = time.perf_counter()
    for _ in range(steps):
        vec.step(actions(vec))
    return steps * vec.num_envs / (time.perf_counter() - t)


def bench_env(task: str = "place_orange", hand: str = "xhand", sizes: tuple[int, ...] = (8, 16),
              steps: int = 300, threads: int = 2, gym_vector: bool = True) -> dict[str, Any]:
    """Steps/s of one env, the batched vector env and gymnasium's vector envs, vs raw physics."""
    import gymnasium as gym

    cfg = {"randomization": None}
    single = TrackingEnv(task, hand, eval_mode=True, **cfg)
    raw = raw_rates(single, max(sizes), threads)
    sub = raw["substeps"]
    out: dict[str, Any] = {"task": task, "hand": hand, **raw}
    out["env_1"], out["python_overhead_env_1"] = _time_single(single, steps)
    out["ratio_env_1_vs_raw_1thread"] = out["env_1"] * sub / raw["raw_1thread"]
    single.close()
    for n in sizes:
        vec = TrackingVectorEnv(n, task, hand, eval_mode=True, n_threads=threads, **cfg)
        rate = _time_vector(vec, max(1, steps // n * 4), lambda v: v.core.reference_action())
        out[f"vector_{n}"] = rate
        out[f"ratio_vector_{n}_vs_raw_{threads}threads"] = rate * sub / raw[
            f"raw_{threads}threads"]
        vec.close()
    if gym_vector:
        def factory() -> TrackingEnv:
            return TrackingEnv(task, hand, eval_mode=True, **cfg)

        n = sizes[0]
        for name, cls in (("sync", gym.vector.SyncVectorEnv), ("async", gym.vector.AsyncVectorEnv)):
            vec = cls([factory for _ in range(n)])
            # replay actions: each copy's reference action through its own env object
            if name == "sync":
                def act(v):
                    return np.stack([e.reference_action() for e in v.envs])
            else:
                def act(v):
                    return np.stack(v.call("reference_action"))
            rate = _time_vector(vec, max(1, steps // n * 2), act)
            out[f"{name}_vector_{n}"] = rate
            out[f"ratio_{name}_{n}_vs_raw_{threads}threads"] = rate * sub / raw[
                f"raw_{threads}threads"]
            vec.close()
    return out
