"""dexdrake.planning: IK for pre-grasp / grasp / lift per candidate, and the approach trajectory."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.geometry import Box
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import CoulombFriction
from pydrake.multibody.tree import SpatialInertia

from dexdrake import arm, hand, planning
from dexdrake.errors import DexdrakeError
from dexdrake.learning.grasps import GraspCandidates

BOX_SIZE = np.array([0.06, 0.06, 0.12])
# The box rests on the table top (world z = 0), 0.6 m in front of the arm's base.
X_WBox = RigidTransform([0.6, 0.0, BOX_SIZE[2] / 2])
# The planner's start: the open hand hangs low (flange 0.21 m up) just in front of the box, so the direct
# joint-space move to the pre-grasp sweeps the fingers through it and the planner needs via points.
# (arm.HOME until that pose was raised clear of the scenarios' table and objects; issue 13.)
Q_START = np.array([-0.2, 0.79, 0.32, -1.76, -0.36, 0.64, -0.73])
# Top grasp: approach (G +x) = world -z, G +y = world +x, G +z = world -y.
R_WG_TOP = np.column_stack([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def add_box(plant, parser):
    instance = plant.AddModelInstance("box")
    body = plant.AddRigidBody("box_body", instance, SpatialInertia.SolidBoxWithMass(0.2, *BOX_SIZE))
    plant.RegisterCollisionGeometry(body, RigidTransform(), Box(*BOX_SIZE), "box", CoulombFriction(1.0, 1.0))


@pytest.fixture(scope="module")
def scene():
    return planning.PlanningScene.build(add_box, target_body_name="box_body")


def top_grasp(x=0.6, y=0.0, depth=0.04, joints=None) -> GraspCandidates:
    """A grasp from above whose fingertips reach ``depth`` (m) below the box top, opening centred on it."""
    opening_offset_W = R_WG_TOP @ np.array([0.0, 0.0, hand.OPENING_CENTER[2]])
    p_WG = np.array([x, y, BOX_SIZE[2] + hand.FINGERTIP_REACH - depth]) - opening_offset_W
    joints = hand.OPEN if joints is None else joints
    return GraspCandidates(R_WG_TOP[None], p_WG[None], np.asarray(joints)[None], np.ones(1), "world")


def plan(scene, grasps, **options):
    return planning.plan_approach(scene, Q_START, grasps, planning.PlannerOptions(**options),
                                  object_poses={"box::box_body": X_WBox})


def context_at(scene, joints):
    context = scene.CreateDefaultContext()
    scene.set_object_poses(context, {"box_body": X_WBox})
    hand.set_joint_positions(scene.plant, scene.plant.GetMyMutableContextFromRoot(context), scene.hand, joints)
    return context


def assert_pose_close(X_actual: RigidTransform, p_expected, R_expected, position=0.005, angle=np.radians(3.0)):
    assert np.linalg.norm(X_actual.translation() - p_expected) < position
    error = RotationMatrix(R_expected).InvertAndCompose(X_actual.rotation()).ToAngleAxis().angle()
    assert abs(error) < angle


def test_top_grasp_is_reachable_and_satisfies_the_constraints(scene):
    grasps = top_grasp()
    # The approach ends at the grasp here (the next test goes on past it).
    result = plan(scene, grasps, approach_overshoot=0.0)
    assert result.success, result.message
    assert result.chosen_index == 0 and result.num_tried == 1 and result.failures == {}
    # Pre-grasp, grasp, lift and the two via points around the box.
    assert len(result.solve_times) == 5 and all(t > 0 for t in result.solve_times)
    context = context_at(scene, result.hand_joints)
    p_WG, R_WG = grasps.translations[0], grasps.rotations[0]
    options = planning.PlannerOptions()
    # Pre-grasp: 12 cm back along the approach axis (G +x = world -z, so 12 cm higher).
    p_WPregrasp = p_WG + [0, 0, options.pregrasp_distance]
    assert_pose_close(scene.grasp_frame_pose(context, result.q_pregrasp), p_WPregrasp, R_WG)
    assert_pose_close(scene.grasp_frame_pose(context, result.q_grasp), p_WG, R_WG)
    assert_pose_close(scene.grasp_frame_pose(context, result.q_lift), p_WG + [0, 0, options.lift_height], R_WG)
    distance, pair = scene.min_robot_distance(context, result.q_pregrasp)
    assert distance > 0.0, pair
    for q in (result.q_pregrasp, result.q_grasp, result.q_lift):
        assert np.all(q >= arm.POSITION_LOWER_LIMITS) and np.all(q <= arm.POSITION_UPPER_LIMITS)
    # At the grasp the arm stays clear of the table; the open fingers straddle the box without overlap.
    distance, pair = scene.min_robot_distance(context, result.q_grasp, exclude_target=True)
    assert distance > -1e-4, pair
    assert scene.hand_target_penetration(context, result.q_grasp) <= options.max_hand_penetration
    assert result.to_json()["chosen_index"] == 0


def hand_target_distance(scene, context, q_iiwa) -> float:
    """The smallest signed distance (m) between a hand geometry and the box at ``q_iiwa``."""
    scene.plant.SetPositions(scene.plant.GetMyMutableContextFromRoot(context), scene.iiwa, q_iiwa)
    query = scene.query_object(context)
    return min(query.ComputeSignedDistancePairClosestPoints(a, b).distance
               for a in scene._hand_geometries for b in scene.target_geometries())


def test_the_approach_goes_on_past_a_grasp_short_of_the_box_until_the_hand_touches_it(scene):
    # The palm's front face 1.5 cm above the box top: the planned grasp moves down onto it.
    gap = hand.FINGERTIP_REACH - 0.10 - hand.PALM_FRONT_X
    assert 0.01 < gap < 0.02
    grasps = top_grasp(depth=0.10)
    options = planning.PlannerOptions()
    assert options.approach_overshoot == 0.02
    result = plan(scene, grasps)
    assert result.success, result.message
    assert 0.005 < result.approach_advance <= gap + 1e-3, result.approach_advance
    assert result.approach_contact and "mm past it until contact" in result.message
    assert result.to_json()["approach_advance_mm"] == round(1e3 * result.approach_advance, 1)
    context = context_at(scene, result.hand_joints)
    p_WG, R_WG = grasps.translations[0], grasps.rotations[0]
    p_WAdvanced = p_WG - [0, 0, result.approach_advance]
    assert_pose_close(scene.grasp_frame_pose(context, result.q_grasp), p_WAdvanced, R_WG, position=0.001)
    assert_pose_close(scene.grasp_frame_pose(context, result.q_lift), p_WAdvanced + [0, 0, options.lift_height], R_WG)
    # Touching (within a step of the walk), not inside it.
    distance = hand_target_distance(scene, context, result.q_grasp)
    assert -options.contact_depth <= distance <= options.approach_step + 1e-3, distance
    np.testing.assert_allclose(result.trajectory.value(result.trajectory.grasp_time), result.q_grasp, atol=1e-9)
    # Without the overshoot the hand closes from above the box, its nearest geometry (an open finger
    # beside it) farther away.
    short = plan(scene, grasps, approach_overshoot=0.0)
    assert short.success and short.approach_advance == 0.0
    assert hand_target_distance(scene, context, short.q_grasp) > max(distance, 0.0) + 0.002
    # Nothing in the way: the approach goes on the whole overshoot.
    clear = plan(scene, top_grasp(depth=0.04))
    assert clear.approach_advance == pytest.approx(0.02) and not clear.approach_contact
    assert clear.message.endswith("the approach went on 20 mm past it, touching nothing")
    with pytest.raises(DexdrakeError, match="approach_overshoot must be within"):
        plan(scene, grasps, approach_overshoot=0.2)


def test_the_approach_that_goes_on_stops_where_the_fingertips_meet_the_table(scene):
    # Beside the box, fingertips 8 mm above the table: 2 cm further would put them into it (the end of
    # the walk is solved without the distance constraint, so the walk is what stops there).
    grasps = top_grasp(y=0.25, depth=0.21)
    context = context_at(scene, grasps.joints[0])
    short = plan(scene, grasps, approach_overshoot=0.0)
    assert short.success, short.message
    gap, pair = scene.min_robot_distance(context, short.q_grasp, exclude_target=True)
    assert "table" in pair and 0.004 < gap < 0.015, (gap, pair)
    result = plan(scene, grasps)
    assert result.success and result.approach_contact, result.message
    assert gap - 0.004 < result.approach_advance < gap + 0.001, (result.approach_advance, gap)
    distance, pair = scene.min_robot_distance(context, result.q_grasp, exclude_target=True)
    assert "table" in pair and -1e-3 <= distance <= 0.003, (distance, pair)


def test_the_walk_past_the_grasp_is_refused_when_its_end_is_on_another_ik_branch(scene):
    grasps = top_grasp(depth=0.10)
    result = plan(scene, grasps, approach_overshoot=0.0)
    context = context_at(scene, result.hand_joints)
    X_WG = RigidTransform(grasps.poses[0])
    options = planning.PlannerOptions()
    elsewhere = result.q_grasp + np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # the base turned 0.4 rad
    q, fraction, contact = planning._walk_until_contact(scene, context, X_WG, result.q_grasp, elsewhere, 0.02,
                                                        options)
    assert fraction == 0.0 and not contact and np.array_equal(q, result.q_grasp)


def test_far_candidate_is_reported_and_nothing_is_reachable(scene):
    grasps = top_grasp(x=2.6)
    result = plan(scene, grasps)
    assert not result.success
    assert result.message.startswith(planning.NO_REACHABLE_GRASP)
    assert result.num_tried == 1 and result.chosen_index is None and result.trajectory is None
    assert "out of reach" in result.failures[0]


def test_unreachable_first_candidate_and_reachable_second_picks_index_1(scene):
    grasps = GraspCandidates.concatenate([top_grasp(x=2.6), top_grasp()])
    result = plan(scene, grasps)
    assert result.success and result.chosen_index == 1 and result.num_tried == 2
    assert set(result.failures) == {0}
    np.testing.assert_allclose(result.X_WG, grasps.poses[1])


def test_grasp_under_the_table_fails_ik_with_a_reason(scene):
    # Approaching upward from below the table top: inside the table's reach but never collision free.
    R_WG_up = np.column_stack([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    grasps = GraspCandidates(R_WG_up[None], np.array([[0.5, 0.3, -0.15]]), hand.OPEN[None], np.ones(1), "world")
    result = plan(scene, grasps)
    assert not result.success
    assert result.failures[0] == "pregrasp IK infeasible"


def test_palm_inside_the_object_is_a_grasp_in_collision(scene):
    # G at the box centre; a long pre-grasp standoff keeps the pre-grasp itself collision free.
    grasps = GraspCandidates(R_WG_TOP[None], np.array([[0.6, 0.0, BOX_SIZE[2] / 2]]), hand.OPEN[None], np.ones(1),
                             "world")
    result = plan(scene, grasps, pregrasp_distance=0.3)
    assert not result.success
    assert result.failures[0].startswith("grasp in collision")


def test_max_candidates_caps_the_tries(scene):
    far = GraspCandidates.concatenate([top_grasp(x=2.6 + 0.1 * i) for i in range(5)] + [top_grasp()])
    result = plan(scene, far, max_candidates=3)
    assert not result.success and result.num_tried == 3
    assert "tried 3 of 6 candidates" in result.message


def test_empty_candidates_and_bad_input(scene):
    result = plan(scene, GraspCandidates.empty(frame="world"))
    assert not result.success and result.message.startswith(planning.NO_REACHABLE_GRASP)
    with pytest.raises(DexdrakeError, match="world"):
        planning.plan_approach(scene, Q_START, top_grasp().transformed(np.eye(4), "camera"))
    with pytest.raises(DexdrakeError, match="q_start"):
        planning.plan_approach(scene, np.zeros(6), top_grasp())
    with pytest.raises(DexdrakeError, match="not a free body"):
        scene.set_object_poses(scene.CreateDefaultContext(), {"nothing": RigidTransform()})


def test_the_scenario_ik_is_the_planner_options():
    from dexdrake.scenario import LoadScenario, default_scenario_file

    scenario = LoadScenario(filename=default_scenario_file(), scenario_name="Default",
                            scenario_text="{grasping: {ik: {pregrasp_distance: 0.1, max_candidates: 7, "
                                          "hold_duration: 2.0}}}")
    options = scenario.grasping.ik
    assert isinstance(options, planning.PlannerOptions)
    assert (options.pregrasp_distance, options.max_candidates, options.hold_duration) == (0.1, 7, 2.0)
    assert options.velocity_scale == planning.PlannerOptions().velocity_scale  # the rest keep their defaults
    with pytest.raises(DexdrakeError, match="solver"):
        planning.PlannerOptions(solver="gurobi").validate()
    with pytest.raises(DexdrakeError, match="grasping.ik.velocity_scale"):
        LoadScenario(filename=default_scenario_file(), scenario_name="Default",
                     scenario_text="{grasping: {ik: {velocity_scale: 0}}}")


def test_trajectory_respects_velocity_limits_and_passes_through_the_configurations(scene):
    result = plan(scene, top_grasp())
    assert result.success
    approach = result.trajectory
    trajectory = approach.trajectory
    assert trajectory.start_time() == 0.0 and trajectory.end_time() == pytest.approx(approach.end_time)
    times = np.linspace(0.0, approach.end_time, 2001)
    velocities = np.stack([trajectory.EvalDerivative(t, 1).reshape(-1) for t in times])
    assert np.all(np.abs(velocities) <= 0.5 * arm.VELOCITY_LIMITS * (1 + 1e-9))
    # Some joint actually moves near its allowed speed on the first segment (the durations are not padded).
    assert np.max(np.abs(velocities) / (0.5 * arm.VELOCITY_LIMITS)) > 0.95
    np.testing.assert_allclose(approach.value(0.0), Q_START, atol=1e-12)
    assert len(result.q_vias) == 2  # the start's hand hangs right by the box: the direct move would hit it
    np.testing.assert_allclose(approach.value(approach.pregrasp_time), result.q_pregrasp, atol=1e-12)
    np.testing.assert_allclose(approach.value(approach.grasp_time), result.q_grasp, atol=1e-12)
    np.testing.assert_allclose(approach.value(approach.close_end_time), result.q_grasp, atol=1e-12)
    np.testing.assert_allclose(approach.value(approach.lift_time), result.q_lift, atol=1e-12)
    np.testing.assert_allclose(approach.value(approach.end_time + 5.0), result.q_lift, atol=1e-12)
    knot_times = [approach.pregrasp_time, approach.grasp_time, approach.close_end_time, approach.lift_time,
                  approach.end_time]
    assert 0 < knot_times[0] and np.all(np.diff(knot_times) > 0)
    # The approach is slow: the grasp frame moves at most approach_speed (checked on the straight distance).
    options = planning.PlannerOptions()
    slowest = 1.5 * options.pregrasp_distance / options.approach_speed
    assert approach.grasp_time - approach.pregrasp_time >= slowest - 1e-9


def test_trajectory_durations_scale_with_the_velocity_fraction():
    q0, q1 = np.zeros(7), np.full(7, 1.0)
    slow = planning.make_approach_trajectory(q0, q1, q1, q1, planning.PlannerOptions(velocity_scale=0.25))
    fast = planning.make_approach_trajectory(q0, q1, q1, q1, planning.PlannerOptions(velocity_scale=0.5))
    # Joint 4 has the lowest limit (1.309 rad/s): T = 1.5 * 1 / (scale * 1.309).
    assert slow.pregrasp_time == pytest.approx(1.5 / (0.25 * 1.309))
    assert fast.pregrasp_time == pytest.approx(1.5 / (0.5 * 1.309))


def test_the_move_to_the_pregrasp_goes_around_the_box(scene):
    result = plan(scene, top_grasp())
    assert result.success
    context = context_at(scene, result.hand_joints)
    start, _ = scene.min_robot_distance(context, Q_START)
    # The direct joint-space move sweeps the fingers through the box: the planner says so ...
    direct = plan(scene, top_grasp(), via_clearance=0.0)
    assert not direct.success and "path to pregrasp in collision" in direct.failures[0]
    # ... and the planned trajectory, sampled densely, stays clear of everything but what the start touches.
    approach = result.trajectory
    for t in np.linspace(0.0, approach.pregrasp_time, 80):
        distance, pair = scene.min_robot_distance(context, approach.value(t))
        assert distance >= min(0.0, start) - 2e-3, (t, pair)
