"""Task objects: one primitive definition gives consistent MuJoCo, trimesh and FCL views."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import fcl
import mujoco
import numpy as np
import pytest
import trimesh

from v2p_envs.objects import OBJECT_NAMES, ObjectDef, Primitive, UnknownObjectError, get_object

# Realistic ranges (mass kg, longest bounding-box side m) from typical real objects.
REALISTIC = {
    "block": ((0.05, 0.15), (0.045, 0.055)),
    "cup": ((0.005, 0.1), (0.08, 0.13)),
    "mug": ((0.25, 0.45), (0.09, 0.13)),
    "orange": ((0.12, 0.2), (0.065, 0.085)),
    "plate": ((0.4, 0.8), (0.24, 0.28)),
    "bowl": ((0.25, 0.6), (0.12, 0.18)),
    "glass": ((0.15, 0.35), (0.09, 0.15)),
    "brush": ((0.08, 0.3), (0.2, 0.35)),
    "hammer": ((0.2, 0.8), (0.25, 0.36)),  # 8 oz tack / light claw hammer up to a 16 oz one
    "toothbrush": ((0.01, 0.03), (0.17, 0.2)),
    "microphone": ((0.2, 0.4), (0.15, 0.2)),
    "board": ((0.1, 0.4), (0.14, 0.2)),
    "toothpaste": ((0.05, 0.2), (0.14, 0.2)),
    "hammer_rest": ((0.03, 0.3), (0.05, 0.12)),
    "bottle": ((0.1, 0.6), (0.15, 0.25)),  # 0.5 l, empty to full
    "jar": ((0.2, 0.6), (0.08, 0.16)),
    "jar_lid": ((0.01, 0.06), (0.06, 0.1)),
    "box": ((0.1, 0.5), (0.2, 0.35)),
    "bar": ((0.05, 0.3), (0.2, 0.35)),
}
# Objects of one material: MuJoCo's centre of mass must match the uniform-density mesh's.
UNIFORM = ("block", "cup", "mug", "orange", "plate", "bowl", "glass")


def fcl_distance(obj: ObjectDef, points: np.ndarray, pose=None) -> np.ndarray:
    """Distance from points to the object's FCL primitives (a point is a radius-0 sphere)."""
    objs, out = obj.fcl_objects(pose), []
    for point in points:
        probe = fcl.CollisionObject(fcl.Sphere(0.0), fcl.Transform(point))
        out.append(min(fcl.distance(o, probe, fcl.DistanceRequest(), fcl.DistanceResult())
                       for o in objs))  # fmt: skip
    return np.array(out)


def test_registry_and_unknown_name() -> None:
    assert len(OBJECT_NAMES) == len(set(OBJECT_NAMES)) >= 8
    for name in OBJECT_NAMES:
        assert get_object(name).name == name
    with pytest.raises(UnknownObjectError, match="known objects: block") as info:
        get_object("teapot")
    assert isinstance(info.value, ValueError)
    assert set(REALISTIC) == set(OBJECT_NAMES)


