"""`dexdrake trial`: floating-hand lift trials of heuristic grasps on one object."""

from __future__ import annotations

import json
import sys

from dexdrake.cli.arguments import float_range, int_range, positive_float, seed

# Trials per command: each takes about 0.25 s and its plan a few kB.
MAX_TRIALS = 100_000


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "trial", help="floating-hand lift trials",
        description="Sample grasps on an object, then for each: place the Robotiq 3F there (palm pose in the "
                    "object frame + 12 joints), close it adaptively, lift 20 cm and hold; report the outcomes "
                    "(lifted / slipped / dropped / collision).")
    parser.add_argument("--object", required=True, metavar="NAME_OR_FILE",
                        help="a library object name (see `dexdrake objects`) or an OBJ/STL/URDF/SDF file")
    parser.add_argument("--grasps", choices=("heuristic",), default="heuristic",
                        help="where the grasps come from (default: heuristic)")
    parser.add_argument("--n", type=int_range(1, MAX_TRIALS), default=10, help="number of trials (default: 10)")
    parser.add_argument("--seed", type=seed, default=0,
                        help="random seed, 0 to 2**32-1; same seed, same trials (default: 0)")
    parser.add_argument("--time-step", type=float_range(0.0, 0.01, low_open=True), default=None,
                        help="plant time step in s, in (0, 0.01] (default: 0.002)")
    parser.add_argument("--scale", type=positive_float, default=None,
                        help="object files only: multiply the file's coordinates by this (0.001 for a file in "
                             "millimetres; default 1)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    parser.set_defaults(handler=run)


def run(args) -> int:
    import dataclasses as dc

    from tqdm import tqdm

    from dexdrake.datagen.heuristic_sampler import plan_heuristic_trials
    from dexdrake.datagen.lift_trial import LiftTrialConfig, run_lift_trial, summarize
    from dexdrake.errors import DexdrakeError
    from dexdrake.objects import get_object

    config = LiftTrialConfig()
    if args.time_step is not None:
        config = dc.replace(config, time_step=args.time_step)
    obj = get_object(args.object, **({} if args.scale is None else {"scale": args.scale}))
    planned = plan_heuristic_trials(obj, args.n, args.seed)
    if not planned:
        raise DexdrakeError(f"the heuristic sampler found no feasible grasp on {obj.name!r} (is it wider "
                            "than the hand or flat on the table?); try another object or file")
    results = []
    for plan in tqdm(planned, desc=f"trials on {obj.name}", unit="trial", file=sys.stderr,
                     disable=not sys.stderr.isatty() and args.json):
        results.append(run_lift_trial(obj, plan.X_OG, plan.joints, stable_pose_index=plan.stable_pose_index,
                                      yaw=plan.yaw, config=config))
    summary = summarize(results)
    trials = []
    for plan, result in zip(planned, results):
        row = result.to_json()
        row["stable_pose_index"] = plan.stable_pose_index
        row["yaw"] = round(plan.yaw, 6)
        trials.append(row)
    report = {"object": obj.name, "grasps": args.grasps, "seed": args.seed, "n": len(results),
              "success_rate": summary["success_rate"], "outcomes": summary["outcomes"], "trials": trials}
    if len(results) < args.n:
        print(f"dexdrake trial: only {len(results)} feasible grasps found of {args.n} requested", file=sys.stderr)
    if args.json:
        json.dump(report, sys.stdout)
        sys.stdout.write("\n")
        return 0
    header = f"{'#':>3}  {'outcome':<9} {'rise (m)':>8} {'slip (m)':>8} {'turn (deg)':>10} {'pose':>4}  palm position in O (m)"
    print(header)
    print("-" * len(header))
    import math

    for i, row in enumerate(trials):
        position = " ".join(f"{row['palm_pose'][k][3]:+.3f}" for k in range(3))
        print(f"{i:>3}  {row['outcome']:<9} {row['object_rise']:>8.3f} {row['relative_motion_translation']:>8.3f} "
              f"{math.degrees(row['relative_motion_rotation']):>10.1f} {row['stable_pose_index']:>4}  {position}")
    counts = ", ".join(f"{name} {count}" for name, count in summary["outcomes"].items())
    print(f"{obj.name}: success rate {summary['success_rate']:.0%} of {len(results)} trials ({counts})")
    return 0
