"""Turn the ``reference`` argument of an environment into RobotDemos, with clear errors."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ..demo import RobotDemo
from ..references import DEFAULT_VARIANT, hand_key, load_reference
from ..tasks import TASK_NAMES, get_task


def _one(item: Any, task: str | None, hand: str) -> RobotDemo:
    if isinstance(item, RobotDemo):
        demo = item
    elif isinstance(item, (str, os.PathLike)) and (str(item).endswith(".npz")
                                                   or os.sep in str(item)):
        path = Path(item)
        if not path.is_file():
            raise FileNotFoundError(f"reference file {path} does not exist")
        demo = RobotDemo.load(path)
    elif isinstance(item, str):
        if task is None:
            raise ValueError("a reference variant needs a task")
        demo = load_reference(task, hand, item)
    else:
        raise TypeError(f"reference must be a variant name, an .npz path or a RobotDemo, "
                        f"not {type(item).__name__}")
    if demo.hand != hand:
        raise ValueError(f"reference is for hand {demo.hand!r}, the environment's hand is {hand!r}")
    if task is not None and demo.task != task:
        raise ValueError(f"reference is for task {demo.task!r}, the environment's is {task!r}")
    return demo


def resolve_references(task: str | None, hand: str, reference: Any = DEFAULT_VARIANT
                       ) -> list[RobotDemo]:
    """``task`` given: one reference of that task. ``task=None`` (imitator stage): a variant name
    loads that variant of every task for ``hand``; a list gives the references explicitly."""
    hand = hand_key(hand)
    if task is not None:
        task = get_task(task).name
        if isinstance(reference, (list, tuple)):
            if len(reference) != 1:
                raise ValueError("a task environment tracks exactly one reference")
            reference = reference[0]
        return [_one(reference, task, hand)]
    if isinstance(reference, str) and not reference.endswith(".npz"):
        return [load_reference(t, hand, reference) for t in TASK_NAMES]
    items = reference if isinstance(reference, (list, tuple)) else [reference]
    if not items:
        raise ValueError("the imitator stage needs at least one reference")
    return [_one(item, None, hand) for item in items]
