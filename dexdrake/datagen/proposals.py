"""`dexdrake datagen --proposals MODEL`: label the proposals a generator (and the heuristic) make for
rendered scenes by executing them, as a dataset of their own (the evaluator's training mix and report).

A run is planned like a grasp-data run (dexdrake.datagen.shards): each object gets ``poses_per_object``
resting poses (its stable poses of probability >= `ProposalSettings.min_pose_probability`, most probable
first, cycled, each turned by a random yaw), its ``scenes_per_object`` are split over them, and each
pose's scenes are cut into shards of at most ``scenes_per_shard``. One scene of a shard:

1. a camera pose (`views.sample_camera_pose`, re-drawn up to ``max_view_attempts`` times until the
   segmented cloud has ``min_points``), its depth image and the RANSAC table plane (the evaluation's
   scene, dexdrake.evaluation.sample_scene);
2. the generator of MODEL samples ``candidates`` grasps on the view's BPS (as `dexdrake evaluate`'s
   dexgan methods do), the scene check (dexdrake.scene_check) drops those whose hand meets the table,
   the cloud or occluded space, and the first ``generated_per_scene`` survivors (in draw order: a
   random subset) are kept;
3. the heuristic sampler draws ``candidates`` grasps on the observed cloud (as the heuristic methods
   do), the same check runs, and the first ``heuristic_per_scene`` survivors are kept;
3b. with ``part_aimed_per_scene`` and an object of several named parts: one part the view sees (at
   least MIN_PART_POINTS of its points, chosen at random), the heuristic sampler's ``candidates`` grasps
   aimed at its points (`dexdrake.affordance.part_grasps`, as the task-oriented stage adds them), the
   same check, and the first ``part_aimed_per_scene`` survivors are kept;
4. every kept grasp is executed by the lift trial at the scene's resting pose and yaw, by the guarded
   approach of `dexdrake evaluate` (``approach_distance`` behind the grasp; the labels are those of the
   benchmark's execution).

A shard stores the grasps in the object frame (X_OG), their outcomes and rises, the scenes as views
(BPS, X_CO, X_WCamera) and, per grasp, its scene and proposer (dexdrake.learning.proposal_data). Shards
are written atomically by this process as they come back from the Dask workers; the plan (plan.json)
holds the settings, including a fingerprint of MODEL's generator weights, so a rerun of the same
command resumes (finished shards are kept, missing or corrupt ones regenerated) and a run with another
model or other settings is refused. A shard's seed derives from (run seed, object, pose slot, block):
the same spec gives the same shard.
"""

from __future__ import annotations

import dataclasses as dc
import hashlib
import json
import math
import multiprocessing
import os
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from dexdrake.datagen import runner, shards as shard_lib
from dexdrake.datagen.lift_trial import run_lift_trial
from dexdrake.datagen.runner import SUMMARY_JSON, SUMMARY_MD
from dexdrake.datagen.temporaries import TEMPORARY_NAME, _process_is_running
from dexdrake.datagen.views import ViewConfig, ViewRenderer, object_pose_on_table, sample_camera_pose
from dexdrake.errors import DexdrakeError
from dexdrake.evaluation import (
    EvaluationConfig,
    MethodSuite,
    TrialScene,
    _with_depth,
    grasps_camera_to_object,
    grasps_centroid_to_object,
)
from dexdrake.learning.bps import NUM_BASIS_POINTS, PointCloudError
from dexdrake.learning.dataset import OUTCOMES, SHARD_SUFFIX, ObjectRecord
from dexdrake.learning.proposal_data import (
    PROPOSERS,
    STAGING_PREFIX,
    ProposalRecord,
    read_proposal_shard,
    write_proposal_shard,
)
from dexdrake.objects import get_object
from dexdrake.paths import GENERATOR_SUBDIR, pretrained_dir

