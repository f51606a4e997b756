"""Task-oriented trials with the floating hand: the success protocol of `dexdrake evaluate`, per task.

One trial of a task (`dexdrake.affordance.evaluate.TASK_CASES`) on its scenario's object: the scene of
`dexdrake.evaluation.sample_scene` (a resting pose drawn by probability, a random yaw, a camera view
as in the success protocol), the part the offline table chooses for the task, the candidates of one
grasp source (the heuristic sampler or DexGAN, CANDIDATES of them) plus, when asked, heuristic grasps
aimed at the part (`dexdrake.affordance.part_grasps`), after the scene check, each distinct candidate
once, the KNN filter (`dexdrake.affordance.knn`, k = 30) on the part's cloud points, the
DexEvaluator's best of the k executed by the floating-hand lift trial, and the hand's contacts per
part read at its end. With ``oracle`` every one of the k is executed, in the evaluator's order, which
measures the ceiling of the stage: whether any grasp it kept would have done the task.

The part's cloud points here are the ground truth (each point's nearest part, `truth.true_point_parts`),
not the label-image segmentation of the diagram (which the diagram protocol of
`python -m dexdrake.affordance.evaluate` measures, IoU 99.7 %): this protocol measures the filter,
the ranking and the grasp, 10-25 times faster than the whole diagram (no arm, no IK, no 15 s of
station simulation).

Frames: the camera C of the view, the evaluator's centroid frame, the world W; metres.
"""

from __future__ import annotations

import dataclasses as dc
import functools
import time

import numpy as np

from dexdrake.affordance import knn
from dexdrake.affordance.config import DEFAULT_NUM_NEAREST, DEFAULT_PART_SAMPLES
from dexdrake.affordance.part_grasps import part_grasps
from dexdrake.affordance.parts import table_part
from dexdrake.affordance.truth import true_point_parts

# Candidates drawn per trial before the scene check (the task scenarios' num_samples).
CANDIDATES = 400
# The grasp sources and the MethodSuite method that loads what each needs (the evaluator ranks both).
SOURCES = {"heuristic": "heuristic+evaluator", "dexgan": "dexgan+evaluator"}


@functools.lru_cache(maxsize=2)
def _suite(generator: str, model: str | None):
    from dexdrake.evaluation import EvaluationConfig, MethodSuite

    return MethodSuite([SOURCES[generator]], model, EvaluationConfig(batch=CANDIDATES))


@functools.lru_cache(maxsize=16)
def _task_setup(task: str) -> tuple[str, str]:
    """(the task's object name, the task verb) from its scenario in scenarios/tasks.yaml."""
    from dexdrake.affordance.evaluate import TASK_CASES, tasks_file
    from dexdrake.scenario import LoadScenario

    scenario = LoadScenario(filename=tasks_file(), scenario_name=TASK_CASES[task][0])
    return scenario.objects[0].name, scenario.grasping.affordance.task


def on_part(contacts: dict, part: str) -> bool:
    """At least half of the hand's contacts are on ``part`` (and there is one): the diagram's rule."""
    total = sum(contacts.values())
    return bool(total and 2 * contacts.get(part, 0) >= total)


