"""`dexdrake evaluate`: frames, the heuristic and learned methods end to end, reports, seeds, errors."""

import csv
import json
import math

import numpy as np
import pytest

from dexdrake import evaluation, report
from dexdrake.datagen.views import ViewConfig
from dexdrake.errors import DexdrakeError
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.objects import get_object

# Small images keep the default tests fast; the protocol is the same at 640x480.
SMALL_VIEW = ViewConfig(width=240, height=180, min_points=150)


def small_config(**changes) -> evaluation.EvaluationConfig:
    fields = dict(trials=2, batch=8, view=SMALL_VIEW)
    fields.update(changes)
    return evaluation.EvaluationConfig(**fields)


def random_pose(rng) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    X = np.eye(4)
    X[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    X[:3, 3] = rng.uniform(-0.5, 0.5, 3)
    return X


def test_frame_round_trip_maps_a_known_grasp_back_exactly():
    rng = np.random.default_rng(3)
    X_WO, X_WCamera, X_OG = random_pose(rng), random_pose(rng), random_pose(rng)
    X_CameraCentroid = np.eye(4)
    X_CameraCentroid[:3, 3] = rng.uniform(0.3, 0.8, 3)
    # The grasp as a generator would produce it: in the view's centroid frame.
    X_CentroidG = np.linalg.inv(X_CameraCentroid) @ np.linalg.inv(X_WCamera) @ X_WO @ X_OG
    joints = rng.uniform(0, 1, (1, 12))
    grasp_Centroid = GraspCandidates.unscored(X_CentroidG[:3, :3], X_CentroidG[:3, 3], joints, "centroid")
    # The protocol's path: centroid -> camera (as MethodSuite.propose) -> object.
    grasp_Camera = grasp_Centroid.transformed(X_CameraCentroid, "camera")
    grasp_O = evaluation.grasps_camera_to_object(grasp_Camera, X_WO, X_WCamera)
    assert grasp_O.frame == "object"
    np.testing.assert_allclose(grasp_O.poses[0], X_OG, atol=1e-12)
    np.testing.assert_array_equal(grasp_O.joints, joints)
    # The other path, through the view's X_CO as the dataset stores it.
    X_CO = np.linalg.inv(X_CameraCentroid) @ np.linalg.inv(X_WCamera) @ X_WO
    np.testing.assert_allclose(evaluation.grasps_centroid_to_object(grasp_Centroid, X_CO).poses[0], X_OG, atol=1e-12)
    # A wrong chain (forgetting the camera pose) does not map back.
    wrong = grasp_Camera.transformed(np.linalg.inv(X_WO), "object")
    assert np.abs(wrong.poses[0] - X_OG).max() > 1e-3


def test_rendered_cloud_maps_onto_the_object_surface_and_agrees_with_the_view_X_CO():
    import trimesh
    from scipy.spatial import cKDTree

    from dexdrake.datagen.views import ViewRenderer
    from dexdrake.learning import bps

    obj = get_object("tomato_soup_can")
    scene = evaluation.sample_scene(obj, seed=0, trial=0, config=small_config())
    assert scene.X_WCamera is not None and len(scene.points_Camera) >= SMALL_VIEW.min_points
    X_OCamera = evaluation.camera_to_object(scene.X_WO, scene.X_WCamera)
    points_O = scene.points_Camera @ X_OCamera[:3, :3].T + X_OCamera[:3, 3]
    surface_O, _ = trimesh.sample.sample_surface_even(obj.surface_mesh(), 40000, seed=0)
    distance, _ = cKDTree(surface_O).query(points_O)
    assert np.max(distance) < 4e-3
    # The wrong chain (the camera taken as the world frame) puts the cloud far from the object.
    wrong_O = scene.points_Camera @ np.linalg.inv(scene.X_WO)[:3, :3].T + np.linalg.inv(scene.X_WO)[:3, 3]
    assert np.median(cKDTree(surface_O).query(wrong_O)[0]) > 0.05
    # The same camera through ViewRenderer.view gives the X_CO our chain implies.
    view, reason = ViewRenderer(obj, scene.X_WO, SMALL_VIEW).view(scene.X_WCamera)
    assert reason is None
    _, X_CameraCentroid = bps.centroid_frame(scene.points_Camera)
    np.testing.assert_allclose(view.X_CO, np.linalg.inv(X_CameraCentroid) @ np.linalg.inv(X_OCamera), atol=1e-9)


def test_heuristic_end_to_end_writes_consistent_report_files(tmp_path):
    objects = [get_object("tomato_soup_can"), get_object("mug")]
    results, records = evaluation.run_protocol(objects, ["heuristic"], seeds=[0], config=small_config(),
                                               progress=False)
    assert len(records) == 4
    assert {r["outcome"] for r in records} <= {"lifted", "slipped", "dropped", "collision", "no_grasp", "no_view"}
    assert any(r["palm_pose"] is not None for r in records)  # real lift trials ran
    paths = report.write_report(results, tmp_path, records)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["sim_benchmark.json", "per_object.md", "per_object.csv", "success.png", "trials.csv"])
    document = json.loads(paths["json"].read_text())
    assert set(document) >= {"average_success", "per_object", "seeds", "std"}
    assert document["seeds"] == [0]
    for name in ("tomato_soup_can", "mug"):
        successes = [r["success"] for r in records if r["object"] == name]
        assert document["per_object"][name]["heuristic"] == pytest.approx(np.mean(successes))
    assert document["average_success"]["heuristic"] == pytest.approx(np.mean([r["success"] for r in records]))
    rows = list(csv.reader(paths["csv"].open()))
    assert rows[0] == ["object", "heuristic"]
    table = {row[0]: float(row[1]) for row in rows[1:]}
    assert table["mug"] == pytest.approx(document["per_object"]["mug"]["heuristic"])
    assert table["average"] == pytest.approx(document["average_success"]["heuristic"])
    trial_rows = list(csv.DictReader(paths["trials"].open()))
    assert sum(row["success"] == "True" for row in trial_rows) == sum(r["success"] for r in records)
    markdown = paths["markdown"].read_text()
    assert "| mug |" in markdown and f"{100 * document['average_success']['heuristic']:.1f}" in markdown
    assert paths["chart"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _tiny_models(directory):
    import torch

    from dexdrake.learning import checkpoints, networks

    torch.manual_seed(0)
    widths = {"hidden_width": 8, "block_width": 16}
    generator = networks.GeneratorConfig(**widths)
    checkpoints.save(directory / "generator", networks.DexGenerator(generator))
    checkpoints.save(directory / "discriminator", networks.DexDiscriminator(networks.DiscriminatorConfig(**widths)))
    checkpoints.save(directory / "evaluator", networks.DexEvaluator(networks.EvaluatorConfig(**widths)))
    checkpoints.save(directory / "ffhnet", networks.FFHGenerator(networks.FFHNetConfig(generator=generator, **widths)))
    return directory


def test_learned_methods_with_tiny_random_checkpoints_run_end_to_end(tmp_path):
    import torch

    torch.set_num_threads(1)
    model = _tiny_models(tmp_path / "model")
    # A z-conditioned generator: every method but the one ranking by a set generator's existence.
    assert evaluation.available_methods(model) == [m for m in evaluation.METHODS if m != "dexgan+existence"]
    with pytest.raises(DexdrakeError, match=r"'dexgan\+existence'.*set generator.*slots 0"):
        evaluation.check_methods(["dexgan+existence"], model)
    methods = ["dexgan", "dexgan+evaluator", "dexgan+discriminator", "ffhnet", "ffhnet+evaluator", "heuristic+evaluator"]
    obj = get_object("tomato_soup_can")
    # The scene check off: random weights put every palm into the cloud, and this test follows the
    # generated grasp through the frames (the check itself: tests/test_scene_check.py).
    results, records = evaluation.run_protocol([obj], methods, seeds=[0], model_dir=model,
                                               config=small_config(trials=1, scene_check=False), progress=False)
    assert [r["method"] for r in records] == methods
    assert results["scene_check"] is False and results["scene_check_counts"]["dexgan"]["candidates"] == 0
    assert set(results["average_success"]) == set(methods)
    scene = evaluation.sample_scene(obj, 0, 0, small_config())
    X_OCamera = evaluation.camera_to_object(scene.X_WO, scene.X_WCamera)
    p_OCentroid = X_OCamera[:3, :3] @ scene.points_Camera.mean(axis=0) + X_OCamera[:3, 3]
    for record in records:
        assert record["outcome"] in ("lifted", "slipped", "dropped", "collision"), record
        assert np.array(record["palm_pose"]).shape == (4, 4) and len(record["joints"]) == 12
        if record["method"] != "heuristic+evaluator":
            # Random weights of gain 0.02 put the palm near the cloud's centroid (pulled back 2.5 cm):
            # the mapped pose proves the generated grasp went through the view's frames to O.
            assert np.linalg.norm(np.array(record["palm_pose"])[:3, 3] - p_OCentroid) < 0.05
        if "+" in record["method"]:
            assert 0.0 <= record["score"] <= 1.0
        else:
            assert record["score"] is None


def test_dexgan_existence_executes_the_most_probable_slot(tmp_path):
    import torch

    from dexdrake.learning import checkpoints, networks

    torch.set_num_threads(1)
    torch.manual_seed(0)
    generator = networks.DexGenerator(networks.GeneratorConfig(hidden_width=8, block_width=16, slots=4,
                                                               normalization="layer")).eval()
    with torch.no_grad():  # fixed existence logits: slots 0, 2, 3 exist, slot 2 the most probable
        generator.slot_head.weight.view(4, -1, 16)[:, 9].zero_()
        generator.slot_head.bias.view(4, -1)[:, 9].copy_(torch.tensor([1.0, -5.0, 4.0, 2.0]))
    checkpoints.save(tmp_path / "model" / "generator", generator, metadata={"pull_back_distance": 0.0})
    assert "dexgan+existence" in evaluation.available_methods(tmp_path / "model")
    config = small_config(trials=1, scene_check=False)
    suite = evaluation.MethodSuite(["dexgan", "dexgan+existence"], tmp_path / "model", config)
    scene = evaluation.sample_scene(get_object("tomato_soup_can"), 0, 0, config)
    bps_vector, _ = suite.encode(scene.points_Camera)
    with torch.no_grad():
        slots = generator.slots(torch.from_numpy(bps_vector)[None])
    first_drawn = set()
    for seed in range(6):  # whatever the draw order, slot 2; `dexgan` executes the first drawn
        chosen = suite.propose("dexgan+existence", scene, seed)
        np.testing.assert_allclose(chosen.joints[0], slots.joints[0, 2].numpy(), atol=1e-5)
        assert chosen.scores[0] == pytest.approx(1.0 / (1.0 + np.exp(-4.0)), abs=1e-6)
        drawn = suite.propose("dexgan", scene, seed).joints[0]
        first_drawn.add(int(np.argmin(np.linalg.norm(slots.joints[0].numpy() - drawn, axis=1))))
    assert first_drawn - {2} and first_drawn <= {0, 2, 3}


def test_missing_models_give_a_clear_error(tmp_path, capsys):
    from dexdrake.cli.main import main

    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DexdrakeError, match=r"'dexgan'.*generator checkpoint.*dexdrake train gan"):
        evaluation.check_methods(["dexgan"], empty)
    partial = tmp_path / "partial"
    _tiny_models(partial)
    import shutil

    shutil.rmtree(partial / "evaluator")
    with pytest.raises(DexdrakeError, match=r"'ffhnet\+evaluator'.*evaluator"):
        evaluation.check_methods(["ffhnet", "ffhnet+evaluator"], partial)
    assert evaluation.available_methods(empty) == ["heuristic"]
    with pytest.raises(DexdrakeError, match="unknown method"):
        evaluation.check_methods(["dexgun"])
    code = main(["evaluate", "--objects", "mug", "--trials", "1", "--methods", "dexgan", "--model", str(empty)])
    assert code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.startswith("dexdrake evaluate: error:") and "generator" in error


