"""Object library: splits, parts, mass properties, Drake models, stable poses, file loaders, CLI."""

import json
import math
import warnings

import numpy as np
import pytest
import trimesh

from dexdrake.errors import DexdrakeError
from dexdrake.objects import ObjectSizeWarning, get_object, hand_span, list_objects, object_names
from dexdrake.objects import families, shapes
from dexdrake.objects.inertia import composite
from dexdrake.objects.model import MIN_GRASP_WIDTH

PAPER_YCB_TEST = ("cracker_box", "mustard_bottle", "pudding_box", "mug", "pitcher_base", "bleach_cleanser",
                  "tomato_soup_can", "mini_soccer_ball")
# Library objects allowed to be wider than the hand's span (at its limit by design).
FLAGGED_OVERSIZE = {"mini_soccer_ball"}


@pytest.fixture(autouse=True)
def _cache_in_tmp(tmp_path, monkeypatch):
    monkeypatch.setenv("DEXDRAKE_CACHE_DIR", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def all_objects():
    return list_objects()


# --- library --------------------------------------------------------------------------------------
def test_counts_and_disjoint_splits():
    train, test = object_names("train"), object_names("test")
    assert len(train) >= 60 and len(test) >= 16
    assert not set(train) & set(test)
    assert len(set(train)) == len(train) and len(set(test)) == len(test)
    assert set(PAPER_YCB_TEST) <= set(test)
    assert {"power_drill", "hammer"} <= set(test)
    assert all(o.split == "train" for o in list_objects("train"))
    assert all(o.split == "test" for o in list_objects("test"))
    with pytest.raises(DexdrakeError, match="unknown split"):
        list_objects("validation")


def test_every_object_has_its_family_parts(all_objects):
    for obj in all_objects:
        assert set(families.FAMILY_PARTS[obj.family]) <= set(obj.part_names), obj.name
    train_families = {o.family for o in list_objects("train")}
    assert {"hammer", "mug", "pan", "spray_bottle", "brush", "drill", "bottle", "knife", "spatula",
            "box", "cylinder", "sphere", "capsule", "ellipsoid", "l_shape", "dumbbell"} <= train_families
    hammer = get_object("hammer_00")
    assert hammer.part_names == ("handle", "head")
    mug = get_object("mug_00")
    handle_geometries = [g for g, part in mug.geometry_parts.items() if part == "handle"]
    assert {"handle", "handle_1", "handle_2"} <= set(handle_geometries)
    assert mug.part_of_geometry("mug_00::handle_2") == "handle"
    with pytest.raises(DexdrakeError):
        mug.part_of_geometry("wheel")


def test_size_variations_are_seeded_and_distinct():
    a = families.hammer("h", "train", np.random.default_rng(7))
    b = families.hammer("h", "train", np.random.default_rng(7))
    np.testing.assert_allclose(a.size, b.size)
    assert a.mass == pytest.approx(b.mass)
    sizes = [tuple(np.round(get_object(f"hammer_{i:02d}").size, 4)) for i in range(5)]
    assert len(set(sizes)) == 5
    assert get_object("mug_01") is get_object("mug_01")


def test_ycb_stand_ins_have_real_dimensions():
    np.testing.assert_allclose(np.sort(get_object("cracker_box").size), [0.06, 0.158, 0.21], atol=1e-6)
    assert get_object("cracker_box").mass == pytest.approx(0.411)
    assert get_object("tomato_soup_can").size[2] == pytest.approx(0.101)
    assert get_object("mini_soccer_ball").size[0] == pytest.approx(0.14, abs=2e-3)
    assert get_object("mustard_bottle").size == pytest.approx([0.085, 0.05, 0.175], abs=2e-3)


# --- mass properties ------------------------------------------------------------------------------
def test_primitive_inertia_matches_drake():
    from pydrake.multibody.tree import SpatialInertia

    density = 700.0
    cases = [
        (shapes.box((0.1, 0.04, 0.03)), SpatialInertia.SolidBoxWithDensity(density, 0.1, 0.04, 0.03)),
        (shapes.cylinder(0.03, 0.12), SpatialInertia.SolidCylinderWithDensity(density, 0.03, 0.12, [0, 0, 1])),
        (shapes.sphere(0.04), SpatialInertia.SolidSphereWithDensity(density, 0.04)),
        (shapes.capsule(0.02, 0.1), SpatialInertia.SolidCapsuleWithDensity(density, 0.02, 0.1, [0, 0, 1])),
        (shapes.ellipsoid(0.05, 0.03, 0.02), SpatialInertia.SolidEllipsoidWithDensity(density, 0.05, 0.03, 0.02)),
    ]
    for primitive, expected in cases:
        assert density * primitive.volume() == pytest.approx(expected.get_mass(), rel=1e-9), primitive.kind
        np.testing.assert_allclose(primitive.central_inertia_O(density),
                                   expected.CalcRotationalInertia().CopyToFullMatrix3(), rtol=1e-9,
                                   err_msg=primitive.kind)
        # The tessellated mesh agrees with the analytic volume.
        assert primitive.mesh_O().volume == pytest.approx(primitive.volume(), rel=0.03), primitive.kind


def test_composite_uses_the_parallel_axis_theorem():
    # Two 1 kg point-like spheres 0.2 m apart about their midpoint: I_yy = I_zz = 2 * 1 * 0.1² + spheres.
    radius = 0.01
    density = 1.0 / (4 / 3 * math.pi * radius ** 3)
    properties = composite([(shapes.sphere(radius, (0.1, 0, 0)), density),
                            (shapes.sphere(radius, (-0.1, 0, 0)), density)])
    own = 2 * 0.4 * radius ** 2
    assert properties.mass == pytest.approx(2.0)
    np.testing.assert_allclose(properties.p_OScm, 0, atol=1e-12)
    np.testing.assert_allclose(np.diag(properties.I_SScm_O), [own, own + 0.02, own + 0.02], rtol=1e-9)


def test_masses_and_inertias_are_physically_valid(all_objects):
    for obj in all_objects:
        properties = obj.mass_properties()
        assert properties.spatial_inertia().IsPhysicallyValid(), obj.name
        expected = sum(part.density * sum(p.volume() for p in part.primitives) for part in obj.parts)
        assert obj.mass == pytest.approx(expected, rel=1e-9), obj.name
        assert 0.005 < obj.mass < 3.0, obj.name
        # The centre of mass lies within the bounding box around O.
        assert np.all(np.abs(properties.p_OScm) <= 0.5 * obj.size + 1e-9), obj.name


def test_every_object_fits_the_hand_or_is_flagged(all_objects):
    span = hand_span()
    assert 0.1 < span < 0.2
    for obj in all_objects:
        if obj.name not in FLAGGED_OVERSIZE:
            assert obj.fits_hand(), f"{obj.name} is {obj.grasp_width():.3f} m wide at its narrowest"
        assert obj.grasp_width() >= MIN_GRASP_WIDTH, obj.name
        assert obj.grasp_width() <= obj.size.min() + 1e-6
    assert not get_object("cracker_box").fits_hand(span=0.05)


# --- Drake models ---------------------------------------------------------------------------------
def _parse_into_plant(obj, model_name=None):
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    instances = Parser(plant).AddModelsFromString(obj.sdf_text(model_name), "sdf")
    assert isinstance(plant, MultibodyPlant) and len(instances) == 1
    plant.Finalize()
    return plant, scene_graph, instances[0]


def test_sdf_text_parses_in_drake_with_part_named_geometries(all_objects):
    from pydrake.geometry import Role

    for obj in all_objects[::4] + [get_object(n) for n in ("mug", "power_drill", "spray_bottle")]:
        plant, scene_graph, instance = _parse_into_plant(obj)
        body = plant.GetBodyByName(obj.body_name, instance)
        assert plant.num_bodies() == 2  # world + the object
        inspector = scene_graph.model_inspector()
        collision_names = [inspector.GetName(g) for g in plant.GetCollisionGeometriesForBody(body)]
        assert {obj.part_of_geometry(n) for n in collision_names} == set(obj.part_names), obj.name
        assert len(collision_names) == len(obj.primitives())
        frame_id = plant.GetBodyFrameIdOrThrow(body.index())
        visual_names = [inspector.GetName(g) for g in inspector.GetGeometries(frame_id, Role.kIllustration)]
        assert {obj.part_of_geometry(n) for n in visual_names} == set(obj.part_names), obj.name
        context = plant.CreateDefaultContext()
        spatial = body.CalcSpatialInertiaInBodyFrame(context)
        assert spatial.get_mass() == pytest.approx(obj.mass, rel=1e-6)
        np.testing.assert_allclose(spatial.get_com(), obj.mass_properties().p_OScm, atol=1e-8)
        props = inspector.GetProximityProperties(plant.GetCollisionGeometriesForBody(body)[0])
        friction = props.GetProperty("material", "coulomb_friction")
        assert friction.static_friction() == pytest.approx(obj.mu_static)


def _drop(obj, X_TO, duration=1.0):
    from pydrake.geometry import AddContactMaterial, Box, ProximityProperties
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=1e-3, discrete_contact_approximation="sap"),
                                 builder)
    instance = obj.add_to_plant(plant, model_name="dropped")
    table = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(0.9, 0.8), properties=table)
    plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform([0, 0, -0.05]), Box(1, 1, 0.1),
                                    "table", table)
    plant.Finalize()
    body = plant.GetBodyByName(obj.body_name, instance)
    simulator = Simulator(builder.Build())
    plant_context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    X_start = X_TO.copy()
    X_start[2, 3] += 0.01
    plant.SetFreeBodyPose(plant_context, body, RigidTransform(X_start))
    simulator.AdvanceTo(duration)
    X_final = plant.EvalBodyPoseInWorld(plant_context, body).GetAsMatrix4()
    speed = np.linalg.norm(plant.EvalBodySpatialVelocityInWorld(plant_context, body).translational())
    return X_final, speed


