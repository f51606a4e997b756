"""The whole grasp diagram in one place, and `run`: a scenario end to end (what `dexdrake run` calls).

`BuildPipeline` wires, via each system's ``AddToBuilder``::

    station.<camera>.depth_image / label_image / X_WC -> ObjectCloud -> GraspGenerator
        -> AffordanceFilter -> GraspRanker -> ApproachPlanner -> GraspSequencer -> station inputs
    station.body_poses -> ApproachPlanner (object poses), LiftCheck (rise and slip of the target)

`run` builds it, evaluates the stages once at t = 0 in the simulator's context (so each stage's wall
time is measured on its own: the cache entries keep the results and the planner's first event, at
t = 0, reuses them), then simulates until the sequencer is DONE or FAILED, at most until the later of
the plan's end + `END_MARGIN` and the scenario's ``simulation_duration`` (the planned motion, 7-11 s,
can outlast a short duration), and returns a `RunResult` (what `dexdrake run --json` prints, via
`RunResult.to_json`). Units: metres, radians, seconds (``timings_ms`` in milliseconds).
"""

from __future__ import annotations

import dataclasses as dc
import time

import numpy as np
from pydrake.manipulation import IiwaDriver
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder

from dexdrake import visualization
from dexdrake.affordance.display import draw_affordance
from dexdrake.affordance.segmentation import PartLabels
from dexdrake.affordance.stage import AffordanceStage, TargetInfo
from dexdrake.affordance.truth import segmentation_iou
from dexdrake.errors import DexdrakeError
from dexdrake.hardware.interface import close, connect
from dexdrake.hardware.realtime import RealTimeClock
from dexdrake.objects import get_object
from dexdrake.objects.plant import assign_part_render_labels, contacts_by_part
from dexdrake.perception import CameraIntrinsics
from dexdrake.planning import PlanningScene
from dexdrake.scenario import HAND_MODEL_NAME
from dexdrake.station import MakeStation, PlacedObject, Station
from dexdrake.systems.affordance_filter import AffordanceFilter
from dexdrake.systems.approach_planner import ApproachPlanner, planning_scene_for_station
from dexdrake.systems.grasp_generator import GraspGenerator
from dexdrake.systems.grasp_ranker import GraspRanker
from dexdrake.systems.grasp_sequencer import GraspSequencer, Phase
from dexdrake.systems.lift_check import LiftCheck, LiftCheckOptions
from dexdrake.systems.object_cloud import ObjectCloud, target_render_label

# Simulated seconds after the plan's trajectory ends (the hold included) before the run stops anyway.
END_MARGIN = 0.5
# Simulated seconds per simulator call while waiting for DONE / FAILED.
ADVANCE_CHUNK = 0.25
# The stages whose wall time a run reports (`RunResult.timings_ms`), in order.
TIMING_KEYS = ("perception", "generation", "ranking", "planning", "execution")


@dc.dataclass(frozen=True)
class ChosenGrasp:
    """The grasp a run executed: ``X_WG`` (4, 4) grasp frame in world (m), ``joints`` (12,) hand joint
    targets (rad), its ranking ``score`` and ``index`` (its rank among the ranked candidates), and
    ``approach_advance`` (m): how far past X_WG along its approach axis the planned approach went on
    until the hand met the object (`dexdrake.planning.PlannerOptions.approach_overshoot`)."""

    X_WG: np.ndarray
    joints: np.ndarray
    score: float
    index: int
    approach_advance: float = 0.0

    def to_json(self) -> dict:
        return {"X_WG": np.asarray(self.X_WG).round(6).tolist(), "joints": np.asarray(self.joints).round(6).tolist(),
                "score": float(self.score), "index": int(self.index),
                "approach_advance_mm": round(1e3 * float(self.approach_advance), 1)}


@dc.dataclass(frozen=True)
class RunResult:
    """What `run` returns: one scenario end to end.

    ``success``: the target rose >= ``grasping.lift_success_height`` and stayed in the hand;
    ``object``: its name; ``grasp``: the executed `ChosenGrasp` or None; ``candidates``: how many were
    generated; ``reachable``: a candidate had pre-grasp, grasp and lift IK solutions; ``timings_ms``:
    wall ms per stage (`TIMING_KEYS`); ``message``: one line saying how the run ended ("no reachable
    grasp: ..." when planning found nothing: a result, not an exception); ``affordance``: None without a
    task, else the stage's choice (task, object, parts, part, why per stage, part points, filter, kept,
    and in simulation ``hand_contacts`` {part: contacts} at the end and ``contacts_on_part``).
    """

    success: bool
    object: str | None
    grasp: ChosenGrasp | None
    candidates: int
    reachable: bool
    timings_ms: dict[str, float]
    message: str
    affordance: dict | None = None

    def to_json(self) -> dict:
        """The result as plain JSON types (`dexdrake run --json`), one key per field, in field order."""
        values = {field.name: getattr(self, field.name) for field in dc.fields(self)}
        values["grasp"] = None if self.grasp is None else self.grasp.to_json()
        values["timings_ms"] = dict(self.timings_ms)
        return values


