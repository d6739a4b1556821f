"""C1, the geometric constraint: two-stage hand-object alignment of a monocular estimate.

:func:`refine_geometric` takes a ``HumanDemo`` whose hand and object were estimated
independently from one camera (paper, "Geometric Constraint" and appendix "Geometric & Physical
Constraints") and moves the *hand* onto the *object* (the object track is kept as estimated):

1. **Contact frames** ``F_c`` (:mod:`v2p_envs.refine.contact`): per-finger flags from fingertip
   pad distances with median smoothing and hysteresis, seeded after a contact-free depth
   pre-alignment and re-detected after the global stage.
2. **Global stage**: one depth scale ``s`` and rigid offsets ``dT`` (+-0.05 m per axis) and
   ``dR`` (rotation vector, +-0.1 rad per component) for the whole hand trajectory, minimising
   ``sum_{t in F_c} L_c,t + w_reg (|dT|^2 + |dR|^2 + (s - 1)^2)`` (:mod:`v2p_envs.refine.loss`)
   with scipy's L-BFGS-B (bounds; at most 2000 iterations, tolerance 1e-6). **What the scale
   acts on**: the wrist trajectory, about the camera centre ``C_t`` of each frame (from
   ``camera_extrinsics``, world-from-camera; without extrinsics, the fallback camera of the
   monocular-error model): ``w_t <- C_t + s (w_t - C_t) + dT``. Monocular depth is ambiguous
   along the camera rays, and a hand estimator's depth error moves the hand along its rays
   (``(1 + e) c`` in camera coordinates) without changing its image; scaling about the camera
   centre is the one-parameter correction that keeps the hand's projection. The hand's own size
   (``hand_shape``) and the object are not scaled. ``dR`` turns each frame's hand about its wrist
   in the world frame (``R_t <- exp(dR) R_t``), the form of an estimator's orientation bias.
3. **Local stage**: per contact frame, increments of the finger pose ``dtheta`` (15 x 3, +-0.1
   rad), root orientation ``dr`` and translation ``dt`` (search range 0.2 x the global bounds:
   +-0.02 rad, +-0.01 m), minimising ``sum_t L_c,t + w_sm L_s + w_reg |delta|^2`` (w_sm = w_reg
   = 1; at most 2000 iterations, tolerance 1e-7). ``L_s`` is the squared second difference
   (acceleration x dt^2, metres) of the 21 refined keypoints over consecutive contact frames: the
   true hand moves smoothly, the estimate jitters. All contact frames are one vectorised problem
   (batched FK, torch autograd gradients, one L-BFGS-B call).
4. **Propagation**: a frame outside ``F_c`` takes the increment of its nearest contact frame
   ``t_n = argmin_{i in F_c} |t - i|`` (the earlier one on ties): ``Theta_t = Theta_t^init +
   (Theta_{t_n}^* - Theta_{t_n}^init)``, with ``Theta^init`` the globally aligned estimate.

**Distances.** ``dist(v_f, O)`` is the exact signed distance of the pad to the object's primitives
(:class:`v2p_envs.refine.sdf.PrimitiveSDF`, the same formulas as ``ObjectDef.signed_distance``)
in the object's estimated frame, rather than a nearest point of a point cloud: it is signed (a
point cloud cannot tell penetration from separation), exact, and differentiable. For speed each
solve uses an *active set* (pads, plus collision points within ``active_margin_m`` of the object)
and each point's ``candidates`` nearest primitives; the set is rebuilt and the solve repeated
until the active-set loss equals the exact loss (at most ``max_rounds`` rounds).

``stages`` selects ablations: ``("global", "local")`` (default), ``("global",)``, ``("local",)``,
or ``()``: C1 skipped (the output is the input, with a history entry saying so).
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
from v2p_envs.refine.stages import (
    HandState,
    apply_global,
    apply_local,
    global_stage,
    local_stage,
    pad_distances,
    prealign,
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


@contextlib.contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    """Run torch ops on ``n`` threads, restoring the previous setting after."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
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
    model = HandObjectModel(raw, cfg.spacing_m)
    state0 = HandState.of(raw)
    info: dict[str, Any] = {"config": cfg.as_dict(), "raw_content_hash": raw.content_hash(),
                            "scale_pivot": model.pivot, "object": raw.object_names[
                                model.object_index], "stages": list(cfg.stages)}
    if raw_file_sha256:
        info["raw_file_sha256"] = raw_file_sha256
    if not cfg.stages:  # the ablation "w/o C1"
        contact = np.zeros((raw.n_frames, 5), dtype=bool)
        info["skipped"] = "C1 disabled (stages=())"
        demo = raw.replace(source="refined").with_history(STAGE_NAME, **info)
        return GeometricResult(demo, contact, contact.any(1), info)

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    x = np.array([1.0, 0, 0, 0, 0, 0, 0])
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
    if "global" in cfg.stages and seed.any():
        t0 = time.perf_counter()
        idx = np.flatnonzero(seed.any(1))
        x_pre = x.copy()
        x, g1 = global_stage(model, state0, idx, seed[idx], cfg, x)
        state1 = apply_global(state0, x, model.camera_centre)
        contact, final_rule = _detect(model, state1, cfg.contact_rule)
        if contact.any():  # re-solve on the final contact frames from the seed solution and
            idx = np.flatnonzero(contact.any(1))  # from the pre-alignment; keep the better
            x, g2 = global_stage(model, state0, idx, contact[idx], cfg, x)
            xb, g2b = global_stage(model, state0, idx, contact[idx], cfg, x_pre)
            if g2b["loss_final"] < g2["loss_final"]:
                x, g2 = xb, g2b | {"start": "prealign"}
            state1 = apply_global(state0, x, model.camera_centre)
        else:
            g2 = None
        info["global"] = {"scale": float(x[0]), "dT_m": x[1:4].tolist(), "dR_rad": x[4:7].tolist(),
                          "seed_solve": g1, "final_solve": g2}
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
        delta_c, info["local"] = local_stage(model, state1, idx, contact[idx], cfg)
        delta = np.zeros((raw.n_frames, 51))
        delta[idx] = delta_c
        nearest = nearest_contact(frames)
        delta = delta[nearest]
        info["local"]["propagation"] = "nearest contact frame (earlier on ties)"
        state = apply_local(state1, delta)
        timings["local_s"] = time.perf_counter() - t0
    if not frames.any():
        info["warning"] = "no contact frames found: the hand was not moved by the contact stages"
    timings["total_s"] = time.perf_counter() - start
    info["timings_s"] = timings
    demo = _to_demo(raw, state, contact).with_history(STAGE_NAME, **info)
    return GeometricResult(demo, contact, frames, info)
