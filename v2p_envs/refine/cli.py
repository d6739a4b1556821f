"""``v2p refine``: the refinement stages on the shipped (or given) task demos.

``v2p refine --stage geometric --task T|all [-o DIR] [--from DIR] [--stages global,local|...|none]
[--png-dir DIR | --no-png]`` reads ``<from>/<task>/human_raw.npz`` (default: the shipped
``trajectories/``), writes ``<DIR>/<task>/human_refined.npz`` (default: the same trajectories
folder) and ``<DIR>/refine_report.{json,md}``. ``--stages none`` is the "w/o C1" ablation (the
output equals the input). ``v2p refine --stage physical --task T --hand H [--variant gt]`` runs C2
(:mod:`v2p_envs.refine.physical`) on the robot reference ``<task>/<hand>_<variant>.npz`` and
writes ``<hand>_<variant>_c2.npz`` (``v2p build`` runs the whole chain).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def cmd_physical(args: argparse.Namespace) -> int:
    """C2 on robot references: ``<from>/<task>/<hand>_<variant>.npz`` -> ``<hand>_c2.npz``."""
    from v2p_envs.cli import _print_table
    from v2p_envs.hands import HAND_NAMES
    from v2p_envs.paths import data_dir
    from v2p_envs.references import hand_key, load_reference
    from v2p_envs.refine.physical import refine_physical
    from v2p_envs.tasks import TASK_NAMES, get_task

    if not args.hand:
        raise ValueError("--stage physical needs --hand (a hand name or 'all')")
    tasks = list(TASK_NAMES) if "all" in args.task else [get_task(t).name for t in args.task]
    hands = list(HAND_NAMES) if "all" in args.hand else [hand_key(h) for h in args.hand]
    source = Path(args.source) if args.source else data_dir("trajectories")
    out = Path(args.output) if args.output else source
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
    _print_table(rows, f"Physical refinement (C2) -> {out}/")
    return 0


def cmd_refine(args: argparse.Namespace) -> int:
    if args.stage == "physical":
        return cmd_physical(args)
    from tqdm import tqdm

    from v2p_envs.cli import _print_table
    from v2p_envs.paths import data_dir
    from v2p_envs.refine.config import GeometricConfig
    from v2p_envs.refine.report import check_targets
    from v2p_envs.refine.run import parse_stages, refine_tasks
    from v2p_envs.tasks import TASK_NAMES, get_task

    tasks = list(TASK_NAMES) if "all" in args.task else [get_task(t).name for t in args.task]
    source = Path(args.source) if args.source else data_dir("trajectories")
    out = Path(args.output) if args.output else source
    config = GeometricConfig(stages=parse_stages(args.stages))
    png = None if args.no_png else Path(args.png_dir)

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
    _print_table(table, f"Geometric refinement -> {out}/ (report: {out}/refine_report.md)")
    return 0


def add_parser(sub: Any) -> None:
    """Register ``refine`` on the ``v2p`` subparsers."""
    p = sub.add_parser("refine", help="refinement: geometric (C1) on human demos, physical (C2) "
                       "on robot references")
    p.add_argument("--stage", required=True, choices=["geometric", "physical"])
    p.add_argument("--task", action="append", required=True, help="task name, repeatable, or 'all'")
    p.add_argument("-o", "--output", default=None,
                   help="output folder (default: the trajectories folder read from)")
    p.add_argument("--from", dest="source", default=None,
                   help="folder with <task>/human_raw.npz (default: the shipped trajectories)")
    p.add_argument("--stages", default="global,local",
                   help="C1 stages: 'global,local' (default), 'global', 'local', or 'none' "
                   "(the w/o-C1 ablation)")
    p.add_argument("--png-dir", default="out/refine", help="folder for the before/after PNGs")
    p.add_argument("--no-png", action="store_true", help="skip the PNG overlays")
    p.add_argument("--hand", action="append", default=None,
                   help="physical stage: robot hand, repeatable, or 'all'")
    p.add_argument("--variant", default="gt",
                   help="physical stage: the reference variant to refine (default gt)")
    p.set_defaults(func=cmd_refine)
