"""The on-disk grasp dataset (sharded HDF5, docs/dataset.md) and the torch Datasets that train on it.

A dataset is a directory of shards, one ``<shard>.h5`` file each, written atomically (a hidden temp
file, then ``os.replace``), so a reader never sees half a shard. Each shard holds whole objects:

- per object: executed grasps, the pose X_OG of the grasp frame G (palm_link_robotiq, +x = approach) in
  the object frame O as rotation R_OG (3, 3) + translation p_OG (3,) in metres, the 12 joints (rad,
  dexdrake.hand.JOINT_NAMES order, the paper's) and the outcome (lifted / slipped / dropped / collision);
- per view: the BPS feature vector (bps_dim,) of the segmented partial cloud in its centroid frame C,
  the object's pose X_CO (4, 4) in that centroid frame (so X_CG = X_CO · X_OG), and the camera pose
  X_WCamera (4, 4) in the world (table) frame W (NaN when unknown);
- metadata: object name, split, seed, generator version, creation time.

The same object may appear in several shards (for example one shard per batch of resting poses); the
reader concatenates its grasps and views. Training items are built in memory:

    GeneratorTrainingSet[i] -> {"bps": (D,), "rotation": (9,) row-major R_CG, "translation": (3,) p_CG,
                                "joints": (12,)}       one view, one random positive grasp of its object
    EvaluatorTrainingSet[i] -> the same keys + "label": () float, 1 = lifted, 0 = failed or perturbed

Both draw their random choices per epoch from (seed, epoch) (`set_epoch`), so a run is repeatable and a
resumed run sees the same data as an uninterrupted one. `batch(indices)` gathers many items at once.
"""

from __future__ import annotations

import dataclasses as dc
import datetime
import os
from pathlib import Path

import h5py
import numpy as np
import torch
import torch.utils.data

from dexdrake.errors import DexdrakeError
from dexdrake.learning.grasps import NUM_JOINTS, GraspCandidates
from dexdrake.learning.rotations import euler_to_matrix, matrix_to_euler

FORMAT_NAME = "dexdrake-grasp-dataset"
FORMAT_VERSION = 1
SHARD_SUFFIX = ".h5"
# A compact shard keeps its views' poses but not their BPS, which is a deterministic render of the
# object, its resting pose and the camera pose (`dexdrake.datagen.view_cache` makes it); the BPS
# then lives in VIEW_CACHE_DIR/<shard name>.npz beside the shards (one array per object name).
VIEW_CACHE_DIR = ".view-cache"
VIEWS_IN_CACHE = "view-cache"
# Outcome codes stored on disk (uint8); the index into this tuple is the code.
OUTCOMES = ("lifted", "slipped", "dropped", "collision")
LIFTED = 0
SPLITS = ("train", "val", "test", "user")
# A stored grasp pose is where the lift trial starts closing the hand (not the pose after closing, as
# in the paper's data), so generators trained on this format need no pull-back before execution:
# re-executing 40 lifted test grasps 1 cm / 2.5 cm further back lifted 53 % / 25 % of them (docs/training.md).
GRASP_PULL_BACK_DISTANCE = 0.0


def outcome_codes(outcomes) -> np.ndarray:
    """Outcome names or codes (G,) -> uint8 codes (G,); unknown names raise DexdrakeError."""
    values = np.asarray(outcomes).reshape(-1)
    if values.dtype.kind in "USO":
        codes = []
        for value in values:
            if str(value) not in OUTCOMES:
                raise DexdrakeError(f"unknown grasp outcome {value!r}; use one of {', '.join(OUTCOMES)}")
            codes.append(OUTCOMES.index(str(value)))
        return np.asarray(codes, dtype=np.uint8)
    codes = values.astype(np.int64)
    if codes.size and (codes.min() < 0 or codes.max() >= len(OUTCOMES)):
        raise DexdrakeError(f"grasp outcome codes must be in 0..{len(OUTCOMES) - 1} ({', '.join(OUTCOMES)})")
    return codes.astype(np.uint8)


