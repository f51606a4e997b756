"""`dexdrake datagen`: build a grasp dataset (lift-trial labelled grasps + rendered views) on Dask."""

from __future__ import annotations

import json
import sys

from dexdrake.cli.arguments import MAX_SEED, positive_int, seed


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
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    parser.set_defaults(handler=run)


def run(args) -> int:
    from pathlib import Path

    from dexdrake.cli.arguments import check_output_dir
    from dexdrake.datagen.runner import DatagenOptions, resolve_objects, run_datagen
    from dexdrake.datagen.shards import PlanSettings
    from dexdrake.datagen.temporaries import remove_stale_temporaries

    # A file, or a folder that cannot be written, fails before anything is planned or written.
    check_output_dir(args.out, what="--out", allow_existing=True)
    removed = remove_stale_temporaries(args.out)
    if removed:
        print(f"dexdrake datagen: removed {len(removed)} temporary files an interrupted run left in {args.out}",
              file=sys.stderr)
    if args.render_views:
        from dexdrake.datagen.view_cache import render_view_cache

        counts = render_view_cache(Path(args.out), progress=not args.json)
        print(json.dumps(counts) if args.json else
              f"rendered {counts['rendered_views']} views of {counts['rendered_shards']} shards "
              f"({counts['cached_shards']} already cached)")
        return 0
    objects = resolve_objects(args.objects, args.split)
    width, height = args.image_size
    view_config = {} if (width, height) == (640, 480) else {"width": int(width), "height": int(height)}
    sources = tuple(args.objects) if args.objects else tuple(obj.name for obj in objects)
    settings = PlanSettings(seed=args.seed, objects=sources,
                            grasps_per_object=args.grasps_per_object, views_per_object=args.views_per_object,
                            poses_per_object=args.poses_per_object, grasps_per_shard=args.grasps_per_shard,
                            view_config=view_config)
    options = DatagenOptions(out=Path(args.out), settings=settings, workers=args.workers,
                             scheduler=args.scheduler, progress=not args.json or sys.stderr.isatty(),
                             compact=args.compact)
    summary = run_datagen(options)
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    else:
        from dexdrake.datagen.runner import SUMMARY_MD

        sys.stdout.write(Path(args.out, SUMMARY_MD).read_text())
    failed = summary["shards"]["failed"]
    if failed:
        print(f"dexdrake datagen: {len(failed)} shards failed ({', '.join(sorted(failed))}); "
              "rerun the same command to retry them", file=sys.stderr)
        return 1
    return 0
