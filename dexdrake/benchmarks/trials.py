"""Throughput of floating-hand lift trials (for `dexdrake bench trials` and the README figure)."""

from __future__ import annotations

import os
import time

from dexdrake.datagen.heuristic_sampler import plan_heuristic_trials
from dexdrake.datagen.lift_trial import OUTCOMES, LiftTrialConfig, run_lift_trial, summarize
from dexdrake.errors import DexdrakeError
from dexdrake.objects import get_object, object_names


def trials_benchmark(object_name: str = "bottle_01", num_trials: int = 8, seed: int = 0, config=None,
                     contact: str = "point") -> dict:
    """Run ``num_trials`` heuristic lift trials on one library object on one core, each with the
    current trial (``config``, default `LiftTrialConfig` with ``contact``) and with the previous one
    (`LiftTrialConfig.previous`), interleaved grasp by grasp so both see the same machine load.

    Returns a JSON-ready dict: trials, collisions (not simulated), simulated trials, wall and CPU seconds,
    ``trials_per_second_per_core`` (all trials / process CPU seconds), the same for the previous trial
    and ``ratio_to_previous`` (current / previous throughput, the machine-independent figure: keep it
    >= 0.7), the mean simulated seconds per trial, the time step and the outcome counts of both.
    Sampling the grasps is not timed.
    """
    if num_trials < 1:
        raise DexdrakeError(f"the trial benchmark needs at least 1 trial, got {num_trials}")
    config = config or LiftTrialConfig(contact=contact)
    previous = LiftTrialConfig.previous()
    obj = get_object(object_name)
    planned = plan_heuristic_trials(obj, num_trials, seed)
    if not planned:
        raise DexdrakeError(f"the heuristic sampler found no grasp on {object_name!r}; pick another object")
    for warm_up in (config, previous):  # imports, first parse
        run_lift_trial(obj, planned[0].X_OG, planned[0].joints, stable_pose_index=planned[0].stable_pose_index,
                       yaw=planned[0].yaw, config=warm_up)
    results = {"current": [], "previous": []}
    cpu = {"current": 0.0, "previous": 0.0}
    wall = {"current": 0.0, "previous": 0.0}
    for plan in planned:
        for key, trial_config in (("current", config), ("previous", previous)):
            wall_start, cpu_start = time.perf_counter(), time.process_time()
            results[key].append(run_lift_trial(obj, plan.X_OG, plan.joints, stable_pose_index=plan.stable_pose_index,
                                               yaw=plan.yaw, config=trial_config))
            wall[key] += time.perf_counter() - wall_start
            cpu[key] += time.process_time() - cpu_start
    current = results["current"]
    simulated = [r for r in current if r.outcome != "collision"]
    rate = len(current) / cpu["current"] if cpu["current"] > 0 else None
    previous_rate = len(current) / cpu["previous"] if cpu["previous"] > 0 else None
    summary = summarize(current)
    return {
        "object": obj.name,
        "contact": config.contact,
        "trials": len(current),
        "simulated_trials": len(simulated),
        "wall_seconds": round(wall["current"], 4),
        "cpu_seconds": round(cpu["current"], 4),
        "trials_per_second_per_core": round(rate, 3) if rate else None,
        "previous_trials_per_second_per_core": round(previous_rate, 3) if previous_rate else None,
        "ratio_to_previous": round(rate / previous_rate, 3) if rate and previous_rate else None,
        "wall_seconds_per_simulated_trial": round(wall["current"] / max(len(simulated), 1), 4),
        "sim_seconds_per_trial": round(config.duration, 3),
        # Simulated seconds actually run per simulated trial (closing may end early, the outcome is
        # decided early once it cannot change, dropped objects end the trial).
        "mean_simulated_seconds": round(sum(r.sim_time for r in simulated) / max(len(simulated), 1), 3),
        "early_stop": config.early_stop,
        "time_step": config.time_step,
        "cpu_count": os.cpu_count(),
        "outcomes": summary["outcomes"],
        "success_rate": summary["success_rate"],
        "previous_outcomes": summarize(results["previous"])["outcomes"],
    }