# Bumped whenever the proposal labels change meaning (2: the lift trial's half-space table); a resumed
# run regenerates shards of another version.
PROPOSAL_GENERATOR_VERSION = "dexdrake-proposals/2"
# The execution that labels the proposals, stored in every shard as meta_label_version (absent: 1).
# Bumped when a change to the trial or to the hand's commands alters some outcomes without changing what a
# proposal is; `dexdrake datagen --relabel` (dexdrake.datagen.relabel) brings older shards to it.
# 2: session 20's preshape command (dexdrake.hand.joints_to_command, docs/trials.md section 7).
LABEL_VERSION = 2
LABEL_VERSION_ATTRIBUTE = "meta_label_version"
# `--proposals pretrained`: the shipped model (dexdrake/learning/pretrained/).
PRETRAINED = "pretrained"
# Salts of the proposal run's random streams, so its scenes are not the grasp data's.
_YAW_SALT = 0x9E0A
_SHARD_SALT = 0x9E0B


@dc.dataclass(frozen=True)
class ProposalSettings:
    """Everything that determines a proposal run's data (not how it runs: workers, scheduler)."""

    # The generator's model directory as given ("pretrained" = the shipped model).
    model: str = PRETRAINED
    # sha256 (first 16 hex digits) of the generator's config.yaml and weights.pt: another model, another run.
    model_fingerprint: str = ""
    # Seed of the whole run; each shard's seed derives from it.
    seed: int = 0
    # Library object names (or files), in order.
    objects: tuple[str, ...] = ()
    # Resting poses per object (stable poses x yaw angles).
    poses_per_object: int = 5
    # Scenes (one rendered view each) per object, split over its resting poses.
    scenes_per_object: int = 40
    # At most this many scenes per shard (the unit of work, retry and resume).
    scenes_per_shard: int = 4
    # Generated grasps kept (after the scene check) and executed per scene.
    generated_per_scene: int = 8
    # Heuristic grasps kept (after the scene check) and executed per scene.
    heuristic_per_scene: int = 4
    # Heuristic grasps aimed at one named part (module docstring, step 3b) kept and executed per scene;
    # objects with one part get none. Not stored in plan.json while 0 (plans made before it stay valid).
    part_aimed_per_scene: int = 0
    # Candidates drawn per scene and method before the scene check (dexdrake evaluate's batch).
    candidates: int = 200
    # The guarded approach of the executing lift trial (m); dexdrake evaluate's default.
    approach_distance: float = 0.025
    # How far past each grasp that approach may go on until contact (m; LiftTrialConfig.approach_overshoot).
    # Not stored in plan.json while 0 (plans made before it stay valid).
    approach_overshoot: float = 0.0
    # The scene check on the candidates (false: the ablation; every drawn candidate may be kept).
    scene_check: bool = True
    # Camera draws per scene until the segmented cloud has enough points.
    max_view_attempts: int = 8
    # Stable poses less probable than this are not used (unless none is more probable).
    min_pose_probability: float = 0.05
    # Camera model and view sampling, as a plain dict of ViewConfig fields (defaults when empty).
    view_config: dict = dc.field(default_factory=dict)

    def to_json(self) -> dict:
        data = dc.asdict(self)
        for key in ("part_aimed_per_scene", "approach_overshoot"):
            if not data[key]:
                del data[key]
        data["kind"] = "proposals"
        data["objects"] = list(self.objects)
        data["view_config"] = {key: list(value) if isinstance(value, tuple) else value
                               for key, value in self.view_config.items()}
        return data


@dc.dataclass(frozen=True)
class ProposalPlan:
    """The settings and the shard list (shards.ShardSpec: num_views = scenes, num_grasps = the most
    grasps its scenes can keep)."""

    settings: ProposalSettings
    shards: tuple[shard_lib.ShardSpec, ...]

    def to_json(self) -> dict:
        return {"format": shard_lib.PLAN_FORMAT, "format_version": shard_lib.PLAN_VERSION,
                "settings": self.settings.to_json(), "shards": [dc.asdict(spec) for spec in self.shards]}


def resolve_model(model: str) -> Path:
    """The model directory `model` names ("pretrained": the shipped one); DexdrakeError without a generator."""

    directory = pretrained_dir() if model == PRETRAINED else Path(model)
    if not (directory / GENERATOR_SUBDIR / "config.yaml").is_file():
        raise DexdrakeError(f"--proposals {model}: {directory} has no {GENERATOR_SUBDIR}/ checkpoint; pass a model "
                            f"folder of `dexdrake train` (with {GENERATOR_SUBDIR}/) or '{PRETRAINED}'")
    return directory.resolve()


