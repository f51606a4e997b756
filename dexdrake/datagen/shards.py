"""Shard planning, shard generation (one work unit), plan files and shard validation for `dexdrake datagen`.

A run is planned before anything is generated: each object gets ``poses_per_object`` resting poses
(its stable poses with probability >= `PlanSettings.min_pose_probability`, most probable first,
cycled, each turned by a random yaw about the table normal), its grasp and view budgets are split over
those poses, and each pose's grasps are cut into blocks of at most ``grasps_per_shard``. One shard =
one object, one pose, one block of grasps and a share of that pose's views. The plan (settings +
shard list) is written to ``plan.json`` in the output directory first, so the same command run again
finds it, skips the shards that exist and validate, and regenerates missing or corrupt ones.

Every shard's seed is derived from (run seed, object name, pose slot, block), so a resumed or retried
shard produces exactly the data an uninterrupted run would have produced (the lift trial, the sampler
and the view sampling are all deterministic given their seeds).

Frames and units as in dexdrake.datagen.views and dexdrake.learning.dataset (metres, radians; grasps
X_OG in the object frame O, views X_CO in the centroid frame C).
"""

from __future__ import annotations

import dataclasses as dc
import json
import math
import os
import time
import zlib
from pathlib import Path

import numpy as np
from distributed import get_worker

from dexdrake.datagen.heuristic_sampler import sample_grasps_on_mesh
from dexdrake.datagen.lift_trial import LiftTrialConfig, run_lift_trial
from dexdrake.datagen.views import ViewConfig, ViewRenderer, object_pose_on_table
from dexdrake.errors import DexdrakeError
from dexdrake.learning import dataset
from dexdrake.learning.bps import NUM_BASIS_POINTS
from dexdrake.learning.dataset import SHARD_SUFFIX, ObjectRecord
from dexdrake.objects import get_object

PLAN_FILE = "plan.json"
PLAN_FORMAT = "dexdrake-datagen-plan"
PLAN_VERSION = 1
# Bumped whenever the labels change meaning (2: the datasheet-faithful Robotiq 3F lift trial, with the
# object's rise recorded; 3: the half-space table, on which objects no longer sink 7-10 mm); a resumed
# run regenerates shards written by another version.
GENERATOR_VERSION = "dexdrake-datagen/3"

# Test hooks (environment variables, read on the worker): "<shard name>:<marker file>" makes that
# shard's task kill its worker process (os._exit) once, the first time (the marker records it);
# "<shard name>" in FAIL makes that shard's task raise on every attempt.
CRASH_ONCE_ENV = "DEXDRAKE_DATAGEN_TEST_CRASH_ONCE"
FAIL_ENV = "DEXDRAKE_DATAGEN_TEST_FAIL"


@dc.dataclass(frozen=True)
class PlanSettings:
    """Everything that determines a run's data (not how it is run: workers, scheduler)."""

    # Seed of the whole run; each shard's seed derives from it.
    seed: int = 0
    # Library object names (or files), in order.
    objects: tuple[str, ...] = ()
    # Grasps sampled and executed per object (the sampler may find fewer on a small object).
    grasps_per_object: int = 200
    # Kept views per object (rendered partial clouds).
    views_per_object: int = 50
    # Resting poses per object (stable poses x yaw angles).
    poses_per_object: int = 4
    # At most this many grasps per shard (a shard is the unit of work, retry and resume).
    grasps_per_shard: int = 50
    # Stable poses less probable than this are not used (unless none is more probable).
    min_pose_probability: float = 0.05
    # Camera model and view sampling, as a plain dict of ViewConfig fields (defaults when empty).
    view_config: dict = dc.field(default_factory=dict)
    # The lift trial that labels the grasps: `LiftTrialConfig` fields that differ from the code's
    # default trial, as plain JSON values (empty: the default trial). Stored in plan.json only when
    # not empty, so plans written before the field existed still resume.
    trial: dict = dc.field(default_factory=dict)

    def to_json(self) -> dict:
        data = dc.asdict(self)
        data["objects"] = list(self.objects)
        data["view_config"] = _json_values(self.view_config)
        if self.trial:
            data["trial"] = _json_values(self.trial)
        else:
            del data["trial"]
        return data


def _json_values(values: dict) -> dict:
    """``values`` with tuples as lists (how JSON stores them, so a stored plan compares equal)."""
    return {key: list(value) if isinstance(value, tuple) else value for key, value in values.items()}


def trial_overrides(**changes) -> dict:
    """The `PlanSettings.trial` dict for these `LiftTrialConfig` changes: only values that differ from
    the default trial are kept, so ``--contact point`` plans the same run as no flag. Unknown or bad
    values raise `DexdrakeError` naming them."""
    default = dc.asdict(trial_config({}))
    trial_config(changes)  # validates names and values
    return {key: value for key, value in _json_values(changes).items()
            if _json_values({key: default[key]})[key] != value}