@pytest.mark.parametrize("name", ["mug_00", "hammer"])
def test_add_to_plant_and_drop_onto_a_table(name):
    obj = get_object(name)
    X_TO, _ = obj.stable_poses()[0]
    X_final, speed = _drop(obj, X_TO)
    assert speed < 0.02
    # It settles where it was put, in the same resting pose.
    np.testing.assert_allclose(X_final[:3, 3], X_TO[:3, 3], atol=0.01)
    assert X_final[:3, 2] @ X_TO[:3, 2] > 0.99


@pytest.mark.slow
def test_every_object_rests_in_its_most_probable_pose(all_objects):
    for obj in all_objects:
        X_TO, _ = obj.stable_poses()[0]
        X_final, speed = _drop(obj, X_TO, duration=1.5)
        assert X_final[2, 3] == pytest.approx(X_TO[2, 3], abs=0.01), obj.name
        assert X_final[:3, 2] @ X_TO[:3, 2] > 0.98, obj.name


def test_add_to_plant_rejects_a_duplicate_name_and_a_finalized_plant():
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(0.0)
    obj = get_object("box_00")
    obj.add_to_plant(plant)
    obj.add_to_plant(plant, model_name="box_again")
    with pytest.raises(DexdrakeError, match="already has a model"):
        obj.add_to_plant(plant)
    plant.Finalize()
    with pytest.raises(DexdrakeError, match="Finalize"):
        obj.add_to_plant(plant, model_name="late")


