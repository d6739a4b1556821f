"""Evaluation rollouts from frame 0: success, E_R (rad) and E_T (m) per environment id.

Success: the episode reaches the end of the reference without any failure at the evaluation
thresholds. E_R / E_T: mean object rotation (up to symmetry) and translation error over the frames
the episode ran, as in the paper's tables. ``policy=None`` is the zero-residual replay of the
reference (residual ids) or the reference actions (imitator ids); with no randomisation and a
frame-0 start it is deterministic, so one episode is the whole story unless ``randomize``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass
class EvalRow:
    env_id: str
    episodes: int
    successes: int
    success_rate: float
    e_r_rad: float | None
    e_t_m: float | None
    mean_frames: float  # steps run per episode
    reference_frames: float  # steps of a full episode (mean over the episodes' references)
    fail_reasons: dict[str, int]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def evaluate_env(env_id: str, episodes: int = 1, policy: Callable[[np.ndarray], Any] | None
                 = None, seed: int = 0, randomize: bool = False, video: str | None = None,
                 **make_kwargs: Any) -> EvalRow:
    """Roll ``episodes`` episodes of ``env_id`` from frame 0 (see the module docstring)."""
    if not (isinstance(episodes, int | np.integer) and episodes >= 1):
        raise ValueError(f"episodes: expected an integer >= 1, got {episodes!r}")
    import gymnasium as gym

    import v2p_envs  # noqa: F401  (registers the ids)

    kwargs = dict(make_kwargs)
    if video:
        kwargs["render_mode"] = "rgb_array"
    env = gym.make(env_id, **kwargs)
    base = env.unwrapped
    residual = _is_residual(env)
    zero = np.zeros(env.action_space.shape, np.float32)
    frames_out: list[np.ndarray] = []
    successes, frames, e_r, e_t, lengths = 0, [], [], [], []
    reasons: dict[str, int] = {}
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep, options={"eval": True, "randomize": randomize})
        lengths.append(int(base.core.bank.length[base.core.ref[0]]) - 1)
        rot, pos, n = [], [], 0
        while True:
            if policy is None:
                action = zero if residual else base.reference_action()
            else:
                action = policy(obs)
            obs, _, term, trunc, info = env.step(action)
            n += 1
            if "error/object_rot" in info:
                rot.append(info["error/object_rot"])
                pos.append(info["error/object_pos"])
            if video and ep == 0:
                frames_out.append(env.render())
            if term or trunc:
                break
        successes += int(info.get("success", False))
        for r in info.get("fail_reasons", []):
            reasons[r] = reasons.get(r, 0) + 1
        frames.append(n)
        if rot:
            e_r.append(float(np.mean(rot)))
            e_t.append(float(np.mean(pos)))
    env.close()
    if video and frames_out:
        _write_video(video, frames_out, base.metadata.get("render_fps", 30))
    return EvalRow(env_id, episodes, successes, successes / episodes,
                   float(np.mean(e_r)) if e_r else None, float(np.mean(e_t)) if e_t else None,
                   float(np.mean(frames)), float(np.mean(lengths)), reasons)


def _is_residual(env: Any) -> bool:
    from ..wrappers import ResidualAction

    while hasattr(env, "env"):
        if isinstance(env, ResidualAction):
            return True
        env = env.env
    return False


def _write_video(path: str, frames: list[np.ndarray], fps: int) -> None:
    """mp4 via imageio-ffmpeg, written to a temporary name and renamed (atomic)."""
    import imageio.v2 as imageio

    from ..io import atomic_path

    with atomic_path(path) as tmp, imageio.get_writer(
            tmp, fps=fps, codec="libx264", quality=7, macro_block_size=8) as writer:
        for frame in frames:
            writer.append_data(frame)


def rows_to_markdown(rows: list[EvalRow]) -> str:
    head = ("| env id | successes | SR | E_R (rad) | E_T (m) | frames run / reference | "
            "fail reasons |\n|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        er = "-" if r.e_r_rad is None else f"{r.e_r_rad:.3f}"
        et = "-" if r.e_t_m is None else f"{r.e_t_m:.4f}"
        why = ", ".join(f"{k} {v}" for k, v in sorted(r.fail_reasons.items())) or "-"
        lines.append(f"| {r.env_id} | {r.successes}/{r.episodes} | {r.success_rate:.0%} | {er} "
                     f"| {et} | {r.mean_frames:.0f} / {r.reference_frames:.0f} | {why} |")
    return head + "\n".join(lines) + "\n"