def test_obj_file_as_object_through_the_cli(tmp_path, capsys):
    import trimesh

    from dexdrake.cli.main import main

    path = tmp_path / "small_box.obj"
    trimesh.creation.box(extents=(0.05, 0.06, 0.09)).export(path)
    code = main(["evaluate", "--objects", str(path), "--trials", "1", "--methods", "heuristic", "--json",
                 "--no-progress", "--report", str(tmp_path / "report")])
    assert code == 0
    document = json.loads(capsys.readouterr().out)
    (name,) = document["per_object"]
    assert "small_box" in name
    assert 0.0 <= document["average_success"]["heuristic"] <= 1.0
    assert json.loads((tmp_path / "report" / "sim_benchmark.json").read_text())["per_object"] == document["per_object"]


def test_seeds_make_results_reproducible():
    obj = get_object("tomato_soup_can")

    def run(seeds):
        _, records = evaluation.run_protocol([obj], ["heuristic"], seeds=seeds, config=small_config(), progress=False)
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in records]

    first, again = run([0]), run([0])
    assert first == again
    other = run([1])
    assert [r["yaw"] for r in other] != [r["yaw"] for r in first]
    results, both = evaluation.run_protocol([obj], ["heuristic"], seeds=[0, 1], config=small_config(), progress=False)
    strip = [{k: v for k, v in r.items() if k != "wall_time"} for r in both]
    assert strip == first + other  # a seed's trials do not depend on the other seeds
    per_seed = [np.mean([r["success"] for r in rows]) for rows in (first, other)]
    assert results["average_success"]["heuristic"] == pytest.approx(np.mean(per_seed))
    assert results["std"]["heuristic"] == pytest.approx(np.std(per_seed, ddof=1))
    assert math.isfinite(results["std"]["heuristic"])