@dc.dataclass
class Pipeline:
    """The built diagram and its named parts (systems of the diagram, and the planning scene)."""

    # The whole diagram ("dexdrake_pipeline"): the station and every grasp system, wired.
    diagram: Diagram
    # The station subsystem (`dexdrake.station.MakeStation`: simulated, or the hardware interface).
    station: Diagram
    # What MakeStation returned (``station_parts.diagram is station``): its plant, placed objects and,
    # on hardware, the interface's links.
    station_parts: Station
    object_cloud: ObjectCloud
    generator: GraspGenerator
    affordance: AffordanceFilter
    ranker: GraspRanker
    planner: ApproachPlanner
    sequencer: GraspSequencer
    lift_check: LiftCheck
    # The planning scene the ApproachPlanner solves IK in.
    scene: PlanningScene
    # The station's target object.
    target: PlacedObject


def BuildPipeline(scenario, *, meshcat=None, hardware: bool = False) -> Pipeline:
    """The station of ``scenario`` plus every grasp system, wired (see the module docstring).

    Args:
        scenario: a loaded `dexdrake.scenario.Scenario` (its objects need a target).
        meshcat: a pydrake Meshcat; when given the station draws the scene in it
            (ApplyVisualizationConfig with ``scenario.visualization``).
        hardware: build the station as the hardware interface (`dexdrake.station.MakeStation`); the
            rest of the diagram is the same.
    """

    grasping = scenario.grasping
    if grasping.camera not in scenario.cameras:
        raise DexdrakeError(f"scenario: grasping.camera '{grasping.camera}' is not a camera of the scenario; "
                            "add it under 'cameras'")
    camera = scenario.cameras[grasping.camera]
    if not camera.depth:
        raise DexdrakeError(f"scenario: camera '{grasping.camera}' has depth: false; the pipeline needs depth")

    builder = DiagramBuilder()
    parts = MakeStation(scenario, meshcat=meshcat, hardware=hardware)
    station = builder.AddNamedSystem("station", parts.diagram)
    target = parts.target
    if target is None:
        raise DexdrakeError("scenario: no objects on the table; add one under 'objects' to pick it")
    plant = parts.plant
    p_W_base = plant.GetFrameByName("iiwa_link_0").CalcPoseInWorld(plant.CreateDefaultContext()).translation()

    label = target_render_label(parts) if camera.label else None
    # Task-oriented grasping: the affordance stage (and, in simulation, per-part render labels).
    stage, part_labels = _affordance_stage(scenario, parts, camera, hardware)
    relabelled = part_labels is not None and part_labels.parts and label is not None
    object_cloud = ObjectCloud.AddToBuilder(builder=builder, camera_config=camera, station=parts,
                                            camera_name=grasping.camera, config=getattr(grasping, "perception", None), target_label=label,
                                            seed=scenario.random_seed, use_labels=not relabelled)
    cloud_port = object_cloud.GetOutputPort("object_cloud")
    generator = GraspGenerator.AddToBuilder(builder=builder, grasping=grasping, seed=scenario.random_seed,
                                            object_cloud_port=cloud_port)
    affordance = AffordanceFilter.AddToBuilder(
        builder=builder, affordance=grasping.affordance, grasps_port=generator.GetOutputPort("grasps"),
        object_cloud_port=cloud_port, stage=stage, part_labels=part_labels, image_size=(camera.width, camera.height),
        scene_check=grasping.scene_check, seed=scenario.random_seed,
        **_affordance_image_ports(station, grasping.camera, stage))
    if relabelled:
        # ObjectCloud segments the target by its body label: give it the part labels merged back.
        builder.Connect(affordance.GetOutputPort("part_labels_merged"), object_cloud.GetInputPort("label_image"))
    ranker = GraspRanker.AddToBuilder(builder=builder, grasping=grasping,
                                      grasps_port=affordance.GetOutputPort("grasps"), object_cloud_port=cloud_port,
                                      p_W_base=p_W_base)
    scene = planning_scene_for_station(scenario, parts)
    planner = ApproachPlanner.AddToBuilder(builder=builder, scene=scene,
                                           options=grasping.ik,
                                           grasps_port=ranker.GetOutputPort("ranked_grasps"), station=parts)
    sequencer = GraspSequencer.AddToBuilder(builder=builder, plan_port=planner.GetOutputPort("plan"),
                                            station=parts)
    lift_check = LiftCheck.AddToBuilder(builder=builder, station=parts, object_body_name=target.body_name,
                                        object_model_name=target.model_name,
                                        phase_port=sequencer.GetOutputPort("phase"),
                                        options=LiftCheckOptions(success_height=grasping.lift_success_height))
    diagram = builder.Build()
    diagram.set_name("dexdrake_pipeline")
    return Pipeline(diagram=diagram, station=station, station_parts=parts, object_cloud=object_cloud,
                    generator=generator, affordance=affordance, ranker=ranker, planner=planner, sequencer=sequencer,
                    lift_check=lift_check, scene=scene, target=target)


