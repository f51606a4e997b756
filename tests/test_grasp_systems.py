"""GraspGenerator, AffordanceFilter and GraspRanker with fixed inputs (tiny random checkpoints for torch paths)."""

import dataclasses as dc
from pathlib import Path

import numpy as np
import pytest
import torch
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import DiagramBuilder

from dexdrake import hand
from dexdrake.errors import DexdrakeError
from dexdrake.learning import checkpoints, networks
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.learning.inference import GraspModel, GraspSampler
from dexdrake.perception import SegmentedCloud, transform_points
from dexdrake.scenario import DexGan, FFHNet, GraspingConfig, Heuristic
from dexdrake.scene_check import SceneCheckConfig
from dexdrake.systems.affordance_filter import AffordanceFilter, PartSelection, keep_nearest_to_part
from dexdrake.systems.grasp_generator import GraspGenerator
from dexdrake.systems.grasp_ranker import GraspRanker, geometric_scores

torch.set_num_threads(1)

BPS_DIM = 64
# A 6 x 6 x 10 cm box standing on the table (z = 0) at x = 0.5 m.
BOX_CENTRE = np.array([0.5, 0.0, 0.05])
BOX_HALF = np.array([0.03, 0.03, 0.05])


def fixed_cloud() -> SegmentedCloud:
    """The box's top face and its +x and +y faces as a camera (at +x, +y, above) sees them, with normals."""
    grid = np.linspace(-1.0, 1.0, 13)
    a, b = [g.ravel() for g in np.meshgrid(grid, grid)]
    faces = []
    for axis, sign in ((2, 1.0), (0, 1.0), (1, 1.0)):
        others = [i for i in range(3) if i != axis]
        local = np.zeros((a.size, 3))
        local[:, axis] = sign
        local[:, others[0]], local[:, others[1]] = a, b
        normal = np.zeros(3)
        normal[axis] = sign
        faces.append((BOX_CENTRE + local * BOX_HALF, np.tile(normal, (a.size, 1))))
    points_W = np.concatenate([f[0] for f in faces])
    normals_W = np.concatenate([f[1] for f in faces])
    X_WC = RigidTransform(RollPitchYaw(np.radians([-130.0, 0.0, 135.0])), [0.9, 0.4, 0.5]).GetAsMatrix4()
    X_CW = np.linalg.inv(X_WC)
    points_C = transform_points(X_CW, points_W)
    X_W_Centroid = X_WC.copy()
    X_W_Centroid[:3, 3] = points_W.mean(axis=0)
    return SegmentedCloud(points_C, points_W, normals_W @ X_CW[:3, :3].T, normals_W, X_WC, X_W_Centroid, 0.0, "ok",
                          len(points_W), len(points_W))


def _fixed_system(system, **inputs):
    """A context of `system` alone with the given input values fixed."""
    context = system.CreateDefaultContext()
    for name, value in inputs.items():
        system.GetInputPort(name).FixValue(context, value)
    return context


def _randomise(module, std=0.1, seed=0):
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in module.parameters():
            parameter.copy_(torch.randn(parameter.shape, generator=generator) * std)
    return module


@pytest.fixture(scope="module")
def tiny_checkpoints(tmp_path_factory):
    """Tiny random generator / FFHNet / evaluator checkpoints (BPS of 64 points) in a temporary folder."""
    root = tmp_path_factory.mktemp("checkpoints")
    torch.manual_seed(0)
    generator_config = networks.GeneratorConfig(bps_dim=BPS_DIM, hidden_width=16, block_width=32)
    checkpoints.save(root / "dexgan", _randomise(networks.DexGenerator(generator_config), seed=1).eval())
    ffhnet_config = networks.FFHNetConfig(generator=generator_config, bps_dim=BPS_DIM, hidden_width=16, block_width=32)
    checkpoints.save(root / "ffhnet", _randomise(networks.FFHGenerator(ffhnet_config), seed=2).eval())
    evaluator_config = networks.EvaluatorConfig(bps_dim=BPS_DIM, hidden_width=16, block_width=32)
    checkpoints.save(root / "evaluator", _randomise(networks.DexEvaluator(evaluator_config), std=0.3, seed=3).eval())
    return root


