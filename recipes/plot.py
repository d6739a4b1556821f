#!/usr/bin/env python
"""Learning curves of one or several runs: success rate and episode return vs env steps, to PNG.

    python recipes/plot.py out/runs/orange -o orange.png
    python recipes/plot.py out/runs/gt out/runs/refined -o compare.png --label gt refined

Reads ``RUN_DIR/curve.csv`` (written by ``train.py``): the success rate and mean return of the last
100 finished training episodes after each PPO iteration, and (dotted, right axis) the termination
curriculum's threshold factor (episodes end sooner as it tightens to 1, which moves returns).
Training episodes start at random frames with domain randomisation (the success criterion is the
evaluation one). When the run has
``eval_curve.csv`` (train.py's periodic frame-0 evaluations: the paper's protocol), its success
rate is drawn as dots, its object position error E_T in a third panel and the share of the
reference its episode reached in a fourth (the signal while no evaluation succeeds yet).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cli_common import Parser, UsageError, check_creatable_dir  # noqa: E402
from cli_common import run as run_cli  # noqa: E402


def read_curve(run_dir: str | Path) -> dict[str, list[float]]:
    """Columns of ``run_dir/curve.csv`` as float lists (empty cells -> NaN)."""
    path = Path(run_dir) / "curve.csv"
    if not path.is_file():
        raise UsageError("run", "a train.py run folder holding curve.csv", str(run_dir),
                         "no curve.csv")
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise UsageError(str(path), "at least one row (one per PPO iteration)", 0, "no rows yet")
    try:
        return {key: [float(r[key]) if r[key] not in ("", None) else float("nan") for r in rows]
                for key in rows[0]}
    except (TypeError, ValueError) as exc:
        raise UsageError(str(path), "train.py's curve.csv (numbers)", str(path),
                         f"{exc.__class__.__name__}: {exc}") from None


def run_label(run_dir: str | Path) -> str:
    cfg = Path(run_dir) / "config.json"
    name = Path(run_dir).resolve().name
    if cfg.is_file():
        env_id = json.loads(cfg.read_text()).get("env_id", "")
        short = env_id.split("/")[-1]
        return f"{name} ({short})" if env_id and short != name else name
    return name


def read_eval_curve(run_dir: str | Path) -> dict[str, list[float]] | None:
    """Columns of ``run_dir/eval_curve.csv`` (train.py's frame-0 evaluations), or None."""
    path = Path(run_dir) / "eval_curve.csv"
    if not path.is_file():
        return None
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return None
    return {key: [float(r[key]) if r[key] not in ("", None) else float("nan") for r in rows]
            for key in rows[0]}


def plot_runs(run_dirs: list[str], output: str | Path, labels: list[str] | None = None,
              title: str | None = None) -> Path:
    """Training success rate (line; frame-0 evaluations as markers), training return (with the
    curriculum factor dotted) and, when there are frame-0 evaluations, their object error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if labels and len(labels) != len(run_dirs):
        raise UsageError("--label", f"{len(run_dirs)} labels (one per run)", len(labels))
    evals = [read_eval_curve(run) for run in run_dirs]
    n_panels = 4 if any(e is not None for e in evals) else 2
    fig, axes = plt.subplots(1, n_panels, figsize=(5.5 * n_panels, 4), constrained_layout=True)
    ax_sr, ax_ret = axes[0], axes[1]
    ax_cur = None
    for k, run in enumerate(run_dirs):
        curve = read_curve(run)
        label = labels[k] if labels else run_label(run)
        steps = curve["env_steps"]
        line, = ax_sr.plot(steps, [100 * v for v in curve["success_rate"]], label=label)
        color = line.get_color()
        ax_ret.plot(steps, curve["ep_return"], label=label, color=color)
        factor = curve.get("curriculum_factor")
        if factor and any(f == f for f in factor):  # not all NaN
            if ax_cur is None:
                ax_cur = ax_ret.twinx()
                ax_cur.set_ylabel("termination threshold factor (dotted)")
            ax_cur.plot(steps, factor, ls=":", lw=1, color=color)
        ev = evals[k]
        if ev is not None:
            ax_sr.plot(ev["env_steps"], [100 * v for v in ev["success_rate"]], "o", ms=4,
                       color=color, label=f"{label}: frame-0 eval")
            axes[2].plot(ev["env_steps"], [1000 * v for v in ev["e_t_m"]], "o-", ms=3,
                         color=color, label=label)
            reached = [100 * f / r for f, r in zip(ev["mean_frames"], ev["reference_frames"],
                                                   strict=True)]
            axes[3].plot(ev["env_steps"], reached, "o-", ms=3, color=color, label=label)
    ax_sr.set(xlabel="env steps", ylabel="success rate (%)",
              title="success: training (last 100 episodes), frame-0 eval (dots)")
    ax_ret.set(xlabel="env steps", ylabel="episode return, last 100 episodes",
               title="training episode return")
    if n_panels == 4:
        axes[2].set(xlabel="env steps", ylabel="E_T (mm)",
                    title="frame-0 eval: mean object position error")
        axes[3].set(xlabel="env steps", ylabel="frames run / reference frames (%)",
                    title="frame-0 eval: how far the episode gets", ylim=(-2, 102))
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    ax_sr.set_ylim(-2, 102)
    if title:
        fig.suptitle(title)
    from v2p_envs.io import atomic_path

    output = Path(output)
    with atomic_path(output) as tmp:
        fig.savefig(tmp, dpi=110, format=output.suffix.lstrip(".") or "png")
    plt.close(fig)
    return output


FORMATS = ("png", "pdf", "svg", "jpg", "jpeg")


def _main(argv: list[str] | None) -> int:
    p = Parser(prog="plot.py", description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="run folders of train.py")
    p.add_argument("-o", "--output", default="curve.png", help="PNG path")
    p.add_argument("--label", nargs="+", default=None, help="one legend label per run")
    p.add_argument("--title", default=None)
    args = p.parse_args(argv)
    for run_dir in args.runs:  # every check before the figure is drawn
        read_curve(run_dir)
    if args.label and len(args.label) != len(args.runs):
        raise UsageError("--label", f"{len(args.runs)} labels (one per run)", len(args.label))
    output = Path(args.output)
    if output.suffix.lstrip(".").lower() not in FORMATS:
        raise UsageError("--output", f"an image path ending in .{', .'.join(FORMATS)}",
                         args.output)
    check_creatable_dir(output.parent, "--output")
    out = plot_runs(args.runs, output, args.label, args.title)
    print(f"wrote {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_cli(_main, argv, "plot.py")


if __name__ == "__main__":
    sys.exit(main())
