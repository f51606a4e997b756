"""The fitting gate (dexdrake.learning.gate) and the per-sample (LayerNorm) generator it compares."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from dexdrake.errors import DexdrakeError
from dexdrake.learning import gate, recipes
from dexdrake.learning.dataset import ObjectRecord
from dexdrake.learning.inference import FastGenerator, GraspModel
from dexdrake.learning.networks import DexEvaluator, DexGenerator, EvaluatorConfig, GeneratorConfig
from dexdrake.learning.rotations import euler_to_matrix
from dexdrake.paths import TRAINING_SPLIT

REPOSITORY = Path(__file__).resolve().parents[1]
TINY = dict(bps_dim=32, hidden_width=16, block_width=24)


def _group(views: int = 6, positives: int = 8, seed: int = 0) -> ObjectRecord:
    """A synthetic object-pose group: `positives` lifted grasps and 2 failed ones, `views` random views."""
    rng = np.random.default_rng(seed)
    count = positives + 2
    X_CO = np.tile(np.eye(4), (views, 1, 1))
    X_CO[:, :3, :3] = euler_to_matrix(rng.uniform(-np.pi, np.pi, (views, 3)))
    X_CO[:, :3, 3] = rng.normal(0.0, 0.02, (views, 3))
    return ObjectRecord(
        name="box@pose0", split="train", grasp_rotations=euler_to_matrix(rng.uniform(-np.pi, np.pi, (count, 3))),
        grasp_translations=rng.normal(0.0, 0.05, (count, 3)), grasp_joints=np.zeros((count, 12)),
        grasp_outcomes=["lifted"] * positives + ["dropped", "collision"],
        view_bps=rng.random((views, TINY["bps_dim"])).astype(np.float32), view_X_CO=X_CO,
        grasp_pose=np.zeros(count, int), view_pose=np.zeros(views, int),
    )


class _Replay(torch.nn.Module):
    """A 'generator' whose samples are given grasps in each view's centroid frame, cycled over z."""

    def __init__(self, rotations, translations):
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(1))
        self.rotations, self.translations = torch.as_tensor(rotations), torch.as_tensor(translations)  # (V, P, ...)

    def sample(self, bps, num_samples, generator=None):
        index = torch.arange(num_samples) % self.rotations.shape[1]
        R = self.rotations[:, index].reshape(-1, 3, 3)
        t = self.translations[:, index].reshape(-1, 3)
        return type("Sample", (), {"rotation": R, "translation": t})()


def test_the_lifted_grasps_themselves_pass_the_gate():
    record = _group()
    views = np.arange(record.num_views)
    R, p = gate._positives_in_views(record, views)
    scores = gate.gate_scores(_Replay(R, p), record, views=record.num_views, samples=40)
    assert scores.precision == 1.0 and scores.coverage == 1.0 and scores.passed
    assert scores.median_translation_m < 1e-9 and scores.median_angle_deg < 0.05  # float32 rotations


def test_a_collapsed_generator_fails_on_coverage_and_offsets_fail_on_precision():
    record = _group(positives=8)
    views = np.arange(record.num_views)
    R, p = gate._positives_in_views(record, views)
    collapsed = gate.gate_scores(_Replay(R[:, :1], p[:, :1]), record, views=record.num_views, samples=40)
    assert collapsed.precision == 1.0 and collapsed.coverage == pytest.approx(1 / 8) and not collapsed.passed
    assert collapsed.spread_m == 0.0
    spread = gate.gate_scores(_Replay(R, p), record, views=record.num_views, samples=40).spread_m
    expected = np.median([np.median(np.linalg.norm(view[:, None] - view[None], axis=2)[np.triu_indices(40, 1)])
                          for view in p[:, np.arange(40) % 8]])
    assert spread == pytest.approx(expected) and spread > 0.05  # grasps spread by 5 cm per axis
    # 7 mm off every grasp: outside the 5 mm precision tolerance, inside the 1 cm coverage one.
    shifted = gate.gate_scores(_Replay(R, p + np.array([0.007, 0.0, 0.0])), record, views=record.num_views, samples=40)
    assert shifted.precision == 0.0 and shifted.coverage == 1.0
    assert shifted.median_translation_m == pytest.approx(0.007, abs=1e-6)
    # 7 degrees about the grasp's own x axis: fails the 5-degree precision, keeps the 10-degree coverage.
    turn = euler_to_matrix(np.array([[np.radians(7.0), 0.0, 0.0]]))[0]
    turned = gate.gate_scores(_Replay(R @ turn, p), record, views=record.num_views, samples=40)
    assert turned.precision == 0.0 and turned.coverage == 1.0 and turned.median_angle_deg == pytest.approx(7.0, abs=1e-4)


