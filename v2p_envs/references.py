"""Robot references for the environments: where they live and how the GT ones are made.

A reference is a :class:`~v2p_envs.demo.RobotDemo` in ``trajectories/<task>/<hand>_<variant>.npz``.
Variant ``gt`` is the ground-truth human demo retargeted to the hand: ``qpos`` is the kinematic
retarget (fingertips on the object's surface), ``target_qpos`` the retarget of the same demo with
the contact fingertips pressed ``SQUEEZE_M`` into the object (the paper's squeeze phase: a PD
finger stops at the surface and presses with almost no force unless its target lies inside).
The refined variants (raw -> C1 -> retarget -> C2) are written by the refinement stages.
"""

from __future__ import annotations

from pathlib import Path

from .demo import HumanDemo, RobotDemo
from .hands import HAND_NAMES, UnknownHandError
from .paths import data_dir
from .tasks import TASK_NAMES, get_task

VARIANTS = ("gt",)


class MissingReferenceError(FileNotFoundError):
    """A reference file the caller asked for does not exist (build it with ``v2p build``)."""


def hand_key(hand: str) -> str:
    """Accept a hand key (``xhand``) or env name (``XHand``, ``ArtiMano``) -> key."""
    from .hands import load_hand

    low = hand.lower().replace("-", "_")
    for key in HAND_NAMES:
        if low in (key, key.replace("_", "")):
            return key
    for key in HAND_NAMES:
        if load_hand(key).metadata.get("env_name", "").lower() == low:
            return key
    raise UnknownHandError(f"unknown hand {hand!r}; known: {', '.join(HAND_NAMES)}")


def reference_path(task: str, hand: str, variant: str = "gt", root: Path | None = None) -> Path:
    """``<root>/<task>/<hand>_<variant>.npz`` (root: the shipped trajectories folder)."""
    root = Path(root) if root is not None else data_dir("trajectories")
    return root / get_task(task).name / f"{hand_key(hand)}_{variant}.npz"


def load_reference(task: str, hand: str, variant: str = "gt", root: Path | None = None
                   ) -> RobotDemo:
    """Load a shipped reference; a missing file is a :class:`MissingReferenceError`."""
    path = reference_path(task, hand, variant, root)
    if not path.is_file():
        raise MissingReferenceError(
            f"no {variant!r} reference for task {get_task(task).name!r} and hand "
            f"{hand_key(hand)!r}: {path} does not exist (make it with `v2p build --task "
            f"{get_task(task).name} --hand {hand_key(hand)}`)")
    return RobotDemo.load(path)


def gt_reference(human: HumanDemo, hand: str) -> RobotDemo:
    """Retarget a ground-truth human demo to ``hand``: kinematic qpos + squeezed PD targets."""
    from .retarget import Retargeter
    from .synth.build import SQUEEZE_M, squeezed

    retargeter = Retargeter(hand_key(hand), side=human.side)
    robot = retargeter(human)
    target = Retargeter(hand_key(hand), side=human.side)(squeezed(human, SQUEEZE_M))
    return robot.replace(target_qpos=target.qpos).with_history(
        "reference", variant="gt", squeeze_m=SQUEEZE_M)


def build_gt_references(tasks: list[str] | None = None, hands: list[str] | None = None,
                        root: Path | None = None, force: bool = False,
                        progress: bool = True) -> list[Path]:
    """Write ``<task>/<hand>_gt.npz`` for every pair (skipping existing files unless ``force``)."""
    from tqdm.auto import tqdm

    root = Path(root) if root is not None else data_dir("trajectories")
    tasks = [get_task(t).name for t in (tasks or TASK_NAMES)]
    hands = [hand_key(h) for h in (hands or HAND_NAMES)]
    written = []
    pairs = [(t, h) for t in tasks for h in hands]
    for task, hand in tqdm(pairs, desc="gt references", disable=not progress):
        path = reference_path(task, hand, "gt", root)
        human_path = root / task / "human_gt.npz"
        if path.is_file() and not force:
            existing = RobotDemo.load(path)
            if existing.source_demo == HumanDemo.load(human_path).content_hash():
                continue
        written.append(gt_reference(HumanDemo.load(human_path), hand).save(path))
    return written
