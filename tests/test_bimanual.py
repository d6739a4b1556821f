"""Bimanual data contract (v2p_envs/bimanual.py) and task registry (v2p_envs/bimanual_tasks.py)."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from v2p_envs.bimanual import (
    BIMANUAL_HUMAN_SCHEMA,
    BIMANUAL_ROBOT_SCHEMA,
    BimanualDemo,
    bimanual_from_hands,
    load_bimanual,
)
from v2p_envs.bimanual_tasks import BIMANUAL_TASK_NAMES, get_bimanual_task
from v2p_envs.demo import DemoValidationError, HumanDemo, RobotDemo, load_demo
from v2p_envs.tasks import UnknownTaskError, get_task


def _human(side: str, n: int = 6, task: str = "open_jar", seed: int = 0) -> HumanDemo:
    rng = np.random.default_rng(seed)
    pose = np.zeros((n, 2, 7))
    pose[..., 3] = 1.0
    pose[..., :3] = [[-0.05, -0.04, 0.0], [-0.05, -0.04, 0.12]]  # the lid on the jar
    return HumanDemo(task=f"{task}/{side}" if task else "", fps=30.0,
                     wrist_pos=rng.normal(size=(n, 3)), wrist_quat=np.tile([1.0, 0, 0, 0], (n, 1)),
                     keypoints=rng.normal(size=(n, 21, 3)), hand_pose=np.zeros((n, 15, 3)),
                     object_names=("jar", "lid"), object_pose=pose, side=side)


def _robot(side: str, n: int = 6) -> RobotDemo:
    human = _human(side, n)
    return RobotDemo(hand="arti_mano", task=human.task, fps=30.0, qpos=np.zeros((n, 8)),
                     joint_names=("a", "b"), tip_pos=np.zeros((n, 5, 3)),
                     keypoint_pos=np.zeros((n, 4, 3)), object_names=human.object_names,
                     object_pose=human.object_pose, side=side, quality={"retarget": {"x": 1.0}})


def test_human_pair_round_trips_with_shared_objects_stored_once(tmp_path):
    pair = BimanualDemo(_human("right"), _human("left", seed=1))
    assert pair.task == "open_jar" and pair.n_frames == 6 and pair.object_names == ("jar", "lid")
    path = pair.save(tmp_path / "pair.npz")
    names = set(zipfile.ZipFile(path).namelist())
    assert {"schema.npy", "object_pose.npy", "right/schema.npy", "left/wrist_pos.npy"} <= names
    assert "right/object_pose.npy" not in names and "left/fps.npy" not in names
    back = load_bimanual(path)
    assert back.schema == BIMANUAL_HUMAN_SCHEMA
    assert back.content_hash() == pair.content_hash()
    np.testing.assert_array_equal(back.left.keypoints, pair.left.keypoints)
    assert back.left.task == "open_jar/left" and back.right.side == "right"


def test_robot_pair_round_trips(tmp_path):
    pair = BimanualDemo(_robot("right"), _robot("left"))
    back = BimanualDemo.load(pair.save(tmp_path / "r.npz"))
    assert back.schema == BIMANUAL_ROBOT_SCHEMA and isinstance(back.left, RobotDemo)
    assert back.left.quality == {"retarget": {"x": 1.0}}
    assert back.content_hash() == pair.content_hash()


def test_single_hand_files_are_unchanged_and_say_where_a_pair_loads(tmp_path):
    one = _human("right")
    path = one.save(tmp_path / "one.npz")
    assert load_demo(path).content_hash() == one.content_hash()
    pair_path = BimanualDemo(_human("right"), _human("left")).save(tmp_path / "pair.npz")
    with pytest.raises(DemoValidationError, match="load_bimanual"):
        load_demo(pair_path)
    with pytest.raises(DemoValidationError, match="schema"):
        load_bimanual(path)  # a v2p.human/1 file is not a pair


@pytest.mark.parametrize(("make", "field"), [
    (lambda: BimanualDemo(_human("right"), _human("right")), "left/side"),
    (lambda: BimanualDemo(_human("left"), _human("right")), "right/side"),
    (lambda: BimanualDemo(_human("right"), _human("left", n=5)), "left/(frames)"),
    (lambda: BimanualDemo(_human("right"), _human("left").replace(fps=25.0)), "left/fps"),
    (lambda: BimanualDemo(_human("right"), _human("left", task="")), "left/task"),
    (lambda: BimanualDemo(_human("right"), _robot("left")), "(blocks)"),
    (lambda: bimanual_from_hands(_human("left"), _human("left")), "(sides)"),
])
def test_invalid_pairs_name_the_problem(make, field):
    with pytest.raises(DemoValidationError) as info:
        make()
    assert info.value.field == field


def test_shared_object_pose_must_agree():
    left = _human("left")
    moved = np.array(left.object_pose)
    moved[3, 1, 2] += 0.01
    with pytest.raises(DemoValidationError, match="left/object_pose.*0.01"):
        BimanualDemo(_human("right"), left.replace(object_pose=moved))
    pair = bimanual_from_hands(left, _human("right"))
    assert pair.right.side == "right"
    assert pair.with_objects(moved).left.object_pose[3, 1, 2] == pytest.approx(0.13)


def test_bad_block_in_a_file_is_named_with_its_prefix(tmp_path):
    pair = BimanualDemo(_human("right"), _human("left"))
    arrays = pair._to_arrays()
    arrays["left/wrist_pos"] = arrays["left/wrist_pos"][:, :2]
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(DemoValidationError, match=r"bad.npz: field 'left/wrist_pos'"):
        load_bimanual(tmp_path / "bad.npz")
    arrays = pair._to_arrays()
    arrays["object_pose"] = arrays["object_pose"] * np.nan
    np.savez(tmp_path / "nan.npz", **arrays)
    with pytest.raises(DemoValidationError) as info:
        load_bimanual(tmp_path / "nan.npz")
    assert info.value.field == "object_pose"  # shared: no prefix
    arrays = {k: v for k, v in pair._to_arrays().items() if not k.startswith("left/")}
    np.savez(tmp_path / "one.npz", **arrays)
    with pytest.raises(DemoValidationError, match="left/\\(block\\)"):
        load_bimanual(tmp_path / "one.npz")


def test_failed_save_keeps_the_previous_file(tmp_path, monkeypatch):
    pair = BimanualDemo(_human("right"), _human("left"))
    path = pair.save(tmp_path / "pair.npz")
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(OSError, match="disk full"):
        BimanualDemo(_human("right", seed=3), _human("left")).save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["pair.npz"]


def test_tasks_and_their_hand_views():
    assert len(BIMANUAL_TASK_NAMES) == 4
    for key in BIMANUAL_TASK_NAMES:
        spec = get_bimanual_task(key)
        assert get_bimanual_task(spec.env_name) is spec
        for side in ("right", "left"):
            view = get_task(f"{key}/{side}")
            assert view.manipulated.name == spec.role(side).object
            assert {o.name for o in view.objects} == {o.name for o in spec.objects}
            assert get_task(f"{spec.env_name}/{side}").name == view.name
    with pytest.raises(UnknownTaskError, match="known tasks"):
        get_task("open_jar/middle")
    with pytest.raises(UnknownTaskError):
        get_task("open_jar")  # a bimanual task is not a single-hand one


# --------------------------------------------------------------------------- scripts and scene
@pytest.mark.parametrize("task", BIMANUAL_TASK_NAMES)
def test_scripts_rest_a_hands_object_while_it_grasps_or_lets_go(task):
    from v2p_envs.synth.bimanual_motion import bimanual_path

    path = bimanual_path(task)
    spec = get_bimanual_task(task)
    assert path.pose.shape == (len(path.times_s), len(spec.objects), 7)
    np.testing.assert_allclose(np.linalg.norm(path.pose[..., 3:], axis=-1), 1.0, atol=1e-9)
    for side in ("right", "left"):
        states = np.array(path.state[side])
        k = path.object_names.index(spec.role(side).object)
        for name in ("approach", "close", "release"):
            idx = np.flatnonzero(states == name)
            assert len(idx), f"{side} never does {name}"
            runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
            for run in runs:
                assert np.ptp(path.pose[run, k], axis=0).max() < 1e-9, (side, name)
        held = np.flatnonzero(states == "hold")
        assert np.flatnonzero(states == "close")[-1] < held[0] < held[-1]
        assert np.flatnonzero(states == "release")[0] > held[-1]
    moved = np.linalg.norm(path.pose[:, :, :3] - path.pose[:1, :, :3], axis=-1).max(0)
    assert moved.max() > 0.05  # something is carried (open_jar's jar is only steadied)


def test_handover_has_both_hands_on_the_bar_between_the_grasps():
    from v2p_envs.synth.bimanual_motion import bimanual_path

    path = bimanual_path("handover_bar")
    right, left = np.array(path.state["right"]), np.array(path.state["left"])
    both = np.flatnonzero((right == "hold") & (left == "close"))
    assert len(both) > 10
    assert (left[: np.flatnonzero(right == "hold")[0]] == "far").all()  # left waits
    assert (right[np.flatnonzero(left == "release")] == "away").all()
    bar = path.pose[:, 0, :3]
    assert bar[0, 0] > 0.05 and bar[-1, 0] < -0.05  # right half of the table to the left half


def _parked(side: str, hand, object_pose: np.ndarray, task: str = "open_jar") -> RobotDemo:
    n = len(object_pose)
    qpos = np.zeros((n, 6 + hand.n_joints))
    qpos[:, :3] = [0.3 if side == "right" else -0.3, -0.3, 0.4]
    return RobotDemo(hand="arti_mano", task=f"{task}/{side}", fps=30.0, qpos=qpos,
                     joint_names=hand.joint_names, tip_pos=np.zeros((n, 5, 3)),
                     keypoint_pos=np.zeros((n, 1, 3)), object_names=("jar", "lid"),
                     object_pose=object_pose, side=side)


def test_two_hand_scene_and_replay_score_every_manipulated_object():
    from v2p_envs.hands import load_hand
    from v2p_envs.sim.bimanual_replay import build_bimanual_scene, replay_bimanual

    hands = {s: load_hand("arti_mano", side=s) for s in ("right", "left")}
    spec, prefixes = build_bimanual_scene("open_jar", hands)
    model = spec.compile()
    assert prefixes == {"right": "right/", "left": "left/"}
    for side in prefixes:
        assert sum(model.actuator(i).name.startswith(f"{side}/") for i in range(model.nu)) == 28
    with pytest.raises(ValueError, match="left hand model"):
        build_bimanual_scene("open_jar", {"right": hands["left"]})

    rest = np.tile(_human("right").object_pose[:1], (12, 1, 1))  # the lid resting on the jar
    pair = BimanualDemo(*(_parked(s, hands[s], rest) for s in ("right", "left")))
    result = replay_bimanual(pair)
    assert result.success
    assert max(e.max() for e in result.pos_error_m.values()) < 0.002
    moved = rest.copy()
    moved[6:, 1, 2] += 0.05  # the reference lifts the lid, no hand does
    result = replay_bimanual(pair, object_reference=moved)
    summary = result.summary()
    assert not result.success
    assert summary["lid"]["first_failure_frame"] == 6
    assert summary["jar"]["first_failure_frame"] is None


@pytest.mark.slow
def test_lift_box_gt_is_mirrored_and_feasible_on_arti_mano(tmp_path):
    from v2p_envs.synth.bimanual_gt import build_bimanual_gt, feasibility

    # the benchmark's --seed 1 draw (docs/bimanual.md: feasibility depends on the grasp draw)
    gt = build_bimanual_gt("lift_box", np.random.default_rng([1, 2]))
    at = np.flatnonzero(gt.right.contact.all(1))[0]  # both hands close together
    assert gt.left.contact[at].all()
    # the left hand mirrors the right on the box's two ends
    assert gt.right.wrist_pos[at, 0] > 0.1 and gt.left.wrist_pos[at, 0] < -0.1
    np.testing.assert_allclose(gt.left.wrist_pos[at, 0], -gt.right.wrist_pos[at, 0], atol=0.03)
    back = load_bimanual(gt.save(tmp_path / "gt.npz"))
    assert back.content_hash() == gt.content_hash()
    assert feasibility(back)["success"]
