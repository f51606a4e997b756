"""The object library: named training and test objects, and `get_object` for names or files.

Training objects are seeded variants of the procedural families (``hammer_00``, ``mug_03``,
``box_05``, ...): variant k of family F is drawn from ``numpy.random.default_rng(crc32("F_kk"))``, so
every run builds the same objects. Test objects are the YCB stand-ins and held-out family variants of
`dexdrake.objects.ycb`. A string that is not a library name is taken as a file path (OBJ, STL, URDF,
SDF).
"""

from __future__ import annotations

import difflib
import functools
import zlib
from pathlib import Path

import numpy as np

from dexdrake.errors import DexdrakeError
from dexdrake.objects.families import TRAINING_FAMILIES
from dexdrake.objects.loaders import load_object_file
from dexdrake.objects.model import ObjectModel
from dexdrake.objects.ycb import TEST_OBJECTS

SPLITS = ("train", "test")


def _training_builders() -> dict:
    builders = {}
    for family, builder, count in TRAINING_FAMILIES:
        for index in range(count):
            name = f"{family}_{index:02d}"
            seed = zlib.crc32(name.encode())
            builders[name] = functools.partial(builder, name, "train", np.random.default_rng(seed))
    return builders


@functools.lru_cache(maxsize=1)
def _builders() -> dict[str, tuple[str, object]]:
    """name -> (split, zero-argument builder)."""
    table = {name: ("train", builder) for name, builder in _training_builders().items()}
    for name, builder in TEST_OBJECTS.items():
        if name in table:
            raise RuntimeError(f"object name {name!r} is in both splits")
        table[name] = ("test", builder)
    return table


@functools.lru_cache(maxsize=None)
def _build(name: str) -> ObjectModel:
    split, builder = _builders()[name]
    model = builder()
    if model.name != name or model.split != split:
        raise RuntimeError(f"library entry {name!r} built {model.name!r} ({model.split})")
    return model


def object_names(split: str | None = None) -> list[str]:
    """Library object names, training first, in a fixed order; ``split`` "train", "test" or None."""
    if split is not None and split not in SPLITS:
        raise DexdrakeError(f"unknown split {split!r}; use 'train' or 'test'")
    return [name for name, (s, _) in _builders().items() if split is None or s == split]


def list_objects(split: str | None = None) -> list[ObjectModel]:
    """The library's objects of one split ("train" or "test") or of both (None)."""
    return [_build(name) for name in object_names(split)]


def get_object(name_or_path: str, **options) -> ObjectModel:
    """A library object by name, or an object loaded from an OBJ/STL/URDF/SDF file.

    ``options`` apply to files only (see `dexdrake.objects.loaders.load_object_file`: ``density``
    kg/m³, ``scale``, ``mu_static``, ``mu_dynamic``, ``name``).
    """
    text = str(name_or_path)
    if text in _builders():
        if options:
            raise DexdrakeError(f"options {sorted(options)} apply to object files, not to library objects")
        return _build(text)
    path = Path(text).expanduser()
    looks_like_path = path.suffix != "" or "/" in text or "\\" in text
    if not looks_like_path:
        close = difflib.get_close_matches(text, list(_builders()), n=3, cutoff=0.5)
        hint = f"; did you mean {', '.join(close)}?" if close else "; `dexdrake objects` lists them"
        raise DexdrakeError(f"unknown object {text!r}: not a library name nor a file{hint}")

    return load_object_file(path, **options)