# --- GraspGenerator ---------------------------------------------------------------------------------


def test_heuristic_generator_gives_seeded_world_grasps_near_the_cloud():
    cloud = fixed_cloud()
    system = GraspGenerator(Heuristic(), num_samples=10, seed=4)
    context = _fixed_system(system, object_cloud=cloud)
    grasps = system.GetOutputPort("grasps").Eval(context)
    assert system.GetOutputPort("status").Eval(context) == "ok"
    assert len(grasps) == 10 and grasps.frame == "world"
    assert np.all(np.isnan(grasps.scores))
    # Near the cloud: every palm within 0.25 m of the centroid, the finger opening's centre within
    # the fingertip reach of some cloud point, and the hand above the table.
    centroid = cloud.points_W.mean(axis=0)
    assert np.all(np.linalg.norm(grasps.translations - centroid, axis=1) < 0.25)
    p_W_opening = grasps.translations + np.einsum("nij,j->ni", grasps.rotations, hand.OPENING_CENTER * [0.6, 1, 1])
    nearest = np.min(np.linalg.norm(p_W_opening[:, None] - cloud.points_W[None], axis=2), axis=1)
    assert np.all(nearest < hand.FINGERTIP_REACH)
    assert np.all(grasps.translations[:, 2] > 0.0)
    # Seeded: a fresh context (and a fresh system) with the same seed gives the same grasps; another seed not.
    again = GraspGenerator(Heuristic(), num_samples=10, seed=4)
    same = again.GetOutputPort("grasps").Eval(_fixed_system(again, object_cloud=cloud))
    np.testing.assert_array_equal(same.translations, grasps.translations)
    other = GraspGenerator(Heuristic(), num_samples=10, seed=5)
    different = other.GetOutputPort("grasps").Eval(_fixed_system(other, object_cloud=cloud))
    assert not np.allclose(different.translations, grasps.translations)


def test_generator_reports_an_empty_cloud_instead_of_failing():
    system = GraspGenerator(Heuristic(), num_samples=5)
    context = _fixed_system(system, object_cloud=SegmentedCloud.empty("no object: nothing above the table"))
    assert len(system.GetOutputPort("grasps").Eval(context)) == 0
    assert "nothing above the table" in system.GetOutputPort("status").Eval(context)
    unconnected = system.CreateDefaultContext()
    assert "connect" in system.GetOutputPort("status").Eval(unconnected)


def test_dexgan_generator_from_a_tiny_checkpoint(tiny_checkpoints):
    cloud = fixed_cloud()
    system = GraspGenerator(DexGan(checkpoint=str(tiny_checkpoints / "dexgan")), num_samples=25, seed=7)
    assert system.uses_learned_model
    grasps = system.GetOutputPort("grasps").Eval(_fixed_system(system, object_cloud=cloud))
    assert len(grasps) == 25 and grasps.frame == "world"
    np.testing.assert_allclose(grasps.rotations @ grasps.rotations.transpose(0, 2, 1), np.tile(np.eye(3), (25, 1, 1)),
                               atol=1e-5)
    assert np.all(grasps.joints >= hand.LOWER_LIMITS - 1e-9) and np.all(grasps.joints <= hand.UPPER_LIMITS + 1e-9)
    # The same grasps as the library's GraspModel on the camera-frame cloud, mapped camera -> world.
    model = GraspModel(tiny_checkpoints / "dexgan", tiny_checkpoints / "evaluator")
    expected = model.generate(cloud.points_C, 25, seed=7, score=False).grasps.transformed(cloud.X_WC, "world")
    np.testing.assert_allclose(grasps.translations, expected.translations, atol=1e-5)
    np.testing.assert_allclose(grasps.rotations, expected.rotations, atol=1e-5)


