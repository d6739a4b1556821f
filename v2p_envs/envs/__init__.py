"""Gymnasium environments: reference tracking for the base imitator and the residual policy.

Names load on first use (``import v2p_envs`` registers the ids without importing MuJoCo).
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "CoreConfig": ".core", "TrackingCore": ".core", "Randomization": ".randomize",
    "Curriculum": ".termination", "TrackingEnv": ".tracking_env",
    "TrackingVectorEnv": ".vector_env", "make_env": ".registration",
    "env_table": ".registration", "ResidualAction": ".wrappers", "SB3Base": ".wrappers",
}
__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
