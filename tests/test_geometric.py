"""Tests for v2p_envs.refine (C1, the geometric refinement). Fast: short clips of shipped demos."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from v2p_envs.demo import DemoValidationError, HumanDemo
from v2p_envs.paths import data_dir
from v2p_envs.refine import (
    ContactRule,
    GeometricConfig,
    LossWeights,
    contact_flags,
    nearest_contact,
    phi,
    refine_geometric,
)
from v2p_envs.refine.model import HandObjectModel
from v2p_envs.refine.report import relative_error
from v2p_envs.refine.sdf import PrimitiveSDF
from v2p_envs.refine.smooth import filtered_increments, smooth_free, smooth_relative
from v2p_envs.refine.stages import (
    HandState,
    apply_global,
    apply_local,
    clearance_min,
    global_stage,
    increments,
    local_bounds,
    resolve_stage,
)
from v2p_envs.tasks import TASK_NAMES

TRAJ = data_dir("trajectories")
FAST = GeometricConfig(global_maxiter=200, local_maxiter=200)


def _load(task: str, kind: str) -> HumanDemo:
    return HumanDemo.load(TRAJ / task / f"human_{kind}.npz")


def _clip(demo: HumanDemo, a: int, b: int) -> HumanDemo:
    """Frames [a, b) of a demo."""
    arrays = {}
    for f in ("wrist_pos", "wrist_quat", "keypoints", "hand_pose", "object_pose",
              "camera_extrinsics", "contact"):
        value = getattr(demo, f)
        arrays[f] = None if value is None else np.array(value[a:b])
    return demo.replace(**arrays)


@pytest.fixture(scope="module")
def orange_gt() -> HumanDemo:
    gt = _load("place_orange", "gt")
    idx = np.flatnonzero(gt.contact.any(1))
    return _clip(gt, int(idx[0]) - 10, int(idx[0]) + 30)  # 10 approach frames, 30 hold frames


def test_phi_band() -> None:
    import torch

    w = LossWeights()
    d = torch.tensor([-0.004, -0.003, 0.0, 0.001, 0.002])
    out = phi(d, w).numpy()
    assert out[1:4].tolist() == [0.0, 0.0, 0.0]  # inside [-d_pen, d_sep]: free
    assert out[0] == pytest.approx(200 * 0.001**2)
    assert out[4] == pytest.approx(10 * 0.001**2)


def test_primitive_sdf_matches_objects() -> None:
    import torch

    from v2p_envs.objects import OBJECT_NAMES, get_object

    rng = np.random.default_rng(0)
    for name in OBJECT_NAMES:
        obj = get_object(name)
        lo, hi = obj.bounding_box()
        pts = rng.uniform(lo - 0.02, hi + 0.02, (500, 3))
        sdf = PrimitiveSDF(obj)
        x = torch.as_tensor(pts)
        np.testing.assert_allclose(sdf.full(x).numpy(), obj.signed_distance(pts), atol=1e-8)
        np.testing.assert_allclose(sdf(x, sdf.nearest(x, 4)).numpy(), obj.signed_distance(pts),
                                   atol=1e-8)


def test_fused_sdf_matches_autograd() -> None:
    """The hand-written SDF gradient equals autograd through PrimitiveSDF, dense and with
    candidates, on every task object (points inside, on and outside)."""
    import torch

    from v2p_envs.objects import get_object
    from v2p_envs.refine.fused import prepare, sdf_value
    from v2p_envs.tasks import get_task

    gen = torch.Generator().manual_seed(0)
    for task in TASK_NAMES:
        sdf = PrimitiveSDF(get_object(get_task(task).manipulated.object_name))
        pts = (torch.rand(2000, 3, generator=gen, dtype=torch.float64) - 0.5) * 0.3
        for cand in (None, sdf.nearest(pts, 4)):
            a, b = pts.clone().requires_grad_(), pts.clone().requires_grad_()
            ref = sdf(a, cand)
            ref.pow(2).sum().backward()
            out = sdf_value(b, prepare(sdf, cand))
            out.pow(2).sum().backward()
            np.testing.assert_allclose(out.detach().numpy(), ref.detach().numpy(), atol=1e-12)
            np.testing.assert_allclose(b.grad.numpy(), a.grad.numpy(), atol=1e-10)


def test_fused_chain_and_table_match_autograd() -> None:
    """The hand-written chain FK and point gather give HumanHand.forward's values and
    autograd's gradients (pose, wrist rotation, wrist position; table rows)."""
    import torch

    from v2p_envs import rotations
    from v2p_envs.human import HumanHand
    from v2p_envs.refine.fused import hand_frames, table_points

    gen = torch.Generator().manual_seed(1)

    def rand(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=gen, dtype=torch.float64)

    hand, beta = HumanHand("right", use_env=False), 0.5 * rand(10)
    pose, aa, pos = 0.5 * rand(6, 15, 3), rand(6, 3), rand(6, 3)
    grads = []
    for fused in (False, True):
        x = [pose.clone().requires_grad_(), aa.clone().requires_grad_(),
             pos.clone().requires_grad_()]
        rot = rotations.axis_angle_to_matrix(x[1])
        if fused:
            out = hand_frames(hand, x[0], beta, rot, x[2])
        else:
            fk = hand.forward(x[0], beta, rot, x[2], return_transforms=True)
            out = (fk.transforms[..., :3, :3], fk.transforms[..., :3, 3], fk.keypoints)
        weights = torch.Generator().manual_seed(2)
        loss = sum((o * torch.randn(o.shape, generator=weights, dtype=o.dtype)).sum()
                   for o in out)
        grads.append([o.detach() for o in out] + list(torch.autograd.grad(loss, x)))
    for ref, got in zip(*grads, strict=True):
        np.testing.assert_allclose(got.numpy(), ref.numpy(), atol=1e-12)
    table, row, local = rand(40, 12).requires_grad_(), torch.arange(300) % 40, rand(300, 3)
    g = table.index_select(0, row)
    ref = g[:, 0:3] * local[:, 0:1] + g[:, 3:6] * local[:, 1:2] + g[:, 6:9] * local[:, 2:3]
    ref = ref + g[:, 9:]
    w = rand(300, 3)
    (g_ref,) = torch.autograd.grad((ref * w).sum(), table)
    out = table_points(table, row, local)
    (g_out,) = torch.autograd.grad((out * w).sum(), table)
    np.testing.assert_allclose(out.detach().numpy(), ref.detach().numpy(), atol=1e-14)
    np.testing.assert_allclose(g_out.numpy(), g_ref.numpy(), atol=1e-14)


