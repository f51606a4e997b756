"""`inference.GraspSampler`, the one inference path: pinned outputs, fast and plain paths, LayerNorm
fallback, and that `GraspModel`, `dexdrake generate` and evaluate's `MethodSuite` go through it.

The Drake systems' side (GraspGenerator, GraspRanker, a LayerNorm generator in a diagram) is in
tests/test_grasp_systems.py.
"""

import hashlib
import json

import numpy as np
import pytest
import torch

from dexdrake.benchmarks.inference import synthetic_cloud
from dexdrake.errors import DexdrakeError
from dexdrake.paths import pretrained_dir
from dexdrake.learning import checkpoints, networks
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.learning.inference import (
    FastDiscriminator,
    FastEvaluator,
    FastGenerator,
    GraspModel,
    GraspSampler,
    pull_back,
)

torch.set_num_threads(1)

TINY = dict(bps_dim=64, hidden_width=16, block_width=32)
# A 6 x 8 x 12 cm box's camera-facing faces, 0.6 m ahead of the camera (frame F = camera, m).
CLOUD_F = synthetic_cloud(num_points=500, seed=0)


def _randomise(module, std=0.1, seed=0):
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in module.parameters():
            parameter.copy_(torch.randn(parameter.shape, generator=generator) * std)
    return module.eval()


def _tiny_generator(normalization="batch", seed=1):
    return _randomise(networks.DexGenerator(networks.GeneratorConfig(**TINY, normalization=normalization)), seed=seed)


def _tiny_evaluator():
    return _randomise(networks.DexEvaluator(networks.EvaluatorConfig(**TINY)), std=0.3, seed=3)


def _tiny_discriminator():
    return _randomise(networks.DexDiscriminator(networks.DiscriminatorConfig(**TINY)), std=0.3, seed=4)


def _tiny_ffhnet(normalization="batch"):
    generator = networks.GeneratorConfig(**TINY, normalization=normalization)
    return _randomise(networks.FFHGenerator(networks.FFHNetConfig(generator=generator, bps_dim=TINY["bps_dim"],
                                                                  hidden_width=16, block_width=32)), seed=2)


@pytest.fixture(scope="module")
def tiny_model_dir(tmp_path_factory):
    """A model folder (generator/, discriminator/, evaluator/, ffhnet/) of tiny random networks."""
    root = tmp_path_factory.mktemp("model")
    checkpoints.save(root / "generator", _tiny_generator())
    checkpoints.save(root / "discriminator", _tiny_discriminator())
    checkpoints.save(root / "evaluator", _tiny_evaluator())
    checkpoints.save(root / "ffhnet", _tiny_ffhnet())
    return root


# --- pinned outputs -----------------------------------------------------------------------------------
# Recorded with the code before the one-path refactor (GraspModel.generate of that commit, float32
# products, CLOUD_F, 6 grasps, seed 11); the refactor left every caller's output bit-identical.
PINNED = {
    "tiny": {
        "translations": [[0.1491919, -0.1292885, 0.873301], [0.1135105, -0.1178619, 0.8010158],
                         [0.1369743, -0.0804407, 0.7846062], [0.11738, -0.1668024, 0.8439846],
                         [0.1713358, 0.0402442, 0.815387], [0.1921252, 0.0765527, 0.5917844]],
        "scores": [0.0816045, 0.0873457, 0.0885785, 0.0924896, 0.0801136, 0.0749901],
        "joints0": [0.0131333, 0.0260378, -0.1443979, 0.2520318, 0.1234695, -0.0373673, 0.0518176, 0.2911392,
                    0.2107732, -0.2500253, -0.0191263, 0.0099072],
        "rotation0": [[-0.8091096, 0.0792792, -0.5822855], [-0.3559739, -0.8545015, 0.3782985],
                      [-0.4675726, 0.5133635, 0.7196068]],
    },
    "shipped": {  # the set generator (fill_slots) + evaluator trained on sim_train_v3 (session 20)
        "translations": [[0.0862171, 0.0702981, 0.4966875], [0.0470122, 0.0805869, 0.4850774],
                         [0.036118, -0.0963266, 0.4813693], [0.0181936, -0.0406895, 0.4535533],
                         [0.0305644, -0.0732024, 0.4592404], [0.0113273, -0.0813337, 0.4761854]],
        "scores": [0.5831064, 0.5485887, 0.6688368, 0.4049263, 0.7003799, 0.4111025],
        "joints0": [0.2847246, 0.0013236, -0.2737457, 0.2226974, 0.0031803, -0.2296405, 0.2903338, 0.0001748,
                    -0.290952, -0.010862, 0.0091126, -0.0005669],
        "rotation0": [[-0.031378, -0.2764899, -0.9605044], [-0.7190357, 0.6737455, -0.1704541],
                      [0.6942644, 0.6852884, -0.2199469]],
    },
}
# sha256 (first 16 hex digits) of the shipped generator's and evaluator's weights the values above are for.
PINNED_SHIPPED_WEIGHTS = "027009fda93380cd"


