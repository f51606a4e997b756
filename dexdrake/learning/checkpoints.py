"""Checkpoints: a directory with ``weights.pt`` (a plain ``state_dict``) and ``config.yaml`` (the architecture).

Layout of a checkpoint directory::

    config.yaml   kind: generator | discriminator | evaluator | ffhnet
                  format_version: 1
                  config: {the config dataclass's fields}       (FFHNet nests its generator's)
                  metadata: {free-form: epoch, dataset, metrics, ...}
    weights.pt    torch.save(state_dict), float32 or float16 tensors only

Loading uses ``torch.load(weights_only=True)`` (no pickled code) and rebuilds the network from the typed
config, so a checkpoint of the wrong kind, unknown config keys, a missing file or a state dict that does
not fit the architecture give a `DexdrakeError` that names the problem.
"""

from __future__ import annotations

import dataclasses as dc
import os
from pathlib import Path

import torch
import yaml
from torch import nn

from dexdrake.errors import DexdrakeError
from dexdrake.learning import networks
from dexdrake.paths import pretrained_dir, resolve_package_uri

FORMAT_VERSION = 1
WEIGHTS_FILE = "weights.pt"
CONFIG_FILE = "config.yaml"

# kind -> (network class, config class); the one place a kind string maps to code.
KINDS: dict[str, tuple[type[nn.Module], type]] = {
    "generator": (networks.DexGenerator, networks.GeneratorConfig),
    "discriminator": (networks.DexDiscriminator, networks.DiscriminatorConfig),
    "evaluator": (networks.DexEvaluator, networks.EvaluatorConfig),
    "ffhnet": (networks.FFHGenerator, networks.FFHNetConfig),
}


class CheckpointError(DexdrakeError):
    """A checkpoint directory that is missing, incomplete, of the wrong kind or does not fit its architecture."""


def kind_of(network: nn.Module) -> str:
    """The checkpoint kind string of a network instance."""
    for kind, (network_class, _) in KINDS.items():
        if type(network) is network_class:
            return kind
    raise TypeError(f"cannot checkpoint a {type(network).__name__}; expected one of {sorted(KINDS)}")


# Config fields added after checkpoints were first written, left out of config.yaml while they hold these
# defaults: a checkpoint saved again keeps its bytes (and so its fingerprint, which a proposal dataset's plan
# records: dexdrake.datagen.proposals.model_fingerprint).
LATER_FIELD_DEFAULTS = {"fill_slots": False, "joint_inputs": 0}


def _config_to_dict(config) -> dict:
    def without_later_defaults(values: dict) -> dict:
        return {key: without_later_defaults(value) if isinstance(value, dict) else value
                for key, value in values.items()
                if not (key in LATER_FIELD_DEFAULTS and value == LATER_FIELD_DEFAULTS[key])}

    return without_later_defaults(dc.asdict(config))


