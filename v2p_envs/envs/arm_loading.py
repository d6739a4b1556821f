"""The arm-hand reference of an arm environment: a file from ``v2p arm``, or solved at make time.

``arm_reference=None`` solves the arm IK (:func:`~v2p_envs.arm_retarget.retarget_to_arm`,
2-3 s a reference) once per process and reference (keyed by the reference's content hash, the
arm and the adapter), so every copy and every ``make`` of one id tracks the same arm trajectory
as ``v2p arm`` writes for it (the IK is deterministic). An ``.npz`` path or an
:class:`~v2p_envs.arm_demo.ArmHandDemo` is used as given (checked against the reference).
"""

from __future__ import annotations

import os
from typing import Any

from ..arm_demo import ArmHandDemo
from ..arms import ArmHandModel
from ..demo import RobotDemo

_SOLVED: dict[tuple[str, str, str, str], ArmHandDemo] = {}


def solved_arm_reference(demo: RobotDemo, arm_hand: ArmHandModel) -> ArmHandDemo:
    """``demo`` carried by ``arm_hand`` (the IK's result, cached in the process)."""
    from ..arm_retarget import retarget_to_arm

    key = (demo.content_hash(), arm_hand.arm.name, arm_hand.adapter, arm_hand.side)
    if key not in _SOLVED:
        _SOLVED[key] = retarget_to_arm(demo, arm_hand)[0]
    return _SOLVED[key]


def resolve_arm_reference(demo: RobotDemo, arm_hand: ArmHandModel,
                          arm_reference: Any = None) -> ArmHandDemo:
    """The environment's ``arm_reference`` argument -> the ArmHandDemo realising ``demo``
    (the scene checks that it matches)."""
    if arm_reference is None:
        return solved_arm_reference(demo, arm_hand)
    if isinstance(arm_reference, ArmHandDemo):
        return arm_reference
    if isinstance(arm_reference, (str, os.PathLike)):
        if not os.path.isfile(arm_reference):
            raise FileNotFoundError(f"arm-hand reference file {arm_reference} does not exist "
                                    "(write it with `v2p arm`)")
        return ArmHandDemo.load(arm_reference)
    raise TypeError(f"arm_reference must be None, an .npz path or an ArmHandDemo, not "
                    f"{type(arm_reference).__name__}")