@dc.dataclass(frozen=True)
class ObjectRecord:
    """Everything the dataset stores for one object (G executed grasps, V views, BPS length D).

    grasp_rotations (G, 3, 3) R_OG; grasp_translations (G, 3) p_OG in metres; grasp_joints (G, 12) rad;
    grasp_outcomes (G,) uint8 codes into OUTCOMES (names are accepted and converted);
    view_bps (V, D) metres (float16 or float32 kept as given); view_X_CO (V, 4, 4) object pose in the
    view's centroid frame; view_X_WCamera (V, 4, 4) camera pose in the world, NaN when unknown.
    grasp_pose (G,) / view_pose (V,) int: the index of the stable resting pose the grasp was executed in
    / the view was rendered in (-1 = unknown; the reader takes it from the shard's
    ``meta_stable_pose_index``). A grasp lifted in one resting pose may run into the table in another,
    so `by_pose` separates them.
    grasp_rise (G,) float32 metres: how far the lift trial raised the object (NaN when not recorded;
    0 for collisions), from which `risen_mask` reads the paper's criterion (rise > 15 cm).
    """

    name: str
    split: str
    grasp_rotations: np.ndarray
    grasp_translations: np.ndarray
    grasp_joints: np.ndarray
    grasp_outcomes: np.ndarray
    view_bps: np.ndarray
    view_X_CO: np.ndarray
    view_X_WCamera: np.ndarray | None = None
    seed: int = -1  # the seed the data generator used for this object; -1 when not recorded
    grasp_pose: np.ndarray | None = None
    view_pose: np.ndarray | None = None
    grasp_rise: np.ndarray | None = None

    def __post_init__(self):
        if not self.name or "/" in self.name or self.name.startswith("."):
            raise DexdrakeError(f"object name {self.name!r} is not usable in a dataset: no '/', no leading '.'")
        if self.split not in SPLITS:
            raise DexdrakeError(f"object {self.name!r}: unknown split {self.split!r}; use one of {', '.join(SPLITS)}")
        rotations = np.asarray(self.grasp_rotations, dtype=np.float32).reshape(-1, 3, 3)
        count = rotations.shape[0]
        translations = np.asarray(self.grasp_translations, dtype=np.float32).reshape(count, 3)
        joints = np.asarray(self.grasp_joints, dtype=np.float32).reshape(count, NUM_JOINTS)
        outcomes = outcome_codes(self.grasp_outcomes)
        if outcomes.shape != (count,):
            raise DexdrakeError(f"object {self.name!r}: {count} grasps but {outcomes.shape[0]} outcomes")
        bps = np.asarray(self.view_bps)
        if bps.dtype not in (np.float16, np.float32):
            bps = bps.astype(np.float32)
        if bps.ndim != 2:
            raise DexdrakeError(f"object {self.name!r}: view_bps must be (views, bps_dim), got {bps.shape}")
        views = bps.shape[0]
        X_CO = np.asarray(self.view_X_CO, dtype=np.float64).reshape(views, 4, 4)
        if self.view_X_WCamera is None:
            X_WCamera = np.full((views, 4, 4), np.nan)
        else:
            X_WCamera = np.asarray(self.view_X_WCamera, dtype=np.float64).reshape(views, 4, 4)
        poses = {}
        for key, value, length in (("grasp_pose", self.grasp_pose, count), ("view_pose", self.view_pose, views)):
            value = np.full(length, -1) if value is None else np.asarray(value)
            if value.shape != (length,) or value.dtype.kind not in "iu":
                raise DexdrakeError(f"object {self.name!r}: {key} must be {length} integers, got {value.dtype} {value.shape}")
            poses[key] = value.astype(np.int16)
        rise = (np.full(count, np.nan, dtype=np.float32) if self.grasp_rise is None
                else np.asarray(self.grasp_rise, dtype=np.float32).reshape(-1))
        if rise.shape != (count,):
            raise DexdrakeError(f"object {self.name!r}: {count} grasps but {rise.shape[0]} rise values")
        for label, value in (("grasp rotations", rotations), ("grasp translations", translations),
                             ("grasp joints", joints), ("view BPS", bps), ("view X_CO", X_CO)):
            if not np.all(np.isfinite(value)):
                raise DexdrakeError(f"object {self.name!r}: {label} contain NaN or inf")
        for key, value in (("grasp_rotations", rotations), ("grasp_translations", translations),
                           ("grasp_joints", joints), ("grasp_outcomes", outcomes), ("view_bps", bps),
                           ("view_X_CO", X_CO), ("view_X_WCamera", X_WCamera), ("grasp_rise", rise), *poses.items()):
            object.__setattr__(self, key, value)
        object.__setattr__(self, "seed", int(self.seed))

    @property
    def num_grasps(self) -> int:
        return self.grasp_rotations.shape[0]

    @property
    def num_views(self) -> int:
        return self.view_bps.shape[0]

    @property
    def bps_dim(self) -> int:
        return self.view_bps.shape[1]

    @property
    def positive_mask(self) -> np.ndarray:
        return self.grasp_outcomes == LIFTED

    @property
    def risen_mask(self) -> np.ndarray:
        """The paper's success criterion per grasp: the object rose more than 15 cm (held or not);
        False where the rise was not recorded."""
        # lazy: keeps pydrake out of this module (and proposal_data's) import
        from dexdrake.datagen.lift_trial import LiftTrialConfig

        with np.errstate(invalid="ignore"):
            return np.nan_to_num(self.grasp_rise, nan=0.0) > LiftTrialConfig.min_rise

    def grasps(self, mask=None) -> GraspCandidates:
        """The executed grasps (or those selected by `mask`) in the object frame O, unscored."""
        index = np.arange(self.num_grasps) if mask is None else np.flatnonzero(mask)
        return GraspCandidates.unscored(
            self.grasp_rotations[index], self.grasp_translations[index], self.grasp_joints[index], frame="object"
        )

    def positive_grasps_in_view(self, view: int) -> GraspCandidates:
        """The lifted grasps expressed in view `view`'s centroid frame C (X_CG = X_CO · X_OG)."""
        return self.grasps(self.positive_mask).transformed(self.view_X_CO[view], frame="centroid")

    def select(self, grasps, views, name: str | None = None) -> "ObjectRecord":
        """A record with only the grasps and views selected (index arrays or boolean masks)."""
        g, v = np.arange(self.num_grasps)[grasps], np.arange(self.num_views)[views]
        return ObjectRecord(
            name=name or self.name, split=self.split, grasp_rotations=self.grasp_rotations[g],
            grasp_translations=self.grasp_translations[g], grasp_joints=self.grasp_joints[g],
            grasp_outcomes=self.grasp_outcomes[g], view_bps=self.view_bps[v], view_X_CO=self.view_X_CO[v],
            view_X_WCamera=self.view_X_WCamera[v], seed=self.seed, grasp_pose=self.grasp_pose[g],
            view_pose=self.view_pose[v], grasp_rise=self.grasp_rise[g],
        )

    def by_pose(self) -> list["ObjectRecord"]:
        """One record per resting pose, named ``<name>@pose<k>``, holding the grasps executed and the
        views rendered in pose k, so a view is only ever paired with grasps that were tried on the same
        table contact. Grasps or views of unknown pose (-1) go with every pose; a record whose poses are
        all unknown comes back unchanged, as a one-element list."""
        known = sorted(set(self.grasp_pose[self.grasp_pose >= 0]) | set(self.view_pose[self.view_pose >= 0]))
        if not known:
            return [self]
        return [self.select((self.grasp_pose == k) | (self.grasp_pose < 0), (self.view_pose == k) | (self.view_pose < 0),
                            name=f"{self.name}@pose{k}")
                for k in known]


