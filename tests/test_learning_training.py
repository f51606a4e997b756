"""Dataset format, training loops and metrics, on toy data on the CPU (one thread)."""

from __future__ import annotations

import dataclasses as dc
import json
import time

import h5py
import numpy as np
import pytest
import torch

from dexdrake.errors import DexdrakeError
from dexdrake.learning import checkpoints, dataset, metrics, toy, training
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.learning.networks import DexDiscriminator, DexGenerator, DiscriminatorConfig, EvaluatorConfig, GeneratorConfig

torch.set_num_threads(1)

# The toy problem for the learning tests: grasps on the top face of boxes of random size seen from a
# camera within +-0.5 rad of azimuth; a 256-point BPS and small networks, so it trains in seconds.
TOY = toy.ToyConfig(bps_dim=256, azimuth_range=(-0.5, 0.5), grasp_faces=("+z",), grasps_per_face=20)
SMALL = {"hidden_width": 64, "block_width": 128}
FAST = dict(batch_size=64, learning_rate=5e-4, progress=False)


@pytest.fixture(scope="module")
def toy_train():
    return toy.make_toy_objects(40, num_views=8, seed=1, config=TOY)


@pytest.fixture(scope="module")
def toy_test_items():
    return metrics.items_from_objects(toy.make_toy_objects(10, num_views=2, seed=2, config=TOY, split="test"))


def small_gan_configs():
    return GeneratorConfig(bps_dim=TOY.bps_dim, **SMALL), DiscriminatorConfig(bps_dim=TOY.bps_dim, **SMALL)


def tiny_objects(seed=0, count=3, views=4, bps_dim=32):
    """Hand-made records with random content (not the toy geometry), for format tests."""
    rng = np.random.default_rng(seed)
    records = []
    for index in range(count):
        grasps = 6
        records.append(dataset.ObjectRecord(
            name=f"thing_{index}", split="train" if index else "test",
            grasp_rotations=np.tile(np.eye(3), (grasps, 1, 1)), grasp_translations=rng.normal(size=(grasps, 3)) * 0.05,
            grasp_joints=rng.normal(size=(grasps, 12)) * 0.1,
            grasp_outcomes=["lifted", "slipped", "dropped", "collision", "lifted", "lifted"],
            view_bps=rng.uniform(0, 0.2, (views, bps_dim)).astype(np.float16),
            view_X_CO=np.tile(np.eye(4), (views, 1, 1)), seed=index,
        ))
    return records


# ------------------------------------------------------------------------------------------------
# (3) dataset round trip and errors


def test_dataset_write_read_round_trip(tmp_path):
    records = tiny_objects()
    writer = dataset.DatasetWriter(tmp_path / "data", generator_version="test-1", seed=7)
    writer.write_shard("shard_a", records[:2], metadata={"worker": "w0"})
    writer.write_shard("shard_b", records[2:])
    assert writer.finished_shards() == ["shard_a", "shard_b"]
    assert not list((tmp_path / "data").glob(".*"))  # no temp files left behind
    data = dataset.open_dataset(tmp_path / "data")
    assert [r.name for r in data.objects] == ["thing_0", "thing_1", "thing_2"]
    assert data.bps_dim == 32 and data.shards["shard_a"]["generator_version"] == "test-1"
    assert data.shards["shard_a"]["seed"] == 7 and data.shards["shard_a"]["meta_worker"] == "w0"
    for original, loaded in zip(records, data.objects):
        assert loaded.split == original.split and loaded.seed == original.seed
        np.testing.assert_array_equal(loaded.grasp_outcomes, original.grasp_outcomes)
        np.testing.assert_array_equal(loaded.view_bps, original.view_bps)
        assert loaded.view_bps.dtype == np.float16
        np.testing.assert_allclose(loaded.grasp_translations, original.grasp_translations)
        assert np.all(np.isnan(loaded.view_X_WCamera))
    assert [r.name for r in data.split("test")] == ["thing_0"]
    assert data.summary()["train"] == {"objects": 2, "grasps": 12, "positives": 6, "views": 8}


def test_object_split_over_two_shards_is_merged(tmp_path):
    first, second = tiny_objects(seed=0, count=1)[0], tiny_objects(seed=1, count=1)[0]
    writer = dataset.DatasetWriter(tmp_path)
    writer.write_shard("part_1", [first])
    writer.write_shard("part_2", [second])
    (merged,) = dataset.open_dataset(tmp_path).objects
    assert merged.num_grasps == 12 and merged.num_views == 8


def test_views_pair_only_with_grasps_of_their_resting_pose(tmp_path):
    # Two shards of one object in different stable poses (as datagen writes them): the reader keeps
    # the pose of every grasp and view, and by_pose splits them so training never pairs across poses.
    first, second = tiny_objects(seed=0, count=1)[0], tiny_objects(seed=1, count=1)[0]
    writer = dataset.DatasetWriter(tmp_path)
    writer.write_shard("thing-p00", [first], metadata={"stable_pose_index": 0})
    writer.write_shard("thing-p01", [second], metadata={"stable_pose_index": 3})
    data = dataset.open_dataset(tmp_path)
    (merged,) = data.split("test")
    assert sorted(set(merged.grasp_pose)) == [0, 3] and sorted(set(merged.view_pose)) == [0, 3]
    parts = data.split("test", by_pose=True)
    assert [p.name for p in parts] == ["thing_0@pose0", "thing_0@pose3"]
    np.testing.assert_allclose(parts[0].grasp_translations, first.grasp_translations)
    np.testing.assert_allclose(parts[1].grasp_translations, second.grasp_translations)
    assert all(p.num_views == 4 and p.num_grasps == 6 for p in parts)
    # Every generator item of a pose-3 view carries a grasp lifted in pose 3.
    items = dataset.GeneratorTrainingSet(parts, seed=0, samples_per_view=20)
    pose3 = {tuple(np.round(t, 5)) for t in second.grasp_translations[second.positive_mask]}
    rows = np.flatnonzero(items.view_object[items._columns["view"]] == 1)
    assert rows.size and all(tuple(np.round(t, 5)) in pose3 for t in items.batch(rows)["translation"].numpy())
    # A record written without pose metadata stays whole.
    assert tiny_objects(count=1)[0].by_pose()[0].name == "thing_0"
    with pytest.raises(DexdrakeError, match="view_pose"):
        dc.replace(first, view_pose=np.zeros(2, int))