def _affordance_stage(scenario, station, camera, hardware: bool):
    """(AffordanceStage or None, PartLabels or None) for the scenario's ``grasping.affordance`` and the
    target of ``station`` (the `dexdrake.station.Station`).

    With a task or part, builds the stage for the target (its library name, family and parts) and raises
    the one-line error for an unknown task or a part the object lacks now, before anything runs. In
    simulation with label segmentation, every object's named parts get their own render label
    (`dexdrake.objects.plant.assign_part_render_labels`) so the camera's label image separates parts.
    """
    config = scenario.grasping.affordance
    if not config.enabled:
        return None, None

    target = station.target
    plant = station.plant
    model = get_object(target.name)
    labels = {}
    if not hardware and camera.label and station.diagram.HasSubsystemNamed("scene_graph"):
        scene_graph = station.diagram.GetSubsystemByName("scene_graph")
        for item in station.objects:
            instance = plant.GetModelInstanceByName(item.model_name)
            (body_index,) = plant.GetBodyIndices(instance)
            for label, part in assign_part_render_labels(get_object(item.name), plant, scene_graph, instance).items():
                labels[label] = (int(body_index), part)
    part_labels = PartLabels(labels)
    target_body = plant.GetBodyByName(target.body_name, plant.GetModelInstanceByName(target.model_name))
    _, depth_camera = camera.MakeCameras()
    intrinsics = CameraIntrinsics.from_camera_info(depth_camera.core().intrinsics())
    info = TargetInfo(name=target.name, family=model.family, parts=model.part_names,
                      part_labels=part_labels.labels_of_body(int(target_body.index())))
    stage = AffordanceStage(config, info, intrinsics)
    if hardware and stage.uses_labels:
        raise DexdrakeError("scenario: grasping.affordance.segmentation !LabelSegmentation works in simulation only "
                            "(per-part render labels); on hardware use !MaskSegmentation {file} or its part_mask port")
    stage.check()
    return stage, part_labels


def _affordance_image_ports(station, camera_name: str, stage) -> dict:
    """The station images the affordance stage reads (label image, RGB for the openai namer)."""
    if stage is None:
        return {}
    ports = {}
    if stage.uses_labels and station.HasOutputPort(f"{camera_name}.label_image"):
        ports["label_image_port"] = station.GetOutputPort(f"{camera_name}.label_image")
    if stage.needs_rgb:
        if not station.HasOutputPort(f"{camera_name}.rgb_image"):
            raise DexdrakeError(f"scenario: the openai naming backend needs an RGB image; set rgb: true on camera "
                                f"'{camera_name}'")
        ports["rgb_image_port"] = station.GetOutputPort(f"{camera_name}.rgb_image")
    return ports


def _hand_contacts_by_part(pipeline, context) -> dict:
    """The hand's contacts with the target at this moment, counted per target part ({part: count})."""

    plant = pipeline.station_parts.plant
    if not plant.HasModelInstanceNamed(HAND_MODEL_NAME):
        return {}
    hand_geometries = {geometry for index in plant.GetBodyIndices(plant.GetModelInstanceByName(HAND_MODEL_NAME))
                       for geometry in plant.GetCollisionGeometriesForBody(plant.get_body(index))}
    target = plant.GetBodyByName(pipeline.target.body_name, plant.GetModelInstanceByName(pipeline.target.model_name))
    return contacts_by_part(plant, plant.GetMyContextFromRoot(context), get_object(pipeline.target.name), target,
                            hand_geometries)