def _merge(records: list[ObjectRecord]) -> ObjectRecord:
    first = records[0]
    if len(records) == 1:
        return first
    splits = {record.split for record in records}
    if len(splits) > 1:
        raise DexdrakeError(f"object {first.name!r} appears in several shards with different splits {sorted(splits)}")
    bps_dtype = np.result_type(*[record.view_bps.dtype for record in records])
    return ObjectRecord(
        name=first.name,
        split=first.split,
        grasp_rotations=np.concatenate([r.grasp_rotations for r in records]),
        grasp_translations=np.concatenate([r.grasp_translations for r in records]),
        grasp_joints=np.concatenate([r.grasp_joints for r in records]),
        grasp_outcomes=np.concatenate([r.grasp_outcomes for r in records]),
        view_bps=np.concatenate([r.view_bps.astype(bps_dtype) for r in records]),
        view_X_CO=np.concatenate([r.view_X_CO for r in records]),
        view_X_WCamera=np.concatenate([r.view_X_WCamera for r in records]),
        seed=first.seed,
        grasp_pose=np.concatenate([r.grasp_pose for r in records]),
        view_pose=np.concatenate([r.view_pose for r in records]),
        grasp_rise=np.concatenate([r.grasp_rise for r in records]),
    )


class DatasetWriter:
    """Writes shards into `directory` (created if needed). The data generator calls `write_shard` once per
    finished unit of work; `finished_shards()` lets an interrupted run skip what is already on disk."""

    def __init__(self, directory, generator_version: str = "unknown", seed: int = -1):
        self.directory = Path(directory)
        self.generator_version = str(generator_version)
        self.seed = int(seed)
        self.directory.mkdir(parents=True, exist_ok=True)

    def shard_path(self, shard_name: str) -> Path:
        if not shard_name or "/" in shard_name or shard_name.startswith(".") or os.sep in shard_name:
            raise DexdrakeError(f"shard name {shard_name!r} is not a plain file name")
        return self.directory / f"{shard_name}{SHARD_SUFFIX}"

    def finished_shards(self) -> list[str]:
        """Names of the shards already written (temp files of interrupted writes are ignored)."""
        return sorted(path.name[: -len(SHARD_SUFFIX)] for path in _shard_paths(self.directory))

    def write_shard(self, shard_name: str, objects: list[ObjectRecord], metadata: dict | None = None) -> Path:
        """Write `objects` as shard `shard_name` atomically and return its path; replaces an existing shard.

        `metadata` holds extra scalar or string attributes stored on the shard (for example a worker id).
        """
        path = self.shard_path(shard_name)
        names = [record.name for record in objects]
        if len(set(names)) != len(names):
            raise DexdrakeError(f"shard {shard_name!r}: an object appears twice in one shard ({names})")
        temporary = self.directory / f".{path.name}.{os.getpid()}.tmp"
        try:
            with h5py.File(temporary, "w") as file:
                file.attrs["format"] = FORMAT_NAME
                file.attrs["format_version"] = FORMAT_VERSION
                file.attrs["shard_name"] = shard_name
                file.attrs["generator_version"] = self.generator_version
                file.attrs["seed"] = self.seed
                file.attrs["created"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
                for key, value in (metadata or {}).items():
                    file.attrs[f"meta_{key}"] = value
                objects_group = file.create_group("objects")
                for record in objects:
                    group = objects_group.create_group(record.name)
                    group.attrs["name"] = record.name
                    group.attrs["split"] = record.split
                    group.attrs["seed"] = record.seed
                    grasps = group.create_group("grasps")
                    grasps.create_dataset("rotations", data=record.grasp_rotations)
                    grasps.create_dataset("translations", data=record.grasp_translations)
                    grasps.create_dataset("joints", data=record.grasp_joints)
                    grasps.create_dataset("outcomes", data=record.grasp_outcomes)
                    grasps.create_dataset("rise", data=record.grasp_rise)
                    views = group.create_group("views")
                    views.create_dataset("bps", data=record.view_bps, compression="gzip", compression_opts=4)
                    views.create_dataset("X_CO", data=record.view_X_CO)
                    views.create_dataset("X_WCamera", data=record.view_X_WCamera)
                file.flush()
                os.fsync(file.id.get_vfd_handle())
            os.replace(temporary, path)
        finally:
            if temporary.exists():
                temporary.unlink()
        return path


def _shard_paths(directory: Path) -> list[Path]:
    return sorted(p for p in directory.glob(f"*{SHARD_SUFFIX}") if p.is_file() and not p.name.startswith("."))


def _read_shard(path: Path) -> tuple[dict, list[ObjectRecord]]:
    try:
        file = h5py.File(path, "r")
    except OSError as error:
        raise DexdrakeError(f"dataset shard {path} is not a readable HDF5 file ({error}); delete it and regenerate it") from None
    try:
        with file:
            if file.attrs.get("format") != FORMAT_NAME:
                raise DexdrakeError(f"{path} is not a dexdrake dataset shard (no format attribute {FORMAT_NAME!r})")
            version = int(file.attrs.get("format_version", -1))
            if version != FORMAT_VERSION:
                raise DexdrakeError(
                    f"dataset shard {path} has format version {version}, this dexdrake reads version "
                    f"{FORMAT_VERSION}; regenerate the dataset with this version"
                )
            attributes = {key: _plain(value) for key, value in file.attrs.items()}
            pose = int(attributes.get("meta_stable_pose_index", -1))
            cached = None
            if attributes.get("views_bps") == VIEWS_IN_CACHE:
                cached = _read_view_cache(path)
            records = []
            for group in file["objects"].values():
                name = str(group.attrs["name"])
                if cached is None:
                    bps = group["views/bps"][()]
                elif name in cached:
                    bps = cached[name]
                else:
                    raise DexdrakeError(f"the view cache of shard {path} lacks object {name!r}; render it again "
                                        f"(dexdrake datagen --out {path.parent} --render-views)")
                grasp_count, view_count = len(group["grasps/outcomes"]), len(group["views/X_CO"])
                records.append(ObjectRecord(
                    name=str(group.attrs["name"]),
                    split=str(group.attrs["split"]),
                    grasp_rotations=group["grasps/rotations"][()],
                    grasp_translations=group["grasps/translations"][()],
                    grasp_joints=group["grasps/joints"][()],
                    grasp_outcomes=group["grasps/outcomes"][()],
                    view_bps=bps,
                    view_X_CO=group["views/X_CO"][()],
                    view_X_WCamera=group["views/X_WCamera"][()],
                    seed=int(group.attrs.get("seed", -1)),
                    grasp_pose=np.full(grasp_count, pose), view_pose=np.full(view_count, pose),
                    grasp_rise=group["grasps/rise"][()] if "rise" in group["grasps"] else None,
                ))
            return attributes, records
    except DexdrakeError:
        raise
    except (KeyError, OSError, ValueError) as error:
        raise DexdrakeError(f"dataset shard {path} is corrupt or incomplete ({error}); delete it and regenerate it") from None


def view_cache_path(shard_path) -> Path:
    """Where the BPS of a compact shard's views is cached (VIEW_CACHE_DIR beside the shard)."""
    shard_path = Path(shard_path)
    return shard_path.parent / VIEW_CACHE_DIR / f"{shard_path.name[: -len(SHARD_SUFFIX)]}.npz"


def _read_view_cache(shard_path: Path) -> dict[str, np.ndarray]:
    path = view_cache_path(shard_path)
    if not path.exists():
        raise DexdrakeError(f"shard {shard_path} keeps its views' BPS in a cache that is not rendered yet; run "
                            f"`dexdrake datagen --out {shard_path.parent} --render-views` (deterministic, about 30 ms a view)")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError) as error:
        raise DexdrakeError(f"view cache {path} is unreadable ({error}); delete it and run "
                            f"`dexdrake datagen --out {shard_path.parent} --render-views`") from None