def test_write_sdf(tmp_path):
    obj = get_object("drill_00")
    path = tmp_path / "drill.sdf"
    obj.write_sdf(path)
    assert path.read_text() == obj.sdf_text()
    loaded = get_object(str(path))
    assert set(loaded.part_names) == set(obj.part_names)
    assert loaded.mass == pytest.approx(obj.mass, rel=1e-6)
    assert loaded.inertia_source == "file"


# --- meshes and stable poses ----------------------------------------------------------------------
def test_part_meshes_cover_the_parts():
    obj = get_object("hammer_01")
    meshes = obj.part_meshes()
    assert set(meshes) == {"handle", "head"}
    surface = obj.surface_mesh()
    assert len(surface.faces) == sum(len(m.faces) for m in meshes.values())
    extents = surface.vertices.max(axis=0) - surface.vertices.min(axis=0)
    np.testing.assert_allclose(extents, obj.size, atol=1e-6)
    # The head is at the +x end of the handle, the handle's buried end cap is trimmed.
    assert meshes["head"].centroid[0] > meshes["handle"].centroid[0]
    handle_primitive = obj.parts[0].primitives[0]
    assert len(meshes["handle"].faces) < len(handle_primitive.mesh_O().faces)
    mesh, labels = obj.part_face_labels()
    assert len(labels) == len(mesh.faces) and set(labels) == {0, 1}


