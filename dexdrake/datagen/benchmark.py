"""Throughput of floating-hand lift trials (for `dexdrake bench trials` and the README figure)."""

from __future__ import annotations

import os
import time


def trials_benchmark(object_name: str = "bottle_01", num_trials: int = 8, seed: int = 0, config=None) -> dict:
    """Run ``num_trials`` heuristic lift trials on one library object, one after another on one core.

    Returns a JSON-ready dict: trials, collisions (not simulated), simulated trials, wall and CPU seconds,
    ``trials_per_second_per_core`` (all trials / process CPU seconds, the figure to compare with the
    target of 4), ``simulated_trials_per_second_per_core``, the mean simulated seconds per trial, the
    time step and the outcome counts. Sampling the grasps is not timed.
    """
    from dexdrake.datagen.heuristic_sampler import plan_heuristic_trials
    from dexdrake.datagen.lift_trial import LiftTrialConfig, run_lift_trial, summarize
    from dexdrake.objects import get_object

    config = config or LiftTrialConfig()
    obj = get_object(object_name)
    planned = plan_heuristic_trials(obj, num_trials, seed)
    run_lift_trial(obj, planned[0].X_OG, planned[0].joints, stable_pose_index=planned[0].stable_pose_index,
                   yaw=planned[0].yaw, config=config)  # warm-up: imports, first parse
    wall_start, cpu_start = time.perf_counter(), time.process_time()
    results = [run_lift_trial(obj, p.X_OG, p.joints, stable_pose_index=p.stable_pose_index, yaw=p.yaw,
                              config=config) for p in planned]
    wall, cpu = time.perf_counter() - wall_start, time.process_time() - cpu_start
    simulated = [r for r in results if r.outcome != "collision"]
    simulated_cpu = cpu  # collisions cost milliseconds; attribute all time to the simulated trials
    summary = summarize(results)
    return {
        "object": obj.name,
        "trials": len(results),
        "simulated_trials": len(simulated),
        "wall_seconds": round(wall, 4),
        "cpu_seconds": round(cpu, 4),
        "trials_per_second_per_core": round(len(results) / cpu, 3) if cpu > 0 else None,
        "simulated_trials_per_second_per_core": round(len(simulated) / simulated_cpu, 3) if cpu > 0 else None,
        "wall_seconds_per_simulated_trial": round(wall / max(len(simulated), 1), 4),
        "sim_seconds_per_trial": round(config.duration, 3),
        # Simulated seconds actually run per simulated trial (closing may end early, the outcome is
        # decided early once it cannot change, dropped objects end the trial).
        "mean_simulated_seconds": round(sum(r.sim_time for r in simulated) / max(len(simulated), 1), 3),
        "early_stop": config.early_stop,
        "time_step": config.time_step,
        "cpu_count": os.cpu_count(),
        "outcomes": summary["outcomes"],
        "success_rate": summary["success_rate"],
    }


def heuristic_yield(split: str = "train", trials_per_object: int = 4, seed: int = 0, config=None,
                    sampler_config=None, names: list[str] | None = None, progress: bool = False) -> dict:
    """Outcome fractions of heuristic grasps tried in lift trials, per object and in total.

    Every object of ``split`` (or the library objects ``names``) gets ``trials_per_object`` planned
    heuristic grasps (`plan_heuristic_trials` with ``seed``); an object that offers fewer grasps is
    charged the missing ones as collisions (the sampler found no collision-free grasp), so the total
    ``lifted`` fraction is lifted / requested grasps with collisions counted. Returns a JSON-ready
    dict {"objects": {name: {"trials", "fractions": {outcome: fraction}}}, "total": {...},
    "seconds"}.
    """
    from dexdrake.datagen.heuristic_sampler import plan_heuristic_trials
    from dexdrake.datagen.lift_trial import OUTCOMES, LiftTrialConfig, run_lift_trial
    from dexdrake.objects import get_object, object_names

    config = config or LiftTrialConfig()
    names = list(names) if names is not None else object_names(split)
    start = time.perf_counter()
    per_object, total = {}, {name: 0 for name in OUTCOMES}
    for name in names:
        obj = get_object(name)
        counts = {outcome: 0 for outcome in OUTCOMES}
        outcomes = []
        planned = plan_heuristic_trials(obj, trials_per_object, seed, config=sampler_config)
        counts["collision"] += trials_per_object - len(planned)
        for plan in planned:
            result = run_lift_trial(obj, plan.X_OG, plan.joints, stable_pose_index=plan.stable_pose_index,
                                    yaw=plan.yaw, config=config)
            counts[result.outcome] += 1
            outcomes.append(result.outcome)
        for outcome in OUTCOMES:
            total[outcome] += counts[outcome]
        per_object[name] = {"trials": trials_per_object, "outcomes": outcomes,
                            "fractions": {k: round(v / trials_per_object, 4) for k, v in counts.items()}}
        if progress:
            print(name, counts, flush=True)
    count = trials_per_object * len(names)
    return {"objects": per_object, "total": {"trials": count, "counts": total,
                                             "fractions": {k: round(v / max(count, 1), 4) for k, v in total.items()}},
            "seconds": round(time.perf_counter() - start, 2), "time_step": config.time_step}
