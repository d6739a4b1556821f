"""Ground-truth bimanual demonstrations: a synthesized grasp per hand carried along the script.

Each hand is built as a right hand: the left hand's world is mirrored in x (``M = diag(-1, 1,
1)``: object poses ``M T M``, its grasp site and approach mirrored), its grasp synthesized and its
closure path made collision-free there by the single-hand tools (:mod:`~v2p_envs.synth.grasp`:
the grasp model is a right hand), and the result mirrored back (wrist ``M R M``, ``M t``, MANO
pose by :func:`~v2p_envs.human.mirror_hand_pose`). The mirrored objects are the real ones
because every bimanual object is symmetric in its own x. Hand timing follows the hand states of
:mod:`~v2p_envs.synth.bimanual_motion` with the single-hand timeline's rules
(:mod:`~v2p_envs.synth.gt_demo`): closure in ``GRASP_S`` with the wrist leading, a squeeze hold,
rigid holding, release by the closure played backwards. Objects resting near a hand's object at
its grasp are obstacles of its grasp (the jar under the lid). :func:`feasibility` retargets both
hands to Arti-MANO (tips squeezed where in contact) and replays them together.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..bimanual import BimanualDemo
from ..bimanual_tasks import BimanualTaskSpec, get_bimanual_task
from ..demo import HumanDemo
from ..human import FINGERS, HumanHand, mirror_hand_pose
from ..squeeze import SQUEEZE_DEPTH_M, min_jerk, squeezed
from .bimanual_motion import BimanualPath, bimanual_path
from .gt_demo import WRIST_LEAD, SynthConfig, _blend, _rel_pose
from .task_motion import GRASP_S

_M = np.diag([-1.0, 1.0, 1.0, 1.0])
OBSTACLE_RADIUS_M = 0.15  # objects this close to a hand's object at its grasp are obstacles


def _mats(pose: np.ndarray) -> np.ndarray:
    """(T, 7) pos + wxyz -> (T, 4, 4)."""
    out = np.tile(np.eye(4), (len(pose), 1, 1))
    out[:, :3, :3] = Rotation.from_quat(pose[:, [4, 5, 6, 3]]).as_matrix()
    out[:, :3, 3] = pose[:, :3]
    return out


def _segments(states: tuple[str, ...], name: str) -> list[np.ndarray]:
    """Frame index runs where ``states`` equals ``name``."""
    idx = np.flatnonzero(np.array(states) == name)
    return np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if len(idx) else []


def _grasp(spec: BimanualTaskSpec, side: str, world: np.ndarray, at: int,
           rng: np.random.Generator) -> Any:
    """The hand's grasp in its (right-hand) world ``world`` (T, n_obj, 4, 4) at frame ``at``."""
    from .grasp import synthesize_grasp

    role = spec.role(side)
    names = [o.name for o in spec.objects]
    k = names.index(role.object)
    tf = world[at, k]
    flip = np.diag([-1.0, 1.0, 1.0]) if side == "left" else np.eye(3)
    obstacles = tuple(
        (spec.objects[j].object_name, np.linalg.inv(tf) @ world[at, j])
        for j in range(len(names))
        if j != k and np.linalg.norm(world[at, j, :3, 3] - tf[:3, 3]) < OBSTACLE_RADIUS_M)
    site = None
    if role.site is not None:
        pos, axis, parts = role.site
        site = (tuple(flip @ pos), None if axis is None else tuple(flip @ axis), parts)
    approach = tf[:3, :3].T @ (flip @ np.asarray(role.approach_dir))
    obj = spec.objects[k].object_name
    return synthesize_grasp(obj, role.grasp_type, rng, approach, world_from_object=tf,
                            contact_fingers=role.contact_fingers, envelop=role.envelop,
                            thumb_on_rim=role.thumb_on_rim, wrap=role.wrap, obstacles=obstacles,
                            site=site)