def test_stable_poses_rest_the_lowest_point_on_the_table(all_objects):
    for obj in all_objects:
        poses = obj.stable_poses(max_count=4)
        assert 1 <= len(poses) <= 4, obj.name
        probabilities = [p for _, p in poses]
        assert probabilities == sorted(probabilities, reverse=True)
        assert sum(probabilities) == pytest.approx(1.0)
        vertices = obj.surface_mesh().vertices
        for X_TO, _ in poses:
            np.testing.assert_allclose(X_TO[:3, :3] @ X_TO[:3, :3].T, np.eye(3), atol=1e-9)
            p_TV = vertices @ X_TO[:3, :3].T + X_TO[:3, 3]
            assert p_TV[:, 2].min() == pytest.approx(0.0, abs=1e-9), obj.name
            p_TScm = X_TO[:3, :3] @ obj.mass_properties().p_OScm + X_TO[:3, 3]
            np.testing.assert_allclose(p_TScm[:2], 0.0, atol=1e-9)
    box = get_object("cracker_box")
    X_TO, _ = box.stable_poses()[0]
    # A box rests on its largest face: the smallest extent (0.06 m) is vertical.
    assert X_TO[2, 3] == pytest.approx(0.03, abs=1e-6)
    first = [X for X, _ in get_object("mug_02").stable_poses()]
    again = [X for X, _ in get_object("mug_02").stable_poses()]
    for a, b in zip(first, again):
        np.testing.assert_allclose(a, b)


# --- user files -----------------------------------------------------------------------------------
def test_obj_file_loads_with_a_sensible_mass(tmp_path):
    path = tmp_path / "crate.obj"
    trimesh.creation.box(extents=(0.1, 0.06, 0.04)).export(path)
    obj = get_object(str(path))
    assert obj.split == "user" and obj.name == "crate" and obj.part_names == ("body",)
    assert obj.mass == pytest.approx(500.0 * 0.1 * 0.06 * 0.04, rel=1e-6)
    np.testing.assert_allclose(obj.size, (0.1, 0.06, 0.04), atol=1e-9)
    assert obj.mass_properties().spatial_inertia().IsPhysicallyValid()
    hull_file = obj.parts[0].primitives[0].mesh_file
    assert hull_file.endswith(".obj") and str(tmp_path / "cache") in hull_file
    plant, _, instance = _parse_into_plant(obj)
    assert plant.GetBodyByName("crate", instance).CalcSpatialInertiaInBodyFrame(
        plant.CreateDefaultContext()).get_mass() == pytest.approx(obj.mass)
    heavy = get_object(str(path), density=1000.0, mu_static=1.0, mu_dynamic=0.9)
    assert heavy.mass == pytest.approx(2 * obj.mass) and heavy.mu_static == 1.0


def test_concave_obj_uses_its_own_volume_and_the_hull_for_collision(tmp_path):
    path = tmp_path / "ell.obj"
    l_shape = trimesh.util.concatenate([trimesh.creation.box((0.1, 0.03, 0.03)),
                                        trimesh.creation.box((0.03, 0.03, 0.1),
                                                             transform=shapes.pose((0.035, 0, 0.065)))])
    l_shape.export(path)
    obj = get_object(str(path), density=1000.0)
    # Not watertight as one surface (two overlapping boxes), so the hull gives the mass.
    hull_volume = obj.parts[0].primitives[0].volume()
    assert obj.mass == pytest.approx(1000.0 * hull_volume, rel=1e-9)
    np.testing.assert_allclose(obj.size, (0.1, 0.03, 0.13), atol=1e-9)


def test_stl_loads(tmp_path):
    path = tmp_path / "can.stl"
    trimesh.creation.cylinder(radius=0.03, height=0.1, sections=48).export(path)
    obj = get_object(str(path))
    assert obj.mass == pytest.approx(500.0 * math.pi * 0.03 ** 2 * 0.1, rel=0.01)
    assert obj.parts[0].visual_file.endswith(".obj")
    X_TO, _ = obj.stable_poses()[0]
    assert X_TO[2, 3] >= 0.0
    _parse_into_plant(obj)


URDF_TEMPLATE = """<?xml version="1.0"?>
<robot name="block">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="{mass}"/>
      <inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/>
    </inertial>
    <collision name="grip">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.1 0.04 0.03"/></geometry>
    </collision>
    <collision name="knob">
      <origin xyz="0.07 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.015" length="0.04"/></geometry>
    </collision>
  </link>
</robot>
"""