def trial_config(trial: dict | None) -> LiftTrialConfig:
    """The `LiftTrialConfig` that a plan's ``trial`` overrides describe (the default trial when empty)."""
    overrides = dict(trial or {})
    known = {field.name for field in dc.fields(LiftTrialConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise DexdrakeError(f"the datagen plan names unknown lift trial settings {', '.join(map(repr, unknown))}; "
                            f"known: {', '.join(sorted(known))}")
    for key, value in overrides.items():
        if isinstance(value, list):
            overrides[key] = tuple(value)
    return LiftTrialConfig(**overrides)


def trial_description(config: LiftTrialConfig) -> dict:
    """Every field of a lift trial's settings as JSON values: what a shard records of the trial that
    labelled it (attribute ``meta_trial``) and what a resumed run compares it with."""
    return _json_values(dc.asdict(config))


def trial_differences(recorded: dict, expected: dict) -> list[str]:
    """Settings (present in both) whose values differ, as "name recorded -> expected" strings. A setting
    only one side knows (added to or removed from `LiftTrialConfig` since) is not a difference: its
    default is the earlier behaviour."""
    return [f"{key} {recorded[key]!r} -> {expected[key]!r}"
            for key in sorted(set(recorded) & set(expected)) if recorded[key] != expected[key]]


@dc.dataclass(frozen=True)
class ShardSpec:
    """One unit of work. yaw in rad; seed a 32-bit integer derived from the run seed."""

    name: str
    object_name: str
    # What the worker passes to get_object: the library name or the object file given on the command line.
    source: str
    split: str
    pose_slot: int
    stable_pose_index: int
    yaw: float
    block: int
    num_grasps: int
    num_views: int
    seed: int


@dc.dataclass(frozen=True)
class RunPlan:
    settings: PlanSettings
    shards: tuple[ShardSpec, ...]

    def to_json(self) -> dict:
        return {"format": PLAN_FORMAT, "format_version": PLAN_VERSION, "settings": self.settings.to_json(),
                "shards": [dc.asdict(spec) for spec in self.shards]}


def _name_hash(text: str) -> int:
    return zlib.crc32(text.encode("utf-8")) & 0xFFFFFFFF


def derive_seed(run_seed: int, object_name: str, *indices: int) -> int:
    """A 32-bit seed from the run seed, an object name and integer indices (stable across processes)."""
    sequence = np.random.SeedSequence([int(run_seed) & 0xFFFFFFFF, _name_hash(object_name), *map(int, indices)])
    return int(sequence.generate_state(1)[0])


def _split_evenly(total: int, parts: int) -> list[int]:
    base, extra = divmod(int(total), int(parts))
    return [base + (1 if k < extra else 0) for k in range(parts)]


def _shard_stem(object_name: str) -> str:
    stem = "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in object_name)
    return stem.strip("_-.") or "object"


def plan_run(objects, settings: PlanSettings) -> RunPlan:
    """The shard list for `objects`: ObjectModels loaded from ``settings.objects`` (same order)."""
    for label, value in (("grasps per object", settings.grasps_per_object),
                         ("poses per object", settings.poses_per_object),
                         ("grasps per shard", settings.grasps_per_shard)):
        if value < 1:
            raise DexdrakeError(f"{label} must be at least 1 (got {value})")
    if settings.views_per_object < 0:
        raise DexdrakeError(f"views per object must be at least 0 (got {settings.views_per_object})")
    if not objects:
        raise DexdrakeError("no objects to generate data for; pass --objects NAMES or a split with objects")
    shards: list[ShardSpec] = []
    stems: dict[str, str] = {}
    if len(objects) != len(settings.objects):
        raise ValueError("plan_run needs one ObjectModel per entry of settings.objects")
    for source, obj in zip(settings.objects, objects):
        stem = _shard_stem(obj.name)
        if stem in stems:
            raise DexdrakeError(f"objects {stems[stem]!r} and {obj.name!r} map to the same shard name; pass each object once")
        stems[stem] = obj.name
        poses = obj.stable_poses()
        usable = [k for k, (_, probability) in enumerate(poses) if probability >= settings.min_pose_probability]
        usable = usable or [0]
        yaw_rng = np.random.default_rng(derive_seed(settings.seed, obj.name, 0xA11))
        grasps = _split_evenly(settings.grasps_per_object, settings.poses_per_object)
        views = _split_evenly(settings.views_per_object, settings.poses_per_object)
        for slot in range(settings.poses_per_object):
            yaw = float(yaw_rng.uniform(0.0, 2.0 * math.pi))
            blocks = max(1, math.ceil(grasps[slot] / settings.grasps_per_shard))
            block_grasps = _split_evenly(grasps[slot], blocks)
            block_views = _split_evenly(views[slot], blocks)
            for block in range(blocks):
                if block_grasps[block] == 0 and block_views[block] == 0:
                    continue
                shards.append(ShardSpec(
                    name=f"{stem}-p{slot:02d}-b{block:03d}", object_name=obj.name, source=str(source), split=obj.split,
                    pose_slot=slot, stable_pose_index=usable[slot % len(usable)], yaw=round(yaw, 9),
                    block=block, num_grasps=block_grasps[block], num_views=block_views[block],
                    seed=derive_seed(settings.seed, obj.name, slot, block)))
    return RunPlan(settings=settings, shards=tuple(shards))


def write_plan(directory, plan: RunPlan) -> Path:
    """Write plan.json atomically into `directory`."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / PLAN_FILE
    temporary = directory / f".{PLAN_FILE}.{os.getpid()}.tmp"
    temporary.write_text(json.dumps(plan.to_json(), indent=1) + "\n")
    os.replace(temporary, path)
    return path


def read_plan(directory) -> dict | None:
    """The stored plan's JSON, or None when the directory has none."""
    path = Path(directory) / PLAN_FILE
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise DexdrakeError(f"{path} is not a readable plan ({error}); delete it to start that run afresh") from None
    if data.get("format") != PLAN_FORMAT:
        raise DexdrakeError(f"{path} is not a dexdrake datagen plan; use another --out directory")
    return data


def load_or_write_plan(directory, plan: RunPlan) -> bool:
    """Write `plan` unless `directory` already holds the same one; -> True when resuming an existing plan.

    A stored plan with other settings is an error naming the differing settings.
    """
    stored = read_plan(directory)
    if stored is None:
        write_plan(directory, plan)
        return False
    new = plan.to_json()
    if stored == new:
        return True
    old_settings, new_settings = stored.get("settings", {}), new["settings"]
    differing = [f"{key} {old_settings.get(key)!r} -> {new_settings.get(key)!r}"
                 for key in sorted(set(old_settings) | set(new_settings)) if old_settings.get(key) != new_settings.get(key)]
    detail = "; ".join(differing) if differing else "the shard list differs (another dexdrake version?)"
    raise DexdrakeError(f"{Path(directory)} holds a datagen run with other settings ({detail}); "
                        "rerun with the same arguments to resume it, or pass a new --out directory")


def _read_shard_file(path: Path):
    reader = getattr(dataset, "read_shard", None) or dataset._read_shard
    return reader(path)


def load_shard(directory, spec: ShardSpec, trial: dict | None = None):
    """-> (reason, attributes, record): reason is None when shard `spec` exists, opens and matches the
    plan (then attributes and its ObjectRecord are returned), else the problem in words ("missing", ...).

    ``trial`` (a `trial_description`) is the lift trial the plan labels with: a shard that recorded
    another one (``meta_trial``) does not match. Shards written before trials were recorded are judged
    by their generator version alone."""
    path = Path(directory) / f"{spec.name}{SHARD_SUFFIX}"
    if not path.exists():
        return "missing", None, None
    try:
        attributes, records = _read_shard_file(path)
    except DexdrakeError as error:
        return f"unreadable: {error}", None, None
    if len(records) != 1 or records[0].name != spec.object_name:
        return f"holds objects {[r.name for r in records]}, the plan says {spec.object_name!r}", None, None
    if int(attributes.get("meta_shard_seed", -1)) != spec.seed:
        return "was written by a different plan (seed mismatch)", None, None
    if attributes.get("generator_version") != GENERATOR_VERSION:
        return (f"was written by {attributes.get('generator_version')!r}, not {GENERATOR_VERSION!r} "
                "(another lift trial)"), None, None
    if trial is not None and "meta_trial" in attributes:
        try:
            recorded = json.loads(attributes["meta_trial"])
        except ValueError:
            return "records an unreadable lift trial (meta_trial)", None, None
        differences = trial_differences(recorded, trial)
        if differences:
            return f"was labelled by another lift trial ({'; '.join(differences)})", None, None
    record = records[0]
    if record.num_grasps > spec.num_grasps or record.num_views > spec.num_views:
        return "holds more grasps or views than planned", None, None
    return None, attributes, record


def validate_shard(directory, spec: ShardSpec, trial: dict | None = None) -> str | None:
    """None when shard `spec` exists on disk, opens and matches the plan (and the lift trial ``trial``,
    see `load_shard`); else the reason, in words."""
    return load_shard(directory, spec, trial)[0]


def check_shards(directory, plan: RunPlan) -> tuple[list[ShardSpec], list[ShardSpec], dict[str, str]]:
    """-> (finished, to_generate, corrupt {name: reason}); missing shards are in to_generate, not corrupt."""
    finished, pending, corrupt = [], [], {}
    trial = trial_description(trial_config(plan.settings.trial))
    for spec in plan.shards:
        reason = validate_shard(directory, spec, trial)
        if reason is None:
            finished.append(spec)
        else:
            pending.append(spec)
            if reason != "missing":
                corrupt[spec.name] = reason
    return finished, pending, corrupt


def _test_hooks(name: str) -> None:
    crash = os.environ.get(CRASH_ONCE_ENV, "")
    if crash:
        target, _, marker = crash.partition(":")
        if target == name and marker and not Path(marker).exists():
            Path(marker).write_text(f"crashed pid {os.getpid()}\n")
            os._exit(17)
    if name in os.environ.get(FAIL_ENV, "").split(","):
        raise RuntimeError(f"shard {name} failed on purpose ({FAIL_ENV})")


def generate_shard(spec: ShardSpec, view_config: dict | None = None, trial: dict | None = None):
    """Run one shard: sample + execute its grasps in the lift trial ``trial`` (`PlanSettings.trial`
    overrides; the default trial when None) and render its views. -> (ObjectRecord, stats dict); the
    stats hold the trial's settings (``trial``, JSON), which the shard keeps as ``meta_trial``.

    Runs on a Dask worker (or in-process). The same spec gives the same record.
    """
    start = time.perf_counter()
    config = trial_config(trial)
    obj = get_object(spec.source)
    X_TO = obj.stable_poses()[spec.stable_pose_index][0]
    grasp_seed, view_seed = np.random.SeedSequence(spec.seed).spawn(2)
    candidates = sample_grasps_on_mesh(obj.surface_mesh(), spec.num_grasps, np.random.default_rng(grasp_seed),
                                       X_TO=X_TO)
    rotations, translations, joints, outcomes, rises = [], [], [], [], []
    trial_start = time.perf_counter()
    for index in range(len(candidates)):
        X_OG = np.eye(4)
        X_OG[:3, :3] = candidates.rotations[index]
        X_OG[:3, 3] = candidates.translations[index]
        result = run_lift_trial(obj, X_OG, candidates.joints[index], stable_pose_index=spec.stable_pose_index,
                                yaw=spec.yaw, config=config)
        rotations.append(X_OG[:3, :3])
        translations.append(X_OG[:3, 3])
        joints.append(result.joints)
        outcomes.append(result.outcome)
        rises.append(result.object_rise)
        if index == 0:
            _test_hooks(spec.name)
    if len(candidates) == 0:
        _test_hooks(spec.name)
    trial_time = time.perf_counter() - trial_start

    view_start = time.perf_counter()
    views, skipped = [], {}
    if spec.num_views:
        renderer = ViewRenderer(obj, object_pose_on_table(X_TO, spec.yaw), ViewConfig(**_view_kwargs(view_config)))
        views, skipped = renderer.sample_views(spec.num_views, np.random.default_rng(view_seed))
    view_time = time.perf_counter() - view_start

    record = ObjectRecord(
        name=obj.name, split=obj.split,
        grasp_rotations=np.array(rotations).reshape(-1, 3, 3), grasp_translations=np.array(translations).reshape(-1, 3),
        grasp_joints=np.array(joints).reshape(-1, 12), grasp_outcomes=np.array(outcomes, dtype=str),
        grasp_rise=np.array(rises, dtype=np.float32),
        view_bps=np.array([v.bps for v in views], dtype=np.float32).reshape(-1, NUM_BASIS_POINTS),
        view_X_CO=np.array([v.X_CO for v in views]).reshape(-1, 4, 4),
        view_X_WCamera=np.array([v.X_WCamera for v in views]).reshape(-1, 4, 4),
        seed=spec.seed)
    stats = {
        "shard_seed": spec.seed, "stable_pose_index": spec.stable_pose_index, "yaw": spec.yaw,
        "requested_grasps": spec.num_grasps, "requested_views": spec.num_views,
        "trials": record.num_grasps, "views": record.num_views,
        "trial_time": round(trial_time, 4), "view_time": round(view_time, 4),
        "wall_time": round(time.perf_counter() - start, 4), "worker": _worker_name(),
        "trial": json.dumps(trial_description(config), sort_keys=True),
    }
    for reason, count in skipped.items():
        stats[f"views_skipped_{reason}"] = int(count)
    return record, stats


def _view_kwargs(view_config: dict | None) -> dict:
    kwargs = dict(view_config or {})
    for key, value in kwargs.items():
        if isinstance(value, list):
            kwargs[key] = tuple(value)
    return kwargs


def _worker_name() -> str:
    try:
        return str(get_worker().address)
    except ValueError:  # not in a Dask worker
        return f"pid {os.getpid()}"
