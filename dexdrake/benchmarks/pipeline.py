"""`dexdrake bench pipeline`: wall time from a depth image to a planned trajectory, by stage.

The default scenario's station renders its camera's depth (and label) image once; then each repeat
runs the pipeline's own systems on that image in fresh contexts, stage by stage:

- perception: `ObjectCloud` (back-projection, workspace crop, table RANSAC, target segmentation,
  normals);
- generation: `GraspGenerator` (the scenario's generator; the heuristic sampler by default);
- ranking: `AffordanceFilter` (pass-through without a task) + `GraspRanker` (score, sort, threshold);
- planning: `ApproachPlanner`'s `plan_approach` over the ranked candidates until the first reachable
  one (pre-grasp, grasp and lift IK + the path checks + the trajectory);
- total: their sum.

Reported: the median over ``repeats`` of each stage in milliseconds, and the counts of the last repeat.
A benchmark, not a test: nothing here asserts a time.
"""

from __future__ import annotations

import statistics
import time

from pydrake.math import RigidTransform

from dexdrake.errors import DexdrakeError
from dexdrake.pipeline import BuildPipeline
from dexdrake.planning import plan_approach
from dexdrake.scenario import DEFAULT_SCENARIO_NAME, LoadScenario, default_scenario_file

STAGES = ("perception", "generation", "ranking", "planning")


def pipeline_benchmark(num_samples: int = 400, repeats: int = 5, seed: int = 0, scenario=None) -> dict:
    """Median ms per stage (and total) from a depth image to a planned trajectory.

    Args:
        num_samples: grasp candidates generated per cloud (the scenario's ``grasping.num_samples``).
        repeats: timed repetitions (>= 1); the medians are reported.
        seed: the scenario's random seed (sampling, segmentation subsets).
        scenario: a loaded Scenario; None loads the shipped default scenario.

    Returns:
        {"perception", "generation", "ranking", "planning", "total"} in ms (medians), plus
        "candidates" (generated), "ranked" (above the threshold), "tried" (IK candidates tried until
        the first reachable one), "reachable" (bool), "repeats", "num_samples".
    """
    if int(repeats) < 1:
        raise DexdrakeError(f"bench pipeline: --repeats must be >= 1, got {repeats}")
    if scenario is None:
        scenario = LoadScenario(filename=default_scenario_file(), scenario_name=DEFAULT_SCENARIO_NAME)
    scenario.random_seed = int(seed)
    scenario.grasping.num_samples = int(num_samples)

    pipeline = BuildPipeline(scenario)
    root = pipeline.diagram.CreateDefaultContext()
    station = pipeline.station
    station_context = station.GetMyContextFromRoot(root)
    camera = scenario.grasping.camera
    started = time.perf_counter()
    depth = station.GetOutputPort(f"{camera}.depth_image").Eval(station_context)
    render_ms = 1e3 * (time.perf_counter() - started)
    label = station.GetOutputPort(f"{camera}.label_image").Eval(station_context) \
        if station.HasOutputPort(f"{camera}.label_image") else None
    X_WB = station.GetOutputPort(f"{camera}.X_WC").Eval(station_context)
    q_start = station.GetOutputPort("iiwa.position_measured").Eval(station_context).copy()
    body_poses = station.GetOutputPort("body_poses").Eval(station_context)
    plant = station.GetSubsystemByName("plant")
    object_poses = {}
    for name in pipeline.scene.free_body_names:
        model_name, body_name = name.split("::", 1)
        body = plant.GetBodyByName(body_name, plant.GetModelInstanceByName(model_name))
        object_poses[name] = RigidTransform(body_poses[int(body.index())])
    options = scenario.grasping.ik

    times = {stage: [] for stage in STAGES}
    counts = {}
    # One untimed warm-up (first-use imports: open3d, the solvers), then the timed repeats.
    for repeat in range(int(repeats) + 1):
        elapsed = {}
        # Fresh contexts: nothing is cached from the previous repeat.
        cloud_context = pipeline.object_cloud.CreateDefaultContext()
        pipeline.object_cloud.GetInputPort("depth_image").FixValue(cloud_context, depth)
        if label is not None:
            pipeline.object_cloud.GetInputPort("label_image").FixValue(cloud_context, label)
        pipeline.object_cloud.GetInputPort("camera_pose").FixValue(cloud_context, X_WB)
        started = time.perf_counter()
        cloud = pipeline.object_cloud.GetOutputPort("object_cloud").Eval(cloud_context)
        elapsed["perception"] = time.perf_counter() - started
        if not cloud.ok:
            raise DexdrakeError(f"bench pipeline: perception found no object cloud ({cloud.status})")

        started = time.perf_counter()
        generated = pipeline.generator.generate(cloud).grasps
        elapsed["generation"] = time.perf_counter() - started

        started = time.perf_counter()
        affordance_context = pipeline.affordance.CreateDefaultContext()
        pipeline.affordance.GetInputPort("grasps").FixValue(affordance_context, generated)
        pipeline.affordance.GetInputPort("object_cloud").FixValue(affordance_context, cloud)
        filtered = pipeline.affordance.GetOutputPort("grasps").Eval(affordance_context)
        ranked = pipeline.ranker.rank(filtered, cloud)
        elapsed["ranking"] = time.perf_counter() - started

        started = time.perf_counter()
        plan = plan_approach(pipeline.scene, q_start, ranked, options, object_poses=object_poses)
        elapsed["planning"] = time.perf_counter() - started
        counts = {"candidates": len(generated), "ranked": len(ranked), "tried": plan.num_tried,
                  "reachable": bool(plan.success)}
        if repeat:
            for stage in STAGES:
                times[stage].append(elapsed[stage])

    figures = {stage: 1e3 * statistics.median(values) for stage, values in times.items()}
    figures["total"] = sum(figures[stage] for stage in STAGES)
    figures["depth_render_first"] = render_ms
    figures.update(counts)
    figures["repeats"] = int(repeats)
    figures["num_samples"] = int(num_samples)
    return figures