def test_ffhnet_generator_and_configuration_errors(tiny_checkpoints):
    cloud = fixed_cloud()
    grasping = GraspingConfig(generator=FFHNet(checkpoint=str(tiny_checkpoints / "ffhnet")), num_samples=8)
    builder = DiagramBuilder()
    system = GraspGenerator.AddToBuilder(builder=builder, grasping=grasping, seed=3)
    grasps = system.GetOutputPort("grasps").Eval(_fixed_system(system, object_cloud=cloud))
    assert len(grasps) == 8 and grasps.frame == "world"
    with pytest.raises(DexdrakeError, match="does not exist"):
        GraspGenerator(DexGan(checkpoint=str(tiny_checkpoints / "missing")))
    with pytest.raises(DexdrakeError, match="evaluator checkpoint, but a generator"):
        GraspGenerator(DexGan(checkpoint=str(tiny_checkpoints / "evaluator")))


def _world_grasps_of_the_sampler(sampler, cloud, num_samples, seed):
    """What GraspGenerator must output: the sampler's grasps for the cloud, joints clipped, in W."""
    grasps = sampler.sample(sampler.encode_centred(cloud.points_Centroid), num_samples, seed=seed)
    return dc.replace(grasps, joints=hand.clip_to_limits(grasps.joints)).transformed(cloud.X_W_Centroid, "world")


def test_the_generator_system_outputs_the_samplers_grasps(tiny_checkpoints):
    cloud = fixed_cloud()
    for config, kind in ((DexGan(checkpoint=str(tiny_checkpoints / "dexgan")), "generator"),
                         (FFHNet(checkpoint=str(tiny_checkpoints / "ffhnet")), "ffhnet")):
        system = GraspGenerator(config, num_samples=16, seed=9)
        grasps = system.GetOutputPort("grasps").Eval(_fixed_system(system, object_cloud=cloud))
        sampler = GraspSampler(Path(config.checkpoint), generator_kind=kind, precision="auto")
        expected = _world_grasps_of_the_sampler(sampler, cloud, 16, 9)
        np.testing.assert_array_equal(grasps.rotations, expected.rotations)
        np.testing.assert_array_equal(grasps.translations, expected.translations)
        np.testing.assert_array_equal(grasps.joints, expected.joints)
        assert system.pull_back_distance == sampler.pull_back_distance


def test_a_layer_norm_generator_runs_in_the_diagram(tmp_path, tiny_checkpoints):
    """A LayerNorm generator (not foldable) runs as the module inside GraspGenerator, wired to the ranker."""
    config = networks.GeneratorConfig(bps_dim=BPS_DIM, hidden_width=16, block_width=32, normalization="layer")
    checkpoints.save(tmp_path / "layer", _randomise(networks.DexGenerator(config), seed=5).eval())
    sampler = GraspSampler(tmp_path / "layer")
    assert sampler.fast_generator is None
    grasping = GraspingConfig(generator=DexGan(checkpoint=str(tmp_path / "layer")), num_samples=12)
    grasping.evaluator.checkpoint = str(tiny_checkpoints / "evaluator")
    grasping.evaluator.threshold = 0.0
    grasping.scene_check.enabled = False
    builder = DiagramBuilder()
    generator = GraspGenerator.AddToBuilder(builder=builder, grasping=grasping, seed=2)
    ranker = GraspRanker.AddToBuilder(builder=builder, grasping=grasping, grasps_port=generator.GetOutputPort("grasps"))
    builder.ExportInput(generator.GetInputPort("object_cloud"), "object_cloud")
    builder.ConnectInput("object_cloud", ranker.GetInputPort("object_cloud"))
    builder.ExportOutput(generator.GetOutputPort("grasps"), "grasps")
    builder.ExportOutput(ranker.GetOutputPort("ranked_grasps"), "ranked_grasps")
    diagram = builder.Build()
    cloud = fixed_cloud()
    context = _fixed_system(diagram, object_cloud=cloud)
    grasps = diagram.GetOutputPort("grasps").Eval(context)
    expected = _world_grasps_of_the_sampler(sampler, cloud, 12, 2)
    np.testing.assert_array_equal(grasps.translations, expected.translations)
    np.testing.assert_array_equal(grasps.rotations, expected.rotations)
    ranked = diagram.GetOutputPort("ranked_grasps").Eval(context)
    assert len(ranked) == 12 and np.all(np.diff(ranked.scores) <= 0)
    model = GraspModel(tmp_path / "layer", tiny_checkpoints / "evaluator")
    scores = model.score(sampler.encode_centred(cloud.points_Centroid), grasps, cloud.X_W_Centroid).scores
    np.testing.assert_array_equal(ranked.scores, np.sort(scores)[::-1])