def model_fingerprint(directory) -> str:
    """16 hex digits of sha256 over the generator checkpoint's config.yaml and weights.pt."""

    digest = hashlib.sha256()
    for name in ("config.yaml", "weights.pt"):
        path = Path(directory) / GENERATOR_SUBDIR / name
        if path.is_file():
            with open(path, "rb") as stream:
                for block in iter(lambda: stream.read(1 << 20), b""):
                    digest.update(block)
    return digest.hexdigest()[:16]


def plan_proposals(objects, settings: ProposalSettings) -> ProposalPlan:
    """The shard list for `objects` (ObjectModels of ``settings.objects``, same order)."""
    for label, value in (("poses per object", settings.poses_per_object),
                         ("scenes per object", settings.scenes_per_object),
                         ("scenes per shard", settings.scenes_per_shard), ("candidates", settings.candidates),
                         ("view attempts", settings.max_view_attempts)):
        if value < 1:
            raise DexdrakeError(f"{label} must be at least 1 (got {value})")
    counts = (settings.generated_per_scene, settings.heuristic_per_scene, settings.part_aimed_per_scene)
    if min(counts) < 0 or sum(counts) < 1:
        raise DexdrakeError("keep at least one grasp per scene: --generated-per-scene, --heuristic-per-scene and "
                            f"--part-aimed-per-scene are >= 0 and not all 0 (got {', '.join(map(str, counts))})")
    if not math.isfinite(settings.approach_distance) or settings.approach_distance < 0:
        raise DexdrakeError(f"the approach distance must be >= 0 m (got {settings.approach_distance})")
    if not 0.0 <= settings.approach_overshoot <= 0.1:
        raise DexdrakeError(f"the approach overshoot must be within [0, 0.1] m (got {settings.approach_overshoot})")
    if not objects:
        raise DexdrakeError("no objects to propose grasps for; pass --objects NAMES or a split with objects")
    if len(objects) != len(settings.objects):
        raise ValueError("plan_proposals needs one ObjectModel per entry of settings.objects")
    per_scene = sum(counts)
    shards, stems = [], {}
    for source, obj in zip(settings.objects, objects):
        stem = shard_lib._shard_stem(obj.name)
        if stem in stems:
            raise DexdrakeError(f"objects {stems[stem]!r} and {obj.name!r} map to the same shard name; pass each object once")
        stems[stem] = obj.name
        poses = obj.stable_poses()
        usable = [k for k, (_, probability) in enumerate(poses) if probability >= settings.min_pose_probability] or [0]
        yaw_rng = np.random.default_rng(shard_lib.derive_seed(settings.seed, obj.name, _YAW_SALT))
        scenes = shard_lib._split_evenly(settings.scenes_per_object, settings.poses_per_object)
        for slot in range(settings.poses_per_object):
            yaw = float(yaw_rng.uniform(0.0, 2.0 * math.pi))
            if scenes[slot] == 0:
                continue
            blocks = math.ceil(scenes[slot] / settings.scenes_per_shard)
            for block, count in enumerate(shard_lib._split_evenly(scenes[slot], blocks)):
                shards.append(shard_lib.ShardSpec(
                    name=f"{stem}-p{slot:02d}-s{block:03d}", object_name=obj.name, source=str(source), split=obj.split,
                    pose_slot=slot, stable_pose_index=usable[slot % len(usable)], yaw=round(yaw, 9), block=block,
                    num_grasps=count * per_scene, num_views=count,
                    seed=shard_lib.derive_seed(settings.seed, obj.name, _SHARD_SALT, slot, block)))
    return ProposalPlan(settings=settings, shards=tuple(shards))


# --- one shard (runs on a Dask worker) ------------------------------------------------------------

# A part is aimed at only when the scene's cloud holds at least this many of its points.
MIN_PART_POINTS = 20


# Per worker process: the loaded MethodSuite of (model directory, fingerprint, config).
_SUITES: dict = {}


def _evaluation_config(settings: ProposalSettings):
    return EvaluationConfig(batch=settings.candidates, max_view_attempts=settings.max_view_attempts,
                            view=ViewConfig(**shard_lib._view_kwargs(settings.view_config)),
                            approach_distance=settings.approach_distance,
                            approach_overshoot=settings.approach_overshoot, scene_check=settings.scene_check)