def test_load_group_names_the_groups_it_has(tmp_path):
    from dexdrake.learning.dataset import DatasetWriter

    DatasetWriter(tmp_path, generator_version="test").write_shard("box", [_group()])
    assert gate.load_group(tmp_path, "box@pose0").num_views == 6
    with pytest.raises(DexdrakeError, match=r"no object-pose group 'mug@pose3'.*box@pose0 \(8 lifted\)"):
        gate.load_group(tmp_path, "mug@pose3")


def test_run_gate_trains_the_recipe_on_the_group_and_counts_its_steps():
    record = _group()
    recipe = recipes.load_recipe("gan", text="{batch_size: 4, latent_samples: 2, positives_per_item: 4, "
                                             "hidden_width: 16, block_width: 24, threads: 1}")
    result = gate.run_gate(record, recipe, steps=12, epochs=3)
    # 3 epochs of 4 steps: 6 views x ceil(4 * 4 / 6) = 18 items -> 4 full batches and one of 2.
    assert result.steps == 15 and result.recipe["samples_per_view"] == 3 and result.recipe["epochs"] == 3
    assert 0.0 <= result.scores.precision <= 1.0 and result.scores.samples == 200
    assert result.to_dict()["passed"] is False
    with pytest.raises(DexdrakeError, match="gan or vae recipe"):
        gate.run_gate(record, recipes.load_recipe("evaluator"), steps=2)
    # FFHNet's cVAE is scored by its decoder, as it generates at inference.
    vae = recipes.load_recipe("vae", text="{batch_size: 4, hidden_width: 16, block_width: 24, threads: 1}")
    assert gate.run_gate(record, vae, steps=4, epochs=2).scores.samples == 200


def test_layer_norm_generator_is_per_sample_and_runs_unfolded():
    torch.manual_seed(0)
    generator = DexGenerator(GeneratorConfig(normalization="layer", **TINY)).train()
    bps, z = torch.rand(6, TINY["bps_dim"]), torch.randn(6, 5)
    alone = generator(bps[:1], z[:1])
    together = generator(bps, z)
    # In training mode a row's output does not depend on the other rows of its batch (BatchNorm's does).
    for a, b in zip(alone, together):
        torch.testing.assert_close(a[0], b[0])
    batch_norm = DexGenerator(GeneratorConfig(**TINY)).train()
    assert not torch.allclose(batch_norm(bps[:2], z[:2])[1][0], batch_norm(bps, z)[1][0])
    with pytest.raises(ValueError, match="plain module"):
        FastGenerator(generator)
    model = GraspModel(generator, DexEvaluator(EvaluatorConfig(**TINY)), precision="float32")
    assert model.fast_generator is None
    result = model.generate(np.zeros(TINY["bps_dim"], np.float32), 7, seed=3)
    assert len(result) == 7 and np.all(np.isfinite(result.grasps.translations))
    with pytest.raises(ValueError, match="normalization"):
        GeneratorConfig(normalization="group")
    with pytest.raises(DexdrakeError, match="normalization"):
        recipes.load_recipe("gan", text="{normalization: group}")
    with pytest.raises(DexdrakeError, match="normalization"):
        recipes.load_recipe("evaluator", text="{normalization: layer}")


@pytest.mark.slow
def test_the_shipped_generator_recipe_passes_the_gate():
    """configs/pretrained.yaml's generator (the shipped one's recipe) on the default group: 6,000 steps at
    batch 32, 37 minutes at 2.7 steps/s on one thread of a 2-core machine that also ran a two-worker
    datagen. Needs the training split's view cache (`dexdrake datagen --out <dexdrake.paths.TRAINING_SPLIT> --render-views`)."""
    data = REPOSITORY / TRAINING_SPLIT
    recipe = recipes.load_recipe("gan", filename=REPOSITORY / "configs" / "pretrained.yaml", name="generator")
    result = gate.run_gate(gate.load_group(data), recipe, steps=6000)
    assert result.scores.precision >= gate.PRECISION_TARGET and result.scores.coverage >= gate.COVERAGE_TARGET, result.to_dict()


