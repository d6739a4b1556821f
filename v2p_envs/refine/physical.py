"""C2, the physical constraint: make a retargeted RobotDemo hold its object in MuJoCo.

:func:`refine_physical` takes a RobotDemo (its PD targets carrying the squeeze offset of
:mod:`v2p_envs.squeeze`) and returns it refined, with before/after figures in
``quality["physical"]`` and the frames, repairs and squeeze scales in its history. World frame,
metres, radians; wrist corrections are object-frame changes, so the hand still follows the object.

0. Rigid holds (:mod:`.hold`): over each contact run the wrist keeps one pose in the object's
   frame. Table clearance (:mod:`.table_clearance`): in a reference with a link deeper than
   ``table_tolerance_m`` below the table top, every frame deeper than ``table_clear_m`` is lifted.
1. :func:`~.stability.validate` the contact frames (before and after the clearance).
2. Unstable runs are repaired at keyframes (every ``keyframe_stride``-th frame and the last) by
   :func:`~.force_closure.repair_frame`, each warm-started from the previous keyframe; the
   corrections are interpolated between keyframes and ramped over ``blend_frames``. A run is
   given up when its first ``probe_keyframes`` repairs do not hold, and reverted when it makes
   less than ``min_run_gain`` more of its frames hold.
3. The PD targets keep their squeeze offset: new target = new qpos + (old target - old qpos).
4. Seat compensation (``seat_iterations`` rounds, 0 by default: off).
5. Squeeze adaptation: a hold that still fails tries the fractions ``squeeze_scales`` of its
   squeeze offset and keeps the first with which ``squeeze_min_held`` of its frames hold.
6. The table is cleared again after repairs, wrists are kept inside the environments' wrist box
   (never further out than the input's), sites recomputed, and the frames validated again.

Rationale and measurements: docs/c2_physical.md.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits

from ..demo import RobotDemo
from ..runs import index_runs
from ..sim.floating_base import wrist_pose_from_qpos, wrist_qpos_from_pose
from .force_closure import ForceClosureConfig, GraspModel, repair_frame
from .stability import StabilityConfig, stability_scene, validate


@dataclass(frozen=True)
class PhysicalConfig:
    stability: StabilityConfig = field(default_factory=StabilityConfig)
    force_closure: ForceClosureConfig = field(default_factory=ForceClosureConfig)
    keyframe_stride: int = 6
    # the first keyframes of a run are validated right after their repair; when none of them
    # holds the run is given up (measured: PourCup-Allegro spent 129 s on 26 keyframes whose
    # repairs were then reverted, stable 19% -> 20%)
    probe_keyframes: int = 2
    blend_frames: int = 3
    seat_iterations: int = 0  # seat compensation: off by default (module docstring, step 4)
    seat_filter: int = 5
    rigid_holds: bool = True  # the wrist rigid in the object frame over contact runs (hold.py)
    hold_blend_frames: int = 8
    clear_table: bool = True
    min_run_gain: float = 0.25  # a run's repair is kept if it makes >= this fraction more hold
    # squeeze adaptation (step 5): fractions of the squeeze offset tried on a hold that still
    # fails, kept only when then >= ``squeeze_min_held`` of its frames hold; () switches it off
    squeeze_scales: tuple[float, ...] = (2 / 3, 1 / 2, 1 / 3, 1 / 6, 0.0)
    squeeze_min_held: float = 0.95
    table_margin_m: float = 0.001
    # a reference is cleared when a link goes deeper than ``table_tolerance_m`` below the table,
    # and then every frame deeper than ``table_clear_m``: the table's soft contact absorbs a few
    # mm (measured: clearing PourCup-Shadow's 3 mm and PlaceOrange-XHand's 8 mm turned their
    # successful replays into losses at steps 123 and 163), a finger through the table is
    # centimetres (clearing UseBrush-Inspire's 22 mm: replay 43 -> 200 of 219 steps,
    # Hammer-XHand's 30 mm: 41 -> 238 of 238), and clearing those only below 1 cm left
    # UseBrush-XHand at 8 of 219 steps (95 when cleared below 5 mm)
    table_tolerance_m: float = 0.010
    table_clear_m: float = 0.005


def _pose(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(np.asarray(quat)[[1, 2, 3, 0]]).as_matrix()
    m[:3, 3] = pos
    return m


def _wrist_matrix(q6: np.ndarray) -> np.ndarray:
    pos, quat = wrist_pose_from_qpos(q6)
    return _pose(pos, quat)


def _object_delta(obj: np.ndarray, wrist_ref: np.ndarray, wrist_new: np.ndarray) -> np.ndarray:
    """(6,) rotvec + translation of D with W_new = O D O^-1 W_ref (object frame change)."""
    d = np.linalg.inv(obj) @ wrist_new @ np.linalg.inv(wrist_ref) @ obj
    return np.concatenate([Rotation.from_matrix(d[:3, :3]).as_rotvec(), d[:3, 3]])


def _apply_delta(obj: np.ndarray, wrist_q: np.ndarray, delta: np.ndarray) -> np.ndarray:
    d = np.eye(4)
    d[:3, :3] = Rotation.from_rotvec(delta[:3]).as_matrix()
    d[:3, 3] = delta[3:]
    w = obj @ d @ np.linalg.inv(obj) @ _wrist_matrix(wrist_q)
    quat = Rotation.from_matrix(w[:3, :3]).as_quat()[[3, 0, 1, 2]]
    q = wrist_qpos_from_pose(w[:3, 3], quat)
    q[3:] += 2 * np.pi * np.round((wrist_q[3:] - q[3:]) / (2 * np.pi))  # stay on its branch
    return q


def refine_physical(robot: RobotDemo, config: PhysicalConfig | None = None,
                    progress: bool = False) -> RobotDemo:
    """C2 on ``robot`` (see the module docstring); returns the refined RobotDemo."""
    from tqdm.auto import tqdm

    from ..hands import load_hand
    from ..objects import get_object
    from ..tasks import get_task

    if not isinstance(robot, RobotDemo):
        raise TypeError(f"refine_physical needs a RobotDemo (retargeted reference), got "
                        f"{type(robot).__name__}; retarget a HumanDemo first")
    cfg = config or PhysicalConfig()
    t0 = time.perf_counter()
    core = stability_scene(robot)
    sims: dict = {}  # stability results by frame state: only changed frames are re-simulated
    task = get_task(robot.task)
    k_obj = list(robot.object_names).index(task.manipulated.name)
    hold_info = None
    if cfg.rigid_holds:
        from .hold import rigid_holds
        from .stability import contact_frames

        robot, hold_info = rigid_holds(robot, k_obj, contact_frames(robot, cfg.stability, core),
                                       cfg.hold_blend_frames)
    before = validate(robot, cfg.stability, core=core, cache=sims)
    hand = load_hand(robot.hand, side=robot.side)
    obj_def = get_object(task.manipulated.object_name)
    original = robot
    table_frames: list[int] = []
    gm_table = GraspModel(hand, obj_def, robot.object_pose[0, k_obj], cfg.force_closure)
    table_before = _max_table_depth(robot, gm_table)
    if cfg.clear_table and table_before > cfg.table_tolerance_m:
        robot, table_frames = _cleared(robot, gm_table, k_obj, cfg)
    checked = before
    if table_frames:
        checked = validate(robot, cfg.stability, frames=before.contact_frames, core=core,
                           cache=sims)
    n_t, n_x = robot.n_frames, robot.qpos.shape[1]
    delta_wrist = np.zeros((n_t, 6))  # object-frame wrist correction
    delta_joint = np.zeros((n_t, n_x - 6))
    weight = np.zeros(n_t)  # 1 inside a repaired run, ramps outside
    repairs = []
    runs = index_runs(checked.unstable_frames)
    keyframes = [np.unique(np.append(r[:: cfg.keyframe_stride], r[-1])) for r in runs]
    bar = tqdm(total=sum(len(k) for k in keyframes), desc=f"C2 {robot.task}/{robot.hand}",
               disable=not progress)
    abandoned, repaired_runs = 0, []
    for run, keys in zip(runs, keyframes, strict=True):
        key_dw, key_dj, prev, held = [], [], None, 0
        for i_key, f in enumerate(keys):
            if i_key == cfg.probe_keyframes and held == 0:
                break  # the first repairs do not hold in simulation: the run will not either
            obj = _pose(robot.object_pose[f, k_obj, :3], robot.object_pose[f, k_obj, 3:])
            gm = GraspModel(hand, obj_def, robot.object_pose[f, k_obj], cfg.force_closure)
            init = None
            if prev is not None:  # carry the previous keyframe's correction over
                init = robot.qpos[f].copy()
                init[:6] = _apply_delta(obj, robot.qpos[f, :6], prev[0])
                init[6:] += prev[1]
            with threadpool_limits(limits=1, user_api="blas"):  # tiny solves: threads only cost
                res = repair_frame(gm, robot.qpos[f], init)
            dw = _object_delta(obj, _wrist_matrix(robot.qpos[f, :6]), _wrist_matrix(res.x[:6]))
            dj = res.x[6:] - robot.qpos[f, 6:]
            key_dw.append(dw)
            key_dj.append(dj)
            prev = (dw, dj)
            probe = robot.replace(qpos=_row(robot.qpos, f, res.x),
                                  target_qpos=_row(robot.control_qpos, f,
                                                   res.x + robot.control_qpos[f] - robot.qpos[f]))
            held += bool(validate(probe, cfg.stability, frames=np.array([f]), core=core,
                                  cache=sims).stable[0])
            repairs.append({"frame": int(f), "energy_before": res.energy_before,
                            "energy_after": res.energy_after, "iterations": res.iterations,
                            "min_dist_before_m": float(res.dist_before.min(initial=0.0)),
                            "min_dist_after_m": float(res.dist_after.min(initial=0.0))})
            bar.update()
        if len(key_dw) < len(keys):
            abandoned += 1
            bar.update(len(keys) - len(key_dw))
            continue
        repaired_runs.append(run)
        key_dw, key_dj = np.array(key_dw), np.array(key_dj)
        for c in range(6):
            delta_wrist[run, c] = np.interp(run, keys, key_dw[:, c])
        for c in range(n_x - 6):
            delta_joint[run, c] = np.interp(run, keys, key_dj[:, c])
        weight[run] = 1.0
        for side, edge in ((-1, run[0]), (1, run[-1])):
            for step in range(1, cfg.blend_frames + 1):
                f = edge + side * step
                if 0 <= f < n_t and weight[f] < 1.0:
                    w = 1.0 - step / (cfg.blend_frames + 1)
                    if w > weight[f]:
                        weight[f] = w
                        delta_wrist[f] = delta_wrist[edge]
                        delta_joint[f] = delta_joint[edge]
    bar.close()
    refined = _corrected(robot, weight, delta_wrist, delta_joint, k_obj, hand)
    after = validate(refined, cfg.stability, frames=before.contact_frames, core=core,
                     cache=sims)
    # keep a run's repair only where the simulation says it clearly helped: a grasp that closes
    # in the model (E_ge ~ 0) can hold no better in MuJoCo, and a repair that makes a few more
    # frames hold still moves the hand (measured on PourCup-XHand: stable 16% -> 16%, and the
    # replay lost the cup at step 74 instead of 118)
    reverted = 0
    for run in repaired_runs:
        rows = np.isin(before.contact_frames, run)
        gain = (after.stable[rows].sum() - checked.stable[rows].sum()) / max(rows.sum(), 1)
        if gain < cfg.min_run_gain:
            span = np.arange(run[0] - cfg.blend_frames, run[-1] + cfg.blend_frames + 1)
            weight[span[(span >= 0) & (span < n_t)]] = 0.0
            reverted += 1
    if reverted:
        refined = _corrected(robot, weight, delta_wrist, delta_joint, k_obj, hand)
        after = validate(refined, cfg.stability, frames=before.contact_frames, core=core,
                         cache=sims)
    seat_rounds = 0
    for _ in range(cfg.seat_iterations if len(repairs) else 0):
        if after.stable.all():
            break
        trial = _seat_compensated(refined, after, k_obj, cfg)
        trial_report = validate(trial, cfg.stability, frames=before.contact_frames, core=core,
                                cache=sims)
        if trial_report.stable_fraction <= after.stable_fraction:
            break
        refined, after, seat_rounds = trial, trial_report, seat_rounds + 1
    squeeze_info: list[dict] = []
    if cfg.squeeze_scales and not after.stable.all():
        refined, after, squeeze_info = _adapt_squeeze(refined, after, cfg, core, sims)
    if cfg.clear_table and len(repairs):  # the repairs do not see the table: clear it again
        refined, again = _cleared(refined, gm_table, k_obj, cfg)
        if again:
            table_frames = sorted(set(table_frames) | set(again))
            after = validate(refined, cfg.stability, frames=before.contact_frames, core=core,
                             cache=sims)
    refined = _inside_wrist_box(refined, original)
    refined = _refresh_sites(refined, hand)
    elapsed = time.perf_counter() - t0
    quality = {
        "stable_fraction_before": before.stable_fraction,
        "stable_fraction_table_cleared": checked.stable_fraction,
        "table_cleared_frames": len(table_frames),
        "max_table_penetration_before_m": table_before,
        "stable_fraction_after": after.stable_fraction,
        "contact_frames": int(len(before.contact_frames)),
        "repaired_frames": int((weight >= 1.0).sum()),
        "keyframes": len(repairs),
        "runs_repaired": len(repaired_runs) - reverted,
        "runs_reverted": reverted,
        "runs_abandoned": abandoned,
        "seat_rounds": seat_rounds,
        "squeeze_scaled_holds": sum(h["scale"] < 1.0 for h in squeeze_info),
        "max_drift_before_m": float(before.drift_pos_m.max(initial=0.0)),
        "max_drift_after_m": float(after.drift_pos_m.max(initial=0.0)),
        "min_contact_dist_after_m": float(min((r["min_dist_after_m"] for r in repairs),
                                              default=0.0)),
        "time_s": elapsed,
    }
    history = {"config": asdict(cfg), "repairs": repairs, "table_frames": table_frames,
               "rigid_holds": hold_info, "squeeze_adaptation": squeeze_info,
               "unstable_before": before.unstable_frames.tolist(),
               "unstable_after": after.unstable_frames.tolist()}
    quality["max_table_penetration_after_m"] = _max_table_depth(refined, gm_table)
    out = refined.replace(quality={**original.quality, "physical": quality})
    return out.with_history("refine_physical", **history)


def _adapt_squeeze(robot: RobotDemo, report: object, cfg: PhysicalConfig, core: object,
                   cache: dict) -> tuple[RobotDemo, object, list[dict]]:
    """Step 5: per hold (run of contact frames) with frames that still fail, the squeeze
    offset (PD target - pose) scaled by each of ``squeeze_scales`` (largest first), ramped back
    to the full squeeze over ``blend_frames`` on each side; the first scale with which at least
    ``squeeze_min_held`` of the hold's frames hold is kept, a partial gain never (why:
    docs/c2_physical.md, "Squeeze adaptation")."""
    frames, n_t = report.contact_frames, robot.n_frames
    offset = robot.control_qpos - robot.qpos
    target, info = robot.control_qpos.copy(), []
    for run in index_runs(frames):
        rows = np.isin(frames, run)
        held = int(report.stable[rows].sum())
        if held >= cfg.squeeze_min_held * len(run):
            continue
        span = np.arange(max(run[0] - cfg.blend_frames, 0),
                         min(run[-1] + cfg.blend_frames + 1, n_t))
        edge = np.minimum(span - run[0], run[-1] - span)  # < 0 outside the run
        ramp = np.clip(1.0 + edge / (cfg.blend_frames + 1), 0.0, 1.0)[:, None]
        best, best_scale, tried = held, 1.0, []
        for scale in sorted(cfg.squeeze_scales, reverse=True):
            tried.append(float(scale))
            trial = target.copy()
            trial[span] = robot.qpos[span] + (1.0 - ramp * (1.0 - scale)) * offset[span]
            n_held = _held_within(robot.replace(target_qpos=trial), run, cfg, core, cache)
            if n_held is not None:
                best, best_scale, target = n_held, scale, trial
                break
        info.append({"frames": [int(run[0]), int(run[-1])], "scale": best_scale,
                     "tried": tried, "held_before": held, "held_after": best, "of": int(len(run))})
    if not any(h["scale"] < 1.0 for h in info):
        return robot, report, info
    out = robot.replace(target_qpos=target)
    return out, validate(out, cfg.stability, frames=frames, core=core, cache=cache), info


def _held_within(robot: RobotDemo, run: np.ndarray, cfg: PhysicalConfig, core: object,
                 cache: dict, chunks: int = 4) -> int | None:
    """The number of ``run``'s frames that hold if at least ``squeeze_min_held`` of them do,
    else None. Validated in interleaved chunks (every ``chunks``-th frame, the first chunk
    sampling the whole hold) and given up once more frames failed than the bar allows: most
    trials fail, and a failing trial usually fails on its first chunk already."""
    need = int(np.ceil(cfg.squeeze_min_held * len(run) - 1e-9))
    failed, held = 0, 0
    for c in range(chunks):
        part = run[c::chunks]
        if len(part) == 0:
            continue
        ok = int(validate(robot, cfg.stability, frames=part, core=core, cache=cache).stable.sum())
        held, failed = held + ok, failed + len(part) - ok
        if failed > len(run) - need:
            return None
    return held


def _inside_wrist_box(robot: RobotDemo, original: RobotDemo) -> RobotDemo:
    """C2 never moves a wrist further out of the environments' wrist action box than its input
    was: each position is clipped to the box, widened to the input's own position."""
    from ..sim.tracking_scene import WRIST_POS_HI, WRIST_POS_LO

    qpos, target = robot.qpos.copy(), robot.control_qpos.copy()
    for new, old in ((qpos, original.qpos), (target, original.control_qpos)):
        lo = np.minimum(old[:, :3], WRIST_POS_LO + 1e-3)
        hi = np.maximum(old[:, :3], WRIST_POS_HI - 1e-3)
        new[:, :3] = np.clip(new[:, :3], lo, hi)
    return robot.replace(qpos=qpos, target_qpos=target)