def _suite(model_dir: str, settings: ProposalSettings):
    key = (str(model_dir), settings.model_fingerprint, settings.candidates, settings.approach_distance,
           settings.approach_overshoot,
           settings.scene_check, settings.max_view_attempts, json.dumps(settings.to_json()["view_config"], sort_keys=True))
    if key not in _SUITES:
        _SUITES.clear()

        if multiprocessing.parent_process() is not None:  # a worker process: one core each, as datagen's

            torch.set_num_threads(1)
        _SUITES[key] = MethodSuite(["dexgan", "heuristic"], model_dir, _evaluation_config(settings))
    return _SUITES[key]


def _scene(obj, renderer, spec, rng, config, index: int):
    """The evaluation's TrialScene of one camera draw loop, or None when no draw shows enough of the object."""

    for _ in range(config.max_view_attempts):
        X_WCamera = sample_camera_pose(rng, renderer.p_WCenter, config.view)
        points_Camera = renderer.object_cloud(X_WCamera)
        if len(points_Camera) >= config.view.min_points:
            scene = TrialScene(obj.name, index, spec.stable_pose_index, spec.yaw, renderer.X_WO, X_WCamera, points_Camera)
            return _with_depth(scene, renderer) if config.scene_check else scene
    return None


def _part_aimed(obj, scene, suite, settings: ProposalSettings, rng: np.random.Generator, stats: dict):
    """The scene's part-aimed proposals in O (step 3b of the module docstring), or None when the view
    sees no part well enough or none passes the check; counts into ``stats``."""
    from dexdrake.affordance.part_grasps import part_grasps  # lazy: open3d, only for part-aimed runs
    from dexdrake.affordance.truth import true_point_parts

    X_WC = np.asarray(scene.X_WCamera, dtype=float)
    points_W = scene.points_Camera @ X_WC[:3, :3].T + X_WC[:3, 3]
    labels = true_point_parts(obj, scene.X_WO, points_W)
    visible = [k for k in range(len(obj.part_names)) if np.count_nonzero(labels == k) >= MIN_PART_POINTS]
    if not visible:
        return None
    part = int(rng.choice(visible))
    aimed_W = part_grasps(points_W, labels == part, settings.candidates, rng, p_W_camera=X_WC[:3, 3], table_height=0.0)
    stats["part_candidates"] += len(aimed_W)
    if not len(aimed_W):
        return None
    passed = suite._checked(aimed_W.transformed(np.linalg.inv(X_WC), "camera"), scene, None, {})
    stats["part_passed_check"] += len(passed)
    if not len(passed):
        return None
    return grasps_camera_to_object(passed[:settings.part_aimed_per_scene], scene.X_WO, X_WC)