def run_floating_task_trial(task: str, trial: int, seed: int = 0, filter_method: str = "palm",
                            generator: str = "heuristic", model: str | None = None,
                            part_samples: int | None = None, oracle: bool = False,
                            num_nearest: int = DEFAULT_NUM_NEAREST, approach_overshoot: float | None = None) -> dict:
    """One trial (module docstring) -> the record `dexdrake.affordance.evaluate.summarize` reads.
    ``part_samples`` heuristic grasps aimed at the part's points join the candidates
    (`dexdrake.affordance.part_grasps`; None: the scenario default, DEFAULT_PART_SAMPLES).
    ``filter_method`` "none" is the baseline without the filter: every candidate of the generator
    passes, none aimed at the part. ``num_nearest``: the filter's k (the paper's 30). ``oracle``: execute
    every kept grasp, not only the evaluator's best (about k times the cost), and add
    ``record["oracle"]``: the number kept, and how many of them lift with the contacts on the part
    (``task_success``; ``task_success_rise`` with the paper's criterion), lift at all, and the rank of
    the evaluator's first that does the task (None: none does). ``approach_overshoot`` (m): the guarded
    approach's overshoot past each grasp (None: the evaluation's default, EvaluationConfig)."""
    from dexdrake.datagen.lift_trial import run_lift_trial
    from dexdrake.evaluation import grasps_camera_to_object, sample_scene, trial_rng, trial_seed_sequence
    from dexdrake.learning.bps import PointCloudError
    from dexdrake.learning.grasps import GraspCandidates
    from dexdrake.objects import get_object

    from dexdrake.affordance.evaluate import TASK_CASES

    started = time.perf_counter()
    if filter_method == "none":
        part_samples = 0
    elif part_samples is None:
        part_samples = DEFAULT_PART_SAMPLES
    object_name, verb = _task_setup(task)
    expected = TASK_CASES[task][1]
    obj = get_object(object_name)
    suite = _suite(generator, model)
    config = suite.config
    scene = sample_scene(obj, seed, trial, config)
    part = table_part(verb, obj.family, obj.part_names, obj.family).part
    record = {"task": task, "trial": trial, "part": part, "part_correct": part == expected,
              "segmentation_iou": None, "lifted": False, "risen": False, "on_part": False, "task_success": False,
              "hand_contacts": {}, "stable_pose_index": scene.stable_pose_index,
              "resting_height_cm": round(100 * resting_height(obj, scene.X_WO), 2), "message": ""}
    if oracle:
        record["oracle"] = None  # a trial that stops before its grasps executes none

    def done(message: str) -> dict:
        record["message"] = message
        record["seconds"] = round(time.perf_counter() - started, 2)
        return record

    if scene.X_WCamera is None:
        return done("no view showed enough of the object")
    X_WC = scene.X_WCamera
    points_W = scene.points_Camera @ X_WC[:3, :3].T + X_WC[:3, 3]
    part_mask = true_point_parts(obj, scene.X_WO, points_W) == obj.part_names.index(part)
    if not part_mask.any():
        return done(f"the camera sees no point of part '{part}'")
    try:
        bps_vector, X_CameraCentroid = suite.encode(scene.points_Camera)
    except PointCloudError as error:
        return done(str(error))
    if generator == "heuristic":
        grasps_C = suite._heuristic(scene, CANDIDATES, trial_rng(seed, obj.name, trial, 1))
        grasps_C = suite._checked(grasps_C, scene, None, {}) if grasps_C is not None else None
    else:
        latent_seed = int(trial_seed_sequence(seed, obj.name, trial, 2).generate_state(1)[0])
        grasps_Centroid = suite.sampler("generator").sample(bps_vector, CANDIDATES, seed=latent_seed)
        grasps_Centroid = suite._checked(grasps_Centroid, scene, X_CameraCentroid, {})
        grasps_C = grasps_Centroid.transformed(X_CameraCentroid, "camera")
    if part_samples > 0:
        aimed_W = part_grasps(points_W, part_mask, part_samples, trial_rng(seed, obj.name, trial, 3),
                              p_W_camera=X_WC[:3, 3], table_height=0.0)
        aimed_C = suite._checked(aimed_W.transformed(np.linalg.inv(X_WC), "camera"), scene, None, {})
        empty = grasps_C is None or len(grasps_C) == 0
        grasps_C = aimed_C if empty else GraspCandidates.concatenate([grasps_C, aimed_C])
    if grasps_C is None or len(grasps_C) == 0:
        return done("no candidate passed the scene check")
    grasps_W = grasps_C.distinct().transformed(X_WC, "world")
    if filter_method == "none":
        kept_W, costs = grasps_W, np.zeros(len(grasps_W))
    else:
        kept_W, costs = knn.filter_grasps(grasps_W, points_W[part_mask], method=filter_method,
                                      num_nearest=num_nearest, object_points_W=points_W, part_mask=part_mask,
                                      p_W_object=points_W.mean(axis=0))
    X_CentroidW = np.linalg.inv(X_WC @ X_CameraCentroid)
    kept_Centroid = kept_W.transformed(X_CentroidW, "centroid")
    scores = suite.sampler(None, "evaluator").scores(bps_vector, kept_Centroid)
    scored = kept_W.with_scores(scores)
    order = scored.score_order()
    ranked = scored[order]
    lift_config = config.lift_config()
    if approach_overshoot is not None:
        lift_config = dc.replace(lift_config, approach_overshoot=float(approach_overshoot))
    outcomes = []
    for rank in range(len(ranked) if oracle else 1):
        grasp = ranked[rank:rank + 1]
        grasp_O = grasps_camera_to_object(grasp.transformed(np.linalg.inv(X_WC), "camera"), scene.X_WO, X_WC)
        result = run_lift_trial(obj, grasp_O.poses[0], grasp_O.joints[0], stable_pose_index=scene.stable_pose_index,
                                yaw=scene.yaw, config=lift_config)
        outcomes.append((result, on_part(result.hand_contacts, part)))
    result, touching = outcomes[0]
    record.update(lifted=bool(result.success), on_part=touching, task_success=bool(result.success) and touching,
                  hand_contacts=result.hand_contacts, risen=bool(result.risen))
    if oracle:
        done_task = [bool(r.success) and t for r, t in outcomes]
        record["oracle"] = {"kept": len(outcomes), "task_success": sum(done_task),
                            "task_success_rise": sum(bool(r.risen) and t for r, t in outcomes),
                            "lifted": sum(bool(r.success) for r, _ in outcomes),
                            "first_success_rank": done_task.index(True) if any(done_task) else None,
                            "grasps": [_oracle_grasp(float(ranked.scores[rank]), float(costs[order[rank]]), r, t)
                                       for rank, (r, t) in enumerate(outcomes)]}
        # What another evaluator needs to score the same grasps offline (dexdrake.affordance.rankings):
        # the view's BPS and the executed grasps in its centroid frame, in the order above.
        executed = kept_Centroid[order]
        record["oracle_inputs"] = {"bps": np.asarray(bps_vector, dtype=np.float32),
                                   "rotations": executed.rotations.astype(np.float32),
                                   "translations": executed.translations.astype(np.float32),
                                   "joints": executed.joints.astype(np.float32),
                                   "X_WCentroid": (X_WC @ X_CameraCentroid).astype(np.float32)}
    return done(f"{result.outcome} (rose {100 * result.object_rise:.1f} cm), contacts {result.hand_contacts}, "
                f"{len(grasps_W)} distinct candidates past the scene check, best of {len(kept_W)} kept "
                f"(score {float(ranked.scores[0]):.2f}); {result.note}")


def _oracle_grasp(score: float, cost: float, result, touching: bool) -> dict:
    """One executed kept grasp of an --oracle trial, in the evaluator's order: its score, the filter's cost
    (for ``closing``: 100 x the fingers predicted off the part + 10 x the touches off it + the palm's
    squared distance to the part, m², `dexdrake.affordance.knn.closing_costs`) and what the trial did,
    so rankings of the kept grasps can be compared offline."""
    return {"score": round(score, 4), "filter_cost": round(cost, 5), "lifted": bool(result.success),
            "risen": bool(result.risen), "on_part": bool(touching), "hand_contacts": dict(result.hand_contacts),
            # How far (mm) the guarded approach went on past the grasp before the hand met the object.
            "approach_advance_mm": round(-1000.0 * float(result.approach_offset), 2)}


def resting_height(obj, X_WO) -> float:
    """Height (m) of ``obj`` at pose X_WO: the extent of its surface along world z."""
    vertices_O = obj.surface_mesh().vertices
    z_W = vertices_O @ np.asarray(X_WO)[2, :3] + np.asarray(X_WO)[2, 3]
    return float(z_W.max() - z_W.min())