def test_urdf_placeholder_inertia_is_recomputed(tmp_path):
    path = tmp_path / "block.urdf"
    path.write_text(URDF_TEMPLATE.format(mass=0.2, ixx=1, iyy=1, izz=1))
    obj = get_object(str(path))
    assert obj.part_names == ("grip", "knob")
    assert obj.inertia_source == "geometry"
    assert obj.mass == pytest.approx(0.2)  # the file's mass is kept
    geometry = composite((p, 1.0) for _, p, _ in obj.primitives()).with_mass(0.2)
    np.testing.assert_allclose(obj.mass_properties().I_SScm_O, geometry.I_SScm_O, rtol=1e-9)
    assert obj.mass_properties().I_SScm_O.max() < 1e-3
    # A plausible inertia (close to the geometry's) is kept as the file gives it.
    moments = np.diag(geometry.I_SScm_O) * 1.2
    path.write_text(URDF_TEMPLATE.format(mass=0.2, ixx=moments[0], iyy=moments[1], izz=moments[2]))
    kept = get_object(str(path))
    assert kept.inertia_source == "file"
    np.testing.assert_allclose(np.diag(kept.mass_properties().I_SScm_O), moments, rtol=1e-9)
    # No mass at all: density times volume.
    path.write_text(URDF_TEMPLATE.format(mass=0, ixx=0, iyy=0, izz=0))
    massless = get_object(str(path), density=800.0)
    assert massless.mass == pytest.approx(800.0 * massless.volume())
    _parse_into_plant(massless)


def test_urdf_with_a_mesh_and_sdf_load(tmp_path):
    trimesh.creation.icosphere(radius=0.04).export(tmp_path / "ball.stl")
    (tmp_path / "ball.urdf").write_text(
        '<robot name="ball"><link name="ball"><collision><geometry><mesh filename="ball.stl" '
        'scale="0.5 0.5 0.5"/></geometry></collision></link></robot>')
    ball = get_object(str(tmp_path / "ball.urdf"))
    assert ball.size == pytest.approx([0.04] * 3, abs=1e-3)
    (tmp_path / "two.urdf").write_text('<robot name="two"><link name="a"/><link name="b"/>'
                                       '<joint name="j" type="fixed"><parent link="a"/><child link="b"/></joint>'
                                       '</robot>')
    with pytest.raises(DexdrakeError, match="one rigid link"):
        get_object(str(tmp_path / "two.urdf"))


# --- bad input ------------------------------------------------------------------------------------
def test_bad_inputs_give_clear_errors(tmp_path):
    with pytest.raises(DexdrakeError, match="does not exist"):
        get_object(str(tmp_path / "missing.obj"))
    with pytest.raises(DexdrakeError, match=r"unknown object 'hamer'.*did you mean hammer"):
        get_object("hamer")
    bad = tmp_path / "cloud.ply"
    bad.write_text("ply\n")
    with pytest.raises(DexdrakeError, match=r"unsupported object file type '\.ply'"):
        get_object(str(bad))
    flat = tmp_path / "flat.obj"
    trimesh.Trimesh(vertices=[[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0.1, 0.1, 0]],
                    faces=[[0, 1, 2], [1, 3, 2]]).export(flat)
    with pytest.raises(DexdrakeError, match="degenerate"):
        get_object(str(flat))
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(DexdrakeError):
        get_object(str(empty))
    with pytest.raises(DexdrakeError, match="apply to object files"):
        get_object("mug", density=3.0)


def test_an_object_wider_than_the_hand_warns(tmp_path):
    path = tmp_path / "crate.obj"
    trimesh.creation.box(extents=(0.3, 0.3, 0.3)).export(path)
    with pytest.warns(ObjectSizeWarning, match="pushed, not grasped"):
        obj = get_object(str(path))
    assert not obj.fits_hand()
    small = tmp_path / "small.obj"
    trimesh.creation.box(extents=(0.05, 0.3, 0.3)).export(small)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ObjectSizeWarning)
        assert get_object(str(small)).fits_hand()


# --- command line ---------------------------------------------------------------------------------
def test_cli_objects_json(capsys):
    from dexdrake.cli.main import main

    assert main(["objects", "--json", "--split", "test"]) == 0
    result = json.loads(capsys.readouterr().out)
    rows = result["objects"]
    assert len(rows) == len(object_names("test"))
    for row in rows:
        assert {"name", "split", "parts", "size", "mass"} <= set(row)
        assert row["split"] == "test" and len(row["size"]) == 3 and row["mass"] > 0
    assert main(["objects"]) == 0
    table = capsys.readouterr().out
    assert "hammer_00" in table and "cracker_box" in table
    assert main(["objects", "--object", "hamer"]) == 2
    assert "did you mean" in capsys.readouterr().err
