"""The ``v2p`` command line: ``v2p hands``, ``v2p render``, ``v2p retarget``, ``v2p demo``.

Each subcommand is a small function; heavy imports (mujoco, torch, trimesh) happen inside them so
``v2p --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path


def _hand_rows(names: Sequence[str]) -> list[dict[str, object]]:
    from .hands import load_hand

    rows = []
    for name in names:
        hand = load_hand(name)
        model = hand.compile()
        rows.append(
            {
                "hand": name,
                "model": hand.display_name,
                "env name": hand.env_name,
                "joints": hand.n_joints,
                "actuators": hand.n_actuators,
                "fingers": len(hand.fingers),
                "keypoints": len(hand.keypoint_sites),
                "mass (kg)": f"{float(model.body_mass[1:].sum()):.3f}",
            }
        )
    return rows


def _print_table(rows: list[dict[str, object]], title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for key in rows[0]:
        table.add_column(key, justify="right" if key != "model" else "left", no_wrap=True)
    for row in rows:
        table.add_row(*(str(v) for v in row.values()))
    console = Console()
    console.width = max(console.width, 120)  # pipes and CI default to 80 columns
    console.print(table)


def cmd_hands(args: argparse.Namespace) -> int:
    from .hands import HAND_NAMES

    names = args.hand or list(HAND_NAMES)
    _print_table(_hand_rows(names), "Robot hands (joints and actuators exclude the 6-DoF wrist)")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .hands import HAND_NAMES
    from .render import ensure_gl_backend, render_all
    from .tasks import TASK_NAMES

    ensure_gl_backend()
    hands = args.hand or ([] if args.tasks_only else list(HAND_NAMES))
    tasks = args.task or ([] if args.hands_only else list(TASK_NAMES))

    def progress(jobs):
        return tqdm(jobs, desc="rendering", unit="scene")

    written = render_all(Path(args.output), hands, tasks, progress=progress)
    for key in ("sheet/hands", "sheet/tasks"):
        if key in written:
            print(f"{key.split('/')[1]} contact sheet: {written[key]}")
    print(f"{len(written)} PNG files under {args.output}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """The README's main job on the shipped data: every hand and task to PNG, the hands table,
    a shipped GT task demo retargeted to every hand (RobotDemo + PNG strip each), then a short
    residual PPO run on one env with its evaluation table and learning curve (``recipes/demo.py``
    in a child process; it needs the repository checkout, ``recipes/`` is not installed)."""
    import subprocess

    from .paths import data_dir

    out = Path(args.output)
    render = argparse.Namespace(output=str(out / "render"), hand=None, task=None,
                                hands_only=False, tasks_only=False)
    code = cmd_render(render) or cmd_hands(argparse.Namespace(hand=None))
    if code:
        return code
    demo = data_dir("trajectories") / args.task / "human_gt.npz"
    retarget = argparse.Namespace(demo=str(demo), hand=["all"], output=str(out / "retarget"),
                                  fps=30.0, scale=None, strip_frames=5, no_strip=False)
    code = cmd_retarget(retarget)
    if code or args.train_steps <= 0:
        return code
    script = Path(__file__).resolve().parents[1] / "recipes" / "demo.py"
    if not script.is_file():
        print(f"training part skipped: {script} not found (run v2p demo from a clone of the "
              "repository; recipes/ is not part of the installed package)")
        return 0
    cmd = [sys.executable, str(script), "-o", str(out / "train"), "--env", args.env,
           "--timesteps", str(args.train_steps)]
    return subprocess.run(cmd, check=False).returncode


def _load_human(path: Path, fps: float):
    """A HumanDemo file, or a bare (T, 21, 3) keypoint array (.npy) from a hand detector."""
    import numpy as np

    from .demo import HumanDemo
    from .retarget import human_demo_from_keypoints

    if path.suffix == ".npy":
        return human_demo_from_keypoints(np.load(path, allow_pickle=False), fps=fps)
    return HumanDemo.load(path)


def cmd_retarget(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .hands import HAND_NAMES
    from .render import save_png
    from .render_demo import retarget_strip
    from .retarget import RetargetConfig, Retargeter

    demo = _load_human(Path(args.demo), args.fps)
    hands = list(HAND_NAMES) if "all" in args.hand else args.hand
    out_dir = Path(args.output)
    config = RetargetConfig(scale=args.scale)
    rows = []
    for name in tqdm(hands, desc="retargeting", unit="hand"):
        robot = Retargeter(name, config, side=demo.side)(demo)
        stem = f"{Path(args.demo).stem}_{name}"
        robot.save(out_dir / f"{stem}.npz")
        if not args.no_strip:
            save_png(retarget_strip(demo, robot, n_frames=args.strip_frames),
                     out_dir / f"{stem}.png")
        q = robot.quality["retarget"]
        rows.append({
            "hand": name, "frames": robot.n_frames, "scale": f"{q['scale']:.3f}",
            "tip err mean (mm)": f"{q['tip_error_mean_mm']:.1f}",
            "tip err max (mm)": f"{max(f['max'] for f in q['tip_error_mm'].values()):.1f}",
            "max step (rad)": f"{q['max_joint_step_rad']:.3f}",
            "glitch frames": len(q["glitch_frames"]), "frames/s": f"{q['frames_per_s']:.0f}",
        })
    _print_table(rows, f"Retargeted {args.demo} -> {out_dir}/")
    return 0


def cmd_synth(args: argparse.Namespace) -> int:
    """Synthesize task demos (GT + monocular estimate), checks and manifest; optional video."""
    from tqdm import tqdm

    from .render import save_png
    from .synth.build import synthesize_task
    from .tasks import TASK_NAMES, get_task

    tasks = list(TASK_NAMES) if "all" in args.task else [get_task(t).name for t in args.task]
    out = Path(args.output)
    rows = []
    for name in tqdm(tasks, desc="synthesizing", unit="task"):
        gt, _, manifest = synthesize_task(name, args.seed, out, check=not args.no_check)
        row = {"task": name, "frames": gt.n_frames, "synth (s)": manifest["synthesis_time_s"]}
        if "gt_geometry" in manifest:
            geo, rep = manifest["gt_geometry"], manifest["replay_gt_arti_mano"]
            row.update({"max pen (mm)": f"{geo['max_penetration_mm']:.2f}",
                        "tip dist (mm)": f"{geo['contact_tip_distance_max_mm']:.2f}",
                        "GT replay": "ok" if rep["success"] else "lost",
                        "GT err (cm)": f"{100 * rep['max_pos_error_m']:.1f}",
                        "raw replay": "ok" if manifest["replay_raw_arti_mano"]["success"]
                        else "lost"})
        if args.video or args.filmstrip or args.clip:
            from .synth.video import filmstrip, render_video, save_video

            frames = render_video(gt, camera=args.camera)
            row["render (s)"] = f"{frames.timings['render_s']:.1f}"
            if args.video:
                save_video(frames, out / name, f"video_{args.camera}")
            if args.clip:
                first = round(args.clip[0] * gt.fps)
                sample = frames.clip(first, first + round(args.clip[1] * gt.fps))
                save_video(sample, out / name, f"sample_{args.camera}", depth_mm=True)
            if args.filmstrip:
                save_png(filmstrip(frames, n=6), Path(args.filmstrip) / f"{name}.png")
        rows.append(row)
    _print_table(rows, f"Synthesized tasks -> {out}/")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(prog="v2p", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"v2p-envs {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("hands", help="table of the robot hands with their joint/actuator counts")
    p.add_argument("--hand", action="append", help="only this hand (repeatable)")
    p.set_defaults(func=cmd_hands)

    p = sub.add_parser("render", help="render hands and task scenes to PNG")
    p.add_argument("-o", "--output", default="out/render", help="output folder")
    p.add_argument("--hand", action="append", help="only this hand (repeatable)")
    p.add_argument("--task", action="append", help="only this task (repeatable)")
    p.add_argument("--hands-only", action="store_true")
    p.add_argument("--tasks-only", action="store_true")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("retarget", help="retarget a human demo to robot hands (RobotDemo + PNG)")
    p.add_argument("demo", help="HumanDemo .npz, or a (T, 21, 3) keypoint array .npy")
    p.add_argument("--hand", action="append", required=True,
                   help="robot hand name, repeatable, or 'all'")
    p.add_argument("-o", "--output", default="out/retarget", help="output folder")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate of a .npy keypoint track")
    p.add_argument("--scale", type=float, default=None, help="override the robot/human scale")
    p.add_argument("--strip-frames", type=int, default=5, help="frames in the PNG strip")
    p.add_argument("--no-strip", action="store_true", help="skip the PNG strip")
    p.set_defaults(func=cmd_retarget)

    p = sub.add_parser("synth", help="synthesize task demos (GT, monocular estimate, checks)")
    p.add_argument("--task", action="append", required=True, help="task name, repeatable, or 'all'")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-o", "--output", default="out/trajectories", help="output folder")
    p.add_argument("--no-check", action="store_true", help="skip geometry checks and replays")
    p.add_argument("--video", action="store_true", help="also render an mp4 + GT npz per task")
    p.add_argument("--clip", type=float, nargs=2, metavar=("START_S", "DURATION_S"),
                   help="also save a short sample_<camera> clip (depth as uint16 mm)")
    p.add_argument("--camera", default="static", choices=["static", "ego"])
    p.add_argument("--filmstrip", default=None, help="folder for a PNG filmstrip per task")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("demo", help="the main job: render everything, retarget a shipped demo, "
                       "train, evaluate and plot a short residual PPO run")
    p.add_argument("-o", "--output", default="out/demo", help="output folder")
    p.add_argument("--task", default="place_orange", help="shipped task demo to retarget")
    p.add_argument("--env", default="V2P/PlaceOrange-XHand-v0", help="env of the training run")
    p.add_argument("--train-steps", type=int, default=30_720,
                   help="env steps of the residual PPO run (0: skip training)")
    p.set_defaults(func=cmd_demo)

    from .cli_envs import add_parsers

    add_parsers(sub)  # build, replay, bench

    from .refine.cli import add_parser as add_refine_parser

    add_refine_parser(sub)  # refine
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from .render import ensure_gl_backend

    ensure_gl_backend()  # before anything imports mujoco: the GL backend is chosen at import
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, FileNotFoundError) as exc:
        # Bad input (unknown hand/task, corrupt file): one clear line, no traceback.
        print(f"v2p {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