# float32 GEMMs sum in a CPU-dependent order: the same weights gave rotations 6e-6 apart on an Intel and an
# AMD machine; any change of the code path moves these values by orders of magnitude more.
PINNED_TOLERANCE = 3e-5


def _assert_pinned(model, pinned):
    result = model.generate(CLOUD_F, 6, seed=11)
    grasps = result.grasps
    np.testing.assert_allclose(grasps.translations, pinned["translations"], atol=PINNED_TOLERANCE)
    np.testing.assert_allclose(grasps.scores, pinned["scores"], atol=PINNED_TOLERANCE)
    np.testing.assert_allclose(grasps.joints[0], pinned["joints0"], atol=PINNED_TOLERANCE)
    np.testing.assert_allclose(grasps.rotations[0], pinned["rotation0"], atol=PINNED_TOLERANCE)


def test_tiny_model_outputs_are_pinned():
    _assert_pinned(GraspModel(_tiny_generator(), _tiny_evaluator(), precision="float32"), PINNED["tiny"])
    # the plain modules give the same grasps to float32 rounding
    _assert_pinned(GraspModel(_tiny_generator(), _tiny_evaluator(), fast=False), PINNED["tiny"])


def test_shipped_model_outputs_are_pinned():
    digest = hashlib.sha256()
    for sub in ("generator", "evaluator"):
        digest.update((pretrained_dir() / sub / checkpoints.WEIGHTS_FILE).read_bytes())
    if digest.hexdigest()[:16] != PINNED_SHIPPED_WEIGHTS:
        pytest.skip("the shipped model's weights changed: re-record PINNED['shipped'] and PINNED_SHIPPED_WEIGHTS")
    _assert_pinned(GraspModel.from_directory(precision="float32"), PINNED["shipped"])


# --- the path itself ----------------------------------------------------------------------------------


