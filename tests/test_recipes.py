"""Training recipes: YAML in layers (file, --config_text, flags), strict keys, stored in the checkpoints."""

import json
from pathlib import Path

import pytest

from dexdrake.errors import DexdrakeError
from dexdrake.learning import checkpoints, dataset, toy
from dexdrake.learning.recipes import TrainingRecipe, load_recipe, recipe_names

SHIPPED = Path(__file__).resolve().parents[1] / "configs" / "pretrained.yaml"


def test_the_shipped_recipes_load_and_match_the_shipped_checkpoints():
    from dexdrake.paths import pretrained_dir

    assert recipe_names(SHIPPED) == ["generator", "evaluator", "ffhnet", "cgan"]
    generator = load_recipe("gan", filename=SHIPPED, name="generator")
    _, _, metadata = checkpoints.read_config(pretrained_dir() / "generator")
    assert (generator.distance_target, generator.latent_samples, generator.split, generator.seed) == (
        metadata["distance_target"], metadata["latent_samples"], metadata["split"], metadata["seed"])
    assert (generator.slots, generator.normalization) == (metadata["recipe"]["slots"], metadata["recipe"]["normalization"])
    assert generator.slots == 128 and generator.epochs == 30 and generator.batch_size == 32
    evaluator = load_recipe("evaluator", filename=SHIPPED)  # the file's one evaluator recipe
    assert evaluator.batch_size == 256 and evaluator.epochs == 30
    _, _, evaluator_metadata = checkpoints.read_config(pretrained_dir() / "evaluator")
    assert evaluator.proposals == evaluator_metadata["recipe"]["proposals"]
    assert evaluator_metadata["proposal_grasps"] >= 30_000  # issue 10: the evaluator saw its own proposals
    ffhnet = load_recipe("vae", filename=SHIPPED)
    assert ffhnet.batch_size == 32 and ffhnet.samples_per_view == 2 and ffhnet.kl_warmup_epochs == 15
    assert not load_recipe("gan", filename=SHIPPED, name="cgan").distance_losses


def test_layers_defaults_file_text_flags(tmp_path):
    path = tmp_path / "recipe.yaml"
    path.write_text("model: gan\nepochs: 7\nlearning_rate: 3e-4\nseed: 4\n")
    assert load_recipe("gan").epochs == 60 and load_recipe("evaluator").batch_size == 1024  # model defaults
    recipe = load_recipe("gan", filename=path, text="{epochs: 9}", overrides={"seed": 5, "batch_size": None})
    assert (recipe.epochs, recipe.learning_rate, recipe.seed, recipe.batch_size) == (9, 3e-4, 5, 32)


@pytest.mark.parametrize("text, message", [
    ("{epoch: 3}", "unknown key 'epoch' (did you mean 'epochs'?"),
    ("{epochs: three}", "'epochs' must be an integer"),
    ("{learning_rate: -1.0}", "learning_rate must be a finite number > 0"),
    ("{learning_rate: .nan}", "learning_rate must be a finite number > 0"),
    ("{seed: -1}", "seed must be in [0, 4294967295]"),
    ("{batch_size: 1}", "batch_size must be >= 2"),
    ("{distance_target: closest}", "distance_target must be one of"),
    ("{approach_negatives: 0.5}", "--approach-negatives applies to `train evaluator` only"),
    ("{model: vae}", "the recipe trains a 'vae' model"),
    ("{epochs: !!python/object/apply:os.system [echo]}", "not valid YAML"),
    ("[1, 2]", "must be a YAML mapping"),
])
def test_bad_recipes_name_the_key(text, message):
    with pytest.raises(DexdrakeError) as error:
        load_recipe("gan", text=text)
    assert message in str(error.value)


