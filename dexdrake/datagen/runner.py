"""`dexdrake datagen` orchestration on Dask: plan, skip finished shards, run the rest, write a summary.

Work runs on a Dask `LocalCluster` on this machine (``workers`` processes, one thread each) or on an
existing cluster (``scheduler`` address; its workers need dexdrake installed). Each shard is one task,
submitted with retries; a worker that dies (killed, out of memory) loses only the shard it was running,
which the scheduler gives to another worker. Results come back to this process, which writes each
shard atomically through `DatasetWriter` as soon as it arrives, so the output directory needs no shared
file system and an interrupted run loses only unfinished shards; the same command resumes it.

Dask's scratch files go under ``<out>/.dask-scratch`` (DASK_TEMPORARY_DIRECTORY), removed at the end.
"""

from __future__ import annotations

import contextlib
import dataclasses as dc
import json
import logging
import os
import shutil
import sys
import time
from pathlib import Path

import dask
from distributed import Client, LocalCluster, as_completed
from distributed import TimeoutError as DaskTimeoutError
from tqdm import tqdm

from dexdrake.datagen import shards as shard_lib
from dexdrake.datagen.view_cache import compact_dataset, render_view_cache
from dexdrake.errors import DexdrakeError
from dexdrake.learning.dataset import OUTCOMES, DatasetWriter
from dexdrake.objects import get_object, list_objects

SUMMARY_JSON = "summary.json"
SUMMARY_MD = "summary.md"
SCRATCH_DIR = ".dask-scratch"


@dc.dataclass
class DatagenOptions:
    """One `dexdrake datagen` run. Only `settings` determines the data; the rest is how it runs."""

    out: Path
    settings: shard_lib.PlanSettings
    # Local worker processes (ignored with `scheduler`).
    workers: int = 2
    # Address of an existing Dask scheduler (tcp://host:8786), or None for a LocalCluster.
    scheduler: str | None = None
    # Task retries after an exception in a shard (worker deaths are retried by the scheduler too).
    retries: int = 2
    # Show the tqdm progress bar on stderr.
    progress: bool = True
    # Store the views' BPS in the regenerable view cache instead of the shards (compact shards, what
    # the repository commits; dexdrake.datagen.view_cache), compacting every finished shard at the end.
    compact: bool = False
    # Stop after this many seconds of generating (None: run to the end): shards still running are
    # dropped, the finished ones kept (and compacted), and the same command resumes later. For runs
    # longer than a working session.
    stop_after: float | None = None


def _log(message: str) -> None:
    print(f"dexdrake datagen: {message}", file=sys.stderr, flush=True)


def resolve_objects(names, split: str | None):
    """ObjectModels for `names` (library names or files), or the whole split when names is empty."""
    if names:
        objects = [get_object(name) for name in names]
        if split is not None:
            wrong = [obj.name for obj in objects if obj.split not in (split, "user")]
            if wrong:
                raise DexdrakeError(f"objects {', '.join(wrong)} are not in split {split!r}; drop --split or those names")
        return objects
    objects = list_objects(split or "train")
    if not objects:
        raise DexdrakeError(f"the object library has no {split!r} objects")
    return objects