def test_corrupt_shard_names_the_file(tmp_path):
    writer = dataset.DatasetWriter(tmp_path)
    writer.write_shard("good", tiny_objects()[:1])
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"this is not an HDF5 file")
    with pytest.raises(DexdrakeError, match="bad.h5"):
        dataset.open_dataset(tmp_path)


def test_wrong_version_and_missing_directory(tmp_path):
    path = dataset.DatasetWriter(tmp_path).write_shard("old", tiny_objects()[:1])
    with h5py.File(path, "a") as file:
        file.attrs["format_version"] = 99
    with pytest.raises(DexdrakeError, match="format version 99"):
        dataset.open_dataset(tmp_path)
    with pytest.raises(DexdrakeError, match="does not exist"):
        dataset.open_dataset(tmp_path / "nowhere")
    with pytest.raises(DexdrakeError, match="unknown grasp outcome"):
        dc.replace(tiny_objects()[0], grasp_outcomes=["lifted"] * 5 + ["exploded"])


def test_generator_items_are_positives_in_the_centroid_frame():
    record = toy.make_toy_objects(1, num_views=3, seed=4, config=TOY)[0]
    training_set = dataset.GeneratorTrainingSet([record], seed=0, samples_per_view=5)
    assert len(training_set) == 15
    batch = training_set.batch(np.arange(15))
    for row in range(15):
        view = row % 3
        truth = record.positive_grasps_in_view(view)
        distance = np.linalg.norm(truth.translations - batch["translation"][row].numpy(), axis=1)
        k = int(np.argmin(distance))
        assert distance[k] < 1e-5
        np.testing.assert_allclose(truth.rotations[k].reshape(9), batch["rotation"][row].numpy(), atol=1e-5)
        np.testing.assert_array_equal(batch["bps"][row].numpy(), record.view_bps[view])
    # same seed and epoch -> same items; another epoch -> other grasp choices
    again = dataset.GeneratorTrainingSet([record], seed=0, samples_per_view=5)
    assert torch.equal(again.batch(np.arange(15))["translation"], batch["translation"])
    again.set_epoch(1)
    assert not torch.equal(again.batch(np.arange(15))["translation"], batch["translation"])


def test_evaluator_mix_and_hard_negatives():
    record = toy.make_toy_objects(1, num_views=4, seed=5, config=dc.replace(TOY, grasps_per_face=50, failures_per_object=50))[0]
    training_set = dataset.EvaluatorTrainingSet([record], seed=0)
    labels = training_set.batch(np.arange(len(training_set)))["label"].numpy()
    assert len(training_set) == 100 and labels.sum() == 30  # 30 % positives, 30 % failures, 40 % hard negatives
    rng = np.random.default_rng(0)
    R, p = toy._random_rotations(10, rng), rng.normal(size=(10, 3)) * 0.05
    R_hard, p_hard = dataset.hard_negatives(R, p, rng)
    np.testing.assert_allclose(np.abs(p_hard - p), 0.03, atol=1e-9)
    from itertools import product

    from dexdrake.learning.rotations import euler_to_matrix, geodesic_angle, matrix_to_euler

    candidates = np.stack([euler_to_matrix(matrix_to_euler(R) + 0.6 * np.array(signs)) for signs in product((-1, 1), repeat=3)])
    assert np.all(np.min(geodesic_angle(candidates, R_hard[None]), axis=0) < 1e-6)  # one of the 8 sign choices
    assert np.all(geodesic_angle(R, R_hard) > 0.5)
    # Approach-pushed negatives: the same rotation as a positive, moved 2-5 cm along its own +x (into
    # the object); the paper's mix (fraction 0) stays as it was.
    pushed = dataset.EvaluatorTrainingSet([record], seed=0, mix=dataset.EvaluatorMix(approach_negative_fraction=1.0))
    items = pushed.batch(np.arange(len(pushed)))
    positives = record.grasps(record.positive_mask).transformed(record.view_X_CO[0], frame="centroid")
    hard = items["label"].numpy() == 0
    assert int(hard.sum()) == 70
    R_items = items["rotation"].numpy().reshape(-1, 3, 3)
    X_CO = record.view_X_CO[pushed._columns["view"]]
    # Back in the object frame, each pushed negative is a positive shifted along its approach axis.
    R_O = np.einsum("nji,njk->nik", X_CO[:, :3, :3], R_items)
    p_O = np.einsum("nji,nj->ni", X_CO[:, :3, :3], items["translation"].numpy() - X_CO[:, :3, 3])
    matched = 0
    for R_n, p_n in zip(R_O[hard], p_O[hard]):
        same = np.flatnonzero(np.abs(record.grasp_rotations - R_n).max(axis=(1, 2)) < 1e-4)
        if same.size:
            depth = (p_n - record.grasp_translations[same]) @ R_n[:, 0]
            lateral = np.linalg.norm(p_n - record.grasp_translations[same] - depth[:, None] * R_n[:, 0], axis=1)
            matched += bool(np.any((depth > 0.0199) & (depth < 0.0501) & (lateral < 1e-4)))
    assert len(positives) and matched == 40  # every hard negative (40 of 100); the 30 executed failures are not


# ------------------------------------------------------------------------------------------------
# (5) metrics on hand-built cases


def grasps(translations, rotations=None, joints=None):
    translations = np.asarray(translations, dtype=np.float64)
    count = len(translations)
    rotations = np.tile(np.eye(3), (count, 1, 1)) if rotations is None else rotations
    joints = np.zeros((count, 12)) if joints is None else joints
    return GraspCandidates.unscored(rotations, translations, joints)


