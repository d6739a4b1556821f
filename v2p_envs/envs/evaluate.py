"""Evaluation rollouts from frame 0: success, E_R (rad) and E_T (m) per environment id.

Success: the episode reaches the end of the reference without any failure at the evaluation
thresholds. E_R / E_T: mean object rotation (up to symmetry) and translation error over the frames
the episode ran, as in the paper's tables. ``policy=None`` is the zero-residual replay of the
reference (residual ids) or the reference actions (imitator ids).

An env with several references (the imitator ids) starts episode ``k`` on reference
``k mod n_refs``: ``episodes = n_refs`` evaluates each once.

Two protocols (:data:`PROTOCOLS`), both from frame 0 with the deterministic policy:

* ``nominal``: the paper's; no randomisation, so every episode is the same episode (the 100 of
  the paper's tables are one episode copied);
* ``robust``: episode ``k`` is reset with seed ``seed + k`` and the
  :class:`~v2p_envs.envs.randomize.Perturbation` drawn from it (object a few mm off and turned
  a few degrees, friction and object mass within the DR ranges), so the success rate has spread.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .phases import bank_phases, phase_at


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
    protocol: str = "nominal"
    seeds: tuple[int, int] = (0, 0)  # first and last reset seed
    # mean hand tracking error over every step run: wrist_pos_m, wrist_rot_rad, tips_m (mean
    # over the fingertips), joints_rad (mean |q - q_ref| over the joints)
    tracking: dict[str, float] | None = None
    # failed episodes by the phase of the reference they failed in (see :mod:`.phases`), then
    # by reason: {"lift": {"object_pos": 3}, ...}; and every episode's steps run
    fail_phases: dict[str, dict[str, int]] = field(default_factory=dict)
    episode_frames: list[int] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


PROTOCOLS = ("nominal", "robust")


def evaluate_env(env_id: str, episodes: int | None = 1, policy: Callable[[np.ndarray], Any] | None
                 = None, seed: int = 0, randomize: bool = False, video: str | None = None,
                 protocol: str = "nominal", **make_kwargs: Any) -> EvalRow:
    """Roll ``episodes`` episodes of ``env_id`` from frame 0 (see the module docstring);
    ``randomize`` adds the training DR to the nominal protocol; ``episodes=None``: one episode
    per reference of the env."""
    if episodes is not None and not (isinstance(episodes, int | np.integer) and episodes >= 1):
        raise ValueError(f"episodes: expected an integer >= 1, got {episodes!r}")
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol: expected one of {PROTOCOLS}, got {protocol!r}")
    robust = protocol == "robust"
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
    core = base.core
    track = np.zeros(4)  # summed wrist_pos, wrist_rot, tips, joints errors
    n_refs = int(core.bank.n_refs)
    episodes = n_refs if episodes is None else episodes
    tip_cols = [k for k, c in enumerate(core.error_columns) if c.startswith("tip_")]
    phases: dict[int, Any] = {}
    by_phase: dict[str, dict[str, int]] = {}
    col = core.error_index
    for ep in range(episodes):
        options = {"eval": True, "perturb": True} if robust else {"eval": True,
                                                                    "randomize": randomize}
        if n_refs > 1:
            options["reference"] = ep % n_refs
        obs, info = env.reset(seed=seed + ep, options=options)
        lengths.append(int(base.core.bank.length[base.core.ref[0]]) - 1)
        rot, pos, n = [], [], 0
        while True:
            if policy is None:
                action = zero if residual else base.reference_action()
            else:
                action = policy(obs)
            obs, _, term, trunc, info = env.step(action)
            n += 1
            state = core.state()
            err = core.errors(state)[0]
            q_err = np.abs(state["joint_pos"][0] - core.bank.joint_pos[core._g()[0]])
            track += (err[col["wrist_pos"]], err[col["wrist_rot"]], err[tip_cols].mean(),
                      q_err.mean())
            if "error/object_rot" in info:
                rot.append(info["error/object_rot"])
                pos.append(info["error/object_pos"])
            if video and ep == 0:
                frames_out.append(env.render())
            if term or trunc:
                break
        success = bool(info.get("success", False))
        successes += int(success)
        for r in info.get("fail_reasons", []):
            reasons[r] = reasons.get(r, 0) + 1
        if not success:
            ref = int(core.ref[0])
            if ref not in phases:
                phases[ref] = bank_phases(core, ref)
            where = by_phase.setdefault(phase_at(phases[ref], int(info.get("frame", n))), {})
            for r in info.get("fail_reasons", []) or ["truncated"]:
                where[r] = where.get(r, 0) + 1
        frames.append(n)
        if rot:
            e_r.append(float(np.mean(rot)))
            e_t.append(float(np.mean(pos)))
    env.close()
    if video and frames_out:
        _write_video(video, frames_out, base.metadata.get("render_fps", 30))
    return EvalRow(env_id, episodes, successes, successes / episodes,
                   float(np.mean(e_r)) if e_r else None, float(np.mean(e_t)) if e_t else None,
                   float(np.mean(frames)), float(np.mean(lengths)), reasons, protocol,
                   (seed, seed + episodes - 1),
                   dict(zip(("wrist_pos_m", "wrist_rot_rad", "tips_m", "joints_rad"),
                            (track / max(sum(frames), 1)).tolist(), strict=True)),
                   by_phase, frames)


def _is_residual(env: Any) -> bool:
    from .wrappers import ResidualAction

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
    head = ("| env id | protocol (seeds) | successes | SR | E_R (rad) | E_T (m) | frames run / "
            "reference | fail reasons |\n|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        er = "-" if r.e_r_rad is None else f"{r.e_r_rad:.3f}"
        et = "-" if r.e_t_m is None else f"{r.e_t_m:.4f}"
        why = ", ".join(f"{k} {v}" for k, v in sorted(r.fail_reasons.items())) or "-"
        proto = f"{r.protocol} ({r.seeds[0]}-{r.seeds[1]})"
        lines.append(f"| {r.env_id} | {proto} | {r.successes}/{r.episodes} | "
                     f"{r.success_rate:.0%} | {er} "
                     f"| {et} | {r.mean_frames:.0f} / {r.reference_frames:.0f} | {why} |")
    return head + "\n".join(lines) + "\n"