def test_contact_rule_hysteresis_and_cleanup() -> None:
    rule = ContactRule(on_m=0.004, off_m=0.010, median_frames=1)
    d = np.full((40, 5), 0.05)
    d[5:30, :2] = 0.002  # two fingers touch for 25 frames
    d[12, :2] = 0.007  # between on and off: hysteresis keeps contact
    d[20:22, :2] = 0.05  # a 2-frame dropout: filled
    d[35:37, 2:4] = 0.0  # a 2-frame blip of two fingers: dropped (min_frames 4)
    flags = contact_flags(d, rule)
    assert flags[5:30, :2].all() and not flags[:5].any() and not flags[30:].any()
    assert not flags[:, 2:].any()
    single = np.full((40, 5), 0.05)
    single[5:30, 0] = 0.0  # one finger only is not a grasp
    assert not contact_flags(single, ContactRule()).any()


def test_nearest_contact_propagation_rule() -> None:
    frames = np.zeros(12, dtype=bool)
    frames[[3, 4, 9]] = True
    assert nearest_contact(frames).tolist() == [3, 3, 3, 3, 4, 4, 4, 9, 9, 9, 9, 9]
    # a tie (frame 6: 2 from 4 and 3 from 9; frame 7 is 3 from 4 and 2 from 9) ...
    frames = np.zeros(9, dtype=bool)
    frames[[2, 6]] = True
    assert nearest_contact(frames)[4] == 2  # ... goes to the earlier frame


def test_gt_is_a_fixed_point(orange_gt: HumanDemo) -> None:
    res = refine_geometric(orange_gt, FAST)
    out = res.demo
    wrist = np.linalg.norm(out.wrist_pos - orange_gt.wrist_pos, axis=-1)
    kp = np.linalg.norm(out.keypoints - orange_gt.keypoints, axis=-1)
    assert res.frames.sum() >= 25  # the hold is found
    assert wrist.max() < 1e-3 and kp.mean() < 1e-3, (wrist.max(), kp.mean())
    assert out.source == "refined" and out.history[-1]["stage"] == "refine_geometric"
    assert res.info["input_consistency"]["consistent"]


