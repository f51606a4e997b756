"""Rankings of the KNN filter's kept grasps, compared offline on the floating protocol's --oracle trials.

The stage keeps the k grasps of least filter cost (`dexdrake.affordance.knn`) and the DexEvaluator ranks
them (the paper's order); the first one executes. A trial of
``python -m dexdrake.affordance.evaluate --protocol floating --oracle`` executes all k and records, per
grasp in the evaluator's order, its score, its filter cost and what the lift did
(`dexdrake.affordance.floating`, ``record["oracle"]["grasps"]``). Any rule that picks one of the k can
then be scored on those same trials without simulating again:

    python -m dexdrake.affordance.rankings runs/oracle/task_oriented_floating_trials.json [...]

prints, per rule and task, how often its pick does the task (lifted, most contacts on the part), beside
the ceiling (any kept grasp does it) and a random pick (the mean over the kept grasps). The run also
writes ``task_oriented_floating_oracle_inputs.npz`` (each trial's BPS and its executed grasps in the
view's centroid frame), so ``--rescore MODEL`` puts another evaluator's scores on the same grasps and
compares the rules with it, in seconds instead of an hour of lift trials: the outcomes do not depend
on the evaluator, only the filter chose the grasps.

The ``closing`` filter's cost (`knn.closing_costs`) encodes what the rules read: 100 x the fingers
predicted to land off the part (0-3) + 10 x the touches off it (0-4) + the palm's squared distance
to the part centroid (m², under 9).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from dexdrake.errors import DexdrakeError


def fingers_off_part(cost: float) -> int:
    """The fingers (0-3) the closing cost predicts to land off the part."""
    return int(cost // 100.0)


def touches_off_part(cost: float) -> int:
    """The touches (fingers or palm, 0-4) the closing cost predicts off the part."""
    return int((cost % 100.0) // 10.0)


def pick_by_evaluator(grasps: list[dict]) -> int:
    """The evaluator's best (the stage's rule today): the first of the evaluator's order."""
    return max(range(len(grasps)), key=lambda i: (grasps[i]["score"], -i))


def pick_by_filter(grasps: list[dict]) -> int:
    """The filter's least cost, ignoring the evaluator."""
    return min(range(len(grasps)), key=lambda i: (grasps[i]["filter_cost"], i))


def pick_best_tier(grasps: list[dict]) -> int:
    """The evaluator's best among the grasps with the fewest fingers predicted off the part."""
    return min(range(len(grasps)), key=lambda i: (fingers_off_part(grasps[i]["filter_cost"]), -grasps[i]["score"], i))


def pick_with_tier_penalty(penalty: float):
    """A rule: the highest evaluator score less ``penalty`` per finger predicted off the part."""

    def pick(grasps: list[dict]) -> int:
        return max(range(len(grasps)),
                   key=lambda i: (grasps[i]["score"] - penalty * fingers_off_part(grasps[i]["filter_cost"]), -i))

    return pick


def pick_among_filter_first(count: int):
    """A rule: the evaluator's best among the ``count`` grasps of least filter cost."""

    def pick(grasps: list[dict]) -> int:
        first = sorted(range(len(grasps)), key=lambda i: (grasps[i]["filter_cost"], i))[:count]
        return max(first, key=lambda i: (grasps[i]["score"], -i))

    return pick


RULES = {
    "evaluator (the stage today)": pick_by_evaluator,
    "filter cost only": pick_by_filter,
    "fewest fingers off the part, then evaluator": pick_best_tier,
    **{f"evaluator - {penalty:g} per finger off the part": pick_with_tier_penalty(penalty)
       for penalty in (0.05, 0.1, 0.2, 0.3)},
    **{f"evaluator among the filter's first {count}": pick_among_filter_first(count) for count in (5, 10, 15)},
}


def does_task(grasp: dict) -> bool:
    return bool(grasp["lifted"] and grasp["on_part"])


def compare(records: list[dict], rules: dict | None = None) -> dict:
    """{"tasks": [...], "rows": {rule: {task: fraction}, ..., "ceiling": ..., "random pick": ...}} over
    the --oracle trial records (a trial without executed grasps counts as a failure for every rule)."""
    rules = RULES if rules is None else rules
    tasks = list(dict.fromkeys(record["task"] for record in records))
    rows: dict[str, dict[str, float]] = {}

    def fraction(value_of) -> dict[str, float]:
        out = {}
        for task in tasks:
            values = []
            for record in records:
                if record["task"] != task:
                    continue
                grasps = (record.get("oracle") or {}).get("grasps") or []
                values.append(float(value_of(grasps)) if grasps else 0.0)
            out[task] = float(np.mean(values))
        out["average"] = float(np.mean([out[task] for task in tasks])) if tasks else 0.0
        return out

    for name, rule in rules.items():
        rows[name] = fraction(lambda grasps, rule=rule: does_task(grasps[rule(grasps)]))
    rows["ceiling (any kept grasp)"] = fraction(lambda grasps: any(map(does_task, grasps)))
    rows["random pick"] = fraction(lambda grasps: np.mean([does_task(grasp) for grasp in grasps]))
    return {"tasks": tasks, "rows": rows}


def markdown(comparison: dict) -> str:
    tasks = comparison["tasks"]
    lines = ["| rule | " + " | ".join(tasks) + " | average |", "|---" * (len(tasks) + 2) + "|"]
    for name, row in comparison["rows"].items():
        lines.append(f"| {name} | " + " | ".join(f"{100 * row[task]:.0f} %" for task in tasks)
                     + f" | **{100 * row['average']:.1f} %** |")
    return "\n".join(lines)


