#!/usr/bin/env python
"""The policy tables in the paper's layout, beside the paper's values, with pictures and analysis.

    python recipes/policy_report.py out/paper --to benchmarks/results

Reads the cell states of a ``tables.py`` output folder (``<cells>/cells/*/cell.json``) and writes
into ``--to``:

* ``policies.md``: the XHand ablation (Origin = ``raw``, w/o C1, w/o C2, V2P = ``full``) and the
  multi-embodiment table as in the paper, ours beside the paper's value and the difference,
  each cell's zero-residual replay in brackets; then the analysis the paper does not give:
  per cell where the failed episodes stopped (reference phase x failure reason, see
  :mod:`v2p_envs.envs.phases`), the frames reached, E_R / E_T; per hand one sentence built from
  those numbers;
* ``policies.csv`` / ``policies.json``: one row per cell (the same numbers);
* ``policies_heatmap.png`` (robust SR per task x hand, paper value under ours) and
  ``policies_ablation.png`` (grouped bars of the XHand ablation, paper values as ticks);
* ``policies_curves/<cell>_{curve,eval_curve}.csv``: the run folders' learning curves.

"Ours" is the robust protocol (successes of 100 seeded frame-0 episodes with a small object
perturbation), the closest to the paper's 100 episodes; a ✓ marks a nominal (deterministic
frame-0) success. Cells not trained yet are ``·``, cells that errored ``err``.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cli_common import Parser, UsageError, check_creatable_dir, run  # noqa: E402

TASKS = ("StackBlocks", "PourCup", "PlaceOrange", "PourMug", "UseBrush", "Hammer",
         "UseToothbrush", "HoldMicrophone")
PAPER_TASKS = ("StackBlocks", "PlaceOrange", "PourMug", "UseBrush", "HoldMicrophone")
TASK_NAMES = {"StackBlocks": "Stacking Blocks", "PourCup": "Pouring water (cup)",
              "PlaceOrange": "Placing orange", "PourMug": "Pouring water (mug)",
              "UseBrush": "Using brush", "Hammer": "Hammering",
              "UseToothbrush": "Using Toothbrush", "HoldMicrophone": "Holding Microphone"}
HANDS = ("XHand", "Allegro", "ArtiMano", "Inspire", "Shadow")
VARIANTS = ("raw", "no_c1", "no_c2", "full")
VARIANT_NAMES = {"raw": "Origin", "no_c1": "w/o C1", "no_c2": "w/o C2", "full": "V2P"}
# successes of 100 episodes in the paper: table "multi-task evaluation and ablation" (XHand) ...
PAPER_ABLATION = {"StackBlocks": (0, 0, 68, 99), "PourCup": (0, 0, 62, 92),
                  "PlaceOrange": (0, 0, 100, 100), "PourMug": (0, 0, 65, 85),
                  "UseBrush": (0, 0, 74, 94), "Hammer": (0, 0, 7, 51),
                  "UseToothbrush": (0, 0, 14, 33), "HoldMicrophone": (0, 0, 45, 80)}
# ... and table "multi-embodiment adaptation" (Allegro, Arti-MANO, Inspire, Shadow)
PAPER_HANDS = {"StackBlocks": (48, 62, 98, 74), "PlaceOrange": (66, 98, 88, 96),
               "PourMug": (70, 86, 66, 44), "UseBrush": (40, 96, 56, 18),
               "HoldMicrophone": (36, 70, 86, 76)}


def paper_sr(task: str, hand: str, variant: str) -> float | None:
    """The paper's success rate (0-1) of a cell, None where the paper has none."""
    if task not in TASKS or hand not in HANDS or variant not in VARIANTS:
        return None
    if hand == "XHand":
        return PAPER_ABLATION[task][VARIANTS.index(variant)] / 100
    if variant == "full" and task in PAPER_HANDS:
        return PAPER_HANDS[task][HANDS.index(hand) - 1] / 100
    return None