def test_import_is_cheap() -> None:
    code = (
        "import sys, v2p_envs.objects; print(sorted({'trimesh','fcl','mujoco'} & set(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_primitive_validation() -> None:
    with pytest.raises(ValueError):
        Primitive("cone", (0.1,))  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        Primitive("box", (0.1, 0.1))
    with pytest.raises(ValueError):
        Primitive("sphere", (-0.1,))
    with pytest.raises(ValueError):
        Primitive("box", (0.1, 0.1, 0.1), quat=(1.0, 1.0, 0.0, 0.0))
    obj = get_object("block")
    with pytest.raises(dataclasses.FrozenInstanceError):
        obj.mass_kg = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="cavity_point"):
        dataclasses.replace(obj, hollow=True)


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_mesh_watertight_with_expected_volume(name: str) -> None:
    obj = get_object(name)
    mesh = obj.mesh()
    assert mesh.is_watertight and mesh.is_volume and mesh.body_count == 1
    assert 0.0 < mesh.volume <= obj.primitive_volume_sum * 1.001
    # Monte-Carlo volume of the union of the analytic primitives (overlaps counted once).
    lo, hi = obj.bounding_box()
    rng = np.random.default_rng(0)
    pts = rng.uniform(lo, hi, size=(200_000, 3))
    union_volume = np.mean(obj.signed_distance(pts) < 0.0) * np.prod(hi - lo)
    assert mesh.volume == pytest.approx(union_volume, rel=0.03)
    # Bounds: the mesh is inscribed in the analytic solids (vertices on their surfaces).
    np.testing.assert_allclose(mesh.bounds, np.stack([lo, hi]), atol=5e-4)
    assert mesh.bounds[0, 2] + obj.rest_height == pytest.approx(0.0, abs=5e-4)
    mesh.apply_translation([1.0, 0.0, 0.0])  # a copy: the cached mesh is untouched
    np.testing.assert_allclose(obj.mesh().bounds, np.stack([lo, hi]), atol=5e-4)


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_hollow_objects_are_hollow_with_thin_walls(name: str) -> None:
    obj = get_object(name)
    if not obj.hollow:
        assert obj.cavity_point is None
        return
    mesh = obj.mesh()
    cavity = np.array([obj.cavity_point])
    assert obj.signed_distance(cavity)[0] > 0.005
    assert fcl_distance(obj, cavity)[0] > 0.005
    assert not mesh.contains(cavity)[0]
    assert trimesh.proximity.signed_distance(mesh, cavity)[0] < -0.005  # trimesh: + inside
    lo, hi = obj.bounding_box()
    radius = max(-lo[0], -lo[1], hi[1])  # the handle (if any) is on +x
    assert mesh.volume < 0.5 * math.pi * radius**2 * (hi[2] - lo[2])
    # Walk out from the axis at the cavity's height, away from the handle: one thin wall.
    r = np.linspace(0.0, 1.1 * radius, 2001)
    a = 2.5  # rad
    line = np.stack([r * math.cos(a), r * math.sin(a), np.full_like(r, cavity[0, 2])], axis=1)
    inside = obj.signed_distance(line) < 0.0
    assert np.count_nonzero(np.diff(inside.astype(int))) == 2  # enters and leaves once
    thickness = inside.mean() * r[-1]
    assert 0.001 < thickness < 0.015


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_fcl_analytic_and_trimesh_distances_agree(name: str) -> None:
    obj = get_object(name)
    lo, hi = obj.bounding_box()
    rng = np.random.default_rng(1)
    pts = rng.uniform(lo - 0.03, hi + 0.03, size=(300, 3))
    pts = pts[obj.signed_distance(pts) > 1e-3][:120]
    d_fcl = fcl_distance(obj, pts)
    d_trimesh = -trimesh.proximity.signed_distance(obj.mesh(), pts)  # flip trimesh's sign
    np.testing.assert_allclose(d_fcl, d_trimesh, atol=1e-3)
    np.testing.assert_allclose(obj.distance(pts), d_fcl, atol=1e-6)
    np.testing.assert_allclose(obj.signed_distance(pts), d_fcl, atol=1e-6)
    # Posed FCL objects: world distance of a world point == object-frame distance.
    half = math.radians(35.0) / 2.0
    pos, quat = np.array([0.3, -0.2, 0.1]), np.array([math.cos(half), 0.0, math.sin(half), 0.0])
    rot = trimesh.transformations.quaternion_matrix(quat)[:3, :3]
    np.testing.assert_allclose(fcl_distance(obj, pts[:20] @ rot.T + pos, (pos, quat)),
                               d_fcl[:20], atol=1e-6)  # fmt: skip
    # Inside points: negative (the analytic value bounds the depth from below).
    inner = rng.uniform(lo, hi, size=(2000, 3))
    sd = obj.signed_distance(inner)
    deep = inner[sd < -2e-4]
    assert len(deep) > 0
    assert np.all(obj.distance(deep) == 0.0)
    depth = trimesh.proximity.signed_distance(obj.mesh(), deep[:50])
    assert np.all(depth > 0.0)
    assert np.all(-obj.signed_distance(deep[:50]) <= depth + 1e-3)


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_batched_signed_distance_is_the_min_over_primitives(name: str) -> None:
    obj = get_object(name)
    lo, hi = obj.bounding_box()
    pts = np.random.default_rng(4).uniform(lo - 0.03, hi + 0.03, size=(2000, 3))
    per_primitive = np.min([p.signed_distance(pts) for p in obj.primitives], axis=0)
    np.testing.assert_array_equal(obj.signed_distance(pts), per_primitive)


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_surface_samples_on_surface_with_outward_normals(name: str) -> None:
    obj = get_object(name)
    points, normals = obj.sample_surface(500, np.random.default_rng(2))
    assert points.shape == normals.shape == (500, 3)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
    assert np.abs(obj.signed_distance(points)).max() < 2e-4
    assert np.mean(obj.signed_distance(points + 5e-4 * normals) > 0.0) > 0.99
    assert np.mean(obj.signed_distance(points - 5e-4 * normals) < 0.0) > 0.99
    again, _ = obj.sample_surface(500, np.random.default_rng(2))
    np.testing.assert_array_equal(points, again)


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_realistic_mass_and_size(name: str) -> None:
    obj = get_object(name)
    (m_lo, m_hi), (s_lo, s_hi) = REALISTIC[name]
    lo, hi = obj.bounding_box()
    assert m_lo <= obj.mass_kg <= m_hi
    assert s_lo <= max(hi - lo) <= s_hi
    assert 100.0 < obj.mass_kg / obj.mesh().volume < 8000.0  # kg/m^3: foam to steel
    assert 0.2 <= obj.friction[0] <= 1.5 and len(obj.friction) == 3
    assert len(obj.rgba) == 4 and all(0.0 <= c <= 1.0 for c in obj.rgba)