def test_magd_and_coverage_known_values():
    ground_truth = grasps([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    rotation_z90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    joints = np.zeros((3, 12))
    joints[1, :4] = 0.5  # L2 distance 1.0
    generated = grasps([[0.1, 0, 0], [0.9, 0, 0], [0.0, 0.0, 0.2]],
                       rotations=np.stack([np.eye(3), rotation_z90, np.eye(3)]), joints=joints)
    match = metrics.match_grasps(generated, ground_truth)
    np.testing.assert_array_equal(match.match, [0, 1, 0])
    np.testing.assert_allclose(match.translation, [0.1, 0.1, 0.2], atol=1e-12)
    np.testing.assert_allclose(match.rotation, [0, np.pi / 2, 0], atol=1e-7)
    np.testing.assert_allclose(match.joints, [0, 1, 0], atol=1e-12)
    result = metrics.magd(generated, ground_truth)
    assert result.coverage == pytest.approx(2 / 4)
    assert result.translation_mean == pytest.approx(0.4 / 3)
    assert result.translation_squared_sum == pytest.approx(0.01 + 0.01 + 0.04)
    assert result.rotation_sum == pytest.approx(np.pi / 2)
    assert result.joints_squared_sum == pytest.approx(1.0)
    # over two items: means over all grasps, coverage averaged per item
    perfect = metrics.match_grasps(ground_truth, ground_truth)
    both = metrics.summarize([match, perfect])
    assert both.coverage == pytest.approx((0.5 + 1.0) / 2)
    assert both.num_generated == 7 and both.translation_mean == pytest.approx(0.4 / 7)


def test_roc_auc_known_values():
    assert metrics.roc_auc([0.9, 0.8, 0.1, 0.2], [1, 1, 0, 0]) == 1.0
    assert metrics.roc_auc([0.1, 0.2, 0.9, 0.8], [1, 1, 0, 0]) == 0.0
    assert metrics.roc_auc([0.5, 0.5], [1, 0]) == 0.5


# ------------------------------------------------------------------------------------------------
# (1) GAN on the toy distribution, (2) evaluator


def test_gan_learns_toy_distribution_and_distance_losses_matter(toy_train, toy_test_items):
    """The issue's requirement: trained MAGD << untrained, coverage >> untrained, vanilla much worse.
    Also pins the diagnosis of docs/training.md: the paper's paired target learns the mean (low MAGD)
    but collapses (coverage near 1/|GT|); the chamfer target spreads the samples over the positives."""
    generator_config, discriminator_config = small_gan_configs()
    torch.manual_seed(0)
    untrained = metrics.evaluate_generator(DexGenerator(generator_config), toy_test_items, num_samples=60)
    variants = {
        "paired": dict(distance_target="paired"),  # the paper's objective, latent_samples 1
        "chamfer": dict(),  # the default: chamfer, 4 latents per row, 16 positives per item
        "vanilla": dict(distance_losses=False),
    }
    results = {}
    for name, options in variants.items():
        config = training.TrainingConfig(epochs=25, **options, **FAST)
        data = dataset.GeneratorTrainingSet(toy_train, seed=0, samples_per_view=4, positives_per_item=16)
        run = training.train_gan(data, config=config, generator_config=generator_config,
                                 discriminator_config=discriminator_config)
        results[name] = metrics.evaluate_generator(run.networks["generator"], toy_test_items, num_samples=60)
    trained, paired, vanilla = results["chamfer"], results["paired"], results["vanilla"]
    assert trained.translation_mean < 0.3 * untrained.translation_mean
    assert trained.rotation_mean < 0.3 * untrained.rotation_mean
    assert trained.joints_mean < 0.3 * untrained.joints_mean
    assert trained.coverage >= max(3.0 * untrained.coverage, 0.3)  # measured 0.47; untrained 0.05
    assert vanilla.translation_mean > 5 * trained.translation_mean
    assert vanilla.joints_mean > 5 * trained.joints_mean
    assert vanilla.coverage < 0.5 * trained.coverage
    # the paper's paired objective: accurate on average, but (nearly) one grasp per view
    assert paired.translation_mean < 0.3 * untrained.translation_mean
    assert trained.coverage >= 3.0 * paired.coverage  # measured 0.47 vs 0.07


def test_set_distances_on_a_hand_built_case():
    """One row, two generated grasps, three positives (one padding): only translations differ."""
    config = training.TrainingConfig(translation_weight=3.0, rotation_weight=1.0, joints_weight=1.0)
    eye = torch.eye(3).reshape(1, 1, 9)
    batch = {
        "positives_translation": torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [5.0, 0, 0]]]),
        "positives_rotation": eye.expand(1, 3, 9), "positives_joints": torch.zeros(1, 3, 12),
        "positives_mask": torch.tensor([[1.0, 1.0, 0.0]]),
    }
    generated_t = torch.tensor([[[0.0, 0, 0], [0.0, 0, 0]]])  # both grasps on positive 0
    args = (eye.expand(1, 2, 9), generated_t, torch.zeros(1, 2, 12), batch)
    # weighted squared distance = 3 * |dt|^2 / 3 = |dt|^2; padding (at 5 m) is ignored
    assert training._set_distance(dc.replace(config, distance_target="nearest"), *args).item() == pytest.approx(0.0)
    # chamfer adds positive 1's distance to its nearest grasp: 0.5 * (0 + (0 + 1) / 2)
    assert training._set_distance(config, *args).item() == pytest.approx(0.25)
    with pytest.raises(DexdrakeError, match="latent_samples >= 2"):
        training.TrainingConfig(latent_samples=1)
    with pytest.raises(DexdrakeError, match="unknown distance_target"):
        training.TrainingConfig(distance_target="mean")
    assert training.TrainingConfig(distance_target="paired").latent_samples == 1
    assert training.TrainingConfig().latent_samples == 4


