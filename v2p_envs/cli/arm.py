"""``v2p arm``: carry a hand reference with a robot arm (IK, feasibility report, export).

``v2p arm REFERENCE... --arm ur5e -o OUT`` converts the named RobotDemo files;
``v2p arm --all --arm ur5e -o OUT`` every shipped reference (``--variant``, default the
environments' ``full``) of every hand the arm has an adapter for. Each reference gets its
arm-hand npz, feasibility JSON + markdown and the controller-rate trajectory CSV + JSON
(:mod:`v2p_envs.arm_pipeline`); ``OUT/feasibility.md`` / ``.json`` tabulate them. ``--replay``
adds the floating-wrist vs arm zero-residual replay to the table. Existing result files are
refused unless ``--force``; ``--strict-limits`` makes an export beyond the joint limits an error,
``--time-scale auto`` slows each export down just enough to keep within them.

(``v2p build`` stays the reference chain: the arm step runs on finished references, so it is
its own command rather than a ``build`` flag.)
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ._common import (
    UserError,
    add_command,
    output_dir,
    positive_float,
    refuse_existing,
    variant_arg,
)


def _arm_name(text: str) -> str:
    from ..arms import ARM_NAMES

    if text in ARM_NAMES or Path(text).expanduser().exists():
        return text
    raise argparse.ArgumentTypeError(
        f"expected an arm name: one of {', '.join(ARM_NAMES)} (or an arm folder), got {text!r}")


def _time_scale(text: str) -> float | str:
    if text == "auto":
        return text
    try:
        return positive_float(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected a positive number or 'auto', got {text!r}") from None


def _references(args: argparse.Namespace) -> list[Path]:
    from ..references import reference_path
    from ..tasks import TASK_NAMES

    if args.all and args.reference:
        raise UserError("REFERENCE", "either reference files or --all, not both",
                        f"{len(args.reference)} files and --all")
    if not args.all and not args.reference:
        raise UserError("REFERENCE", "one or more reference .npz files (or --all)", "none")
    if args.reference:
        for path in args.reference:
            if not path.is_file():
                raise UserError("REFERENCE", "an existing RobotDemo .npz file",
                                f"no such file {path}")
        return list(args.reference)
    from ..arms import load_arm

    arm = load_arm(args.arm)
    hands = sorted({entry.get("hand", name) for name, entry in arm.adapters.items()})
    paths = [reference_path(t, h, args.variant) for h in hands for t in TASK_NAMES]
    missing = [p for p in paths if not p.is_file()]
    if missing:
        raise UserError(f"--variant {args.variant}", "built references for every task",
                        f"missing {missing[0]} (make it with `v2p build`)")
    return paths


def cmd_arm(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..arm_pipeline import arm_reference, output_paths, output_stem, table_markdown
    from ..arms import load_arm_hand
    from ..demo import DemoValidationError, RobotDemo
    from ..io import write_json, write_text

    paths = _references(args)
    demos: list[tuple[Path, RobotDemo]] = []
    for path in paths:
        try:
            demos.append((path, RobotDemo.load(path)))
        except DemoValidationError as exc:
            raise UserError.at(path, exc) from exc
    models: dict[tuple[str, str], Any] = {}
    planned = []
    for path, demo in demos:
        key = (demo.hand, demo.side)
        if key not in models:
            try:
                models[key] = load_arm_hand(args.arm, demo.hand, demo.side, args.adapter)
            except ValueError as exc:
                raise UserError.at(path, exc) from exc
        planned.append((path, demo, models[key]))
    outputs = [p for _, d, ah in planned for p in output_paths(output_stem(d, ah), args.output)]
    summary = [args.output / "feasibility.md", args.output / "feasibility.json"]
    refuse_existing(outputs + summary, args.force)
    rows = []
    for path, demo, arm_hand in tqdm(planned, desc="arm", disable=len(planned) == 1):
        rows.append(arm_reference(demo, arm_hand, args.output, rate_hz=args.rate_hz,
                                  strict_limits=args.strict_limits, replay=args.replay,
                                  source=str(path), time_scale=args.time_scale,
                                  arm_control=args.arm_control))
    table = table_markdown(rows)
    print(table)
    write_text(summary[0], f"# Arm feasibility ({args.arm})\n\n" + table)
    write_json(summary[1], rows)
    print(f"wrote {len(rows)} arm-hand reference(s) and reports to {args.output}")
    return 0


def add_parser(sub: Any) -> None:
    p = add_command(sub, "arm", cmd_arm, help=__doc__.splitlines()[0])
    p.add_argument("reference", nargs="*", type=Path, help="RobotDemo .npz reference files")
    p.add_argument("--all", action="store_true",
                   help="every shipped reference of the hands the arm has adapters for")
    p.add_argument("--variant", type=variant_arg(), default="full",
                   help="reference variant for --all (default: full, the environments')")
    p.add_argument("--arm", type=_arm_name, default="ur5e", help="arm name (default: ur5e)")
    p.add_argument("--adapter", default=None,
                   help="hand adapter of the arm's metadata (default: the one named like the hand)")
    p.add_argument("-o", "--output", type=output_dir, default=Path("out/arm"),
                   help="output folder (default: out/arm)")
    p.add_argument("--rate-hz", type=positive_float, default=125.0,
                   help="export rate of the joint trajectory (default 125 Hz; UR servoj: 500)")
    p.add_argument("--time-scale", type=_time_scale, default=1.0,
                   help="slow the export down this many times, or 'auto': the least that keeps "
                        "it within the velocity and acceleration limits (default 1)")
    p.add_argument("--strict-limits", action="store_true",
                   help="an export beyond a joint limit is an error instead of a flag")
    p.add_argument("--replay", action="store_true",
                   help="also replay floating wrist vs arm (zero residual) into the table")
    p.add_argument("--arm-control", choices=("joint", "impedance"), default="joint",
                   help="--replay: the arm's joint servos (default) or the hand impedance "
                        "(docs/arm.md)")
    p.add_argument("--force", action="store_true", help="overwrite existing result files")