def _hand_motion(path: BimanualPath, side: str, obj_world: np.ndarray, grasp: Any,
                 far_m: float, release_lag: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wrist (T, 4, 4), MANO pose (T, 15, 3) and contact (T, 5) of one (right-modelled) hand
    whose object moves along ``obj_world`` (T, 4, 4)."""
    from ..hand_geometry import hinges_to_pose
    from .grasp import closure_path, pregrasp

    states = path.state[side]
    pre = pregrasp(grasp)
    g_rel = _rel_pose(np.asarray(grasp.wrist_rot), np.asarray(grasp.wrist_pos))
    p_rel = _rel_pose(np.asarray(pre.wrist_rot), np.asarray(pre.wrist_pos))
    back = p_rel[:3, 3] - g_rel[:3, 3]
    far_rel = p_rel.copy()
    far_rel[:3, 3] += far_m * back / max(np.linalg.norm(back), 1e-9)
    q_pre, q_grasp = np.asarray(pre.hinges), np.asarray(grasp.hinges)
    theta_p, theta_g = np.asarray(pre.hand_pose), np.asarray(grasp.hand_pose)
    n = len(states)
    rel, theta = np.tile(far_rel, (n, 1, 1)), np.tile(theta_p, (n, 1, 1))
    contact = np.zeros((n, 5), dtype=bool)
    held = np.isin(np.array(states), ("hold",))
    # before the first closure the hand waits at the object's pose of that closure; after a
    # release, at the object's pose where it let go
    close_runs, release_runs = _segments(states, "close"), _segments(states, "release")
    anchor = obj_world.copy()
    first_close = close_runs[0][0]
    anchor[:first_close] = obj_world[first_close]
    for run in release_runs:
        after = np.arange(run[0], n)
        later = [r[0] for r in close_runs if r[0] > run[0]]
        after = after[after < (later[0] if later else n)]
        anchor[after] = obj_world[run[0]]
    for run in _segments(states, "approach"):
        s = min_jerk((np.arange(len(run)) + 1) / len(run))
        rel[run] = _blend(far_rel, p_rel, s)
    for run in close_runs:
        progress = np.clip((path.elapsed_s[run] + 1.0 / _fps(path)) / GRASP_S, 0.0, 1.0)
        s_f = min_jerk(progress)
        rel[run] = _blend(p_rel, g_rel, min_jerk(np.clip(progress / WRIST_LEAD, 0.0, 1.0)))
        moving = progress < 1.0
        q = closure_path(grasp, rel[run[moving]], q_pre + s_f[moving, None] * (q_grasp - q_pre),
                         s_f[moving], before=q_pre, after=q_grasp)
        theta[run[moving]] = hinges_to_pose(q)
        theta[run[~moving]] = theta_g
        held[run[~moving]] = True
    rel[held], theta[held] = g_rel, theta_g
    for run in release_runs:
        tau = (np.arange(len(run)) + 1) / len(run)
        first = tau <= 0.5
        progress = 1.0 - 2.0 * tau[first]
        s_f = min_jerk(progress)
        lag = release_lag
        rel[run[first]] = _blend(p_rel, g_rel, min_jerk(np.clip(progress / (1.0 - lag), 0, 1)))
        q = closure_path(grasp, rel[run[first]], q_pre + s_f[:, None] * (q_grasp - q_pre), s_f,
                         before=q_grasp, after=q_pre)
        theta[run[first]] = hinges_to_pose(q)
        rel[run[~first]] = _blend(p_rel, far_rel, min_jerk(2.0 * tau[~first] - 1.0))
    for finger in grasp.contact_fingers:
        contact[held, FINGERS.index(finger)] = True
    return anchor @ rel, theta, contact


def _fps(path: BimanualPath) -> float:
    return 1.0 / float(path.times_s[1] - path.times_s[0])


def build_bimanual_gt(task: str, rng: np.random.Generator,
                      config: SynthConfig | None = None) -> BimanualDemo[HumanDemo]:
    """The GT pair of ``task``: one grasp per hand (seeded by ``rng``) + the scripted motion."""
    cfg = config or SynthConfig()
    spec = get_bimanual_task(task)
    path = bimanual_path(spec, cfg.fps)
    names = path.object_names
    real = np.stack([_mats(path.pose[:, j]) for j in range(len(names))], axis=1)  # (T, n, 4, 4)
    blocks = []
    for side in ("right", "left"):
        world = _M @ real @ _M if side == "left" else real
        k = names.index(spec.role(side).object)
        at = _segments(path.state[side], "close")[0][0]
        start = time.perf_counter()
        grasp = _grasp(spec, side, world, at, rng)
        wrist, theta, contact = _hand_motion(path, side, world[:, k], grasp, cfg.far_distance_m,
                                             spec.role(side).release_lag)
        if side == "left":
            wrist, theta = _M @ wrist @ _M, mirror_hand_pose(theta)
        keypoints = HumanHand(side, use_env=False).forward(theta, wrist_rot=wrist[:, :3, :3],
                                                           wrist_pos=wrist[:, :3, 3])
        xyzw = Rotation.from_matrix(wrist[:, :3, :3]).as_quat()
        blocks.append(HumanDemo(
            task=f"{spec.name}/{side}", fps=cfg.fps, wrist_pos=wrist[:, :3, 3],
            wrist_quat=xyzw[:, [3, 0, 1, 2]], keypoints=keypoints, hand_pose=theta,
            object_names=names, object_pose=path.pose, side=side, source="synthetic-gt",
            contact=contact,
            history=({"stage": "synth_gt", "task": spec.name, "side": side,
                      "grasp_type": spec.role(side).grasp_type,
                      "contact_fingers": list(grasp.contact_fingers),
                      "grasp_max_penetration_mm": float(grasp.max_penetration_mm),
                      "grasp_time_s": round(time.perf_counter() - start, 2),
                      "config": {"fps": cfg.fps, "far_distance_m": cfg.far_distance_m}},)))
    return BimanualDemo(*blocks)


def feasibility(gt: BimanualDemo[HumanDemo], squeeze_m: float = SQUEEZE_DEPTH_M,
                config: Any = None) -> dict[str, Any]:
    """Retarget both hands of ``gt`` to Arti-MANO (contact tips squeezed ``squeeze_m``) and
    replay them together against ``gt``'s object paths; the replay summary plus tip errors."""
    from ..retarget import retarget_bimanual
    from ..sim.bimanual_replay import replay_bimanual

    target = BimanualDemo(*(squeezed(gt.hand(s), squeeze_m) for s in ("right", "left")))
    pair = retarget_bimanual(target, "arti_mano")
    out = replay_bimanual(pair, config, object_reference=gt.object_pose).summary()
    out["retarget_tip_error_mean_mm"] = {
        s: pair.hand(s).quality["retarget"]["tip_error_mean_mm"] for s in ("right", "left")}
    return out