def test_inconsistent_input_is_refined(orange_gt: HumanDemo) -> None:
    """The consistency rule does not let a displaced hand through: 1 cm into the orange."""
    model = HandObjectModel(orange_gt)
    state = HandState.of(orange_gt)
    # move the wrist 1 cm towards the object centre in every frame
    towards = model.obj_pos.numpy() - state.wrist_pos
    towards /= np.linalg.norm(towards, axis=1, keepdims=True)
    pushed = orange_gt.replace(wrist_pos=state.wrist_pos + 0.01 * towards)
    res = refine_geometric(pushed, FAST)
    assert not res.info["input_consistency"]["consistent"]
    assert res.info["input_consistency"]["max_penetration_m"] > 0.003
    assert res.info["resolve"]["min_clearance_after_m"] > -0.003


def test_global_offset_and_scale_recovered(orange_gt: HumanDemo) -> None:
    """A depth scale about the camera centre and a small offset applied to the GT hand: the
    global stage brings the hand back onto the object (relative error)."""
    model = HandObjectModel(orange_gt)
    state = HandState.of(orange_gt)
    wrong = apply_global(state, np.array([1.08, 0.004, -0.003, 0.002, 0, 0, 0]),
                         model.camera_centre)
    idx = np.flatnonzero(orange_gt.contact.any(1))
    x, info = global_stage(model, wrong, idx, orange_gt.contact[idx], FAST)
    back = apply_global(wrong, x, model.camera_centre)
    err = np.linalg.norm(back.wrist_pos - state.wrist_pos, axis=-1)[idx]
    before = np.linalg.norm(wrong.wrist_pos - state.wrist_pos, axis=-1)[idx]
    assert before.mean() > 0.03
    assert err.mean() < 0.25 * before.mean() and err.mean() < 0.008, (err.mean(), x)
    # (s alone is not identifiable on a 30-frame hold: s and dT along the ray trade off)
    assert info["loss_final"] < info["loss_initial"]


def test_global_stage_fixed_scale(orange_gt: HumanDemo) -> None:
    """The fallback of the acceptance test: the scale is held, the offsets still move."""
    model = HandObjectModel(orange_gt)
    state = HandState.of(orange_gt)
    wrong = apply_global(state, np.array([1.0, 0.006, -0.004, 0.0, 0, 0, 0]),
                         model.camera_centre)
    idx = np.flatnonzero(orange_gt.contact.any(1))
    x, info = global_stage(model, wrong, idx, orange_gt.contact[idx], FAST, fixed_scale=1.0)
    assert x[0] == 1.0 and info["fixed_scale"] == 1.0 and len(x) == 52
    assert info["loss_final"] < info["loss_initial"]


def test_bounds_and_propagation() -> None:
    gt = _load("place_orange", "gt")
    first = int(np.flatnonzero(gt.contact.any(1))[0])
    gt = _clip(gt, first - 30, first + 30)  # 30 approach frames, 30 hold frames
    rng = np.random.default_rng(1)
    noisy = gt.replace(wrist_pos=gt.wrist_pos + rng.normal(0, 0.004, (60, 3)), contact=None)
    # the stages alone, propagation as the paper gives it (no filter of the free frames after)
    cfg = dataclasses.replace(FAST, resolve=False, object_track=False, smooth_free=False)
    res = refine_geometric(noisy, cfg)
    info = res.info
    assert not info["input_consistency"]["consistent"]
    x = np.array([info["global"]["scale"], *info["global"]["dT_m"], *info["global"]["dR_rad"],
                  *info["global"]["finger_offset_rad"]])
    lo, hi = cfg.scale_bounds
    assert lo <= x[0] <= hi
    assert np.all(np.abs(x[1:4]) <= cfg.trans_bound_m + 1e-9)
    assert np.all(np.abs(x[4:7]) <= cfg.rot_bound_rad + 1e-9)
    assert np.all(np.abs(x[7:]) <= cfg.pose_bound_rad + 1e-9)
    # the increments relative to the globally aligned hand
    model = HandObjectModel(noisy)
    aligned = apply_global(HandState.of(noisy), x, model.camera_centre)
    out = HandState.of(res.demo)
    frames = res.frames
    idx = np.flatnonzero(frames)
    assert (~frames).any() and frames.sum() >= 20
    total = increments(aligned, frames, idx, HandState(out.hand_pose[idx], out.wrist_rot[idx],
                                                       out.wrist_pos[idx]))
    # local-stage increments (relative to the smoothed hand) within the paper's bounds
    smoothed = smooth_relative(aligned, model.obj_rot.numpy(), model.obj_pos.numpy(), frames,
                               cfg.smooth_median_frames, cfg.smooth_sigma_frames)
    local = increments(smoothed, frames, idx, HandState(out.hand_pose[idx], out.wrist_rot[idx],
                                                        out.wrist_pos[idx]))[idx]
    bound = local_bounds(cfg)
    assert np.abs(local[:, 48:]).max() <= bound[-1] + 1e-9
    assert np.abs(local[:, :45]).max() <= cfg.pose_bound_rad + 1e-9
    assert np.abs(local[:, 45:48]).max() <= bound[45] + 1e-6
    # non-contact frames carry the (run-filtered) increment of their nearest contact frame
    prop = filtered_increments(total, frames, cfg.smooth_median_frames, cfg.smooth_sigma_frames)
    nearest = nearest_contact(frames)
    rest = np.flatnonzero(~frames)
    got = increments(aligned, frames, rest, HandState(out.hand_pose[rest], out.wrist_rot[rest],
                                                      out.wrist_pos[rest]))[rest]
    np.testing.assert_allclose(got[:, 48:], prop[nearest[rest], 48:], atol=1e-12)
    np.testing.assert_allclose(got[:, :45], prop[nearest[rest], :45], atol=1e-12)
    np.testing.assert_allclose(got[:, 45:48], prop[nearest[rest], 45:48], atol=1e-9)


