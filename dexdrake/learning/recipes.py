"""Training recipes: the settings of one `dexdrake train` run as data (YAML), loaded in layers.

A recipe file (``configs/*.yaml``) holds either one recipe (its top-level keys are `TrainingRecipe`
fields) or several named ones (each top-level key a name, e.g. one per folder of a model directory).
`load_recipe` reads, in order: the defaults of this module (the model's own epochs and batch size), the
file's recipe (``name``, or the one whose ``model`` is the requested model), ``text`` (YAML overrides,
e.g. ``"{epochs: 5}"``), then ``overrides`` (the command-line flags that were given). The resolved
recipe (`TrainingRecipe.to_dict`) is stored in every checkpoint's metadata under ``recipe``, so a
checkpoint says how it was made.

Unknown keys, values of the wrong type or range, and Python-object YAML tags are a `DexdrakeError` with
one line naming the key. Pure Python + PyYAML: no pydrake, no torch.
"""

from __future__ import annotations

import dataclasses as dc
import difflib
import math
import typing
from pathlib import Path

from dexdrake.errors import DexdrakeError
from dexdrake.paths import DISCRIMINATOR_SUBDIR, EVALUATOR_SUBDIR, FFHNET_SUBDIR, GENERATOR_SUBDIR

MODELS = ("gan", "vae", "evaluator")
# Per model: (epochs, batch size) when a recipe does not set them (the paper's / FFHNet's released settings).
MODEL_DEFAULTS = {"gan": (60, 32), "vae": (40, 5000), "evaluator": (30, 1024)}
DISTANCE_TARGETS = ("paired", "nearest", "chamfer", "matched")
NORMALIZATIONS = ("batch", "layer")  # networks.NORMALIZATIONS (this module imports no torch)
MAX_SEED = 2**32 - 1
LEARNING_RATE_SCHEDULES = ("constant", "cosine")  # training.LEARNING_RATE_SCHEDULES
# `dexdrake train all`: the named recipes a model folder is made of, the model each trains and the
# checkpoint folders it contributes (the FFHNet run contributes its decoder, all that generating needs).
MODEL_FOLDER_RECIPES = {
    "generator": ("gan", (GENERATOR_SUBDIR, DISCRIMINATOR_SUBDIR)),
    "evaluator": ("evaluator", (EVALUATOR_SUBDIR,)),
    "ffhnet": ("vae", (FFHNET_SUBDIR,)),
}


