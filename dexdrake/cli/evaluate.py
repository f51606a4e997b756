"""`dexdrake evaluate`: the paper's simulated success protocol (dexdrake/evaluation.py).

Per object, --trials trials; each draws an object pose and a camera view, renders the partial cloud,
asks each method for a grasp and executes it in the floating-hand lift trial. Prints the per-object
success table (or --json the results document) and writes --report DIR files.

With --report DIR the run is resumable: every finished trial goes into DIR's journal
(dexdrake.evaluation_journal), a run stopped by --stop-after or killed is resumed by the same command,
and the journal is removed once the complete report is written.
"""

from __future__ import annotations

import sys

from dexdrake.cli.arguments import (check_device, check_output_dir, device, float_range, int_range, model_path,
                                    positive_int, seed)

# More trials or grasps than this per object and call is a typo, not a benchmark.
MAX_TRIALS = 100_000
MAX_BATCH = 100_000


def register(subparsers) -> None:
    from dexdrake.evaluation import APPROACH_OVERSHOOT, METHODS

    parser = subparsers.add_parser(
        "evaluate", help="the paper's simulated grasp success protocol (per-object success, MAGD, coverage)",
        description="For each object and trial: a random stable pose and yaw, a rendered partial view, the "
                    "method's grasp in the camera frame, mapped to the object frame and executed in a lift "
                    "trial. Methods: " + ", ".join(METHODS) + ".",
    )
    parser.add_argument("--objects", nargs="+", default=None, metavar="NAME_OR_FILE",
                        help="library object names or OBJ/STL/URDF/SDF files (default: the test split)")
    parser.add_argument("--methods", "--method", nargs="+", default=None, metavar="METHOD", dest="methods",
                        help="methods to evaluate (default: every method whose checkpoints are found)")
    parser.add_argument("--trials", type=int_range(1, MAX_TRIALS), default=20, help="trials per object and seed (default 20)")
    parser.add_argument("--seed", type=seed, default=None, help="one seed, 0 to 2**32-1 (default 0)")
    parser.add_argument("--seeds", type=seed, nargs="+", default=None,
                        help="several seeds: each is run and the report gives the mean and spread")
    parser.add_argument("--no-scene-check", action="store_true",
                        help="skip the scene-consistency check before ranking (ablation): keep candidates whose "
                             "hand meets the table, the observed cloud or occluded space")
    parser.add_argument("--batch", type=int_range(1, MAX_BATCH), default=200,
                        help="grasps generated per trial for the ranked (+evaluator/+discriminator) methods (default 200)")
    parser.add_argument("--model", type=model_path, default=None, metavar="DIR",
                        help="model directory with generator/, discriminator/, evaluator/, ffhnet/ (and cgan/generator/ "
                             "for --metrics) checkpoints as `dexdrake train --out DIR` writes them "
                             "(default: the shipped dexdrake/learning/pretrained/)")
    parser.add_argument("--metrics", action="store_true",
                        help="also report MAGD and coverage of the learned generators on a dataset split (needs --data)")
    parser.add_argument("--data", default=None, metavar="DIR", help="dataset directory for --metrics")
    parser.add_argument("--metrics-split", default="test", help="dataset split for --metrics (default test)")
    parser.add_argument("--metrics-samples", type=int_range(1, MAX_BATCH), default=100, help="grasps generated per view for --metrics (default 100)")
    parser.add_argument("--metrics-items", type=positive_int, default=None, help="views used for --metrics (default: all)")
    parser.add_argument("--workers", type=int_range(1, 256), default=1, help="worker processes (default 1)")
    parser.add_argument("--device", type=device, default="cpu", help="torch device of the learned models (default cpu)")
    parser.add_argument("--approach-distance", type=float_range(0.0, 0.1), default=0.025, metavar="M",
                        help="guarded approach: the hand starts this far behind each grasp and moves in until "
                             "just before contact (default 0.025, the paper's pull-back; 0 places it at the grasp)")
    parser.add_argument("--approach-overshoot", type=float_range(0.0, 0.1), default=APPROACH_OVERSHOOT, metavar="M",
                        help="let the guarded approach go on up to this far past each grasp until the hand meets "
                             f"the object (a move-until-contact; default {APPROACH_OVERSHOOT}; 0: it ends at the "
                             "grasp, as before session 16)")
    parser.add_argument("--press-depth", type=float_range(0.0, 0.05), default=0.0, metavar="M",
                        help="compliant press: while the fingers close, the hand hangs on a vertical wrist "
                             "spring whose top moves down this far (m), so fingertips that reach the table slide "
                             "along it under a low object (default 0: the hand holds still)")
    parser.add_argument("--time-step", type=float_range(0.0, 0.01, low_open=True), default=None,
                        help="lift-trial plant time step in s, in (0, 0.01] (default 0.002)")
    parser.add_argument("--report", default=None, metavar="DIR",
                        help="write sim_benchmark.json, per_object.md, per_object.csv, trials.csv and success.png here; "
                             "finished trials are journaled there, so the same command resumes a stopped run")
    parser.add_argument("--stop-after", type=float_range(0.01, 1e6), default=None, metavar="MINUTES",
                        help="start no trial after this many minutes (needs --report; the running ones finish, "
                             "the journal keeps them); the same command goes on, exit status 1 until complete")
    parser.add_argument("--fresh", action="store_true",
                        help="discard the finished trials journaled in --report DIR by an earlier, unfinished run")
    parser.add_argument("--tasks", nargs="*", default=None, metavar="TASK",
                        help="instead: the paper's task-oriented table (DexAfford-Prompt) over these tasks of "
                             "scenarios/tasks.yaml (none named: all), --trials per task (use 10), --seed, "
                             "--workers, --methods heuristic|dexgan (the grasp source), --model DIR; --report DIR "
                             "writes task_oriented.json / .md")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    parser.add_argument("--json", action="store_true", help="print the results document as JSON on stdout")
    parser.set_defaults(handler=run)
    _DEFAULTS.update(vars(parser.parse_args([])))


