"""The chains that build the robot references (variants: :mod:`v2p_envs.references`).

* ``full``: human_raw -> C1 (object-track consolidation, then the geometric refinement) ->
  retarget + squeeze -> C2 (rigid holds, stability repair, squeeze adaptation);
* ``gt``: human_gt -> retarget + squeeze -> C2; ``gt_no_c2``: without C2;
* the paper's ablations on the estimate: ``no_c1`` (raw -> contact detection -> retarget +
  squeeze -> C2), ``no_c2`` (raw -> C1 -> retarget), ``raw`` (raw -> retarget). The object tracks
  are consolidated in all of them (that stands for perception's tracker fusion).
* ``perceived``: the ``full`` chain on ``human_perceived.npz``, the demo perceived from the task's
  rendered video (:func:`v2p_envs.synth.perceived.perceive_task`; ``v2p build`` makes it when
  missing).
* ``natural``: hand-only references from natural hand motions, the imitator's augmentation
  (:func:`natural_references`).

``qpos`` is the kinematic retarget (fingertips on the object's surface); with the squeeze phase,
``target_qpos`` is the retarget of the same demo with the contact fingertips pressed
:data:`~v2p_envs.squeeze.SQUEEZE_DEPTH_M` into the object (:mod:`v2p_envs.squeeze`).
Contact comes from the demo's flags: GT's, or C1's contact rule on the estimate
(:func:`v2p_envs.refine.contact.detect_contacts`, also when C1's optimisation is skipped).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from .demo import HumanDemo, RobotDemo
from .paths import data_dir
from .references import VARIANTS, hand_key, reference_path
from .squeeze import SQUEEZE_DEPTH_M, squeezed
from .tasks import get_task

_USES = {"full": (True, True), "no_c1": (False, True), "no_c2": (True, False),
         "raw": (False, False), "perceived": (True, True)}  # variant -> (C1, C2) on the estimate
PERCEIVED_DEMO = "human_perceived.npz"


def _source(root: Path, task: str, variant: str) -> HumanDemo:
    """The human demo a variant starts from."""
    if variant in ("gt", "gt_no_c2"):
        return HumanDemo.load(root / task / "human_gt.npz")
    if variant != "perceived":
        return HumanDemo.load(root / task / "human_raw.npz")
    path = root / task / PERCEIVED_DEMO
    if not path.is_file():
        raise FileNotFoundError(
            f"no perceived demo {path}: `v2p build --task {task} --variant perceived` perceives "
            "the task's rendered video first (v2p_envs.synth.perceived.perceive_task)")
    return HumanDemo.load(path)


def retarget_reference(human: HumanDemo, hand: str, squeeze: bool = True) -> RobotDemo:
    """Retarget ``human`` to ``hand``: kinematic qpos, plus (``squeeze``) the PD targets of the
    same demo with its contact fingertips pressed ``SQUEEZE_DEPTH_M[hand]`` into the object."""
    from .retarget import Retargeter

    key = hand_key(hand)
    robot = Retargeter(key, side=human.side)(human)
    if not squeeze or human.contact is None:
        return robot
    depth = SQUEEZE_DEPTH_M
    target = Retargeter(key, side=human.side)(squeezed(human, depth))
    return robot.replace(target_qpos=target.qpos).with_history("squeeze_phase", depth_m=depth)


def gt_reference(human: HumanDemo, hand: str, c2: bool = True) -> RobotDemo:
    """Retarget a ground-truth human demo to ``hand``: kinematic qpos + squeezed PD targets,
    then (``c2``) the physical refinement."""
    robot = retarget_reference(human, hand)
    if c2:
        from .refine.physical import refine_physical

        robot = refine_physical(robot)
    return robot.with_history("reference", variant="gt" if c2 else "gt_no_c2")


def estimate_reference(raw: HumanDemo, hand: str, variant: str,
                       refined: HumanDemo | None = None) -> RobotDemo:
    """An estimate-based variant (``full``, ``no_c1``, ``no_c2``, ``raw``) of ``raw``.
    ``refined``: C1's output for ``raw`` if already computed (it is a pure function of raw)."""
    from .refine.geometric import refine_geometric

    if variant not in _USES:
        raise ValueError(f"unknown estimate variant {variant!r}; expected one of {sorted(_USES)}")
    use_c1, use_c2 = _USES[variant]
    if use_c1:
        human = refined if refined is not None else refine_geometric(raw).demo
    else:  # contact flags by C1's rule on the unrefined estimate, geometry untouched
        from .refine.config import GeometricConfig

        human = refine_geometric(raw, GeometricConfig(stages=())).demo
    robot = retarget_reference(human, hand, squeeze=use_c2)
    if use_c2:
        from .refine.physical import refine_physical

        robot = refine_physical(robot)
    return robot.with_history("reference", variant=variant)