def generate_proposal_shard(spec: shard_lib.ShardSpec, settings: ProposalSettings, model_dir: str):
    """Run one shard (module docstring) -> (ProposalRecord, stats dict). The same spec, settings and
    model give the same record."""

    start = time.perf_counter()
    suite = _suite(model_dir, settings)
    config = suite.config
    lift_config = config.lift_config()
    obj = get_object(spec.source)
    X_WO = object_pose_on_table(obj.stable_poses()[spec.stable_pose_index][0], spec.yaw)
    renderer = ViewRenderer(obj, X_WO, config.view)
    columns = {key: [] for key in ("R_OG", "p_OG", "joints", "outcome", "rise", "view", "proposer")}
    views = {"bps": [], "X_CO": [], "X_WCamera": []}
    stats = {"scenes_skipped": 0, "trial_time": 0.0}
    for name in PROPOSERS:
        stats[f"{name}_candidates"] = 0
        stats[f"{name}_passed_check"] = 0
    first_trial = True
    for index, sequence in enumerate(np.random.SeedSequence(spec.seed).spawn(spec.num_views)):
        camera_seq, heuristic_seq, latent_seq = sequence.spawn(3)
        scene = _scene(obj, renderer, spec, np.random.default_rng(camera_seq), config, index)
        if scene is None:
            stats["scenes_skipped"] += 1
            continue
        try:
            bps_vector, X_CameraCentroid = suite.encode(scene.points_Camera)
        except PointCloudError:
            stats["scenes_skipped"] += 1
            continue
        X_CO = np.linalg.inv(scene.X_WCamera @ X_CameraCentroid) @ X_WO
        kept = []
        if settings.generated_per_scene:
            drawn = suite._generate("generator", bps_vector, settings.candidates, int(latent_seq.generate_state(1)[0]))
            passed = suite._checked(drawn, scene, X_CameraCentroid, {})
            stats["generator_candidates"] += len(drawn)
            stats["generator_passed_check"] += len(passed)
            kept.append((0, grasps_centroid_to_object(passed[:settings.generated_per_scene], X_CO)))
        if settings.heuristic_per_scene:
            drawn = suite._heuristic(scene, settings.candidates, np.random.default_rng(heuristic_seq))
            passed = suite._checked(drawn, scene, None, {}) if drawn is not None else None
            stats["heuristic_candidates"] += 0 if drawn is None else len(drawn)
            if passed is not None and len(passed):
                stats["heuristic_passed_check"] += len(passed)
                kept.append((1, grasps_camera_to_object(passed[:settings.heuristic_per_scene], X_WO, scene.X_WCamera)))
        if settings.part_aimed_per_scene and len(obj.part_names) > 1:
            part_seq, = sequence.spawn(1)
            aimed = _part_aimed(obj, scene, suite, settings, np.random.default_rng(part_seq), stats)
            if aimed is not None:
                kept.append((PROPOSERS.index("part"), aimed))
        view = len(views["bps"])
        views["bps"].append(np.asarray(bps_vector, dtype=np.float32))
        views["X_CO"].append(X_CO)
        views["X_WCamera"].append(np.asarray(scene.X_WCamera, dtype=float))
        trial_start = time.perf_counter()
        for proposer, grasps_O in kept:
            poses = grasps_O.poses
            for k in range(len(grasps_O)):
                result = run_lift_trial(obj, poses[k], grasps_O.joints[k], stable_pose_index=spec.stable_pose_index,
                                        yaw=spec.yaw, config=lift_config)
                columns["R_OG"].append(poses[k][:3, :3])
                columns["p_OG"].append(poses[k][:3, 3])
                columns["joints"].append(result.joints)
                columns["outcome"].append(result.outcome)
                columns["rise"].append(result.object_rise)
                columns["view"].append(view)
                columns["proposer"].append(proposer)
                if first_trial:
                    shard_lib._test_hooks(spec.name)
                    first_trial = False
        stats["trial_time"] += time.perf_counter() - trial_start
    if first_trial:
        shard_lib._test_hooks(spec.name)

    dim = suite.bps_dim or NUM_BASIS_POINTS
    record = ObjectRecord(
        name=obj.name, split=obj.split,
        grasp_rotations=np.array(columns["R_OG"]).reshape(-1, 3, 3),
        grasp_translations=np.array(columns["p_OG"]).reshape(-1, 3),
        grasp_joints=np.array(columns["joints"]).reshape(-1, 12),
        grasp_outcomes=np.array(columns["outcome"], dtype=str), grasp_rise=np.array(columns["rise"], dtype=np.float32),
        view_bps=np.array(views["bps"], dtype=np.float32).reshape(-1, dim),
        view_X_CO=np.array(views["X_CO"]).reshape(-1, 4, 4), view_X_WCamera=np.array(views["X_WCamera"]).reshape(-1, 4, 4),
        seed=spec.seed)
    proposals = ProposalRecord(record, np.array(columns["view"], dtype=np.int64),
                               np.array(columns["proposer"], dtype=np.uint8))
    stats.update({
        "shard_seed": spec.seed, "stable_pose_index": spec.stable_pose_index, "yaw": spec.yaw,
        "requested_views": spec.num_views, "views": record.num_views, "trials": record.num_grasps,
        "model_fingerprint": settings.model_fingerprint, "approach_distance": settings.approach_distance,
        "label_version": LABEL_VERSION,
        "trial_time": round(stats["trial_time"], 4), "wall_time": round(time.perf_counter() - start, 4),
        "worker": shard_lib._worker_name(),
    })
    return proposals, stats


# --- validation, the run, the summary ------------------------------------------------------------