# --------------------------------------------------------------------------- rows
def load_cells(cells_dir: Path) -> list[dict[str, Any]]:
    """Every cell state under ``cells_dir/cells``, in the plan's order (tasks, then hands)."""
    folder = cells_dir / "cells"
    if not folder.is_dir():
        raise UsageError("cells", "a tables.py output folder (holding cells/)", str(cells_dir))
    from tables import _results

    states = []
    for path in sorted(folder.glob("*/cell.json")):
        evaluation = path.parent / "eval" / "eval.json"
        try:
            state = json.loads(path.read_text())
            # the evaluation itself holds every field (a cell written by an older tables.py
            # kept fewer of them)
            if state.get("status") == "done" and evaluation.is_file():
                state["results"] = _results(evaluation)
            state["train_time_s"] = _train_time(path.parent / "run" / "curve.csv")
        except (OSError, json.JSONDecodeError, KeyError) as exc:
            raise UsageError(str(path), "a cell state written by tables.py", "unreadable",
                             str(exc)) from None
        states.append(state)
    return states


def _train_time(curve: Path) -> float | None:
    """Training seconds over every session of a run (``curve.csv``'s cumulative ``time_s``)."""
    if not curve.is_file():
        return None
    with open(curve, newline="") as fh:
        rows = list(csv.DictReader(fh))
    try:
        return float(rows[-1]["time_s"]) if rows else None
    except (KeyError, ValueError):
        return None