def _plain(value):
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


class GraspDataset:
    """All shards of a dataset directory, read into memory and validated.

    `objects` is a list of ObjectRecord sorted by name; `shards` maps shard name -> its attributes.
    Raises DexdrakeError for a missing directory, an empty one, a corrupt shard (naming the file), a
    wrong format version or mixed BPS lengths.
    """

    def __init__(self, directory):
        self.directory = Path(directory)
        if not self.directory.is_dir():
            raise DexdrakeError(f"dataset directory {self.directory} does not exist; pass --data DIR of a generated dataset")
        paths = _shard_paths(self.directory)
        if not paths:
            raise DexdrakeError(f"dataset directory {self.directory} has no *{SHARD_SUFFIX} shards; generate data first (dexdrake datagen)")
        self.shards: dict[str, dict] = {}
        by_name: dict[str, list[ObjectRecord]] = {}
        for path in paths:
            attributes, records = _read_shard(path)
            self.shards[path.name[: -len(SHARD_SUFFIX)]] = attributes
            for record in records:
                by_name.setdefault(record.name, []).append(record)
        self.objects = [_merge(by_name[name]) for name in sorted(by_name)]
        dims = {record.bps_dim for record in self.objects}
        if len(dims) > 1:
            raise DexdrakeError(f"dataset {self.directory} mixes BPS lengths {sorted(dims)}; regenerate it with one basis")
        self.bps_dim = dims.pop() if dims else 0

    def split(self, split: str | None, by_pose: bool = False) -> list[ObjectRecord]:
        """The objects of one split (None: all); DexdrakeError when the split is empty. With `by_pose`
        each object is cut into one record per resting pose (`ObjectRecord.by_pose`), which is how the
        training sets and the metrics pair views with grasps."""
        if split is None:
            selected = list(self.objects)
        else:
            selected = [record for record in self.objects if record.split == split]
        if not selected:
            available = sorted({record.split for record in self.objects})
            raise DexdrakeError(f"dataset {self.directory} has no objects in split {split!r}; it has {available}")
        if by_pose:
            selected = [part for record in selected for part in record.by_pose()]
        return selected

    def summary(self) -> dict:
        """Counts per split: objects, grasps, positives, views."""
        result = {}
        for record in self.objects:
            entry = result.setdefault(record.split, {"objects": 0, "grasps": 0, "positives": 0, "views": 0})
            entry["objects"] += 1
            entry["grasps"] += record.num_grasps
            entry["positives"] += int(record.positive_mask.sum())
            entry["views"] += record.num_views
        return result


