"""The shipped model (dexdrake/learning/pretrained/): it loads by default everywhere, and it has learnt.

The learnt-behaviour checks use the committed test split (`dexdrake.paths.TEST_SPLIT`, objects never trained on;
its compact shards' view cache is rendered into a temporary copy):
the shipped generator must place its grasps far closer to the lifted grasps of each view than an
untrained network does, and the shipped evaluator must rank lifted grasps above failed ones.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from dexdrake.learning import checkpoints, dataset, metrics
from dexdrake.learning.inference import FastEvaluator, GraspModel
from dexdrake.learning.networks import DexGenerator
from dexdrake.paths import TEST_SPLIT as TEST_SPLIT_NAME, TRAINING_SPLIT, pretrained_dir

TEST_SPLIT = Path(__file__).resolve().parent.parent / TEST_SPLIT_NAME
SHIPPED = (("generator", "generator"), ("discriminator", "discriminator"), ("evaluator", "evaluator"),
           ("ffhnet", "ffhnet"))


@pytest.fixture(scope="module")
def test_split_dir(tmp_path_factory) -> Path:
    """A copy of the committed test split with its view cache rendered (~30 ms a view)."""
    from dexdrake.datagen import view_cache

    copy = tmp_path_factory.mktemp(TEST_SPLIT.name)
    for path in TEST_SPLIT.iterdir():
        if path.is_file():
            shutil.copy(path, copy / path.name)
    cache = TEST_SPLIT / dataset.VIEW_CACHE_DIR
    if cache.is_dir():  # rendered here before: reuse it
        shutil.copytree(cache, copy / dataset.VIEW_CACHE_DIR)
    view_cache.render_view_cache(copy)
    return copy


@pytest.fixture(scope="module")
def test_split(test_split_dir):
    return dataset.open_dataset(test_split_dir)


def test_shipped_checkpoints_load_small_and_say_how_they_were_made():
    for folder, kind in SHIPPED:
        network = checkpoints.load(pretrained_dir() / folder, expected_kind=kind)
        assert network.config.bps_dim == 4096
        assert network.checkpoint_metadata["dataset"] == TRAINING_SPLIT
        assert network.checkpoint_metadata["epoch"] >= 1
    size = sum(path.stat().st_size for path in pretrained_dir().rglob("*") if path.is_file())
    assert size < 70e6, f"the shipped model is {size / 1e6:.1f} MB"
    model = GraspModel.from_directory()
    assert model.pull_back_distance == 0.0  # trained on grasps stored where closing starts


def test_generate_command_uses_the_shipped_model_without_flags(tmp_path, capsys):
    from dexdrake.cli.main import main

    rng = np.random.default_rng(0)
    points = rng.normal(scale=0.03, size=(800, 3)) + np.array([0.0, 0.0, 0.6])
    np.save(tmp_path / "cloud.npy", points)
    assert main(["generate", "--cloud", str(tmp_path / "cloud.npy"), "--n", "20", "--json"]) == 0
    grasps = json.loads(capsys.readouterr().out)["grasps"]
    assert len(grasps) == 20
    scores = [g["score"] for g in grasps]
    assert scores == sorted(scores, reverse=True) and all(0.0 <= s <= 1.0 for s in scores)


def test_shipped_generator_places_grasps_near_lifted_ones_of_unseen_objects(test_split):
    items = metrics.items_from_objects(test_split.split("test", by_pose=True), max_items=60, seed=0)
    shipped = checkpoints.load(pretrained_dir() / "generator", "generator")
    torch.manual_seed(0)
    untrained = DexGenerator().eval()
    with torch.no_grad():
        trained_result = metrics.evaluate_generator(shipped, items, num_samples=20, seed=0)
        untrained_result = metrics.evaluate_generator(untrained, items, num_samples=20, seed=0)
    assert trained_result.translation_mean < 0.5 * untrained_result.translation_mean
    assert trained_result.rotation_mean < untrained_result.rotation_mean


def test_shipped_generator_proposes_distinct_alternatives(test_split):
    """Many different grasps per cloud, so the ranked methods choose among real alternatives. The set
    generator returns its existing slots, and few exist where an object has few lifted grasps (the
    banana: 2), so the check is over the first 8 test objects' first views."""
    shipped = checkpoints.load(pretrained_dir() / "generator", "generator")
    spreads = []
    for record in test_split.objects[:8]:
        bps = torch.from_numpy(record.view_bps[0].astype(np.float32))
        with torch.no_grad():
            sample = shipped.sample(bps.unsqueeze(0), 100, torch.Generator().manual_seed(0))
        spreads.append(sample.translation.std(dim=0).mean().item())
    assert np.median(spreads) > 0.01, f"translations spread {np.round(np.array(spreads) * 1000, 1)} mm"


def test_shipped_evaluator_ranks_lifted_above_failed_grasps_of_unseen_objects(test_split):
    evaluator = FastEvaluator(checkpoints.load(pretrained_dir() / "evaluator", "evaluator"))
    scores, labels = [], []
    for record in test_split.split("test", by_pose=True):
        if not record.num_views or not record.num_grasps:
            continue
        grasps = record.grasps().transformed(record.view_X_CO[0], frame="centroid")
        logits = evaluator(torch.from_numpy(record.view_bps[0].astype(np.float32)),
                           torch.from_numpy(grasps.rotations).float(), torch.from_numpy(grasps.translations).float())
        scores.append(logits.numpy())
        labels.append(record.positive_mask.astype(float))
    auc = metrics.roc_auc(np.concatenate(scores), np.concatenate(labels))
    assert auc > 0.6, auc


def test_metrics_command_takes_the_shipped_generator_by_its_uri(test_split_dir, capsys):
    from dexdrake.cli.main import main

    assert main(["metrics", "--data", str(test_split_dir), "--model", "pretrained://generator", "--items", "2",
                 "--n", "10", "--json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["kind"] == "generator" and Path(document["model"]) == pretrained_dir() / "generator"
    assert document["num_items"] == 2 and document["num_generated"] == 20
    # Without --model: the shipped generator too.
    assert main(["metrics", "--data", str(test_split_dir), "--items", "2", "--n", "10", "--json"]) == 0
    assert Path(json.loads(capsys.readouterr().out)["model"]) == pretrained_dir() / "generator"


def test_a_model_folder_without_the_checkpoint_is_named_with_the_folders_it_needs(tmp_path):
    (tmp_path / "evaluator").mkdir()
    with pytest.raises(checkpoints.CheckpointError, match=r"no generator or ffhnet checkpoint in .*generator/ or ffhnet/"):
        checkpoints.checkpoint_folder(tmp_path, ("generator", "ffhnet"))
    assert checkpoints.checkpoint_folder(None, ("generator", "ffhnet")) == pretrained_dir() / "generator"
    assert checkpoints.checkpoint_folder("pretrained", "ffhnet") == pretrained_dir() / "ffhnet"


def test_model_options_take_the_pretrained_uri(tmp_path, capsys):
    from dexdrake.cli.main import main

    np.save(tmp_path / "cloud.npy", np.random.default_rng(1).normal(scale=0.03, size=(600, 3)) + [0.0, 0.0, 0.6])
    assert main(["generate", "--cloud", str(tmp_path / "cloud.npy"), "--n", "5", "--model", "pretrained://",
                 "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["grasps"]) == 5
    code = main(["generate", "--cloud", str(tmp_path / "cloud.npy"), "--model", "pretrained://nothing_here"])
    assert code != 0 and "nothing_here does not exist" in capsys.readouterr().err
