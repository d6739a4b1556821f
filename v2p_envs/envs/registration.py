"""Environment ids, registered lazily from one table (no scene is built until ``make``).

``V2P/<Task>-<Hand>-v0``: residual stage of one task (hand + object tracking), residual actions
on the reference replay by default. ``V2P/<Task>-UR5e-XHand-v0``: the residual stage with
the hand on a UR5e arm (``arm``, ``adapter``, ``arm_reference`` kwargs; see
:class:`~v2p_envs.envs.TrackingEnv`). ``V2P/Imitate-<Hand>-v0``: base-imitator stage, hand-only,
all task references of the hand plus ``natural_motions`` (default 16) natural hand motions,
absolute actions. ``gymnasium.make`` kwargs pass through:
``reference`` (variant name, .npz path or RobotDemo), ``action_mode`` ("absolute" /
"residual"), ``base`` and ``residual_scale`` (residual mode), ``eval_mode``, ``render_mode``
and any :class:`~v2p_envs.envs.CoreConfig` field (``randomization=None``, ``lookahead``, ...).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

HAND_ENV_NAMES = {"xhand": "XHand", "allegro": "Allegro", "inspire": "Inspire",
                  "shadow": "Shadow", "arti_mano": "ArtiMano"}
# Task key -> env name. A copy of the task registry's names so that registering (at
# ``import v2p_envs``) does not import trimesh and friends; a test checks they agree.
TASK_ENV_NAMES = {"stack_blocks": "StackBlocks", "pour_cup": "PourCup",
                  "place_orange": "PlaceOrange", "pour_mug": "PourMug", "use_brush": "UseBrush",
                  "hammer": "Hammer", "use_toothbrush": "UseToothbrush",
                  "hold_microphone": "HoldMicrophone"}
# Arm-mounted hands: arm key -> (env name, the hands its metadata has adapters for). A copy of
# arms/<arm>/arm.yaml's ``env_name`` (registering must not read files); a test checks it.
ARM_ENV_NAMES = {"ur5e": ("UR5e", ("xhand",))}
ACTION_MODES = ("absolute", "residual")
# The imitator ids track the eight task references plus this many natural hand motions
# (v2p_envs.pipeline.natural_references): the paper's task data "augmented with a synthesized
# dataset"; ``natural_motions=0`` at make time gives the task references alone.
NATURAL_MOTIONS = 16


def env_table() -> dict[str, dict[str, Any]]:
    """Every registered id -> its default kwargs (8 tasks x 5 hands + 5 imitator ids, then
    8 tasks x the arm-mounted hands: ``V2P/<Task>-UR5e-XHand-v0``)."""
    table = {}
    for hand, hand_name in HAND_ENV_NAMES.items():
        for task, task_name in TASK_ENV_NAMES.items():
            table[f"V2P/{task_name}-{hand_name}-v0"] = {
                "task": task, "hand": hand, "stage": "residual", "action_mode": "residual"}
        table[f"V2P/Imitate-{hand_name}-v0"] = {"task": None, "hand": hand, "stage": "imitator",
                                               "action_mode": "absolute",
                                               "natural_motions": NATURAL_MOTIONS}
    for arm, (arm_name, hands) in ARM_ENV_NAMES.items():
        for hand in hands:
            for task, task_name in TASK_ENV_NAMES.items():
                table[f"V2P/{task_name}-{arm_name}-{HAND_ENV_NAMES[hand]}-v0"] = {
                    "task": task, "hand": hand, "stage": "residual", "action_mode": "residual",
                    "arm": arm}
    return table


def make_env(action_mode: str = "absolute", base: Any = "reference",
             residual_scale: float | dict[str, float] = 0.1, **kwargs: Any) -> gym.Env:
    """Entry point of every id: a TrackingEnv, wrapped in ResidualAction in residual mode."""
    from .tracking_env import TrackingEnv
    from .wrappers import ResidualAction

    if action_mode not in ACTION_MODES:
        raise ValueError(f"unknown action_mode {action_mode!r}; expected one of {ACTION_MODES}")
    env = TrackingEnv(**kwargs)
    if action_mode == "residual":
        env = ResidualAction(env, base=base, scale=residual_scale)
    return env


def register_envs() -> None:
    """Register all ids with gymnasium (idempotent; called by ``import v2p_envs``)."""
    for env_id, kwargs in env_table().items():
        if env_id in gym.registry:
            continue
        gym.register(id=env_id, entry_point="v2p_envs.envs.registration:make_env",
                     kwargs=kwargs, disable_env_checker=False)