def load_proposal_shard(directory, spec: shard_lib.ShardSpec):
    """-> (reason, attributes, ProposalRecord): reason None when shard `spec` exists, reads as a proposal
    shard and matches the plan, else the problem in words ("missing", ...)."""

    path = Path(directory) / f"{spec.name}{SHARD_SUFFIX}"
    if not path.exists():
        return "missing", None, None
    try:
        attributes, proposals = read_proposal_shard(path)
    except DexdrakeError as error:
        return f"unreadable: {error}", None, None
    if proposals.name != spec.object_name:
        return f"holds object {proposals.name!r}, the plan says {spec.object_name!r}", None, None
    if int(attributes.get("meta_shard_seed", -1)) != spec.seed:
        return "was written by a different plan (seed mismatch)", None, None
    if attributes.get("generator_version") != PROPOSAL_GENERATOR_VERSION:
        return f"was written by {attributes.get('generator_version')!r}, not {PROPOSAL_GENERATOR_VERSION!r}", None, None
    if proposals.num_grasps > spec.num_grasps or proposals.num_scenes > spec.num_views:
        return "holds more grasps or scenes than planned", None, None
    return None, attributes, proposals


def check_proposal_shards(directory, plan: ProposalPlan):
    """-> (finished, to_generate, corrupt {name: reason}); missing shards are in to_generate, not corrupt."""
    finished, pending, corrupt = [], [], {}
    for spec in plan.shards:
        reason = load_proposal_shard(directory, spec)[0]
        if reason is None:
            finished.append(spec)
        else:
            pending.append(spec)
            if reason != "missing":
                corrupt[spec.name] = reason
    return finished, pending, corrupt


def remove_stale_staging(directory) -> list[Path]:
    """Delete the staging folders an interrupted proposal run left in `directory` (those whose writing
    process is gone); -> the removed folders."""

    removed = []
    for path in sorted(Path(directory).glob(f"{STAGING_PREFIX}*.tmp")) if Path(directory).is_dir() else ():
        match = TEMPORARY_NAME.match(path.name)
        if path.is_dir() and match and not _process_is_running(int(match.group(1))):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


def read_proposal_plan(directory) -> ProposalPlan:
    """The ProposalPlan stored in `directory`'s plan.json; DexdrakeError when it holds none."""
    stored = shard_lib.read_plan(directory)
    if stored is None or stored.get("settings", {}).get("kind") != "proposals":
        raise DexdrakeError(f"{directory} holds no proposal run (no proposal plan.json); make one with "
                            "`dexdrake datagen --proposals MODEL --out DIR`")
    values = {key: value for key, value in stored["settings"].items() if key != "kind"}
    values["objects"] = tuple(values["objects"])
    return ProposalPlan(settings=ProposalSettings(**values),
                        shards=tuple(shard_lib.ShardSpec(**spec) for spec in stored["shards"]))


@dc.dataclass
class ProposalOptions:
    """One proposal run. Only `settings` (and the model it names) determines the data."""

    out: Path
    settings: ProposalSettings
    # The model directory the workers load (resolved; not stored in the plan).
    model_dir: Path
    workers: int = 2
    scheduler: str | None = None
    retries: int = 2
    progress: bool = True
    # Stop after this many seconds (None: run to the end); see `DatagenOptions.stop_after`.
    stop_after: float | None = None


def proposal_settings(model: str, **values) -> tuple[ProposalSettings, Path]:
    """(ProposalSettings with the model's fingerprint, the resolved model directory)."""
    directory = resolve_model(model)
    return ProposalSettings(model=str(model), model_fingerprint=model_fingerprint(directory), **values), directory


def run_proposals(options: ProposalOptions) -> dict:
    """Generate (or resume) the proposal dataset in `options.out`; -> the summary (also written to disk)."""

    start = time.perf_counter()
    out = Path(options.out)
    settings = options.settings
    plan = plan_proposals(runner.resolve_objects(settings.objects, None), settings)
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_staging(out)
    resumed = shard_lib.load_or_write_plan(out, plan)
    finished, pending, corrupt = check_proposal_shards(out, plan)
    for name, reason in corrupt.items():
        runner._log(f"shard {name} is corrupt or stale ({reason}); regenerating it")
    if resumed:
        runner._log(f"resuming: {len(finished)} of {len(plan.shards)} proposal shards already done")
    run = {"trials": 0, "shards": 0, "workers": 0, "failed": {}}

    def summarize() -> dict:
        summary = build_proposal_summary(out, plan, run, time.perf_counter() - start, corrupt=sorted(corrupt),
                                         resumed=resumed)
        write_proposal_summary(out, summary)
        return summary

    if pending:
        with runner.summary_if_interrupted(run, summarize):
            _run_pending(options, out, pending, run)
    return summarize()