def open_dataset(directory) -> GraspDataset:
    """Open and validate the dataset in `directory` (all shards)."""
    return GraspDataset(directory)


# ---------------------------------------------------------------------------------------------------
# Training sets


def _epoch_rng(seed: int, epoch: int, salt: int) -> np.random.Generator:
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, int(epoch), int(salt)])


def _centroid_frame(X_CO: np.ndarray, R_OG: np.ndarray, p_OG: np.ndarray):
    """X_CO (N, 4, 4), R_OG (N, 3, 3), p_OG (N, 3) -> R_CG (N, 3, 3), p_CG (N, 3)."""
    R_CO, p_CO = X_CO[:, :3, :3], X_CO[:, :3, 3]
    return R_CO @ R_OG, np.einsum("nij,nj->ni", R_CO, p_OG) + p_CO


class _TrainingSet(torch.utils.data.Dataset):
    """Shared storage: every view's BPS stacked into one array, items gathered by index."""

    keys = ("bps", "rotation", "translation", "joints")

    def __init__(self, objects: list[ObjectRecord], seed: int):
        self.objects = list(objects)
        self.seed = int(seed)
        if not self.objects:
            raise DexdrakeError("no objects to train on; check the dataset and the split")
        self.bps = np.concatenate([record.view_bps.astype(np.float32) for record in self.objects])
        self.view_object = np.concatenate([np.full(r.num_views, k) for k, r in enumerate(self.objects)])
        self.view_X_CO = np.concatenate([r.view_X_CO for r in self.objects])
        self.epoch = -1
        self._columns: dict[str, np.ndarray] = {}
        self.set_epoch(0)

    def set_epoch(self, epoch: int) -> None:
        """Redraw the epoch's random choices from (seed, epoch)."""
        if epoch != self.epoch:
            self.epoch = int(epoch)
            self._columns = self._draw(_epoch_rng(self.seed, self.epoch, 1))

    def __len__(self) -> int:
        return len(self._columns["view"])

    def batch(self, indices) -> dict:
        """Items `indices` (K,) stacked: a dict of float32 tensors, leading dimension K."""
        indices = np.asarray(indices, dtype=np.int64)
        views = self._columns["view"][indices]
        out = {"bps": torch.from_numpy(self.bps[views])}
        for key, value in self._columns.items():
            if key != "view" and not key.startswith("_"):  # "_..." columns are index bookkeeping
                out[key] = torch.from_numpy(np.ascontiguousarray(value[indices], dtype=np.float32))
        return out

    def __getitem__(self, index: int) -> dict:
        return {key: value[0] for key, value in self.batch([index]).items()}


