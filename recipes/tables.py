#!/usr/bin/env python
"""Policy tables: train every cell of a plan with one recipe and budget, evaluate, tabulate.

    python recipes/tables.py --plan dev --recipe grouped --steps 1000000 --out out/tables/dev
    python recipes/tables.py --plan paper --steps 1000000 --out benchmarks/results/policies

A cell is (env id, reference variant, recipe variant of ``recipes/variants.yml``); plans:
``dev`` (six pairs whose replay fails at different phases, reference ``full``) and ``paper``
(XHand x 8 tasks x {raw, no_c1, no_c2, full}, then the other hands x 8 tasks x full, in that
order). Each cell trains with ``train.py`` in ``<out>/cells/<cell>/run`` (seed ``--seed``),
then ``evaluate.py`` scores its ``best/`` policy and the zero-residual replay with both
protocols (nominal frame 0; robust: ``--episodes`` seeded perturbed episodes). The cell's
state is ``<out>/cells/<cell>/cell.json`` (written atomically): a finished cell is skipped, a
started one resumes (``train.py --resume``; a run survives SIGKILL), a failing one records its
error and the next cell goes on. SIGINT / SIGTERM stop the running cell (it saves a
checkpoint) and exit after writing the tables. After every cell ``<out>/policies.{json,md,csv}``
are rewritten from all cells, and with ``--publish DIR`` the paper-layout report of
``policy_report.py`` in ``DIR``. The progress bar's ETA comes from the measured env steps/s of
the cells trained so far.
"""

from __future__ import annotations

import csv
import io
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cli_common import Parser, UsageError, check_creatable_dir, int_at_least, run  # noqa: E402

RECIPES = Path(__file__).resolve().parent
TASKS = ("StackBlocks", "PourCup", "PlaceOrange", "PourMug", "UseBrush", "Hammer",
         "UseToothbrush", "HoldMicrophone")
PAPER_TASKS = ("StackBlocks", "PlaceOrange", "PourMug", "UseBrush", "HoldMicrophone")
DEV = ("StackBlocks-XHand", "PourCup-XHand", "UseBrush-XHand", "HoldMicrophone-Shadow",
       "PourMug-Inspire", "Hammer-ArtiMano")


def plan_cells(plan: str, recipe: str) -> list[dict[str, str]]:
    """The cells of ``plan`` (``dev``, ``paper`` or a YAML file listing ``{env_id, reference}``
    items) in training order."""
    if plan.endswith((".yml", ".yaml")):
        import yaml

        try:
            items = yaml.safe_load(Path(plan).read_text())
            pairs = [(item["env_id"].removeprefix("V2P/").removesuffix("-v0"),
                      item.get("reference", "full")) for item in items]
        except (OSError, yaml.YAMLError, TypeError, KeyError, AttributeError) as exc:
            raise UsageError("--plan", "dev, paper or a YAML list of {env_id, reference}",
                             plan, str(exc)) from None
    elif plan == "dev":
        pairs = [(p, "full") for p in DEV]
    elif plan == "paper":
        pairs = [(f"{t}-XHand", "full") for t in TASKS]
        pairs += [(f"{t}-XHand", v) for v in ("raw", "no_c1", "no_c2") for t in TASKS]
        others = ("Allegro", "ArtiMano", "Inspire", "Shadow")
        pairs += [(f"{t}-{h}", "full") for h in others for t in PAPER_TASKS]
        pairs += [(f"{t}-{h}", "full") for h in others for t in TASKS if t not in PAPER_TASKS]
    else:
        raise UsageError("--plan", "dev, paper or a YAML list of {env_id, reference}", plan)
    # a reference given as a file is named by its stem: the cell name is a folder name
    return [{"env_id": f"V2P/{pair}-v0", "reference": ref, "recipe": recipe,
             "cell": f"{pair}__{Path(ref).stem if ref.endswith('.npz') else ref}__{recipe}"}
            for pair, ref in pairs]


def load_variants(path: Path) -> dict[str, list[str]]:
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise UsageError("--variants", "a readable YAML file of recipe variants", str(path),
                         str(exc)) from None
    if not isinstance(data, dict) or not all(isinstance(v, list) for v in data.values()):
        raise UsageError("--variants", "a mapping name -> list of train.py flags", str(path))
    return {k: [str(x) for x in v] for k, v in data.items()}