def heuristic_yield(split: str = "train", trials_per_object: int = 4, seed: int = 0, config=None,
                    sampler_config=None, names: list[str] | None = None, progress: bool = False) -> dict:
    """Outcome fractions of heuristic grasps tried in lift trials, per object and in total.

    Every object of ``split`` (or the library objects ``names``) gets ``trials_per_object`` planned
    heuristic grasps (`plan_heuristic_trials` with ``seed``); an object that offers fewer grasps is
    charged the missing ones as collisions (the sampler found no collision-free grasp), so the total
    ``lifted`` fraction is lifted / requested grasps with collisions counted. Returns a JSON-ready
    dict {"objects": {name: {"trials", "fractions": {outcome: fraction}, "risen"}}, "total": {...},
    "seconds"}; ``risen`` is the fraction by the paper's criterion (the object rose more than 15 cm).
    """
    config = config or LiftTrialConfig()
    names = list(names) if names is not None else object_names(split)
    start = time.perf_counter()
    per_object, total = {}, {name: 0 for name in OUTCOMES}
    total_risen = 0
    for name in names:
        obj = get_object(name)
        counts = {outcome: 0 for outcome in OUTCOMES}
        outcomes, risen = [], 0
        planned = plan_heuristic_trials(obj, trials_per_object, seed, config=sampler_config)
        counts["collision"] += trials_per_object - len(planned)
        for plan in planned:
            result = run_lift_trial(obj, plan.X_OG, plan.joints, stable_pose_index=plan.stable_pose_index,
                                    yaw=plan.yaw, config=config)
            counts[result.outcome] += 1
            outcomes.append(result.outcome)
            risen += int(result.risen)
        for outcome in OUTCOMES:
            total[outcome] += counts[outcome]
        total_risen += risen
        per_object[name] = {"trials": trials_per_object, "outcomes": outcomes,
                            "fractions": {k: round(v / trials_per_object, 4) for k, v in counts.items()},
                            "risen": round(risen / trials_per_object, 4)}
        if progress:
            print(name, counts, flush=True)
    count = trials_per_object * len(names)
    return {"objects": per_object, "total": {"trials": count, "counts": total,
                                             "fractions": {k: round(v / max(count, 1), 4) for k, v in total.items()},
                                             "risen": round(total_risen / max(count, 1), 4)},
            "seconds": round(time.perf_counter() - start, 2), "time_step": config.time_step}


# Settings of `contact_agreement`: name -> LiftTrialConfig changes from the defaults. "reference" is the
# converged one the others are compared with (hydroelastic pads, dt 1e-3).
AGREEMENT_SETTINGS = {
    "trial": {},
    "point_dt_1e-3": {"time_step": 1e-3},
    "hydroelastic_dt_2e-3": {"contact": "hydroelastic"},
    "reference": {"contact": "hydroelastic", "time_step": 1e-3},
}


def _agreement_trial(job):
    """One planned grasp (object name, PlannedTrial) under one setting's LiftTrialConfig changes ->
    (outcome, risen, CPU seconds)."""
    name, plan, changes = job
    start = time.process_time()
    result = run_lift_trial(get_object(name), plan.X_OG, plan.joints, stable_pose_index=plan.stable_pose_index,
                            yaw=plan.yaw, config=LiftTrialConfig(**changes))
    return result.outcome, bool(result.risen), time.process_time() - start


def _agreement_worker_init() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def contact_agreement(trials_per_object: int = 5, seed: int = 0, settings=None, names=None, workers: int = 1) -> dict:
    """How often each contact setting gives the converged reference's outcome, on one fixed set of
    heuristic grasps (`plan_heuristic_trials(obj, trials_per_object, seed)` on every test object, or the
    library objects ``names``), every grasp executed with every setting (``settings``: names of
    AGREEMENT_SETTINGS, default all). Returns a JSON-ready dict: the grasps, and per setting the lifted
    and risen fractions, trials per CPU second, and how many outcomes (the outcome, lifted or not, risen
    or not) equal the reference's; the docs/trials.md agreement table."""
    names = list(names) if names is not None else object_names("test")
    chosen = list(settings) if settings is not None else list(AGREEMENT_SETTINGS)
    unknown = [name for name in chosen if name not in AGREEMENT_SETTINGS]
    if unknown:
        raise DexdrakeError(f"unknown agreement settings {unknown}; choose from {', '.join(AGREEMENT_SETTINGS)}")
    if "reference" not in chosen:
        chosen.append("reference")
    grasps = [(name, plan) for name in names for plan in plan_heuristic_trials(get_object(name), trials_per_object, seed)]
    jobs = [(name, plan, AGREEMENT_SETTINGS[setting]) for setting in chosen for name, plan in grasps]
    start = time.perf_counter()
    if workers > 1:
        import multiprocessing

        with multiprocessing.get_context("spawn").Pool(int(workers), _agreement_worker_init) as pool:
            results = pool.map(_agreement_trial, jobs, chunksize=1)
    else:
        results = [_agreement_trial(job) for job in jobs]
    by_setting = {setting: results[k * len(grasps):(k + 1) * len(grasps)] for k, setting in enumerate(chosen)}
    reference = by_setting["reference"]
    report = {"grasps": len(grasps), "objects": len(names), "trials_per_object": trials_per_object, "seed": seed,
              "wall_seconds": round(time.perf_counter() - start, 1), "settings": {}}
    for setting, rows in by_setting.items():
        cpu = sum(row[2] for row in rows)
        report["settings"][setting] = {
            "changes": AGREEMENT_SETTINGS[setting],
            "lifted": round(sum(row[0] == "lifted" for row in rows) / max(len(rows), 1), 4),
            "risen": round(sum(row[1] for row in rows) / max(len(rows), 1), 4),
            "trials_per_second_per_core": round(len(rows) / cpu, 3) if cpu > 0 else None,
            "same_outcome": sum(a[0] == b[0] for a, b in zip(rows, reference)),
            "same_lifted": sum((a[0] == "lifted") == (b[0] == "lifted") for a, b in zip(rows, reference)),
            "same_risen": sum(a[1] == b[1] for a, b in zip(rows, reference)),
        }
    return report
