"""The task registry: names, scenes on the table without overlaps, thresholds, validation."""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
import subprocess
import sys

import fcl
import mujoco
import numpy as np
import pytest
import trimesh

from v2p_envs.objects import OBJECT_NAMES, UnknownObjectError, get_object
from v2p_envs.tasks import (
    GRASP_TYPES,
    TASK_ENV_NAMES,
    TASK_NAMES,
    Keyframe,
    TaskObject,
    TaskSpec,
    UnknownTaskError,
    get_task,
)

PAPER_TASKS = {  # the ablation table of the paper, in its order
    "stack_blocks": ("StackBlocks", "Stacking Blocks"),
    "pour_cup": ("PourCup", "Pouring water (cup)"),
    "place_orange": ("PlaceOrange", "Placing orange"),
    "pour_mug": ("PourMug", "Pouring water (mug)"),
    "use_brush": ("UseBrush", "Using brush"),
    "hammer": ("Hammer", "Hammering"),
    "use_toothbrush": ("UseToothbrush", "Using Toothbrush"),
    "hold_microphone": ("HoldMicrophone", "Holding Microphone"),
}
NEEDS_TARGET = {"stack_blocks": "block", "pour_cup": "bowl", "place_orange": "plate",
                "pour_mug": "glass", "hammer": "board"}  # fmt: skip


def _pose(pos, quat) -> np.ndarray:
    mat = trimesh.transformations.quaternion_matrix(quat)
    mat[:3, 3] = pos
    return mat


def _min_distance(a: list, b: list) -> float:
    request = fcl.DistanceRequest(enable_signed_distance=True)
    return min(fcl.distance(x, y, request, fcl.DistanceResult()) for x in a for y in b)


def test_names_and_lookup() -> None:
    assert TASK_NAMES == tuple(PAPER_TASKS)
    assert TASK_ENV_NAMES == tuple(env for env, _ in PAPER_TASKS.values())
    for key, (env_name, title) in PAPER_TASKS.items():
        task = get_task(key)
        assert get_task(env_name) is task
        assert (task.name, task.env_name, task.title) == (key, env_name, title)
        assert re.fullmatch(r"[a-z]+(_[a-z]+)*", key) and re.fullmatch(r"([A-Z][a-z]+)+", env_name)
        assert task.env_id("XHand") == f"V2P/{env_name}-XHand-v0"


@pytest.mark.parametrize("bad", ["unknown", "Place_Orange", "placeorange", "V2P/PlaceOrange"])
def test_unknown_task_raises_listing_known(bad: str) -> None:
    with pytest.raises(UnknownTaskError) as info:
        get_task(bad)
    assert isinstance(info.value, ValueError)
    for key, (env_name, _) in PAPER_TASKS.items():
        assert key in str(info.value) and env_name in str(info.value)