def _start_client(options: DatagenOptions, scratch: Path):
    if options.scheduler:
        try:
            return Client(options.scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as error:
            raise DexdrakeError(f"cannot reach the Dask scheduler at {options.scheduler} ({error}); "
                                "check the address or drop --scheduler to run locally") from None
    if options.workers < 1:
        raise DexdrakeError(f"--workers must be at least 1 (got {options.workers})")
    cluster = LocalCluster(n_workers=options.workers, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR, local_directory=str(scratch),
                           host="127.0.0.1")
    return Client(cluster), cluster


def _worker_count(client) -> int:
    try:
        return max(1, len(client.scheduler_info().get("workers", {})))
    except Exception:  # noqa: BLE001 - informational only
        return 1


def run_datagen(options: DatagenOptions) -> dict:
    """Generate (or resume) the dataset in `options.out`; -> the summary dict (also written to disk).

    The summary's ``shards.failed`` maps the shards that failed after all retries to their errors (rerun to retry them).
    """
    start = time.perf_counter()
    out = Path(options.out)
    settings = options.settings
    objects = resolve_objects(settings.objects, None)
    plan = shard_lib.plan_run(objects, settings)
    out.mkdir(parents=True, exist_ok=True)
    resumed = shard_lib.load_or_write_plan(out, plan)
    # Compact shards whose view cache is missing (a fresh clone) get it rendered, not regenerated.
    rendered = render_view_cache(out, progress=options.progress,
                                 workers=options.workers if options.scheduler is None else 1)
    if rendered["rendered_shards"]:
        _log(f"rendered the view cache of {rendered['rendered_shards']} compact shards ({rendered['rendered_views']} views)")
    finished, pending, corrupt = shard_lib.check_shards(out, plan)
    for name, reason in corrupt.items():
        _log(f"shard {name} is corrupt or stale ({reason}); regenerating it")
    if resumed:
        _log(f"resuming: {len(finished)} of {len(plan.shards)} shards already done")
    writer = DatasetWriter(out, generator_version=shard_lib.GENERATOR_VERSION, seed=settings.seed)
    run = {"trials": 0, "lifted": 0, "simulated": 0, "shards": 0, "workers": 0, "failed": {}}

    def summarize() -> dict:
        summary = build_summary(out, plan, run, time.perf_counter() - start, corrupt=sorted(corrupt), resumed=resumed)
        write_summary(out, summary)
        return summary

    if pending:
        with summary_if_interrupted(run, summarize):
            _run_pending(options, out, pending, settings, writer, run)
    if options.compact:
        compacted = compact_dataset(out)
        if compacted:
            _log(f"compacted {compacted} shards (view BPS in {out}/.view-cache)")
    return summarize()


@contextlib.contextmanager
def summary_if_interrupted(run: dict, summarize):
    """Around a run's generating: an interrupt (Ctrl-C; SIGTERM too under the `dexdrake` command) first has
    ``summarize()`` write the summary of the shards on disk (``shards.interrupted``: true; the same command
    resumes), then goes on up, so summary.json never describes an older state than the folder."""
    try:
        yield
    except KeyboardInterrupt:
        run["interrupted"] = True
        summary = summarize()
        _log(f"interrupted with {summary['shards']['done']} of {summary['shards']['planned']} shards done "
             "(summary written); rerun the same command to resume")
        raise


def interleave_by_object(specs) -> list[tuple[int, "shard_lib.ShardSpec"]]:
    """(rank, spec) pairs in round-robin order over objects: every object's first shard, then every second...

    The rank is the shard's position within its own object's list.
    """
    seen: dict[str, int] = {}
    ranked = []
    for spec in specs:
        rank = seen.get(spec.object_name, 0)
        seen[spec.object_name] = rank + 1
        ranked.append((rank, spec))
    return sorted(ranked, key=lambda pair: pair[0])


def _run_pending(options, out: Path, pending, settings, writer, run: dict) -> None:
    run_start = time.perf_counter()

    def record_shard(spec, result) -> str:
        record, stats = result
        writer.write_shard(spec.name, [record], metadata=stats)
        collisions = int((record.grasp_outcomes == OUTCOMES.index("collision")).sum())
        run["trials"] += record.num_grasps
        run["lifted"] += int(record.positive_mask.sum())
        run["simulated"] += record.num_grasps - collisions
        run["shards"] += 1
        elapsed = max(time.perf_counter() - run_start, 1e-9)
        rate = run["lifted"] / run["simulated"] if run["simulated"] else 0.0
        return f"{run['trials'] / elapsed:.2f} trials/s, positive {rate:.1%}"

    run_shards(options, out, pending, shard_lib.generate_shard, (settings.view_config, settings.trial), run,
               key_prefix="shard", description="datagen", on_result=record_shard)


def run_shards(options, out: Path, pending, task, task_args: tuple, run: dict, *, key_prefix: str,
               description: str, on_result) -> None:
    """Run ``task(spec, *task_args)`` for every spec of `pending` on the options' Dask cluster (`options.workers`
    local processes or `options.scheduler`), earlier per-object ranks first, with `options.retries`.

    Each result is handed to ``on_result(spec, result)`` in this process as soon as it arrives (it writes
    the shard and returns the progress bar's text); a shard that still fails after its retries is named
    in ``run["failed"]`` and the others go on. Sets ``run["workers"]``. Dask's scratch files live under
    ``<out>/.dask-scratch`` while it runs (SCRATCH_DIR)."""
    scratch = out / SCRATCH_DIR
    scratch.mkdir(parents=True, exist_ok=True)
    previous = os.environ.get("DASK_TEMPORARY_DIRECTORY")
    os.environ["DASK_TEMPORARY_DIRECTORY"] = str(scratch)  # inherited by the local worker processes
    try:
        with dask.config.set({"temporary-directory": str(scratch)}):
            _run_on_cluster(options, scratch, pending, task, task_args, run, key_prefix, description, on_result)
    finally:
        if previous is None:
            os.environ.pop("DASK_TEMPORARY_DIRECTORY", None)
        else:
            os.environ["DASK_TEMPORARY_DIRECTORY"] = previous
        shutil.rmtree(scratch, ignore_errors=True)


def _until(completed, run: dict):
    """The futures of ``completed`` (a Dask as_completed with a timeout) until its timeout, which sets
    ``run["stopped"]``."""
    while True:
        try:
            yield next(completed)
        except StopIteration:
            return
        except DaskTimeoutError:
            run["stopped"] = True
            return


def _run_on_cluster(options, scratch: Path, pending, task, task_args, run, key_prefix, description, on_result) -> None:
    started = time.perf_counter()
    client, cluster = _start_client(options, scratch)
    try:
        run["workers"] = _worker_count(client)
        futures = {}
        for rank, spec in interleave_by_object(pending):
            # Earlier ranks first, so a run stopped part-way has covered every object, not only the first few.
            future = client.submit(task, spec, *task_args, key=f"{key_prefix}-{spec.name}-{spec.seed}",
                                   retries=options.retries, pure=False, priority=-rank)
            futures[future] = spec
        bar = tqdm(total=len(pending), unit="shard", file=sys.stderr, disable=not options.progress,
                   desc=description, dynamic_ncols=True)
        deadline = None if options.stop_after is None else max(float(options.stop_after) - (time.perf_counter() - started), 0.0)
        try:
            for future in _until(as_completed(list(futures), timeout=deadline), run):
                spec = futures[future]
                try:
                    result = future.result()
                except Exception as error:  # noqa: BLE001 - a failed shard is reported, the rest continue
                    run["failed"][spec.name] = f"{type(error).__name__}: {error}"
                    bar.write(f"dexdrake datagen: shard {spec.name} failed after retries: {error}", file=sys.stderr)
                    bar.update(1)
                    continue
                bar.set_postfix_str(on_result(spec, result))
                bar.update(1)
        finally:
            bar.close()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def build_summary(out: Path, plan, run: dict, wall_time: float, corrupt=(), resumed=False) -> dict:
    """Per-object trials, outcome counts, positive rate and views of everything on disk, plus this run's
    timing. positive_rate = lifted / simulated trials (collisions are not simulated and kept apart);
    risen_rate = trials whose object rose more than 15 cm (the paper's criterion, recorded from
    datagen/2 on) / simulated trials; collision_rate = collisions / all trials; ``poses`` gives trials
    and lifted grasps per stable pose index."""
    per_object: dict[str, dict] = {}
    skipped_views: dict[str, int] = {}
    compute_time = 0.0
    done = 0
    trial = shard_lib.trial_description(shard_lib.trial_config(plan.settings.trial))
    for spec in plan.shards:
        reason, attributes, record = shard_lib.load_shard(out, spec, trial)
        if reason is not None:
            continue
        done += 1
        entry = per_object.setdefault(record.name, {"split": record.split, "trials": 0, "views": 0, "shards": 0,
                                                    "outcomes": {name: 0 for name in OUTCOMES}, "risen": 0,
                                                    "poses": {}})
        entry["trials"] += record.num_grasps
        entry["risen"] += int(record.risen_mask.sum())
        pose = entry["poses"].setdefault(str(spec.stable_pose_index), {"trials": 0, "lifted": 0})
        pose["trials"] += record.num_grasps
        pose["lifted"] += int(record.positive_mask.sum())
        entry["views"] += record.num_views
        entry["shards"] += 1
        for code, name in enumerate(OUTCOMES):
            entry["outcomes"][name] += int((record.grasp_outcomes == code).sum())
        compute_time += float(attributes.get("meta_wall_time", 0.0))
        for key, value in attributes.items():
            if key.startswith("meta_views_skipped_"):
                reason = key[len("meta_views_skipped_"):]
                skipped_views[reason] = skipped_views.get(reason, 0) + int(value)
    for spec in plan.shards:
        if spec.object_name in per_object:
            entry = per_object[spec.object_name]
            entry["grasps_requested"] = entry.get("grasps_requested", 0) + spec.num_grasps
    for entry in per_object.values():
        simulated = entry["trials"] - entry["outcomes"]["collision"]
        entry["positive_rate"] = round(entry["outcomes"]["lifted"] / simulated, 4) if simulated else 0.0
        entry["risen_rate"] = round(entry["risen"] / simulated, 4) if simulated else 0.0
        entry["collision_rate"] = round(entry["outcomes"]["collision"] / entry["trials"], 4) if entry["trials"] else 0.0
    totals = {name: sum(e["outcomes"][name] for e in per_object.values()) for name in OUTCOMES}
    trials = sum(e["trials"] for e in per_object.values())
    simulated = trials - totals["collision"]
    workers = run.get("workers", 0)
    trials_per_second = run["trials"] / wall_time if wall_time > 0 else 0.0
    return {
        "out": str(out),
        "settings": plan.settings.to_json(),
        # Every setting of the lift trial that labelled the grasps (the plan's `trial` changes applied).
        "trial": trial,
        "shards": {"planned": len(plan.shards), "done": done, "generated_this_run": run["shards"],
                   "failed": dict(run["failed"]), "corrupt_regenerated": list(corrupt), "resumed": bool(resumed),
                   "stopped": bool(run.get("stopped", False)), "interrupted": bool(run.get("interrupted", False))},
        "totals": {"objects": len(per_object), "trials": trials, "outcomes": totals, "views": sum(e["views"] for e in per_object.values()),
                   "positive_rate": round(totals["lifted"] / simulated, 4) if simulated else 0.0,
                   "risen_rate": round(sum(e["risen"] for e in per_object.values()) / simulated, 4) if simulated else 0.0,
                   "collision_rate": round(totals["collision"] / trials, 4) if trials else 0.0,
                   "views_skipped": skipped_views},
        "timing": {"wall_time_s": round(wall_time, 3), "trials_this_run": run["trials"], "workers": workers,
                   "trials_per_s": round(trials_per_second, 4),
                   "trials_per_s_per_worker": round(trials_per_second / workers, 4) if workers else 0.0,
                   "shard_compute_time_s_all": round(compute_time, 3)},
        "per_family": family_rates(per_object),
        "per_object": per_object,
        "complete": done == len(plan.shards),
    }


def refresh_summary(out) -> dict:
    """Rewrite summary.json / summary.md of the dataset `out` from its shards and stored plan (for a
    summary format that changed after the data was made); the last run's timing is kept."""
    out = Path(out)
    stored = shard_lib.read_plan(out)
    if stored is None:
        raise DexdrakeError(f"{out} has no {shard_lib.PLAN_FILE}; it is not a dexdrake datagen output")
    settings = stored["settings"]
    plan = shard_lib.RunPlan(settings=shard_lib.PlanSettings(**{**settings, "objects": tuple(settings["objects"])}),
                             shards=tuple(shard_lib.ShardSpec(**spec) for spec in stored["shards"]))
    previous = {}
    if (out / SUMMARY_JSON).is_file():
        previous = json.loads((out / SUMMARY_JSON).read_text()).get("timing", {})
    run = {"trials": previous.get("trials_this_run", 0), "shards": 0, "failed": {}, "workers": previous.get("workers", 0)}
    summary = build_summary(out, plan, run, previous.get("wall_time_s", 0.0), resumed=True)
    write_summary(out, summary)
    return summary


def write_summary(out: Path, summary: dict) -> None:
    """summary.json and a human-readable summary.md in `out` (both replaced atomically)."""
    out = Path(out)
    for name, text in ((SUMMARY_JSON, json.dumps(summary, indent=1) + "\n"), (SUMMARY_MD, summary_markdown(summary))):
        temporary = out / f".{name}.{os.getpid()}.tmp"
        temporary.write_text(text)
        os.replace(temporary, out / name)


def family_of(object_name: str) -> str:
    """The family of a library object name: ``mug_03`` -> ``mug``; a name without a ``_NN`` variant
    suffix (the YCB stand-ins of the test split, user meshes) is its own family."""
    stem, _, suffix = object_name.rpartition("_")
    return stem if stem and suffix.isdigit() else object_name


def family_rates(per_object: dict) -> dict[str, dict]:
    """Per family (`family_of`): objects, trials, simulated trials, lifted and risen counts, their rates
    over the simulated trials (both criteria: lifted and held / the paper's rise > 15 cm), and how many
    of the family's tried resting poses have no lifted grasp."""
    families: dict[str, dict] = {}
    for name, entry in per_object.items():
        family = families.setdefault(family_of(name), {"objects": 0, "trials": 0, "simulated": 0, "lifted": 0,
                                                       "risen": 0, "poses": 0, "poses_without_lifted": 0})
        family["objects"] += 1
        family["trials"] += entry["trials"]
        family["simulated"] += entry["trials"] - entry["outcomes"]["collision"]
        family["lifted"] += entry["outcomes"]["lifted"]
        family["risen"] += entry.get("risen", 0)
        poses = entry.get("poses", {}).values()
        family["poses"] += len(poses)
        family["poses_without_lifted"] += sum(1 for pose in poses if pose["lifted"] == 0)
    for family in families.values():
        simulated = family["simulated"]
        family["lifted_rate"] = round(family["lifted"] / simulated, 4) if simulated else 0.0
        family["risen_rate"] = round(family["risen"] / simulated, 4) if simulated else 0.0
    return dict(sorted(families.items()))


def _trial_line(changes: dict, trial: dict | None) -> str:
    """The summary's words for the run's lift trial: its contact model and time step, and what the plan
    changed from the default trial."""
    if not trial:
        return "not recorded (a summary from before trials were recorded)"
    words = f"{trial.get('contact', '?')} contact, dt {trial.get('time_step', '?')} s, {trial.get('table_geometry', '?')} table"
    changed = ", ".join(f"{key} {value!r}" for key, value in sorted(changes.items()))
    return words + (f"; changed from the default trial: {changed}" if changed else " (the default trial)")


def summary_markdown(summary: dict) -> str:
    totals, timing, shards = summary["totals"], summary["timing"], summary["shards"]
    lines = [
        "# dexdrake datagen summary", "",
        f"- seed {summary['settings']['seed']}, {totals['objects']} objects, {shards['done']}/{shards['planned']} shards"
        + ("" if summary["complete"] else " (incomplete: rerun the same command)")
        + (" (stopped by --stop-after)" if summary["shards"].get("stopped") else "")
        + (" (interrupted)" if summary["shards"].get("interrupted") else ""),
        f"- {totals['trials']} trials: " + ", ".join(f"{k} {v}" for k, v in totals["outcomes"].items()),
        f"- positive rate (lifted / simulated) {totals['positive_rate']:.1%}, by the paper's criterion (rose > 15 cm) "
        f"{totals.get('risen_rate', 0.0):.1%}, collision rate {totals['collision_rate']:.1%}",
        f"- {totals['views']} views" + (f" (skipped: {totals['views_skipped']})" if any(totals["views_skipped"].values()) else ""),
        "- lift trial: " + _trial_line(summary.get("settings", {}).get("trial", {}), summary.get("trial")),
        f"- this run: {timing['wall_time_s']:.1f} s wall, {timing['trials_this_run']} trials, {timing['workers']} workers, "
        f"{timing['trials_per_s']:.2f} trials/s ({timing['trials_per_s_per_worker']:.2f} per worker)",
        "", "| object | split | trials | lifted | slipped | dropped | collision | positive rate | risen rate | "
        "poses without a lifted grasp | views |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    families = family_rates(summary["per_object"])
    family_lines = [
        "", "## Per family", "",
        "| family | objects | trials | simulated | lifted / simulated | rose > 15 cm / simulated | poses without a lifted grasp |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for family, row in families.items():
        family_lines.append(f"| {family} | {row['objects']} | {row['trials']} | {row['simulated']} | {row['lifted_rate']:.1%} | "
                            f"{row['risen_rate']:.1%} | {row['poses_without_lifted']} of {row['poses']} |")
    family_lines += ["", "## Per object", ""]
    lines[-2:-2] = family_lines
    for name, entry in summary["per_object"].items():
        o = entry["outcomes"]
        empty = [k for k, pose in sorted(entry.get("poses", {}).items()) if pose["lifted"] == 0]
        lines.append(f"| {name} | {entry['split']} | {entry['trials']} | {o['lifted']} | {o['slipped']} | {o['dropped']} | "
                     f"{o['collision']} | {entry['positive_rate']:.1%} | {entry.get('risen_rate', 0.0):.1%} | "
                     f"{', '.join(empty) or '-'} | {entry['views']} |")
    return "\n".join(lines) + "\n"
