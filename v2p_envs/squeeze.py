"""The squeeze phase: PD targets with the contact fingertips pressed into the object.

A PD-controlled hand stops where its fingers meet the surface and then presses with almost no
force; targets slightly inside the object turn the position error into a grip force (the paper's
"squeeze phase"). :func:`squeezed` moves the contact fingertips of a HumanDemo along the object's
inward normal; retargeting the result gives a reference's ``target_qpos``
(:func:`v2p_envs.pipeline.retarget_reference`).
"""

from __future__ import annotations

import numpy as np

from .demo import HumanDemo
from .runs import index_runs
from .tasks import get_task

# Depth (m) of the squeeze: the GT Arti-MANO replay was tuned at 15 mm (10 and 20 mm measured
# worse). One value for every hand; per-hand values go here if a hand needs its own.
SQUEEZE_DEPTH_M = 0.015
SQUEEZE_RAMP_S = 0.3  # the squeeze builds up (and eases off) over this time in each contact run


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile 10 t^3 - 15 t^4 + 6 t^5 of ``tau`` in [0, 1]."""
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def squeeze_profile(contact: np.ndarray, fps: float, ramp_s: float = SQUEEZE_RAMP_S
                    ) -> np.ndarray:
    """Per frame and finger (T, 5) fraction of the squeeze depth: 0 without contact, rising
    (and at the end of each contact run falling) with a minimum-jerk ramp of ``ramp_s``."""
    contact = np.asarray(contact, bool)
    n = max(int(round(ramp_s * fps)), 1)
    out = np.zeros(contact.shape)
    for i in range(contact.shape[1]):
        for run in index_runs(np.flatnonzero(contact[:, i])):
            k = np.arange(len(run), dtype=float)
            rise = min_jerk(np.clip((k + 1) / n, 0.0, 1.0))
            fall = min_jerk(np.clip((len(run) - k) / n, 0.0, 1.0))
            out[run, i] = np.minimum(rise, fall)
    return out


def squeezed(demo: HumanDemo, depth_m: float, ramp_s: float = SQUEEZE_RAMP_S) -> HumanDemo:
    """``demo`` with the fingertips of contact fingers pressed ``depth_m`` into the manipulated
    object along its inward surface normal (numerical gradient of the signed distance), the
    depth ramped in and out over ``ramp_s`` at the ends of each contact run
    (:func:`squeeze_profile`).

    A PD-controlled hand stops where its fingers meet the surface and then presses with almost
    no force; targets slightly inside the object turn the position error into a grip force
    (the paper's "squeeze phase"). Ramping it keeps the tips from kicking the object when the
    grip closes or opens. Used for the physical feasibility check of GT demos and the squeezed
    PD targets of the references.
    """
    from .human import FINGERS, TIP_INDICES
    from .objects import get_object
    from .rotations import quat_to_matrix

    if demo.contact is None or depth_m == 0.0:
        return demo
    spec = get_task(demo.task)
    k = list(demo.object_names).index(spec.manipulated.name)
    obj = get_object(spec.manipulated.object_name)
    rot = np.asarray(quat_to_matrix(np.asarray(demo.object_pose[:, k, 3:])))
    pos = demo.object_pose[:, k, :3]
    kp = np.array(demo.keypoints)
    eps = 1e-4
    profile = squeeze_profile(demo.contact, demo.fps, ramp_s)
    inward = np.zeros((demo.n_frames, len(FINGERS), 3))  # world frame, zero without contact
    for i in range(len(FINGERS)):
        frames = np.flatnonzero(demo.contact[:, i])
        if len(frames) == 0:
            continue
        tip = kp[frames, TIP_INDICES[i]]
        local = np.einsum("tji,tj->ti", rot[frames], tip - pos[frames])
        sd = obj.signed_distance
        grad = np.stack([(sd(local + eps * e) - sd(local - eps * e)) / (2 * eps)
                         for e in np.eye(3)], axis=-1)
        n = -grad / np.maximum(np.linalg.norm(grad, axis=-1, keepdims=True), 1e-9)
        inward[frames, i] = np.einsum("tij,tj->ti", rot[frames], n)
    for i in range(len(FINGERS)):
        depth = depth_m * profile[:, i, None]
        kp[:, TIP_INDICES[i]] += depth * inward[:, i]
    return demo.replace(keypoints=kp).with_history("squeeze", depth_m=depth_m, ramp_s=ramp_s)