@dc.dataclass
class TrainingRecipe:
    """One training run: which trainer, on which split, with which optimisation and network settings."""

    # The trainer: gan (DexGenerator + discriminator), vae (the FFHNet cVAE) or evaluator (DexEvaluator).
    model: str = "gan"
    # Dataset split to train on.
    split: str = "train"
    # Passes over the training set; null: the model's default (gan 60, vae 40, evaluator 30).
    epochs: typing.Optional[int] = None
    # Items per step (>= 2, batch norm); null: the model's default (gan 32, vae 5000, evaluator 1024).
    batch_size: typing.Optional[int] = None
    # Seed for the weights, the data order and the latents (0 to 2**32 - 1).
    seed: int = 0
    # Adam's learning rate.
    learning_rate: float = 1e-4
    # constant (the paper's) or cosine (falls to 0 over the run; training.TrainingConfig).
    learning_rate_schedule: str = "constant"
    # Adam's L2 weight decay (the paper's 5e-4).
    weight_decay: float = 5e-4
    # Save the checkpoints every this many epochs (and after the last).
    checkpoint_every: int = 5
    # gan only: the distance losses on (false: the vanilla cGAN of the ablation).
    distance_losses: bool = True
    # gan only: what the distance losses compare with: paired (the paper's), nearest or chamfer (default).
    distance_target: str = "chamfer"
    # gan only: latents per BPS row per step; null: 4 for chamfer, else 1.
    latent_samples: typing.Optional[int] = None
    # gan only: positives per item for the nearest / chamfer targets.
    positives_per_item: int = 16
    # gan and vae: items per view and epoch, each with its own positive grasp.
    samples_per_view: int = 1
    # evaluator only: share (0-1) of the hard negatives made by pushing a lifted grasp into the object.
    approach_negatives: float = 0.0
    # evaluator only: a proposal dataset (`dexdrake datagen --proposals`, a directory relative to where the
    # command runs; several separated by commas) whose executed proposals of `split`'s objects join the
    # mix; null: none.
    proposals: typing.Optional[str] = None
    # evaluator only: the share (0-1, exclusive) of every epoch's items that are proposals (with `proposals`).
    proposal_share: float = 0.3
    # evaluator only: it reads each grasp's 12 joints (its preshape) beside the pose
    # (networks.EvaluatorConfig.joint_inputs); false: the paper's cat[bps, R, t].
    reads_joints: bool = False
    # Pair each view with the grasps of every resting pose of its object (false: only its own pose's).
    mix_poses: bool = False
    # gan and vae: the generator's normalisation layers, "batch" (the paper's) or "layer" (per sample;
    # networks.GeneratorConfig.normalization).
    normalization: str = "batch"
    # gan only: grasp slots of a set generator (networks.GeneratorConfig.slots); 0: the paper's generator,
    # z-conditioned. With slots, positives_per_item must be <= slots (all of a view's lifted grasps when it
    # is at least the largest object-pose group) and latent_samples is how many slots per view the
    # discriminator sees.
    slots: int = 0
    # gan only: weight of the adversarial term in the generator's loss (the paper's 1).
    adversarial_weight: float = 1.0
    # vae only: weight of the KL term (the paper's 5e-3).
    kl_weight: float = 5e-3
    # vae only: epochs over which the KL weight rises from 0 to its value (0: constant; KL annealing).
    kl_warmup_epochs: int = 0
    # Residual block hidden width.
    hidden_width: int = 256
    # Residual block output width.
    block_width: int = 512
    # Torch CPU threads for the run; null: torch's own.
    threads: typing.Optional[int] = None
    # `train all`: which saved checkpoint goes into the model folder: "last", or "lowest:METRIC" (the saved
    # snapshot with the lowest value of that metrics.csv column, e.g. lowest:loss_distance).
    keep: str = "last"
    # `train all`: store the model folder's weights as float16 (half the size; loaded back as float32).
    store_half: bool = False

    def resolved(self) -> "TrainingRecipe":
        """The same recipe with the model's defaults filled in where it says null."""
        epochs, batch_size = MODEL_DEFAULTS[self.model]
        return dc.replace(self, epochs=epochs if self.epochs is None else self.epochs,
                          batch_size=batch_size if self.batch_size is None else self.batch_size)

    def to_dict(self) -> dict:
        return dc.asdict(self)


# Fields that only one trainer reads, with the trainers that read them and the command-line flag.
_ONLY_FOR = {
    "distance_losses": (("gan",), "--no-distance-losses"),
    "distance_target": (("gan",), "--distance-target"),
    "latent_samples": (("gan",), "--latent-samples"),
    "samples_per_view": (("gan", "vae"), "--samples-per-view"),
    "normalization": (("gan", "vae"), "the recipe key normalization"),
    "kl_warmup_epochs": (("vae",), "the recipe key kl_warmup_epochs"),
    "kl_weight": (("vae",), "the recipe key kl_weight"),
    "adversarial_weight": (("gan",), "the recipe key adversarial_weight"),
    "slots": (("gan",), "the recipe key slots"),
    "approach_negatives": (("evaluator",), "--approach-negatives"),
    "proposals": (("evaluator",), "--proposals"),
    "proposal_share": (("evaluator",), "--proposal-share"),
    "reads_joints": (("evaluator",), "--reads-joints"),
}