INPUT_ARRAYS = ("rotations", "translations", "joints")


def write_oracle_inputs(path, trials: dict) -> bool:
    """Move every record's ``oracle_inputs`` (`dexdrake.affordance.floating`) out of ``trials`` ({filter:
    [record, ...]}, as the trials JSON holds them) into the npz file ``path``: per filter F, ``F.rows``
    (the records that have them), ``F.bps`` and ``F.X_WCentroid`` (the view's centroid frame in the world;
    one row each), ``F.first`` / ``F.count`` (their grasps in ``F.rotations``, ``F.translations``,
    ``F.joints``, centroid frame, in the records' grasp order). -> whether any was written (no file
    without them)."""
    arrays = {}
    for method, records in trials.items():
        rows, bps, frames, first, count, grasps = [], [], [], [], [], {name: [] for name in INPUT_ARRAYS}
        total = 0
        for row, record in enumerate(records):
            inputs = record.pop("oracle_inputs", None)
            if inputs is None:
                continue
            rows.append(row)
            bps.append(inputs["bps"])
            frames.append(inputs["X_WCentroid"])
            first.append(total)
            count.append(len(inputs["translations"]))
            total += count[-1]
            for name in INPUT_ARRAYS:
                grasps[name].append(inputs[name])
        if rows:
            arrays.update({f"{method}.rows": np.array(rows), f"{method}.bps": np.stack(bps),
                           f"{method}.X_WCentroid": np.stack(frames),
                           f"{method}.first": np.array(first), f"{method}.count": np.array(count),
                           **{f"{method}.{name}": np.concatenate(values) for name, values in grasps.items()}})
    if not arrays:
        return False
    np.savez_compressed(path, **arrays)
    return True


def rescore(trials: dict, inputs_path, model) -> None:
    """Replace the ``score`` of every executed grasp in ``trials`` ({filter: [record, ...]}) by the
    DexEvaluator of ``model`` (`checkpoints.checkpoint_folder`: an evaluator checkpoint, a model folder
    with evaluator/, or "pretrained"), on the views and grasps stored in ``inputs_path``
    (`write_oracle_inputs`)."""
    from dexdrake.learning.checkpoints import checkpoint_folder
    from dexdrake.learning.grasps import GraspCandidates
    from dexdrake.learning.inference import GraspSampler

    scorer = GraspSampler(scorer=checkpoint_folder(model, "evaluator"), scorer_kind="evaluator", device="cpu",
                          precision="float32")
    stored = np.load(inputs_path)
    for method, records in trials.items():
        if f"{method}.rows" not in stored:
            raise SystemExit(f"{inputs_path} has no inputs of filter '{method}'; it is not this run's file")
        for k, row in enumerate(stored[f"{method}.rows"]):
            grasps = records[int(row)]["oracle"]["grasps"]
            first, count = int(stored[f"{method}.first"][k]), int(stored[f"{method}.count"][k])
            if count != len(grasps):
                raise SystemExit(f"{inputs_path}: trial {int(row)} of '{method}' has {count} stored grasps, the "
                                 f"records {len(grasps)}; pass the inputs of the same run")
            part = slice(first, first + count)
            candidates = GraspCandidates.unscored(*(stored[f"{method}.{name}"][part].astype(float) for name in INPUT_ARRAYS),
                                                  frame="centroid")
            for grasp, score in zip(grasps, scorer.scores(stored[f"{method}.bps"][k], candidates)):
                grasp["score"] = round(float(score), 4)


def read_records(paths, rescore_with=None) -> list[dict]:
    """The trial records of ``task_oriented_floating_trials.json`` files (every filter's), in order;
    ``rescore_with`` an evaluator (`rescore`) whose scores replace the run's, read from the
    ``..._oracle_inputs.npz`` beside each file."""
    records = []
    for path in paths:
        document = json.loads(open(path).read())
        if rescore_with is not None:
            inputs = str(path).replace("_trials.json", "_oracle_inputs.npz")
            if inputs == str(path) or not os.path.isfile(inputs):
                raise SystemExit(f"--rescore needs {inputs} beside {path} (written by an --oracle run since session 18)")
            rescore(document, inputs, rescore_with)
        for value in document.values():
            records.extend(value)
    missing = sum(1 for record in records if "oracle" not in record)
    if missing:
        raise SystemExit(f"{missing} of {len(records)} trial records have no oracle: run the evaluation with "
                         "--protocol floating --oracle")
    return records


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dexdrake.affordance.rankings", description=__doc__.split("\n\n")[0])
    parser.add_argument("trials", nargs="+", help="task_oriented_floating_trials.json files of --oracle runs")
    parser.add_argument("--rescore", metavar="MODEL", default=None,
                        help="score the executed grasps with this evaluator (a checkpoint, a model folder with "
                        "evaluator/, or 'pretrained') instead of the run's, from the _oracle_inputs.npz beside each trials file")
    parser.add_argument("--json", action="store_true", help="print the comparison as JSON")
    args = parser.parse_args(argv)
    try:
        comparison = compare(read_records(args.trials, rescore_with=args.rescore))
    except DexdrakeError as error:  # a --rescore model that is not an evaluator checkpoint
        raise SystemExit(f"{parser.prog}: error: {error}") from None
    print(json.dumps(comparison, indent=1) if args.json else markdown(comparison))
    return 0


if __name__ == "__main__":
    sys.exit(main())
