"""Arm-mounted hand scenes: the room and task objects of :mod:`.scene` with an arm whose flange
carries the hand (:class:`~v2p_envs.arms.ArmHandModel`) instead of a floating wrist.

:func:`base_pose` is the per-task placement rule of the arm's base, computed from the reference
(not tuned per task): the base stands ``base_distance_m`` behind the centre of the reference's
wrist path, in the horizontal direction the hand's forearm points to on average (so the arm
comes from where the human's arm came from), on the table-top plane (z = ``base_height_m``), its
yaw turned so the arm's zero-angle reach direction (base -x for a UR) points at that centre.
A pedestal column under the base shows where it stands when that is beside the table.
:func:`build_arm_scene` assembles the scene spec; names are prefixed ``arm/`` and ``hand/``.
World frame: z up, table top at z = 0. Environments can load the same scene later.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ..arms import ArmHandModel
from ..demo import RobotDemo
from ..rotations import quat_to_matrix
from .floating_base import wrist_pose_from_qpos
from .scene import SceneConfig, SceneInfo, _exclude_hand_pairs, room_spec


@dataclass(frozen=True)
class ArmSceneConfig:
    """Placement of the arm base (metres). One rule for every task; see the module docstring."""

    base_distance_m: float = 0.45
    base_height_m: float = 0.0  # base mounting plane above the table top
    pedestal_radius_m: float = 0.09

    def __post_init__(self) -> None:
        if not (np.isfinite(self.base_distance_m) and self.base_distance_m > 0):
            raise ValueError(f"base_distance_m: expected a positive distance, got "
                             f"{self.base_distance_m!r}")
        if not np.isfinite(self.base_height_m):
            raise ValueError(f"base_height_m: expected a finite height, got "
                             f"{self.base_height_m!r}")


def forearm_axis(arm_hand: ArmHandModel) -> np.ndarray:
    """Unit vector in the hand root frame from the fingertips' centroid (neutral pose) to the
    root origin: the direction the forearm continues in, whatever the hand's frame convention."""
    model = arm_hand.hand.compile()
    data = mujoco.MjData(model)
    adr = [model.jnt_qposadr[model.joint(j).id] for j in arm_hand.hand.joint_names]
    data.qpos[adr] = arm_hand.hand.neutral_qpos
    mujoco.mj_forward(model, data)
    root = model.body(arm_hand.hand.root_body).id
    tips = np.array([data.site(s).xpos for s in arm_hand.hand.tip_sites.values()])
    rot = data.xmat[root].reshape(3, 3)
    axis = rot.T @ (data.xpos[root] - tips.mean(axis=0))
    return axis / np.linalg.norm(axis)


def base_pose(demo: RobotDemo, arm_hand: ArmHandModel,
              config: ArmSceneConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World (pos m, wxyz quat) of the arm base for ``demo`` by the module's placement rule."""
    cfg = config or ArmSceneConfig()
    pos, quat = wrist_pose_from_qpos(demo.wrist_qpos)
    forearm = np.asarray(quat_to_matrix(quat)) @ forearm_axis(arm_hand)  # (T, 3) world
    direction = forearm.mean(axis=0)[:2]
    norm = float(np.linalg.norm(direction))
    if norm < 1e-6:  # a hand pointing straight down all along: come from behind the table (-y)
        direction, norm = np.array([0.0, -1.0]), 1.0
    direction = direction / norm
    centre = pos.mean(axis=0)
    base = np.array([*(centre[:2] + cfg.base_distance_m * direction), cfg.base_height_m])
    # The UR arm reaches along base -x at zero angles: turn base +x along ``direction``.
    yaw = float(np.arctan2(direction[1], direction[0]))
    return base, np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def build_arm_scene(task: object | str | None, arm_hand: ArmHandModel, base_pos: np.ndarray,
                    base_quat: np.ndarray, config: SceneConfig | None = None,
                    arm_config: ArmSceneConfig | None = None,
                    control: str = "joint") -> tuple[mujoco.MjSpec, SceneInfo]:
    """Room + table + the task's objects (initial layout) + the arm at ``base_pos`` /
    ``base_quat`` (world) with the hand on its flange. ``info.hand_prefix`` is ``"hand/"``.
    ``control``: ``"joint"`` (the arm's joint servos) or ``"impedance"`` (the hand held by a
    Cartesian impedance, :mod:`~v2p_envs.sim.arm_impedance`)."""
    from .arm_impedance import add_hand_impedance, check_control

    check_control(control)
    config = config or SceneConfig()
    arm_cfg = arm_config or ArmSceneConfig()
    spec, info = room_spec(task, config)
    floor = config.floor_z_m
    top = float(base_pos[2])
    if top - floor > 1e-3:
        spec.worldbody.add_geom(
            name="arm_pedestal", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[arm_cfg.pedestal_radius_m, (top - floor) / 2, 0.0],
            pos=[float(base_pos[0]), float(base_pos[1]), (top + floor) / 2],
            rgba=[0.3, 0.3, 0.32, 1.0])
    arm_hand.attach(spec, np.asarray(base_pos, float), np.asarray(base_quat, float))
    if control == "impedance":
        add_hand_impedance(spec, arm_hand, config)
    info.hand_prefix = "hand/"
    if not config.hand_self_collision:
        _exclude_hand_pairs(spec, info.hand_prefix)
    return spec, info