@pytest.mark.parametrize("normalization", ["batch", "layer"])
def test_forward_many_is_forward_on_repeated_clouds(normalization):
    torch.manual_seed(0)
    generator = DexGenerator(GeneratorConfig(normalization=normalization, **TINY)).train()
    bps, z = torch.rand(5, TINY["bps_dim"]), torch.randn(5, 7, 5)
    for mode in ("train", "eval"):
        getattr(generator, mode)()
        expected = generator(bps.repeat_interleave(7, dim=0), z.reshape(35, 5))
        for a, b in zip(expected, generator.forward_many(bps, z)):
            torch.testing.assert_close(b, a, atol=1e-6, rtol=1e-5)
    with pytest.raises(ValueError, match="4 clouds"):
        generator.forward_many(bps, z[:4])


def _set_generator(slots: int = 6, **extra) -> DexGenerator:
    torch.manual_seed(0)
    return DexGenerator(GeneratorConfig(slots=slots, normalization="layer", **TINY, **extra))


def test_a_set_generator_samples_only_its_existing_slots():
    generator = _set_generator(slots=6).eval()
    bps = torch.rand(3, TINY["bps_dim"])
    slots = generator.slots(bps)
    assert [tuple(t.shape) for t in slots] == [(3, 6, 6), (3, 6, 3), (3, 6, 12), (3, 6)]
    with torch.no_grad():  # existence logits of slots 1 and 4 high, the others low, whatever the cloud
        existence = generator.slot_head.bias.view(6, -1)[:, 9]
        generator.slot_head.weight.view(6, -1, TINY["block_width"])[:, 9].zero_()
        existence.copy_(torch.tensor([-5.0, 5.0, -5.0, -5.0, 3.0, -5.0]))
    sample = generator.sample(bps, 200, torch.Generator().manual_seed(0))
    index = sample.z.reshape(3, 200).long()
    assert set(index.unique().tolist()) == {1, 4}
    # Each sample is its slot's grasp.
    slots = generator.slots(bps)
    expected = torch.gather(slots.translation, 1, index[..., None].expand(-1, -1, 3)).reshape(-1, 3)
    torch.testing.assert_close(sample.translation, expected)
    with pytest.raises(ValueError, match="no z input"):
        generator(bps, torch.randn(3, 5))
    with pytest.raises(ValueError, match="plain module"):
        FastGenerator(generator)
    model = GraspModel(generator, DexEvaluator(EvaluatorConfig(**TINY)), precision="float32")
    assert model.fast_generator is None and len(model.generate(np.zeros(TINY["bps_dim"], np.float32), 9, seed=1)) == 9


def test_existence_scores_are_the_drawn_slots_probabilities():
    from dexdrake.learning.inference import GraspSampler

    generator = _set_generator(slots=6).eval()
    with torch.no_grad():  # fixed existence logits: slots 1, 3, 4 exist, slot 3 the most probable
        generator.slot_head.weight.view(6, -1, TINY["block_width"])[:, 9].zero_()
        generator.slot_head.bias.view(6, -1)[:, 9].copy_(torch.tensor([-5.0, 1.0, -5.0, 4.0, 2.0, -5.0]))
    sampler = GraspSampler(generator, pull_back_distance=0.0, precision="float32")
    assert sampler.is_set_generator
    bps = np.random.default_rng(0).random(TINY["bps_dim"]).astype(np.float32)
    plain = sampler.sample(bps, 9, seed=4)
    scored = sampler.sample_with_existence(bps, 9, seed=4)
    np.testing.assert_array_equal(scored.translations, plain.translations)  # the same draws, in order
    assert np.all(np.isnan(plain.scores))
    expected = 1.0 / (1.0 + np.exp(-np.array([1.0, 4.0, 2.0])))
    assert sorted(set(np.round(scored.scores, 6))) == sorted(np.round(expected, 6))
    best = scored.sorted_by_score()[:1]
    slot_translation = generator.slots(torch.from_numpy(bps)[None]).translation[0, 3].detach().numpy()
    np.testing.assert_allclose(best.translations[0], slot_translation, atol=1e-6)
    z_generator = GraspSampler(DexGenerator(GeneratorConfig(**TINY)).eval(), precision="float32")
    assert not z_generator.is_set_generator
    with pytest.raises(DexdrakeError, match="need a set generator"):
        z_generator.sample_with_existence(bps, 3)