# Every option's default (filled by `register`), so that --tasks can name the options it does not take.
_DEFAULTS: dict = {}
# What `dexdrake evaluate --tasks` passes on to the task table (the rest belongs to the success protocol).
_TASK_OPTIONS = ("tasks", "trials", "seed", "workers", "methods", "model", "report", "json", "no_progress", "handler")


def _run_tasks(args) -> int:
    """`dexdrake evaluate --tasks`: the task-oriented table (dexdrake.affordance.evaluate)."""
    from dexdrake.affordance.evaluate import TASK_CASES, main as evaluate_tasks
    from dexdrake.errors import DexdrakeError

    ignored = [name for name, value in vars(args).items()
               if name in _DEFAULTS and name not in _TASK_OPTIONS and value != _DEFAULTS[name]]
    if ignored:
        flags = ", ".join("--" + name.replace("_", "-") for name in sorted(ignored))
        raise DexdrakeError(f"--tasks runs the task table, which does not take {flags} (those set up the success "
                            "protocol); drop them, or run without --tasks")
    unknown = [task for task in args.tasks if task not in TASK_CASES]
    if unknown:
        raise DexdrakeError(f"unknown task {unknown[0]!r} for --tasks; the tasks are {', '.join(TASK_CASES)}")
    argv = ["--trials", str(args.trials), "--seed", str(0 if args.seed is None else args.seed),
            "--workers", str(args.workers)]
    if args.tasks:
        argv += ["--tasks", *args.tasks]
    methods = args.methods or []
    if any(method not in ("heuristic", "dexgan") for method in methods) or len(methods) > 1:
        raise DexdrakeError(f"--tasks takes one grasp source as --methods: heuristic or dexgan (the task "
                            f"scenarios rank with the evaluator themselves), got {' '.join(methods)}")
    if methods:
        argv += ["--generator", methods[0]]
    if args.model is not None:
        argv += ["--model", str(args.model)]
    if args.report is not None:
        check_output_dir(args.report, what="--report", allow_existing=True)
        argv += ["--out", args.report]
    if args.json:
        argv.append("--json")
    return evaluate_tasks(argv)


