"""The journal of finished trials that makes `dexdrake evaluate --report DIR` resumable.

The benchmark (16 objects x 20 trials x 3 seeds, every method) runs for over an hour on two cores, longer
than a working session may have left. Every finished trial (one scene, every method's record) is appended
to ``DIR/evaluate_journal.jsonl`` as one JSON line, flushed to disk before the next; a run that stops
(``--stop-after``, Ctrl-C, a killed machine) is resumed by the same command and redoes only the trials
not in the journal. A trial's records depend only on (seed, object, trial) and the settings
(`dexdrake.evaluation`: every scene and latent is seeded from those numbers), so a resumed run reports
exactly what one uninterrupted run would.

Format: the first line ``{"journal": "dexdrake evaluate", "version": 1, "settings": {...}}``, then one
``{"seed": s, "object": name, "trial": k, "records": [...]}`` per finished trial. The settings are
everything that changes a trial's outcome (methods, batch, lift trial, scene check, camera, device, a
fingerprint of the model's checkpoint files); the object list, the trial count and the seeds
are not among them, since they only say which trials to run. A last line cut short by a kill is dropped;
any other unreadable line is an error that names the file. The journal is removed once the report of the
complete run is written (its records are in ``trials.csv``).
"""

from __future__ import annotations

import dataclasses as dc
import hashlib
import json
import os
from pathlib import Path

from dexdrake.errors import DexdrakeError

JOURNAL_FILE = "evaluate_journal.jsonl"
JOURNAL_KIND = "dexdrake evaluate"
JOURNAL_VERSION = 1
# Checkpoint files whose bytes decide a learned method's grasps.
_CHECKPOINT_FILES = ("config.yaml", "weights.pt")


def checkpoints_fingerprint(model_dir, subdirs) -> str:
    """16 hex digits of sha256 over the checkpoint files (config.yaml, weights.pt) of `model_dir`'s
    checkpoint folders `subdirs` (e.g. "generator", "evaluator"), with their relative paths; '' when
    there are none. Only those folders are read: a training run's folder also holds its snapshots."""
    root = Path(model_dir)
    digest = hashlib.sha256()
    found = False
    for subdir in sorted(set(subdirs)):
        for name in _CHECKPOINT_FILES:
            path = root / subdir / name
            if not path.is_file():
                continue
            found = True
            digest.update(f"{subdir}/{name}".encode())
            with open(path, "rb") as stream:
                for block in iter(lambda: stream.read(1 << 20), b""):
                    digest.update(block)
    return digest.hexdigest()[:16] if found else ""


def json_ready(value):
    """`value` (dataclasses, tuples, numpy scalars and arrays inside) as plain JSON data, so that settings
    compare equal after a round trip through the journal."""
    if dc.is_dataclass(value) and not isinstance(value, type):
        value = dc.asdict(value)
    return json.loads(json.dumps(value, sort_keys=True, default=_plain))


def _plain(value):
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return value.tolist()
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    return repr(value)


def _first_difference(old, new, prefix: str = ""):
    """(dotted key, old value, new value) of the first setting that differs, or None."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in sorted(set(old) | set(new)):
            found = _first_difference(old.get(key), new.get(key), f"{prefix}{key}.")
            if found:
                return found
        return None
    return None if old == new else (prefix.rstrip("."), old, new)


TrialKey = tuple  # (seed, object name, trial index)


class EvaluationJournal:
    """The finished trials of one `dexdrake evaluate` report directory (see the module docstring).

    Open it with `open`; `done` maps (seed, object, trial) to that trial's records; `append` adds a
    trial durably; `remove` deletes the file once the report is written.
    """

    def __init__(self, path: Path, settings: dict, done: dict):
        self.path = path
        self.settings = settings
        self.done = done

    @classmethod
    def open(cls, directory, settings: dict, fresh: bool = False) -> "EvaluationJournal":
        """The journal of `directory` for a run with `settings` (JSON data): the earlier run's when the
        file exists with the same settings, a new one otherwise. Raises DexdrakeError when an existing
        journal with finished trials was written with other settings (naming the first that differs),
        unless `fresh`, which discards it."""
        path = Path(directory) / JOURNAL_FILE
        settings = json_ready(settings)
        if path.exists() and not fresh:
            journal = cls._read(path)
            difference = _first_difference(journal.settings, settings)
            if difference and journal.done:
                key, old, new = difference
                raise DexdrakeError(
                    f"{path} holds {len(journal.done)} finished trials of an unfinished run with {key} = "
                    f"{json.dumps(old)}, and this run has {key} = {json.dumps(new)}; rerun with the earlier "
                    "settings to resume it, or pass --fresh to discard those trials and start over")
            if not difference:
                return journal
        path.parent.mkdir(parents=True, exist_ok=True)
        header = {"journal": JOURNAL_KIND, "version": JOURNAL_VERSION, "settings": settings}
        temporary = path.with_name(path.name + ".tmp")
        with open(temporary, "w") as stream:
            stream.write(json.dumps(header, sort_keys=True) + "\n")
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
        return cls(path, settings, {})

    @classmethod
    def _read(cls, path: Path) -> "EvaluationJournal":
        with open(path, "rb") as stream:
            lines = stream.read().split(b"\n")
        # A kill during a write leaves at most the last line without its newline: drop it and its bytes.
        complete, tail = lines[:-1], lines[-1]
        if tail.strip():
            try:
                json.loads(tail)
                complete.append(tail)
            except ValueError:
                with open(path, "r+b") as stream:
                    stream.truncate(sum(len(line) + 1 for line in complete))
        entries = []
        for number, line in enumerate(complete, start=1):
            if not line.strip():
                continue
            try:
                entries.append(json.loads(line))
            except ValueError:
                raise DexdrakeError(f"{path} line {number} is not JSON (the file was edited or damaged); delete "
                                    "it, or pass --fresh, to start the evaluation over") from None
        if not entries or entries[0].get("journal") != JOURNAL_KIND:
            raise DexdrakeError(f"{path} is not a dexdrake evaluate journal; delete it, or pass --fresh, to start over")
        if entries[0].get("version") != JOURNAL_VERSION:
            raise DexdrakeError(f"{path} is a version {entries[0].get('version')} journal, this dexdrake writes "
                                f"version {JOURNAL_VERSION}; pass --fresh to start the evaluation over")
        done = {}
        for entry in entries[1:]:
            try:
                key = (int(entry["seed"]), str(entry["object"]), int(entry["trial"]))
                done[key] = list(entry["records"])
            except (KeyError, TypeError, ValueError):
                raise DexdrakeError(f"{path} has a trial entry without seed, object, trial and records; delete "
                                    "it, or pass --fresh, to start over") from None
        return cls(path, entries[0]["settings"], done)

    def append(self, seed: int, object_name: str, trial: int, records: list[dict]) -> None:
        """Record one finished trial, on disk before returning."""
        entry = {"seed": int(seed), "object": object_name, "trial": int(trial), "records": records}
        line = json.dumps(json_ready(entry), sort_keys=True) + "\n"
        with open(self.path, "a") as stream:
            stream.write(line)
            stream.flush()
            os.fsync(stream.fileno())
        self.done[(int(seed), object_name, int(trial))] = records

    def remove(self) -> None:
        """Delete the journal (the complete run's report holds its records)."""
        self.path.unlink(missing_ok=True)