def test_smooth_free_filters_only_the_frames_outside_contact() -> None:
    """The approach and retreat lose their per-frame jitter; contact frames are untouched and
    a smooth motion outside contact passes (nearly) unchanged."""
    rng = np.random.default_rng(3)
    n = 80
    t = np.arange(n)
    frames = (t >= 30) & (t < 60)
    path = np.stack([0.3 * t / n, 0.1 * np.sin(t / 20.0), 0.05 + 0.001 * t], axis=1)
    noisy = path + rng.normal(0, 0.004, (n, 3))
    theta = 0.3 + rng.normal(0, 0.06, (n, 15, 3))
    rot = np.tile(np.eye(3), (n, 1, 1))
    state = HandState(theta, rot, noisy)
    obj_rot, obj_pos = np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3))
    out = smooth_free(state, obj_rot, obj_pos, frames, 7, 3.0)
    np.testing.assert_array_equal(out.wrist_pos[frames], noisy[frames])
    np.testing.assert_array_equal(out.hand_pose[frames], theta[frames])
    free = ~frames
    err_before = np.linalg.norm(noisy[free] - path[free], axis=1).mean()
    err_after = np.linalg.norm(out.wrist_pos[free] - path[free], axis=1).mean()
    assert err_after < 0.5 * err_before
    assert np.abs(out.hand_pose[free] - 0.3).mean() < 0.5 * np.abs(theta[free] - 0.3).mean()
    clean = smooth_free(HandState(theta, rot, path.copy()), obj_rot, obj_pos, frames, 7, 3.0)
    assert np.abs(clean.wrist_pos - path).max() < 2e-3  # a smooth reach is kept


def test_propagation_filter_and_smoothing_ignore_a_jump() -> None:
    """A 10-frame tracker jump inside a contact run: the run-median ignores it."""
    t = np.arange(60)
    frames = (t >= 10) & (t < 50)
    delta = np.zeros((60, 3))
    delta[frames] = 0.002
    delta[25:35] = 0.08  # the jump
    out = filtered_increments(delta, frames, 25, 3.0)
    assert np.abs(out[frames] - 0.002).max() < 1e-9
    assert np.array_equal(out[~frames], delta[~frames])
    # the smoothed hand follows the object through the jump
    rot = np.tile(np.eye(3), (60, 1, 1))
    obj = np.zeros((60, 3))
    obj[25:35, 0] = 0.08
    state = HandState(np.zeros((60, 15, 3)), rot.copy(), np.tile([0.1, 0.0, 0.0], (60, 1)))
    smooth = smooth_relative(state, rot, obj, frames, 25, 3.0)
    np.testing.assert_allclose(smooth.wrist_pos[frames] - obj[frames], [[0.1, 0, 0]] * 40,
                               atol=1e-9)
    np.testing.assert_array_equal(smooth.wrist_pos[~frames], state.wrist_pos[~frames])