def test_set_samples_are_distinct_until_every_existing_slot_is_drawn():
    from dexdrake.learning.networks import draw_slots

    weights = torch.tensor([[0.9, 0.0, 0.6, 0.7, 0.0], [0.0, 0.0, 0.0, 0.8, 0.0]])
    index = draw_slots(weights, 7, torch.Generator().manual_seed(3))
    assert sorted(index[0, :3].tolist()) == [0, 2, 3] and index[0, 3:6].tolist() == index[0, :3].tolist()
    assert index[1].tolist() == [3] * 7
    # The order is drawn by weight: the heaviest slot comes first most often, the lightest least.
    first = draw_slots(torch.tensor([[0.9, 0.1, 0.5]]).expand(4000, -1), 1, torch.Generator().manual_seed(0))
    counts = torch.bincount(first[:, 0], minlength=3)
    assert counts[0] > counts[2] > counts[1] > 0


def test_fill_slots_draws_every_slot_once_the_existing_first_before_any_repeats(tmp_path):
    from dexdrake.learning import checkpoints
    from dexdrake.learning.networks import draw_slots

    weights = torch.tensor([[0.9, 0.0, 0.6, 0.0, 0.0]])
    then = torch.tensor([[0.9, 0.3, 0.6, 0.01, 0.2]])
    index = draw_slots(weights, 12, torch.Generator().manual_seed(3), then=then)[0].tolist()
    assert sorted(index[:2]) == [0, 2] and sorted(index[2:5]) == [1, 3, 4] and index[5:10] == index[:5]
    # The others in an order drawn by `then`: the likelier slot 1 before the unlikely slot 3, mostly.
    rows = draw_slots(weights.expand(2000, -1), 5, torch.Generator().manual_seed(0), then=then.expand(2000, -1))
    third = torch.bincount(rows[:, 2], minlength=5)
    assert third[1] > third[4] > third[3] and third[0] == third[2] == 0

    # A set generator: without the option its samples past the existing slots repeat them; with it, all K
    # slots are distinct samples. The same network otherwise (the same slots, the existing ones first).
    plain = DexGenerator(GeneratorConfig(**TINY, slots=16)).eval()
    bps = torch.rand(32, generator=torch.Generator().manual_seed(1))
    existing = int((torch.sigmoid(plain.slots(bps[None]).existence) >= 0.5).sum())
    assert 0 < existing < 16  # the seed gives a network with some slots under the threshold
    repeated = plain.sample(bps, 16, torch.Generator().manual_seed(2)).z[:, 0].tolist()
    assert len(set(repeated)) == existing
    filled = DexGenerator(GeneratorConfig(**TINY, slots=16, fill_slots=True)).eval()
    filled.load_state_dict(plain.state_dict())
    drawn = filled.sample(bps, 16, torch.Generator().manual_seed(2)).z[:, 0].tolist()
    assert sorted(drawn) == list(range(16)) and set(drawn[:existing]) == set(repeated)

    # Stored in config.yaml when set; left out when false, so re-saving an older checkpoint keeps its bytes.
    checkpoints.save(tmp_path / "filled", filled)
    checkpoints.save(tmp_path / "plain", plain)
    assert "fill_slots: true" in (tmp_path / "filled" / "config.yaml").read_text()
    assert "fill_slots" not in (tmp_path / "plain" / "config.yaml").read_text()
    assert checkpoints.load(tmp_path / "filled", "generator").config.fill_slots
    assert not checkpoints.load(tmp_path / "plain", "generator").config.fill_slots
    # set_fill_slots turns it on in a checkpoint (config.yaml only), once; a z-conditioned generator refuses it.
    weights = (tmp_path / "plain" / "weights.pt").read_bytes()
    assert checkpoints.set_fill_slots(tmp_path / "plain") and not checkpoints.set_fill_slots(tmp_path / "plain")
    assert (tmp_path / "plain" / "config.yaml").read_text() == (tmp_path / "filled" / "config.yaml").read_text()
    assert (tmp_path / "plain" / "weights.pt").read_bytes() == weights
    checkpoints.save(tmp_path / "z", DexGenerator(GeneratorConfig(**TINY)))
    with pytest.raises(checkpoints.CheckpointError, match="not a set generator"):
        checkpoints.set_fill_slots(tmp_path / "z")


