"""One `dexdrake datagen` at a time per output directory.

Two runs on the same ``--out`` would plan, generate and write the same shards twice (each write is
atomic, so nothing would be corrupted, but the work would be done twice and the summaries would race).
`exclusive_run` holds an advisory lock (flock) on the directory itself for the whole run: a second run
fails at once with a message, and the lock goes with the process, so a killed run never leaves one.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path

from dexdrake.errors import DexdrakeError


@contextlib.contextmanager
def exclusive_run(directory, command: str = "dexdrake datagen"):
    """Hold the run lock of ``directory`` (created when missing) while the block runs; raises
    `DexdrakeError` when another process holds it. ``command`` names the runs that share it in the
    message (`dexdrake evaluate --report DIR` takes the same lock on DIR)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    descriptor = os.open(directory, os.O_RDONLY)
    try:
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DexdrakeError(f"another {command} is running on {directory}; wait for it to finish "
                                "(or stop it), then run this command again to resume") from None
        yield directory
    finally:
        os.close(descriptor)