def _row(a: np.ndarray, f: int, value: np.ndarray) -> np.ndarray:
    out = a.copy()
    out[f] = value
    return out


def _corrected(robot: RobotDemo, weight: np.ndarray, delta_wrist: np.ndarray,
               delta_joint: np.ndarray, k_obj: int, hand: object) -> RobotDemo:
    """``robot`` with the weighted object-frame wrist and joint corrections applied; the PD
    targets keep their squeeze offset."""
    qpos = robot.qpos.copy()
    for f in np.flatnonzero(weight > 0):
        obj = _pose(robot.object_pose[f, k_obj, :3], robot.object_pose[f, k_obj, 3:])
        qpos[f, :6] = _apply_delta(obj, robot.qpos[f, :6], weight[f] * delta_wrist[f])
        qpos[f, 6:] = np.clip(robot.qpos[f, 6:] + weight[f] * delta_joint[f],
                              hand.joint_limits[:, 0], hand.joint_limits[:, 1])
        qpos[f, 6:] = hand.enforce_couplings(qpos[f, 6:])
    target = qpos + (robot.control_qpos - robot.qpos)
    return robot.replace(qpos=qpos, target_qpos=target)


def _cleared(robot: RobotDemo, gm: GraspModel, k_obj: int, cfg: PhysicalConfig
             ) -> tuple[RobotDemo, list[int]]:
    """Step 0: every frame with a hand link more than ``table_clear_m`` below the table top
    re-solved by :func:`~.table_clearance.clear_table`, warm-started from the previous one."""
    from .table_clearance import clear_table, table_violation

    qpos = robot.qpos.copy()
    frames, prev = [], None
    for f in range(robot.n_frames):
        if table_violation(gm, robot.qpos[f]) <= cfg.table_clear_m:
            prev = None
            continue
        gm.set_object_pose(robot.object_pose[f, k_obj])
        init = None if prev is None else robot.qpos[f] + prev
        with threadpool_limits(limits=1, user_api="blas"):
            qpos[f] = clear_table(gm, robot.qpos[f], cfg.table_margin_m, init)
        prev = qpos[f] - robot.qpos[f]
        frames.append(f)
    if not frames:
        return robot, frames
    target = qpos + (robot.control_qpos - robot.qpos)  # the squeeze offset is kept
    return robot.replace(qpos=qpos, target_qpos=target), frames


