"""Object tracking on RGB-D: ICP, point tracks and the paper's fusion on a small rendered scene
(a checker-textured 5 cm block moving on a known path in front of a fixed camera)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from v2p_envs.perception import fusion, icp, metrics, rigid, tracks

W, H, FOVY_DEG = 160, 120, 45.0
SCENE = f"""
<mujoco>
  <visual><global offwidth="{W}" offheight="{H}"/><quality shadowsize="0"/></visual>
  <asset>
    <texture name="chk" type="cube" builtin="checker" rgb1=".9 .2 .2" rgb2=".2 .2 .9"
             width="64" height="64" mark="random" random="0.3" markrgb="1 1 1"/>
    <material name="chk" texture="chk" texuniform="false"/>
  </asset>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1" castshadow="false"/>
    <geom type="plane" size="1 1 .01" rgba=".5 .5 .5 1"/>
    <camera name="cam" pos="0 -0.2 0.18" xyaxes="1 0 0 0 0.65 0.76" fovy="{FOVY_DEG}"/>
    <body name="block" mocap="true">
      <geom type="box" size=".025 .025 .025" pos="0 0 .025" material="chk"/>
    </body>
  </worldbody>
</mujoco>
"""


def _path(t: int) -> tuple[np.ndarray, np.ndarray]:
    """World pose of the block at frame t: sliding and turning about z."""
    pos = np.array([-0.03 + 0.004 * t, 0.0, 0.0])
    return pos, Rotation.from_euler("z", 0.04 * t).as_quat(scalar_first=True)


@pytest.fixture(scope="module")
def video():
    from v2p_envs.render import ensure_gl_backend

    ensure_gl_backend()
    import mujoco

    model = mujoco.MjModel.from_xml_string(SCENE)
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, height=H, width=W)
    rgb, depth, seg, gt = [], [], [], []
    cam = model.camera("cam").id
    for t in range(16):
        data.mocap_pos[0], data.mocap_quat[0] = _path(t)
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera="cam")
        rgb.append(renderer.render().copy())
        renderer.enable_depth_rendering()
        depth.append(renderer.render().copy())
        renderer.disable_depth_rendering()
        renderer.enable_segmentation_rendering()
        seg.append(renderer.render()[..., 0].copy())
        renderer.disable_segmentation_rendering()
        # object-to-camera in OpenCV axes (MuJoCo cameras look down -z with y up)
        world_cam = np.eye(4)
        world_cam[:3, :3] = data.cam_xmat[cam].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        world_cam[:3, 3] = data.cam_xpos[cam]
        world_obj = np.eye(4)
        world_obj[:3, :3] = data.xmat[1].reshape(3, 3)
        world_obj[:3, 3] = data.xpos[1]
        gt.append(np.linalg.inv(world_cam) @ world_obj)
    renderer.close()
    f = 0.5 * H / np.tan(np.radians(FOVY_DEG) / 2)
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    block_geom = model.body("block").geomadr[0]
    masks = np.stack(seg) == block_geom
    return np.stack(rgb), np.stack(depth).astype(np.float32), masks, K, np.stack(gt)


@pytest.fixture(scope="module")
def model():
    return icp.object_model("block", n=800)


def test_scene_renders_the_block(video):
    rgb, depth, masks, K, gt = video
    assert masks[0].sum() > 200 and depth[0][masks[0]].min() > 0.2
    # the GT pose projects the block's centre into its mask
    centre = gt[0][:3, :3] @ [0, 0, 0.025] + gt[0][:3, 3]
    u, v = tracks.project(centre[None], K)[0]
    assert masks[0][int(round(v)), int(round(u))]


def test_initial_pose_and_icp_find_the_block(video, model):
    from v2p_envs.perception.depth import back_project

    rgb, depth, masks, K, gt = video
    obs = back_project(depth[0], K, masks[0])
    pose, score = icp.initial_pose(obs, model, depth[0], masks[0], K,
                                   icp.IcpConfig(init_rotations=48))
    assert metrics.adds_errors(gt[:1], pose[None], model.points)[0] < 0.004
    # as good as the true pose (silhouette pixels at 160x120 keep both well below 1)
    assert score > 0.9 * icp.score(gt[0], model, depth[0], masks[0], K, obs) > 0.2
    # a wrong pose scores lower than the found one
    shifted = pose.copy()
    shifted[0, 3] += 0.02
    assert icp.score(shifted, model, depth[0], masks[0], K, obs) < 0.7 * score
    # ICP pulls a 1 cm / 0.1 rad perturbation back
    start = gt[1].copy()
    start[:3, :3] = Rotation.from_rotvec([0, 0.1, 0]).as_matrix() @ start[:3, :3]
    start[:3, 3] += [0.01, 0.0, 0.0]
    refined, rms = icp.icp(back_project(depth[1], K, masks[1]), model, start)
    assert metrics.adds_errors(gt[1:2], refined[None], model.points)[0] < 0.003
    assert rms < 0.002


def test_tracks_follow_the_texture(video):
    rgb, depth, masks, K, gt = video
    live = tracks.detect(tracks.Tracks(), rgb[0], masks[0], depth[0], K, gt[0])
    assert len(live.pix) >= 15
    moved, before, kept = tracks.step(live, rgb[0], rgb[1], masks[1])
    assert len(moved.pix) >= 0.5 * len(live.pix)
    # the surviving tracks land where the GT motion carries their anchors
    assert tracks.drift_residual(moved, gt[1], K) < 1.0
    assert tracks.drift_residual(moved, gt[0], K) > tracks.drift_residual(moved, gt[1], K)
    assert len(tracks.cull(moved, gt[1], K, 1.5).pix) >= 0.9 * len(moved.pix)
    assert len(tracks.cull(moved, gt[0], K, 0.5).pix) < len(moved.pix)


def test_rigid_subset_rejects_points_that_move_on_their_own():
    rng = np.random.default_rng(0)
    p0 = rng.uniform(-0.03, 0.03, size=(30, 3))
    motion = Rotation.from_rotvec([0, 0, 0.2]).as_matrix()
    p1 = p0 @ motion.T + 0.01
    p1[:4] += rng.normal(0, 0.02, size=(4, 3))  # four tracks slid off the object
    keep = fusion.rigid_subset(p0, p1, 0.003, 0.6)
    assert set(range(4)).isdisjoint(keep) and len(keep) == 26
    fit = rigid.align(p0[keep], p1[keep])
    assert np.allclose(fit.rot, motion, atol=1e-9)


@pytest.mark.parametrize("mode", fusion.MODES)
def test_every_mode_tracks_the_block(video, model, mode):
    rgb, depth, masks, K, gt = video
    result = fusion.track_object(rgb, depth, masks, K, model, mode, first_pose=gt[0])
    assert result.poses.shape == gt.shape and len(result.chosen) == len(gt)
    row = metrics.object_metrics(gt, result.poses, model.points)
    assert row["fr_pct"] == 0.0 and row["adds_mean_m"] < 0.006, row
    assert 0.0 <= result.eta <= 1.0


def test_tracking_is_deterministic_and_checks_its_input(video, model):
    rgb, depth, masks, K, gt = video
    a = fusion.track_object(rgb[:6], depth[:6], masks[:6], K, model, "fusion", first_pose=gt[0])
    b = fusion.track_object(rgb[:6], depth[:6], masks[:6], K, model, "fusion", first_pose=gt[0])
    assert np.array_equal(a.poses, b.poses)
    with pytest.raises(ValueError, match="unknown tracking mode"):
        fusion.track_object(rgb, depth, masks, K, model, "magic")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="same T"):
        fusion.track_object(rgb, depth[:3], masks, K, model)
    with pytest.raises(ValueError, match="not visible"):
        fusion.track_object(rgb[:2], depth[:2], np.zeros_like(masks[:2]), K, model)


def test_observable_rotations_drop_only_the_unseen_spin():
    from v2p_envs.perception.symmetry import observable_rotations
    from v2p_envs.rotations import object_rotation_error

    rng = np.random.default_rng(0)
    tilt = Rotation.from_rotvec(np.linspace(0, 1, 20)[:, None] * [0.4, 0.0, 0.0])
    spin = Rotation.from_rotvec(rng.uniform(-3, 3, 20)[:, None] * [0.0, 0.0, 1.0])
    track = (tilt * spin).as_matrix()  # spin about the object's own axis, then a real tilt
    axial = observable_rotations(track, "axial_z")
    # the axis is kept exactly, the spin is gone: only the tilt is left
    assert np.allclose(axial[:, :, 2], track[:, :, 2], atol=1e-9)
    assert np.allclose(axial, (tilt * spin[0]).as_matrix(), atol=1e-9)
    assert np.allclose(object_rotation_error(axial, track, "axial_z"), 0.0, atol=1e-6)
    sphere = observable_rotations(track, "spherical")
    assert np.allclose(sphere, track[0]) and sphere.shape == track.shape
    assert np.allclose(observable_rotations(track, "none"), track)
    with pytest.raises(ValueError, match="rotations"):
        observable_rotations(track[0], "spherical")
