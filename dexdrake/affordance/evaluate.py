"""The paper's task-oriented grasping table, regenerated in simulation (`python -m dexdrake.affordance.evaluate`).

Per task (`TASK_CASES`: the scenario of scenarios/tasks.yaml and the part the task should grasp), T
trials of the whole Drake diagram (`dexdrake.pipeline.run`: camera -> cloud -> grasps -> affordance
filter -> ranking -> IK -> execution -> lift check) from a random scene: the object in a resting pose
drawn by its probability (as `dexdrake evaluate`'s success protocol and the floating protocol draw it),
its position jittered by ±3 cm and its yaw uniform in [0, 360°) on the table, and the camera on the
table's far side at a random azimuth (±35°), distance and height, looking at the object. Each trial's
randomness comes from SeedSequence([seed, crc32(task), trial]); the resting pose from its own stream
(SeedSequence([seed, crc32(task), trial, 1])), so the position, yaw and camera of a trial are those of
the protocol before the pose was drawn (always pose 0).

Reported per task, separately (fractions):
- ``part_accuracy``: the stage chose the task's part (`TASK_CASES`);
- ``segmentation_iou``: IoU of the chosen part's cloud points with the points truly on that part
  (`dexdrake.affordance.truth`);
- ``task_success``: lifted (the run's success) **and** at the end of the lift the hand's contacts are
  on the intended part (at least half of the hand-object contacts);
plus ``lifted`` alone and ``trials``. Written to ``docs/results/task_oriented.json`` and a markdown
table beside it (``task_oriented.md``) with the command that made them. ``--protocol floating`` runs
the floating-hand trials of `dexdrake.affordance.floating` instead (``task_oriented_floating.*``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from dexdrake.affordance import rankings
from dexdrake.affordance.config import DEFAULT_PART_SAMPLES, FILTERS
from dexdrake.cli.arguments import model_path
from dexdrake.errors import DexdrakeError
from dexdrake.evaluation import draw_resting_pose  # the success protocol's draw
from dexdrake.paths import scenarios_dir
from dexdrake.worker_pool import RecyclingPool

# Task name -> (scenario name in scenarios/tasks.yaml, the part the task grasps).
TASK_CASES = {
    "hammer hand over": ("HammerHandOver", "head"),
    "hammer use": ("HammerUse", "handle"),
    "pan grab": ("PanGrab", "handle"),
    "spray use": ("SprayUse", "trigger_head"),
    "brush grab": ("BrushGrab", "handle"),
    "mug pour": ("MugPour", "handle"),
    "drill use": ("DrillUse", "handle"),
    "bottle open": ("BottleOpen", "cap"),
}
METRICS = ("part_accuracy", "segmentation_iou", "task_success", "task_success_rise", "lifted", "on_part",
           "lying_flat", "oracle_task_success", "kept_task_success")
# An object whose resting pose is lower than this (m) lies flat: the dataset card (docs/dataset.md) finds
# no lifted grasp of the floating hand on objects 1.6-3.8 cm high.
FLAT_HEIGHT = 0.04
# The scene's randomisation (m, deg).
POSITION_JITTER = 0.03
CAMERA_AZIMUTH_DEG = 35.0
CAMERA_DISTANCE = (0.38, 0.50)
CAMERA_HEIGHT = (0.65, 0.80)
# The planner's wall-clock budget in the table's trials (s): long enough that every trial tries up to
# grasping.ik.max_candidates whatever the machine's load (with the scenarios' 2 s, a loaded machine
# tried 13 of 30 candidates and found no plan where an idle one may).
EVALUATION_PLANNING_TIME = 60.0
# Trials a worker process runs before a fresh one replaces it, per protocol. Drake 1.51's Python
# bindings keep part of every diagram built: a worker of the diagram protocol grew by ~160 MB a trial
# (11 GB after 68 trials, when the machine ran out of memory); a floating trial builds far less.
TRIALS_PER_WORKER = {"diagram": 10, "floating": 100}


def tasks_file() -> Path:
    return scenarios_dir() / "tasks.yaml"


def look_at(p_WC: np.ndarray, p_WT: np.ndarray) -> np.ndarray:
    """Rotation R_WB of a Drake camera body at ``p_WC`` looking at ``p_WT`` (+z forward, +y down in the image)."""
    z = np.asarray(p_WT, float) - np.asarray(p_WC, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def trial_scenario(task: str, trial: int, seed: int = 0, *, filter_method: str | None = None,
                   generator: str = "heuristic", evaluator: bool = False, model: str | None = None,
                   part_samples: int | None = None, base=None):
    """The scenario of one trial: the task's scenario with a random object pose and camera view.
    ``model``: a model folder (generator/, evaluator/) instead of the shipped one; ``part_samples``
    instead of the scenario's grasping.affordance.part_samples."""
    from pydrake.common.schema import Transform  # lazy: after _worker sets OMP_NUM_THREADS (torch)
    from pydrake.math import RigidTransform, RotationMatrix  # lazy: after _worker sets OMP_NUM_THREADS (torch)

    from dexdrake.objects import get_object  # lazy: after _worker sets OMP_NUM_THREADS (torch)
    from dexdrake.scenario import DexGan, LoadScenario, RankerConfig  # lazy: after _worker sets OMP_NUM_THREADS (torch)

    name, _ = TASK_CASES[task]
    scenario = base or LoadScenario(filename=tasks_file(), scenario_name=name)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(task.encode()), int(trial)]))
    scenario.random_seed = int(rng.integers(0, 2**31))
    item = scenario.objects[0]
    pose_rng = np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(task.encode()), int(trial), 1]))
    item.resting_pose = draw_resting_pose(get_object(item.name), pose_rng)
    table_frame = item.pose.base_frame
    p_TO = np.array([-0.05, 0.0, 0.0]) + np.r_[rng.uniform(-POSITION_JITTER, POSITION_JITTER, 2), 0.0]
    yaw = rng.uniform(0.0, 2.0 * math.pi)
    item.pose = Transform(RigidTransform(RotationMatrix.MakeZRotation(yaw), p_TO))
    item.pose.base_frame = table_frame
    # The table top is at world [0.55, 0, 0] in the task scenarios (the default directives).
    p_WT = np.array([0.55, 0.0, 0.0]) + p_TO + [0.0, 0.0, 0.04]
    azimuth = math.radians(rng.uniform(-CAMERA_AZIMUTH_DEG, CAMERA_AZIMUTH_DEG))
    distance, height = rng.uniform(*CAMERA_DISTANCE), rng.uniform(*CAMERA_HEIGHT)
    p_WC = p_WT + [distance * math.cos(azimuth), distance * math.sin(azimuth), height]
    camera = scenario.cameras[scenario.grasping.camera]
    camera.X_PB = Transform(RigidTransform(RotationMatrix(look_at(p_WC, p_WT)), p_WC))
    ik = scenario.grasping.ik
    ik.max_planning_time = max(ik.max_planning_time, EVALUATION_PLANNING_TIME)
    if part_samples is not None:
        scenario.grasping.affordance.part_samples = int(part_samples)
    if filter_method == "none":
        # The baseline: the stage still chooses the part (and the contacts are read), but every grasp of
        # the generator passes (no part-aimed grasps either).
        scenario.grasping.affordance.num_nearest = scenario.grasping.num_samples
        scenario.grasping.affordance.filter = "palm"
        scenario.grasping.affordance.part_samples = 0
    elif filter_method is not None:
        scenario.grasping.affordance.filter = filter_method
    if generator == "dexgan":
        scenario.grasping.generator = DexGan() if model is None else DexGan(checkpoint=str(Path(model) / "generator"))
    if evaluator:
        scenario.grasping.evaluator = RankerConfig(checkpoint="pretrained://evaluator")
    if model is not None and scenario.grasping.evaluator.checkpoint is not None:
        scenario.grasping.evaluator.checkpoint = str(Path(model) / "evaluator")
    return scenario