def run(args) -> int:
    import dataclasses as dc

    from dexdrake import evaluation, report
    from dexdrake.datagen.lift_trial import LiftTrialConfig
    from dexdrake.errors import DexdrakeError

    if args.seed is not None and args.seeds is not None:
        raise DexdrakeError("pass either --seed S or --seeds S1 S2 ..., not both")
    if args.tasks is not None:
        return _run_tasks(args)
    seeds = args.seeds if args.seeds is not None else [0 if args.seed is None else args.seed]
    if args.metrics and args.data is None:
        raise DexdrakeError("--metrics compares against a dataset's lifted grasps; pass --data DIR")
    check_device(args.device)
    if args.report is not None:  # before the evaluation, not after it
        check_output_dir(args.report, what="--report", allow_existing=True)
    if args.metrics:  # the dataset and its split too: a typo must not cost the whole evaluation
        from dexdrake.learning import dataset

        dataset.open_dataset(args.data).split(args.metrics_split)
    lift = LiftTrialConfig(approach_distance=args.approach_distance, approach_overshoot=args.approach_overshoot,
                           press_depth=args.press_depth)
    if args.time_step is not None:
        lift = dc.replace(lift, time_step=args.time_step)
    if args.methods is None:
        methods = evaluation.available_methods(args.model)
        skipped = [m for m in evaluation.METHODS if m not in methods]
        if skipped:
            print(f"dexdrake evaluate: no checkpoints for {', '.join(skipped)}; evaluating {', '.join(methods)} "
                  "(pass --model DIR to add them)", file=sys.stderr)
    else:
        methods = evaluation.check_methods(args.methods, args.model)
    config = evaluation.EvaluationConfig(trials=args.trials, batch=args.batch, device=args.device, lift=lift,
                                         approach_distance=args.approach_distance,
                                         approach_overshoot=args.approach_overshoot,
                                         scene_check=not args.no_scene_check)
    objects = evaluation.resolve_objects(args.objects)
    if args.report is None:
        if args.stop_after is not None or args.fresh:
            raise DexdrakeError(f"{'--stop-after' if args.stop_after is not None else '--fresh'} needs --report DIR: "
                                "the journal of finished trials lives there")
        results, records = _run_protocol(args, objects, methods, seeds, config, journal=None)
    else:
        from dexdrake.datagen.run_lock import exclusive_run
        from dexdrake.evaluation_journal import EvaluationJournal

        with exclusive_run(args.report, command="dexdrake evaluate"):
            journal = EvaluationJournal.open(args.report, evaluation.journal_settings(methods, config, args.model),
                                             fresh=args.fresh)
            results, records = _run_protocol(args, objects, methods, seeds, config, journal=journal)
            if not results["complete"]:
                print(f"dexdrake evaluate: stopped after --stop-after with {results['trials_done']} of "
                      f"{results['trials_total']} trials done (journaled in {journal.path}); run the same "
                      "command again to go on", file=sys.stderr)
                return 1
            return _finish(args, results, records, seeds, journal)
    return _finish(args, results, records, seeds, None)


def _run_protocol(args, objects, methods, seeds, config, journal):
    from dexdrake import evaluation

    results, records = evaluation.run_protocol(
        objects, methods, seeds=seeds, model_dir=args.model, config=config, workers=args.workers,
        progress=not args.no_progress, object_specs=args.objects or [obj.name for obj in objects],
        journal=journal, stop_after_s=None if args.stop_after is None else 60.0 * args.stop_after,
    )
    if journal is not None and results["trials_resumed"]:
        print(f"dexdrake evaluate: resumed {results['trials_resumed']} finished trials from {journal.path}",
              file=sys.stderr)
    return results, records


def _finish(args, results, records, seeds, journal) -> int:
    """The complete run's metrics, report and printout; the journal goes once the report is written."""
    from dexdrake import evaluation, report

    if args.metrics:
        results["metrics"] = evaluation.generator_metrics(
            args.data, args.model, split=args.metrics_split, num_samples=args.metrics_samples,
            max_items=args.metrics_items, seed=seeds[0], device=args.device)
    if args.report is not None:
        paths = report.write_report(results, args.report, records)
        print(f"dexdrake evaluate: wrote {', '.join(str(p) for p in paths.values())}", file=sys.stderr)
        if journal is not None:
            journal.remove()
    if args.json:
        sys.stdout.write(report.to_json_text(results))
    else:
        sys.stdout.write(report.markdown_table(results))
    return 0
