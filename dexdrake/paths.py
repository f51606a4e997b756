"""Where the package's data lives, from a checkout or an installed wheel.

The SDF models are a ROS-style package named ``dexdrake`` (``models/sdf/package.xml``), so model files
refer to each other as ``package://dexdrake/<file>``. The folders are found through the installed
Python packages ``dexdrake.models`` and ``dexdrake.scenarios``, never through the working directory.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

PACKAGE_NAME = "dexdrake"


def models_dir() -> Path:
    """The folder that holds ``sdf/`` (robot, hand, table and object models)."""
    return Path(str(importlib.resources.files("dexdrake.models")))


def sdf_dir() -> Path:
    """The ROS package folder ``models/sdf`` (has ``package.xml``); ``package://dexdrake/`` maps here."""
    return models_dir() / "sdf"


def scenarios_dir() -> Path:
    """The folder of shipped scenario YAML files."""
    return Path(str(importlib.resources.files("dexdrake.scenarios")))


# ``pretrained://<name>`` names a checkpoint folder of the shipped model (``pretrained_dir() / name``:
# generator, discriminator, evaluator, ffhnet), in scenarios and wherever a checkpoint path is taken.
PRETRAINED_SCHEME = "pretrained://"


# The layout of a model folder (what `dexdrake train all --out DIR` writes and `--model DIR` reads): one
# checkpoint folder per network, named here once.
GENERATOR_SUBDIR = "generator"
DISCRIMINATOR_SUBDIR = "discriminator"
EVALUATOR_SUBDIR = "evaluator"
FFHNET_SUBDIR = "ffhnet"
# The vanilla cGAN of the paper's ablation: `dexdrake train gan --no-distance-losses --out DIR/cgan`.
CGAN_SUBDIR = "cgan/generator"


# The committed dataset splits, as paths relative to the repository root (docs/dataset.md): the training
# split the shipped model was trained on (its checkpoints' ``dataset``) and the test split its figures and
# tests use. Shipping a model trained on another split changes these two names and nothing else in code.
TRAINING_SPLIT = "datasets/sim_train_v3"
TEST_SPLIT = "datasets/sim_test_v3"


def pretrained_dir() -> Path:
    """The shipped model's folder, ``dexdrake/learning/pretrained`` (one checkpoint folder per network)."""
    return Path(str(importlib.resources.files("dexdrake.learning"))) / "pretrained"


def package_uri(relative_path: str) -> str:
    """``package://dexdrake/<relative_path>`` for a file inside ``models/sdf``."""
    return f"package://{PACKAGE_NAME}/{relative_path}"


def resolve_package_uri(uri: str) -> Path:
    """The file a ``package://dexdrake/...`` or ``pretrained://...`` URI names; other strings are taken as
    plain paths."""
    prefix = f"package://{PACKAGE_NAME}/"
    if uri.startswith(prefix):
        return sdf_dir() / uri[len(prefix):]
    if uri.startswith(PRETRAINED_SCHEME):
        return pretrained_dir() / uri[len(PRETRAINED_SCHEME):]
    return Path(uri)


def register_package(parser) -> None:
    """Make ``package://dexdrake/...`` resolvable for a pydrake ``Parser``.

    Takes the parser rather than importing pydrake here, so this module stays importable without Drake.
    """
    package_map = parser.package_map()
    if not package_map.Contains(PACKAGE_NAME):
        package_map.Add(PACKAGE_NAME, str(sdf_dir()))
