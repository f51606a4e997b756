"""The ApproachPlanner, GraspSequencer and LiftCheck systems with fixed input values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.common.value import Value
from pydrake.geometry import Box
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import CoulombFriction
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dexdrake import arm, hand, planning
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.systems.approach_planner import ApproachPlanner
from dexdrake.systems.grasp_sequencer import GraspSequencer, Phase, SequencerOptions
from dexdrake.systems.lift_check import LiftCheck, LiftCheckOptions
from dexdrake.systems.robotiq_3f_driver import COMMAND_INDEX, COMMAND_SIZE

# The scene of tests/test_planning.py: a 6 x 6 x 12 cm box on the table, 0.6 m in front of the arm.
BOX_SIZE = np.array([0.06, 0.06, 0.12])
X_WBox = RigidTransform([0.6, 0.0, BOX_SIZE[2] / 2])
R_WG_TOP = np.column_stack([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def add_box(plant, parser):
    instance = plant.AddModelInstance("box")
    body = plant.AddRigidBody("box_body", instance, SpatialInertia.SolidBoxWithMass(0.2, *BOX_SIZE))
    plant.RegisterCollisionGeometry(body, RigidTransform(), Box(*BOX_SIZE), "box", CoulombFriction(1.0, 1.0))
    plant.SetDefaultFloatingBaseBodyPose(body, X_WBox)


def top_grasp(x=0.6) -> GraspCandidates:
    """A grasp from above, fingertips 4 cm below the box top, the finger opening centred on it."""
    p_WG = np.array([x, 0.0, BOX_SIZE[2] + hand.FINGERTIP_REACH - 0.04]) - R_WG_TOP @ [0.0, 0.0, hand.OPENING_CENTER[2]]
    return GraspCandidates(R_WG_TOP[None], p_WG[None], hand.OPEN[None], np.ones(1), "world")

Q_PREGRASP = arm.HOME + 0.3
Q_GRASP = arm.HOME + 0.4
Q_LIFT = arm.HOME + 0.2
PRESHAPE = hand.preshape(0.5)


def fake_plan(success: bool = True) -> planning.ApproachPlan:
    if not success:
        return planning.ApproachPlan(success=False, message="no reachable grasp: tried 3 of 3 candidates",
                                     q_start=arm.HOME, outcomes=(), planning_time=0.0, num_candidates=3)
    trajectory = planning.make_approach_trajectory(arm.HOME, Q_PREGRASP, Q_GRASP, Q_LIFT)
    return planning.ApproachPlan(success=True, message="ok", q_start=arm.HOME, outcomes=(), planning_time=0.0,
                                 num_candidates=1, chosen_index=0, X_WG=np.eye(4), hand_joints=PRESHAPE,
                                 q_pregrasp=Q_PREGRASP, q_grasp=Q_GRASP, q_lift=Q_LIFT, trajectory=trajectory)


def sequencer_diagram():
    """A diagram: a constant measured iiwa position (HOME) -> GraspSequencer; its plan input exported."""
    builder = DiagramBuilder()
    measured = builder.AddSystem(ConstantVectorSource(arm.HOME))
    sequencer = GraspSequencer.AddToBuilder(builder=builder, iiwa_position_port=measured.get_output_port())
    builder.ExportInput(sequencer.GetInputPort("plan"), "plan")
    for name in ("iiwa.position", "hand.command", "phase", "status"):
        builder.ExportOutput(sequencer.GetOutputPort(name), name)
    return builder.Build()


def outputs(diagram, context):
    return {name: diagram.GetOutputPort(name).Eval(context) for name in ("iiwa.position", "hand.command", "phase")}


def test_sequencer_steps_through_the_phases():
    diagram = sequencer_diagram()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plan_port = diagram.GetInputPort("plan")
    plan_port.FixValue(context, Value[object](None))
    simulator.AdvanceTo(0.2)
    values = outputs(diagram, context)
    assert Phase(values["phase"][0]) == Phase.WAIT_FOR_PLAN
    np.testing.assert_allclose(values["iiwa.position"], arm.HOME)
    assert values["hand.command"].shape == (COMMAND_SIZE,)
    np.testing.assert_allclose(values["hand.command"][[0, 3, 6]], 0.0, atol=1.0)  # open

    plan = fake_plan()
    plan_port.FixValue(context, Value[object](plan))
    simulator.AdvanceTo(0.25)
    status = diagram.GetOutputPort("status").Eval(context)
    assert status.phase == Phase.MOVE_TO_PREGRASP
    start = status.motion_start_time
    assert 0.2 <= start <= 0.21
    approach = plan.trajectory
    preshape_command = hand.joints_to_command(PRESHAPE)
    seen = []
    for t_relative, expected in ((0.5 * approach.pregrasp_time, Phase.MOVE_TO_PREGRASP),
                                 (0.5 * (approach.pregrasp_time + approach.grasp_time), Phase.APPROACH),
                                 (0.5 * (approach.grasp_time + approach.close_end_time), Phase.CLOSE_HAND),
                                 (0.5 * (approach.close_end_time + approach.lift_time), Phase.LIFT),
                                 (0.5 * (approach.lift_time + approach.end_time), Phase.HOLD),
                                 (approach.end_time + 0.5, Phase.DONE)):
        simulator.AdvanceTo(start + t_relative)
        values = outputs(diagram, context)
        phase = Phase(values["phase"][0])
        seen.append(phase)
        assert phase == expected, (t_relative, phase)
        np.testing.assert_allclose(values["iiwa.position"], approach.value(context.get_time() - start), atol=1e-9)
        command = values["hand.command"]
        if phase in (Phase.MOVE_TO_PREGRASP, Phase.APPROACH):
            np.testing.assert_allclose(command[[0, 3, 6, 9]], preshape_command, atol=0.5)
        else:
            assert np.all(command[[0, 3, 6]] == SequencerOptions().close_position)
            assert command[COMMAND_INDEX["rFRA"]] == SequencerOptions().close_force
    assert seen == [Phase.MOVE_TO_PREGRASP, Phase.APPROACH, Phase.CLOSE_HAND, Phase.LIFT, Phase.HOLD, Phase.DONE]
    np.testing.assert_allclose(outputs(diagram, context)["iiwa.position"], Q_LIFT, atol=1e-9)


def test_sequencer_fails_with_the_plan_reason_and_holds_still():
    diagram = sequencer_diagram()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.GetInputPort("plan").FixValue(context, Value[object](fake_plan(success=False)))
    simulator.AdvanceTo(1.0)
    status = diagram.GetOutputPort("status").Eval(context)
    assert status.phase == Phase.FAILED and status.reason.startswith("no reachable grasp")
    np.testing.assert_allclose(diagram.GetOutputPort("iiwa.position").Eval(context), arm.HOME)
    # A second context starts over (nothing is kept on the system).
    fresh = diagram.CreateDefaultContext()
    assert diagram.GetOutputPort("status").Eval(fresh).phase == Phase.WAIT_FOR_PLAN


@pytest.fixture(scope="module")
def scene():
    return planning.PlanningScene.build(add_box, target_body_name="box_body")


def test_planner_and_sequencer_in_one_diagram(scene):
    builder = DiagramBuilder()
    measured = builder.AddSystem(ConstantVectorSource(arm.HOME))
    grasps = GraspCandidates.concatenate([top_grasp(x=2.6), top_grasp()])
    planner = ApproachPlanner.AddToBuilder(builder=builder, scene=scene, iiwa_position_port=measured.get_output_port(),
                                           plan_time=0.05)
    builder.ExportInput(planner.GetInputPort("grasps"), "grasps")
    sequencer = GraspSequencer.AddToBuilder(builder=builder, plan_port=planner.GetOutputPort("plan"),
                                            iiwa_position_port=measured.get_output_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.GetInputPort("grasps").FixValue(context, grasps)
    simulator.AdvanceTo(0.03)
    planner_context = planner.GetMyContextFromRoot(context)
    assert planner.GetOutputPort("plan").Eval(planner_context) is None  # before plan_time
    simulator.AdvanceTo(0.1)
    plan = planner.GetOutputPort("plan").Eval(planner_context)
    assert plan.success and plan.chosen_index == 1 and plan.num_tried == 2
    # Planned once: new grasps later do not change the plan.
    diagram.GetInputPort("grasps").FixValue(context, top_grasp(x=2.6))
    simulator.AdvanceTo(0.2)
    assert planner.GetOutputPort("plan").Eval(planner_context) is plan
    simulator.AdvanceTo(0.1 + plan.trajectory.end_time + 0.1)
    sequencer_context = sequencer.GetMyContextFromRoot(context)
    assert Phase(sequencer.GetOutputPort("phase").Eval(sequencer_context)[0]) == Phase.DONE
    np.testing.assert_allclose(sequencer.GetOutputPort("iiwa.position").Eval(sequencer_context), plan.q_lift,
                               atol=1e-9)


def test_planner_reports_no_reachable_grasp(scene):
    planner = ApproachPlanner(scene)
    context = planner.CreateDefaultContext()
    planner.GetInputPort("grasps").FixValue(context, top_grasp(x=2.6))
    planner.GetInputPort("iiwa.position_measured").FixValue(context, arm.HOME)
    plan = planner.compute_plan(context)
    assert not plan.success and plan.message.startswith("no reachable grasp") and plan.num_tried == 1


def test_planner_places_objects_from_the_station_body_poses(scene):
    # A "station" plant with the same box instance: the planner reads the box pose from body_poses.
    station_scene = planning.PlanningScene.build(add_box)
    planner = ApproachPlanner(scene, station_plant=station_scene.plant)
    context = planner.CreateDefaultContext()
    box_index = int(station_scene.plant.GetBodyByName("box_body").index())
    poses = [RigidTransform() for _ in range(station_scene.plant.num_bodies())]
    poses[box_index] = X_WBox
    planner.GetInputPort("body_poses").FixValue(context, poses)
    planner.GetInputPort("iiwa.position_measured").FixValue(context, arm.HOME)
    # The palm centred on the box's middle: a collision only if the box is really there.
    inside = GraspCandidates(top_grasp().rotations, np.array([[0.6, 0.0, 0.06]]), hand.OPEN[None], np.ones(1), "world")
    planner.GetInputPort("grasps").FixValue(context, inside)
    assert planner.compute_plan(context).failures[0] == "pregrasp IK infeasible"
    poses[box_index] = RigidTransform([0.6, 0.8, 0.06])  # moved away: the same grasp is now free
    planner.GetInputPort("body_poses").FixValue(context, poses)
    assert planner.compute_plan(context).success


# -- LiftCheck ------------------------------------------------------------------------------------

OBJECT, PALM = 1, 2
X_WO0 = RigidTransform([0.6, 0.0, 0.06])
X_WP0 = RigidTransform(RollPitchYaw(0.0, math.pi / 2, 0.0), [0.6, 0.0, 0.2])


def run_lift_check(final_object: RigidTransform, final_palm: RigidTransform, with_phase: bool = True):
    check = LiftCheck(OBJECT, PALM, LiftCheckOptions())
    simulator = Simulator(check)
    context = simulator.get_mutable_context()
    poses_port = check.GetInputPort("body_poses")
    poses_port.FixValue(context, [RigidTransform(), X_WO0, X_WP0])
    if with_phase:
        check.GetInputPort("phase").FixValue(context, [float(Phase.CLOSE_HAND)])
    simulator.AdvanceTo(0.05)
    if with_phase:
        check.GetInputPort("phase").FixValue(context, [float(Phase.LIFT)])
    else:  # the lift starts: the object has risen 1 cm with the palm
        up = RigidTransform([0.0, 0.0, 0.01])
        poses_port.FixValue(context, [RigidTransform(), up @ X_WO0, up @ X_WP0])
    simulator.AdvanceTo(0.1)
    poses_port.FixValue(context, [RigidTransform(), final_object, final_palm])
    simulator.AdvanceTo(0.15)
    return check.GetOutputPort("success").Eval(context)[0], check.GetOutputPort("status").Eval(context)


def test_lift_check_uses_the_lift_trials_rule():
    """One success rule: the diagram's LiftCheck and the dataset's lift trial use the same thresholds."""
    from dexdrake.datagen.lift_trial import LiftTrialConfig
    from dexdrake.scenario import GraspingConfig

    options, trial = LiftCheckOptions(), LiftTrialConfig()
    assert (options.success_height, options.max_slip_distance, options.max_slip_angle) == (
        trial.min_rise, trial.max_translation, trial.max_rotation)
    assert GraspingConfig().lift_success_height == trial.min_rise


@pytest.mark.parametrize("with_phase", [True, False])
def test_lift_check_success_when_risen_20_cm_in_hand(with_phase):
    up = RigidTransform([0.0, 0.0, 0.2])
    success, status = run_lift_check(up @ X_WO0, up @ X_WP0, with_phase)
    assert success == 1.0 and status.success and status.in_hand
    assert status.rise == pytest.approx(0.2)
    assert status.slip_distance < 1e-9


def test_lift_check_not_when_risen_only_5_cm():
    up = RigidTransform([0.0, 0.0, 0.05])
    success, status = run_lift_check(up @ X_WO0, up @ X_WP0)
    assert success == 0.0 and status.in_hand and status.rise == pytest.approx(0.05)


def test_lift_check_not_when_slipped_in_the_hand():
    # The palm rose 0.2 m, the object only 0.17 m: it slid 3 cm in the hand.
    success, status = run_lift_check(RigidTransform([0.0, 0.0, 0.17]) @ X_WO0, RigidTransform([0.0, 0.0, 0.2]) @ X_WP0)
    assert success == 0.0 and not status.in_hand and status.rise >= 0.15
    assert status.slip_distance == pytest.approx(0.03)
    # Turned 20 degrees in the hand while rising with it.
    up = RigidTransform([0.0, 0.0, 0.2])
    turned = up @ X_WO0 @ RigidTransform(RollPitchYaw(math.radians(20.0), 0.0, 0.0), [0.0, 0.0, 0.0])
    success, status = run_lift_check(turned, up @ X_WP0)
    assert success == 0.0 and status.slip_angle == pytest.approx(math.radians(20.0))


# -- End to end (slow) -----------------------------------------------------------------------------


@pytest.mark.slow
def test_station_planner_sequencer_and_lift_check_lift_the_default_object():
    """The default scenario's station, a hand-made top grasp over the target, planned, executed and checked."""
    from pydrake.common.value import AbstractValue
    from pydrake.systems.primitives import ConstantValueSource

    from dexdrake.objects import get_object
    from dexdrake.paths import scenarios_dir
    from dexdrake.scenario import LoadScenario
    from dexdrake.station import MakeStation
    from dexdrake.systems.approach_planner import planning_scene_for_station

    scenario = LoadScenario(filename=scenarios_dir() / "default.yaml")
    builder = DiagramBuilder()
    station = MakeStation(scenario)
    builder.AddNamedSystem("station", station.diagram)
    scene = planning_scene_for_station(scenario, station)
    target = station.target
    top = target.X_WO[2, 3] + get_object(target.name).size[2] / 2
    p_WG = np.array([target.X_WO[0, 3], target.X_WO[1, 3], top + hand.FINGERTIP_REACH - 0.06])
    p_WG -= R_WG_TOP @ [0.0, 0.0, hand.OPENING_CENTER[2]]
    grasps = GraspCandidates(R_WG_TOP[None], p_WG[None], hand.OPEN[None], np.ones(1), "world")
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(grasps)))
    planner = ApproachPlanner.AddToBuilder(builder=builder, scene=scene, grasps_port=source.get_output_port(),
                                           station=station)
    sequencer = GraspSequencer.AddToBuilder(builder=builder, plan_port=planner.GetOutputPort("plan"), station=station)
    check = LiftCheck.AddToBuilder(builder=builder, station=station, object_body_name=target.body_name,
                                   object_model_name=target.model_name, phase_port=sequencer.GetOutputPort("phase"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    simulator.AdvanceTo(0.1)
    plan = planner.GetOutputPort("plan").Eval(planner.GetMyContextFromRoot(context))
    assert plan.success, plan.message
    # The sequencer waits for the hand to report closed (a finger closes in up to 3.3 s at speed 128),
    # so the motion ends later than the trajectory alone says.
    deadline = plan.trajectory.end_time + SequencerOptions().hand_timeout
    phase = Phase.WAIT_FOR_PLAN
    while context.get_time() < deadline and phase not in (Phase.DONE, Phase.FAILED):
        simulator.AdvanceTo(context.get_time() + 0.5)
        phase = Phase(sequencer.GetOutputPort("phase").Eval(sequencer.GetMyContextFromRoot(context))[0])
    assert phase == Phase.DONE
    status = check.GetOutputPort("status").Eval(check.GetMyContextFromRoot(context))
    assert status.success, status


def test_lift_check_phase_numbers_match_the_sequencer():
    from dexdrake.systems import lift_check

    assert (lift_check.LIFT_PHASE, lift_check.FAILED_PHASE) == (Phase.LIFT, Phase.FAILED)


def test_the_sequencer_closes_as_the_lift_trial_that_labels_the_data():
    from dexdrake.datagen.lift_trial import LiftTrialConfig

    trial, options = LiftTrialConfig(), SequencerOptions()
    assert options.close_force == round(255 * trial.grip_force)
    assert options.close_speed == round(255 * trial.grip_speed)