def parse_args(argv: list[str] | None = None):
    p = Parser(prog="tables.py", description=__doc__.splitlines()[0])
    p.add_argument("--plan", default="dev",
                   help="dev, paper, or a YAML file listing {env_id, reference} cells")
    p.add_argument("--recipe", default="grouped", help="a name in --variants")
    p.add_argument("--variants", type=Path, default=RECIPES / "variants.yml")
    p.add_argument("--steps", type=int_at_least(1), default=1_000_000,
                   help="env steps per cell (default 1M)")
    p.add_argument("--seed", type=int_at_least(0), default=0)
    p.add_argument("--episodes", type=int_at_least(1), default=100,
                   help="robust-protocol episodes per evaluation")
    p.add_argument("--n-envs", type=int_at_least(1), default=None)
    p.add_argument("--only", nargs="+", default=None, help="cell names or env names to run")
    p.add_argument("--out", type=Path, default=Path("out/tables"))
    p.add_argument("--publish", type=Path, default=None,
                   help="also write the paper-layout report (recipes/policy_report.py: "
                   "policies.{md,csv,json}, heatmap and ablation PNGs, curves) here after "
                   "every cell, e.g. benchmarks/results")
    return p.parse_args(argv)


# --------------------------------------------------------------------------- one cell
class Stop(Exception):
    """SIGINT / SIGTERM while a cell ran: the tables are written, then the exit code."""

    def __init__(self, code: int) -> None:
        self.code = code


def _child(cmd: list[str], log: Path) -> int:
    """Run ``cmd`` with its output appended to ``log``; a SIGTERM to us is passed on (SIGINT
    reaches the child from the terminal, or is passed on the same way)."""
    with open(log, "a") as fh:
        fh.write(f"\n$ {' '.join(cmd)}\n")
        fh.flush()
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT)
        previous = {}

        def forward(signum, _frame):
            proc.send_signal(signum)

        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, forward)
        try:
            return proc.wait()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)


def run_cell(cell: dict[str, str], args, flags: list[str]) -> dict[str, Any]:
    """Train (or resume) and evaluate one cell; returns its state (also written)."""
    from v2p_envs.io import write_json

    folder = args.out / "cells" / cell["cell"]
    state_path, run_dir, log = folder / "cell.json", folder / "run", folder / "log.txt"
    folder.mkdir(parents=True, exist_ok=True)
    state = {**cell, "steps": args.steps, "seed": args.seed, "flags": flags,
             "status": "training", "started": time.strftime("%Y-%m-%d %H:%M:%S")}
    write_json(state_path, state)
    train = [sys.executable, str(RECIPES / "train.py"), "--out", str(run_dir), "--no-progress",
             "--timesteps", str(args.steps), "--print-every", "0"]
    if (run_dir / "config.json").is_file():
        train += ["--resume"]
    else:
        train += ["--env", cell["env_id"], "--reference", cell["reference"], "--seed",
                  str(args.seed), *flags]
        if args.n_envs:
            train += ["--n-envs", str(args.n_envs)]
    t0 = time.time()
    if not _step_ok(_child(train, log), state, state_path, log):
        return state
    state["train_s"] = round(time.time() - t0, 1)
    evaluation = folder / "eval"
    evaluate = [sys.executable, str(RECIPES / "evaluate.py"), str(run_dir / "best"),
                "--episodes", str(args.episodes), "--seed", str(args.seed),
                "--out", str(evaluation)]
    if not _step_ok(_child(evaluate, log), state, state_path, log):
        return state
    state.update(status="done", results=_results(evaluation / "eval.json"),
                 training=_training(run_dir / "config.json"))
    write_json(state_path, state)
    return state