@pytest.mark.slow
def test_workers_give_the_same_records_as_one_process(monkeypatch):
    objects = [get_object("tomato_soup_can"), get_object("mug")]
    strip = lambda records: [{k: v for k, v in r.items() if k != "wall_time"} for r in records]
    _, serial = evaluation.run_protocol(objects, ["heuristic"], seeds=[0], config=small_config(), progress=False)
    # Each worker replaced after every scene (SCENES_PER_WORKER, against the bindings' leak): the same records.
    monkeypatch.setattr(evaluation, "SCENES_PER_WORKER", 1)
    _, parallel = evaluation.run_protocol(objects, ["heuristic"], seeds=[0], config=small_config(), workers=2,
                                          progress=False)
    assert len(serial) > 2 and strip(serial) == strip(parallel)


def test_a_generator_that_outputs_a_known_grasp_reproduces_it_in_the_lift_trial(tmp_path):
    """A DexGenerator whose heads are constant (zero weights, bias = a heuristic grasp in the view's
    centroid frame, plus the 2.5 cm pull-back) must execute exactly that grasp: same X_OG, same outcome."""
    import torch

    from dexdrake.learning import bps, checkpoints, networks
    from dexdrake.learning.inference import PULL_BACK_DISTANCE
    from dexdrake.learning.rotations import matrix_to_rotation_6d

    obj, config = get_object("tomato_soup_can"), small_config(trials=1)
    scene = evaluation.sample_scene(obj, 0, 0, config)
    heuristic_Camera = evaluation.MethodSuite(["heuristic"], config=config).propose("heuristic", scene, 0)
    _, X_CameraCentroid = bps.centroid_frame(scene.points_Camera)
    target = heuristic_Camera.transformed(np.linalg.inv(X_CameraCentroid), "centroid")
    R, t = target.rotations[0], target.translations[0]
    generator = networks.DexGenerator(networks.GeneratorConfig(hidden_width=8, block_width=16))
    with torch.no_grad():
        for head, bias in ((generator.rotation_head, matrix_to_rotation_6d(R)),
                           (generator.translation_head, t + PULL_BACK_DISTANCE * R[:, 0]),
                           (generator.joints_head, target.joints[0])):
            head.weight.zero_()
            head.bias.copy_(torch.as_tensor(np.asarray(bias), dtype=torch.float32))
    checkpoints.save(tmp_path / "generator", generator)
    _, records = evaluation.run_protocol([obj], ["heuristic", "dexgan"], seeds=[0], model_dir=tmp_path,
                                         config=config, progress=False)
    heuristic, dexgan = records
    assert heuristic["outcome"] != "collision"  # a simulated trial, not a rejected pose
    np.testing.assert_allclose(dexgan["palm_pose"], heuristic["palm_pose"], atol=2e-5)
    assert dexgan["outcome"] == heuristic["outcome"]


