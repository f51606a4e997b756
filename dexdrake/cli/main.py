"""`dexdrake` console script: one sub-command per module in dexdrake/cli/.

Each command module defines ``register(subparsers)``, which adds its parser and sets ``handler`` to a
function ``(args) -> int``. Command modules import heavy libraries (pydrake, torch) inside their
handlers, so ``dexdrake --help`` stays fast.

Bad input ends with one line on stderr, ``dexdrake COMMAND: error: ...`` naming the problem, and exit
status 2: a value argparse rejects (the types in `dexdrake.cli.arguments`), a `DexdrakeError` from the
library, or a request too large for this machine's memory. Warnings are one line each too
(``dexdrake COMMAND: warning: ...``), on stderr; with ``--json`` whatever C/C++ libraries print to
stdout (Open3D's warnings) goes to stderr as well, so stdout holds the JSON document only.

SIGINT (Ctrl-C) and SIGTERM (`kill`) stop a command as a KeyboardInterrupt raised where it is, so its
cleanup runs (a datagen run writes its summary, Dask clusters close, temporary files go): exit status
130 and 143, with one line naming the signal. SIGINT is restored even where the process inherited it
ignored (a background job of a non-interactive shell, as `nohup ... &` starts it).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import threading
import warnings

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
    "sim_hardware",
)


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (the usage is one `--help` away); sub-parsers inherit it."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}; see `{self.prog} --help`\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="dexdrake",
        description="Learned dexterous grasping (DexGANGrasp) with a Kuka iiwa and a Robotiq 3F hand in Drake.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        # Every listed command must import: a renamed or missing module is a bug to see, not a command
        # that silently vanishes from `--help`.
        importlib.import_module(f"dexdrake.cli.{name}").register(subparsers)
    return parser


def _one_line_warnings(command: str):
    def show(message, category, filename, lineno, file=None, line=None):
        text = " ".join(str(message).split())
        print(f"dexdrake {command}: warning: {text}", file=sys.stderr if file is None else file)

    return show


@contextlib.contextmanager
def _stdout_reserved_for_json(enabled: bool):
    """While a --json command runs, file descriptor 1 points at stderr (where C/C++ libraries that print to
    stdout, like Open3D, then write) and Python's sys.stdout writes to the real stdout. Only when
    sys.stdout is file descriptor 1 (not under a test's capture)."""
    try:
        active = enabled and sys.stdout.fileno() == 1
    except (AttributeError, OSError, ValueError):  # a capture object without a file descriptor
        active = False
    if not active:
        yield
        return
    sys.stdout.flush()
    original, saved = sys.stdout, os.dup(1)
    os.dup2(sys.stderr.fileno(), 1)
    sys.stdout = os.fdopen(saved, "w", encoding=original.encoding or "utf-8", errors=original.errors)
    try:
        yield
    finally:
        with contextlib.suppress(Exception):  # C stdio buffers hold what was printed to fd 1: to stderr now
            import ctypes

            ctypes.CDLL(None).fflush(None)
        with contextlib.suppress(BrokenPipeError):
            sys.stdout.flush()
        os.dup2(saved, 1)
        with contextlib.suppress(BrokenPipeError, OSError):
            sys.stdout.close()
        sys.stdout = original


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C's KeyboardInterrupt, so whatever handles an interrupt
    (writing a summary, closing a cluster) handles it too."""


def _raise_terminated(signum, frame):
    raise Terminated()


@contextlib.contextmanager
def _signals_stop_the_command():
    """While a command runs, SIGINT raises KeyboardInterrupt and SIGTERM raises `Terminated`; the previous
    handlers come back afterwards. Only in the main thread (the only one Python delivers signals to)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler if handler is not None else signal.SIG_DFL)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "handler", None) is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        with (warnings.catch_warnings(), _signals_stop_the_command(),
              _stdout_reserved_for_json(bool(getattr(args, "json", False)))):
            warnings.showwarning = _one_line_warnings(args.command)
            return int(args.handler(args) or 0)
    except DexdrakeError as error:
        print(f"dexdrake {args.command}: error: {' '.join(str(error).split())}", file=sys.stderr)
        return 2
    except MemoryError:
        # The arguments asked for more than this machine holds (the commands bound what they can).
        print(f"dexdrake {args.command}: error: out of memory; ask for less (a smaller --n, --batch or "
              "--batch-size)", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader went away (`dexdrake objects --json | head`): not an error of ours.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Terminated:
        print(f"dexdrake {args.command}: terminated (SIGTERM)", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print(f"dexdrake {args.command}: interrupted", file=sys.stderr)
        return 128 + signal.SIGINT


if __name__ == "__main__":
    sys.exit(main())