def test_generator_items_carry_k_positives_of_the_same_view():
    record = toy.make_toy_objects(1, num_views=3, seed=4, config=TOY)[0]  # 20 positives
    plain = dataset.GeneratorTrainingSet([record], seed=0, samples_per_view=2)
    many = dataset.GeneratorTrainingSet([record], seed=0, samples_per_view=2, positives_per_item=8)
    batch, batch_k = plain.batch(np.arange(6)), many.batch(np.arange(6))
    assert torch.equal(batch["translation"], batch_k["translation"])  # K does not change the paired items
    assert batch_k["positives_translation"].shape == (6, 8, 3) and batch_k["positives_mask"].all()
    for row in range(6):
        truth = record.positive_grasps_in_view(row % 3)
        distance = np.linalg.norm(truth.translations[None] - batch_k["positives_translation"][row].numpy()[:, None], axis=2)
        nearest = distance.argmin(axis=1)
        assert distance.min(axis=1).max() < 1e-5 and len(set(nearest)) == 8  # 8 distinct positives of this view
        np.testing.assert_allclose(truth.rotations[nearest].reshape(8, 9), batch_k["positives_rotation"][row].numpy(), atol=1e-5)
        np.testing.assert_allclose(truth.joints[nearest], batch_k["positives_joints"][row].numpy(), atol=1e-6)
    padded = dataset.GeneratorTrainingSet([record], seed=0, positives_per_item=25).batch([0, 1])
    assert padded["positives_mask"].sum(dim=1).tolist() == [20.0, 20.0]
    with pytest.raises(DexdrakeError, match="positives_per_item"):
        training.train_gan(plain, config=training.TrainingConfig(epochs=1, **FAST))


def test_evaluator_separates_positives_from_negatives():
    config = dc.replace(TOY, failures_per_object=30)
    train_objects = toy.make_toy_objects(40, num_views=6, seed=11, config=config)
    held_out = dataset.EvaluatorTrainingSet(toy.make_toy_objects(10, num_views=4, seed=12, config=config), seed=3)
    run = training.train_evaluator(
        dataset.EvaluatorTrainingSet(train_objects, seed=0), config=training.TrainingConfig(epochs=15, **FAST),
        network_config=EvaluatorConfig(bps_dim=TOY.bps_dim, **SMALL),
    )
    batch = held_out.batch(np.arange(len(held_out)))
    with torch.no_grad():
        scores = run.networks["evaluator"](batch["bps"], batch["rotation"], batch["translation"])
    assert metrics.roc_auc(scores.numpy(), batch["label"].numpy()) >= 0.9


def _grasps_whose_success_is_the_preshape(seed: int, count: int = 12, views: int = 4, bps_dim: int = 64):
    """Records in which every pose is executed twice, once lifted and once failed: the lifted copy has its
    first joint open (+0.3 rad), the failed one closed (-0.3 rad). The pose alone cannot tell them apart."""
    rng = np.random.default_rng(seed)
    records = []
    for index in range(count):
        poses = 20
        R = toy._random_rotations(poses, rng)
        p = rng.normal(size=(poses, 3)) * 0.04
        joints = rng.normal(size=(2 * poses, 12)) * 0.05
        joints[:poses, 0] += 0.3
        joints[poses:, 0] -= 0.3
        records.append(dataset.ObjectRecord(
            name=f"preshape_{index}", split="train", grasp_rotations=np.concatenate([R, R]),
            grasp_translations=np.concatenate([p, p]), grasp_joints=joints,
            grasp_outcomes=["lifted"] * poses + ["dropped"] * poses,
            view_bps=rng.uniform(0, 0.2, (views, bps_dim)).astype(np.float16),
            view_X_CO=np.tile(np.eye(4), (views, 1, 1)), seed=index,
        ))
    return records


def test_an_evaluator_that_reads_the_joints_learns_what_the_preshape_decides():
    # Lifted and failed grasps only (no perturbed positives, which the pose alone would tell apart).
    mix = dataset.EvaluatorMix(positive_fraction=0.5, failure_fraction=0.5, hard_negative_fraction=0.0)
    held_out = dataset.EvaluatorTrainingSet(_grasps_whose_success_is_the_preshape(seed=2, count=4), seed=3, mix=mix)
    batch = held_out.batch(np.arange(len(held_out)))
    assert batch["joints"].shape == (len(held_out), 12)
    auc = {}
    for joint_inputs in (0, 12):
        run = training.train_evaluator(
            dataset.EvaluatorTrainingSet(_grasps_whose_success_is_the_preshape(seed=1), seed=0, mix=mix),
            config=training.TrainingConfig(epochs=12, **FAST),
            network_config=EvaluatorConfig(bps_dim=64, joint_inputs=joint_inputs, **SMALL),
        )
        network = run.networks["evaluator"].eval()
        with torch.no_grad():
            scores = network(batch["bps"], batch["rotation"], batch["translation"], batch["joints"])
        auc[joint_inputs] = metrics.roc_auc(scores.numpy(), batch["label"].numpy())
    assert auc[12] >= 0.95 and auc[0] <= 0.7, auc


def test_vae_trains_and_reduces_reconstruction_error(toy_train):
    from dexdrake.learning.networks import FFHNetConfig

    network_config = FFHNetConfig(generator=GeneratorConfig(bps_dim=TOY.bps_dim, **SMALL), bps_dim=TOY.bps_dim, **SMALL)
    run = training.train_vae(dataset.GeneratorTrainingSet(toy_train, seed=0), config=training.TrainingConfig(epochs=6, **FAST),
                             network_config=network_config)
    assert run.history[-1]["mse_translation"] < 0.5 * run.history[0]["mse_translation"]
    assert np.isfinite(run.history[-1]["kl"])


