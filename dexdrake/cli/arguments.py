"""Argument types and output checks shared by the commands: bad values stop at the command line.

Each type is an argparse ``type=`` callable: it returns the parsed value or raises
``argparse.ArgumentTypeError``, which `dexdrake.cli.main` prints as one line naming the option
(``dexdrake generate: error: argument --n: ...``) with exit status 2, before any work starts.

The output checks (`check_output_dir`, `check_output_file`) run before a command does its work, so a
path that cannot be written fails in the first second, not after an hour of evaluation or training.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from pathlib import Path

from dexdrake.errors import DexdrakeError

# Seeds are unsigned 32-bit integers everywhere (numpy, torch and Drake's RandomGenerator all take
# them); a wider range would make s and s + 2**32 the same run.
MAX_SEED = 2**32 - 1


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def int_range(low: int | None = None, high: int | None = None):
    """An integer type with ``low <= value <= high`` (either bound may be None)."""

    def parse(text: str) -> int:
        value = _integer(text)
        if (low is not None and value < low) or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be {_range_text(low, high)}, got {value}")
        return value

    parse.__name__ = "integer"  # argparse names the type in its own messages
    return parse


def float_range(low: float | None = None, high: float | None = None, *, low_open: bool = False):
    """A finite float type with ``low <= value <= high`` (``low < value`` when ``low_open``)."""

    def parse(text: str) -> float:
        value = _number(text)
        below = low is not None and (value <= low if low_open else value < low)
        if below or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be {_range_text(low, high, low_open)}, got {text}")
        return value

    parse.__name__ = "number"
    return parse


def _range_text(low, high, low_open: bool = False) -> str:
    def show(value) -> str:
        return str(value) if isinstance(value, int) else f"{value:g}"

    if low is not None and high is not None:
        return f"in {'(' if low_open else '['}{show(low)}, {show(high)}]"
    if low is not None:
        return f"{'>' if low_open else '>='} {show(low)}"
    return f"<= {show(high)}"


positive_int = int_range(1)
nonnegative_int = int_range(0)
# A seed: an integer in [0, 2**32 - 1]; same seed, same result.
seed = int_range(0, MAX_SEED)
seed.__name__ = "seed"
positive_float = float_range(0.0, low_open=True)
# A probability or a fraction, in [0, 1].
fraction = float_range(0.0, 1.0)


_DEVICE = re.compile(r"^(cpu|cuda|mps|xpu)(:\d+)?$")


def add_scenario_arguments(parser) -> None:
    """The scenario selection every scenario command takes: SCENARIO file, --scenario_name, --scenario_text."""
    parser.add_argument("scenario", nargs="?", default=None,
                        help="scenario YAML file (default: the shipped scenarios/default.yaml)")
    parser.add_argument("--scenario_name", default=None,
                        help="which named scenario of the file (default: 'Default' for the shipped file, else the first)")
    parser.add_argument("--scenario_text", default=None,
                        help="YAML overrides applied last, e.g. '{random_seed: 3, simulation_duration: 5}'")


def device(text: str) -> str:
    """A torch device name: cpu, cuda, cuda:N (mps, xpu); whether it exists is checked when it is used."""
    if not _DEVICE.match(text):
        raise argparse.ArgumentTypeError(f"unknown torch device {text!r}; use cpu, cuda or cuda:N")
    return text


def model_path(text: str) -> str:
    """A model or checkpoint folder: a path, or ``pretrained://`` (the shipped model) /
    ``pretrained://NAME`` (one of its checkpoints), as scenarios name them; whether it holds a model is
    checked when it is loaded."""
    from dexdrake.paths import resolve_package_uri

    return str(resolve_package_uri(text))


def check_device(name: str) -> None:
    """`DexdrakeError` unless the torch device ``name`` exists here (imports torch; call it in a handler)."""
    import torch  # noqa: PLC0415

    kind, _, index = name.partition(":")
    if kind == "cuda":
        if not torch.cuda.is_available():
            raise DexdrakeError(f"--device {name}: CUDA is not available here; use --device cpu")
        if index and int(index) >= torch.cuda.device_count():
            raise DexdrakeError(f"--device {name}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    elif kind != "cpu":
        backend = getattr(torch.backends, kind, None)
        if backend is None or not backend.is_available():
            raise DexdrakeError(f"--device {name}: not available here; use --device cpu")


def check_output_dir(path, *, what: str, force: bool = False, allow_existing: bool = False) -> Path:
    """Checks, before any work, that ``path`` can become an output directory.

    It must not be a file, its nearest existing ancestor must be a writable directory, and (unless
    ``force`` or ``allow_existing``) an existing non-empty directory is refused so an earlier run is not
    overwritten. Returns ``path`` as a Path; nothing is created.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise DexdrakeError(f"{what} {path} is a file, not a directory; pass a directory path")
    if path.is_dir():
        if not force and not allow_existing and any(path.iterdir()):
            raise DexdrakeError(f"{what} {path} already holds files (an earlier run?); pass another directory, "
                                "or --force to overwrite them")
        _check_writable(path, what, path)
        return path
    _check_writable(_existing_ancestor(path, what), what, path)
    return path


def check_output_file(path, *, what: str) -> Path:
    """Checks, before any work, that the file ``path`` can be written (not a directory, writable folder)."""
    path = Path(path)
    if path.is_dir():
        raise DexdrakeError(f"{what} {path} is a directory; pass a file path")
    if path.exists():
        if not os.access(path, os.W_OK):
            raise DexdrakeError(f"{what} {path} is not writable; pass another path")
        return path
    _check_writable(_existing_ancestor(path.parent, what), what, path)
    return path


def _existing_ancestor(path: Path, what: str) -> Path:
    for ancestor in (path, *path.absolute().parents):
        if ancestor.exists():
            if not ancestor.is_dir():
                raise DexdrakeError(f"{what} {path}: {ancestor} is a file, not a directory; pass another path")
            return ancestor
    return Path(path.absolute().anchor)


def _check_writable(directory: Path, what: str, path: Path) -> None:
    if not os.access(directory, os.W_OK | os.X_OK):
        raise DexdrakeError(f"{what} {path}: cannot write in {directory} (permission denied); pass another path")
