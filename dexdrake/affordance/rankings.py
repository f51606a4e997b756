"""Rankings of the KNN filter's kept grasps, compared offline on the floating protocol's --oracle trials.

The stage keeps the k grasps of least filter cost (`dexdrake.affordance.knn`) and the DexEvaluator ranks
them (the paper's order); the first one executes. A trial of
``python -m dexdrake.affordance.evaluate --protocol floating --oracle`` executes all k and records, per
grasp in the evaluator's order, its score, its filter cost and what the lift did
(`dexdrake.affordance.floating`, ``record["oracle"]["grasps"]``). Any rule that picks one of the k can
then be scored on those same trials without simulating again:

    python -m dexdrake.affordance.rankings runs/oracle/task_oriented_floating_trials.json [...]

prints, per rule and task, how often its pick does the task (lifted, most contacts on the part), beside
the ceiling (any kept grasp does it) and a random pick (the mean over the kept grasps).

The ``closing`` filter's cost (`knn.closing_costs`) encodes what the rules read: 100 x the fingers
predicted to land off the part (0-3) + 10 x the touches off it (0-4) + the palm's squared distance
to the part centroid (m², under 9).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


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


def read_records(paths) -> list[dict]:
    """The trial records of ``task_oriented_floating_trials.json`` files (every filter's), in order."""
    records = []
    for path in paths:
        document = json.loads(open(path).read())
        for value in document.values():
            records.extend(value["records"] if isinstance(value, dict) else value)
    missing = sum(1 for record in records if "oracle" not in record)
    if missing:
        raise SystemExit(f"{missing} of {len(records)} trial records have no oracle: run the evaluation with "
                         "--protocol floating --oracle")
    return records


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dexdrake.affordance.rankings", description=__doc__.split("\n\n")[0])
    parser.add_argument("trials", nargs="+", help="task_oriented_floating_trials.json files of --oracle runs")
    parser.add_argument("--json", action="store_true", help="print the comparison as JSON")
    args = parser.parse_args(argv)
    comparison = compare(read_records(args.trials))
    print(json.dumps(comparison, indent=1) if args.json else markdown(comparison))
    return 0


if __name__ == "__main__":
    sys.exit(main())
