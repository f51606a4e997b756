"""`dexdrake` console script: one sub-command per module in dexdrake/cli/.

Each command module defines ``register(subparsers)``, which adds its parser and sets ``handler`` to a
function ``(args) -> int``. Command modules import heavy libraries (pydrake, torch) inside their
handlers, so ``dexdrake --help`` stays fast. A `DexdrakeError` becomes one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from dexdrake.errors import DexdrakeError

# OpenMP threads (torch's) that busy-wait 300,000 spins after each parallel region take the cores from
# open3d's neighbour search and the simulator between torch calls; a short spin keeps torch's latency and
# frees the cores (measured: `dexdrake bench inference` 16.3 -> 15.0 ms). libgomp reads it once, when torch
# loads, so it is set here, before any command imports torch; a value in the environment wins.
os.environ.setdefault("GOMP_SPINCOUNT", "20000")

# The command-line surface of DESIGN.md, in the order `--help` lists it.
COMMAND_MODULES = (
    "run",
    "objects",
    "trial",
    "datagen",
    "train",
    "generate",
    "evaluate",
    "metrics",
    "bench",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dexdrake",
        description="Learned dexterous grasping (DexGANGrasp) with a Kuka iiwa and a Robotiq 3F hand in Drake.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"dexdrake.cli.{name}")
        except ModuleNotFoundError as error:
            if error.name == f"dexdrake.cli.{name}":
                continue  # command not built yet
            raise
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "handler", None) is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.handler(args) or 0)
    except DexdrakeError as error:
        print(f"dexdrake {args.command}: error: {error}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader went away (`dexdrake objects --json | head`): not an error of ours.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print(f"dexdrake {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
