"""v2p-envs: dexterous robot-hand skills from monocular human videos (V2P-Manip).

Importing the package stays cheap: submodules (mujoco, torch, trimesh) load on first use.
"""

from __future__ import annotations

__version__ = "0.1.0"
__all__ = ["__version__"]


def _register() -> None:
    # `gymnasium.make("V2P/...")` works after `import v2p_envs` (rl-zoo3's --gym-packages), or
    # without it as `gymnasium.make("v2p_envs:V2P/...")`. No `gymnasium.envs` entry point: the
    # plugin loader that read it was removed in gymnasium 1.0 (1.4.0's registration.py has
    # none, and gymnasium-robotics 1.4.2 declares none), so registering on import is the way.
    try:
        from .envs.registration import register_envs
    except ImportError:  # gymnasium missing: the data tools still work
        return
    register_envs()


_register()
