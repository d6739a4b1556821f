"""Hand impedance for an arm-mounted hand: the arm yields at the hand like the floating wrist.

Why: the arm's joint servos (critically damped per joint at 50 rad/s) make the hand 4-14 times
stiffer in translation than the floating wrist's PD (measured at PlaceOrange GT frame 140:
Cartesian stiffness eigenvalues 20-73 kN/m vs 5.3 kN/m), so a contact the floating wrist gives
way to pushes the object instead: at PlaceOrange's release the palm, 0.1-2 mm from the orange in
the reference, deflects 3 mm into it on the arm (4 mm away from it floating) and sets it rolling
at 4 cm/s off the plate (frame 159 of 169, floating: success).

``arm_control="impedance"``: the arm's joint servos are kept with zero gains (their controls
still carry the arm joint targets: the action and the reference controls do not change), and six
position actuators with a site transmission pull the hand root towards a mocap target frame
(MuJoCo's ``refsite``: translation along and rotation about the target's axes) with the floating
wrist's gains (:func:`~v2p_envs.sim.scene.wrist_gains`). Each control step the target is the
forward kinematics of the arm joint targets (:class:`JointTargetFK`), so the arm still executes
a joint trajectory, through a Cartesian impedance at the hand, as an impedance / admittance
controller on a UR would. The joint torque limits are not applied in this mode.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ..arms import ArmHandModel
from .scene import SceneConfig, wrist_gains

ARM_CONTROLS = ("joint", "impedance")
TARGET_BODY = "arm/hand_target"
TARGET_SITE = "arm/hand_target_site"
HAND_SITE = "arm/hand_site"


def add_hand_impedance(spec: mujoco.MjSpec, arm_hand: ArmHandModel, config: SceneConfig) -> None:
    """Into an attached arm-hand scene spec: the mocap target, the hand-root site, the six
    Cartesian actuators (appended after every other actuator) and zero arm servo gains."""
    gains = wrist_gains(arm_hand.hand, config)
    spec.worldbody.add_body(name=TARGET_BODY, mocap=True).add_site(name=TARGET_SITE)
    spec.body(arm_hand.hand_root).add_site(name=HAND_SITE)
    for k in range(6):
        gear = [0.0] * 6
        gear[k] = 1.0
        act = spec.add_actuator(name=f"arm/hand_impedance_{k}", target=HAND_SITE,
                                refsite=TARGET_SITE, trntype=mujoco.mjtTrn.mjTRN_SITE,
                                gear=gear)
        act.set_to_position(kp=float(gains["kp"][k]), kv=float(gains["kv"][k]))
    for name in arm_hand.actuator_names[:arm_hand.arm.n_joints]:
        spec.actuator(name).set_to_position(kp=0.0, kv=0.0)


def target_mocap(model: mujoco.MjModel) -> int:
    """Index of the impedance's target frame in ``mocap_pos`` / ``mocap_quat``."""
    return int(model.body_mocapid[model.body(TARGET_BODY).id])


def impedance_actuators(model: mujoco.MjModel) -> list[int]:
    return [model.actuator(f"arm/hand_impedance_{k}").id for k in range(6)]


class JointTargetFK:
    """Hand-root pose (world pos, wxyz quat) at arm joint angles: the impedance's target."""

    def __init__(self, model: mujoco.MjModel, arm_hand: ArmHandModel) -> None:
        self.model, self.data = model, mujoco.MjData(model)
        self.qadr = np.array([model.jnt_qposadr[model.joint(j).id] for j in arm_hand.arm_joints])
        self.root = model.body(arm_hand.hand_root).id

    def __call__(self, arm_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``arm_q`` (n, n_arm) -> (n, 3) positions and (n, 4) quaternions."""
        arm_q = np.atleast_2d(arm_q)
        pos, quat = np.empty((len(arm_q), 3)), np.empty((len(arm_q), 4))
        for i, q in enumerate(arm_q):
            self.data.qpos[self.qadr] = q
            mujoco.mj_kinematics(self.model, self.data)
            pos[i], quat[i] = self.data.xpos[self.root], self.data.xquat[self.root]
        return pos, quat


def lag_actuators(model: mujoco.MjModel, arm_hand: ArmHandModel, control: str) -> list[int]:
    """The actuators whose lag the velocity feed-forward of the arm-hand controls cancels:
    the arm servos, or under impedance the Cartesian actuators that carry the hand (same
    count: one per arm joint on a six-joint arm), then the hand's."""
    acts = [model.actuator(a).id for a in arm_hand.actuator_names]
    if control == "joint":
        return acts
    if arm_hand.arm.n_joints != 6:
        raise ValueError("arm_control='impedance' needs a six-joint arm")
    return impedance_actuators(model) + acts[6:]


def check_control(control: str) -> str:
    if control not in ARM_CONTROLS:
        raise ValueError(f"arm_control: expected one of {ARM_CONTROLS}, got {control!r}")
    return control