def _affordance_report(pipeline, context, result, cloud, hardware: bool) -> dict | None:
    """The ``affordance`` entry of the result: the stage's choice and why (``result``, the
    AffordanceResult of the view at t = 0, whose object cloud is ``cloud``), plus in simulation the IoU
    of its part points with the true part points and the hand's contacts on the target's parts at the
    end (``context``) and whether they are on the chosen part."""
    summary = result.summary()
    if summary is None:
        return None
    if not hardware:
        choice = result.choice
        if cloud.ok and len(choice.part_mask) == len(cloud.points_W):
            # Against the geometry: each cloud point's nearest part of the target at its initial pose.
            summary["segmentation_iou"] = round(segmentation_iou(
                get_object(pipeline.target.name), pipeline.target.X_WO, cloud.points_W, choice.part_mask,
                choice.part), 4)
        contacts = _hand_contacts_by_part(pipeline, context)
        total = sum(contacts.values())
        summary["hand_contacts"] = contacts
        # On the part: the hand touches the chosen part, with at least half of its contacts there.
        summary["contacts_on_part"] = bool(total and 2 * contacts.get(summary["part"], 0) >= total)
    return summary


def _eval(system, port_name: str, root_context):
    return system.GetOutputPort(port_name).Eval(system.GetMyContextFromRoot(root_context))


def run(scenario, *, meshcat=None, num_candidates_drawn: int = 20, hardware: bool = False) -> RunResult:
    """Runs ``scenario`` end to end: perception, generation, ranking, planning, execution, lift check.

    Args:
        scenario: a loaded `dexdrake.scenario.Scenario`.
        meshcat: a pydrake Meshcat to draw in (the scene, the top ``num_candidates_drawn`` candidates
            coloured by score, the chosen grasp and the planned path of the grasp frame), or None.

    Returns:
        A `RunResult`; "no reachable grasp: ..." when planning found nothing is a result, not an exception.

    With ``hardware`` the station is the hardware interface: the simulator runs at real time (rate 1),
    `dexdrake.hardware.interface.connect` waits for the robot first, the real-time clock restarts after
    the stages at t = 0, execution ends at DONE / FAILED (a fault from the station: stale status, a
    refused command, the hand) or after ``hardware.max_execution_time`` wall seconds, and the hand's
    link is closed at the end. Success there is the station model's estimate (the target held by the
    hand, by its object-detection status, while the arm lifted).
    """
    pipeline = BuildPipeline(scenario, meshcat=meshcat, hardware=hardware)
    try:
        return _run(scenario, pipeline, meshcat, num_candidates_drawn, hardware)
    finally:
        if hardware:
            close(pipeline.station_parts)


