"""``v2p refine geometric`` and ``v2p refine physical``: the refinement stages on task demos.

``v2p refine geometric --task T|all [-o DIR] [--from DIR] [--stages global,local|...|none]
[--png-dir DIR | --no-png]`` reads ``<from>/<task>/human_raw.npz`` (default: the shipped
``trajectories/``), writes ``<DIR>/<task>/human_refined.npz`` (default: the same trajectories
folder) and ``<DIR>/refine_report.{json,md}``. ``--stages none`` is the "w/o C1" ablation (the
output equals the input).

``v2p refine physical --task T|all --hand H|all [--variant gt] [--from DIR] [-o DIR]`` runs C2
(:mod:`v2p_envs.refine.physical`) on the robot references ``<from>/<task>/<hand>_<variant>.npz``
and writes ``<DIR>/<task>/<hand>_<variant>_c2.npz`` (``v2p build`` runs the whole chain).

Contract: names and ranges are checked at parse time, every input file before the first task is
refined; the outputs are regenerated in place. ``v2p refine --stage geometric|physical ...`` is
the old spelling and still works (:func:`normalise_argv`).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ._common import (
    UserError,
    add_command,
    existing_dir,
    expand,
    hand_arg,
    output_dir,
    print_table,
    task_arg,
    variant_arg,
)


def _source(args: argparse.Namespace) -> tuple[Path, Path]:
    from ..paths import data_dir

    source = args.source if args.source else data_dir("trajectories")
    return source, args.output if args.output else source


def _require(paths: Sequence[Path], what: str, hint: str) -> None:
    for path in paths:
        if not path.is_file():
            raise UserError(str(path), f"an existing {what}{hint}", "no such file")


def cmd_physical(args: argparse.Namespace) -> int:
    """C2 on robot references: ``<from>/<task>/<hand>_<variant>.npz`` -> ``..._c2.npz``."""
    from ..hands import HAND_NAMES
    from ..references import load_reference, reference_path
    from ..refine.physical import refine_physical
    from ..tasks import TASK_NAMES

    tasks, hands = expand(args.task, TASK_NAMES), expand(args.hand, HAND_NAMES)
    source, out = _source(args)
    for task in tasks:
        for hand in hands:
            _require([reference_path(task, hand, args.variant, source)],
                     f"{args.variant!r} reference",
                     f" (make it with `v2p build --task {task} --hand {hand} --variant "
                     f"{args.variant}`)")
    rows = []
    for task in tasks:
        for hand in hands:
            robot = load_reference(task, hand, args.variant, source)
            refined = refine_physical(robot, progress=True)
            path = refined.save(out / task / f"{hand}_{args.variant}_c2.npz")
            q = refined.quality["physical"]
            rows.append({"task": task, "hand": hand, "contact frames": q["contact_frames"],
                         "stable before": f"{q['stable_fraction_before']:.0%}",
                         "stable after": f"{q['stable_fraction_after']:.0%}",
                         "keyframes": q["keyframes"], "time s": f"{q['time_s']:.1f}",
                         "file": path.name})
    print_table(rows, f"Physical refinement (C2) -> {out}/")
    return 0


def cmd_geometric(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..refine.config import GeometricConfig
    from ..refine.report import check_targets
    from ..refine.run import RAW_NAME, refine_tasks
    from ..tasks import TASK_NAMES

    tasks = expand(args.task, TASK_NAMES)
    source, out = _source(args)
    _require([source / t / RAW_NAME for t in tasks], "raw human demo", "")
    config = GeometricConfig(stages=args.stages)
    png = None if args.no_png else args.png_dir

    def progress(items: Any) -> Any:
        return tqdm(items, desc="refining", unit="task")

    rows = refine_tasks(tasks, source, out, config, png, progress)
    table = []
    for r in rows:
        a, b = r["raw"], r["refined"]
        ok = check_targets(r)
        table.append({
            "task": r["task"], "frames": r["n_frames"], "F_c": r["contact_frames"],
            "max pen mm": f"{a['max_penetration_mm']:.1f} -> {b['max_penetration_mm']:.1f}",
            "tip dist mm": f"{a['contact_tip_distance_mean_mm']:.1f} -> "
                           f"{b['contact_tip_distance_mean_mm']:.1f}",
            "rel err mm": f"{a.get('hand_object_rel_err_mm', float('nan')):.1f} -> "
                          f"{b.get('hand_object_rel_err_mm', float('nan')):.1f}",
            "time s": f"{r['time_s']:.1f}",
            "targets": "ok" if all(ok.values()) else "miss " + ",".join(
                k.split("_")[0] for k, v in ok.items() if not v),
        })
    print_table(table, f"Geometric refinement -> {out}/ (report: {out}/refine_report.md)")
    return 0


def _stages(text: str) -> tuple[str, ...]:
    """``--stages``: a comma list of the C1 stages, or ``none``."""
    from ..refine.run import parse_stages

    try:
        return parse_stages(text)
    except ValueError:
        from ..refine.config import STAGES

        raise argparse.ArgumentTypeError(
            f"expected a comma list of {', '.join(STAGES)}, or 'none', got {text!r}") from None


def _common_args(p: argparse.ArgumentParser, source_help: str) -> None:
    p.add_argument("--task", action="append", required=True, type=task_arg(),
                   help="task name, repeatable, or 'all'")
    p.add_argument("-o", "--output", type=output_dir, default=None,
                   help="output folder (default: the trajectories folder read from)")
    p.add_argument("--from", dest="source", type=existing_dir, default=None, help=source_help)


def add_parser(sub: Any) -> None:
    """Register ``refine`` (with ``geometric`` and ``physical``) on the ``v2p`` subparsers."""
    refine = sub.add_parser("refine", help="refinement: geometric (C1) on human demos, "
                            "physical (C2) on robot references")
    stages = refine.add_subparsers(dest="stage", required=True, metavar="{geometric,physical}")

    p = add_command(stages, "geometric", cmd_geometric,
                    "C1 on <task>/human_raw.npz -> human_refined.npz and a report", "refine")
    _common_args(p, "folder with <task>/human_raw.npz (default: the shipped trajectories)")
    p.add_argument("--stages", type=_stages, default="global,local",
                   help="C1 stages: 'global,local' (default), 'global', 'local', or 'none' "
                   "(the w/o-C1 ablation)")
    p.add_argument("--png-dir", type=output_dir, default="out/refine",
                   help="folder for the before/after PNGs")
    p.add_argument("--no-png", action="store_true", help="skip the PNG overlays")

    p = add_command(stages, "physical", cmd_physical,
                    "C2 on <task>/<hand>_<variant>.npz -> <hand>_<variant>_c2.npz", "refine")
    _common_args(p, "folder with <task>/<hand>_<variant>.npz (default: the shipped "
                 "trajectories)")
    p.add_argument("--hand", action="append", required=True, type=hand_arg(),
                   help="robot hand, repeatable, or 'all'")
    p.add_argument("--variant", default="gt", type=variant_arg(),
                   help="the reference variant to refine (default gt)")


def normalise_argv(argv: list[str]) -> list[str]:
    """``refine --stage X ...`` / ``refine --stage=X ...`` -> ``refine X ...`` (old spelling)."""
    if not argv or argv[0] != "refine":
        return argv
    rest = list(argv[1:])
    for i, item in enumerate(rest):
        if item == "--stage" and i + 1 < len(rest):
            stage = rest[i + 1]
            del rest[i : i + 2]
            return ["refine", stage, *rest]
        if item.startswith("--stage="):
            del rest[i]
            return ["refine", item.split("=", 1)[1], *rest]
    return argv