def run_trial(task: str, trial: int, seed: int = 0, filter_method: str | None = None, generator: str = "heuristic",
              evaluator: bool = False, model: str | None = None, part_samples: int | None = None) -> dict:
    """One trial: the pipeline's result reduced to the table's numbers (and the run's message)."""
    from dexdrake.affordance.floating import resting_height  # lazy: after _worker sets OMP_NUM_THREADS (torch)
    from dexdrake.objects import get_object  # lazy: after _worker sets OMP_NUM_THREADS (torch)
    from dexdrake.pipeline import run  # lazy: after _worker sets OMP_NUM_THREADS (torch)

    _, expected_part = TASK_CASES[task]
    scenario = trial_scenario(task, trial, seed, filter_method=filter_method, generator=generator,
                              evaluator=evaluator, model=model, part_samples=part_samples)
    item = scenario.objects[0]
    obj = get_object(item.name)
    rest = {"resting_pose": int(item.resting_pose),
            "resting_height_cm": round(100 * resting_height(obj, obj.stable_poses()[item.resting_pose][0]), 2)}
    started = time.perf_counter()
    try:
        result = run(scenario)
    except DexdrakeError as error:
        return {"task": task, "trial": trial, "part": None, "part_correct": False, "segmentation_iou": 0.0,
                "lifted": False, "on_part": False, "task_success": False, "message": str(error),
                "seconds": time.perf_counter() - started, **rest}
    affordance = result.affordance or {}
    lifted = bool(result.success)
    on_part = bool(affordance.get("contacts_on_part", False))
    return {"task": task, "trial": trial, "part": affordance.get("part"),
            "part_correct": affordance.get("part") == expected_part,
            "segmentation_iou": float(affordance.get("segmentation_iou", 0.0)),
            "lifted": lifted, "on_part": on_part, "task_success": lifted and on_part,
            "hand_contacts": affordance.get("hand_contacts", {}), "message": result.message,
            "seconds": round(time.perf_counter() - started, 2), **rest}


