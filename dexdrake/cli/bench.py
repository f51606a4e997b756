"""`dexdrake bench {inference,trials,agreement,hand,pipeline,gate}`: latency and throughput figures (benchmarks, not tests).

Each benchmark is a function in the library (dexdrake.benchmarks.inference, dexdrake.benchmarks.trials,
dexdrake.benchmarks.hand, dexdrake.benchmarks.pipeline, dexdrake.learning.gate); this module only parses arguments and
prints the dict it returns.
"""

from __future__ import annotations

import json

from dexdrake.cli.arguments import int_range, seed
from dexdrake.paths import TRAINING_SPLIT

# Upper bounds: a benchmark asks for a figure, not for the machine's memory.
MAX_GRASPS = 100_000
MAX_TRIALS = 10_000
MAX_REPEATS = 10_000


def _print_figures(figures: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(figures, indent=2))
        return
    width = max(len(key) for key in figures)
    for key, value in figures.items():
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        print(f"{key:<{width}}  {shown}")


def _bench_inference(args) -> int:
    from dexdrake.benchmarks import scene_check
    from dexdrake.benchmarks.inference import inference_benchmark

    figures = inference_benchmark(num_samples=args.n, repeats=args.repeats, precision=args.precision)
    # The scene check on as many candidates, in the same run: its cost against the inference path's.
    figures.update(scene_check.benchmark(num_grasps=args.n, repeats=max(3, args.repeats // 6)))
    total = figures["scene_check_prepare_ms"] + figures["scene_check_ms"]
    figures["scene_check_ratio"] = round(total / figures["total_ms"], 3)
    _print_figures(figures, args.json)
    return 0


def _bench_trials(args) -> int:
    from dexdrake.benchmarks.trials import trials_benchmark

    _print_figures(trials_benchmark(num_trials=args.n, seed=args.seed, contact=args.contact), args.json)
    return 0


def _bench_agreement(args) -> int:
    from dexdrake.benchmarks.trials import contact_agreement

    report = contact_agreement(trials_per_object=args.trials_per_object, seed=args.seed, settings=args.settings,
                               names=args.objects, workers=args.workers)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"{report['grasps']} grasps ({report['trials_per_object']} per object, seed {report['seed']}), "
          f"{report['wall_seconds']} s")
    for name, row in report["settings"].items():
        print(f"{name:<22} lifted {row['lifted']:.3f}  risen {row['risen']:.3f}  "
              f"{row['trials_per_second_per_core']} trials/s/core  same outcome {row['same_outcome']}  "
              f"same lifted {row['same_lifted']}  same risen {row['same_risen']}")
    return 0


def _bench_hand(args) -> int:
    from dexdrake.benchmarks.hand import hand_benchmark

    _print_figures(hand_benchmark(), args.json)
    return 0


def _bench_pipeline(args) -> int:
    from dexdrake.benchmarks.pipeline import pipeline_benchmark

    _print_figures(pipeline_benchmark(num_samples=args.n, repeats=args.repeats, seed=args.seed), args.json)
    return 0


def _bench_gate(args) -> int:
    from dexdrake.learning import gate, recipes

    if args.config_name is None and args.config is not None:
        args.config_name = {"gan": "generator", "vae": "ffhnet"}[args.model]
    recipe = recipes.load_recipe(args.model, filename=args.config, name=args.config_name, text=args.config_text)
    record = gate.load_group(args.data, args.group)
    result = gate.run_gate(record, recipe, steps=args.steps, progress=not args.json)
    _print_figures(result.to_dict(), args.json)
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="latency and throughput benchmarks")
    benchmarks = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)

    inference = benchmarks.add_parser(
        "inference", help="BPS encoding + generating N grasps + scoring them, on this machine's CPU threads"
    )
    inference.add_argument("--n", type=int_range(1, MAX_GRASPS), default=1000, help="grasps generated per cloud (default 1000)")
    inference.add_argument("--repeats", type=int_range(1, MAX_REPEATS), default=30, help="timed repetitions; the median is shown")
    inference.add_argument("--precision", choices=("auto", "float32", "bfloat16"), default="auto",
                           help="per-sample products of the fast path (default auto: bfloat16 on AMX CPUs)")
    inference.add_argument("--json", action="store_true", help="print the figures as JSON")
    inference.set_defaults(handler=_bench_inference)

    trials = benchmarks.add_parser("trials", help="floating-hand lift trials per second per core")
    trials.add_argument("--n", type=int_range(1, MAX_TRIALS), default=20, help="trials to time (default 20)")
    trials.add_argument("--seed", type=seed, default=0, help="seed for the sampled grasps")
    trials.add_argument("--contact", choices=("point", "hydroelastic"), default="point",
                        help="contact model of the timed trial (default point; hydroelastic is the validation reference)")
    trials.add_argument("--json", action="store_true", help="print the figures as JSON")
    trials.set_defaults(handler=_bench_trials)

    agreement = benchmarks.add_parser(
        "agreement", help="contact settings against the converged reference on one fixed set of heuristic grasps")
    agreement.add_argument("--trials-per-object", type=int_range(1, 100), default=5,
                           help="planned heuristic grasps per object (default 5)")
    agreement.add_argument("--seed", type=seed, default=0, help="seed of the planned grasps")
    agreement.add_argument("--settings", nargs="+", default=None, metavar="NAME",
                           help="settings to compare (default all: trial, point_dt_1e-3, hydroelastic_dt_2e-3; "
                                "the reference always runs)")
    agreement.add_argument("--objects", nargs="+", default=None, metavar="NAME",
                           help="library objects (default: the test split)")
    agreement.add_argument("--workers", type=int_range(1, 256), default=1, help="worker processes (default 1)")
    agreement.add_argument("--json", action="store_true", help="print the report as JSON")
    agreement.set_defaults(handler=_bench_agreement)

    hand_parser = benchmarks.add_parser(
        "hand", help="the simulated Robotiq 3F against its datasheet: fingertip force, closing speed, payload, pad friction")
    hand_parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    hand_parser.set_defaults(handler=_bench_hand)

    pipeline = benchmarks.add_parser("pipeline", help="depth image -> planned trajectory, by stage")
    pipeline.add_argument("--n", type=int_range(1, MAX_GRASPS), default=400, help="grasp candidates generated (default 400)")
    pipeline.add_argument("--repeats", type=int_range(1, MAX_REPEATS), default=5, help="timed repetitions; the median is shown")
    pipeline.add_argument("--seed", type=seed, default=0, help="scenario / sampling seed")
    pipeline.add_argument("--json", action="store_true", help="print the figures as JSON")
    pipeline.set_defaults(handler=_bench_pipeline)

    gate_parser = benchmarks.add_parser(
        "gate", help="the fitting gate: a generator recipe trained on one object-pose group, its precision and coverage")
    gate_parser.add_argument("--data", default=TRAINING_SPLIT, help=f"dataset directory (default {TRAINING_SPLIT})")
    gate_parser.add_argument("--group", default="spray_bottle_00@pose0", help="object-pose group, OBJECT@poseK")
    gate_parser.add_argument("--steps", type=int_range(1, 1_000_000), default=800, help="optimiser steps (default 800)")
    gate_parser.add_argument("--config", default="configs/pretrained.yaml", help="recipe file (default configs/pretrained.yaml)")
    gate_parser.add_argument("--model", choices=("gan", "vae"), default="gan",
                             help="gan: DexGAN's generator (default); vae: the FFHNet cVAE's decoder")
    gate_parser.add_argument("--config_name", default=None,
                             help="named recipe in --config (default: generator for gan, ffhnet for vae)")
    gate_parser.add_argument("--config_text", default=None, help="recipe overrides, e.g. '{normalization: layer}'")
    gate_parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    gate_parser.set_defaults(handler=_bench_gate)