def _step_ok(code: int, state: dict[str, Any], state_path: Path, log: Path) -> bool:
    """A child's exit code: 0 -> True; a signal -> the cell is interrupted and :class:`Stop`
    is raised; anything else -> the cell records its error (False)."""
    from v2p_envs.io import write_json

    if code in (130, 143, -signal.SIGINT, -signal.SIGTERM):
        write_json(state_path, {**state, "status": "interrupted"})
        raise Stop(130 if code in (130, -signal.SIGINT) else 143)
    if code != 0:
        state.update(status="error", error=_tail(log), returncode=code)
        write_json(state_path, state)
        return False
    return True


def _tail(log: Path, lines: int = 3) -> str:
    text = log.read_text().strip().splitlines() if log.is_file() else []
    return " | ".join(text[-lines:])


def _results(path: Path) -> dict[str, Any]:
    """{policy/replay}_{nominal/robust}: success rate, frames, E_R, E_T, fail reasons."""
    out: dict[str, Any] = {}
    for row in json.loads(path.read_text())["rows"]:
        who = "policy" if row["policy"] == "trained" else "replay"
        out[f"{who}_{row['protocol']}"] = {
            k: row[k] for k in ("success_rate", "successes", "episodes", "mean_frames",
                                "reference_frames", "e_r_rad", "e_t_m", "fail_reasons",
                                "seeds", "fail_phases", "episode_frames") if k in row}
    return out


def _training(path: Path) -> dict[str, Any]:
    cfg = json.loads(path.read_text())
    sessions = cfg.get("sessions", [])
    return {"num_timesteps": cfg.get("num_timesteps"),
            "steps_per_s": sessions[-1].get("steps_per_s") if sessions else None,
            "best": cfg.get("best")}


# --------------------------------------------------------------------------- tables
COLUMNS = ("cell", "env_id", "reference", "recipe", "status", "steps",
           "policy_nominal_sr", "policy_nominal_frames", "replay_nominal_sr",
           "replay_nominal_frames", "policy_robust_sr", "replay_robust_sr", "reference_frames",
           "policy_robust_e_t_m", "policy_robust_e_r_rad", "policy_fail_reasons", "error")


def flat_row(state: dict[str, Any]) -> dict[str, Any]:
    res = state.get("results", {})

    def get(key: str, field: str) -> Any:
        return res.get(key, {}).get(field)

    return {"cell": state["cell"], "env_id": state["env_id"], "reference": state["reference"],
            "recipe": state["recipe"], "status": state["status"], "steps": state["steps"],
            "policy_nominal_sr": get("policy_nominal", "success_rate"),
            "policy_nominal_frames": get("policy_nominal", "mean_frames"),
            "replay_nominal_sr": get("replay_nominal", "success_rate"),
            "replay_nominal_frames": get("replay_nominal", "mean_frames"),
            "policy_robust_sr": get("policy_robust", "success_rate"),
            "replay_robust_sr": get("replay_robust", "success_rate"),
            "reference_frames": get("policy_nominal", "reference_frames"),
            "policy_robust_e_t_m": get("policy_robust", "e_t_m"),
            "policy_robust_e_r_rad": get("policy_robust", "e_r_rad"),
            "policy_fail_reasons": json.dumps(get("policy_robust", "fail_reasons") or {}),
            "error": state.get("error", "")}


def write_tables(out: Path, cells: list[dict[str, str]]) -> list[dict[str, Any]]:
    """``policies.{json,md,csv}`` from the cells' states (cells not started are left out)."""
    from v2p_envs.io import write_json, write_text

    rows = []
    for cell in cells:
        path = out / "cells" / cell["cell"] / "cell.json"
        if path.is_file():
            rows.append(flat_row(json.loads(path.read_text())))
    write_json(out / "policies.json", {"rows": rows})
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(COLUMNS))
    writer.writeheader()
    writer.writerows(rows)
    write_text(out / "policies.csv", buf.getvalue())
    write_text(out / "policies.md", markdown(rows))
    return rows


def _pct(x: Any) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def _frames(x: Any, of: Any) -> str:
    return "-" if x is None else f"{x:.0f}/{of:.0f}"