def _config_from_dict(kind: str, data, source: Path):
    config_class = KINDS[kind][1]
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise CheckpointError(f"{source}: 'config' must be a mapping of architecture fields")
    known = {field.name for field in dc.fields(config_class)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise CheckpointError(
            f"{source}: unknown {kind} config key(s) {unknown}; known keys are {sorted(known)}"
        )
    data = dict(data)
    if config_class is networks.FFHNetConfig and "generator" in data:
        generator = data["generator"] or {}
        generator_known = {field.name for field in dc.fields(networks.GeneratorConfig)}
        generator_unknown = sorted(set(generator) - generator_known)
        if generator_unknown:
            raise CheckpointError(f"{source}: unknown generator config key(s) {generator_unknown}")
        data["generator"] = networks.GeneratorConfig(**generator)
    try:
        return config_class(**data)
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{source}: invalid {kind} config: {error}") from None


def save(directory, network: nn.Module, metadata: dict | None = None, half: bool = False) -> Path:
    """Write `network` to checkpoint `directory` (created if needed); returns the directory.

    half: store floating-point weights as float16 (half the size; loaded back as float32).
    metadata: free-form YAML-serialisable values (epoch, dataset name, metrics) kept in config.yaml.
    """
    directory = Path(directory)
    kind = kind_of(network)
    directory.mkdir(parents=True, exist_ok=True)
    state = {}
    for name, tensor in network.state_dict().items():
        tensor = tensor.detach().cpu()
        if half and tensor.is_floating_point():
            tensor = tensor.half()
        state[name] = tensor.clone().contiguous()
    document = {
        "kind": kind,
        "format_version": FORMAT_VERSION,
        "config": _config_to_dict(network.config),
        "metadata": dict(metadata or {}),
    }
    # Each file is written beside its final name and moved there: an interrupted save leaves the earlier
    # checkpoint, never a half-written one.
    temporary = directory / f".{WEIGHTS_FILE}.tmp"
    torch.save(state, temporary)
    os.replace(temporary, directory / WEIGHTS_FILE)
    _write_config(directory, document)
    return directory


def _write_config(directory: Path, document: dict) -> None:
    """config.yaml of checkpoint `directory`, written beside its final name and moved there."""
    temporary = directory / f".{CONFIG_FILE}.tmp"
    with open(temporary, "w", encoding="utf-8") as stream:
        yaml.safe_dump(document, stream, sort_keys=False)
    os.replace(temporary, directory / CONFIG_FILE)


def checkpoint_folder(model, kinds: str | tuple[str, ...]) -> Path:
    """The checkpoint that `model` names: a checkpoint folder (with config.yaml), a model folder holding one
    of ``kinds``/ (as `dexdrake train all` writes; tried in order), a ``pretrained://NAME`` URI, or None /
    "pretrained" (the shipped model's). CheckpointError when there is none."""
    kinds = (kinds,) if isinstance(kinds, str) else tuple(kinds)
    directory = pretrained_dir() if model is None or str(model) == "pretrained" else resolve_package_uri(str(model))
    if (directory / CONFIG_FILE).is_file():
        return directory
    for kind in kinds:
        if (directory / kind / CONFIG_FILE).is_file():
            return directory / kind
    folders = " or ".join(f"{kind}/" for kind in kinds)
    raise CheckpointError(f"no {' or '.join(kinds)} checkpoint in {directory}; pass a checkpoint folder or a model "
                          f"folder with {folders}")


def set_fill_slots(directory, fill: bool = True) -> bool:
    """Set `networks.GeneratorConfig.fill_slots` (the order of a set generator's samples past its existing
    slots) in the config.yaml of the generator checkpoint `directory`; its weights stay as they are.
    -> whether the file changed. The same input gives the same bytes (a fingerprint of the folder
    changes once, not on every call)."""
    kind, config, _ = read_config(directory)
    if kind != "generator" or not getattr(config, "slots", 0):
        raise CheckpointError(f"{directory} is not a set generator checkpoint (kind {kind}, slots "
                              f"{getattr(config, 'slots', 0)}); fill_slots orders a set generator's samples")
    if bool(config.fill_slots) == bool(fill):
        return False
    path = Path(directory) / CONFIG_FILE
    with open(path, encoding="utf-8") as stream:
        document = yaml.safe_load(stream)
    document["config"]["fill_slots"] = bool(fill)
    document["config"] = _config_to_dict(_config_from_dict(kind, document["config"], path))
    _write_config(Path(directory), document)
    return True


# metadata["source"] of a generator checkpoint holding an FFHNet cVAE's decoder (`save_decoder`).
FFHNET_DECODER_SOURCE = "ffhnet-decoder"


def save_decoder(directory, ffhnet: nn.Module, metadata: dict | None = None, half: bool = False) -> Path:
    """Write only the decoder of an FFHGenerator (a DexGenerator; all inference needs, half the size)
    as a "generator" checkpoint marked as FFHNet's; `load(directory, "ffhnet")` accepts it."""
    meta = {**(ffhnet.checkpoint_metadata if hasattr(ffhnet, "checkpoint_metadata") else {}), **(metadata or {})}
    meta["source"] = FFHNET_DECODER_SOURCE
    return save(directory, ffhnet.decoder, metadata=meta, half=half)


def read_config(directory) -> tuple[str, object, dict]:
    """(kind, config dataclass, metadata) of a checkpoint directory, without loading weights."""
    directory = Path(directory)
    if not directory.is_dir():
        raise CheckpointError(f"checkpoint directory {directory} does not exist; train a model or pass another path")
    config_path = directory / CONFIG_FILE
    if not config_path.is_file():
        raise CheckpointError(f"{config_path} is missing; a checkpoint directory needs {CONFIG_FILE} and {WEIGHTS_FILE}")
    try:
        with open(config_path, encoding="utf-8") as stream:
            document = yaml.safe_load(stream)
    except yaml.YAMLError as error:
        raise CheckpointError(f"{config_path} is not valid YAML: {error}") from None
    if not isinstance(document, dict) or "kind" not in document:
        raise CheckpointError(f"{config_path} has no 'kind' key; it is not a dexdrake checkpoint")
    kind = document["kind"]
    if kind not in KINDS:
        raise CheckpointError(f"{config_path}: unknown kind {kind!r}; expected one of {sorted(KINDS)}")
    version = document.get("format_version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        raise CheckpointError(f"{config_path}: format_version {version} is not supported (expected {FORMAT_VERSION})")
    config = _config_from_dict(kind, document.get("config"), config_path)
    return kind, config, dict(document.get("metadata") or {})


def load(directory, expected_kind: str | None = None, device: str | torch.device = "cpu") -> nn.Module:
    """The network stored in checkpoint `directory`, on `device`, in eval mode, float32.

    expected_kind: when given ("generator", "discriminator", "evaluator", "ffhnet"), a checkpoint of
    another kind is an error, except that "ffhnet" also accepts an FFHNet decoder saved by
    `save_decoder` (returned as its DexGenerator).
    """
    directory = Path(directory)
    if expected_kind is not None and expected_kind not in KINDS:
        raise ValueError(f"unknown expected_kind {expected_kind!r}; expected one of {sorted(KINDS)}")
    kind, config, metadata = read_config(directory)
    decoder_only = kind == "generator" and metadata.get("source") == FFHNET_DECODER_SOURCE
    if expected_kind is not None and kind != expected_kind and not (expected_kind == "ffhnet" and decoder_only):
        raise CheckpointError(f"{directory} holds a {kind} checkpoint, but a {expected_kind} was expected")
    weights_path = directory / WEIGHTS_FILE
    if not weights_path.is_file():
        raise CheckpointError(f"{weights_path} is missing; the checkpoint is incomplete (re-save or re-train)")
    try:
        state = torch.load(weights_path, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - corrupt or non-tensor file
        raise CheckpointError(f"{weights_path} cannot be read as a state dict: {error}") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{weights_path} does not hold a state dict")
    bad = [name for name, tensor in state.items()
           if isinstance(tensor, torch.Tensor) and tensor.is_floating_point() and not bool(torch.isfinite(tensor).all())]
    if bad:
        raise CheckpointError(f"{weights_path} holds NaN or inf values ({len(bad)} tensors, e.g. {bad[0]}); "
                              "the run diverged or the file is damaged: use an earlier checkpoint or re-train")
    network_class = KINDS[kind][0]
    network = network_class(config)
    state = {name: (t.float() if isinstance(t, torch.Tensor) and t.is_floating_point() else t) for name, t in state.items()}
    try:
        network.load_state_dict(state, strict=True)
    except RuntimeError as error:
        summary = " ".join(str(error).split())
        if len(summary) > 400:
            summary = summary[:400] + "..."
        raise CheckpointError(
            f"{weights_path} does not fit the {kind} architecture in {CONFIG_FILE} ({summary}); "
            "the weights and config.yaml come from different networks"
        ) from None
    network.checkpoint_metadata = metadata
    return network.to(device).eval()