def test_a_diverging_run_stops_with_a_clear_error(toy_train):
    from dexdrake.learning.networks import FFHNetConfig

    network_config = FFHNetConfig(generator=GeneratorConfig(bps_dim=TOY.bps_dim, **SMALL), bps_dim=TOY.bps_dim, **SMALL)
    config = training.TrainingConfig(epochs=6, **{**FAST, "learning_rate": 1e12, "weight_decay": 0.0})
    with pytest.raises(DexdrakeError, match=r"training vae diverged: .*not finite at epoch \d+, batch \d+.*lower the learning rate"):
        training.train_vae(dataset.GeneratorTrainingSet(toy_train, seed=0), config=config, network_config=network_config)


# ------------------------------------------------------------------------------------------------
# (4) determinism and resume


def _tiny_gan_run(toy_train, out_dir=None, epochs=4, resume=False, checkpoint_every=2):
    generator_config, discriminator_config = small_gan_configs()
    config = training.TrainingConfig(epochs=epochs, checkpoint_every=checkpoint_every, seed=3, **FAST)
    return training.train_gan(toy_train[:10], out_dir, config, generator_config, discriminator_config, resume=resume)


def _weights(network):
    return {name: value.clone() for name, value in network.state_dict().items()}


def test_same_seed_same_weights_and_resume_matches(toy_train, tmp_path):
    first = _weights(_tiny_gan_run(toy_train).networks["generator"])
    second = _weights(_tiny_gan_run(toy_train).networks["generator"])
    assert all(torch.equal(first[name], second[name]) for name in first)

    # interrupted after 2 epochs (checkpoint at 2), then resumed to 4
    _tiny_gan_run(toy_train, tmp_path / "run", epochs=2)
    state = torch.load(tmp_path / "run" / training.STATE_FILE, weights_only=True)
    assert state["epoch"] == 2 and state["optimisers"]["generator"]["state"]
    resumed = _tiny_gan_run(toy_train, tmp_path / "run", epochs=4, resume=True)
    assert [row["epoch"] for row in resumed.history] == [1, 2, 3, 4]
    resumed_weights = _weights(resumed.networks["generator"])
    assert all(torch.allclose(first[name], resumed_weights[name], atol=1e-6) for name in first)
    loaded = checkpoints.load(tmp_path / "run" / "generator", "generator")
    assert loaded.checkpoint_metadata["epoch"] == 4
    assert (tmp_path / "run" / "snapshots" / "epoch_0002" / "discriminator" / "weights.pt").is_file()
    assert len((tmp_path / "run" / training.METRICS_FILE).read_text().strip().splitlines()) == 5