def _max_table_depth(robot: RobotDemo, gm: GraspModel) -> float:
    """Deepest hand link below the table top over all frames (m)."""
    from .table_clearance import table_violation

    return max(table_violation(gm, x) for x in robot.qpos)


def _seat_compensated(robot: RobotDemo, report: object, k_obj: int,
                      cfg: PhysicalConfig) -> RobotDemo:
    """``robot`` with the wrist of every unstable frame moved so that the object would seat at
    its reference pose (step 4 of the module docstring); smoothed and ramped like the repairs."""
    from scipy.ndimage import median_filter

    bad = ~report.stable
    frames = report.contact_frames[bad]
    unstable = set(frames.tolist())
    deltas = np.zeros((len(frames), 6))
    for i, c in enumerate(np.flatnonzero(bad)):
        f = frames[i]
        obj = _pose(robot.object_pose[f, k_obj, :3], robot.object_pose[f, k_obj, 3:])
        seated = report.seated_pose[c]
        d = np.linalg.inv(_pose(seated[:3], seated[3:] / np.linalg.norm(seated[3:]))) @ obj
        deltas[i] = np.concatenate([Rotation.from_matrix(d[:3, :3]).as_rotvec(), d[:3, 3]])
    qpos, target = robot.qpos.copy(), robot.control_qpos.copy()
    n_t = robot.n_frames
    for run in index_runs(frames):
        sel = np.isin(frames, run)
        dr = median_filter(deltas[sel], size=(min(cfg.seat_filter, int(sel.sum())), 1),
                           mode="nearest")
        ramp = [(run[0] - s, dr[0], 1 - s / (cfg.blend_frames + 1))
                for s in range(1, cfg.blend_frames + 1)]
        ramp += [(run[-1] + s, dr[-1], 1 - s / (cfg.blend_frames + 1))
                 for s in range(1, cfg.blend_frames + 1)]
        for f, delta, w in [*zip(run, dr, np.ones(len(run)), strict=True), *ramp]:
            if not 0 <= f < n_t or (w < 1 and f in unstable):
                continue  # a ramp never overwrites another run's full correction
            obj = _pose(robot.object_pose[f, k_obj, :3], robot.object_pose[f, k_obj, 3:])
            qpos[f, :6] = _apply_delta(obj, robot.qpos[f, :6], w * delta)
            target[f, :6] = _apply_delta(obj, robot.control_qpos[f, :6], w * delta)
    return robot.replace(qpos=qpos, target_qpos=target)


def _refresh_sites(robot: RobotDemo, hand: object) -> RobotDemo:
    """Recompute tip and keypoint positions of the (changed) qpos with MuJoCo FK."""
    import mujoco

    model = hand.compile()
    data = mujoco.MjData(model)
    names = (*hand.wrist_joint_names, *hand.joint_names)
    qadr = [model.jnt_qposadr[model.joint(n).id] for n in names]
    tips = [model.site(hand.tip_sites[f]).id for f in hand.fingers]
    kps = [model.site(s).id for _, s, lvl in hand.keypoint_sites if lvl != "tip"]
    tip_pos = np.empty_like(robot.tip_pos)
    kp_pos = np.empty_like(robot.keypoint_pos)
    for t in range(robot.n_frames):
        data.qpos[qadr] = robot.qpos[t]
        mujoco.mj_kinematics(model, data)
        tip_pos[t] = data.site_xpos[tips]
        kp_pos[t] = data.site_xpos[kps]
    return robot.replace(tip_pos=tip_pos, keypoint_pos=kp_pos)
