#!/usr/bin/env python
"""Trace one nominal frame-0 episode frame by frame: where and why a policy (or the replay) fails.

    python recipes/trace.py out/runs/brush/best --out out/trace/brush
    python recipes/trace.py --env V2P/UseBrush-XHand-v0 --out out/trace/brush_replay

Writes ``OUT/trace.csv`` (one row per step: frame, every tracking error, each fingertip's contact
force on the object, the object's and its reference's height, the phase) and ``OUT/trace.png``
(errors against their thresholds, tip forces, object height), and prints the frame and reason
of the failure and the phase it falls in. Phases come from the reference alone
(:mod:`v2p_envs.envs.phases`): ``approach`` before any reference fingertip is within 1 cm of
the object, ``grasp`` from then until the reference object has risen 1 cm, ``lift`` while it
keeps rising, ``transport`` while it is up, ``release`` once it is back within 1 cm of its start
height.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cli_common import Parser, UsageError, check_creatable_dir, check_env_id, run  # noqa: E402

from v2p_envs.envs.phases import PHASES, bank_phases, reference_phases  # noqa: E402,F401


def parse_args(argv: list[str] | None = None):
    p = Parser(prog="trace.py", description=__doc__.splitlines()[0])
    p.add_argument("model", nargs="?", default=None,
                   help="model .zip or run/checkpoint folder (omit for the zero-residual replay)")
    p.add_argument("--env", default=None, help="env id (default: the model's config.json)")
    p.add_argument("--out", required=True, help="output folder for trace.csv / trace.png")
    p.add_argument("--protocol", choices=("nominal", "robust"), default="nominal")
    p.add_argument("--seed", type=int, default=0, help="robust protocol: the episode's seed")
    return p.parse_args(argv)


def trace_episode(env_id: str, policy: Any, kwargs: dict[str, Any], protocol: str = "nominal",
                  seed: int = 0) -> dict[str, Any]:
    """Roll one frame-0 episode; per-step arrays and the failure (frame, reasons)."""
    import gymnasium as gym

    import v2p_envs  # noqa: F401  (registers the ids)

    env = gym.make(env_id, **kwargs)
    base = env.unwrapped
    core = base.core
    options = {"eval": True, "perturb": protocol == "robust"}
    obs, info = env.reset(seed=seed, options=options)
    zero = np.zeros(env.action_space.shape, np.float32)
    bank, ref = core.bank, int(core.ref[0])
    rows, reasons = [], []
    while True:
        action = zero if policy is None else policy(obs)
        obs, _, term, trunc, info = env.step(action)
        s = core.state()
        g = int(core._g()[0])
        row = {"frame": info["frame"]}
        row.update({k[6:]: v for k, v in info.items() if k.startswith("error/")})
        if "tip_force" in s:
            row.update({f"force_{f}": float(s["tip_force"][0, k])
                        for k, f in enumerate(core.hand.fingers)})
            row["object_z"] = float(s["points"][0, -1, 2])
            row["ref_object_z"] = float(bank.points[g, -1, 2])
        rows.append(row)
        if term or trunc:
            reasons = info.get("fail_reasons", [])
            break
    length = int(bank.length[ref])
    phases = bank_phases(core, ref)
    env.close()
    return {"rows": rows, "success": bool(info.get("success", False)), "reasons": reasons,
            "length": length, "phases": phases,
            "thresholds": _thresholds(core)}


def _thresholds(core: Any) -> dict[str, float]:
    cols = [core.error_columns[k] for k in core._check_cols]
    return dict(zip(cols, core._check_thr.tolist(), strict=True))


def _plot(path: Path, result: dict[str, Any], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from v2p_envs.io import atomic_path

    rows = result["rows"]
    frame = np.array([r["frame"] for r in rows])
    thr = result["thresholds"]
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for name, limit in thr.items():
        ratio = np.array([r[name] for r in rows]) / limit
        axes[0].plot(frame, ratio, label=name, lw=1)
    axes[0].axhline(1.0, color="k", ls="--", lw=0.8)
    axes[0].set_ylabel("error / threshold")
    axes[0].set_ylim(0, 2)
    axes[0].legend(fontsize=6, ncol=4)
    forces = [k for k in rows[0] if k.startswith("force_")]
    for k in forces:
        axes[1].plot(frame, [r[k] for r in rows], label=k[6:], lw=1)
    axes[1].set_ylabel("tip force on object (N)")
    axes[1].legend(fontsize=6, ncol=5)
    if "object_z" in rows[0]:
        axes[2].plot(frame, [r["object_z"] for r in rows], label="object")
        axes[2].plot(frame, [r["ref_object_z"] for r in rows], "--", label="reference")
        axes[2].set_ylabel("object height (m)")
        axes[2].legend(fontsize=7)
    if result["phases"] is not None:
        ph = result["phases"]
        for k in range(1, ph.size):
            if ph[k] != ph[k - 1]:
                for ax in axes:
                    ax.axvline(k, color="grey", lw=0.6, alpha=0.6)
                axes[2].text(k, axes[2].get_ylim()[1], PHASES[ph[k]], fontsize=6, va="top")
    axes[2].set_xlabel("frame")
    axes[0].set_title(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def _main(argv: list[str] | None) -> int:
    args = parse_args(argv)
    from evaluate import _load_policy, _model_path, env_kwargs_from_config

    policy, kwargs, cfg_env = None, {}, None
    if args.model is not None:
        model = _model_path(args.model)
        cfg_env, kwargs = env_kwargs_from_config(model)
        policy = _load_policy(model)
    env_id = args.env or cfg_env
    if env_id is None:
        raise UsageError("--env", "an env id (no model, or no config.json beside it)", None)
    check_env_id(env_id, "--env")
    out = Path(args.out)
    check_creatable_dir(out, "--out")
    if policy is None:
        kwargs = {k: v for k, v in kwargs.items() if k != "base"}
    result = trace_episode(env_id, policy, kwargs, args.protocol, args.seed)

    import csv
    import io

    from v2p_envs.io import write_text

    rows = result["rows"]
    phases = result["phases"]
    buf = io.StringIO()
    fields = [*rows[0].keys(), "phase"]
    writer = csv.DictWriter(buf, fieldnames=fields)
    writer.writeheader()
    for r in rows:
        ph = "" if phases is None else PHASES[phases[min(r["frame"], phases.size - 1)]]
        writer.writerow({**r, "phase": ph})
    write_text(out / "trace.csv", buf.getvalue())
    last = rows[-1]["frame"]
    where = "" if phases is None else f" ({PHASES[phases[min(last, phases.size - 1)]]})"
    who = "replay" if policy is None else str(args.model)
    verdict = ("success" if result["success"] else
               f"failed at frame {last}/{result['length'] - 1}{where}: "
               f"{', '.join(result['reasons']) or 'truncated'}")
    _plot(out / "trace.png", result, f"{env_id} {who}: {verdict}")
    print(f"{env_id} {who}: {verdict}")
    if phases is not None:
        spans = [(PHASES[p], int(np.flatnonzero(phases == p)[0])) for p in np.unique(phases)]
        print("reference phases start at: " + ", ".join(f"{n} {f}" for n, f in spans))
    print(f"wrote {out / 'trace.csv'} and {out / 'trace.png'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(_main, argv, "trace.py")


if __name__ == "__main__":
    sys.exit(main())
