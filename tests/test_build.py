"""`v2p build`: references from the shipped human demos, resumable, atomic."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from v2p_envs.demo import RobotDemo
from v2p_envs.paths import data_dir
from v2p_envs.pipeline import build_references, default_plan
from v2p_envs.references import reference_path


@pytest.fixture()
def root(tmp_path):
    src = data_dir("trajectories") / "place_orange"
    dst = tmp_path / "place_orange"
    dst.mkdir()
    for name in ("human_gt.npz", "human_raw.npz", "human_refined.npz"):
        if (src / name).is_file():
            shutil.copy(src / name, dst / name)
    return tmp_path


@pytest.mark.parametrize("variant", ["gt_no_c2", "gt"])
def test_gt_reference_build_is_resumable_and_reproduces_the_shipped_file(root, variant):
    plan = [("place_orange", "inspire", variant)]
    (path,) = build_references(plan, root, progress=False)
    assert path == reference_path("place_orange", "inspire", variant, root)
    assert build_references(plan, root, progress=False) == []  # up to date: skipped
    built = RobotDemo.load(path)
    # deterministic on one machine: a forced rebuild is bit-identical
    (again,) = build_references(plan, root, force=True, progress=False)
    np.testing.assert_array_equal(RobotDemo.load(again).qpos, built.qpos)
    np.testing.assert_array_equal(RobotDemo.load(again).target_qpos, built.target_qpos)
    # across machines only close: float64 kernels round differently (AVX2 vs AVX-512), the
    # retarget's solve carries 1e-16 into 1.4e-3 rad and C2's discrete decisions further (the
    # shipped files were built on another CPU; measured on this one: 1.4e-3 / 3.4e-2 rad)
    shipped = RobotDemo.load(reference_path("place_orange", "inspire", variant))
    tol = {"gt_no_c2": 5e-3, "gt": 0.1}[variant]
    np.testing.assert_allclose(built.qpos, shipped.qpos, atol=tol, rtol=0)
    np.testing.assert_allclose(built.target_qpos, shipped.target_qpos, atol=tol, rtol=0)
    path.write_bytes(b"not an npz")  # a corrupt file is rebuilt, not trusted
    assert build_references(plan, root, progress=False) == [path]
    RobotDemo.load(path)


def test_default_plan_has_full_and_gt_everywhere_and_ablations_for_xhand():
    plan = default_plan(["hammer"], ["xhand", "allegro"])
    assert ("hammer", "allegro", "full") in plan and ("hammer", "allegro", "gt") in plan
    assert ("hammer", "allegro", "gt_no_c2") in plan
    assert {v for t, h, v in plan if h == "xhand"} == {"full", "gt", "gt_no_c2", "no_c1", "no_c2",
                                                       "raw"}
    assert not [v for t, h, v in plan if h == "allegro" and v in ("no_c1", "no_c2", "raw")]


@pytest.mark.slow
def test_full_chain_for_one_task_and_hand(root):
    (path,) = build_references([("place_orange", "xhand", "full")], root, progress=False)
    robot = RobotDemo.load(path)
    stages = [h["stage"] for h in robot.history]
    assert stages[-4:] == ["retarget", "squeeze_phase", "refine_physical", "reference"]
    assert "refine_geometric" in stages
    q = robot.quality["physical"]
    assert 0.0 <= q["stable_fraction_before"] <= 1.0 and q["time_s"] > 0


def test_c1_variant_is_rebuilt_when_the_refined_demo_changes(root):
    from v2p_envs.demo import HumanDemo

    plan = [("place_orange", "inspire", "no_c2")]  # raw -> C1 (the shipped file) -> retarget
    (path,) = build_references(plan, root, progress=False)
    assert build_references(plan, root, progress=False) == []
    refined_path = root / "place_orange" / "human_refined.npz"
    refined = HumanDemo.load(refined_path)
    refined.replace(wrist_pos=refined.wrist_pos + 0.001).save(refined_path)  # a changed C1
    assert build_references(plan, root, progress=False) == [path]
    moved = RobotDemo.load(path)
    assert moved.quality["source_refined"] == HumanDemo.load(refined_path).data_hash()
    # a regeneration that only changed its recorded timings rebuilds nothing
    again = HumanDemo.load(refined_path)
    history = again.history[:-1] + ({**again.history[-1], "timings_s": {"total_s": -1.0}},)
    again.replace(history=history).save(refined_path)
    assert build_references(plan, root, progress=False) == []


def test_every_shipped_squeezed_variant_has_its_squeeze_phase():
    """Variants with C2 (full, gt, no_c1) carry squeezed PD targets; the rest have none."""
    from v2p_envs.tasks import TASK_NAMES

    for task in TASK_NAMES:
        for hand in ("xhand", "allegro", "inspire", "shadow", "arti_mano"):
            variants = ("full", "gt", "gt_no_c2") + (
                ("no_c1", "no_c2", "raw") if hand == "xhand" else ())
            for variant in variants:
                robot = RobotDemo.load(reference_path(task, hand, variant))
                stages = [h["stage"] for h in robot.history]
                squeezed = variant in ("full", "gt", "gt_no_c2", "no_c1")
                assert ("squeeze_phase" in stages) == squeezed, (task, hand, variant, stages)
                assert (robot.target_qpos is not None) == squeezed, (task, hand, variant)


def test_perceived_variant_starts_from_the_perceived_demo_and_perceives_it_once(root,
                                                                                monkeypatch):
    """``perceived``: the full chain on human_perceived.npz (``v2p build`` perceives it from the
    GT demo when missing and keeps it), never on the error model's human_raw.npz."""
    from v2p_envs import pipeline
    from v2p_envs.cli import main
    from v2p_envs.demo import HumanDemo
    from v2p_envs.synth import perceived

    plan = [("place_orange", "xhand", "perceived")]
    with pytest.raises(FileNotFoundError, match="--variant perceived"):
        build_references(plan, root, progress=False)  # the library does not perceive
    gt = HumanDemo.load(root / "place_orange" / "human_gt.npz")
    stand_in = gt.replace(wrist_pos=gt.wrist_pos + 0.002)  # what the video tracker would give
    calls, seen = [], []
    monkeypatch.setattr(perceived, "perceive_task", lambda demo, progress=False: (
        calls.append(demo.content_hash()) or stand_in))
    shipped = RobotDemo.load(reference_path("place_orange", "xhand", "full"))

    def chain(human, hand, variant, refined=None):
        seen.append((human.content_hash(), variant, refined.content_hash()))
        return shipped

    monkeypatch.setattr(pipeline, "estimate_reference", chain)
    monkeypatch.setattr(pipeline, "_refined_for", lambda human, path: human)
    args = ["build", "--task", "place_orange", "--hand", "xhand", "--variant", "perceived",
            "-o", str(root)]
    assert main(args) == 0
    path = reference_path("place_orange", "xhand", "perceived", root)
    assert path.name == "xhand_perceived.npz" and calls == [gt.content_hash()]
    saved = HumanDemo.load(root / "place_orange" / "human_perceived.npz")
    assert seen == [(saved.content_hash(), "perceived", saved.content_hash())]
    assert RobotDemo.load(path).quality["source_demo_root"] == saved.content_hash()
    assert main([*args, "--force"]) == 0
    assert len(calls) == 1 and len(seen) == 2  # rebuilt, but not perceived again