def check_recipe(recipe: TrainingRecipe, where: str = "recipe") -> None:
    """Ranges and cross-field rules; `DexdrakeError` naming the key (and its command-line flag)."""
    if recipe.model not in MODELS:
        raise DexdrakeError(f"{where}: model must be one of {', '.join(MODELS)}, got {recipe.model!r}")
    positive = ("epochs", "checkpoint_every", "positives_per_item", "samples_per_view", "hidden_width",
                "block_width", "latent_samples", "threads")
    for key in positive:
        value = getattr(recipe, key)
        if value is not None and value < 1:
            raise DexdrakeError(f"{where}: {key} must be >= 1, got {value}")
    if not (math.isfinite(recipe.adversarial_weight) and recipe.adversarial_weight >= 0):
        raise DexdrakeError(f"{where}: adversarial_weight must be a finite number >= 0, got {recipe.adversarial_weight}")
    if recipe.kl_warmup_epochs < 0:
        raise DexdrakeError(f"{where}: kl_warmup_epochs must be >= 0, got {recipe.kl_warmup_epochs}")
    if recipe.learning_rate_schedule not in LEARNING_RATE_SCHEDULES:
        raise DexdrakeError(f"{where}: learning_rate_schedule must be one of {', '.join(LEARNING_RATE_SCHEDULES)}, "
                            f"got {recipe.learning_rate_schedule!r}")
    if not (math.isfinite(recipe.weight_decay) and recipe.weight_decay >= 0):
        raise DexdrakeError(f"{where}: weight_decay must be a finite number >= 0, got {recipe.weight_decay}")
    if not (math.isfinite(recipe.kl_weight) and recipe.kl_weight >= 0):
        raise DexdrakeError(f"{where}: kl_weight must be a finite number >= 0, got {recipe.kl_weight}")
    if recipe.slots < 0:
        raise DexdrakeError(f"{where}: slots must be >= 0 (0: the paper's z-conditioned generator), got {recipe.slots}")
    if recipe.slots and recipe.positives_per_item > recipe.slots:
        raise DexdrakeError(f"{where}: positives_per_item ({recipe.positives_per_item}) must be <= slots ({recipe.slots}): "
                            "each positive of an item is assigned its own slot")
    if recipe.slots and not recipe.distance_losses:
        raise DexdrakeError(f"{where}: a set generator (slots {recipe.slots}) learns from its assignment; it needs "
                            "distance_losses (drop --no-distance-losses or set slots: 0)")
    if recipe.batch_size is not None and recipe.batch_size < 2:
        raise DexdrakeError(f"{where}: batch_size must be >= 2 (batch norm), got {recipe.batch_size}")
    if not 0 <= recipe.seed <= MAX_SEED:
        raise DexdrakeError(f"{where}: seed must be in [0, {MAX_SEED}], got {recipe.seed}")
    if not (math.isfinite(recipe.learning_rate) and recipe.learning_rate > 0):
        raise DexdrakeError(f"{where}: learning_rate must be a finite number > 0, got {recipe.learning_rate}")
    if not 0.0 <= recipe.approach_negatives <= 1.0:
        raise DexdrakeError(f"{where}: approach_negatives must be a fraction in [0, 1], got {recipe.approach_negatives}")
    if not 0.0 < recipe.proposal_share < 1.0:
        raise DexdrakeError(f"{where}: proposal_share must be a fraction in (0, 1), got {recipe.proposal_share}")
    if recipe.proposals is not None and not recipe.proposals.strip():
        raise DexdrakeError(f"{where}: proposals must be a proposal dataset directory or null, got an empty string")
    if not (recipe.keep == "last" or (recipe.keep.startswith("lowest:") and len(recipe.keep) > len("lowest:"))):
        raise DexdrakeError(f"{where}: keep must be 'last' or 'lowest:METRIC' (a metrics.csv column), got {recipe.keep!r}")
    if recipe.normalization not in NORMALIZATIONS:
        raise DexdrakeError(f"{where}: normalization must be one of {', '.join(NORMALIZATIONS)}, "
                            f"got {recipe.normalization!r}")
    if recipe.distance_target not in DISTANCE_TARGETS:
        raise DexdrakeError(f"{where}: distance_target must be one of {', '.join(DISTANCE_TARGETS)}, "
                            f"got {recipe.distance_target!r}")
    defaults = TrainingRecipe()
    for key, (models, flag) in _ONLY_FOR.items():
        if recipe.model not in models and getattr(recipe, key) != getattr(defaults, key):
            applies = " and ".join(f"`train {m}`" for m in models)
            raise DexdrakeError(f"{flag} applies to {applies} only ({where}: {key})")


