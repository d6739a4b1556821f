"""The squeeze phase: contact fingertips pressed into the object, ramped in and out."""

from __future__ import annotations

import numpy as np
import pytest

from v2p_envs.demo import HumanDemo
from v2p_envs.paths import data_dir
from v2p_envs.squeeze import squeeze_profile, squeezed


@pytest.fixture(scope="module")
def orange() -> HumanDemo:
    return HumanDemo.load(data_dir("trajectories") / "place_orange" / "human_gt.npz")


def test_squeeze_presses_contact_tips_into_the_object(orange):
    from v2p_envs.objects import get_object
    from v2p_envs.rotations import quat_to_matrix

    pressed = squeezed(orange, 0.01)
    k = list(orange.object_names).index("orange")
    t = int(np.flatnonzero(orange.contact[:, 1])[10])  # a frame where the index finger holds
    rot = np.asarray(quat_to_matrix(np.asarray(orange.object_pose[t, k, 3:])))
    local = (pressed.keypoints[t, 8] - orange.object_pose[t, k, :3]) @ rot
    before = (orange.keypoints[t, 8] - orange.object_pose[t, k, :3]) @ rot
    sd = get_object("orange").signed_distance
    assert sd(local[None])[0] == pytest.approx(sd(before[None])[0] - 0.01, abs=1e-3)
    assert pressed.history[-1]["stage"] == "squeeze"


def test_squeeze_ramps_in_and_out():
    contact = np.zeros((40, 5), dtype=bool)
    contact[10:30, 1] = True
    profile = squeeze_profile(contact, fps=30.0, ramp_s=0.2)  # 6 frames
    assert (profile[:, [0, 2, 3, 4]] == 0).all() and (profile[:10, 1] == 0).all()
    assert 0 < profile[10, 1] < profile[12, 1] < 1 and profile[15:25, 1].min() == 1.0
    assert 0 < profile[29, 1] < 1 and (profile[30:, 1] == 0).all()
    assert (np.diff(profile[10:16, 1]) > 0).all()