def _run(scenario, pipeline, meshcat, num_candidates_drawn: int, hardware: bool) -> RunResult:
    diagram = pipeline.diagram
    simulator = Simulator(diagram)
    ApplySimulatorConfig(scenario.simulator_config, simulator)
    context = simulator.get_mutable_context()
    clock = None
    if hardware:
        # Real time, paced in Python so that the hand's Modbus thread keeps running.
        simulator.set_target_realtime_rate(0.0)
        connect(pipeline.station_parts, simulator)
        clock = RealTimeClock(simulator)
    else:
        simulator.Initialize()

    # Each stage once, in order, at t = 0: the caches keep the results for the planner's first event.
    timings = {}
    started = time.perf_counter()
    cloud = _eval(pipeline.object_cloud, "object_cloud", context)
    timings["perception"] = 1e3 * (time.perf_counter() - started)
    started = time.perf_counter()
    generated = _eval(pipeline.generator, "grasps", context)
    generator_status = _eval(pipeline.generator, "status", context)
    timings["generation"] = 1e3 * (time.perf_counter() - started)
    started = time.perf_counter()
    ranked = _eval(pipeline.ranker, "ranked_grasps", context)
    timings["ranking"] = 1e3 * (time.perf_counter() - started)
    # The affordance stage's answer for the view at t = 0 (later views see the arm and a moved object).
    affordance_result = _eval(pipeline.affordance, "affordance", context)

    if hardware:
        # The stages took wall time the robot did not wait for: restart the real-time clock here.
        clock.reset()
    # The planner's first periodic event (t = 0) plans from the cached ranking; step past it.
    started = time.perf_counter()
    simulator.AdvanceTo(1e-3)
    plan = _eval(pipeline.planner, "plan", context)
    timings["planning"] = 1e3 * (plan.planning_time if plan is not None else time.perf_counter() - started)

    if meshcat is not None and plan is not None:
        visualization.look_at_the_table(meshcat, target_W=pipeline.target.X_WO[:3, 3])
        visualization.draw_grasp_result(meshcat, pipeline.scene, ranked, plan, cloud=cloud,
                                        num_candidates=num_candidates_drawn)
        if pipeline.affordance.stage is not None:
            draw_affordance(meshcat, affordance_result, ranked)

    started = time.perf_counter()
    if plan is not None and plan.success:
        # The sequencer starts the motion at its first periodic event after the plan (<= 0.05 s).
        end_time = context.get_time() + 0.05 + plan.trajectory.end_time + END_MARGIN
        end_time = max(end_time, scenario.simulation_duration)
        wall_end = time.monotonic() + scenario.hardware.max_execution_time
        while context.get_time() < end_time or hardware:
            if hardware:
                clock.advance_to(context.get_time() + ADVANCE_CHUNK)
            else:
                simulator.AdvanceTo(min(context.get_time() + ADVANCE_CHUNK, end_time))
            phase = Phase(int(_eval(pipeline.sequencer, "phase", context)[0]))
            if phase in (Phase.DONE, Phase.FAILED):
                break
            if hardware and time.monotonic() > wall_end:
                break
    elif hardware:
        # No motion: still let the faults port and the hand settle for one chunk.
        clock.advance_to(context.get_time() + ADVANCE_CHUNK)
    timings["execution"] = 1e3 * (time.perf_counter() - started)
    if meshcat is not None:
        diagram.ForcedPublish(context)

    lift = _eval(pipeline.lift_check, "status", context)
    phase = Phase(int(_eval(pipeline.sequencer, "phase", context)[0]))
    grasp = None
    if plan is not None and plan.success:
        index = int(plan.chosen_index)
        grasp = ChosenGrasp(X_WG=np.array(plan.X_WG, dtype=float), joints=np.array(plan.hand_joints, dtype=float),
                            score=float(ranked.scores[index]), index=index,
                            approach_advance=float(plan.approach_advance))
    message = _message(cloud, generator_status, generated, ranked, plan, phase, lift, context.get_time())
    if phase == Phase.FAILED and plan is not None and plan.success:
        reason = _eval(pipeline.sequencer, "status", context).reason
        if hardware:
            # One device's fault often comes with another's (a dead robot process drops both links):
            # hold long enough for the slowest detector (stale IIWA_STATUS) and report every fault
            # the station has then.
            clock.advance_to(context.get_time() + max(ADVANCE_CHUNK, 2.0 * _stale_status_window(scenario)))
            reason = pipeline.station.GetOutputPort("faults").Eval(
                pipeline.station.GetMyContextFromRoot(context)) or reason
        message = f"stopped: {reason} (sequencer FAILED at t = {context.get_time():.2f} s)"
    affordance = _affordance_report(pipeline, context, affordance_result, cloud, hardware)
    return RunResult(
        success=bool(lift.success and plan is not None and plan.success),
        object=pipeline.target.name,
        grasp=grasp,
        candidates=int(len(generated)),
        reachable=bool(plan is not None and plan.success),
        timings_ms={key: round(float(timings[key]), 1) for key in TIMING_KEYS},
        message=message,
        affordance=affordance,
    )


def _stale_status_window(scenario) -> float:
    """Seconds without IIWA_STATUS after which the hardware interface reports it stale (0 without an iiwa)."""

    periods = [driver.lcm_status_period for driver in scenario.model_drivers.values() if isinstance(driver, IiwaDriver)]
    return float(scenario.hardware.iiwa_status_timeout_periods) * max(periods, default=0.0)


def _message(cloud, generator_status, generated, ranked, plan, phase, lift, sim_time: float) -> str:
    """One line saying how the run ended."""
    if not cloud.ok:
        return f"no reachable grasp: perception found no object cloud ({cloud.status})"
    if len(generated) == 0:
        return f"no reachable grasp: {generator_status}"
    if plan is None:
        return "no plan was made (the planner did not run)"
    counts = f"{len(generated)} candidates, {len(ranked)} above the ranking threshold"
    if not plan.success:
        if len(ranked) == 0:
            return f"no reachable grasp: none of the {len(generated)} candidates passed the ranking threshold"
        return f"{plan.message} ({counts})"
    rise = f"the object rose {100.0 * lift.rise:.1f} cm"
    hand = "and stayed in the hand" if lift.in_hand else \
        f"and slipped in the hand ({100.0 * lift.slip_distance:.1f} cm, {np.degrees(lift.slip_angle):.0f} deg)"
    verdict = "lifted" if lift.success else "not lifted"
    onward = f", {plan.approach_summary}" if plan.approach_summary else ""
    return (f"{verdict}: grasp {plan.chosen_index} reachable after {plan.num_tried} tried ({counts}){onward}; "
            f"{rise} {hand}; sequencer {phase.name} at t = {sim_time:.2f} s")