class GeneratorTrainingSet(_TrainingSet):
    """GAN / cVAE items: each view `samples_per_view` times, with one random positive grasp of its object
    in that view's centroid frame. Objects without a positive grasp are skipped.

    With `positives_per_item` K > 0 every item also carries K positives of its object in the same view's
    centroid frame (the set the "nearest" / "chamfer" distance targets of training.TrainingConfig compare
    against): "positives_rotation" (K, 9), "positives_translation" (K, 3), "positives_joints" (K, 12) and
    "positives_mask" (K,) (1 = a real positive, 0 = padding). An object with at least K positives gets K
    distinct ones, drawn anew each epoch; one with fewer gets all of them, padded (mask 0).
    """

    def __init__(self, objects: list[ObjectRecord], seed: int = 0, samples_per_view: int = 1,
                 positives_per_item: int = 0):
        usable = [record for record in objects if record.positive_mask.any() and record.num_views > 0]
        if not usable:
            raise DexdrakeError("no object has both a lifted grasp and a view; the generator cannot be trained")
        if samples_per_view < 1 or positives_per_item < 0:
            raise DexdrakeError(
                f"GeneratorTrainingSet needs samples_per_view >= 1 and positives_per_item >= 0, got "
                f"{samples_per_view}, {positives_per_item}"
            )
        self.samples_per_view = int(samples_per_view)
        self.positives_per_item = int(positives_per_item)
        self._positives = [record.grasps(record.positive_mask) for record in usable]
        # All positives of all objects stacked (P, ...), object k's at rows offsets[k]:offsets[k + 1].
        self._offsets = np.concatenate([[0], np.cumsum([len(p) for p in self._positives])])
        self._all_R_OG = np.concatenate([p.rotations for p in self._positives])
        self._all_p_OG = np.concatenate([p.translations for p in self._positives])
        self._all_joints = np.concatenate([p.joints for p in self._positives]).astype(np.float32)
        super().__init__(usable, seed)

    def _draw(self, rng: np.random.Generator) -> dict:
        views = np.tile(np.arange(len(self.view_object)), self.samples_per_view)
        objects = self.view_object[views]
        counts = np.array([len(p) for p in self._positives])
        choice = np.floor(rng.random(len(views)) * counts[objects]).astype(np.int64)
        global_choice = self._offsets[objects] + choice
        R_CG, p_CG = _centroid_frame(self.view_X_CO[views], self._all_R_OG[global_choice], self._all_p_OG[global_choice])
        columns = {"view": views, "rotation": R_CG.reshape(-1, 9), "translation": p_CG,
                   "joints": self._all_joints[global_choice]}
        K = self.positives_per_item
        if K:
            # Drawn after the paired choice, from the same stream, so K does not change the paired items.
            index = np.zeros((len(views), K), dtype=np.int64)
            mask = np.zeros((len(views), K), dtype=np.float32)
            for k, count in enumerate(counts):
                rows = np.flatnonzero(objects == k)
                if count >= K:
                    local = np.argsort(rng.random((len(rows), count)), axis=1)[:, :K]
                    mask[rows] = 1.0
                else:
                    local = np.tile(np.concatenate([np.arange(count), np.zeros(K - count, np.int64)]), (len(rows), 1))
                    mask[rows, :count] = 1.0
                index[rows] = self._offsets[k] + local
            columns["_positive_index"] = index
            columns["positives_mask"] = mask
        return columns

    def batch(self, indices) -> dict:
        """As `_TrainingSet.batch`, plus the K positives per item in its view's centroid frame (class docstring)."""
        out = super().batch(indices)
        if self.positives_per_item:
            indices = np.asarray(indices, dtype=np.int64)
            index = self._columns["_positive_index"][indices]  # (B, K)
            B, K = index.shape
            X_CO = np.repeat(self.view_X_CO[self._columns["view"][indices]], K, axis=0)
            R_CG, p_CG = _centroid_frame(X_CO, self._all_R_OG[index.reshape(-1)], self._all_p_OG[index.reshape(-1)])
            out["positives_rotation"] = torch.from_numpy(R_CG.reshape(B, K, 9).astype(np.float32))
            out["positives_translation"] = torch.from_numpy(p_CG.reshape(B, K, 3).astype(np.float32))
            out["positives_joints"] = torch.from_numpy(self._all_joints[index])
        return out