NATURAL_FRAMES = 240  # 8 s at 30 fps per natural motion, about a task demo's length


NATURAL_YAWS_RAD = (0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi)
NATURAL_TIP_CLEARANCE_M = 0.02  # lowest fingertip this far above the table


def _placed(human: HumanDemo, yaw: float) -> HumanDemo:
    """``human`` turned by ``yaw`` about the vertical through its first wrist position and
    raised so that its lowest fingertip keeps :data:`NATURAL_TIP_CLEARANCE_M` off the table."""
    from .human import TIP_INDICES
    from .rotations import matrix_to_quat, quat_to_matrix

    c, s = np.cos(yaw), np.sin(yaw)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    centre = np.asarray(human.wrist_pos)[0]
    kp = (np.asarray(human.keypoints) - centre) @ turn.T + centre
    pos = (np.asarray(human.wrist_pos) - centre) @ turn.T + centre
    lift = max(0.0, NATURAL_TIP_CLEARANCE_M - float(kp[:, list(TIP_INDICES), 2].min()))
    kp[..., 2] += lift
    pos[:, 2] += lift
    rot = turn @ np.asarray(quat_to_matrix(np.asarray(human.wrist_quat)))
    return human.replace(keypoints=kp, wrist_pos=pos, wrist_quat=matrix_to_quat(rot))


def _gimbal_margin(robot: RobotDemo) -> float:
    """Smallest |cos| of the middle wrist hinge (intrinsic X-Y-Z Euler, singular at +-pi/2):
    the floating wrist's hinges cannot follow a rotation through that singularity."""
    return float(np.abs(np.cos(np.asarray(robot.qpos)[:, 4])).min())


@functools.lru_cache(maxsize=8)
def _natural_references(hand: str, count: int, seed: int, n_frames: int
                        ) -> tuple[RobotDemo, ...]:
    from .hand_motion import random_hand_motion
    from .retarget import Retargeter

    rng = np.random.default_rng(seed)
    retarget = Retargeter(hand)
    humans = [random_hand_motion(n_frames, 30.0, rng=rng, kind="grasp" if k % 2 else "free")
              for k in range(count)]
    if not humans:
        return ()
    # one heading per hand: the one whose first motion stays furthest from the wrist hinges'
    # singularity (the motions' palm-down pose sits on it for some hands' wrist frames)
    yaw = max(NATURAL_YAWS_RAD, key=lambda y: _gimbal_margin(retarget(_placed(humans[0], y))))
    out = []
    for k, human in enumerate(humans):
        kind = "grasp" if k % 2 else "free"
        robot = retarget(_placed(human, yaw)).with_history(
            "reference", variant=f"natural_{kind}", seed=seed, index=k, yaw_rad=yaw)
        out.append(robot)
    return tuple(out)