def _run_pending(options: ProposalOptions, out: Path, pending, run: dict) -> None:
    run_start = time.perf_counter()
    lifted = 0

    def record_shard(spec, result) -> str:
        nonlocal lifted
        proposals, stats = result
        write_proposal_shard(out, spec.name, proposals, generator_version=PROPOSAL_GENERATOR_VERSION,
                             seed=options.settings.seed, metadata=stats)
        run["trials"] += proposals.num_grasps
        run["shards"] += 1
        lifted += int(proposals.record.positive_mask.sum())
        elapsed = max(time.perf_counter() - run_start, 1e-9)
        rate = lifted / run["trials"] if run["trials"] else 0.0
        return f"{run['trials'] / elapsed:.2f} trials/s, lifted {rate:.1%}"

    runner.run_shards(options, out, pending, generate_proposal_shard, (options.settings, str(options.model_dir)), run,
                      key_prefix="proposals", description="datagen proposals", on_result=record_shard)


def _rate(numerator: int, denominator: int) -> float:
    return round(numerator / denominator, 4) if denominator else 0.0


def build_proposal_summary(out: Path, plan: ProposalPlan, run: dict, wall_time: float, corrupt=(), resumed=False) -> dict:
    """Per object and proposer: trials, outcomes, lifted and risen rates (over all executed proposals:
    a scene-checked proposal that collides counts as a failure), scenes and scenes where any proposal
    lifted (the oracle), the scene check's pass rates, and this run's timing."""

    per_object: dict[str, dict] = {}
    done = 0
    label_versions: dict[str, int] = {}
    for spec in plan.shards:
        reason, attributes, proposals = load_proposal_shard(out, spec)
        if reason is not None:
            continue
        done += 1
        version = str(label_version(attributes))
        label_versions[version] = label_versions.get(version, 0) + 1
        record = proposals.record
        entry = per_object.setdefault(record.name, {"split": record.split, "scenes": 0, "scenes_with_a_lift": 0,
                                                    "shards": 0, "proposers": {}})
        entry["shards"] += 1
        entry["scenes"] += record.num_views
        lifted = record.positive_mask
        entry["scenes_with_a_lift"] += len(np.unique(proposals.grasp_view[lifted]))
        for code, name in enumerate(PROPOSERS):
            mask = proposals.grasp_proposer == code
            row = entry["proposers"].setdefault(name, {"trials": 0, "lifted": 0, "risen": 0, "candidates": 0,
                                                       "passed_check": 0, "outcomes": {o: 0 for o in OUTCOMES}})
            row["trials"] += int(mask.sum())
            row["lifted"] += int((mask & lifted).sum())
            row["risen"] += int((mask & record.risen_mask).sum())
            row["candidates"] += int(attributes.get(f"meta_{name}_candidates", 0))
            row["passed_check"] += int(attributes.get(f"meta_{name}_passed_check", 0))
            for outcome_code, outcome in enumerate(OUTCOMES):
                row["outcomes"][outcome] += int((mask & (record.grasp_outcomes == outcome_code)).sum())
    totals = {name: {"trials": 0, "lifted": 0, "risen": 0, "candidates": 0, "passed_check": 0} for name in PROPOSERS}
    for entry in per_object.values():
        for name, row in entry["proposers"].items():
            row["lifted_rate"] = _rate(row["lifted"], row["trials"])
            row["risen_rate"] = _rate(row["risen"], row["trials"])
            row["check_pass_rate"] = _rate(row["passed_check"], row["candidates"])
            for key in totals[name]:
                totals[name][key] += row[key]
    for row in totals.values():
        row["lifted_rate"] = _rate(row["lifted"], row["trials"])
        row["risen_rate"] = _rate(row["risen"], row["trials"])
        row["check_pass_rate"] = _rate(row["passed_check"], row["candidates"])
    trials = sum(row["trials"] for row in totals.values())
    scenes = sum(e["scenes"] for e in per_object.values())
    workers = run.get("workers", 0)
    return {
        "out": str(out), "kind": "proposals", "settings": plan.settings.to_json(),
        "shards": {"planned": len(plan.shards), "done": done, "generated_this_run": run["shards"],
                   "failed": dict(run["failed"]), "corrupt_regenerated": list(corrupt), "resumed": bool(resumed),
                   "stopped": bool(run.get("stopped", False)), "interrupted": bool(run.get("interrupted", False))},
        "label_versions": dict(sorted(label_versions.items())),
        "totals": {"objects": len(per_object), "trials": trials, "scenes": scenes,
                   "scenes_with_a_lift": sum(e["scenes_with_a_lift"] for e in per_object.values()),
                   "proposers": totals},
        "timing": {"wall_time_s": round(wall_time, 3), "trials_this_run": run["trials"], "workers": workers,
                   "trials_per_s": round(run["trials"] / wall_time, 4) if wall_time > 0 else 0.0},
        "per_object": per_object,
        "complete": done == len(plan.shards),
    }