@dc.dataclass(frozen=True)
class EvaluatorMix:
    """How the evaluator's examples of one object are composed (the paper's mix of lifted positives, executed
    failures and perturbed hard negatives, plus optional approach-pushed negatives)."""

    # Fractions of lifted grasps, executed failures and hard negatives (perturbed positives).
    positive_fraction: float = 0.3
    failure_fraction: float = 0.3
    hard_negative_fraction: float = 0.4
    # Hard negative: a positive shifted by +-translation_shift (m) in each of x, y, z of the object frame
    # and +-euler_shift (rad) in each of its roll, pitch, yaw, signs random.
    translation_shift: float = 0.03
    euler_shift: float = 0.6
    # Share of the hard negatives made instead by pushing a positive *into* the object: forward along
    # its approach axis (+x of G) by a distance uniform in `approach_push` (m). The executed failures
    # hold almost no collisions (the sampler rejects penetrating candidates before executing them), so
    # without these the evaluator never sees the generators' commonest error. 0 = the paper's mix.
    approach_negative_fraction: float = 0.0
    approach_push: tuple[float, float] = (0.02, 0.05)
    # Which executed outcomes count as failures (label 0).
    failure_outcomes: tuple[str, ...] = ("slipped", "dropped", "collision")


def hard_negatives(R_OG: np.ndarray, p_OG: np.ndarray, rng: np.random.Generator, mix: EvaluatorMix = EvaluatorMix()):
    """Perturb grasps (N, 3, 3), (N, 3): p + s_t·shift, euler(R) + s_r·euler_shift, random signs s in {-1, 1}^3."""
    count = len(p_OG)
    signs_t = rng.choice([-1.0, 1.0], size=(count, 3))
    signs_r = rng.choice([-1.0, 1.0], size=(count, 3))
    euler = matrix_to_euler(np.asarray(R_OG, dtype=np.float64)) + signs_r * mix.euler_shift
    return euler_to_matrix(euler), np.asarray(p_OG, dtype=np.float64) + signs_t * mix.translation_shift