# --- AffordanceFilter -------------------------------------------------------------------------------


def _grasps_at(translations) -> GraspCandidates:
    translations = np.asarray(translations, dtype=float)
    count = len(translations)
    return GraspCandidates.unscored(np.tile(np.eye(3), (count, 1, 1)), translations, np.tile(hand.OPEN, (count, 1)),
                                    frame="world")


def test_affordance_filter_keeps_the_k_nearest_to_the_part_points():
    rng = np.random.default_rng(0)
    translations = rng.uniform(-0.2, 0.2, size=(100, 3)) + BOX_CENTRE
    grasps = _grasps_at(translations)
    part_points = BOX_CENTRE + [0.0, 0.0, 0.05] + rng.uniform(-0.01, 0.01, size=(40, 3))
    system = AffordanceFilter(num_nearest=30)
    # Pass-through without a selection, and with a selection that has no part points.
    context = _fixed_system(system, grasps=grasps)
    np.testing.assert_array_equal(system.GetOutputPort("grasps").Eval(context).translations, translations)
    context = _fixed_system(system, grasps=grasps, part_selection=PartSelection(task="hand over", part="head"))
    assert len(system.GetOutputPort("grasps").Eval(context)) == 100
    context = _fixed_system(system, grasps=grasps, part_selection=PartSelection(part_points_W=part_points))
    kept = system.GetOutputPort("grasps").Eval(context)
    assert len(kept) == 30
    cost = np.sum((translations - part_points.mean(axis=0)) ** 2, axis=1)
    np.testing.assert_allclose(kept.translations, translations[np.argsort(cost)[:30]])
    # With the object cloud, part points farther than 0.2 m from the object centroid are ignored.
    far = np.vstack([part_points, np.full((200, 3), 5.0)])
    context = _fixed_system(system, grasps=grasps, part_selection=PartSelection(part_points_W=far),
                            object_cloud=fixed_cloud())
    np.testing.assert_allclose(system.GetOutputPort("grasps").Eval(context).translations, kept.translations)
    assert len(keep_nearest_to_part(grasps, part_points, num_nearest=5)) == 5


