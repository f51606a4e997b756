"""`dexdrake datagen`: build a grasp dataset (lift-trial labelled grasps + rendered views) on Dask; with
``--proposals MODEL``, a proposal dataset (a generator's and the heuristic's scene-checked proposals for
rendered scenes, executed; dexdrake.datagen.proposals)."""

from __future__ import annotations

import json
import sys

from dexdrake.cli.arguments import MAX_SEED, float_range, int_range, positive_int, seed
from dexdrake.evaluation import APPROACH_OVERSHOOT

# Flags only a proposal run reads (argparse dest), and their defaults (dexdrake.datagen.proposals.ProposalSettings',
# but the overshoot: ProposalSettings keeps 0 for plans made before it, a new run executes as dexdrake evaluate).
PROPOSAL_FLAGS = {"scenes_per_object": 40, "scenes_per_shard": 4, "generated_per_scene": 8, "heuristic_per_scene": 4,
                  "part_aimed_per_scene": 0, "candidates": 200, "approach_distance": 0.025,
                  "approach_overshoot": APPROACH_OVERSHOOT}


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "datagen", help="build a grasp dataset (local processes, or --scheduler ADDRESS for a Dask cluster)",
        description="For each object: resting poses on the table, heuristic grasps executed in the floating-hand "
                    "lift trial (lifted / slipped / dropped / collision) and rendered partial views (BPS + "
                    "centroid-frame pose). Work is split into shards written atomically into --out; running the "
                    "same command again resumes: finished shards are skipped, missing or corrupt ones regenerated.")
    parser.add_argument("--out", required=True, metavar="DIR", help="dataset directory (created; reused to resume)")
    parser.add_argument("--split", choices=("train", "test"), default=None,
                        help="the library split to generate (default: train, when --objects is not given)")
    parser.add_argument("--objects", nargs="+", default=None, metavar="NAME",
                        help="library object names or object files (default: every object of --split)")
    parser.add_argument("--grasps-per-object", type=positive_int, default=600, metavar="N",
                        help="grasps sampled and executed per object (default 600; the sampler may find fewer)")
    parser.add_argument("--views-per-object", type=positive_int, default=50, metavar="N",
                        help="rendered views kept per object (default 50, as the paper's 5,750 scenes / 115 objects)")
    parser.add_argument("--poses-per-object", type=positive_int, default=5, metavar="N",
                        help="resting poses per object: stable faces x random yaw (default 5)")
    parser.add_argument("--grasps-per-shard", type=positive_int, default=50, metavar="N",
                        help="at most N grasps per shard, the unit of work, retry and resume (default 50)")
    parser.add_argument("--image-size", type=positive_int, nargs=2, default=(640, 480), metavar=("W", "H"),
                        help="rendered image size in pixels (default 640 480, like a RealSense D415)")
    parser.add_argument("--workers", type=positive_int, default=2, metavar="N",
                        help="local Dask worker processes, one thread each (default 2; ignored with --scheduler)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="use an existing Dask scheduler (e.g. tcp://host:8786) instead of a local cluster; "
                             "its workers need dexdrake installed")
    parser.add_argument("--seed", type=seed, default=0, metavar="S",
                        help=f"run seed in [0, {MAX_SEED}]; same seed, same data (default 0)")
    parser.add_argument("--compact", action="store_true",
                        help="keep the views' BPS in DIR/.view-cache instead of the shards (what the repository "
                             "commits; a fresh clone renders the cache again with --render-views)")
    parser.add_argument("--render-views", action="store_true",
                        help="only render the view cache of DIR's compact shards (deterministic; ~30 ms a view), "
                             "nothing else; the other options are ignored")
    trial = parser.add_argument_group(
        "lift trial", "The trial that labels the grasps (docs/trials.md); plan.json records what differs from the "
                      "default trial, so a resume with another trial is refused and each shard records its own.")
    trial.add_argument("--contact", choices=("point", "hydroelastic"), default=None,
                       help="contact model: point (default) or hydroelastic pads (the converged reference's "
                            "model, 4-7x the cost per trial)")
    trial.add_argument("--press-depth", type=float_range(0.0, 0.05), default=None, metavar="M",
                       help="compliant press for grasps near the table (m; default 0 = off, as the Drake "
                            "diagram's arm executes)")
    proposals = parser.add_argument_group(
        "proposal runs", "With --proposals MODEL: per object, resting pose and scene, one rendered view; MODEL's "
        "generator samples --candidates grasps on it and the heuristic as many, the scene check drops those whose hand "
        "meets the table, the cloud or occluded space, and the first survivors of each are executed by the lift trial "
        "with dexdrake evaluate's guarded approach. Stored as their own dataset (same shards; per grasp its scene and "
        "proposer; docs/dataset.md). --grasps-per-object, --views-per-object, --grasps-per-shard are not used.")
    proposals.add_argument("--proposals", default=None, metavar="MODEL",
                           help="label proposals instead of heuristic grasp data: a model folder of `dexdrake train` "
                                "(with generator/), or 'pretrained' for the shipped model")
    proposals.add_argument("--scenes-per-object", type=positive_int, default=None, metavar="N",
                           help=f"scenes (one view each) per object (default {PROPOSAL_FLAGS['scenes_per_object']})")
    proposals.add_argument("--scenes-per-shard", type=positive_int, default=None, metavar="N",
                           help=f"at most N scenes per shard (default {PROPOSAL_FLAGS['scenes_per_shard']})")
    proposals.add_argument("--generated-per-scene", type=int_range(0, 10_000), default=None, metavar="N",
                           help=f"generated grasps kept after the scene check and executed per scene "
                                f"(default {PROPOSAL_FLAGS['generated_per_scene']})")
    proposals.add_argument("--heuristic-per-scene", type=int_range(0, 10_000), default=None, metavar="N",
                           help=f"heuristic grasps kept after the scene check and executed per scene "
                                f"(default {PROPOSAL_FLAGS['heuristic_per_scene']})")
    proposals.add_argument("--part-aimed-per-scene", type=int_range(0, 10_000), default=None, metavar="N",
                           help="heuristic grasps aimed at one named part of the object (a random part the view "
                                "sees), kept after the scene check and executed per scene, as the task-oriented stage "
                                "adds them; objects with one part get none (default "
                                f"{PROPOSAL_FLAGS['part_aimed_per_scene']})")
    proposals.add_argument("--candidates", type=int_range(1, 100_000), default=None, metavar="N",
                           help=f"candidates drawn per scene and method before the scene check "
                                f"(default {PROPOSAL_FLAGS['candidates']}, dexdrake evaluate's batch)")
    proposals.add_argument("--approach-distance", type=float_range(0.0, 0.2), default=None, metavar="M",
                           help=f"guarded approach of the executing lift trial in m "
                                f"(default {PROPOSAL_FLAGS['approach_distance']}, dexdrake evaluate's)")
    proposals.add_argument("--approach-overshoot", type=float_range(0.0, 0.1), default=None, metavar="M",
                           help="let that approach go on up to this far past each grasp until the hand meets the "
                                f"object (m; default {PROPOSAL_FLAGS['approach_overshoot']}, dexdrake evaluate's)")
    relabel = parser.add_argument_group(
        "relabelling", "With --relabel: the proposal dataset in --out keeps its scenes and grasps, and the grasps of "
        "--relabel-proposers in every shard labelled by an older execution (its meta_label_version) are executed "
        "again with today's lift trial and hand commands, their outcomes and rises rewritten in place "
        "(dexdrake.datagen.relabel). Resumable; takes --workers, --scheduler, --stop-after and --json only.")
    relabel.add_argument("--relabel", action="store_true",
                         help="relabel the proposal dataset in --out instead of generating data")
    relabel.add_argument("--relabel-proposers", nargs="+", default=None, metavar="NAME",
                         choices=("generator", "heuristic", "part"),
                         help="the proposers whose grasps are executed again (default: all; the others keep "
                              "their labels)")
    parser.add_argument("--stop-after", type=float_range(0.01, 1e6), default=None, metavar="MINUTES",
                        help="stop generating after this many minutes: the shards still running are dropped, the "
                             "finished ones kept (and compacted with --compact); the same command resumes")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    parser.set_defaults(handler=run)


def run(args) -> int:
    from pathlib import Path

    from dexdrake.cli.arguments import check_output_dir
    from dexdrake.datagen.run_lock import exclusive_run

    if args.relabel and not Path(args.out).is_dir():
        from dexdrake.errors import DexdrakeError

        raise DexdrakeError(f"{args.out} does not exist: --relabel needs a proposal dataset made by "
                            "`dexdrake datagen --proposals MODEL --out DIR`")
    # A file, or a folder that cannot be written, fails before anything is planned or written.
    check_output_dir(args.out, what="--out", allow_existing=True)
    with exclusive_run(args.out):
        return _run(args)


def _run(args) -> int:
    """The command, holding the output directory's datagen lock."""
    from pathlib import Path

    from dexdrake.datagen.runner import DatagenOptions, resolve_objects, run_datagen
    from dexdrake.datagen.shards import PlanSettings, trial_overrides
    from dexdrake.datagen.temporaries import remove_stale_temporaries

    removed = remove_stale_temporaries(args.out)
    if removed:
        print(f"dexdrake datagen: removed {len(removed)} temporary files an interrupted run left in {args.out}",
              file=sys.stderr)
    if args.relabel or args.relabel_proposers is not None:
        return _run_relabel(args)
    if args.render_views:
        from dexdrake.datagen.view_cache import render_view_cache

        counts = render_view_cache(Path(args.out), progress=not args.json, workers=args.workers)
        print(json.dumps(counts) if args.json else
              f"rendered {counts['rendered_views']} views of {counts['rendered_shards']} shards "
              f"({counts['cached_shards']} already cached)")
        return 0
    given = [f"--{dest.replace('_', '-')}" for dest in PROPOSAL_FLAGS if getattr(args, dest) is not None]
    if args.proposals is None and given:
        from dexdrake.errors import DexdrakeError

        raise DexdrakeError(f"{', '.join(given)} only apply to a proposal run; add --proposals MODEL or drop them")
    objects = resolve_objects(args.objects, args.split)
    width, height = args.image_size
    view_config = {} if (width, height) == (640, 480) else {"width": int(width), "height": int(height)}
    sources = tuple(args.objects) if args.objects else tuple(obj.name for obj in objects)
    if args.proposals is not None:
        trial_flags = [flag for flag, value in (("--contact", args.contact), ("--press-depth", args.press_depth))
                       if value is not None]
        if trial_flags:
            from dexdrake.errors import DexdrakeError

            raise DexdrakeError(f"{', '.join(trial_flags)}: a proposal run executes with dexdrake evaluate's "
                                "lift trial and takes no trial flags; drop them")
        return _run_proposals(args, sources, view_config)
    trial_changes = {key: value for key, value in (("contact", args.contact), ("press_depth", args.press_depth))
                     if value is not None}
    settings = PlanSettings(seed=args.seed, objects=sources,
                            grasps_per_object=args.grasps_per_object, views_per_object=args.views_per_object,
                            poses_per_object=args.poses_per_object, grasps_per_shard=args.grasps_per_shard,
                            view_config=view_config, trial=trial_overrides(**trial_changes))
    options = DatagenOptions(out=Path(args.out), settings=settings, workers=args.workers,
                             scheduler=args.scheduler, progress=not args.json or sys.stderr.isatty(),
                             compact=args.compact, stop_after=None if args.stop_after is None else 60.0 * args.stop_after)
    return _report(args, run_datagen(options), "shards")


def _report(args, summary: dict, what: str, progress: str | None = None) -> int:
    """Print a run's summary (JSON, or its summary.md) and name the shards that failed (exit 1 then).
    ``progress``: what a stopped run has done, in words (default: "D of P {what} done")."""
    from pathlib import Path

    from dexdrake.datagen.runner import SUMMARY_MD

    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(Path(args.out, SUMMARY_MD).read_text())
    failed = summary["shards"]["failed"]
    if summary["shards"].get("stopped"):
        progress = progress or f"{summary['shards']['done']} of {summary['shards']['planned']} {what} done"
        print(f"dexdrake datagen: stopped after --stop-after with {progress}; rerun the same command to resume",
              file=sys.stderr)
    if failed:
        print(f"dexdrake datagen: {len(failed)} {what} failed ({', '.join(sorted(failed))}); "
              "rerun the same command to retry them", file=sys.stderr)
        return 1
    return 0


def _run_proposals(args, sources, view_config) -> int:
    """`dexdrake datagen --proposals MODEL`: the proposal dataset (dexdrake.datagen.proposals)."""
    from pathlib import Path

    from dexdrake.datagen.proposals import ProposalOptions, proposal_settings, run_proposals
    from dexdrake.errors import DexdrakeError

    if args.compact:
        raise DexdrakeError("--compact does not apply to a proposal run (its shards keep their few views); drop it")
    values = {dest: default if getattr(args, dest) is None else getattr(args, dest)
              for dest, default in PROPOSAL_FLAGS.items()}
    settings, model_dir = proposal_settings(args.proposals, seed=args.seed, objects=sources,
                                            poses_per_object=args.poses_per_object, view_config=view_config, **values)
    options = ProposalOptions(out=Path(args.out), settings=settings, model_dir=model_dir, workers=args.workers,
                              scheduler=args.scheduler, progress=not args.json or sys.stderr.isatty(),
                              stop_after=None if args.stop_after is None else 60.0 * args.stop_after)
    return _report(args, run_proposals(options), "proposal shards")


# The flags a relabel run reads besides --out (argparse dest); any other given flag is refused by name.
RELABEL_READS = {"out", "relabel", "relabel_proposers", "workers", "scheduler", "stop_after", "json", "handler", "command"}


def _run_relabel(args) -> int:
    """`dexdrake datagen --out DIR --relabel`: the proposal dataset's labels again (dexdrake.datagen.relabel)."""
    from pathlib import Path

    from dexdrake.datagen.relabel import RelabelOptions, run_relabel
    from dexdrake.errors import DexdrakeError

    if not args.relabel:
        raise DexdrakeError("--relabel-proposers only applies to a relabel run; add --relabel")
    defaults = vars(register_defaults())
    given = sorted(f"--{dest.replace('_', '-')}" for dest, value in vars(args).items()
                   if dest not in RELABEL_READS and dest in defaults and value != defaults[dest])
    if given:
        raise DexdrakeError(f"{', '.join(given)}: a relabel run keeps the dataset's plan and takes only --workers, "
                            "--scheduler, --stop-after and --json; drop them")
    options = RelabelOptions(out=Path(args.out), proposers=tuple(args.relabel_proposers or ("generator", "heuristic", "part")),
                             workers=args.workers, scheduler=args.scheduler,
                             progress=not args.json or sys.stderr.isatty(),
                             stop_after=None if args.stop_after is None else 60.0 * args.stop_after)
    summary = run_relabel(options)
    relabel = summary["relabel"]
    print(f"dexdrake datagen: relabelled {relabel['shards_relabelled']} shards ({relabel['trials']} trials of "
          f"{', '.join(relabel['proposers'])}; {relabel['labels_changed']} outcomes changed), "
          f"{relabel['shards_left']} left", file=sys.stderr)
    return _report(args, summary, "shards", progress=f"{relabel['shards_left']} shards left to relabel")


def register_defaults():
    """The parsed defaults of `dexdrake datagen` (what a flag left out gives)."""
    import argparse

    subparsers = argparse.ArgumentParser().add_subparsers()
    register(subparsers)
    return subparsers.choices["datagen"].parse_args(["--out", "x"])