def test_with_no_slot_above_the_threshold_every_slot_is_drawn():
    from dexdrake.learning.networks import slot_weights

    weights = slot_weights(torch.tensor([[-4.0, -3.0, -2.0], [4.0, -4.0, 0.5]]))
    assert torch.all(weights[0] > 0) and weights[1, 1] == 0 and torch.all(weights[1, [0, 2]] > 0.5)


def test_the_set_recipe_fits_a_group_one_slot_per_lifted_grasp():
    """The gate's objective on a synthetic group: 8 lifted grasps, 6 views, 12 slots."""
    record = _group(views=6, positives=8)
    recipe = recipes.load_recipe("gan", text="{slots: 12, positives_per_item: 12, latent_samples: 2, normalization: layer, "
                                             "adversarial_weight: 0, learning_rate: 3.0e-3, batch_size: 6, "
                                             "hidden_width: 32, block_width: 64, threads: 1}")
    result = gate.run_gate(record, recipe, steps=600, epochs=3)
    assert result.scores.coverage == 1.0 and result.scores.precision >= 0.8, result.to_dict()
    generator = DexGenerator(GeneratorConfig(slots=12, normalization="layer", bps_dim=32, hidden_width=32, block_width=64))
    untrained = gate.gate_scores(generator, record)
    assert untrained.coverage < 0.5 and untrained.precision < 0.1


def test_set_recipe_keys_are_checked_with_their_names():
    with pytest.raises(DexdrakeError, match=r"positives_per_item \(16\) must be <= slots \(8\)"):
        recipes.load_recipe("gan", text="{slots: 8}")
    with pytest.raises(DexdrakeError, match="needs distance_losses"):
        recipes.load_recipe("gan", text="{slots: 8, positives_per_item: 8, distance_losses: false}")
    with pytest.raises(DexdrakeError, match="learning_rate_schedule must be one of constant, cosine"):
        recipes.load_recipe("gan", text="{learning_rate_schedule: linear}")
    with pytest.raises(DexdrakeError, match="weight_decay must be a finite number >= 0"):
        recipes.load_recipe("vae", text="{weight_decay: -1.0}")
    with pytest.raises(DexdrakeError, match="kl_weight"):
        recipes.load_recipe("gan", text="{kl_weight: 1.0e-3}")
    assert recipes.load_recipe("vae", text="{kl_weight: 1.0e-3}").kl_weight == 1e-3
    with pytest.raises(DexdrakeError, match="slots must be >= 0"):
        recipes.load_recipe("gan", text="{slots: -1}")
    with pytest.raises(DexdrakeError, match="slots"):
        recipes.load_recipe("evaluator", text="{slots: 8}")
    with pytest.raises(ValueError, match="generator.slots must be 0"):
        from dexdrake.learning.networks import FFHNetConfig

        FFHNetConfig(generator=GeneratorConfig(slots=4))


def test_a_set_generator_checkpoint_round_trips(tmp_path):
    from dexdrake.learning import checkpoints

    generator = _set_generator(slots=5).eval()
    checkpoints.save(tmp_path / "generator", generator, metadata={"pull_back_distance": 0.0}, half=True)
    loaded = checkpoints.load(tmp_path / "generator")
    assert loaded.config.slots == 5
    bps = torch.rand(2, TINY["bps_dim"])
    for a, b in zip(generator.slots(bps), loaded.slots(bps)):  # float16 weights: about 1e-3 relative
        torch.testing.assert_close(a, b, atol=2e-2, rtol=2e-2)
