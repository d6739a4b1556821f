"""C1, the geometric constraint: move the *hand* of a monocular estimate onto its *object*.

:func:`refine_geometric` takes a ``HumanDemo`` with ``hand_pose`` and the task's manipulated
object (hand and object estimated independently from one camera) and returns a
:class:`GeometricResult`: the demo with ``source="refined"``, the moved hand, per-finger
``contact`` flags (T, 5) and a ``refine_geometric`` history entry. The object track is kept as
estimated, after :mod:`~v2p_envs.refine.object_track` consolidation. World frame, metres, radians.

0. Consistency check: an estimate already in contact with its object is returned unchanged.
1. Contact frames ``F_c`` (:mod:`.contact`), after a contact-free depth pre-alignment.
2. Global stage over ``F_c``: a depth scale ``s`` about each frame's camera centre ``C_t``
   (``camera_extrinsics``, world-from-camera, else :mod:`v2p_envs.camera`'s fallback camera):
   ``w_t <- C_t + s (w_t - C_t) + dT``, ``R_t <- exp(dR) R_t``, plus a shared finger-pose offset
   (L-BFGS-B, with an acceptance test and a held-scale fallback); contacts re-detected.
3. Local stage: per contact frame, increments of finger pose, root rotation and translation on
   the object-relative filtered hand, one batched L-BFGS-B problem (:mod:`.stages`).
4. Propagation: a frame outside ``F_c`` takes its nearest contact frame's filtered increment.
5. Penetration resolution of the frames still deeper than ``resolve_trigger_m``.
Every stage keeps the collision points above the table top (z = 0); distances are exact signed
distances to the object's primitives (:class:`~v2p_envs.refine.sdf.PrimitiveSDF`).

``config.stages`` selects ablations: ``("global", "local")`` (default), ``("global",)``,
``("local",)``, or ``()``: the hand left as estimated, contact flags only (:func:`detect_contacts`).

Rationale and measurements: docs/c1_geometric.md.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from v2p_envs import rotations
from v2p_envs.demo import HumanDemo
from v2p_envs.human import FINGERS
from v2p_envs.refine.config import GeometricConfig
from v2p_envs.refine.contact import ContactRule, contact_flags, frame_runs, nearest_contact
from v2p_envs.refine.model import HandObjectModel
from v2p_envs.refine.object_track import consolidate_objects
from v2p_envs.refine.smooth import filtered_increments, smooth_free, smooth_relative
from v2p_envs.refine.stages import (
    HandState,
    apply_global,
    apply_local,
    clearance_min,
    global_stage,
    increments,
    local_stage,
    pad_distances,
    prealign,
    resolve_stage,
)

STAGE_NAME = "refine_geometric"


@dataclass
class GeometricResult:
    """What :func:`refine_geometric` did (also written to the demo's history)."""

    demo: HumanDemo
    contact: np.ndarray  # (T, 5) final per-finger flags
    frames: np.ndarray  # (T,) F_c
    info: dict[str, Any]


def _check_input(demo: HumanDemo) -> None:
    if not isinstance(demo, HumanDemo):
        raise TypeError(f"refine_geometric needs a HumanDemo, got {type(demo).__name__}")
    if demo.hand_pose is None:
        raise ValueError("refinement needs hand_pose (MANO θ): the demo has keypoints only")
    if demo.n_objects == 0:
        raise ValueError("geometric refinement needs an object: the demo has no object poses")


# --------------------------------------------------------------------------- the whole of C1


def _to_demo(raw: HumanDemo, state: HandState, contact: np.ndarray) -> HumanDemo:
    from v2p_envs.human import HumanHand

    hand = HumanHand(raw.side, use_env=False)
    keypoints = np.asarray(hand.forward(state.hand_pose, np.asarray(raw.hand_shape),
                                        state.wrist_rot, state.wrist_pos))
    quat = np.asarray(rotations.matrix_to_quat(state.wrist_rot))
    return raw.replace(wrist_pos=state.wrist_pos, wrist_quat=quat, hand_pose=state.hand_pose,
                       keypoints=keypoints, contact=contact, source="refined")


def _detect(model: HandObjectModel, state: HandState, rule: ContactRule
            ) -> tuple[np.ndarray, ContactRule]:
    """Contact flags with ``rule``, widened (x2, x3) when it finds no contact frame."""
    d = pad_distances(model, state)
    for widen in (1.0, 2.0, 3.0):
        used = dataclasses.replace(rule, on_m=widen * rule.on_m, off_m=widen * rule.off_m)
        flags = contact_flags(d, used)
        if flags.any():
            break
    return flags, used


def detect_contacts(demo: HumanDemo, config: GeometricConfig | None = None) -> np.ndarray:
    """Per-finger contact flags (T, 5) of ``demo`` as it is (no alignment): C1's final contact
    rule on the fingertip pads' signed distances to the manipulated object, widened (x2, x3)
    when it finds no contact frame. What the "w/o C1" ablation uses for its squeeze phase."""
    _check_input(demo)
    cfg = config or GeometricConfig()
    with _torch_threads(1):
        model = HandObjectModel(demo, cfg.spacing_m)
        return _detect(model, HandState.of(demo), cfg.contact_rule)[0]


def _rows(state: HandState, idx: np.ndarray) -> HandState:
    return HandState(state.hand_pose[idx], state.wrist_rot[idx], state.wrist_pos[idx])


def _set_rows(state: HandState, idx: np.ndarray, part: HandState) -> None:
    state.hand_pose[idx], state.wrist_rot[idx], state.wrist_pos[idx] = (
        part.hand_pose, part.wrist_rot, part.wrist_pos)


def _pads_in_band(model: HandObjectModel, state: HandState, x: np.ndarray,
                  cfg: GeometricConfig) -> int:
    """Pads within ``prealign_band_m`` of the surface over the whole demo after global x."""
    d = pad_distances(model, apply_global(state, x, model.camera_centre))
    return int((np.abs(d) < cfg.prealign_band_m).sum())


def _consistency(model: HandObjectModel, state: HandState, cfg: GeometricConfig
                 ) -> dict[str, Any]:
    """Is the input already consistent with the object? Contact frames found by the final rule,
    no point deeper than ``d_pen`` in the object, and the contact pads on average within
    ``d_pen`` of the surface (the contact band of Phi). Such an estimate has nothing for C1 to
    resolve (a zero-noise input is a fixed point)."""
    d = pad_distances(model, state)
    flags = contact_flags(d, cfg.contact_rule)
    depth = float(-clearance_min(model, state).min())
    tip = float(np.abs(d[flags]).mean()) if flags.any() else float("inf")
    ok = bool(flags.any() and depth <= cfg.weights.d_pen and tip <= cfg.weights.d_pen)
    return {"consistent": ok, "max_penetration_m": depth, "contact_pad_distance_mean_m": tip,
            "contact_frames": int(flags.any(1).sum()), "_flags": flags}


@contextlib.contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    """Run torch ops and the BLAS behind scipy's L-BFGS-B on ``n`` threads, restoring the
    previous settings after (why one thread: docs/c1_geometric.md, "Speed")."""
    import torch

    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: without it BLAS keeps its own thread count
        blas: Any = contextlib.nullcontext()
    else:
        blas = threadpool_limits(limits=n, user_api="blas")
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        with blas:
            yield
    finally:
        torch.set_num_threads(before)


def refine_geometric(raw: HumanDemo, config: GeometricConfig | None = None,
                     raw_file_sha256: str | None = None) -> GeometricResult:
    """C1 on a monocular estimate (see the module docstring); a pure function of ``raw``.

    :param raw: the estimate: a task demo with ``hand_pose`` and the task's manipulated object.
    :param config: hyperparameters (the paper's by default) and the ablation ``stages``.
    :param raw_file_sha256: the sha256 of the file ``raw`` was read from, recorded in history.
    :returns: a :class:`GeometricResult`; its ``demo`` has ``source="refined"``, ``contact`` =
        the final per-finger flags and a ``refine_geometric`` history entry (parameters, pivot,
        contact rule and frames, per-stage results and losses, timings).
    :raises ValueError: no hand_pose, no objects, or the manipulated object is missing.
    """
    _check_input(raw)
    # Small tensors: one thread is fastest, and several threads on a busy 2-core machine were
    # measured 20x slower (oversubscription), so the solves run single-threaded.
    with _torch_threads(1):
        return _refine(raw, config or GeometricConfig(), raw_file_sha256)


def _refine(raw: HumanDemo, cfg: GeometricConfig, raw_file_sha256: str | None) -> GeometricResult:
    start = time.perf_counter()
    info: dict[str, Any] = {"config": cfg.as_dict(), "raw_content_hash": raw.content_hash(),
                            "stages": list(cfg.stages)}
    if raw_file_sha256:
        info["raw_file_sha256"] = raw_file_sha256
    timings: dict[str, float] = {}
    if cfg.stages and cfg.consistent_skip:
        t0 = time.perf_counter()
        model = HandObjectModel(raw, cfg.spacing_m)
        verdict = _consistency(model, HandState.of(raw), cfg)
        info["input_consistency"] = verdict
        timings["consistency_s"] = time.perf_counter() - t0
        if verdict["consistent"]:
            flags = np.asarray(verdict.pop("_flags"))
            info.update(scale_pivot=model.pivot, object=raw.object_names[model.object_index])
            info["skipped"] = ("the estimate is already consistent with the object (see "
                               "input_consistency): C1 leaves it unchanged")
            timings["total_s"] = time.perf_counter() - start
            info["timings_s"] = timings
            demo = raw.replace(source="refined", contact=flags).with_history(STAGE_NAME, **info)
            return GeometricResult(demo, flags, flags.any(1), info)
        verdict.pop("_flags")
    if cfg.object_track:  # the tracker's jumps, jitter and sunk rests, before any alignment
        t0 = time.perf_counter()
        raw, info["object_track"] = consolidate_objects(raw)
        timings["object_track_s"] = time.perf_counter() - t0
    model = HandObjectModel(raw, cfg.spacing_m)
    state0 = HandState.of(raw)
    info.update(scale_pivot=model.pivot, object=raw.object_names[model.object_index])
    if not cfg.stages:  # the ablation "w/o C1" (the object track is perception's, kept)
        # the geometry is left as estimated, but the contact flags (which the squeeze phase
        # and C2 need) come from C1's rule on it, as for every other variant
        contact, rule = _detect(model, state0, cfg.contact_rule)
        info["skipped"] = "C1 disabled (stages=()): contact flags only"
        info["contact"] = {"rule": rule.as_dict(), "frames": frame_runs(contact.any(1)),
                           "n_frames": int(contact.any(1).sum())}
        timings["total_s"] = time.perf_counter() - start
        info["timings_s"] = timings
        demo = raw.replace(source="refined", contact=contact).with_history(STAGE_NAME, **info)
        return GeometricResult(demo, contact, contact.any(1), info)

    t0 = time.perf_counter()
    x = np.r_[1.0, np.zeros(51)]
    candidates = [1.0]
    if "global" in cfg.stages:
        _, info["prealign"] = prealign(model, state0, cfg)
        candidates = info["prealign"].pop("ranked_scales")
    # The best pre-alignment scale that yields contacts; if none of the ten best does, the seed
    # thresholds are widened (x2, x3): a large lateral error can keep every pad centimetres away.
    seed_rule = cfg.seed_rule
    for widen in (1.0, 2.0, 3.0):
        seed_rule = dataclasses.replace(cfg.seed_rule, on_m=widen * cfg.seed_rule.on_m,
                                        off_m=widen * cfg.seed_rule.off_m)
        for s0 in candidates[:10]:
            x[0] = s0
            seed = contact_flags(
                pad_distances(model, apply_global(state0, x, model.camera_centre)), seed_rule)
            if seed.any():
                break
        if seed.any():
            break
    if "prealign" in info:
        info["prealign"]["scale_used"] = float(x[0])
    info["seed_contact"] = {"rule": seed_rule.as_dict(), "frames": frame_runs(seed.any(1)),
                            "n_frames": int(seed.any(1).sum())}
    timings["contact_seed_s"] = time.perf_counter() - t0
    state1, contact = state0, seed
    obj_rot, obj_pos = model.obj_rot.numpy(), model.obj_pos.numpy()

    def smooth(state: HandState, flags: np.ndarray) -> HandState:
        return smooth_relative(state, obj_rot, obj_pos, flags.any(1), cfg.smooth_median_frames,
                               cfg.smooth_sigma_frames)

    if "global" in cfg.stages and seed.any():
        t0 = time.perf_counter()
        idx = np.flatnonzero(seed.any(1))
        state0s = smooth(state0, seed)  # the global stage sees the hand without its jitter
        # Several starts: the seed scale and the next-best distinct pre-alignment scales (a
        # hollow or multi-part object, such as a mug, has more than one contact-consistent
        # placement along the rays); the lowest final loss on the same seed frames wins.
        # A solve is *accepted* when it keeps at least as many pads within the pre-alignment
        # band over the whole demo as the pre-alignment did (the count the pre-alignment
        # maximised): a solve that loses them has slid to a placement the rest of the demo
        # disagrees with. Without an accepted solve from the first ``global_starts`` starts, the
        # remaining starts (up to ``global_starts_max``) are tried; without any, the stage is
        # solved again with the scale held at the pre-alignment's.
        starts = [float(x[0])]
        for c in candidates:
            if len(starts) >= cfg.global_starts_max:
                break
            if min(abs(c - v) for v in starts) >= cfg.global_start_spacing:
                starts.append(float(c))
        x_pre = x.copy()
        floor = _pads_in_band(model, state0, x_pre, cfg)
        best, tried = None, []
        for i, s0 in enumerate(starts):
            if i >= cfg.global_starts and best is not None and best[2]:
                break
            xs, gs = global_stage(model, state0s, idx, seed[idx], cfg, np.r_[s0, np.zeros(51)])
            count = _pads_in_band(model, state0, xs, cfg)
            ok = count >= floor
            gs |= {"start_scale": s0, "pads_in_band": count, "accepted": ok}
            tried.append({k: gs[k] for k in ("start_scale", "pads_in_band", "accepted",
                                               "loss_final")})
            if best is None or (ok, -gs["loss_final"]) > (best[2], -best[1]["loss_final"]):
                best = (xs, gs, ok)
        x, g1, ok = best
        if not ok:  # the depth of the pre-alignment, offsets and the rest solved again,
            # warm-started from the rejected solve's offsets and finger offset (measured on
            # hammer: 110 -> 57 iterations, the same result to 0.1 mm of relative error)
            x, g1 = global_stage(model, state0s, idx, seed[idx], cfg,
                                 np.r_[x_pre[0], best[0][1:]], fixed_scale=float(x_pre[0]))
            g1["fallback"] = "no accepted global solve: scale held at the pre-alignment's"
            g1["pads_in_band"] = _pads_in_band(model, state0, x, cfg)
        g1["starts"] = tried
        g1["pads_in_band_prealign"] = floor
        contact, final_rule = _detect(model, apply_global(state0s, x, model.camera_centre),
                                      cfg.contact_rule)
        state1 = apply_global(state0, x, model.camera_centre)
        info["global"] = {"scale": float(x[0]), "dT_m": x[1:4].tolist(), "dR_rad": x[4:7].tolist(),
                          "finger_offset_rad": x[7:52].tolist(),
                          "solve": g1}
        timings["global_s"] = time.perf_counter() - t0
    elif "global" not in cfg.stages:
        contact, final_rule = _detect(model, state0, cfg.contact_rule)
    else:
        final_rule = cfg.contact_rule
    frames = contact.any(1)
    info["contact"] = {"rule": final_rule.as_dict(), "frames": frame_runs(frames),
                       "n_frames": int(frames.sum()),
                       "fingers": {f: frame_runs(contact[:, i]) for i, f in enumerate(FINGERS)}}
    state = state1
    if "local" in cfg.stages and frames.any():
        t0 = time.perf_counter()
        idx = np.flatnonzero(frames)
        smoothed = smooth(state1, contact)
        timings["smooth_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        delta_c, info["local"] = local_stage(model, smoothed, idx, contact[idx], cfg)
        timings["local_s"] = time.perf_counter() - t0
        local = apply_local(_rows(smoothed, idx), delta_c)
        total = increments(state1, frames, idx, local)
        prop = filtered_increments(total, frames, cfg.smooth_median_frames,
                                   cfg.smooth_sigma_frames)
        nearest = nearest_contact(frames)
        state = apply_local(state1, prop[nearest])
        _set_rows(state, idx, local)
        if cfg.smooth_free:  # the approach and retreat lose their per-frame jitter too
            state = smooth_free(state, obj_rot, obj_pos, frames, cfg.free_median_frames,
                                cfg.smooth_sigma_frames)
        info["local"]["smoothing"] = {"median_frames": cfg.smooth_median_frames,
                                      "sigma_frames": cfg.smooth_sigma_frames,
                                      "outside_contact_median_frames":
                                          cfg.free_median_frames if cfg.smooth_free else None}
        info["local"]["propagation"] = ("nearest contact frame (earlier on ties), of the "
                                        "run-filtered increments")
    if cfg.resolve and frames.any():
        t0 = time.perf_counter()
        before = clearance_min(model, state, cfg.table_term)
        bad = np.flatnonzero(before < -cfg.resolve_trigger_m)
        info["resolve"] = {"frames": bad.tolist(), "min_clearance_before_m": float(before.min())}
        solves, rcfg = [], cfg
        for _ in range(1 + cfg.resolve_escalations):
            if not bad.size:
                break
            delta_r, solve = resolve_stage(model, state, bad, contact[bad], rcfg)
            _set_rows(state, bad, apply_local(_rows(state, bad), delta_r))
            solves.append({**solve, "weight": rcfg.resolve_weight, "frames_idx": bad.tolist()})
            # still too deep (a fingertip curled far in prices ~1e-3 against the contact
            # terms): the same pass again on those frames with a 10x stiffer penalty
            bad = bad[clearance_min(model, state, cfg.table_term)[bad] < -cfg.resolve_trigger_m]
            rcfg = dataclasses.replace(rcfg, resolve_weight=10.0 * rcfg.resolve_weight)
        if solves:
            info["resolve"]["solve"] = solves
        after = clearance_min(model, state, cfg.table_term)
        info["resolve"]["min_clearance_after_m"] = float(after.min())
        timings["resolve_s"] = time.perf_counter() - t0
    if not frames.any():
        info["warning"] = "no contact frames found: the hand was not moved by the contact stages"
    timings["total_s"] = time.perf_counter() - start
    info["timings_s"] = timings
    demo = _to_demo(raw, state, contact).with_history(STAGE_NAME, **info)
    return GeometricResult(demo, contact, frames, info)
