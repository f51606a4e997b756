"""Learning core: BPS, rotations, network sizes, the fast inference path, checkpoints, `dexdrake generate`."""

from __future__ import annotations

import dataclasses as dc
import json
import warnings

import numpy as np
import pytest
import torch
import yaml

from dexdrake.cli.main import main as cli_main
from dexdrake.errors import DexdrakeError
from dexdrake.learning import bps, checkpoints, rotations
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.learning.inference import (
    FastDiscriminator,
    FastEvaluator,
    FastGenerator,
    GraspModel,
    GraspSampler,
    pull_back,
)
from dexdrake.learning.networks import (
    DexDiscriminator,
    DexEvaluator,
    DexGenerator,
    DiscriminatorConfig,
    EvaluatorConfig,
    FFHGenerator,
    FFHNetConfig,
    GeneratorConfig,
    ResBlock,
    parameter_count,
)

torch.set_num_threads(1)

TINY_BPS = 64
TINY_GENERATOR = GeneratorConfig(bps_dim=TINY_BPS, hidden_width=16, block_width=24)
TINY_EVALUATOR = EvaluatorConfig(bps_dim=TINY_BPS, hidden_width=16, block_width=24)
TINY_DISCRIMINATOR = DiscriminatorConfig(bps_dim=TINY_BPS, hidden_width=16, block_width=24)


def random_cloud(count=500, seed=0, scale=0.03):
    rng = np.random.default_rng(seed)
    points = rng.normal(scale=scale, size=(count, 3))
    return points - points.mean(axis=0)


def make_non_trivial(network, data_fn, steps=3, seed=0):
    """Random non-small weights and a few training-mode passes so BatchNorm statistics are not identity."""
    torch.manual_seed(seed)
    for module in network.modules():
        if isinstance(module, torch.nn.Linear):
            torch.nn.init.kaiming_uniform_(module.weight, a=0.2)
            torch.nn.init.uniform_(module.bias, -0.3, 0.3)
        elif isinstance(module, torch.nn.BatchNorm1d):
            module.momentum = 0.5
            torch.nn.init.uniform_(module.weight, 0.5, 1.5)
            torch.nn.init.uniform_(module.bias, -0.3, 0.3)
    network.train()
    with torch.no_grad():
        for _ in range(steps):
            network(*data_fn())
    return network.eval()


# -- BPS ---------------------------------------------------------------------------------------------


def test_basis_is_the_papers():
    basis = bps.make_basis()
    assert basis.shape == (4096, 3)
    np.testing.assert_allclose(basis[0], [-0.09531924, 0.10085539, -0.0059546], atol=1e-7)
    assert np.linalg.norm(basis, axis=1).max() <= 0.2
    # The global numpy random state is left alone.
    np.random.seed(1)
    expected = np.random.uniform()
    np.random.seed(1)
    bps.make_basis()
    assert np.random.uniform() == expected



def test_one_basis_per_size():
    """bps.basis_of_size is the one place a checkpoint's basis comes from: the paper's for 4096."""
    assert bps.basis_of_size(bps.NUM_BASIS_POINTS) is bps.default_basis()
    small = bps.basis_of_size(TINY_BPS)
    assert small is bps.basis_of_size(TINY_BPS) and not small.flags.writeable
    assert np.array_equal(small, bps.make_basis(TINY_BPS))
    cloud = random_cloud()
    assert np.array_equal(bps.encode(cloud, basis=bps.basis_of_size(bps.NUM_BASIS_POINTS)), bps.encode(cloud))


@pytest.mark.parametrize("backend", ["scipy", "open3d", "auto"])
def test_encode_matches_brute_force(backend):
    cloud = random_cloud(700, seed=3)
    basis = bps.default_basis()
    brute = np.sqrt(((basis[:, None, :] - cloud[None, :, :]) ** 2).sum(-1)).min(axis=1)
    features = bps.encode(cloud, backend=backend)
    assert features.dtype == np.float32 and features.shape == (4096,)
    np.testing.assert_allclose(features, brute, atol=2e-6)
    batch = bps.encode_batch([cloud, cloud[:300]], backend=backend)
    assert batch.shape == (2, 4096)
    np.testing.assert_allclose(batch[0], features)
    assert not np.allclose(batch[1], features)