def test_cli_trains_from_a_recipe_and_stores_it(tmp_path, capsys):
    from dexdrake.cli.main import main

    config = toy.ToyConfig(bps_dim=64, grasp_faces=("+z",), grasps_per_face=4)
    dataset.DatasetWriter(tmp_path / "data", generator_version="toy").write_shard(
        "all", toy.make_toy_objects(2, num_views=2, seed=1, config=config))
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text("tiny:\n  model: evaluator\n  epochs: 3\n  batch_size: 4\n  hidden_width: 8\n  block_width: 16\n")
    code = main(["train", "evaluator", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "run"),
                 "--config", str(recipe), "--config_text", "{epochs: 2}", "--seed", "3", "--no-progress", "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["epochs_completed"] == 2 and summary["recipe"]["seed"] == 3
    stored = checkpoints.load(tmp_path / "run" / "evaluator", "evaluator").checkpoint_metadata["recipe"]
    assert stored == {**TrainingRecipe(model="evaluator").to_dict(), "epochs": 2, "batch_size": 4, "seed": 3,
                      "hidden_width": 8, "block_width": 16}


def test_train_all_writes_a_complete_model_folder(tmp_path, capsys):
    """`train all --config`: generator/, discriminator/, evaluator/, ffhnet/ in one folder, usable as --model DIR."""
    import numpy as np

    from dexdrake.cli.main import main
    from dexdrake.evaluation import available_methods
    from dexdrake.learning.inference import GraspModel

    config = toy.ToyConfig(bps_dim=64, grasp_faces=("+z",), grasps_per_face=4)
    dataset.DatasetWriter(tmp_path / "data", generator_version="toy").write_shard(
        "all", toy.make_toy_objects(3, num_views=2, seed=1, config=config))
    small = "    hidden_width: 8\n    block_width: 16\n    batch_size: 4\n    epochs: 3\n    checkpoint_every: 1\n"
    (tmp_path / "recipes.yaml").write_text(
        "generator:\n  model: gan\n  keep: lowest:loss_distance\n  store_half: true\n" + small.replace("    ", "  ")
        + "evaluator:\n  model: evaluator\n" + small.replace("    ", "  ")
        + "ffhnet:\n  model: vae\n" + small.replace("    ", "  "))
    out = tmp_path / "model"
    code = main(["train", "all", "--data", str(tmp_path / "data"), "--out", str(out), "--config",
                 str(tmp_path / "recipes.yaml"), "--config_text", "{epochs: 2}", "--no-progress", "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert set(summary["folders"]) == {"generator", "discriminator", "evaluator", "ffhnet"}
    assert summary["folders"]["generator"]["epoch"] in (1, 2) and summary["folders"]["evaluator"]["epoch"] == 2
    _, _, metadata = checkpoints.read_config(out / "generator")
    assert metadata["stored_as"] == "float16" and metadata["recipe"]["epochs"] == 2
    assert metadata["recipe_name"] == "generator" and metadata["kept"] == "lowest:loss_distance"
    assert checkpoints.read_config(out / "ffhnet")[2]["source"] == "ffhnet-decoder"
    assert {"dexgan", "dexgan+evaluator", "ffhnet", "ffhnet+evaluator"} <= set(available_methods(out))
    points = np.random.default_rng(0).normal(scale=0.03, size=(300, 3))
    assert len(GraspModel.from_directory(out).generate(points, 4, seed=0)) == 4

    # a model folder needs all three recipes; per-model flags do not apply to `train all`
    (tmp_path / "partial.yaml").write_text("generator:\n  model: gan\n")
    for extra, message in ((["--config", str(tmp_path / "partial.yaml")], "no recipe named evaluator, ffhnet"),
                           (["--config", str(tmp_path / "recipes.yaml"), "--epochs", "1"], "drop --epochs"),
                           ([], "needs --config FILE")):
        code = main(["train", "all", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "other"), *extra])
        assert code == 2 and message in capsys.readouterr().err


def test_a_missing_recipe_file_is_named(tmp_path, capsys):
    from dexdrake.cli.main import main

    missing = tmp_path / "no_such_recipes.yaml"
    for call in (lambda: recipe_names(missing), lambda: load_recipe("gan", filename=missing)):
        with pytest.raises(DexdrakeError, match="no_such_recipes.yaml does not exist; pass an existing YAML file"):
            call()
    code = main(["train", "all", "--data", str(tmp_path), "--out", str(tmp_path / "run"), "--config", str(missing)])
    assert code != 0 and "no_such_recipes.yaml does not exist" in capsys.readouterr().err