def test_sampler_is_the_folded_networks_composed():
    """sample = FastGenerator.sample + pull-back, scores = sigmoid(FastDiscriminator), bit for bit."""
    generator, discriminator = _tiny_generator(), _tiny_discriminator()
    sampler = GraspSampler(generator, discriminator, precision="float32")
    assert isinstance(sampler.fast_generator, FastGenerator) and isinstance(sampler.fast_scorer, FastDiscriminator)
    assert sampler.bps_dim == TINY["bps_dim"] and sampler.basis.shape == (TINY["bps_dim"], 3)
    bps, X_F_Centroid = sampler.encode(CLOUD_F)
    grasps = sampler.sample(bps, 20, seed=3)
    assert grasps.frame == "centroid" and np.all(np.isnan(grasps.scores))
    fast = FastGenerator(generator, "float32")
    expected = fast.sample(torch.from_numpy(bps), 20, torch.Generator().manual_seed(3))
    np.testing.assert_array_equal(grasps.rotations, expected.rotation.numpy())
    np.testing.assert_array_equal(grasps.translations,
                                  pull_back(expected.rotation, expected.translation, sampler.pull_back_distance).numpy())
    np.testing.assert_array_equal(grasps.joints, expected.joints.numpy())
    logits = FastDiscriminator(discriminator, "float32")(
        torch.from_numpy(bps), torch.as_tensor(grasps.rotations, dtype=torch.float32),
        torch.as_tensor(grasps.translations, dtype=torch.float32), torch.as_tensor(grasps.joints, dtype=torch.float32))
    np.testing.assert_array_equal(sampler.scores(bps, grasps), torch.sigmoid(logits).numpy())
    # generate: the same draws, scored, in both frames
    result = sampler.generate(CLOUD_F, 20, seed=3, frame="camera")
    np.testing.assert_array_equal(result.grasps_centroid.translations, grasps.translations)
    np.testing.assert_array_equal(result.grasps_centroid.scores, sampler.scores(bps, grasps))
    np.testing.assert_allclose(result.grasps.translations, grasps.translations + X_F_Centroid[:3, 3])
    assert result.grasps.frame == "camera"
    # the plain modules (fast=False) agree to float32 rounding
    plain = GraspSampler(generator, discriminator, fast=False)
    assert plain.fast_generator is None and plain.fast_scorer is None
    np.testing.assert_allclose(plain.sample(bps, 20, seed=3).translations, grasps.translations, atol=1e-5)
    np.testing.assert_allclose(plain.scores(bps, grasps), sampler.scores(bps, grasps), atol=1e-5)
    # a generator-only sampler paired with a scorer-only one shares the loaded networks
    scorer_only = GraspSampler(scorer=discriminator, precision="float32")
    paired = GraspSampler(generator, precision="float32").with_scorer(scorer_only)
    assert paired.fast_scorer is scorer_only.fast_scorer
    np.testing.assert_array_equal(paired.generate(bps, 20, seed=3).grasps.scores, result.grasps_centroid.scores)


def test_layer_norm_generators_run_as_the_module():
    """A LayerNorm generator cannot be folded (FastGenerator raises); the sampler runs the module."""
    for source in (_tiny_generator("layer"), _tiny_ffhnet("layer")):
        module = source.decoder if isinstance(source, networks.FFHGenerator) else source
        with pytest.raises(ValueError, match="normalisation"):
            FastGenerator(module)
        sampler = GraspSampler(source, _tiny_evaluator(), precision="float32")
        assert sampler.fast_generator is None and isinstance(sampler.fast_scorer, FastEvaluator)
        bps, _ = sampler.encode(CLOUD_F)
        grasps = sampler.sample(bps, 12, seed=5)
        expected = module.eval().sample(torch.from_numpy(bps), 12, torch.Generator().manual_seed(5))
        np.testing.assert_array_equal(grasps.rotations, expected.rotation.numpy())
        np.testing.assert_array_equal(
            grasps.translations, pull_back(expected.rotation, expected.translation, sampler.pull_back_distance).numpy())
        result = sampler.generate(CLOUD_F, 12, seed=5)
        assert np.all((result.grasps.scores >= 0) & (result.grasps.scores <= 1))


