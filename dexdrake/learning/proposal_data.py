"""Proposal datasets: executed grasps that a generator or the heuristic proposed for one rendered scene.

`dexdrake datagen --proposals MODEL` (dexdrake.datagen.proposals) writes them in the ordinary shard
format of dexdrake.learning.dataset, so `open_dataset` reads a proposal dataset like any other: each
shard is one object in one resting pose; its views are the scenes (one rendered view each) and its
grasps the candidates proposed for them, in the object frame O (R_OG, p_OG), executed by the lift
trial. Two per-grasp arrays beside the usual ones say where each grasp came from:

- ``objects/<name>/grasps/view`` (G,) int32: the index of the grasp's scene among the shard's views
  (a grasp is only ever paired with the view it was proposed for);
- ``objects/<name>/grasps/proposer`` (G,) uint8: the index into PROPOSERS of the method that proposed it.

`read_proposals` reads both back (ProposalRecord); the evaluator's training mix
(dataset.EvaluatorTrainingSet(..., proposals=...)) and its report (dexdrake.learning.evaluator_report)
take these records. Pure numpy + h5py: no pydrake, no torch.
"""

from __future__ import annotations

import dataclasses as dc
import os
from pathlib import Path

import h5py
import numpy as np

from dexdrake.errors import DexdrakeError
from dexdrake.learning.dataset import SHARD_SUFFIX, DatasetWriter, ObjectRecord, _merge, _read_shard, _shard_paths

# The methods that propose grasps; the code stored per grasp is the index into this tuple.
# "part": heuristic grasps aimed at one named part of the object (`--part-aimed-per-scene`), as the
# task-oriented stage adds them (dexdrake.affordance.part_grasps).
PROPOSERS = ("generator", "heuristic", "part")
VIEW_DATASET = "view"
PROPOSER_DATASET = "proposer"
# The shard attribute that marks a proposal shard (its value: the writer's version string).
PROPOSAL_ATTRIBUTE = "proposal_version"
# Shards are staged in ``<directory>/.staging.<pid>.tmp/`` (removed after each write; an interrupted
# run's leftover is removed by the next run, dexdrake.datagen.proposals).
STAGING_PREFIX = ".staging."


@dc.dataclass(frozen=True)
class ProposalRecord:
    """One object's proposals: `record` (an ObjectRecord: G executed grasps in O, V scene views) with
    grasp_view (G,) int64, the scene (index into record's views) each grasp was proposed for, and
    grasp_proposer (G,) uint8, its proposer's index into PROPOSERS."""

    record: ObjectRecord
    grasp_view: np.ndarray
    grasp_proposer: np.ndarray

    def __post_init__(self):
        view = np.asarray(self.grasp_view, dtype=np.int64).reshape(-1)
        proposer = np.asarray(self.grasp_proposer, dtype=np.uint8).reshape(-1)
        count = self.record.num_grasps
        if view.shape != (count,) or proposer.shape != (count,):
            raise DexdrakeError(f"proposals of {self.record.name!r}: {count} grasps but {view.shape[0]} scene indices "
                                f"and {proposer.shape[0]} proposer codes")
        if count and (view.min() < 0 or view.max() >= self.record.num_views):
            raise DexdrakeError(f"proposals of {self.record.name!r}: a grasp names a scene outside its "
                                f"{self.record.num_views} views")
        if count and proposer.max() >= len(PROPOSERS):
            raise DexdrakeError(f"proposals of {self.record.name!r}: proposer codes must be in 0..{len(PROPOSERS) - 1}")
        object.__setattr__(self, "grasp_view", view)
        object.__setattr__(self, "grasp_proposer", proposer)

    @property
    def name(self) -> str:
        return self.record.name

    @property
    def split(self) -> str:
        return self.record.split

    @property
    def num_grasps(self) -> int:
        return self.record.num_grasps

    @property
    def num_scenes(self) -> int:
        return self.record.num_views

    def proposer_mask(self, proposer: str) -> np.ndarray:
        """(G,) bool: the grasps `proposer` (a PROPOSERS name) proposed."""
        if proposer not in PROPOSERS:
            raise DexdrakeError(f"unknown proposer {proposer!r}; use one of {', '.join(PROPOSERS)}")
        return self.grasp_proposer == PROPOSERS.index(proposer)


