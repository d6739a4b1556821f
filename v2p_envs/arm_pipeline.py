"""The arm chain of one reference: IK -> feasibility report -> export (-> replays).

:func:`arm_reference` takes a hand reference (:class:`~v2p_envs.demo.RobotDemo` file), solves
the arm (:func:`~v2p_envs.arm_retarget.retarget_to_arm`), writes into ``out``:
``<stem>.npz`` (the :class:`~v2p_envs.arm_demo.ArmHandDemo`), ``<stem>_feasibility.json`` /
``.md`` (the report, with the export's limit check and, on request, the replays),
``<stem>_trajectory.csv`` / ``.json`` (the controller-rate export), where ``<stem>`` is
``<task>_<hand>_<arm>[_<adapter>]``; every file is written atomically. With ``replay=True`` it
also replays the reference with the floating wrist and the arm-hand reference with the arm
(:func:`~v2p_envs.sim.arm_replay.replay_arm`), both on the zero-residual PD targets, and
returns one summary row per reference for the tables.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from .arm_export import check_limits, enforce, resample, write_csv, write_json
from .arm_retarget import ArmIKConfig, retarget_to_arm
from .arms import ArmHandModel
from .demo import RobotDemo
from .io import write_json as write_any
from .io import write_text


def output_stem(demo: RobotDemo, arm_hand: ArmHandModel) -> str:
    suffix = "" if arm_hand.adapter == arm_hand.hand.name else f"_{arm_hand.adapter}"
    return f"{demo.task}_{demo.hand}_{arm_hand.arm.name}{suffix}"


def output_paths(stem: str, out: Path) -> list[Path]:
    """Every file :func:`arm_reference` writes for ``stem`` (for overwrite checks)."""
    names = [f"{stem}.npz", f"{stem}_feasibility.json", f"{stem}_feasibility.md",
             f"{stem}_trajectory.csv", f"{stem}_trajectory.json"]
    return [out / n for n in names]


def arm_reference(demo: RobotDemo, arm_hand: ArmHandModel, out: Path, rate_hz: float = 125.0,
                  strict_limits: bool = False, replay: bool = False,
                  config: ArmIKConfig | None = None, source: str = "",
                  time_scale: float | str = 1.0, arm_control: str = "joint") -> dict[str, Any]:
    """Run the arm chain on ``demo`` and write its files to ``out``; returns the summary row.
    ``source`` (the reference's file name) is recorded in the report. ``time_scale``: the
    export's slow-down (1 = the reference's timing; ``"auto"`` = the smallest that keeps the
    export within the arm's velocity and acceleration limits). ``arm_control``: how the arm
    replay holds the hand (``"joint"`` servos or ``"impedance"``, see
    :func:`~v2p_envs.sim.arm_replay.replay_arm`).

    ``strict_limits``: a velocity/acceleration/position limit exceeded by the export is an error
    (:class:`~v2p_envs.arm_export.LimitViolation`, nothing is written); otherwise it is flagged
    in the report and the row.
    """
    arm_demo, report = retarget_to_arm(demo, arm_hand, config)
    traj = resample(arm_demo, rate_hz)
    check = check_limits(traj, arm_hand.arm)
    if time_scale == "auto":
        time_scale = check["min_time_scale"]
    if time_scale != traj.time_scale:
        traj = resample(arm_demo, rate_hz, float(time_scale))
        check = check_limits(traj, arm_hand.arm)
    if strict_limits:
        enforce(check)
    stem = output_stem(demo, arm_hand)
    out.mkdir(parents=True, exist_ok=True)
    npz, rep_json, rep_md, csv_path, traj_json = output_paths(stem, out)
    row: dict[str, Any] = {
        "task": demo.task, "hand": demo.hand, "arm": arm_hand.arm.name,
        "adapter": arm_hand.adapter, "verdict": report.verdict,
        "first_infeasible_frame": report.first_infeasible_frame,
        "max_wrist_error_mm": 1000 * report.max_pos_error_m,
        "max_wrist_error_deg": math.degrees(report.max_rot_error_rad),
        "export_time_scale": traj.time_scale,
        "export_within_limits": check["within_limits"],
        "export_min_time_scale": check["min_time_scale"]}
    extra: dict[str, Any] = {"export": {"rate_hz": rate_hz, "time_scale": traj.time_scale,
                                        **check}}
    if replay:
        from .sim.arm_replay import replay_arm
        from .sim.replay import replay as replay_floating

        floating = replay_floating(demo, targets="control")
        arm = replay_arm(arm_demo, arm_hand=arm_hand, targets="control",
                         arm_control=arm_control)
        extra["replay"] = {"floating": floating.summary(), "arm": arm.summary(),
                           "arm_control": arm_control,
                           "arm_wrist_error_max_mm": 1000 * float(
                               arm.extra["wrist_pos_error_m"].max())}
        row.update(_replay_row(floating, arm, demo.n_frames))
    arm_demo.save(npz)
    write_csv(traj, csv_path)
    write_json(traj, traj_json, check)
    report.reference = source
    write_any(rep_json, {**report.to_dict(), **extra})
    write_text(rep_md, report.markdown() + _extra_markdown(extra))
    return row


def _replay_row(floating: Any, arm: Any, n_frames: int) -> dict[str, Any]:
    def frames(result: Any) -> int:
        return n_frames if result.first_failure is None else int(result.first_failure)

    return {"floating_success": floating.success, "floating_frames": frames(floating),
            "arm_success": arm.success, "arm_frames": frames(arm), "n_frames": n_frames}


def _extra_markdown(extra: dict[str, Any]) -> str:
    check = extra["export"]
    lines = ["", f"Export at {check['rate_hz']:g} Hz, time scale {check['time_scale']:.2f}: "
             + ("within the velocity, acceleration and position limits."
                if check["within_limits"] else
                f"{len(check['violations'])} limit violations (flagged); a time scale of "
                f"{check['min_time_scale']:.2f} would keep within them.")]
    for v in check["violations"][:6]:
        lines.append(f"- {v['joint']} {v['kind']}: peak {v['peak']:.2f} vs limit "
                     f"{v['limit']:.2f} from t = {v['first_time_s']:.2f} s")
    if "replay" in extra:
        r = extra["replay"]
        lines += ["", "Zero-residual replay (object within 2 cm / 30 deg at every frame): "
                  f"floating wrist {'success' if r['floating']['success'] else 'fail'} "
                  f"(first failure {r['floating']['first_failure_frame']}), arm "
                  f"{'success' if r['arm']['success'] else 'fail'} (first failure "
                  f"{r['arm']['first_failure_frame']}; wrist carried within "
                  f"{r['arm_wrist_error_max_mm']:.1f} mm)."]
    return "\n".join(lines) + "\n"


def table_markdown(rows: list[dict[str, Any]]) -> str:
    """One markdown row per reference: verdict, wrist error, export, replays (if run)."""
    replay = any("arm_frames" in r for r in rows)
    head = ["task", "hand", "adapter", "verdict", "first infeasible frame",
            "max wrist err mm / deg", "export within limits (time scale needed)"]
    if replay:
        head += ["floating replay frames", "arm replay frames"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        first = "-" if r["first_infeasible_frame"] is None else str(r["first_infeasible_frame"])
        cells = [r["task"], r["hand"], r["adapter"], r["verdict"], first,
                 f"{r['max_wrist_error_mm']:.2f} / {r['max_wrist_error_deg']:.2f}",
                 f"{'yes' if r['export_within_limits'] else 'no'} "
                 f"({r['export_min_time_scale']:.2f})"]
        if replay:
            cells += [f"{r['floating_frames']}/{r['n_frames']}"
                      + (" ok" if r["floating_success"] else ""),
                      f"{r['arm_frames']}/{r['n_frames']}" + (" ok" if r["arm_success"] else "")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
