"""The tracking scene of an arm-mounted hand: :class:`TrackingScene` with the arm carrying the hand.

Everything the environments track stays the hand reference's (wrist pose, fingertips, keypoints,
object: the same bank, rewards and thresholds as the floating-hand scene); what changes is the
robot. Its coordinates are the arm joints then the hand joints (``SceneIds.n_base`` = the arm's
joint count), its actuators the arm's position servos then the hand's, and the reference-state
initialisation and zero-residual PD targets come from the arm-hand reference
(:class:`~v2p_envs.arm_demo.ArmHandDemo`, from :func:`~v2p_envs.arm_retarget.retarget_to_arm`).
The scene and its physics are :func:`~v2p_envs.sim.arm_replay.replay_arm`'s (the same
``build_arm_scene``, servos and friction), so a zero-residual episode replays as it does.
The wrist's world velocities come from velocity sensors on the wrist site: with an arm they are
no longer six qvel entries. ``arm_control="impedance"`` holds the hand by a Cartesian impedance
at the forward kinematics of the arm targets (:mod:`.arm_impedance`): :attr:`hand_target` is
that forward kinematics, which the core applies every control step.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ..arm_demo import ArmHandDemo
from ..arms import ArmHandModel
from ..demo import RobotDemo
from .arm_impedance import JointTargetFK, check_control, lag_actuators, target_mocap
from .arm_scene import build_arm_scene
from .reference_bank import velocity
from .replay import reference_controls
from .scene import SceneConfig
from .tracking_scene import SceneIds, TrackingScene, TrackingSceneConfig


class ArmTrackingScene(TrackingScene):
    """``references`` (the hand references, tracking targets) with ``arm_demos`` (their
    arm-hand realisations, one each, same frames) on ``arm_hand``."""

    def __init__(self, hand: object, references: list[RobotDemo], task: object | None,
                 config: TrackingSceneConfig | None = None, *, arm_hand: ArmHandModel,
                 arm_demos: list[ArmHandDemo], arm_control: str = "joint") -> None:
        cfg = config or TrackingSceneConfig()
        self.arm_control = check_control(arm_control)
        if cfg.control_decimation != 1:
            raise ValueError("control_decimation: the arm-hand scene steps once per reference "
                             "frame (1)")
        if len(arm_demos) != len(references):
            raise ValueError(f"{len(references)} references but {len(arm_demos)} arm-hand "
                             "references")
        if arm_hand.hand is not hand:
            raise ValueError("arm_hand must carry the scene's hand model")
        for ref, arm in zip(references, arm_demos, strict=True):
            _check_pair(ref, arm, arm_hand)
        bases = {(tuple(a.base_pos.round(9)), tuple(a.base_quat.round(9))) for a in arm_demos}
        if len(bases) > 1:
            raise ValueError("the arm-hand references disagree on the arm's base pose; one "
                             "environment has one arm")
        self.arm_hand = arm_hand
        self.arm_demos = list(arm_demos)
        self._arm_of = {id(r): a for r, a in zip(references, arm_demos, strict=True)}
        super().__init__(hand, references, task, cfg)
        # Under impedance control the core moves the hand's target frame to the forward
        # kinematics of the arm's joint targets every control step (hand_target).
        self.hand_target = (JointTargetFK(self.model, arm_hand)
                            if self.arm_control == "impedance" else None)
        self.target_mocap = target_mocap(self.model) if self.hand_target else -1
        # Reference-state init and the joint references of the observation: the arm-hand
        # coordinates (the hand joints are the reference's, copied by the IK).
        self.bank.qpos = np.concatenate([a.qpos for a in self.arm_demos])
        self.bank.qvel = np.concatenate([velocity(a.qpos, a.fps) for a in self.arm_demos])

    def _build_spec(self, task: object | None, hand: object, scene_cfg: SceneConfig
                    ) -> tuple[mujoco.MjSpec, object]:
        first = self.arm_demos[0]
        return build_arm_scene(task, self.arm_hand, first.base_pos, first.base_quat, scene_cfg,
                               control=self.arm_control)

    def _robot_names(self) -> tuple[list[str], list[str]]:
        ah = self.arm_hand
        return [*ah.arm_joints, *ah.hand_joints], list(ah.actuator_names)

    def _add_sensors(self, spec: mujoco.MjSpec) -> None:
        super()._add_sensors(spec)
        for kind in ("linvel", "angvel"):
            spec.add_sensor(name=f"track/wrist_{kind}",
                            type=getattr(mujoco.mjtSensor, f"mjSENS_FRAME{kind.upper()}"),
                            objtype=mujoco.mjtObj.mjOBJ_SITE, objname="track/wrist")

    def _disarm_arm_stub(self, model: mujoco.MjModel) -> None:
        """Nothing to disarm: the hand root is on the flange (the arm replay keeps it too)."""

    def _find_ids(self, reference: RobotDemo) -> SceneIds:
        ids = super()._find_ids(reference)
        m = self.model
        ids.n_base = self.arm_hand.arm.n_joints
        ids.wrist_vel_adr = np.concatenate(
            [m.sensor_adr[m.sensor(f"track/wrist_{k}").id] + np.arange(3)
             for k in ("linvel", "angvel")]).astype(int)
        return ids

    def reference_ctrl(self, demo: RobotDemo) -> np.ndarray:
        """The arm-hand reference's PD targets (arm angles + squeezed fingers), as
        :func:`~v2p_envs.sim.arm_replay.replay_arm` with ``targets="control"`` drives them."""
        arm = self._arm_of[id(demo)]
        qpos = arm.control_qpos if self.task is not None else arm.qpos
        return reference_controls(self.model, lag_actuators(self.model, self.arm_hand,
                                                            self.arm_control),
                                  self.hand, qpos, arm.fps, self.cfg.velocity_feedforward,
                                  n_base=arm.n_arm_joints)

    def _ctrl_range(self) -> tuple[np.ndarray, np.ndarray]:
        """Every actuator's control range: the arm's published joint ranges, the fingers'."""
        rng = self.model.actuator_ctrlrange[self.ids.act]
        return rng[:, 0].copy(), rng[:, 1].copy()


def _check_pair(ref: RobotDemo, arm: ArmHandDemo, arm_hand: ArmHandModel) -> None:
    if not isinstance(arm, ArmHandDemo):
        raise TypeError(f"expected an ArmHandDemo, got {type(arm).__name__}")
    want = (arm_hand.arm.name, arm_hand.hand.name, arm_hand.side, arm_hand.adapter)
    have = (arm.arm, arm.hand, arm.side, arm.adapter or arm_hand.adapter)
    if have != want:
        raise ValueError(f"arm-hand reference is for {'/'.join(have)} (arm/hand/side/adapter), "
                         f"the environment's is {'/'.join(want)}")
    if arm.source_reference and arm.source_reference != ref.content_hash():
        raise ValueError(f"arm-hand reference was solved from another reference (source "
                         f"{arm.source_reference[:12]}, this one {ref.content_hash()[:12]})")
    if arm.n_frames != ref.n_frames or abs(arm.fps - ref.fps) > 1e-9:
        raise ValueError(f"arm-hand reference has {arm.n_frames} frames at {arm.fps} fps, the "
                         f"reference {ref.n_frames} at {ref.fps}")
