"""PD replay of an arm-hand reference: the arm's joint position servos carry the hand (no
floating wrist) and the hand's actuators drive the fingers, in the scene of the task.

:func:`replay_arm` mirrors :func:`~v2p_envs.sim.replay.replay`: the same physics
(:class:`~v2p_envs.sim.replay.ReplayConfig`: timestep, hand and object friction), the same
initial state rule (robot at frame 0, objects at their reference poses), the same velocity
feed-forward of the PD targets and the same object measurement
(:func:`~v2p_envs.sim.replay.track_object`), so its :class:`~v2p_envs.sim.replay.ReplayResult`
compares one to one with the floating-wrist replay of the reference the arm trajectory came from.
The arm servos are the arm model's (critically damped at ``servo_omega_rad_s``, torque-limited
at the published joint torques, gravity compensated).
"""

from __future__ import annotations

from dataclasses import replace as _replace

import mujoco
import numpy as np

from ..arm_demo import ArmHandDemo
from ..arms import ArmHandModel, load_arm_hand
from ..rotations import geodesic_angle
from .arm_scene import build_arm_scene
from .replay import ReplayConfig, ReplayResult, _set_friction, reference_controls, track_object


def replay_arm(demo: ArmHandDemo, config: ReplayConfig | None = None,
               arm_hand: ArmHandModel | None = None,
               object_reference: np.ndarray | None = None,
               targets: str = "qpos", arm_control: str = "joint") -> ReplayResult:
    """Replay ``demo`` with the arm's position servos and the hand's PD in its task's scene.

    ``targets``: ``"qpos"`` drives the kinematic fingers (as :func:`replay` does by default),
    ``"control"`` the squeezed finger targets (the environments' zero-residual base).
    ``object_reference`` (T, n_obj, 7): where the objects start and should go (default: the
    demo's ``object_pose``). ``arm_hand`` must carry the demo's hand (default: loaded from the
    demo's names and adapter). ``arm_control``: ``"joint"`` (the arm's joint servos) or
    ``"impedance"`` (the hand held at the forward kinematics of the arm targets by the floating
    wrist's Cartesian PD, :mod:`~v2p_envs.sim.arm_impedance`).
    """
    from ..tasks import get_task
    from .arm_impedance import JointTargetFK, check_control, lag_actuators, target_mocap

    if targets not in ("qpos", "control"):
        raise ValueError(f"targets: expected 'qpos' or 'control', got {targets!r}")
    if not isinstance(demo, ArmHandDemo):
        raise TypeError(f"expected an ArmHandDemo, got {type(demo).__name__}")
    if not demo.task:
        raise ValueError("an arm-hand replay needs a task (the demo's task is '')")
    cfg = config or ReplayConfig()
    arm_hand = arm_hand or load_arm_hand(demo.arm, demo.hand, demo.side, demo.adapter or None)
    have = (arm_hand.arm.name, arm_hand.hand.name, arm_hand.side, arm_hand.adapter)
    want = (demo.arm, demo.hand, demo.side, demo.adapter or arm_hand.adapter)
    if have != want:
        raise ValueError(f"demo is for {'/'.join(want)} (arm/hand/side/adapter), the model is "
                         f"{'/'.join(have)}")
    task = get_task(demo.task)
    substeps = max(1, round(1.0 / (demo.fps * cfg.physics_dt_s)))
    scene_cfg = _replace(cfg.scene, timestep_s=1.0 / (demo.fps * substeps))
    check_control(arm_control)
    spec, info = build_arm_scene(task, arm_hand, demo.base_pos, demo.base_quat, scene_cfg,
                                 control=arm_control)
    model = spec.compile()
    _set_friction(model, info.hand_prefix or "", list(info.object_bodies), cfg)
    data = mujoco.MjData(model)
    joints = (*arm_hand.arm_joints, *arm_hand.hand_joints)
    qadr = np.array([model.jnt_qposadr[model.joint(j).id] for j in joints])
    dadr = np.array([model.jnt_dofadr[model.joint(j).id] for j in joints])
    act = [model.actuator(a).id for a in arm_hand.actuator_names]
    reference = demo.object_pose if object_reference is None else np.asarray(object_reference)
    data.qpos[qadr] = demo.qpos[0]
    for k, name in enumerate(demo.object_names):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/free")
        if jid >= 0:
            adr = model.jnt_qposadr[jid]
            data.qpos[adr: adr + 7] = reference[0, k]
    mujoco.mj_forward(model, data)
    data.qvel[dadr] = 0.0
    qpos = demo.control_qpos if targets == "control" else demo.qpos
    ctrl = reference_controls(model, lag_actuators(model, arm_hand, arm_control),
                              arm_hand.hand, qpos, demo.fps, cfg.velocity_feedforward,
                              n_base=demo.n_arm_joints)
    before = None
    if arm_control == "impedance":
        fk, k = JointTargetFK(model, arm_hand), target_mocap(model)

        def before(t: int) -> None:  # the hand's target: where the arm targets put it
            pos, quat = fk(ctrl[t, :demo.n_arm_joints])
            data.mocap_pos[k], data.mocap_quat[k] = pos[0], quat[0]

        before(0)
    root = model.body(arm_hand.hand_root).id
    reached = np.zeros((demo.n_frames, 7))

    def observe(t: int) -> None:
        reached[t, :3], reached[t, 3:] = data.xpos[root], data.xquat[root]

    result = track_object(model, data, act, ctrl, substeps, task, reference, cfg,
                          demo.object_names, observe, before)
    # How closely the servos carried the hand: its root against the reference wrist pose.
    result.extra["wrist_pos_error_m"] = np.linalg.norm(
        reached[:, :3] - demo.wrist_target[:, :3], axis=1)
    result.extra["wrist_rot_error_rad"] = np.asarray(
        geodesic_angle(reached[:, 3:], demo.wrist_target[:, 3:]))
    return result