def test_ablation_skip_is_identity_with_contact_flags(orange_gt: HumanDemo) -> None:
    from v2p_envs.refine.geometric import detect_contacts

    res = refine_geometric(orange_gt, dataclasses.replace(FAST, stages=()))
    np.testing.assert_array_equal(res.demo.keypoints, orange_gt.keypoints)
    assert "skipped" in res.demo.history[-1]
    # the geometry is untouched, but the squeeze phase downstream needs contact flags
    assert res.demo.contact is not None and res.demo.contact.any()
    np.testing.assert_array_equal(res.demo.contact, detect_contacts(orange_gt, FAST))
    # on GT the rule finds the hold (measured 80% frame agreement: the rule is stricter at
    # the ends of the hold, where the GT fingers are still closing)
    agree = (res.demo.contact.any(1) == orange_gt.contact.any(1)).mean()
    assert agree > 0.75


def test_bad_input_errors(orange_gt: HumanDemo) -> None:
    with pytest.raises(ValueError, match="object"):
        refine_geometric(orange_gt.replace(object_names=(), object_pose=None))
    with pytest.raises(ValueError, match="hand_pose"):
        refine_geometric(orange_gt.replace(hand_pose=None))
    with pytest.raises(ValueError, match="manipulated object"):
        plate = orange_gt.replace(object_names=("plate",),
                                  object_pose=np.array(orange_gt.object_pose[:, 1:]))
        refine_geometric(plate)
    with pytest.raises(ValueError, match="object"):
        refine_geometric(orange_gt.replace(task="", object_names=(), object_pose=None))
    bad = np.array(orange_gt.wrist_pos)
    bad[3, 1] = np.nan
    with pytest.raises(DemoValidationError, match="finite"):
        orange_gt.replace(wrist_pos=bad)  # NaN never reaches the optimiser
    with pytest.raises(DemoValidationError, match="shape"):
        orange_gt.replace(hand_pose=np.zeros((40, 16, 3)))
    with pytest.raises(TypeError):
        refine_geometric({"wrist_pos": bad})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="stages"):
        GeometricConfig(stages=("physical",))


def test_refinement_pulls_raw_onto_object() -> None:
    """A short raw clip: penetration and relative error go down."""
    raw, gt = _load("place_orange", "raw"), _load("place_orange", "gt")
    idx = np.flatnonzero(gt.contact.any(1))
    a, b = int(idx[0]) - 5, int(idx[0]) + 45
    raw, gt = _clip(raw, a, b), _clip(gt, a, b)
    res = refine_geometric(raw, FAST)
    before, after = relative_error(raw, gt).mean(), relative_error(res.demo, gt).mean()
    assert after < 0.5 * before, (before, after)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_shipped_refined_matches_raw_file(task: str) -> None:
    """The shipped refined demo records the hash of the shipped raw file it came from."""
    from v2p_envs.io import file_sha256
    from v2p_envs.refine.run import recorded_raw_sha

    path = TRAJ / task / "human_refined.npz"
    if not path.is_file():
        pytest.skip("no shipped human_refined.npz")
    assert recorded_raw_sha(path) == file_sha256(TRAJ / task / "human_raw.npz")
    demo = HumanDemo.load(path)
    assert demo.source == "refined" and demo.contact is not None


@pytest.mark.slow
@pytest.mark.parametrize("task", TASK_NAMES)
def test_shipped_refined_is_a_regeneration(task: str) -> None:
    """Determinism: refining the shipped raw file twice gives the same demo bit for bit; the
    shipped refined file is that demo as made on another CPU.

    Across CPUs only close: torch's float64 kernels round differently (AVX2 vs AVX-512) and
    C1's accept/reject and contact decisions amplify it (measured on an AVX2 machine against the
    shipped files, the same at the previous commit: wrist up to 22 mm on hold_microphone, 12-13
    mm on stack_blocks and use_brush, < 3 mm on the others)."""
    from v2p_envs.io import file_sha256

    shipped = HumanDemo.load(TRAJ / task / "human_refined.npz")
    raw_path = TRAJ / task / "human_raw.npz"
    again = refine_geometric(HumanDemo.load(raw_path), raw_file_sha256=file_sha256(raw_path))
    twice = refine_geometric(HumanDemo.load(raw_path), raw_file_sha256=file_sha256(raw_path))
    for f in ("wrist_pos", "wrist_quat", "hand_pose", "keypoints", "contact"):
        np.testing.assert_array_equal(getattr(again.demo, f), getattr(twice.demo, f))
    np.testing.assert_allclose(again.demo.wrist_pos, shipped.wrist_pos, atol=0.03, rtol=0)
    agree = (again.demo.contact.any(1) == shipped.contact.any(1)).mean()
    assert agree >= 0.9, f"contact frames agree on {agree:.0%} only"