def natural_references(hand: str, count: int, seed: int = 0,
                       n_frames: int = NATURAL_FRAMES) -> list[RobotDemo]:
    """``count`` hand-only references of ``hand`` from natural human hand motions
    (:func:`v2p_envs.hand_motion.random_hand_motion`, alternately ``free`` and ``grasp``, one
    generator seeded with ``seed``), retargeted without a squeeze (no object). The imitator's
    augmentation data (the paper's "synthesized dataset" beside the task demos): a pure function
    of its arguments, cached per process (~0.4 s per motion)."""
    if count < 0 or n_frames < 2:
        raise ValueError(f"natural references: need count >= 0 and n_frames >= 2, got {count}, "
                         f"{n_frames}")
    return list(_natural_references(hand_key(hand), int(count), int(seed), int(n_frames)))


def default_plan(tasks: list[str], hands: list[str]) -> list[tuple[str, str, str]]:
    """What ``v2p build --variant paper`` makes: ``full``, ``gt`` and ``gt_no_c2`` for every
    pair, plus the paper's ablation variants (no C1, no C2, neither) for XHand."""
    plan = []
    for task in tasks:
        for hand in hands:
            plan += [(task, hand, "full"), (task, hand, "gt"), (task, hand, "gt_no_c2")]
            if hand == "xhand":
                plan += [(task, hand, v) for v in ("no_c1", "no_c2", "raw")]
    return plan


def _up_to_date(path: Path, source_hash: str, variant: str,
                refined_hash: str | None = None) -> bool:
    """The file at ``path`` is ``variant`` made from the human demo ``source_hash`` (and, for
    the C1 variants, from the refined demo ``refined_hash``: a changed C1 rebuilds them)."""
    if not path.is_file():
        return False
    try:
        existing = RobotDemo.load(path)
    except ValueError:
        return False  # unreadable or invalid: rebuild it
    variants = [h.get("variant") for h in existing.history if h.get("stage") == "reference"]
    root_hash = existing.quality.get("source_demo_root", existing.source_demo)
    if refined_hash is not None and existing.quality.get("source_refined") != refined_hash:
        return False
    return root_hash == source_hash and variants[-1:] == [variant]


def build_references(plan: list[tuple[str, str, str]], root: Path | None = None,
                     force: bool = False, progress: bool = True) -> list[Path]:
    """Write every (task, hand, variant) of ``plan``; finished, up-to-date files are skipped
    (resumable: a reference is a pure function of its human demo), each write is atomic."""
    from tqdm.auto import tqdm

    root = Path(root) if root is not None else data_dir("trajectories")
    written, refined = [], {}
    for task, hand, variant in tqdm(plan, desc="references", disable=not progress):
        task, hand = get_task(task).name, hand_key(hand)
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; expected one of {VARIANTS}")
        gt = variant in ("gt", "gt_no_c2")
        human = _source(root, task, variant)
        path = reference_path(task, hand, variant, root)
        uses_c1 = not gt and _USES[variant][0]
        key = (task, variant == "perceived")  # C1 of the estimate or of the perceived demo
        if uses_c1 and key not in refined:  # the shipped file when current, else C1 now
            refined[key] = _refined_for(human, root / task / "human_refined.npz")
        # the data hash: re-running C1 rewrites its timings, not its result
        refined_hash = refined[key].data_hash() if uses_c1 else None
        if not force and _up_to_date(path, human.content_hash(), variant, refined_hash):
            continue
        if gt:
            robot = gt_reference(human, hand, c2=variant == "gt")
        else:
            robot = estimate_reference(human, hand, variant, refined.get(key))
        quality = {**robot.quality, "source_demo_root": human.content_hash()}
        if refined_hash is not None:
            quality["source_refined"] = refined_hash
        robot = robot.replace(quality=quality)
        written.append(robot.save(path))
    return written


def _refined_for(raw: HumanDemo, shipped: Path) -> HumanDemo:
    """C1's output for ``raw``: the shipped file when it was made from this raw, else computed."""
    from .refine.geometric import refine_geometric

    if shipped.is_file():
        demo = HumanDemo.load(shipped)
        sources = [h.get("raw_content_hash") for h in demo.history]
        if raw.content_hash() in sources:
            return demo
    return refine_geometric(raw).demo