def test_affordance_filter_chooses_its_k_among_distinct_grasps_the_scene_check_keeps():
    """With the GraspRanker's scene check, the k nearest the part are chosen among the candidates the
    check keeps (a palm under the table is never one of the k), each repeated candidate once."""
    from dexdrake.scene_check import SceneObservation
    from dexdrake.scene_check import filter_grasps as scene_filter

    rng = np.random.default_rng(1)
    translations = BOX_CENTRE + rng.uniform(-0.15, 0.15, size=(60, 3))
    grasps = _grasps_at(np.vstack([translations, translations]))  # every candidate twice
    part_points = BOX_CENTRE + [0.0, 0.0, -0.05] + rng.uniform(-0.01, 0.01, size=(40, 3))  # at the table
    cloud = fixed_cloud()
    passed, result = scene_filter(_grasps_at(translations), SceneObservation.from_segmented_cloud(cloud),
                                  np.linalg.inv(cloud.X_WC), SceneCheckConfig())
    assert 5 < len(passed) < 50 and result.counts()["table"] > 0
    cost = np.sum((passed.translations - part_points.mean(axis=0)) ** 2, axis=1)
    system = AffordanceFilter(num_nearest=5, scene_check=SceneCheckConfig())
    context = _fixed_system(system, grasps=grasps, part_selection=PartSelection(part_points_W=part_points),
                            object_cloud=cloud)
    kept = system.GetOutputPort("grasps").Eval(context)
    np.testing.assert_allclose(kept.translations, passed.translations[np.argsort(cost)[:5]])
    assert "60 distinct" in system.GetOutputPort("affordance").Eval(context).message
    # Without the check (the default) some of the k are candidates the check rejects.
    unchecked = AffordanceFilter(num_nearest=5)
    context = _fixed_system(unchecked, grasps=grasps, part_selection=PartSelection(part_points_W=part_points),
                            object_cloud=cloud)
    rejected = [not np.any(np.all(np.isclose(p, passed.translations), axis=1))
                for p in unchecked.GetOutputPort("grasps").Eval(context).translations]
    assert any(rejected)


# --- GraspRanker ------------------------------------------------------------------------------------


def _top_grasp(offset=(0.0, 0.0, 0.0), depth=0.09) -> tuple[np.ndarray, np.ndarray]:
    """A top grasp (approach -z of W) whose finger opening is centred on the top face (+ offset)."""
    R = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    top = BOX_CENTRE + [0.0, 0.0, BOX_HALF[2]] + np.asarray(offset)
    return R, top - R[:, 2] * hand.OPENING_CENTER[2] - depth * R[:, 0]


