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
        "time_step": config.time_step,
        "cpu_count": os.cpu_count(),
        "outcomes": summary["outcomes"],
        "success_rate": summary["success_rate"],
    }