def proposal_summary_markdown(summary: dict) -> str:
    totals, shards, timing = summary["totals"], summary["shards"], summary["timing"]
    settings = summary["settings"]
    lines = [
        "# dexdrake datagen proposals summary", "",
        f"- model {settings['model']} (generator {settings['model_fingerprint']}), seed {settings['seed']}, "
        f"{totals['objects']} objects, {shards['done']}/{shards['planned']} shards"
        + ("" if summary["complete"] else " (incomplete: rerun the same command)")
        + (" (interrupted)" if shards.get("interrupted") else ""),
        f"- {totals['trials']} executed proposals in {totals['scenes']} scenes; a proposal lifted in "
        f"{totals['scenes_with_a_lift']} of them (the oracle)",
        f"- this run: {timing['wall_time_s']:.1f} s wall, {timing['trials_this_run']} trials, {timing['workers']} workers, "
        f"{timing['trials_per_s']:.2f} trials/s",
        *_label_lines(summary),
        "", "| proposer | trials | lifted | lifted rate | rose > 15 cm | candidates passing the scene check |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    # The proposers the run used (a part-aimed run has neither generated nor heuristic proposals).
    shown = [name for name, row in totals["proposers"].items() if row["candidates"] or row["trials"]] or list(PROPOSERS)
    for name in shown:
        row = totals["proposers"][name]
        lines.append(f"| {name} | {row['trials']} | {row['lifted']} | {row['lifted_rate']:.1%} | {row['risen_rate']:.1%} | "
                     f"{row['check_pass_rate']:.1%} |")
    lines += ["", "## Per object", "",
              "| object | split | scenes | scenes with a lift | " + " | ".join(f"{name} lifted" for name in shown) + " |",
              "|---|---|---:|---:|" + "---:|" * len(shown)]
    for name, entry in summary["per_object"].items():
        cells = [f"{entry['proposers'][proposer]['lifted']} / {entry['proposers'][proposer]['trials']}"
                 for proposer in shown]
        lines.append(f"| {name} | {entry['split']} | {entry['scenes']} | {entry['scenes_with_a_lift']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def label_version(attributes: dict) -> int:
    """The execution version that labelled a shard (its attributes): 1 for shards made before versions."""
    return int(attributes.get(LABEL_VERSION_ATTRIBUTE, 1))


def _label_lines(summary: dict) -> list[str]:
    """The summary's line on the shards' label versions (none when every shard has today's)."""
    versions = summary.get("label_versions") or {}
    older = {version: count for version, count in versions.items() if int(version) < LABEL_VERSION}
    relabel = summary.get("relabel")
    lines = []
    if relabel:
        lines.append(f"- relabelled this run: {relabel['shards_relabelled']} shards, {relabel['trials']} trials of "
                     f"{', '.join(relabel['proposers'])}, {relabel['labels_changed']} outcomes changed")
    if older:
        lines.append(f"- labels of an older execution in {sum(older.values())} shards (version "
                     f"{', '.join(sorted(older))}; today's is {LABEL_VERSION}): `dexdrake datagen --out DIR --relabel`")
    return lines


def write_proposal_summary(out: Path, summary: dict) -> None:
    """summary.json and summary.md in `out` (each replaced atomically)."""

    for name, text in ((SUMMARY_JSON, json.dumps(summary, indent=1) + "\n"), (SUMMARY_MD, proposal_summary_markdown(summary))):
        temporary = Path(out) / f".{name}.{os.getpid()}.tmp"
        temporary.write_text(text)
        os.replace(temporary, Path(out) / name)