def test_centroid_frame_keeps_camera_axes():
    cloud_C = random_cloud() + np.array([0.1, -0.2, 0.7])
    points, X_C_Centroid = bps.centroid_frame(cloud_C)
    np.testing.assert_allclose(points.mean(axis=0), 0, atol=1e-12)
    np.testing.assert_allclose(X_C_Centroid[:3, :3], np.eye(3))
    np.testing.assert_allclose(points + X_C_Centroid[:3, 3], cloud_C, atol=1e-12)
    features, X = bps.encode_cloud(cloud_C)
    np.testing.assert_allclose(features, bps.encode(points))


@pytest.mark.parametrize(
    "cloud, message",
    [
        (np.zeros((0, 3)), "empty"),
        (np.full((100, 3), np.nan), "NaN"),
        (random_cloud(20), "only 20 points"),
        (random_cloud(300) * 1000, "farther than 0.2 m"),  # millimetres
        (random_cloud(300) + 1.0, "farther than 0.2 m"),  # not centred
        (np.zeros((100, 2)), "shape"),
    ],
)
def test_bad_clouds_raise(cloud, message):
    with pytest.raises(DexdrakeError, match=message):
        bps.encode(cloud)


def test_mild_cloud_problems_warn():
    with pytest.warns(bps.PointCloudWarning, match="only 100 points"):
        bps.encode(random_cloud(100))
    cloud = random_cloud(400)
    cloud[:60] *= 20  # 15 % far outside the ball
    cloud -= cloud.mean(axis=0)
    with pytest.warns(bps.PointCloudWarning, match="outside"):
        bps.encode(cloud)
    with pytest.warns(bps.PointCloudWarning, match="centroid"):
        bps.encode(random_cloud(400) + 0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        bps.encode(random_cloud(400))


# -- rotations ---------------------------------------------------------------------------------------


def test_rotation_6d_round_trip_and_gram_schmidt():
    rng = np.random.default_rng(0)
    quaternions = rng.normal(size=(50, 4))
    R = rotations.quaternion_to_matrix(quaternions)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(rotations.rotation_6d_to_matrix(rotations.matrix_to_rotation_6d(R)), R, atol=1e-12)
    # Torch agrees with numpy; an unnormalised, non-orthogonal 6-D input gives x along a1.
    r6 = rng.normal(size=(50, 6))
    R_np = rotations.rotation_6d_to_matrix(r6)
    R_torch = rotations.rotation_6d_to_matrix(torch.as_tensor(r6))
    np.testing.assert_allclose(R_torch.numpy(), R_np, atol=1e-12)
    np.testing.assert_allclose(R_np[:, :, 0], r6[:, :3] / np.linalg.norm(r6[:, :3], axis=1, keepdims=True))
    np.testing.assert_allclose(np.linalg.det(R_np), 1.0, atol=1e-12)
    # The second column lies in the plane of a1 and a2 (Gram-Schmidt, not an arbitrary completion).
    normal = np.cross(r6[:, :3], r6[:, 3:])
    np.testing.assert_allclose(np.einsum("ni,ni->n", R_np[:, :, 1], normal), 0, atol=1e-9)
    # Quaternion and Euler round trips, geodesic angle of a known rotation.
    q = rotations.matrix_to_quaternion(R)
    np.testing.assert_allclose(rotations.quaternion_to_matrix(q), R, atol=1e-10)
    assert np.all(q[:, 0] >= 0)
    euler = np.array([0.3, -0.4, 1.2])
    np.testing.assert_allclose(rotations.matrix_to_euler(rotations.euler_to_matrix(euler)), euler, atol=1e-12)
    Rz = rotations.euler_to_matrix(np.array([0.0, 0.0, 0.7]))
    assert rotations.geodesic_angle(np.eye(3), Rz) == pytest.approx(0.7)
    assert float(rotations.geodesic_angle(torch.eye(3), torch.as_tensor(Rz))) == pytest.approx(0.7)


# -- networks ----------------------------------------------------------------------------------------


def test_default_parameter_counts_match_the_paper():
    counts = {
        "generator": parameter_count(DexGenerator()),
        "discriminator": parameter_count(DexDiscriminator()),
        "evaluator": parameter_count(DexEvaluator()),
        "ffhnet": parameter_count(FFHGenerator()),
    }
    assert counts["generator"] == pytest.approx(7.0e6, rel=0.01)
    assert counts["discriminator"] == pytest.approx(7.0e6, rel=0.01)
    assert counts["evaluator"] == pytest.approx(10.7e6, rel=0.01)
    assert counts["ffhnet"] == pytest.approx(14.0e6, rel=0.01)


def test_network_shapes_and_init():
    generator = DexGenerator(TINY_GENERATOR)
    weights = generator.rb1.fc1.weight
    fan_in, fan_out = weights.shape[1], weights.shape[0]
    assert weights.std().item() == pytest.approx(0.02 * np.sqrt(2.0 / (fan_in + fan_out)), rel=0.2)
    assert torch.all(generator.rb1.fc1.bias == 0)
    assert generator.bn_bps.weight.std().item() == pytest.approx(0.02, rel=0.3)
    assert generator.bn_bps.weight.mean().item() == pytest.approx(1.0, abs=0.01)
    batch = 7
    features = torch.rand(batch, TINY_BPS)
    r6, t, j = generator(features, torch.randn(batch, 5))
    assert r6.shape == (batch, 6) and t.shape == (batch, 3) and j.shape == (batch, 12)
    R = torch.eye(3).expand(batch, 3, 3)
    assert DexDiscriminator(TINY_DISCRIMINATOR)(features, R.reshape(batch, 9), t, j).shape == (batch,)
    assert DexEvaluator(TINY_EVALUATOR)(features, R.reshape(batch, 9), t).shape == (batch,)
    ffh = FFHGenerator(FFHNetConfig(generator=TINY_GENERATOR, bps_dim=TINY_BPS, hidden_width=16, block_width=24))
    outputs = ffh(features, R, t, j)
    assert [o.shape for o in outputs] == [(batch, 6), (batch, 3), (batch, 12), (batch, 5), (batch, 5)]
    assert isinstance(ffh.decoder, DexGenerator)
    # ResBlock: identity shortcut when widths match, Linear otherwise.
    assert ResBlock(24, 24, 8).shortcut is None and ResBlock(20, 24, 8).shortcut is not None
    sample = generator.eval().sample(features[0], 4, torch.Generator().manual_seed(0))
    assert sample.rotation.shape == (4, 3, 3) and sample.z.shape == (4, 5)


# -- fast inference path -----------------------------------------------------------------------------


def _close(fast, naive, tolerance=5e-5):
    # Folding BatchNorm reorders float32 sums over 4,096 inputs: 1.4e-5 apart on an AMD EPYC (under 1e-5 on
    # the Intel machines before); a wrong fold is off by far more.
    scale = max(1.0, naive.abs().max().item())
    assert (fast - naive).abs().max().item() <= tolerance * scale


@pytest.mark.parametrize("config", [TINY_GENERATOR, GeneratorConfig()], ids=["tiny", "default"])
def test_fast_generator_matches_naive(config):
    rows = 64
    generator = make_non_trivial(
        DexGenerator(config), lambda: (torch.rand(rows, config.bps_dim) * 0.2, torch.randn(rows, 5))
    )
    fast = FastGenerator(generator)
    features = torch.rand(config.bps_dim) * 0.2
    naive = generator.sample(features, 50, torch.Generator().manual_seed(4))
    quick = fast.sample(features, 50, torch.Generator().manual_seed(4))
    assert naive.translation.abs().max() > 0.1  # a signal large enough for the comparison to mean something
    for a, b in zip(quick, naive):
        _close(a, b)
    # Several clouds at once, cloud-major rows.
    clouds = torch.rand(3, config.bps_dim) * 0.2
    for a, b in zip(fast.sample(clouds, 5, torch.Generator().manual_seed(1)), generator.sample(clouds, 5, torch.Generator().manual_seed(1))):
        _close(a, b)


@pytest.mark.parametrize("config", [TINY_EVALUATOR, EvaluatorConfig()], ids=["tiny", "default"])
def test_fast_evaluator_and_discriminator_match_naive(config):
    rows = 64
    evaluator = make_non_trivial(
        DexEvaluator(config),
        lambda: (torch.rand(rows, config.bps_dim) * 0.2, torch.randn(rows, 9), torch.randn(rows, 3) * 0.1),
    )
    features = torch.rand(config.bps_dim) * 0.2
    R = rotations.quaternion_to_matrix(torch.randn(40, 4))
    t = torch.randn(40, 3) * 0.1
    with torch.no_grad():
        naive = evaluator(features.expand(40, -1), R.reshape(40, 9), t)
    assert naive.std() > 0.01  # rows differ far beyond the tolerance
    _close(FastEvaluator(evaluator)(features, R, t), naive)

    discriminator_config = DiscriminatorConfig(
        bps_dim=config.bps_dim, hidden_width=config.hidden_width, block_width=config.block_width
    )
    discriminator = make_non_trivial(
        DexDiscriminator(discriminator_config),
        lambda: (torch.rand(rows, config.bps_dim) * 0.2, torch.randn(rows, 9), torch.randn(rows, 3), torch.randn(rows, 12)),
    )
    joints = torch.randn(40, 12)
    with torch.no_grad():
        naive = discriminator(features.expand(40, -1), R.reshape(40, 9), t, joints)
    _close(FastDiscriminator(discriminator)(features, R, t, joints), naive)


def test_an_evaluator_that_reads_the_joints_folds_them_as_per_sample_inputs():
    config = dc.replace(TINY_EVALUATOR, joint_inputs=12)
    rows = 64
    evaluator = make_non_trivial(
        DexEvaluator(config),
        lambda: (torch.rand(rows, TINY_BPS) * 0.2, torch.randn(rows, 9), torch.randn(rows, 3) * 0.1, torch.randn(rows, 12)),
    )
    features = torch.rand(TINY_BPS) * 0.2
    R = rotations.quaternion_to_matrix(torch.randn(40, 4))
    t = torch.randn(40, 3) * 0.1
    joints = torch.randn(40, 12) * 0.3
    with torch.no_grad():
        naive = evaluator(features.expand(40, -1), R.reshape(40, 9), t, joints)
        other_joints = evaluator(features.expand(40, -1), R.reshape(40, 9), t, joints.flip(0))
    assert (naive - other_joints).abs().max() > 0.01  # the joints change the score
    _close(FastEvaluator(evaluator)(features, R, t, joints), naive)
    with pytest.raises(ValueError, match="reads 12 hand joints"):
        evaluator(features.expand(40, -1), R.reshape(40, 9), t)
    with pytest.raises(ValueError, match="reads 12 hand joints"):
        FastEvaluator(evaluator)(features, R, t)
    # The sampler hands every grasp's joints to it, on the folded path and the plain one alike.
    grasps = GraspCandidates.unscored(R.numpy().astype(np.float64), t.numpy().astype(np.float64),
                                      joints.numpy().astype(np.float64), frame="centroid")
    for fast in (True, False):
        scores = GraspSampler(scorer=evaluator, fast=fast, precision="float32").scores(features.numpy(), grasps)
        np.testing.assert_allclose(scores, torch.sigmoid(naive).numpy(), atol=1e-5)
    # The paper's evaluator (the pose alone) ignores joints it is given.
    pose_only = make_non_trivial(
        DexEvaluator(TINY_EVALUATOR),
        lambda: (torch.rand(rows, TINY_BPS) * 0.2, torch.randn(rows, 9), torch.randn(rows, 3) * 0.1),
    )
    with torch.no_grad():
        torch.testing.assert_close(pose_only(features.expand(40, -1), R.reshape(40, 9), t, joints),
                                   pose_only(features.expand(40, -1), R.reshape(40, 9), t))
    torch.testing.assert_close(FastEvaluator(pose_only)(features, R, t, joints), FastEvaluator(pose_only)(features, R, t))
    # Only the pose alone or the hand's whole joint vector is an evaluator: a config saying 11 is refused.
    with pytest.raises(ValueError, match="joint_inputs must be 0 .* or 12 .* got 11"):
        DexEvaluator(dc.replace(TINY_EVALUATOR, joint_inputs=11))


def test_fused_onednn_path_matches_the_addmm_path():
    """The oneDNN fused GEMM + LeakyReLU (one cloud) and the MKL addmm path agree, and both match the module."""
    evaluator = make_non_trivial(
        DexEvaluator(TINY_EVALUATOR),
        lambda: (torch.rand(32, TINY_BPS) * 0.2, torch.randn(32, 9), torch.randn(32, 3) * 0.1),
    )
    fast = FastEvaluator(evaluator)
    if torch.backends.mkldnn.is_available():
        assert all(block._packed_input_weight is not None for block in fast.blocks)
    features = torch.rand(TINY_BPS) * 0.2
    R = rotations.quaternion_to_matrix(torch.randn(30, 4))
    t = torch.randn(30, 3) * 0.1
    fused = fast(features, R, t)
    for block in fast.blocks:
        block._packed_input_weight = None
    plain = fast(features, R, t)
    with torch.no_grad():
        naive = evaluator(features.expand(30, -1), R.reshape(30, 9), t)
    assert naive.std() > 0.01
    _close(fused, naive)
    _close(plain, naive)


def test_bfloat16_path_stays_close_to_float32():
    """The bfloat16 per-sample products (the "auto" choice on AMX CPUs) move logits and grasps by a
    small fraction of their spread and keep the ranking; unknown precisions are refused."""
    from dexdrake.learning.inference import resolve_precision

    evaluator = make_non_trivial(
        DexEvaluator(EvaluatorConfig(bps_dim=TINY_BPS, hidden_width=64, block_width=96)),
        lambda: (torch.rand(64, TINY_BPS) * 0.2, torch.randn(64, 9), torch.randn(64, 3) * 0.1),
    )
    features = torch.rand(TINY_BPS) * 0.2
    R = rotations.quaternion_to_matrix(torch.randn(300, 4))
    t = torch.randn(300, 3) * 0.1
    exact, fast = FastEvaluator(evaluator)(features, R, t), FastEvaluator(evaluator, "bfloat16")(features, R, t)
    assert fast.dtype == torch.float32 and exact.std() > 0.01
    assert (fast - exact).abs().max() <= 0.05 * exact.std()
    assert len(set(exact.topk(20).indices.tolist()) & set(fast.topk(20).indices.tolist())) >= 15
    generator = make_non_trivial(
        DexGenerator(GeneratorConfig(bps_dim=TINY_BPS, hidden_width=64, block_width=96)),
        lambda: (torch.rand(64, TINY_BPS) * 0.2, torch.randn(64, 5)),
    )
    z = torch.randn(300, 5)
    for exact_head, fast_head in zip(FastGenerator(generator)(features, z), FastGenerator(generator, "bfloat16")(features, z)):
        assert fast_head.dtype == torch.float32
        assert (fast_head - exact_head).abs().max() <= 0.05 * exact_head.std()
    assert resolve_precision("float32") == torch.float32 and resolve_precision("bfloat16") == torch.bfloat16
    with pytest.raises(DexdrakeError, match="precision"):
        resolve_precision("fp8")


def test_grasp_model_generate_frames_pull_back_and_filter():
    torch.manual_seed(0)
    basis_cloud = random_cloud(400, seed=1)
    config = GeneratorConfig(hidden_width=16, block_width=24)
    generator = DexGenerator(config).eval()
    evaluator = DexEvaluator(EvaluatorConfig(hidden_width=16, block_width=24)).eval()
    model = GraspModel(generator, evaluator, precision="float32")
    naive_model = GraspModel(generator, evaluator, fast=False)
    p_C_Centroid = np.array([0.05, -0.1, 0.6])
    result = model.generate(basis_cloud + p_C_Centroid, 30, seed=5, frame="camera")
    assert len(result) == 30 and result.grasps.frame == "camera" and result.grasps_centroid.frame == "centroid"
    np.testing.assert_allclose(result.X_F_Centroid[:3, 3], p_C_Centroid, atol=1e-12)
    np.testing.assert_allclose(result.grasps.translations, result.grasps_centroid.translations + p_C_Centroid, atol=1e-9)
    assert np.all((result.grasps.scores > 0) & (result.grasps.scores < 1))
    # Pull-back: 2.5 cm behind the generator's raw output along the palm's +x.
    sample = generator.sample(torch.from_numpy(result.bps), 30, torch.Generator().manual_seed(5))
    raw = sample.translation.numpy()
    np.testing.assert_allclose(raw - result.grasps_centroid.translations, 0.025 * result.grasps_centroid.rotations[:, :, 0], atol=1e-5)
    # Same seed, same grasps; naive path agrees; score() reproduces the scores.
    again = naive_model.generate(basis_cloud + p_C_Centroid, 30, seed=5)
    np.testing.assert_allclose(again.grasps.translations, result.grasps.translations, atol=1e-6)
    np.testing.assert_allclose(again.grasps.scores, result.grasps.scores, atol=1e-6)
    rescored = model.score(result.bps, result.grasps.with_scores(np.full(30, np.nan)), X_F_Centroid=result.X_F_Centroid)
    np.testing.assert_allclose(rescored.scores, result.grasps.scores, atol=1e-6)
    # Filtering keeps both frames aligned and sorts best first.
    threshold = float(np.median(result.grasps.scores))
    kept = result.filter(threshold=threshold, top_k=10)
    assert len(kept) <= 10 and np.all(np.diff(kept.grasps.scores) <= 0) and np.all(kept.grasps.scores >= threshold)
    np.testing.assert_allclose(kept.grasps.translations, kept.grasps_centroid.translations + p_C_Centroid, atol=1e-9)
    # A BPS vector input is accepted; a wrong-length one is not.
    from_bps = model.generate(result.bps, 30, seed=5)
    np.testing.assert_allclose(from_bps.grasps_centroid.translations, result.grasps_centroid.translations, atol=1e-6)
    with pytest.raises(DexdrakeError, match="4096"):
        model.generate(np.zeros(100, dtype=np.float32), 5)
    np.testing.assert_allclose(pull_back(np.eye(3)[None], np.zeros((1, 3))), [[-0.025, 0, 0]])


def test_a_model_directory_without_checkpoints_is_a_clear_error(tmp_path):
    # (The shipped default, from_directory(None), is tested in tests/test_pretrained.py.)
    with pytest.raises(DexdrakeError, match="generator/"):
        GraspModel.from_directory(tmp_path)
    with pytest.raises(DexdrakeError, match="does not exist"):
        GraspModel.from_directory(tmp_path / "nowhere")


# -- checkpoints -------------------------------------------------------------------------------------


def test_checkpoint_round_trip(tmp_path):
    evaluator = make_non_trivial(
        DexEvaluator(TINY_EVALUATOR), lambda: (torch.rand(8, TINY_BPS), torch.randn(8, 9), torch.randn(8, 3))
    )
    checkpoints.save(tmp_path / "evaluator", evaluator, metadata={"epoch": 3})
    document = yaml.safe_load((tmp_path / "evaluator" / "config.yaml").read_text())
    assert document["kind"] == "evaluator" and document["config"]["block_width"] == 24
    assert document["metadata"] == {"epoch": 3}
    loaded = checkpoints.load(tmp_path / "evaluator", expected_kind="evaluator")
    assert not loaded.training and loaded.config == TINY_EVALUATOR
    for (name, a), (_, b) in zip(evaluator.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), name
    # FFHNet (nested config) and half precision.
    ffh = FFHGenerator(FFHNetConfig(generator=TINY_GENERATOR, bps_dim=TINY_BPS, hidden_width=16, block_width=24))
    checkpoints.save(tmp_path / "ffh", ffh, half=True)
    loaded_ffh = checkpoints.load(tmp_path / "ffh")
    assert isinstance(loaded_ffh, FFHGenerator) and loaded_ffh.config == ffh.config
    weight = ffh.decoder.rb1.fc1.weight
    torch.testing.assert_close(loaded_ffh.decoder.rb1.fc1.weight, weight.half().float())
    assert loaded_ffh.decoder.rb1.fc1.weight.dtype == torch.float32
    # Only FFHNet's decoder is needed to generate: saved alone, it loads where an ffhnet is expected.
    checkpoints.save_decoder(tmp_path / "ffh_decoder", loaded_ffh, half=True)
    decoder = checkpoints.load(tmp_path / "ffh_decoder", expected_kind="ffhnet")
    assert isinstance(decoder, DexGenerator) and decoder.checkpoint_metadata["source"] == "ffhnet-decoder"
    torch.testing.assert_close(decoder.rb1.fc1.weight, weight.half().float())
    with pytest.raises(checkpoints.CheckpointError, match="ffhnet"):
        checkpoints.save(tmp_path / "plain_generator", DexGenerator(TINY_GENERATOR))
        checkpoints.load(tmp_path / "plain_generator", expected_kind="ffhnet")


def test_checkpoint_errors(tmp_path):
    with pytest.raises(DexdrakeError, match="does not exist"):
        checkpoints.load(tmp_path / "nothing")
    checkpoints.save(tmp_path / "generator", DexGenerator(TINY_GENERATOR))
    with pytest.raises(DexdrakeError, match="holds a generator checkpoint, but a evaluator"):
        checkpoints.load(tmp_path / "generator", expected_kind="evaluator")
    # Weights of another architecture under this config.
    torch.save(DexGenerator(GeneratorConfig(bps_dim=TINY_BPS, hidden_width=8, block_width=24)).state_dict(), tmp_path / "generator" / "weights.pt")
    with pytest.raises(DexdrakeError, match="does not fit the generator architecture"):
        checkpoints.load(tmp_path / "generator")
    (tmp_path / "generator" / "weights.pt").unlink()
    with pytest.raises(DexdrakeError, match="weights.pt is missing"):
        checkpoints.load(tmp_path / "generator")
    config_path = tmp_path / "generator" / "config.yaml"
    config_path.write_text(config_path.read_text().replace("hidden_width", "hiden_width"))
    with pytest.raises(DexdrakeError, match="unknown generator config key"):
        checkpoints.load(tmp_path / "generator")
    config_path.unlink()
    with pytest.raises(DexdrakeError, match="config.yaml is missing"):
        checkpoints.load(tmp_path / "generator")


# -- command line ------------------------------------------------------------------------------------


def test_generate_cli_prints_sorted_json(tmp_path, capsys):
    torch.manual_seed(0)
    model_dir = tmp_path / "model"
    checkpoints.save(model_dir / "generator", DexGenerator(GeneratorConfig(hidden_width=16, block_width=24)))
    checkpoints.save(model_dir / "evaluator", DexEvaluator(EvaluatorConfig(hidden_width=16, block_width=24)))
    cloud_path = tmp_path / "cloud.npy"
    np.save(cloud_path, random_cloud(600) + np.array([0.0, 0.1, 0.5]))
    code = cli_main(["generate", "--cloud", str(cloud_path), "--n", "20", "--model", str(model_dir), "--seed", "1", "--json"])
    assert code == 0
    output = json.loads(capsys.readouterr().out)
    grasps = output["grasps"]
    assert len(grasps) == 20
    scores = [grasp["score"] for grasp in grasps]
    assert scores == sorted(scores, reverse=True) and all(0 < s < 1 for s in scores)
    first = grasps[0]
    R = np.array(first["rotation"])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)
    assert len(first["translation"]) == 3 and len(first["joints"]) == 12
    # Grasps are in the cloud's frame: near the cloud (0.5 m ahead), not near the origin.
    assert abs(np.mean([g["translation"][2] for g in grasps]) - 0.5) < 0.1
    round_trip = GraspCandidates(
        [g["rotation"] for g in grasps], [g["translation"] for g in grasps], [g["joints"] for g in grasps], scores
    )
    assert len(round_trip) == 20
    # Bad input: a missing file and an unsupported suffix fail with one line, exit code 2.
    assert cli_main(["generate", "--cloud", str(tmp_path / "missing.npy"), "--model", str(model_dir)]) == 2
    (tmp_path / "cloud.txt").write_text("1 2 3\n")
    assert cli_main(["generate", "--cloud", str(tmp_path / "cloud.txt"), "--model", str(model_dir)]) == 2
    assert "unsupported point cloud file" in capsys.readouterr().err