def markdown(rows: list[dict[str, Any]]) -> str:
    lines = ["Nominal: the paper's frame-0 episode (deterministic); robust: seeded frame-0 "
             "episodes with a small object offset/yaw, friction and mass each. Policy: the "
             "run's best/ (chosen during training on the nominal frame-0 episode, then among "
             "its successes on 5 robust episodes with seeds 10000.., disjoint from these).", "",
             "| env id | reference | recipe | steps | policy nominal (frames) | replay nominal "
             "(frames) | policy robust SR | replay robust SR | policy E_T (m) | status |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        nominal = (f"{_pct(r['policy_nominal_sr'])} "
                   f"({_frames(r['policy_nominal_frames'], r['reference_frames'])})")
        replay = (f"{_pct(r['replay_nominal_sr'])} "
                  f"({_frames(r['replay_nominal_frames'], r['reference_frames'])})")
        e_t = "-" if r["policy_robust_e_t_m"] is None else f"{r['policy_robust_e_t_m']:.4f}"
        status = r["status"] if not r["error"] else f"error: {r['error'][:80]}"
        lines.append(f"| {r['env_id']} | {r['reference']} | {r['recipe']} | {r['steps']} | "
                     f"{nominal} | {replay} | {_pct(r['policy_robust_sr'])} | "
                     f"{_pct(r['replay_robust_sr'])} | {e_t} | {status} |")
    done = [r for r in rows if r["status"] == "done"]
    if done:
        n_ok = sum(r["policy_nominal_sr"] == 1.0 for r in done)
        robust = sum(r["policy_robust_sr"] for r in done) / len(done)
        lines += ["", f"{len(done)} cells done: nominal success on {n_ok}; mean robust SR "
                  f"{100 * robust:.1f}%."]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- main
def _main(argv: list[str] | None) -> int:
    args = parse_args(argv)
    variants = load_variants(args.variants)
    if args.recipe not in variants:
        raise UsageError("--recipe", f"one of {', '.join(variants)}", args.recipe)
    cells = plan_cells(args.plan, args.recipe)
    if args.only:
        cells = [c for c in cells if c["cell"] in args.only
                 or c["env_id"].split("/")[1][:-3] in args.only]
        if not cells:
            raise UsageError("--only", "cell names or env names of the plan", args.only)
    from tqdm.auto import tqdm

    if args.publish is not None:
        check_creatable_dir(args.publish, "--publish")
    args.out.mkdir(parents=True, exist_ok=True)
    code = 0
    todo = [c for c in cells if not _finished(args.out, c, args.steps)]
    rates: list[float] = []
    bar = tqdm(todo, desc="cells", unit="cell", initial=len(cells) - len(todo), total=len(cells))
    try:
        for k, cell in enumerate(todo):
            eta = _eta(rates, (len(todo) - k) * args.steps)
            bar.set_postfix_str(f"{cell['cell']}{eta}")
            state = run_cell(cell, args, variants[args.recipe])
            rate = (state.get("training") or {}).get("steps_per_s")
            if rate:
                rates.append(float(rate))
            write_tables(args.out, cells)
            _publish(args)
            bar.update(1)
            if state["status"] == "error":
                print(f"cell {cell['cell']}: error: {state['error']}", file=sys.stderr)
    except Stop as stop:
        code = stop.code
        print("stopped (signal): finished cells are kept; resume with the same command",
              file=sys.stderr)
    bar.close()
    rows = write_tables(args.out, cells)
    _publish(args)
    print(markdown(rows))
    return code


def _finished(out: Path, cell: dict[str, str], steps: int) -> bool:
    path = out / "cells" / cell["cell"] / "cell.json"
    if not path.is_file():
        return False
    old = json.loads(path.read_text())
    return old.get("status") == "done" and old.get("steps", 0) >= steps


def _eta(rates: list[float], steps_left: int) -> str:
    """`` eta ~3.2 h`` from the mean measured env steps/s of the cells trained so far."""
    if not rates:
        return ""
    return f" eta ~{steps_left / (sum(rates) / len(rates)) / 3600:.1f} h"


def _publish(args) -> None:
    if args.publish is not None:
        import policy_report

        policy_report.publish(args.out, args.publish, len(plan_cells(args.plan, args.recipe)))


def main(argv: list[str] | None = None) -> int:
    return run(_main, argv, "tables.py")


if __name__ == "__main__":
    sys.exit(main())