def write_proposal_shard(directory, shard_name: str, proposals: ProposalRecord, *, generator_version: str,
                         seed: int, metadata: dict | None = None) -> Path:
    """Write `proposals` as shard `shard_name` of `directory`, atomically: the shard is written whole
    (DatasetWriter) into a hidden staging folder, completed with the two per-grasp arrays, synced, and
    only then moved into place, so a reader never sees a shard without them."""
    directory = Path(directory)
    staging = directory / f"{STAGING_PREFIX}{os.getpid()}.tmp"
    writer = DatasetWriter(staging, generator_version=generator_version, seed=seed)
    path = writer.write_shard(shard_name, [proposals.record],
                              metadata=metadata)
    try:
        with h5py.File(path, "r+") as file:
            file.attrs[PROPOSAL_ATTRIBUTE] = generator_version
            grasps = file["objects"][proposals.record.name]["grasps"]
            grasps.create_dataset(VIEW_DATASET, data=proposals.grasp_view.astype(np.int32))
            grasps.create_dataset(PROPOSER_DATASET, data=proposals.grasp_proposer)
            file.flush()
            os.fsync(file.id.get_vfd_handle())
        target = directory / path.name
        os.replace(path, target)
    finally:
        if path.exists():
            path.unlink()
        try:
            staging.rmdir()
        except OSError:
            pass
    return target


def read_proposal_shard(path) -> tuple[dict, ProposalRecord]:
    """(the shard's attributes, its ProposalRecord); DexdrakeError for a shard that is not a proposal
    shard or lacks the per-grasp arrays."""
    path = Path(path)
    attributes, records = _read_shard(path)
    if PROPOSAL_ATTRIBUTE not in attributes:
        raise DexdrakeError(f"{path} is a grasp-data shard, not a proposal shard (dexdrake datagen --proposals writes those)")
    if len(records) != 1:
        raise DexdrakeError(f"proposal shard {path} holds {len(records)} objects, not one")
    try:
        with h5py.File(path, "r") as file:
            grasps = file["objects"][records[0].name]["grasps"]
            view, proposer = grasps[VIEW_DATASET][()], grasps[PROPOSER_DATASET][()]
    except (KeyError, OSError) as error:
        raise DexdrakeError(f"proposal shard {path} lacks its per-grasp arrays ({error}); delete it and rerun the "
                            "proposal run to regenerate it") from None
    return attributes, ProposalRecord(records[0], view, proposer)


def merge_proposals(parts: list[ProposalRecord]) -> ProposalRecord:
    """One ProposalRecord from several of the same object (scene indices shifted to the merged views)."""
    if len(parts) == 1:
        return parts[0]
    offsets = np.concatenate([[0], np.cumsum([p.num_scenes for p in parts])[:-1]])
    return ProposalRecord(_merge([p.record for p in parts]),
                          np.concatenate([p.grasp_view + offset for p, offset in zip(parts, offsets)]),
                          np.concatenate([p.grasp_proposer for p in parts]))


def read_proposals(directory, split: str | None = None) -> list[ProposalRecord]:
    """The proposal dataset in `directory`: one ProposalRecord per object (its shards merged in name
    order), sorted by object name; only `split`'s objects when given (DexdrakeError when none).

    `directory` may name several proposal datasets, as a list or one string separated by commas
    ("datasets/proposals_train_v3,datasets/proposals_parts_train_v3"): an object's records of all of them
    merge into one, in the order given."""
    directories = proposal_directories(directory)
    by_name: dict[str, list[ProposalRecord]] = {}
    for folder in directories:
        if not folder.is_dir():
            raise DexdrakeError(f"proposal dataset {folder} does not exist; make it with `dexdrake datagen --proposals MODEL --out DIR`")
        paths = _shard_paths(folder)
        if not paths:
            raise DexdrakeError(f"proposal dataset {folder} has no *{SHARD_SUFFIX} shards; run `dexdrake datagen --proposals MODEL --out {folder}`")
        for path in paths:
            _, proposals = read_proposal_shard(path)
            by_name.setdefault(proposals.name, []).append(proposals)
    merged = [merge_proposals(by_name[name]) for name in sorted(by_name)]
    if split is not None:
        merged = [p for p in merged if p.split == split]
        if not merged:
            names = ", ".join(map(str, directories))
            raise DexdrakeError(f"proposal dataset {names} has no objects in split {split!r}")
    return merged


def proposal_directories(directory) -> list[Path]:
    """The folders a proposals argument names: a path, a list of them, or a comma-separated string."""
    if isinstance(directory, str):
        parts = directory.split(",")
    elif isinstance(directory, Path):
        parts = [directory]
    else:
        parts = list(directory)
    folders = [Path(str(part).strip()) for part in parts if str(part).strip()]
    if not folders:
        raise DexdrakeError(f"no proposal dataset named in {directory!r}")
    return folders
