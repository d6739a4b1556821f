"""Synthetic monocular videos: camera rigs, rendering consistency with (K, extrinsics), file IO."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from v2p_envs.hand_motion import random_hand_motion
from v2p_envs.objects import get_object
from v2p_envs.rotations import geodesic_angle, matrix_to_quat, quat_to_matrix
from v2p_envs.synth.camera import (
    STATIC_EYE_M,
    STATIC_TARGET_M,
    backproject,
    camera_rig,
    fovy_deg,
    intrinsics,
    mujoco_camera_pose,
    pixel_rays,
    project,
)
from v2p_envs.synth.video import (
    LABEL_BACKGROUND,
    LABEL_HAND,
    LABEL_SCENE,
    VideoFrames,
    filmstrip,
    load_gt,
    render_video,
    save_video,
)
from v2p_envs.tasks import get_task

SIZE = (160, 120)
N_FRAMES = 10
TASK = "place_orange"


def _task_demo(n_frames: int = N_FRAMES, seed: int = 0):
    """place_orange at rest, the hand hovering behind the orange (as seen from the static
    camera) so the orange is never occluded."""
    task = get_task(TASK)
    hand = random_hand_motion(n_frames, 30.0, rng=np.random.default_rng(seed), kind="free")
    palm = hand.keypoints[:, [0, 5, 9, 13, 17]].mean(axis=1).mean(axis=0)
    offset = np.array([0.0, 0.05, 0.13]) - palm
    poses = np.array([[*o.initial_pos, *o.initial_quat] for o in task.objects])
    return hand.replace(
        task=TASK,
        wrist_pos=hand.wrist_pos + offset,
        keypoints=hand.keypoints + offset,
        object_names=tuple(o.name for o in task.objects),
        object_pose=np.tile(poses, (n_frames, 1, 1)),
    )


@pytest.fixture(scope="module")
def robot_and_demo():
    from v2p_envs.retarget import Retargeter

    demo = _task_demo()
    return demo, Retargeter("arti_mano")(demo)


@pytest.fixture(scope="module")
def static_video(robot_and_demo) -> VideoFrames:
    demo, robot = robot_and_demo
    return render_video(demo, "static", SIZE, robot=robot, verbose=True)


@pytest.fixture(scope="module")
def ego_video() -> VideoFrames:
    demo = random_hand_motion(N_FRAMES, 30.0, rng=np.random.default_rng(3), kind="grasp")
    return render_video(demo, "ego", SIZE, rng=np.random.default_rng(7))


# --------------------------------------------------------------------------- camera rig


def test_intrinsics_field_of_view() -> None:
    K = intrinsics((320, 240), 60.0)
    assert K.shape == (3, 3)
    assert np.degrees(2 * np.arctan(160 / K[0, 0])) == pytest.approx(60.0)
    assert K[0, 2] == 159.5 and K[1, 2] == 119.5 and K[0, 0] == K[1, 1]
    assert fovy_deg(K, (320, 240)) == pytest.approx(np.degrees(2 * np.arctan(120 / K[1, 1])))
    bad = K.copy()
    bad[0, 2] += 3.0
    with pytest.raises(ValueError, match="principal point"):
        fovy_deg(bad, (320, 240))


def test_static_rig_is_constant_and_looks_at_the_target() -> None:
    K, ext = camera_rig("static", 7, 30.0, size=SIZE)
    assert ext.shape == (7, 4, 4)
    assert np.array_equal(ext, np.repeat(ext[:1], 7, axis=0))
    assert np.allclose(ext[0, :3, 3], STATIC_EYE_M)
    rot = ext[0, :3, :3]
    assert np.allclose(rot.T @ rot, np.eye(3)) and np.linalg.det(rot) == pytest.approx(1.0)
    uv, z = project(np.array([STATIC_TARGET_M]), K, ext[0])
    assert np.allclose(uv[0], K[:2, 2]) and z[0] > 0
    assert rot[:, 1] @ [0, 0, 1] < 0  # image 'down' has a negative world z component


def test_ego_rig_is_seeded_and_smooth() -> None:
    fps, n = 30.0, 90
    t = np.arange(n) / fps
    track = np.stack([0.08 + 0.1 * np.sin(t), -0.08 + 0.05 * t, 0.05 + 0.1 * t], axis=1)
    _, a = camera_rig("ego", n, fps, np.random.default_rng(5), track)
    _, b = camera_rig("ego", n, fps, np.random.default_rng(5), track)
    _, c = camera_rig("ego", n, fps, np.random.default_rng(6), track)
    assert np.array_equal(a, b) and not np.allclose(a, c)
    rot = a[:, :3, :3]
    assert np.allclose(np.einsum("tji,tjk->tik", rot, rot), np.eye(3), atol=1e-9)
    step_m = np.linalg.norm(np.diff(a[:, :3, 3], axis=0), axis=1)
    quat = matrix_to_quat(rot)
    step_deg = np.degrees(geodesic_angle(quat[1:], quat[:-1]))
    assert step_m.max() < 0.005 and step_deg.max() < 1.5  # per frame at 30 fps
    assert step_m.max() > 1e-4  # the head does move
    # above and behind the workspace, looking down and forwards (+y)
    assert (a[:, 2, 3] > 0.3).all() and (a[:, 1, 3] < track[:, 1].min()).all()
    forward = rot[:, :, 2]
    assert (forward[:, 2] < -0.3).all() and (forward[:, 1] > 0.2).all()


def test_project_and_backproject_round_trip() -> None:
    K, ext = camera_rig("ego", 1, 30.0, np.random.default_rng(0), size=SIZE)
    depth = np.random.default_rng(1).uniform(0.3, 0.8, size=(SIZE[1], SIZE[0]))
    depth[0, 0] = 0.0
    pts = backproject(depth, K, ext[0])
    assert np.isnan(pts[0, 0]).all()
    uv, z = project(pts[1:].reshape(-1, 3), K, ext[0])
    v, u = np.mgrid[1 : SIZE[1], 0 : SIZE[0]]
    assert np.allclose(uv, np.stack([u.ravel(), v.ravel()], axis=1), atol=1e-6)
    assert np.allclose(z, depth[1:].ravel())


def test_mujoco_camera_looks_along_minus_z() -> None:
    _, ext = camera_rig("static", 1, 30.0)
    pos, quat = mujoco_camera_pose(ext[0])
    rot_mj = quat_to_matrix(quat)
    assert np.allclose(pos, ext[0, :3, 3])
    assert np.allclose(-rot_mj[:, 2], ext[0, :3, 2]) and np.allclose(-rot_mj[:, 1], ext[0, :3, 1])


# --------------------------------------------------------------------------- rendering


@pytest.mark.parametrize("name", ["static_video", "ego_video"])
def test_frames_shapes_and_dtypes(name: str, request: pytest.FixtureRequest) -> None:
    frames: VideoFrames = request.getfixturevalue(name)
    w, h = SIZE
    assert frames.rgb.shape == (N_FRAMES, h, w, 3) and frames.rgb.dtype == np.uint8
    assert frames.depth.shape == (N_FRAMES, h, w) and frames.depth.dtype == np.float32
    assert frames.labels.shape == (N_FRAMES, h, w) and frames.labels.dtype == np.uint8
    assert frames.K.shape == (3, 3) and frames.extrinsics.shape == (N_FRAMES, 4, 4)
    assert frames.size == SIZE and frames.fps == 30.0
    assert set(np.unique(frames.labels)) <= set(frames.label_names)
    assert {LABEL_SCENE, LABEL_HAND} <= set(np.unique(frames.labels))
    nothing = frames.labels == LABEL_BACKGROUND
    assert (frames.depth[nothing] == 0).all() and (frames.depth[~nothing] > 0.05).all()
    assert np.isfinite(frames.depth).all() and frames.timings["render_s"] > 0
    assert frames.rgb.std() > 10  # not a blank image


def test_static_video_sees_every_object(static_video: VideoFrames) -> None:
    names = static_video.label_names
    assert {names[i] for i in np.unique(static_video.labels)} >= {"orange", "plate", "hand"}


def _ray_sphere_mask(K, ext, centre, radius, size) -> np.ndarray:
    """Pixels whose centre ray hits the sphere (an exact silhouette from K and the extrinsic)."""
    rays = pixel_rays(K, size) @ ext[:3, :3].T  # world directions (unnormalised)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    to_centre = centre - ext[:3, 3]
    along = rays @ to_centre
    return (along > 0) & (to_centre @ to_centre - along**2 <= radius**2)


def test_object_mask_matches_projection(static_video: VideoFrames, robot_and_demo) -> None:
    demo, _ = robot_and_demo
    frames = static_video
    k = demo.object_names.index("orange")
    label = frames.label_id("orange")
    radius = get_object("orange").primitives[0].size[0]
    for t in range(frames.n_frames):
        centre = demo.object_pose[t, k, :3]
        uv, _ = project(centre[None], frames.K, frames.extrinsics[t])
        u, v = np.round(uv[0]).astype(int)
        assert frames.labels[t, v, u] == label
        mask = frames.labels[t] == label
        expected = _ray_sphere_mask(frames.K, frames.extrinsics[t], centre, radius, SIZE)
        assert (mask & ~expected).sum() == 0  # rendered tessellation lies inside the sphere
        assert (mask ^ expected).sum() <= 0.1 * expected.sum()
        ys, xs = np.nonzero(mask)
        ye, xe = np.nonzero(expected)
        assert abs(xs.mean() - xe.mean()) < 0.2 and abs(ys.mean() - ye.mean()) < 0.2  # sub-pixel


def test_fingertips_project_onto_the_hand(static_video: VideoFrames, robot_and_demo) -> None:
    demo, robot = robot_and_demo
    frames = static_video
    # the tip sites lie on the fingertip surface; 5 mm back along the distal bone is inside it
    dip = demo.keypoints[:, [3, 7, 11, 15, 19]]
    bone = robot.tip_pos - dip
    inner = robot.tip_pos - 0.005 * bone / np.linalg.norm(bone, axis=-1, keepdims=True)
    uv, z = project(inner, frames.K, frames.extrinsics)  # (T, 5, 2), (T, 5)
    u, v = np.round(uv).astype(int).transpose(2, 0, 1)
    t = np.arange(frames.n_frames)[:, None]
    label, surface = frames.labels[t, v, u], frames.depth[t, v, u]
    assert (surface > 0).all() and (surface <= z).all()  # never the table behind the finger
    visible = surface > z - 0.012  # what is seen there is within a fingertip's thickness
    assert visible.mean() >= 0.6 and (label[visible] == LABEL_HAND).all()
    assert (label == LABEL_HAND).mean() >= 0.9  # the others hide behind the hand itself


def test_depth_backprojects_onto_object_surfaces(static_video: VideoFrames, robot_and_demo) -> None:
    demo, _ = robot_and_demo
    frames = static_video
    task = get_task(TASK)
    for k, name in enumerate(demo.object_names):
        obj = get_object(task.object(name).object_name)
        label = frames.label_id(name)
        errors = []
        for t in range(frames.n_frames):
            pts = backproject(frames.depth[t], frames.K, frames.extrinsics[t])
            world = pts[frames.labels[t] == label]
            rot = quat_to_matrix(demo.object_pose[t, k, 3:])
            local = (world - demo.object_pose[t, k, :3]) @ rot  # R^T (p - t), row vectors
            errors.append(np.abs(obj.signed_distance(local)))
        err = np.concatenate(errors)
        assert len(err) > 50, name
        assert np.percentile(err, 99) < 0.001 and err.max() < 0.0015, (name, err.max())


def test_ego_video_of_a_hand_only_demo(ego_video: VideoFrames) -> None:
    assert set(ego_video.label_names.values()) == {"background", "scene", "hand"}
    assert (ego_video.labels == LABEL_HAND).mean(axis=(1, 2)).min() > 0.01  # the hand is in view
    assert not np.allclose(ego_video.extrinsics[0], ego_video.extrinsics[-1])


def test_recorded_camera_is_used_by_default(robot_and_demo) -> None:
    demo, robot = robot_and_demo
    K, ext = camera_rig("ego", demo.n_frames, demo.fps, np.random.default_rng(2), size=(96, 72))
    frames = render_video(demo.replace(camera_K=K, camera_extrinsics=ext), robot=robot)
    assert frames.camera == "demo" and frames.size == (96, 72)
    assert np.array_equal(frames.K, K) and np.array_equal(frames.extrinsics, ext)
    with pytest.raises(ValueError, match="camera_K"):
        render_video(demo, "demo", robot=robot)


# --------------------------------------------------------------------------- files


def test_save_video_writes_mp4_and_npz(static_video: VideoFrames, tmp_path) -> None:
    have_imageio = all(importlib.util.find_spec(m) for m in ("imageio", "imageio_ffmpeg"))
    if not have_imageio:
        with pytest.raises(ImportError, match=r"v2p-envs\[video\]"):
            save_video(static_video, tmp_path, "clip")
        pytest.skip("imageio / imageio-ffmpeg not installed: pip install 'v2p-envs[video]'")
    import imageio.v2 as imageio

    paths = save_video(static_video, tmp_path, "clip")
    assert paths["mp4"] == tmp_path / "clip.mp4" and paths["gt"] == tmp_path / "clip_gt.npz"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4", "clip_gt.npz"]  # no temps
    with imageio.get_reader(paths["mp4"]) as reader:
        video = np.stack([image for image in reader])  # list(reader) asks len() = inf
    assert video.shape == static_video.rgb.shape
    assert np.abs(video.astype(float) - static_video.rgb).mean() < 8  # lossy but the same images
    gt = load_gt(paths["gt"])
    assert np.array_equal(gt["depth"], static_video.depth)
    assert np.array_equal(gt["labels"], static_video.labels)
    assert np.array_equal(gt["K"], static_video.K)
    assert np.array_equal(gt["extrinsics"], static_video.extrinsics)
    assert gt["label_names"] == static_video.label_names and float(gt["fps"]) == 30.0


def test_filmstrip(static_video: VideoFrames) -> None:
    strip = filmstrip(static_video, n=4)
    assert strip.size == (4 * SIZE[0], SIZE[1] + 20)


def test_clip_and_millimetre_depth(static_video: VideoFrames, tmp_path) -> None:
    if not all(importlib.util.find_spec(m) for m in ("imageio", "imageio_ffmpeg")):
        pytest.skip("imageio / imageio-ffmpeg not installed: pip install 'v2p-envs[video]'")
    part = static_video.clip(2, 6)
    assert part.n_frames == 4 and np.array_equal(part.extrinsics, static_video.extrinsics[2:6])
    paths = save_video(part, tmp_path, "sample", depth_mm=True)
    with np.load(paths["gt"]) as raw:
        assert raw["depth_mm"].dtype == np.uint16 and "depth" not in raw.files
        assert raw["labels"].dtype == np.uint8
    gt = load_gt(paths["gt"])
    assert gt["depth"].dtype == np.float32
    assert np.abs(gt["depth"] - part.depth).max() <= 0.0005 + 1e-6
    assert ((gt["depth"] == 0) == (part.depth == 0)).all()


def test_shipped_sample_clip_is_small_and_consistent() -> None:
    """trajectories/README.md: `v2p synth --task place_orange --clip 1.0 2.5 -o trajectories`."""
    from v2p_envs.demo import HumanDemo
    from v2p_envs.paths import data_dir

    folder = data_dir("trajectories") / "place_orange"
    mp4, npz = folder / "sample_static.mp4", folder / "sample_static_gt.npz"
    assert mp4.stat().st_size + npz.stat().st_size < 2_000_000
    gt = load_gt(npz)
    demo = HumanDemo.load(folder / "human_gt.npz")
    n = gt["labels"].shape[0]
    assert n == 75 and gt["labels"].shape[1:] == (240, 320)
    first = 30
    np.testing.assert_allclose(gt["extrinsics"], demo.camera_extrinsics[first:first + n])
    np.testing.assert_allclose(gt["K"], demo.camera_K)