def _worker(args) -> dict:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    protocol, *rest = args
    if protocol == "floating":
        import torch  # lazy: after OMP_NUM_THREADS

        from dexdrake.affordance.floating import run_floating_task_trial

        torch.set_num_threads(1)
        task, trial, seed, filter_method, generator, _, model, part_samples, oracle = rest
        return run_floating_task_trial(task, trial, seed, filter_method, generator, model, part_samples, oracle)
    return run_trial(*rest[:-1])


def summarize(records: list[dict], tasks) -> dict:
    """{"tasks": {task: {part_accuracy, segmentation_iou, task_success, task_success_rise, lifted, on_part,
    trials}}, "average": {...}} (fractions; None where a trial kind does not measure it)."""
    table = {}
    for task in tasks:
        rows = [r for r in records if r["task"] == task]
        if not rows:
            continue
        ious = [r["segmentation_iou"] for r in rows if r["segmentation_iou"] is not None]
        table[task] = {
            "part_accuracy": round(float(np.mean([r["part_correct"] for r in rows])), 4),
            # None where the part points are the ground truth (the floating protocol).
            "segmentation_iou": round(float(np.mean(ious)), 4) if ious else None,
            "task_success": round(float(np.mean([r["task_success"] for r in rows])), 4),
            # The paper's criterion (rose > 15 cm, held or not) with the contacts on the part; None where
            # the trial does not say (the diagram's lift check reports held lifts only).
            "task_success_rise": (round(float(np.mean([r["risen"] and r["on_part"] for r in rows])), 4)
                                  if all("risen" in r for r in rows) else None),
            "lifted": round(float(np.mean([r["lifted"] for r in rows])), 4),
            "on_part": round(float(np.mean([r["on_part"] for r in rows])), 4),
            # The floating protocol's: the object's resting pose under FLAT_HEIGHT, and with --oracle the
            # share of trials where any kept grasp does the task, and of the kept grasps that do.
            "lying_flat": _mean_or_none(rows, lambda r: r["resting_height_cm"] < 100 * FLAT_HEIGHT,
                                        "resting_height_cm"),
            "oracle_task_success": _mean_or_none(rows, lambda r: r["oracle"]["task_success"] > 0, "oracle"),
            "kept_task_success": _mean_or_none(
                rows, lambda r: r["oracle"]["task_success"] / max(r["oracle"]["kept"], 1), "oracle"),
            "trials": len(rows),
        }
    average = {}
    for key in METRICS if table else ():
        values = [row[key] for row in table.values() if row[key] is not None]
        average[key] = round(float(np.mean(values)), 4) if values else None
    return {"tasks": table, "average": average}