def test_geometric_ranking_prefers_centred_aligned_grasps_and_drops_misses():
    cloud = fixed_cloud()
    good = _top_grasp()
    off_centre = _top_grasp(offset=(0.0, 0.06, 0.0))
    too_far = _top_grasp(depth=0.22)
    R_away = np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    away = (R_away, BOX_CENTRE + [0.0, 0.0, 0.15])  # approach points up, away from the box
    # A side grasp from -x (from the robot's side), centred on the box, at a good depth.
    R_side = np.column_stack([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    side = (R_side, BOX_CENTRE - [BOX_HALF[0] + 0.09, 0.0, 0.0] - R_side[:, 2] * hand.OPENING_CENTER[2])
    too_close = _top_grasp(depth=0.02)  # the palm would be in the box
    order = [away, too_far, off_centre, side, good, too_close]
    grasps = GraspCandidates.unscored(np.array([g[0] for g in order]), np.array([g[1] for g in order]),
                                      np.tile(hand.OPEN, (len(order), 1)), frame="world")
    scores = geometric_scores(grasps, cloud)
    assert scores[0] == 0.0 and scores[1] == 0.0  # nothing in front of the palm / within the fingers' reach
    assert scores[4] > 0.8
    assert scores[4] > scores[3] > scores[2]  # from above > from the robot's side > 6 cm off the box
    assert scores[4] > scores[5]
    # Scoring only: these hand-placed grasps overlap the synthetic cloud, so the scene check is off.
    system = GraspRanker(scene_check=SceneCheckConfig(enabled=False))
    assert not system.uses_evaluator
    ranked = system.GetOutputPort("ranked_grasps").Eval(_fixed_system(system, grasps=grasps, object_cloud=cloud))
    assert ranked.frame == "world"
    assert np.all(np.diff(ranked.scores) <= 0)
    assert np.all(ranked.scores >= system.threshold)
    assert len(ranked) == 4  # the two with nothing in the hand are dropped
    np.testing.assert_allclose(ranked.translations[0], good[1])
    with pytest.raises(DexdrakeError, match="world frame"):
        geometric_scores(GraspCandidates.empty(frame="centroid"), cloud)


def test_evaluator_ranking_sorts_descending_and_applies_the_threshold(tiny_checkpoints):
    cloud = fixed_cloud()
    generator = GraspGenerator(DexGan(checkpoint=str(tiny_checkpoints / "dexgan")), num_samples=40, seed=1)
    grasps = generator.GetOutputPort("grasps").Eval(_fixed_system(generator, object_cloud=cloud))
    model = GraspModel(tiny_checkpoints / "dexgan", tiny_checkpoints / "evaluator")
    features, _ = model.encode(cloud.points_C)
    expected = model.score(features, grasps, cloud.X_W_Centroid).scores
    assert np.ptp(expected) > 1e-3  # the random evaluator separates the grasps
    threshold = float(np.median(expected))
    grasping = GraspingConfig()
    grasping.evaluator.checkpoint = str(tiny_checkpoints / "evaluator")
    grasping.evaluator.threshold = threshold
    grasping.scene_check.enabled = False  # scoring only (random grasps overlap the cloud)
    system = GraspRanker.AddToBuilder(builder=DiagramBuilder(), grasping=grasping)
    assert system.uses_evaluator and system.threshold == threshold
    ranked = system.GetOutputPort("ranked_grasps").Eval(_fixed_system(system, grasps=grasps, object_cloud=cloud))
    assert len(ranked) == int(np.sum(expected >= threshold))
    np.testing.assert_allclose(ranked.scores, np.sort(expected[expected >= threshold])[::-1], atol=1e-5)
    assert np.all(np.diff(ranked.scores) <= 0)
    best = int(np.argmax(expected))
    np.testing.assert_allclose(ranked.translations[0], grasps.translations[best])
    # Repeated candidates (a set generator's slots past their number) are ranked once.
    repeated = GraspCandidates.concatenate([grasps, grasps[::-1], grasps[:5]])
    again = system.GetOutputPort("ranked_grasps").Eval(_fixed_system(system, grasps=repeated, object_cloud=cloud))
    np.testing.assert_allclose(again.translations, ranked.translations)
    np.testing.assert_allclose(again.scores, ranked.scores)


# --- the pipeline on a rendered image ---------------------------------------------------------------


def test_rendered_box_through_object_cloud_generator_filter_and_ranker():
    """RgbdSensor (RenderEngineVtk) -> ObjectCloud -> GraspGenerator -> AffordanceFilter -> GraspRanker."""
    from pydrake.common.schema import Transform
    from pydrake.geometry import Box, MakeRenderEngineVtk, RenderEngineVtkParams
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.sensors import ApplyCameraConfig, CameraConfig

    from dexdrake.systems.object_cloud import ObjectCloud

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    inertia = SpatialInertia.SolidBoxWithMass(1.0, 0.1, 0.1, 0.1)
    table = plant.AddRigidBody("table", inertia)
    plant.RegisterVisualGeometry(table, RigidTransform([0.0, 0.0, -0.02]), Box(0.8, 1.2, 0.04), "table", [0.6, 0.5, 0.4, 1])
    plant.WeldFrames(plant.world_frame(), table.body_frame(), RigidTransform([0.55, 0.0, 0.0]))
    box = plant.AddRigidBody("box", inertia)
    plant.RegisterVisualGeometry(box, RigidTransform(), Box(*(2 * BOX_HALF)), "box", [0.8, 0.1, 0.1, 1])
    plant.WeldFrames(plant.world_frame(), box.body_frame(), RigidTransform(BOX_CENTRE))
    plant.Finalize()
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams(backend="EGL")))
    X_WC = RigidTransform(RollPitchYaw(np.radians([-125.0, 0.0, 90.0])), [1.3, 0.0, 0.6])
    camera = CameraConfig(name="camera0", width=320, height=240, focal=CameraConfig.FovDegrees(y=45.0), rgb=False,
                          depth=True, label=True, z_near=0.1, z_far=3.0, renderer_name="vtk", X_PB=Transform(X_WC))
    ApplyCameraConfig(config=camera, builder=builder, plant=plant, scene_graph=scene_graph)
    sensor = builder.GetSubsystemByName("rgbd_sensor_camera0")
    object_cloud = ObjectCloud.AddToBuilder(builder=builder, camera_config=camera, target_label=int(box.index()))
    builder.Connect(sensor.GetOutputPort("depth_image_32f"), object_cloud.GetInputPort("depth_image"))
    builder.Connect(sensor.GetOutputPort("label_image"), object_cloud.GetInputPort("label_image"))
    grasping = GraspingConfig(num_samples=8)
    cloud_port = object_cloud.GetOutputPort("object_cloud")
    generator = GraspGenerator.AddToBuilder(builder=builder, grasping=grasping, seed=2, object_cloud_port=cloud_port)
    affordance = AffordanceFilter.AddToBuilder(builder=builder, grasps_port=generator.GetOutputPort("grasps"),
                                               object_cloud_port=cloud_port)
    ranker = GraspRanker.AddToBuilder(builder=builder, grasping=grasping, grasps_port=affordance.GetOutputPort("grasps"),
                                      object_cloud_port=cloud_port)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    cloud = cloud_port.Eval(object_cloud.GetMyContextFromRoot(context))
    assert cloud.ok, cloud.status
    margin = 0.003
    assert np.all(np.abs(cloud.points_W - BOX_CENTRE) <= BOX_HALF + margin)
    assert cloud.points_W[:, 2].min() > 0.005  # no table points
    assert cloud.table_height == pytest.approx(0.0, abs=0.003)
    ranked = ranker.GetOutputPort("ranked_grasps").Eval(ranker.GetMyContextFromRoot(context))
    assert 0 < len(ranked) <= 8 and ranked.frame == "world"
    assert np.all(np.diff(ranked.scores) <= 0) and np.all(ranked.scores > 0)
    assert np.all(np.linalg.norm(ranked.translations - BOX_CENTRE, axis=1) < 0.25)