def load_recipe(model: str, *, filename=None, name: str | None = None, text: str | None = None,
                overrides: dict | None = None) -> TrainingRecipe:
    """The resolved recipe for training ``model``: defaults, then the file's recipe, ``text``, ``overrides``.

    name: which named recipe of the file; None takes the file itself when its keys are recipe fields,
    else its recipe whose ``model`` is ``model`` (an error unless exactly one is).
    """
    if model not in MODELS:
        raise DexdrakeError(f"unknown model {model!r}; use one of {', '.join(MODELS)}")
    values: dict = {"model": model}
    if filename is not None:
        path = Path(filename)
        data = _read(_file_text(path), f"recipe file {path}")
        body, where = _pick(data, model, name, path)
        values.update(_checked(body, where))
    elif name is not None:
        raise DexdrakeError("--config_name needs --config FILE")
    if text:
        values.update(_checked(_read(text, "--config_text") or {}, "--config_text"))
    values.update({key: value for key, value in (overrides or {}).items() if value is not None})
    if values["model"] != model:
        raise DexdrakeError(f"the recipe trains a {values['model']!r} model, but `train {model}` was asked for; "
                            "pick the matching --config_name or command")
    recipe = TrainingRecipe(**values)
    check_recipe(recipe)
    return recipe.resolved()


def recipe_names(filename) -> list[str]:
    """The recipe names of a file of named recipes; [] when the file is one recipe."""
    data = _read(_file_text(Path(filename)), f"recipe file {filename}")
    return [] if _is_single(data) else list(data)


def _file_text(path: Path) -> str | None:
    """The file's text; None when there is no such file (`_read` names it)."""
    return path.read_text() if path.is_file() else None


def _read(text: str | None, where: str):
    import yaml  # here: `dexdrake --help` imports this module for the model names

    if text is None:
        raise DexdrakeError(f"{where} does not exist; pass an existing YAML file")
    try:
        data = yaml.safe_load(text)  # safe: Python-object tags are refused, never run
    except yaml.YAMLError as error:
        raise DexdrakeError(f"{where} is not valid YAML: {' '.join(str(error).split())}") from None
    if data is not None and not isinstance(data, dict):
        raise DexdrakeError(f"{where} must be a YAML mapping of recipe keys, got {type(data).__name__}")
    return data or {}


def _fields() -> dict[str, object]:
    hints = typing.get_type_hints(TrainingRecipe)
    return {field.name: hints[field.name] for field in dc.fields(TrainingRecipe)}


def _is_single(data: dict) -> bool:
    fields = _fields()
    return any(key in fields for key in data) or not all(isinstance(v, dict) for v in data.values())


def _pick(data: dict, model: str, name: str | None, path: Path) -> tuple[dict, str]:
    if name is not None:
        if _is_single(data) or name not in data:
            names = ", ".join(map(str, data)) if not _is_single(data) else "none: it is one recipe"
            raise DexdrakeError(f"{path}: no recipe named '{name}' (the file has: {names})")
        return data[name], f"{path} recipe '{name}'"
    if _is_single(data):
        return data, str(path)
    matching = [key for key, body in data.items() if body.get("model", "gan") == model]
    if len(matching) != 1:
        raise DexdrakeError(f"{path} holds recipes {', '.join(map(str, data))}; {len(matching)} of them train a "
                            f"{model!r} model: pick one with --config_name NAME")
    return data[matching[0]], f"{path} recipe '{matching[0]}'"


def _checked(data: dict, where: str) -> dict:
    """The keys and scalar types of ``data`` against `TrainingRecipe`; `DexdrakeError` naming the key."""
    fields = _fields()
    out = {}
    for key, value in data.items():
        if key not in fields:
            close = difflib.get_close_matches(str(key), list(fields), n=1)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise DexdrakeError(f"{where}: unknown key '{key}' ({hint}valid keys: {', '.join(fields)})")
        schema = fields[key]
        options = [a for a in typing.get_args(schema) if a is not type(None)] or [schema]
        kind = options[0]
        if value is None and type(None) in typing.get_args(schema):
            out[key] = None
            continue
        if kind is float and isinstance(value, str):
            try:
                value = float(value)  # YAML 1.1 reads 5e-4 (no dot) as a string
            except ValueError:
                pass
        ok = (isinstance(value, bool) if kind is bool else
              isinstance(value, int) and not isinstance(value, bool) if kind is int else
              isinstance(value, (int, float)) and not isinstance(value, bool) if kind is float else
              isinstance(value, str))
        if not ok:
            expected = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}[kind]
            raise DexdrakeError(f"{where}: '{key}' must be {expected}, got {value!r}")
        out[key] = float(value) if kind is float else value
    return out