def _mean_or_none(rows: list[dict], value, key: str) -> float | None:
    """The mean of value(row) over rows, or None when a row lacks ``key`` (or holds None there); a trial
    that stopped before its grasp (no view, no candidate) counts as 0 where ``key`` is "oracle"."""
    if not rows or not all(key in r for r in rows):
        return None
    return round(float(np.mean([bool(r[key] is not None) and float(value(r)) for r in rows])), 4)


def markdown_table(summary: dict, command: str, title: str) -> str:
    """The paper-style table: one column per task, rows part accuracy, segmentation IoU, task success."""
    tasks = list(summary["tasks"])
    head = "| | " + " | ".join(tasks) + " | average |"
    rule = "|---|" + "---|" * (len(tasks) + 1)
    lines = [f"## {title}", "", f"`{command}`", "", head, rule]
    labels = {"part_accuracy": "part selection", "segmentation_iou": "segmentation IoU",
              "task_success": "task success (lifted, contacts on the part)",
              "task_success_rise": "task success, rose > 15 cm (the paper's criterion)", "lifted": "lifted (any part)",
              "on_part": "contacts on the part (lifted or not)",
              "lying_flat": f"object lying flat (< {100 * FLAT_HEIGHT:.0f} cm high)",
              "oracle_task_success": "any kept grasp does the task (oracle)",
              "kept_task_success": "kept grasps that do the task"}
    for key in METRICS:
        if summary["average"][key] is None:
            if key == "segmentation_iou":
                cells = " | ".join("truth" for _ in tasks)
                lines.append(f"| {labels[key]} | {cells} | (ground-truth part points) |")
            continue
        cells = ["-" if summary["tasks"][t][key] is None else f"{100 * summary['tasks'][t][key]:.0f} %"
                 for t in tasks]
        lines.append(f"| {labels[key]} | " + " | ".join(cells) + f" | **{100 * summary['average'][key]:.1f} %** |")
    trials = sorted({summary["tasks"][t]["trials"] for t in tasks})
    lines += ["", f"Trials per task: {', '.join(map(str, trials))}."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dexdrake.affordance.evaluate",
        description="The paper's task-oriented grasping table in simulation: each task of scenarios/tasks.yaml "
        "from random object poses and camera views, through the whole Drake diagram.")
    parser.add_argument("--tasks", nargs="+", default=list(TASK_CASES), choices=list(TASK_CASES), metavar="TASK",
                        help=f"tasks to run (default: all: {', '.join(TASK_CASES)})")
    parser.add_argument("--trials", type=int, default=10, help="trials per task (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scenes (default 0)")
    parser.add_argument("--filter", dest="filters", nargs="+", default=["closing"], choices=[*FILTERS, "none"],
                        help="KNN filter cost(s); several compare them on the same scenes; 'none' keeps every grasp "
                        "of the generator (the baseline without the filter) (default: closing, the scenario default)")
    parser.add_argument("--generator", default="heuristic", choices=["heuristic", "dexgan"],
                        help="grasp generator: the heuristic sampler or the shipped DexGAN (default heuristic)")
    parser.add_argument("--evaluator", action="store_true", help="rank with the shipped DexEvaluator")
    parser.add_argument("--model", type=model_path, default=None, metavar="DIR",
                        help="a model folder (generator/, evaluator/, as `dexdrake train all` writes) instead of the "
                        "shipped model, for the DexGAN generator and the ranking evaluator")
    parser.add_argument("--protocol", default="diagram", choices=["diagram", "floating"],
                        help="diagram: the whole Drake diagram per trial (camera, segmentation, IK, the arm; ~50 s); "
                        "floating: the success protocol's floating-hand lift trial on the evaluator's best kept "
                        "grasp, ground-truth part points (dexdrake.affordance.floating; ~1 s) (default diagram)")
    parser.add_argument("--part-samples", type=int, default=None,
                        help="heuristic grasps aimed at the part's points added to the candidates (default: the "
                        f"scenario's grasping.affordance.part_samples, {DEFAULT_PART_SAMPLES})")
    parser.add_argument("--oracle", action="store_true",
                        help="floating protocol only: execute every kept grasp, not only the evaluator's best (about "
                        "k = 30 times the cost), and report how often any of them does the task: the stage's ceiling")
    parser.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    parser.add_argument("--out", default=None, help="write task_oriented.json / .md here (e.g. docs/results)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    args = parser.parse_args(argv)
    if args.trials < 1 or args.workers < 1:
        parser.error("--trials and --workers must be >= 1")
    if args.part_samples is not None and args.part_samples < 0:
        parser.error(f"--part-samples must be >= 0, got {args.part_samples}")
    if args.oracle and args.protocol != "floating":
        parser.error("--oracle needs --protocol floating (the diagram runs one grasp per trial)")
    if args.model is not None:
        missing = [name for name in ("generator", "evaluator") if not (Path(args.model) / name).is_dir()]
        if missing:
            parser.error(f"--model {args.model} has no {' or '.join(missing)} folder (a model folder as "
                         "`dexdrake train all` writes)")
    command = shlex.join(["python", "-m", "dexdrake.affordance.evaluate",
                          *(argv if argv is not None else sys.argv[1:])])
    jobs = [(args.protocol, task, trial, args.seed, method, args.generator, args.evaluator, args.model,
             args.part_samples, args.oracle)
            for method in args.filters for task in args.tasks for trial in range(args.trials)]
    records = {method: [] for method in args.filters}
    started = time.perf_counter()
    with RecyclingPool(args.workers, TRIALS_PER_WORKER[args.protocol]) as pool:
        for job, record in zip(jobs, pool.map(_worker, jobs)):
            record["filter"] = job[4]
            records[job[4]].append(record)
            iou = "truth" if record["segmentation_iou"] is None else f"{record['segmentation_iou']:.2f}"
            print(f"[{sum(map(len, records.values()))}/{len(jobs)}] {job[4]} {record['task']} #{record['trial']}: "
                  f"part {record['part']}, iou {iou}, lifted {record['lifted']}, "
                  f"on part {record['on_part']} ({record['seconds']:.1f} s) {record['message'][:90]}",
                  file=sys.stderr, flush=True)
    output = {}
    for method in args.filters:
        summary = summarize(records[method], args.tasks)
        summary.update({"filter": method, "generator": args.generator, "evaluator": args.evaluator, "model": args.model,
                        "protocol": args.protocol,
                        "seed": args.seed, "command": command, "records": records[method]})
        output[method] = summary
    elapsed = time.perf_counter() - started
    first = output[args.filters[0]]
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        keys = ("tasks", "average", "filter", "generator", "evaluator", "model", "protocol", "seed", "command")
        result = {key: first[key] for key in keys}
        if len(args.filters) > 1:
            result["comparison"] = {m: {"tasks": output[m]["tasks"], "average": output[m]["average"]}
                                    for m in args.filters}
        # The diagram's table is the task table; the floating protocol's sits beside it.
        stem = "task_oriented" if args.protocol == "diagram" else "task_oriented_floating"
        (out / f"{stem}.json").write_text(json.dumps(result, indent=2) + "\n")
        trials = {m: output[m]["records"] for m in args.filters}
        # An --oracle run's views and executed grasps go beside the records, for rescoring them offline.
        rankings.write_oracle_inputs(out / f"{stem}_oracle_inputs.npz", trials)
        (out / f"{stem}_trials.json").write_text(json.dumps(trials, indent=1) + "\n")
        text = ["# Task-oriented grasping in simulation (DexAfford-Prompt)", "",
                f"Generated by `{command}` in {elapsed / 60:.1f} min. The first table is the default filter.", ""]
        for method in args.filters:
            text.append(markdown_table(output[method], command, f"KNN filter: {method}"))
        (out / f"{stem}.md").write_text("\n".join(text))
    if args.json:
        print(json.dumps({m: {k: v for k, v in output[m].items() if k != "records"} for m in output}, indent=2))
    else:
        for method in args.filters:
            print(markdown_table(output[method], command, f"KNN filter: {method}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