@pytest.mark.slow
def test_default_scenario_station_camera_gives_the_target_cloud_and_ranked_grasps():
    """The default scenario's station camera (label image, target label) through perception and ranking."""
    from dexdrake.scenario import LoadScenario, default_scenario_file
    from dexdrake.station import MakeStation
    from dexdrake.systems.object_cloud import ObjectCloud, target_render_label

    scenario = LoadScenario(filename=default_scenario_file())
    scenario.grasping.num_samples = 20
    builder = DiagramBuilder()
    station = MakeStation(scenario)
    builder.AddSystem(station.diagram)
    label = target_render_label(station)
    assert label is not None
    camera = scenario.cameras[scenario.grasping.camera]
    object_cloud = ObjectCloud.AddToBuilder(builder=builder, camera_config=camera, station=station, target_label=label)
    cloud_port = object_cloud.GetOutputPort("object_cloud")
    generator = GraspGenerator.AddToBuilder(builder=builder, grasping=scenario.grasping, seed=scenario.random_seed,
                                            object_cloud_port=cloud_port)
    ranker = GraspRanker.AddToBuilder(builder=builder, grasping=scenario.grasping,
                                      grasps_port=generator.GetOutputPort("grasps"), object_cloud_port=cloud_port)
    context = builder.Build().CreateDefaultContext()
    cloud = cloud_port.Eval(object_cloud.GetMyContextFromRoot(context))
    assert cloud.ok, cloud.status
    target = station.target
    # The visible side of the can: within its radius + half height of its centre, above the table.
    assert np.linalg.norm(cloud.points_W.mean(axis=0)[:2] - target.X_WO[:2, 3]) < 0.05
    assert cloud.points_W[:, 2].min() > 0.005
    ranked = ranker.GetOutputPort("ranked_grasps").Eval(ranker.GetMyContextFromRoot(context))
    assert len(ranked) > 0 and ranked.frame == "world" and np.all(np.diff(ranked.scores) <= 0)