def test_sampler_errors_are_one_line_dexdrake_errors(tiny_model_dir):
    with pytest.raises(DexdrakeError, match="needs a generator, a scorer or both"):
        GraspSampler()
    scorer_only = GraspSampler(scorer=tiny_model_dir / "evaluator")
    bps, _ = scorer_only.encode(CLOUD_F)
    with pytest.raises(DexdrakeError, match="no generator"):
        scorer_only.sample(bps, 3)
    generator_only = GraspSampler(tiny_model_dir / "generator")
    with pytest.raises(DexdrakeError, match="no scorer"):
        generator_only.scores(bps, generator_only.sample(bps, 3, seed=0))
    with pytest.raises(DexdrakeError, match="no scorer"):
        generator_only.generate(bps, 3, seed=0, score=True)
    assert np.all(np.isnan(generator_only.generate(bps, 3, seed=0).grasps.scores))
    with pytest.raises(DexdrakeError, match="at least 1"):
        generator_only.sample(bps, 0)
    with pytest.raises(DexdrakeError, match="BPS vector must have 64"):
        generator_only.sample(bps[:10], 3)
    with pytest.raises(DexdrakeError, match="evaluator checkpoint, but a generator"):
        GraspSampler(tiny_model_dir / "evaluator", generator_kind="generator")
    with pytest.raises(DexdrakeError, match="not a generator"):
        GraspSampler(tiny_model_dir / "evaluator")
    with pytest.raises(DexdrakeError, match="not a DexEvaluator or DexDiscriminator"):
        GraspSampler(scorer=tiny_model_dir / "generator")
    with pytest.raises(DexdrakeError, match="different BPS sizes"):
        GraspSampler(networks.DexGenerator(networks.GeneratorConfig(bps_dim=32, hidden_width=8, block_width=16)),
                     tiny_model_dir / "evaluator")
    with pytest.raises(DexdrakeError, match="discriminator checkpoint, but a evaluator"):
        GraspModel(tiny_model_dir / "generator", tiny_model_dir / "discriminator")
    with pytest.raises(DexdrakeError, match="not a DexEvaluator"):
        GraspModel(tiny_model_dir / "generator", _tiny_discriminator())
    with pytest.raises(DexdrakeError, match="unknown inference precision"):
        GraspSampler(tiny_model_dir / "generator", precision="float16")


# --- the callers -----------------------------------------------------------------------------------


def test_method_suite_draws_and_scores_through_the_sampler(tiny_model_dir):
    from dexdrake import evaluation

    suite = evaluation.MethodSuite(["dexgan+discriminator", "ffhnet+evaluator", "heuristic+evaluator"],
                                   model_dir=tiny_model_dir)
    assert set(suite.samplers) == {"generator", "discriminator", "ffhnet", "evaluator"}
    bps, X_CameraCentroid = suite.encode(CLOUD_F)
    np.testing.assert_array_equal(bps, GraspSampler(tiny_model_dir / "generator").encode(CLOUD_F)[0])
    for generator, scorer in (("generator", "discriminator"), ("ffhnet", "evaluator")):
        reference = GraspSampler(tiny_model_dir / generator, tiny_model_dir / scorer, precision="float32",
                                 generator_kind=generator, scorer_kind=scorer)
        drawn = suite.sampler(generator, scorer).sample(bps, 8, seed=123456789)
        expected = reference.sample(bps, 8, seed=123456789)
        np.testing.assert_array_equal(drawn.translations, expected.translations)
        np.testing.assert_array_equal(suite._generate(generator, bps, 8, 123456789).joints, expected.joints)
        np.testing.assert_array_equal(suite.sampler(generator, scorer).scores(bps, drawn), reference.scores(bps, expected))
        np.testing.assert_array_equal(suite._score(scorer, bps, drawn), reference.scores(bps, expected))
    assert isinstance(suite.sampler(None, "evaluator").scores(bps, GraspCandidates.empty()), np.ndarray)


def test_cli_generate_json_is_graspmodel_generate(tmp_path, capsys):
    from dexdrake.cli.main import main

    path = tmp_path / "cloud.npy"
    np.save(path, CLOUD_F)
    assert main(["generate", "--cloud", str(path), "--n", "15", "--seed", "4", "--top-k", "5", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    expected = GraspModel.from_directory().generate(np.load(path), 15, seed=4, frame="cloud").grasps.filter(top_k=5)
    assert printed == json.loads(json.dumps({"grasps": expected.to_json(), "frame": "cloud"}))
    assert len(printed["grasps"]) == 5
