"""Hidden temporary files a crashed `dexdrake datagen` left behind, and their removal.

Every file datagen writes into its ``--out`` directory (shards, plan.json, the summary, the view cache)
is written as ``.<name>.<pid>.tmp`` by the process that runs the command, then moved into place with
``os.replace``; a run killed in between leaves that temporary file. `remove_stale_temporaries` deletes
the ones whose writing process is gone; a file whose process still runs on this machine (another run on
the same directory, or a reused pid) is left alone.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from dexdrake.learning.dataset import VIEW_CACHE_DIR

# ``.<name>.<pid>.tmp``: the name of every temporary file datagen writes.
TEMPORARY_NAME = re.compile(r"^\..+\.(\d+)\.tmp$")


def _process_is_running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):
        return False
    except PermissionError:  # it exists, under another user
        return True
    return True


def stale_temporaries(directory) -> list[Path]:
    """The temporary files in ``directory`` and its view cache whose writing process no longer runs."""
    directory = Path(directory)
    stale = []
    for folder in (directory, directory / VIEW_CACHE_DIR):
        if not folder.is_dir():
            continue
        for path in sorted(folder.iterdir()):
            match = TEMPORARY_NAME.match(path.name)
            if match and path.is_file() and not _process_is_running(int(match.group(1))):
                stale.append(path)
    return stale


def remove_stale_temporaries(directory) -> list[Path]:
    """Deletes `stale_temporaries` of ``directory``; -> the removed paths."""
    removed = []
    for path in stale_temporaries(directory):
        try:
            path.unlink()
        except FileNotFoundError:
            continue
        removed.append(path)
    return removed