def _scene(obj: ObjectDef, z: float) -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.002
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1.0, 1.0, 0.01])
    body = spec.worldbody.add_body(name="object", pos=[0.0, 0.0, z])
    body.add_freejoint()
    obj.add_to_body(body, prefix="obj/")
    return spec


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_mujoco_geoms_mass_and_rest_on_table(name: str) -> None:
    obj = get_object(name)
    spec = _scene(obj, obj.rest_height + 0.002)  # dropped from 2 mm
    model = spec.compile()
    body = model.body("object").id
    assert model.body_mass[body] == pytest.approx(obj.mass_kg, rel=1e-9)
    np.testing.assert_allclose(model.body_ipos[body], obj.center_of_mass(), atol=1e-9)
    if name in UNIFORM:
        np.testing.assert_allclose(obj.center_of_mass(), obj.mesh().center_mass, atol=2e-3)
    assert model.ngeom == 1 + len(obj.primitives)
    geom = model.geom(f"obj/{name}_0")
    np.testing.assert_allclose(geom.friction, obj.primitives[0].friction or obj.friction)
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=500)  # 1 s
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
    assert data.qpos[2] == pytest.approx(obj.rest_height, abs=2e-3)
    assert np.linalg.norm(data.qpos[:2]) < 5e-3
    tilt = 2.0 * math.degrees(math.acos(min(1.0, abs(data.qpos[3]))))
    assert tilt < 2.0
    assert np.abs(data.qvel).max() < 1e-2


def test_add_to_body_rgba_override_and_prefix() -> None:
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="a")
    geoms = get_object("hammer").add_to_body(body, prefix="p_", rgba=(0.1, 0.2, 0.3, 1.0))
    assert [g.name for g in geoms] == [f"p_hammer_{i}" for i in range(len(geoms))]
    np.testing.assert_allclose(geoms[0].rgba, (0.1, 0.2, 0.3, 1.0))  # wooden handle
    assert not np.allclose(geoms[1].rgba, (0.1, 0.2, 0.3, 1.0))  # steel head keeps its colour
    spec.compile()


def test_vessel_parts_and_solid_hull() -> None:
    """A vessel's parts are its disc and wall ring (a mug's handle is not); its hull is one
    solid cylinder round them, the handle kept, and contains the cavity."""
    from v2p_envs.objects import get_object

    mug, cup = get_object("mug"), get_object("cup")
    parts = mug.vessel_parts()
    assert parts == tuple(range(25))  # disc + 24 wall boxes; 25-27 are the handle
    hull = mug.solid_hull(parts)
    assert len(hull.primitives) == 1 + 3 and not hull.hollow
    cavity = np.array([mug.cavity_point])
    assert mug.signed_distance(cavity)[0] > 0 and hull.signed_distance(cavity)[0] < 0
    np.testing.assert_allclose(hull.bounding_box()[0], mug.bounding_box()[0], atol=1e-9)
    assert cup.vessel_parts() == tuple(range(len(cup.primitives)))
    with pytest.raises(ValueError, match="not hollow"):
        get_object("orange").vessel_parts()