def test_metrics_of_the_generators_go_into_the_same_report(tmp_path, capsys):
    import shutil

    import torch

    from dexdrake.cli.main import main
    from dexdrake.learning import checkpoints, dataset, metrics, toy

    torch.set_num_threads(1)
    model = _tiny_models(tmp_path / "model")
    (model / "cgan").mkdir()
    shutil.copytree(model / "generator", model / "cgan" / "generator")
    writer = dataset.DatasetWriter(tmp_path / "data")
    records = toy.make_toy_objects(3, num_views=2, seed=4, split="test", config=toy.ToyConfig(bps_dim=4096))
    writer.write_shard("shard_000", records)
    results = evaluation.generator_metrics(tmp_path / "data", model, num_samples=5)
    assert set(results) == {"dexgan", "ffhnet", "cgan"}
    # The same numbers as dexdrake.learning.metrics on the same items.
    expected = metrics.evaluate_generator(checkpoints.load(model / "generator"), metrics.items_from_objects(records),
                                          num_samples=5)
    assert results["dexgan"]["coverage"] == pytest.approx(expected.coverage)
    assert results["cgan"]["translation_mean"] == pytest.approx(results["dexgan"]["translation_mean"])
    # The shipped model is named as a scenario names it, never by this machine's folders.
    shipped = evaluation.generator_metrics(tmp_path / "data", None, num_samples=2)
    assert {name: result["checkpoint"] for name, result in shipped.items()} == {
        "dexgan": "pretrained://generator", "ffhnet": "pretrained://ffhnet"}
    code = main(["evaluate", "--objects", "mug", "--trials", "1", "--methods", "heuristic", "--no-progress",
                 "--metrics", "--data", str(tmp_path / "data"), "--model", str(model), "--metrics-samples", "5",
                 "--report", str(tmp_path / "report")])
    assert code == 0
    markdown = (tmp_path / "report" / "per_object.md").read_text()
    assert "MAGD and coverage" in markdown and "| ffhnet |" in markdown
    document = json.loads((tmp_path / "report" / "sim_benchmark.json").read_text())
    assert document["metrics"]["ffhnet"]["coverage"] == pytest.approx(results["ffhnet"]["coverage"])
    with pytest.raises(DexdrakeError, match="generator checkpoint"):
        evaluation.generator_metrics(tmp_path / "data", tmp_path / "data")
    assert main(["evaluate", "--objects", "mug", "--metrics"]) == 2
    assert "--data" in capsys.readouterr().err
