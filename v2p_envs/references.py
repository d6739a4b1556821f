"""Robot references for the environments: where they live, their variants, how to load them.

A reference is a :class:`~v2p_envs.demo.RobotDemo` in ``trajectories/<task>/``:

* ``<hand>.npz`` (variant ``full``, what the environments load by default,
  :data:`DEFAULT_VARIANT`): the paper's chain on the monocular estimate: human_raw -> C1
  (object-track consolidation, then the geometric refinement) -> retarget -> C2 (rigid holds,
  squeeze phase, stability repair);
* ``<hand>_gt.npz`` (``gt``): the ground-truth human demo
  retargeted, with the squeeze phase and C2 (table clearance + stability repair);
  ``<hand>_gt_no_c2.npz`` (``gt_no_c2``): the same without C2 (its ablation);
* ablations (the paper's, on XHand): ``<hand>_no_c1.npz`` (raw -> retarget -> C2),
  ``<hand>_no_c2.npz`` (raw -> C1 -> retarget), ``<hand>_raw.npz`` (raw -> retarget); the
  object tracks are consolidated in all of them (it stands for the tracker fusion, perception);
* ``<hand>_perceived.npz`` (``perceived``): the ``full`` chain on the demo perceived from the
  task's rendered video (``human_perceived.npz``, :mod:`v2p_envs.synth.perceived`) instead of
  the error model's estimate; shipped only where it was measured (trajectories/README.md).

How each variant is built: :mod:`v2p_envs.pipeline`. This module only names and loads them,
so the environments (which load references and never build one) do not import the stages.
"""

from __future__ import annotations

from pathlib import Path

from .demo import RobotDemo
from .hands import HAND_NAMES, UnknownHandError
from .paths import data_dir
from .tasks import get_task

VARIANTS = ("full", "gt", "gt_no_c2", "no_c1", "no_c2", "raw", "perceived")
# the environments' reference: the paper's chain, video estimate -> C1 -> retarget -> C2
DEFAULT_VARIANT = "full"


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


def reference_path(task: str, hand: str, variant: str = DEFAULT_VARIANT,
                   root: Path | None = None) -> Path:
    """``<root>/<task>/<hand>[_<variant>].npz`` (root: the shipped trajectories folder)."""
    root = Path(root) if root is not None else data_dir("trajectories")
    suffix = "" if variant == "full" else f"_{variant}"
    return root / get_task(task).name / f"{hand_key(hand)}{suffix}.npz"


def load_reference(task: str, hand: str, variant: str = DEFAULT_VARIANT, root: Path | None = None
                   ) -> RobotDemo:
    """Load a shipped reference; a missing file is a :class:`MissingReferenceError`."""
    path = reference_path(task, hand, variant, root)
    if not path.is_file():
        raise MissingReferenceError(
            f"no {variant!r} reference for task {get_task(task).name!r} and hand "
            f"{hand_key(hand)!r}: {path} does not exist (make it with `v2p build --task "
            f"{get_task(task).name} --hand {hand_key(hand)} --variant {variant}`)"
            if variant in VARIANTS else
            f"unknown reference variant {variant!r} ({path} does not exist): expected one of "
            f"{', '.join(VARIANTS)} (`v2p build --task {get_task(task).name} --hand "
            f"{hand_key(hand)} --variant V` makes variant V)")
    return RobotDemo.load(path)