def test_import_is_cheap() -> None:
    code = (
        "import sys, v2p_envs.tasks; print(sorted({'trimesh','fcl','mujoco'} & set(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("key", TASK_NAMES)
def test_task_spec_fields(key: str) -> None:
    task = get_task(key)
    assert task.manipulated.role == "manipulated" and task.manipulated.free
    assert sum(o.role == "manipulated" for o in task.objects) == 1
    assert all(o.object_name in OBJECT_NAMES for o in task.objects)
    assert task.object(task.manipulated.name) is task.manipulated
    with pytest.raises(KeyError):
        task.object("nothing")
    if key in NEEDS_TARGET:
        assert [t.object_name for t in task.targets] == [NEEDS_TARGET[key]]
    assert task.success_pos_m == pytest.approx(0.02)
    assert task.success_rot_rad == pytest.approx(math.radians(30.0))
    assert task.grasp_type in GRASP_TYPES
    assert len(task.description) > 40
    assert np.linalg.norm(task.approach_dir) == pytest.approx(1.0)
    assert task.keyframes == ()  # filled by the motion scripts (synthesis stage)
    with pytest.raises(dataclasses.FrozenInstanceError):
        task.name = "x"  # type: ignore[misc]


@pytest.mark.parametrize("key", TASK_NAMES)
def test_layout_on_table_near_origin_without_overlaps(key: str) -> None:
    task = get_task(key)
    placed = []
    for tobj in task.objects:
        obj = get_object(tobj.object_name)
        pose = _pose(tobj.initial_pos, tobj.initial_quat)
        vertices = trimesh.transform_points(obj.mesh().vertices, pose)
        assert vertices[:, 2].min() == pytest.approx(0.0, abs=5e-4), tobj.name  # on the table
        assert np.linalg.norm(vertices[:, :2], axis=1).max() < 0.35, tobj.name
        assert np.linalg.norm(tobj.initial_pos[:2]) <= 0.3
        placed.append((tobj, obj.fcl_objects(pose)))
    for (ta, a), (tb, b) in itertools.combinations(placed, 2):
        gap = _min_distance(a, b)
        if "static" in (ta.role, tb.role) and gap < 1e-3:  # resting on a support (a tool rest)
            assert gap > -5e-4, (ta.name, tb.name)
        else:
            assert gap > 0.02, (ta.name, tb.name)  # room for the fingers
    for tobj, fcl_objs in placed:
        supports = [b for t, b in placed if t is not tobj and t.role == "static"
                    and _min_distance(fcl_objs, b) < 1e-3]
        if not supports:  # upright on the table: a yaw about z only
            w, x, y, _ = tobj.initial_quat
            obj = get_object(tobj.object_name)
            assert x == y == 0.0 and tobj.initial_pos[2] == pytest.approx(obj.rest_height)
    # The manipulated object starts on the hand's side (x > 0, y < 0) of the table.
    x, y, _ = task.manipulated.initial_pos
    assert x > 0.0 and y < 0.0


@pytest.mark.parametrize("key", [k for k in TASK_NAMES if get_task(k).goal_pos is not None])
def test_goal_pose_is_supported_and_free_of_penetration(key: str) -> None:
    task = get_task(key)
    manip = task.manipulated
    obj = get_object(manip.object_name)
    pose = _pose(task.goal_pos, task.goal_quat or manip.initial_quat)
    at_goal = obj.fcl_objects(pose)
    gaps = [_min_distance(at_goal, get_object(o.object_name).fcl_objects(
                _pose(o.initial_pos, o.initial_quat))) for o in task.targets]  # fmt: skip
    assert all(g > -1e-6 for g in gaps)  # no penetration
    lowest = trimesh.transform_points(obj.mesh().vertices, pose)[:, 2].min()
    assert abs(lowest) < 5e-4 or min(gaps, default=1.0) < 1e-3  # on the table or on a target


@pytest.mark.parametrize("key", TASK_NAMES)
def test_scene_compiles_and_settles_without_contacts_between_objects(key: str) -> None:
    task = get_task(key)
    spec = mujoco.MjSpec()
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1.0, 1.0, 0.01])
    for tobj in task.objects:
        body = spec.worldbody.add_body(name=tobj.name, pos=list(tobj.initial_pos),
                                       quat=list(tobj.initial_quat))  # fmt: skip
        if tobj.free:
            body.add_freejoint()
        get_object(tobj.object_name).add_to_body(body, prefix=f"{tobj.name}/", rgba=tobj.rgba)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    table = model.geom("table").id
    supports = {model.body(o.name).id for o in task.objects if o.role == "static"}
    for contact in data.contact[: data.ncon]:  # on the table, or on a support (a tool rest)
        bodies = {model.geom_bodyid[contact.geom1], model.geom_bodyid[contact.geom2]}
        assert table in (contact.geom1, contact.geom2) or bodies & supports
    start = data.xpos.copy()
    mujoco.mj_step(model, data, nstep=250)
    np.testing.assert_allclose(data.xpos, start, atol=2e-3)


def test_validation_errors() -> None:
    cup = TaskObject("cup", "cup", "manipulated", (0.0, 0.0, 0.0))
    with pytest.raises(UnknownObjectError):
        TaskObject("x", "teapot", "manipulated", (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="role"):
        TaskObject("x", "cup", "tool", (0.0, 0.0, 0.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="quaternion"):
        TaskObject("x", "cup", "target", (0.0, 0.0, 0.0), (1.0, 1.0, 0.0, 0.0))
    base = get_task("pour_cup")
    with pytest.raises(ValueError, match="exactly one manipulated"):
        dataclasses.replace(base, objects=(cup, dataclasses.replace(cup, name="cup2")))
    with pytest.raises(ValueError, match="duplicate"):
        dataclasses.replace(base, objects=(cup, dataclasses.replace(cup, role="static")))
    with pytest.raises(ValueError, match="grasp"):
        dataclasses.replace(base, grasp_type="claw")
    with pytest.raises(ValueError, match="unit vector"):
        dataclasses.replace(base, approach_dir=(1.0, 1.0, 0.0))
    with pytest.raises(ValueError, match="phase"):
        Keyframe("wiggle", 0.0, (0.0, 0.0, 0.0))
    keyframes = (Keyframe("approach", 0.0, (0.08, -0.08, 0.0)), Keyframe("lift", 1.0, (0, 0, 0.1)))
    assert dataclasses.replace(base, keyframes=keyframes).keyframes == keyframes
    assert isinstance(base, TaskSpec)