def cell_row(state: dict[str, Any]) -> dict[str, Any]:
    """One flat row of a cell: its identity, both protocols for policy and replay, the paper's
    value and the failure analysis."""
    pair = state["env_id"].removeprefix("V2P/").removesuffix("-v0")
    task, hand = pair.rsplit("-", 1)
    res = state.get("results", {})

    def get(key: str, name: str) -> Any:
        return res.get(key, {}).get(name)

    frames = get("policy_robust", "episode_frames") or []
    paper = paper_sr(task, hand, state["reference"])
    robust = get("policy_robust", "success_rate")
    return {
        "cell": state["cell"], "task": task, "hand": hand, "reference": state["reference"],
        "recipe": state["recipe"], "steps": state["steps"], "status": state["status"],
        "policy_nominal_sr": get("policy_nominal", "success_rate"),
        "policy_nominal_frames": get("policy_nominal", "mean_frames"),
        "replay_nominal_sr": get("replay_nominal", "success_rate"),
        "replay_nominal_frames": get("replay_nominal", "mean_frames"),
        "policy_robust_sr": robust, "replay_robust_sr": get("replay_robust", "success_rate"),
        "paper_sr": paper,
        "diff_vs_paper": None if robust is None or paper is None else robust - paper,
        "reference_frames": get("policy_nominal", "reference_frames"),
        "policy_robust_median_frames": float(sorted(frames)[len(frames) // 2]) if frames
        else None,
        "policy_robust_e_r_rad": get("policy_robust", "e_r_rad"),
        "policy_robust_e_t_m": get("policy_robust", "e_t_m"),
        "policy_fail_phases": get("policy_robust", "fail_phases") or {},
        "replay_fail_phases": get("replay_robust", "fail_phases") or {},
        "train_s": state.get("train_time_s"),
        "steps_per_s": (state["steps"] / state["train_time_s"]) if state.get("train_time_s")
        else None,
        "error": state.get("error", ""),
    }


def _index(rows: list[dict[str, Any]]) -> dict[tuple[str, str, str], dict[str, Any]]:
    return {(r["task"], r["hand"], r["reference"]): r for r in rows}


# --------------------------------------------------------------------------- markdown
def _pct(x: float | None) -> str:
    return "·" if x is None else f"{100 * x:.0f}%"


def _ours(r: dict[str, Any] | None) -> str:
    if r is None or r["status"] not in ("done", "error"):
        return "·"
    if r["status"] == "error":
        return "err"
    tick = " ✓" if r["policy_nominal_sr"] == 1.0 else ""
    return f"{_pct(r['policy_robust_sr'])}{tick} [{_pct(r['replay_robust_sr'])}]"


def _mean(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return sum(vals) / len(vals) if vals else None


def _done(r: dict[str, Any] | None) -> bool:
    return r is not None and r["status"] == "done"


def _avg_cell(rows: list[dict[str, Any] | None], papers: list[float | None]) -> tuple[str, str]:
    """(ours, paper) averages over the done cells, with their count when not all are done."""
    done = [(r["policy_robust_sr"], p) for r, p in zip(rows, papers, strict=True) if _done(r)]
    if not done:
        return "·", _pct(_mean(papers))
    n = "" if len(done) == len(rows) else f" (n={len(done)})"
    paper = _mean([p for _, p in done])
    return f"{_pct(_mean([o for o, _ in done]))}{n}", _pct(paper)


def ablation_table(idx: dict) -> list[str]:
    head = "| task | " + " | ".join(f"{VARIANT_NAMES[v]} ours | paper" for v in VARIANTS)
    lines = [head + " | Δ V2P |", "|---" * (2 + 2 * len(VARIANTS)) + "|"]
    for task in TASKS:
        cells = []
        for v in VARIANTS:
            r = idx.get((task, "XHand", v))
            cells += [_ours(r), _pct(paper_sr(task, "XHand", v))]
        full = idx.get((task, "XHand", "full"))
        diff = f"{100 * full['diff_vs_paper']:+.0f}" if _done(full) else "·"
        lines.append(f"| {TASK_NAMES[task]} | " + " | ".join(cells) + f" | {diff} |")
    avg = []
    for v in VARIANTS:
        rows = [idx.get((t, "XHand", v)) for t in TASKS]
        avg += list(_avg_cell(rows, [paper_sr(t, "XHand", v) for t in TASKS]))
    lines.append("| **Average** | " + " | ".join(avg) + " | |")
    return lines


def hands_table(idx: dict) -> list[str]:
    lines = ["| task | " + " | ".join(f"{h} ours | paper" for h in HANDS) + " |",
             "|---" * (1 + 2 * len(HANDS)) + "|"]
    for task in TASKS:
        name = TASK_NAMES[task] + ("" if task in PAPER_TASKS else " (not in the paper's table)")
        cells = []
        for h in HANDS:
            cells += [_ours(idx.get((task, h, "full"))), _pct(paper_sr(task, h, "full"))]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    for label, tasks in (("paper's five tasks", PAPER_TASKS), ("all eight tasks", TASKS)):
        avg = []
        for h in HANDS:
            rows = [idx.get((t, h, "full")) for t in tasks]
            papers = [paper_sr(t, h, "full") for t in tasks]
            if tasks is TASKS and h != "XHand":
                papers = [None] * len(tasks)
            avg += list(_avg_cell(rows, papers))
        lines.append(f"| **Average, {label}** | " + " | ".join(avg) + " |")
    return lines


def _phases_text(fail: dict[str, dict[str, int]]) -> str:
    parts = []
    for phase, reasons in sorted(fail.items(), key=lambda kv: -sum(kv[1].values())):
        why = ", ".join(f"{k} {n}" for k, n in sorted(reasons.items(), key=lambda kv: -kv[1]))
        parts.append(f"{phase}: {why}")
    return "; ".join(parts) or "-"


def analysis_table(rows: list[dict[str, Any]]) -> list[str]:
    lines = ["| cell | robust SR | nominal frames | median frames (robust) | E_R (rad) | E_T (mm) "
             "| policy failures (phase: reason episodes) | replay failures |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if not _done(r):
            continue
        of = r["reference_frames"]
        e_r = "-" if r["policy_robust_e_r_rad"] is None else f"{r['policy_robust_e_r_rad']:.3f}"
        e_t = "-" if r["policy_robust_e_t_m"] is None else f"{1e3 * r['policy_robust_e_t_m']:.1f}"
        med = "-" if r["policy_robust_median_frames"] is None else \
            f"{r['policy_robust_median_frames']:.0f}/{of:.0f}"
        lines.append(f"| {r['task']}-{r['hand']} {r['reference']} | "
                     f"{_pct(r['policy_robust_sr'])} | {r['policy_nominal_frames']:.0f}/{of:.0f} "
                     f"| {med} | {e_r} | {e_t} | {_phases_text(r['policy_fail_phases'])} | "
                     f"{_phases_text(r['replay_fail_phases'])} |")
    return lines


def hand_sentences(rows: list[dict[str, Any]]) -> list[str]:
    """Per hand, from its done ``full`` cells: SR, where its failed episodes stopped, the frames
    they reached."""
    out = []
    for hand in HANDS:
        done = [r for r in rows if r["hand"] == hand and r["reference"] == "full" and _done(r)]
        if not done:
            continue
        tally: dict[tuple[str, str], int] = {}
        for r in done:
            for phase, reasons in r["policy_fail_phases"].items():
                for why, n in reasons.items():
                    tally[(phase, why)] = tally.get((phase, why), 0) + n
        sr = _mean([r["policy_robust_sr"] for r in done])
        reach = _mean([r["policy_robust_median_frames"] / r["reference_frames"] for r in done
                       if r["policy_robust_median_frames"] is not None])
        text = f"- **{hand}** ({len(done)} tasks): robust SR {_pct(sr)}"
        if tally:
            total = sum(tally.values())
            top = sorted(tally.items(), key=lambda kv: -kv[1])[:2]
            text += ("; its failures are mostly "
                     + " and ".join(f"`{why}` in {phase} ({n} of {total})"
                                    for (phase, why), n in top))
        if reach is not None:
            text += f"; the median episode reaches {100 * reach:.0f}% of the reference"
        out.append(text + ".")
    return out


def ordering_line(idx: dict) -> str:
    avgs = []
    for v in VARIANTS:
        vals = [idx[(t, "XHand", v)]["policy_robust_sr"] for t in TASKS
                if _done(idx.get((t, "XHand", v)))]
        avgs.append(_mean(vals) if len(vals) == len(TASKS) else None)
    if None in avgs:
        return "Ablation ordering (raw <= no_c1 <= no_c2 <= full on average): not all cells done."
    ok = all(a <= b for a, b in zip(avgs, avgs[1:], strict=False))
    return ("Ablation ordering raw <= no_c1 <= no_c2 <= full on average: "
            f"{'holds' if ok else 'does not hold'} ("
            + " / ".join(f"{VARIANT_NAMES[v]} {_pct(a)}" for v, a in zip(VARIANTS, avgs,
                                                                          strict=True)) + ").")


def cost_lines(rows: list[dict[str, Any]], meta: dict[str, Any]) -> list[str]:
    """What is left of the plan and what it costs at the measured training speed."""
    done = [r for r in rows if _done(r) and r["train_s"]]
    left = meta["n_cells"] - sum(_done(r) for r in rows)
    if left <= 0:
        return ["## Cost", "", "Every cell of the plan is done."]
    if not done:
        return ["## Cost", "", f"{left} cells left; no cell trained yet to measure the cost."]
    per_cell = sum(r["train_s"] for r in done) / len(done)
    rate = _mean([r["steps_per_s"] for r in done])
    started = [r["cell"] for r in rows if r["status"] in ("training", "interrupted")]
    text = (f"{left} cells left of {meta['n_cells']}. Measured on the cells done so far: "
            f"{per_cell / 60:.0f} min of training per cell (mean {rate:.0f} env steps/s; 2 CPU "
            f"cores shared with other work), so about "
            f"{left * per_cell / 3600:.0f} h more of training, plus about 2-4 min of "
            "evaluation per cell.")
    if started:
        text += f" In progress (resumes where it stopped): {', '.join(started)}."
    return ["## Cost", "", text]


def markdown(rows: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    idx = _index(rows)
    n_done = sum(_done(r) for r in rows)
    lines = [
        "# Policy tables", "",
        f"Recipe `{meta['recipe']}`, {meta['steps']} env steps per cell, seed {meta['seed']}; "
        f"{n_done} cells done of {meta['n_cells']} in the plan. Built by "
        "`recipes/tables.py --plan paper` (see its docstring and `recipes/policy_report.py`).",
        "",
        "Ours: successes of 100 robust-protocol episodes (frame 0, object a few mm off and "
        "turned a few degrees, friction and mass drawn per episode); ✓: the deterministic "
        "frame-0 episode (the paper's protocol taken literally) succeeds; [brackets]: the "
        "zero-residual replay of the same reference under the same protocol; ·: not trained yet.",
        "", "## XHand: multi-task evaluation and ablation", "", *ablation_table(idx), "",
        ordering_line(idx), "", "## Multi-embodiment adaptation (reference `full`)", "",
        *hands_table(idx), "", "## Where the policies fail", "",
        "Phases of the reference (`v2p_envs/envs/phases.py`): approach, grasp, lift, "
        "transport, release; reasons are the evaluation thresholds that ended the episode "
        "(an episode can hit several).", "", *analysis_table(rows), "", *hand_sentences(rows),
    ]
    lines += ["", *cost_lines(rows, meta)]
    errors = [r for r in rows if r["status"] == "error"]
    if errors:
        lines += ["", "## Cells that errored", ""]
        lines += [f"- {r['cell']}: {r['error'][:200]}" for r in errors]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- pictures
def heatmap(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from v2p_envs.io import atomic_path

    idx = _index(rows)
    sr = np.full((len(TASKS), len(HANDS)), np.nan)
    for i, t in enumerate(TASKS):
        for j, h in enumerate(HANDS):
            r = idx.get((t, h, "full"))
            if _done(r):
                sr[i, j] = 100 * r["policy_robust_sr"]
    fig, ax = plt.subplots(figsize=(7.5, 6))
    cmap = plt.get_cmap("viridis").with_extremes(bad="#dddddd")
    im = ax.imshow(np.ma.masked_invalid(sr), cmap=cmap, vmin=0, vmax=100)
    for i, t in enumerate(TASKS):
        for j, h in enumerate(HANDS):
            paper = paper_sr(t, h, "full")
            ours = "·" if np.isnan(sr[i, j]) else f"{sr[i, j]:.0f}"
            sub = "" if paper is None else f"\n({100 * paper:.0f})"
            ax.text(j, i, ours + sub, ha="center", va="center", fontsize=8,
                    color="white" if not np.isnan(sr[i, j]) and sr[i, j] < 60 else "black")
    ax.set_xticks(range(len(HANDS)), HANDS)
    ax.set_yticks(range(len(TASKS)), [TASK_NAMES[t] for t in TASKS])
    ax.set_title("Robust SR (%) of the trained policy, reference full; (paper)", fontsize=10)
    fig.colorbar(im, ax=ax, label="success rate (%)", shrink=0.8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def ablation_bars(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from v2p_envs.io import atomic_path

    idx = _index(rows)
    x = np.arange(len(TASKS))
    width = 0.2
    fig, ax = plt.subplots(figsize=(11, 4.5))
    for k, v in enumerate(VARIANTS):
        ours = [100 * idx[(t, "XHand", v)]["policy_robust_sr"]
                if _done(idx.get((t, "XHand", v))) else np.nan for t in TASKS]
        paper = [100 * paper_sr(t, "XHand", v) for t in TASKS]
        pos = x + (k - 1.5) * width
        ax.bar(pos, ours, width, label=f"{VARIANT_NAMES[v]} ({v})")
        ax.scatter(pos, paper, marker="_", s=120, color="k", zorder=3,
                   label="paper" if k == 0 else None)
    ax.set_xticks(x, [TASK_NAMES[t] for t in TASKS], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("robust SR (%)")
    ax.set_ylim(0, 105)
    ax.set_title("XHand ablation: trained policy per reference variant (bars), paper (ticks)",
                 fontsize=10)
    ax.legend(fontsize=7, ncol=5)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


# --------------------------------------------------------------------------- publish
COLUMNS = ("cell", "task", "hand", "reference", "recipe", "steps", "status",
           "policy_nominal_sr", "policy_nominal_frames", "replay_nominal_sr",
           "replay_nominal_frames", "policy_robust_sr", "replay_robust_sr", "paper_sr",
           "diff_vs_paper", "reference_frames", "policy_robust_median_frames",
           "policy_robust_e_r_rad", "policy_robust_e_t_m", "policy_fail_phases",
           "replay_fail_phases", "train_s", "steps_per_s", "error")


def publish(cells_dir: Path, to: Path, n_cells: int | None = None) -> list[dict[str, Any]]:
    """Write every output of the module docstring from the cells under ``cells_dir``."""
    from v2p_envs.io import write_json, write_text

    states = load_cells(cells_dir)
    order = {(t, h, v): k for k, (t, h, v) in enumerate(
        [(t, "XHand", v) for v in ("full", "raw", "no_c1", "no_c2") for t in TASKS]
        + [(t, h, "full") for h in HANDS[1:] for t in TASKS])}
    rows = sorted((cell_row(s) for s in states),
                  key=lambda r: (order.get((r["task"], r["hand"], r["reference"]), 1_000),
                                 r["cell"]))
    first = states[0] if states else {"recipe": "-", "steps": 0, "seed": 0}
    meta = {"recipe": first["recipe"], "steps": first["steps"], "seed": first.get("seed", 0),
            "n_cells": n_cells or len(order)}
    to.mkdir(parents=True, exist_ok=True)
    write_json(to / "policies.json", {**meta, "rows": rows, "paper": {
        "ablation_xhand": PAPER_ABLATION, "hands": {"columns": list(HANDS[1:]),
                                                    **PAPER_HANDS}}})
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(COLUMNS))
    writer.writeheader()
    for r in rows:
        writer.writerow({**r, "policy_fail_phases": json.dumps(r["policy_fail_phases"]),
                         "replay_fail_phases": json.dumps(r["replay_fail_phases"])})
    write_text(to / "policies.csv", buf.getvalue())
    write_text(to / "policies.md", markdown(rows, meta))
    heatmap(rows, to / "policies_heatmap.png")
    ablation_bars(rows, to / "policies_ablation.png")
    curves = to / "policies_curves"
    for r in rows:
        run_dir = cells_dir / "cells" / r["cell"] / "run"
        if not _done(r):
            continue
        curves.mkdir(exist_ok=True)
        for name in ("curve", "eval_curve"):
            src = run_dir / f"{name}.csv"
            if src.is_file():
                shutil.copyfile(src, curves / f"{r['cell']}_{name}.csv")
    return rows


def parse_args(argv: list[str] | None = None):
    p = Parser(prog="policy_report.py", description=__doc__.splitlines()[0])
    p.add_argument("cells", type=Path, help="a tables.py --out folder")
    p.add_argument("--to", type=Path, default=Path("benchmarks/results"))
    return p.parse_args(argv)


def _main(argv: list[str] | None) -> int:
    args = parse_args(argv)
    check_creatable_dir(args.to, "--to")
    rows = publish(args.cells, args.to)
    print(f"{sum(_done(r) for r in rows)} cells done of {len(rows)} started; wrote "
          f"{args.to / 'policies.md'} and the PNGs")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(_main, argv, "policy_report.py")


if __name__ == "__main__":
    sys.exit(main())