class EvaluatorTrainingSet(_TrainingSet):
    """Evaluator items, per object and epoch: n = max(#grasps, #views) examples, of which about 30 %
    lifted grasps (label 1), 30 % executed failures (0) and 40 % hard negatives (0), each paired with a
    random view of its object and expressed in that view's centroid frame. An object without failures
    gets hard negatives in their place; one without positives contributes only its failures.

    With `proposals` (dexdrake.learning.proposal_data.ProposalRecord list: executed proposals of a
    generator and the heuristic, `dexdrake datagen --proposals`), a fixed share `proposal_share` of every
    epoch's items are proposals: P = round(share · n_base / (1 - share)) of them beside the n_base items
    above, each paired with the view of the scene it was proposed for (label 1 = lifted, 0 = any other
    outcome). They are drawn without replacement, cycling through all proposals in a fresh random order
    each epoch, so every proposal is seen about equally often. `is_proposal` (len,) says which items are.
    """

    keys = ("bps", "rotation", "translation", "joints", "label")
    # The proposal share when `proposals` are given without one (issue 10: at least 30 %).
    DEFAULT_PROPOSAL_SHARE = 0.3

    def __init__(self, objects: list[ObjectRecord], seed: int = 0, mix: EvaluatorMix = EvaluatorMix(),
                 proposals=None, proposal_share: float | None = None):
        self.mix = mix
        self._prepare_proposals(proposals, proposal_share)
        failure_codes = outcome_codes(list(mix.failure_outcomes))
        usable = []
        for record in objects:
            if record.num_views and record.num_grasps and (record.positive_mask.any() or np.isin(record.grasp_outcomes, failure_codes).any()):
                usable.append(record)
        if not usable:
            raise DexdrakeError("no object has views and executed grasps; the evaluator cannot be trained")
        self._failure_masks = [np.isin(r.grasp_outcomes, failure_codes) for r in usable]
        super().__init__(usable, seed)
        if self._proposal_count:
            # The proposals' scene views sit after the objects' own views (the items' "view" indices say so).
            self.bps = np.concatenate([self.bps, self._proposal_bps])
            del self._proposal_bps

    def _prepare_proposals(self, proposals, share) -> None:
        """Stack the proposals' grasps (object frame), labels and scene views (the class docstring)."""
        proposals = [p for p in (proposals or []) if p.num_grasps]
        if share is None:
            share = self.DEFAULT_PROPOSAL_SHARE if proposals else 0.0
        share = float(share)
        if not 0.0 <= share < 1.0 or (proposals and share == 0.0):
            raise DexdrakeError(f"proposal_share must be a fraction in (0, 1) when proposals are given, got {share}")
        if share > 0.0 and not proposals:
            raise DexdrakeError("proposal_share > 0 needs proposals with executed grasps (dexdrake datagen --proposals)")
        self.proposal_share = share
        self._proposal_count = sum(p.num_grasps for p in proposals)
        if not proposals:
            return
        view_offsets = np.concatenate([[0], np.cumsum([p.num_scenes for p in proposals])[:-1]])
        self._proposal_view = np.concatenate([p.grasp_view + offset for p, offset in zip(proposals, view_offsets)])
        self._proposal_R_OG = np.concatenate([p.record.grasp_rotations for p in proposals]).astype(np.float64)
        self._proposal_p_OG = np.concatenate([p.record.grasp_translations for p in proposals]).astype(np.float64)
        self._proposal_joints = np.concatenate([p.record.grasp_joints for p in proposals]).astype(np.float32)
        self._proposal_label = np.concatenate([p.record.positive_mask for p in proposals]).astype(np.float64)
        self._proposal_X_CO = np.concatenate([p.record.view_X_CO for p in proposals])
        self._proposal_bps = np.concatenate([p.record.view_bps.astype(np.float32) for p in proposals])

    @property
    def is_proposal(self) -> np.ndarray:
        """(len,) bool: which of this epoch's items are proposals."""
        return self._columns["_proposal"].astype(bool)

    def _draw(self, rng: np.random.Generator) -> dict:
        columns = self._draw_base(rng)
        count = len(columns["view"])
        columns["_proposal"] = np.zeros(count, dtype=bool)
        if not self._proposal_count:
            return columns
        wanted = int(round(self.proposal_share * count / (1.0 - self.proposal_share)))
        rounds = -(-wanted // self._proposal_count)
        picks = np.concatenate([rng.permutation(self._proposal_count) for _ in range(rounds)])[:wanted]
        views = self._proposal_view[picks]
        R_CG, p_CG = _centroid_frame(self._proposal_X_CO[views], self._proposal_R_OG[picks], self._proposal_p_OG[picks])
        extra = {"view": len(self.view_object) + views, "rotation": R_CG.reshape(-1, 9), "translation": p_CG,
                 "joints": self._proposal_joints[picks], "label": self._proposal_label[picks],
                 "_proposal": np.ones(wanted, dtype=bool)}
        return {key: np.concatenate([columns[key], extra[key]]) for key in columns}

    def _draw_base(self, rng: np.random.Generator) -> dict:
        first_view = np.concatenate([[0], np.cumsum([r.num_views for r in self.objects])])
        columns = {"view": [], "R_OG": [], "p_OG": [], "joints": [], "label": []}
        for k, record in enumerate(self.objects):
            total = max(record.num_grasps, record.num_views)
            positives = np.flatnonzero(record.positive_mask)
            failures = np.flatnonzero(self._failure_masks[k])
            if len(positives) == 0:
                n_pos, n_fail, n_hard = 0, min(total, len(failures)), 0
            else:
                n_pos = max(1, int(round(self.mix.positive_fraction * total)))
                n_fail = int(round(self.mix.failure_fraction * total)) if len(failures) else 0
                n_hard = max(0, total - n_pos - n_fail)
            pick_pos = positives[rng.integers(0, len(positives), n_pos)] if n_pos else np.zeros(0, np.int64)
            pick_fail = failures[rng.integers(0, len(failures), n_fail)] if n_fail else np.zeros(0, np.int64)
            pick_hard = positives[rng.integers(0, len(positives), n_hard)] if n_hard else np.zeros(0, np.int64)
            R_hard, p_hard = hard_negatives(record.grasp_rotations[pick_hard], record.grasp_translations[pick_hard], rng, self.mix)
            if self.mix.approach_negative_fraction > 0 and n_hard:
                pushed = rng.random(n_hard) < self.mix.approach_negative_fraction
                R_pushed = record.grasp_rotations[pick_hard[pushed]].astype(np.float64)
                depth = rng.uniform(*self.mix.approach_push, size=int(pushed.sum()))
                R_hard[pushed] = R_pushed
                p_hard[pushed] = record.grasp_translations[pick_hard[pushed]] + depth[:, None] * R_pushed[:, :, 0]
            picks = np.concatenate([pick_pos, pick_fail])
            columns["R_OG"] += [record.grasp_rotations[picks].astype(np.float64), R_hard]
            columns["p_OG"] += [record.grasp_translations[picks].astype(np.float64), p_hard]
            # A hard negative keeps the joints of the positive it perturbs.
            columns["joints"] += [record.grasp_joints[picks].astype(np.float32), record.grasp_joints[pick_hard].astype(np.float32)]
            columns["label"] += [np.ones(n_pos), np.zeros(n_fail), np.zeros(n_hard)]
            columns["view"].append(first_view[k] + rng.integers(0, record.num_views, n_pos + n_fail + n_hard))
        views = np.concatenate(columns["view"])
        R_CG, p_CG = _centroid_frame(self.view_X_CO[views], np.concatenate(columns["R_OG"]), np.concatenate(columns["p_OG"]))
        return {"view": views, "rotation": R_CG.reshape(-1, 9), "translation": p_CG,
                "joints": np.concatenate(columns["joints"]), "label": np.concatenate(columns["label"])}