class _TickingClock:
    """A stand-in for time.monotonic that moves 10 s at every reading (an epoch reads it twice)."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        self.now += 10.0
        return self.now


def test_a_time_limit_stops_before_an_epoch_that_would_overrun_and_resume_goes_on(toy_train, tmp_path, monkeypatch):
    first = _weights(_tiny_gan_run(toy_train).networks["generator"])
    clock = _TickingClock()
    monkeypatch.setattr(training.time, "monotonic", clock)
    generator_config, discriminator_config = small_gan_configs()
    # Epoch 1 runs from t = 20 to 30 s; before epoch 2 (t = 40 s) another 10 s epoch would end past 45 s.
    config = training.TrainingConfig(epochs=4, checkpoint_every=2, seed=3, stop_at=45.0, **FAST)
    stopped = training.train_gan(toy_train[:10], tmp_path / "run", config, generator_config, discriminator_config)
    assert stopped.stopped and stopped.epochs_completed == 1 and [row["epoch"] for row in stopped.history] == [1]
    # Stopped between checkpoints: the state of epoch 1 is saved all the same.
    assert torch.load(tmp_path / "run" / training.STATE_FILE, weights_only=True)["epoch"] == 1
    monkeypatch.undo()
    resumed = _tiny_gan_run(toy_train, tmp_path / "run", epochs=4, resume=True)
    assert not resumed.stopped and resumed.epochs_completed == 4
    resumed_weights = _weights(resumed.networks["generator"])
    assert all(torch.allclose(first[name], resumed_weights[name], atol=1e-6) for name in first)
    # A limit already past runs no epoch at all.
    config = training.TrainingConfig(epochs=2, checkpoint_every=2, seed=3, stop_at=time.monotonic() - 1.0, **FAST)
    none = training.train_gan(toy_train[:10], None, config, generator_config, discriminator_config)
    assert none.stopped and none.epochs_completed == 0 and none.history == []


def test_resume_without_state_is_a_clear_error(toy_train, tmp_path):
    with pytest.raises(DexdrakeError, match="cannot resume"):
        _tiny_gan_run(toy_train, tmp_path / "empty", resume=True)


# ------------------------------------------------------------------------------------------------
# (6) the command line


def test_cli_train_stop_after_saves_the_state_says_so_and_resume_finishes(tmp_path, capsys, monkeypatch):
    from dexdrake.cli.main import main

    objects = toy.make_toy_objects(4, num_views=3, seed=8, config=TOY)
    dataset.DatasetWriter(tmp_path / "tiny_dataset", generator_version="toy").write_shard("all", objects)
    out = tmp_path / "model"
    command = ["train", "gan", "--data", str(tmp_path / "tiny_dataset"), "--out", str(out), "--epochs", "4",
               "--batch-size", "8", "--hidden-width", "32", "--block-width", "64", "--checkpoint-every", "4",
               "--no-progress"]
    monkeypatch.setattr(time, "monotonic", _TickingClock())  # 10 s a reading: 4 epochs cannot fit in 30 s
    assert main([*command, "--stop-after", "0.5"]) == 3
    assert "stopped by --stop-after at epoch" in capsys.readouterr().err
    monkeypatch.undo()
    assert (out / training.STATE_FILE).is_file()
    assert main([*command, "--resume", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["epochs_completed"] == 4


def test_cli_train_gan_and_metrics(tmp_path, capsys):
    from dexdrake.cli.main import main

    objects = toy.make_toy_objects(4, num_views=3, seed=8, config=TOY)
    objects += toy.make_toy_objects(2, num_views=2, seed=9, config=TOY, split="test", prefix="test_box")
    dataset.DatasetWriter(tmp_path / "tiny_dataset", generator_version="toy").write_shard("all", objects)
    out = tmp_path / "model"
    code = main(["train", "gan", "--data", str(tmp_path / "tiny_dataset"), "--out", str(out), "--epochs", "1",
                 "--batch-size", "8", "--hidden-width", "32", "--block-width", "64", "--no-progress", "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["epochs_completed"] == 1
    generator = checkpoints.load(out / "generator", "generator")
    assert generator.config.bps_dim == TOY.bps_dim and generator.config.block_width == 64
    checkpoints.load(out / "discriminator", "discriminator")
    # Our stored grasps are the poses where closing starts: the checkpoint says "no pull-back", and the
    # inference API follows it (a module without that record gets the paper's 2.5 cm).
    from dexdrake.learning.inference import PULL_BACK_DISTANCE, GraspModel, pull_back_distance_of
    from dexdrake.learning.networks import DexEvaluator, EvaluatorConfig

    assert generator.checkpoint_metadata["pull_back_distance"] == 0.0 == pull_back_distance_of(generator)
    evaluator = DexEvaluator(EvaluatorConfig(bps_dim=TOY.bps_dim, hidden_width=8, block_width=16))
    assert GraspModel(out / "generator", evaluator).pull_back_distance == 0.0
    from dexdrake.learning.inference import FastGenerator

    assert FastGenerator(generator).pull_back_distance == 0.0  # what evaluate and the Drake system use
    assert GraspModel(DexGenerator(generator.config), evaluator).pull_back_distance == PULL_BACK_DISTANCE

    code = main(["metrics", "--data", str(tmp_path / "tiny_dataset"), "--model", str(out), "--split", "test",
                 "--n", "10", "--json"])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["num_items"] == 4 and result["num_generated"] == 40 and 0 < result["coverage"] <= 1

    code = main(["train", "gan", "--data", str(tmp_path / "missing"), "--out", str(out)])
    assert code == 2 and "does not exist" in capsys.readouterr().err

    code = main(["train", "gan", "--data", str(tmp_path / "tiny_dataset"), "--out", str(tmp_path / "paper"),
                 "--epochs", "1", "--batch-size", "8", "--hidden-width", "32", "--block-width", "64",
                 "--distance-target", "paired", "--no-progress", "--json"])
    assert code == 0 and "loss_distance" in json.loads(capsys.readouterr().out)["last_epoch_metrics"]
    saved = json.loads((tmp_path / "paper" / "training_config.json").read_text())
    assert saved["distance_target"] == "paired" and saved["latent_samples"] == 1
    assert checkpoints.load(tmp_path / "paper" / "generator", "generator").checkpoint_metadata["distance_target"] == "paired"
    code = main(["train", "vae", "--data", str(tmp_path / "tiny_dataset"), "--out", str(tmp_path / "vae"),
                 "--distance-target", "paired"])
    assert code == 2 and "--distance-target applies to `train gan` only" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------
# (7) speed changes keep the maths: the optimised steps against plain reference implementations


def _reference_gan_step(strategy, batch, noise):
    """The GAN step written plainly (docs/training.md, the paper's update order): no frozen discriminator weights in
    the generator step, the optimisers the strategy was given."""
    generator, discriminator = strategy.networks["generator"], strategy.networks["discriminator"]
    optimiser_g, optimiser_d = strategy.optimisers["generator"], strategy.optimisers["discriminator"]
    config, bps = strategy.config, batch["bps"]
    count, samples = bps.shape[0], config.latent_samples
    bps_fake = bps.repeat_interleave(samples, dim=0)
    z = torch.randn(count * samples, generator.config.latent_dim, generator=noise)
    rotation_6d, translation, joints = generator(bps_fake, z)
    rotation = training.rotation_6d_to_matrix(rotation_6d).reshape(count * samples, 9)
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    optimiser_d.zero_grad()
    logits_real = discriminator(bps, batch["rotation"], batch["translation"], batch["joints"])
    logits_fake = discriminator(bps_fake, rotation.detach(), translation.detach(), joints.detach())
    loss_d = 0.5 * (bce(logits_real, torch.ones(count)) + bce(logits_fake, torch.zeros(count * samples)))
    loss_d.backward()
    optimiser_d.step()
    optimiser_g.zero_grad()
    loss_adversarial = bce(discriminator(bps_fake, rotation, translation, joints), torch.ones(count * samples))
    loss_distance = training._set_distance(
        config, rotation.reshape(count, samples, 9), translation.reshape(count, samples, 3),
        joints.reshape(count, samples, -1), batch,
    )
    loss_g = loss_adversarial + loss_distance
    loss_g.backward()
    optimiser_g.step()
    return {"loss_d": loss_d.item(), "loss_g": loss_g.item(), "loss_distance": loss_distance.item()}


def _plain_adam(network, config):
    return torch.optim.Adam(network.parameters(), lr=config.learning_rate, betas=config.betas,
                            weight_decay=config.weight_decay, foreach=False, fused=False)


TINY = dict(hidden_width=32, block_width=64)


def _tiny_gan_strategy(config):
    return training.GanStrategy(DexGenerator(GeneratorConfig(bps_dim=32, **TINY)),
                                DexDiscriminator(DiscriminatorConfig(bps_dim=32, **TINY)), config)


def test_optimised_gan_step_matches_the_plain_reference():
    """Fused Adam, the frozen discriminator weights in the generator step and the per-cloud BPS products
    (DexGenerator.forward_many) change no loss (to rounding, which Adam amplifies to ~2e-5 in 6 steps on
    an Intel machine, 5e-5 on an AMD EPYC)."""
    config = training.TrainingConfig(learning_rate=1e-3, progress=False)
    objects = tiny_objects(count=4, views=6)
    data = dataset.GeneratorTrainingSet(objects, seed=0, samples_per_view=3, positives_per_item=4)
    runs = []
    for optimised in (True, False):
        torch.manual_seed(5)
        strategy = _tiny_gan_strategy(config)
        if not optimised:
            strategy.optimisers = {name: _plain_adam(net, config) for name, net in strategy.networks.items()}
        noise = torch.Generator().manual_seed(1)
        losses = []
        for step in range(6):
            batch = data.batch(np.arange(step % 3, len(data), 3)[:16])
            values = strategy.step(batch, noise) if optimised else _reference_gan_step(strategy, batch, noise)
            losses.append([values[key] for key in ("loss_d", "loss_g", "loss_distance")])
        runs.append(np.array(losses))
        if optimised:
            assert all(p.requires_grad for p in strategy.networks["discriminator"].parameters())
            assert all(p.grad is not None for p in strategy.networks["discriminator"].parameters())
            assert isinstance(strategy.optimisers["generator"], torch.optim.Adam)
    assert np.abs(runs[0][0] - runs[1][0]).max() < 1e-6  # the first step's losses precede any update
    np.testing.assert_allclose(runs[0], runs[1], rtol=5e-4, atol=1e-4)
    assert np.abs(np.diff(runs[0], axis=0)).max() > 1e-2  # the weights did move: the test can tell


def test_frozen_discriminator_parameters_stay_frozen():
    strategy = _tiny_gan_strategy(training.TrainingConfig(progress=False))
    strategy.networks["discriminator"].output.bias.requires_grad_(False)
    data = dataset.GeneratorTrainingSet(tiny_objects(count=4, views=6), seed=0, positives_per_item=4)
    strategy.step(data.batch(np.arange(8)), torch.Generator().manual_seed(0))
    flags = {name: p.requires_grad for name, p in strategy.networks["discriminator"].named_parameters()}
    assert flags.pop("output.bias") is False and all(flags.values())


@pytest.mark.parametrize("kind", ["vae", "evaluator"])
def test_fused_adam_keeps_vae_and_evaluator_losses(kind):
    from dexdrake.learning.networks import DexEvaluator, FFHGenerator, FFHNetConfig

    objects, config = tiny_objects(count=4, views=6), training.TrainingConfig(learning_rate=1e-3)

    def build():
        if kind == "vae":
            network_config = FFHNetConfig(generator=GeneratorConfig(bps_dim=32, **TINY), bps_dim=32, **TINY)
            return training.VaeStrategy(FFHGenerator(network_config), config)
        return training.EvaluatorStrategy(DexEvaluator(EvaluatorConfig(bps_dim=32, **TINY)), config)

    if kind == "vae":
        data = dataset.GeneratorTrainingSet(objects, seed=0, samples_per_view=3)
    else:
        data = dataset.EvaluatorTrainingSet(objects, seed=0)
    runs = []
    for optimised in (True, False):
        torch.manual_seed(2)
        strategy = build()
        if not optimised:
            strategy.optimisers = {name: _plain_adam(net, strategy.config) for name, net in strategy.networks.items()}
        noise = torch.Generator().manual_seed(3)
        torch.manual_seed(4)  # dropout
        runs.append(np.array([strategy.step(data.batch(np.arange(16)), noise)["loss"] for _ in range(5)]))
    np.testing.assert_allclose(runs[0], runs[1], rtol=1e-5, atol=1e-6)
    assert abs(runs[0][-1] - runs[0][0]) > 1e-4


def test_num_threads_applies_during_training_and_is_restored(toy_train):
    seen = []
    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        generator_config, discriminator_config = small_gan_configs()
        config = training.TrainingConfig(epochs=1, num_threads=1, **FAST)
        training.train_gan(toy_train[:4], config=config, generator_config=generator_config,
                           discriminator_config=discriminator_config,
                           epoch_callback=lambda epoch, networks: seen.append(torch.get_num_threads()))
        assert seen == [1] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(previous)
    with pytest.raises(DexdrakeError, match="num_threads"):
        training.TrainingConfig(num_threads=0)


def test_kl_warmup_ramps_the_kl_weight_per_epoch():
    from dexdrake.learning.networks import FFHGenerator, FFHNetConfig

    config = training.TrainingConfig(kl_weight=0.01, kl_warmup_epochs=4, epochs=5, batch_size=8, progress=False)
    objects = tiny_objects(count=4, views=6)
    network_config = FFHNetConfig(generator=GeneratorConfig(bps_dim=32, **TINY), bps_dim=32, **TINY)
    result = training.train_vae(dataset.GeneratorTrainingSet(objects, seed=0), config=config, network_config=network_config)
    weights = [row["kl_weight"] for row in result.history]
    np.testing.assert_allclose(weights, [0.0025, 0.005, 0.0075, 0.01, 0.01])
    with pytest.raises(DexdrakeError, match="kl_warmup_epochs"):
        training.TrainingConfig(kl_warmup_epochs=-1)


def test_adversarial_weight_scales_the_generator_term():
    objects = tiny_objects(count=4, views=6)
    data = dataset.GeneratorTrainingSet(objects, seed=0, samples_per_view=2, positives_per_item=4)
    batch = data.batch(np.arange(12))
    values = {}
    for weight in (1.0, 0.0):
        config = training.TrainingConfig(adversarial_weight=weight, progress=False)
        torch.manual_seed(5)
        strategy = _tiny_gan_strategy(config)
        values[weight] = strategy.step(batch, torch.Generator().manual_seed(1))
    # Same networks and draws: the generator loss is the distance term alone at weight 0.
    assert values[0.0]["loss_g"] == pytest.approx(values[0.0]["loss_distance"], rel=1e-6)
    assert values[1.0]["loss_g"] == pytest.approx(values[1.0]["loss_distance"] + values[1.0]["loss_adversarial"], rel=1e-6)
    # At weight 0 the term is still logged (scored without its gradient), the same figure as at weight 1.
    assert values[0.0]["loss_adversarial"] == pytest.approx(values[1.0]["loss_adversarial"], rel=1e-6)
    with pytest.raises(DexdrakeError, match="adversarial_weight"):
        training.TrainingConfig(adversarial_weight=float("nan"))
    with pytest.raises(DexdrakeError, match="nothing to learn"):
        training.TrainingConfig(adversarial_weight=0.0, distance_losses=False)


def test_matched_target_gives_each_positive_its_own_sample():
    """Two samples both nearest to positive A: "nearest" sends both to A, "matched" one to A and one to B."""
    config = training.TrainingConfig(distance_target="matched", latent_samples=2, joints_weight=0.0, progress=False)
    identity = torch.eye(3).reshape(1, 1, 9)
    positives = torch.tensor([[[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [5.0, 5.0, 5.0]]])  # A, B, padding
    batch = {"positives_translation": positives, "positives_rotation": identity.expand(1, 3, 9),
             "positives_joints": torch.zeros(1, 3, 12), "positives_mask": torch.tensor([[1.0, 1.0, 0.0]])}
    samples = torch.tensor([[[0.01, 0.0, 0.0], [0.02, 0.0, 0.0]]], requires_grad=True)
    rotation, joints = identity.expand(1, 2, 9), torch.zeros(1, 2, 12)
    matched = training._set_distance(config, rotation, samples, joints, batch)
    # sample 0 -> A (0.01 m), sample 1 -> B (0.08 m) is the cheaper one-to-one assignment
    expected = 100.0 * (0.01**2 + 0.08**2) / 3 / 2
    assert matched.item() == pytest.approx(expected, rel=1e-5)
    nearest = training._set_distance(dc.replace(config, distance_target="nearest"), rotation, samples, joints, batch)
    assert nearest.item() == pytest.approx(100.0 * (0.01**2 + 0.02**2) / 3 / 2, rel=1e-5)
    matched.backward()
    assert samples.grad[0, 1, 0] < 0  # sample 1 is pulled towards B (+x)
    with pytest.raises(DexdrakeError, match="'matched' needs latent_samples >= 2"):
        training.TrainingConfig(distance_target="matched", latent_samples=1)


def test_slot_loss_assigns_each_positive_one_slot_and_marks_it_existing():
    """Three slots, two positives (A, B) and a padded one: the slots nearest A and B get them, the third
    none; the existence target is 1 for the two assigned slots only."""
    config = training.TrainingConfig(joints_weight=0.0, progress=False)
    identity = torch.eye(3).reshape(1, 1, 9)
    positives = torch.tensor([[[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [5.0, 5.0, 5.0]]])  # A, B, padding
    batch = {"positives_translation": positives, "positives_rotation": identity.expand(1, 3, 9),
             "positives_joints": torch.zeros(1, 3, 12), "positives_mask": torch.tensor([[1.0, 1.0, 0.0]])}
    slots = torch.tensor([[[0.09, 0.0, 0.0], [3.0, 0.0, 0.0], [0.01, 0.0, 0.0]]], requires_grad=True)
    existence = torch.tensor([[0.0, 0.0, 0.0]], requires_grad=True)
    distance, bce = training._slot_loss(config, identity.expand(1, 3, 9), slots, torch.zeros(1, 3, 12), existence, batch)
    assert distance.item() == pytest.approx(100.0 * (0.01**2 + 0.01**2) / 3 / 2, rel=1e-5)
    distance.backward(retain_graph=True)
    assert slots.grad[0, 1].abs().max() == 0  # the far slot gets no positive
    bce.backward()
    assert existence.grad[0, 0] < 0 and existence.grad[0, 2] < 0 and existence.grad[0, 1] > 0
    with pytest.raises(DexdrakeError, match="2 positives but the generator 1 slots"):
        training._slot_loss(config, identity.expand(1, 1, 9), slots[:, :1], torch.zeros(1, 1, 12), existence[:, :1], batch)


def test_cosine_schedule_falls_to_zero_over_the_run_and_resumes_on_its_curve(tmp_path):
    seen = []

    class Recording(training.EvaluatorStrategy):
        def step(self, batch, noise):
            seen.append(self.optimisers["evaluator"].param_groups[0]["lr"])
            return super().step(batch, noise)

    data = dataset.EvaluatorTrainingSet(tiny_objects(count=3, views=4), seed=0)
    config = training.TrainingConfig(epochs=4, batch_size=4, learning_rate=1e-3, learning_rate_schedule="cosine",
                                      progress=False, checkpoint_every=2)
    network = lambda: training.DexEvaluator(EvaluatorConfig(bps_dim=32, hidden_width=16, block_width=24))  # noqa: E731
    training.fit(Recording(network(), config), data, config)
    steps = len(seen) // 4
    assert seen[0] == pytest.approx(1e-3) and 0 < seen[-1] < 1e-3 * (1 - np.cos(np.pi / (4 * steps))) + 1e-12
    assert all(a > b for a, b in zip(seen, seen[1:]))  # strictly falling
    assert seen[2 * steps] == pytest.approx(0.5e-3)  # half way: half the rate
    uninterrupted = list(seen)
    seen.clear()
    # Stopped after 2 of 4 epochs (the state file holds the rate of a cosine step), then resumed.
    half = dc.replace(config, epochs=2)
    training.fit(Recording(network(), half), data, half, out_dir=tmp_path / "run")
    training.fit(Recording(network(), config), data, config, out_dir=tmp_path / "run", resume=True)
    assert len(seen) == len(uninterrupted) and seen[2 * steps:] == pytest.approx(uninterrupted[2 * steps:])
    assert seen[:2 * steps] != pytest.approx(uninterrupted[:2 * steps])  # the 2-epoch run had its own curve
    with pytest.raises(DexdrakeError, match="learning_rate_schedule"):
        training.TrainingConfig(learning_rate_schedule="step")