def test_determinism_on_a_clip(orange_gt: HumanDemo) -> None:
    rng = np.random.default_rng(2)
    noisy = orange_gt.replace(wrist_pos=orange_gt.wrist_pos + rng.normal(0, 0.003, (40, 3)))
    a, b = refine_geometric(noisy, FAST).demo, refine_geometric(noisy, FAST).demo
    np.testing.assert_array_equal(a.keypoints, b.keypoints)
    np.testing.assert_array_equal(a.contact, b.contact)


def test_cli_refine_physical_needs_a_hand(capsys: pytest.CaptureFixture[str]) -> None:
    from v2p_envs.cli import main

    assert main(["refine", "--stage", "physical", "--task", "hammer"]) == 2
    assert "--hand" in capsys.readouterr().err


def test_cli_refine_physical_writes_a_c2_reference(tmp_path) -> None:
    import shutil

    from v2p_envs.cli import main
    from v2p_envs.demo import RobotDemo
    from v2p_envs.references import reference_path

    (tmp_path / "place_orange").mkdir()
    shutil.copy(reference_path("place_orange", "arti_mano", "gt"), tmp_path / "place_orange")
    assert main(["refine", "--stage", "physical", "--task", "place_orange", "--hand",
                 "arti_mano", "--from", str(tmp_path)]) == 0
    out = RobotDemo.load(tmp_path / "place_orange" / "arti_mano_gt_c2.npz")
    assert out.quality["physical"]["stable_fraction_after"] >= 0.9


def test_cli_refine_writes_demo_and_report(tmp_path, orange_gt: HumanDemo) -> None:
    from v2p_envs.cli import main

    src = tmp_path / "src"
    raw = _load("place_orange", "raw")
    idx = np.flatnonzero(_load("place_orange", "gt").contact.any(1))
    _clip(raw, int(idx[0]) - 5, int(idx[0]) + 25).save(src / "place_orange" / "human_raw.npz")
    out = tmp_path / "out"
    code = main(["refine", "--stage", "geometric", "--task", "place_orange", "--from", str(src),
                 "-o", str(out), "--no-png"])
    assert code == 0
    demo = HumanDemo.load(out / "place_orange" / "human_refined.npz")
    assert demo.history[-1]["raw_file_sha256"]
    assert (out / "refine_report.json").is_file() and (out / "refine_report.md").is_file()


def _table_height(model: HandObjectModel, state: HandState) -> np.ndarray:
    """Lowest collision-point surface height above the table top (T,), metres."""
    import torch

    with torch.no_grad():
        _, pts = model.all_points(model.frames(*state.tensors()))
        return (pts[..., 2] - model.radii).min(-1).values.numpy()


def test_resolution_lifts_a_hand_out_of_the_table_only_with_the_table_term() -> None:
    """Approach frames lowered until the hand is 6 mm into the table top, far from the orange:
    the resolution pass lifts them to within resolve_depth of it; without the table term the
    hand is left where it is."""
    demo = _clip(_load("place_orange", "gt"), 0, 40)
    model = HandObjectModel(demo)
    state = HandState.of(demo)
    idx = np.arange(4)  # approach frames, moved 25 cm aside and down into the table
    state.wrist_pos[:, 1] += 0.25
    state.wrist_pos[:, 2] -= _table_height(model, state)[idx].min() + 0.006
    assert _table_height(model, state)[idx].min() == pytest.approx(-0.006, abs=1e-9)
    assert clearance_min(model, state)[idx].min() > 0.01  # nowhere near the orange
    contact = np.zeros((len(idx), 5), bool)
    for on in (True, False):
        cfg = dataclasses.replace(FAST, table_term=on)
        delta, _ = resolve_stage(model, state, idx, contact, cfg)
        out = apply_local(HandState(state.hand_pose[idx], state.wrist_rot[idx],
                                    state.wrist_pos[idx]), delta)
        after = _table_height(model, HandState(
            np.concatenate([out.hand_pose, state.hand_pose[4:]]),
            np.concatenate([out.wrist_rot, state.wrist_rot[4:]]),
            np.concatenate([out.wrist_pos, state.wrist_pos[4:]])))[idx]
        if on:
            assert after.min() >= -cfg.resolve_depth_m - 5e-4
            assert clearance_min(model, HandState(
                np.concatenate([out.hand_pose, state.hand_pose[4:]]),
                np.concatenate([out.wrist_rot, state.wrist_rot[4:]]),
                np.concatenate([out.wrist_pos, state.wrist_pos[4:]])), table=True)[idx].min() \
                >= -cfg.resolve_depth_m - 5e-4
        else:
            assert after.min() < -0.005
