"""Floating-hand lift trials: outcomes of hand-placed grasps, determinism, and the `trial` command."""

import json
import subprocess
import sys

import numpy as np
import pytest

from dexdrake import hand
from dexdrake.datagen.lift_trial import LiftTrialConfig, run_lift_trial
from dexdrake.objects import ObjectModel, Part
from dexdrake.objects.shapes import box


def _box(name="test_box", size=(0.06, 0.06, 0.12), density=400.0, mu=(0.9, 0.8)):
    return ObjectModel(name=name, split="user", parts=(Part("body", (box(size),), density=density),),
                       mu_static=mu[0], mu_dynamic=mu[1])


def _top_down_grasp(obj, standoff, lift_above=0.0):
    """X_OG of a top-down grasp (approach -z of the table) on obj's top, the opening centred on it."""
    X_TO = obj.stable_poses()[0][0]
    top = 2.0 * X_TO[2, 3]  # a box rests with its centre at half its height
    R_TG = np.column_stack([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    X_TG = np.eye(4)
    X_TG[:3, :3] = R_TG
    X_TG[:3, 3] = np.array([0.0, 0.0, top + lift_above]) - R_TG @ np.array([standoff, 0.0, hand.OPENING_CENTER[2]])
    return np.linalg.inv(X_TO) @ X_TG


def test_good_grasp_on_a_box_is_lifted():
    obj = _box()
    result = run_lift_trial(obj, _top_down_grasp(obj, 0.11), hand.OPEN)
    assert result.outcome == "lifted", result
    assert result.object_rise > 0.15
    assert result.relative_motion_translation < 0.02
    # The fingers closed on the box: joint_2 of some finger moved well past the open preshape.
    assert np.max(result.final_joints[[1, 4, 7]]) > 0.3


def test_the_trial_reports_the_hands_contacts_per_part():
    """A bar of two halves resting on its side, grasped across from above: the two scissor fingers end
    on one half, the thumb on the other (the halves meet in the plane between them); a grasp high
    above touches nothing."""
    obj = ObjectModel(name="two_part_bar", split="user", mu_static=0.9, mu_dynamic=0.8, parts=(
        Part("lower", (box((0.06, 0.06, 0.06), xyz=(0.0, 0.0, -0.03)),), density=400.0),
        Part("upper", (box((0.06, 0.06, 0.06), xyz=(0.0, 0.0, 0.03)),), density=400.0)))
    X_TO = obj.stable_poses()[0][0]
    assert abs(X_TO[1, 2]) > 0.99  # resting on its side: O's z (the bar's axis) along the table's y
    result = run_lift_trial(obj, _top_down_grasp(obj, 0.11), hand.OPEN)
    assert result.outcome == "lifted", result
    scissor_side = "lower" if X_TO[1, 2] > 0 else "upper"  # G's z (thumb -> scissor fingers) is the table's -y
    thumb_side = ({"lower", "upper"} - {scissor_side}).pop()
    assert result.hand_contacts[scissor_side] >= 4 and result.hand_contacts[thumb_side] >= 2, result.hand_contacts
    result = run_lift_trial(obj, _top_down_grasp(obj, 0.11, lift_above=0.2), hand.OPEN)
    assert result.outcome == "dropped" and result.hand_contacts == {}


def test_grasp_far_above_the_object_is_dropped():
    obj = _box()
    result = run_lift_trial(obj, _top_down_grasp(obj, 0.11, lift_above=0.2), hand.OPEN)
    assert result.outcome == "dropped"
    assert abs(result.object_rise) < 0.02


def test_palm_inside_the_object_is_a_collision_and_not_simulated():
    obj = _box()
    X_OG = np.eye(4)  # the grasp frame (inside the palm) at the box's centre
    result = run_lift_trial(obj, X_OG, hand.OPEN)
    assert result.outcome == "collision"
    assert result.sim_time == 0.0
    assert "test_box" in result.note


def test_guarded_approach_stops_before_contact_and_then_grasps():
    # 8 cm standoff: placed there, the open fingertips are 2 cm into the table. A guarded approach from
    # 2.5 cm behind stops before that contact, closes from there and lifts; 6 cm is too deep even for it.
    obj = _box()
    placed = run_lift_trial(obj, _top_down_grasp(obj, 0.08), hand.OPEN)
    assert placed.outcome == "collision" and placed.approach_offset == 0.0
    config = LiftTrialConfig(approach_distance=0.025)
    guarded = run_lift_trial(obj, _top_down_grasp(obj, 0.08), hand.OPEN, config=config)
    assert guarded.outcome == "lifted", guarded
    assert 0.018 < guarded.approach_offset <= 0.025
    too_deep = run_lift_trial(obj, _top_down_grasp(obj, 0.06), hand.OPEN, config=config)
    assert too_deep.outcome == "collision" and "approach start pose collides" in too_deep.note
    # A grasp that is already free is reached: the approach changes nothing.
    free = run_lift_trial(obj, _top_down_grasp(obj, 0.11), hand.OPEN, config=config)
    assert free.outcome == "lifted" and free.approach_offset == 0.0


def test_an_approach_that_may_overshoot_closes_from_contact_a_grasp_proposed_short_of_the_object():
    # 3 cm above the good top-down grasp the fingers close on air; moving on until the hand meets the
    # box (up to 6 cm past the proposed pose) they close around it, 3.4 cm further down.
    obj = _box()
    short = _top_down_grasp(obj, 0.11, lift_above=0.03)
    stopped = run_lift_trial(obj, short, hand.OPEN, config=LiftTrialConfig(approach_distance=0.025))
    assert stopped.outcome == "dropped" and stopped.approach_offset == 0.0
    config = LiftTrialConfig(approach_distance=0.025, approach_overshoot=0.06)
    moved_on = run_lift_trial(obj, short, hand.OPEN, config=config)
    assert moved_on.outcome == "lifted", moved_on
    assert -0.04 < moved_on.approach_offset < -0.03
    # It stops at contact, not at the limit, and changes nothing for a grasp that stops before the pose.
    deep = run_lift_trial(obj, _top_down_grasp(obj, 0.08), hand.OPEN, config=config)
    assert deep.outcome == "lifted" and 0.018 < deep.approach_offset <= 0.025
    from dexdrake.errors import DexdrakeError

    with pytest.raises(DexdrakeError, match="approach_overshoot"):
        LiftTrialConfig(approach_overshoot=-0.01)


def test_light_fingertip_pinch_on_a_heavy_low_friction_bar_slips():
    # A 0.75 kg bar (30 x 5 x 5 cm, mu 0.5) pinched lightly (15 N class) at the fingertips 9 cm from
    # its centre: the pinch holds the end but cannot resist the bar's gravity torque, so the bar turns
    # about the fingertip contacts while the hand lifts; its far end stays on the table.
    bar = _box("heavy_bar", size=(0.3, 0.05, 0.05), density=1000.0, mu=(0.5, 0.4))
    X_OG = _top_down_grasp(bar, 0.125)
    X_OG[0, 3] += 0.09  # toward one end of the bar (O's x is its long axis)
    result = run_lift_trial(bar, X_OG, hand.OPEN, config=LiftTrialConfig(grip_force=0.0))
    assert result.outcome == "slipped", result
    assert 0.05 < result.object_rise < 0.15  # it rose with the hand, but not fully
    assert result.relative_motion_rotation > np.radians(30.0)  # it turned in the hand
    assert not result.risen  # nor by the paper's criterion: it rose less than 15 cm


def test_the_paper_criterion_counts_a_lift_and_not_a_collision():
    obj = _box()
    lifted = run_lift_trial(obj, _top_down_grasp(obj, 0.11), hand.OPEN)
    assert lifted.outcome == "lifted" and lifted.risen and lifted.to_json()["risen"] is True
    collided = run_lift_trial(obj, _top_down_grasp(obj, 0.08), hand.OPEN)
    assert collided.outcome == "collision" and not collided.risen


def test_trial_config_rejects_bad_requests_by_name():
    from dexdrake.errors import DexdrakeError

    with pytest.raises(DexdrakeError, match="contact"):
        LiftTrialConfig(contact="soft")
    with pytest.raises(DexdrakeError, match="grip_speed"):
        LiftTrialConfig(grip_speed=2.0)


def test_same_pinch_with_the_bar_held_at_its_centre_is_lifted():
    # The control case: the same light pinch at the centre of mass lifts the same bar.
    bar = _box("heavy_bar", size=(0.3, 0.05, 0.05), density=1000.0, mu=(0.5, 0.4))
    result = run_lift_trial(bar, _top_down_grasp(bar, 0.125), hand.OPEN, config=LiftTrialConfig(grip_force=0.0))
    assert result.outcome == "lifted", result


def test_same_inputs_same_outcome():
    obj = _box()
    X_OG = _top_down_grasp(obj, 0.1)
    joints = hand.preshape(0.2)
    first = run_lift_trial(obj, X_OG, joints, yaw=0.3)
    second = run_lift_trial(obj, X_OG, joints, yaw=0.3)
    assert first.outcome == second.outcome
    assert first.object_rise == second.object_rise
    np.testing.assert_array_equal(first.final_joints, second.final_joints)


def _trial_json(*arguments):
    completed = subprocess.run([sys.executable, "-m", "dexdrake", "trial", *arguments, "--json"],
                               capture_output=True, text=True, timeout=120)
    assert completed.returncode == 0, completed.stderr
    return json.loads(completed.stdout)


def test_trial_command_prints_json_for_a_library_box():
    report = _trial_json("--object", "box_06", "--n", "2", "--seed", "1")
    assert report["object"] == "box_06"
    assert set(report["outcomes"]) == {"lifted", "slipped", "dropped", "collision"}
    assert sum(report["outcomes"].values()) == len(report["trials"]) == 2
    assert 0.0 <= report["success_rate"] <= 1.0
    for trial in report["trials"]:
        assert trial["outcome"] in report["outcomes"]
        assert np.asarray(trial["palm_pose"]).shape == (4, 4)
        assert len(trial["joints"]) == 12
        assert "object_rise" in trial


def test_trial_command_on_an_obj_file(tmp_path):
    import trimesh

    path = tmp_path / "my_block.obj"
    trimesh.creation.box(extents=(0.05, 0.07, 0.09)).export(path)
    report = _trial_json("--object", str(path), "--n", "1")
    assert len(report["trials"]) == 1
    assert report["trials"][0]["outcome"] in ("lifted", "slipped", "dropped", "collision")


def test_trial_command_rejects_an_unknown_object():
    completed = subprocess.run([sys.executable, "-m", "dexdrake", "trial", "--object", "no_such_thing", "--n", "1"],
                               capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2
    assert "error" in completed.stderr and "Traceback" not in completed.stderr


def test_early_decision_agrees_with_the_full_hold_and_saves_simulated_time():
    # The clean box lift is decided as lifted before the hold ends; running the whole hold (early_stop
    # off) gives the same outcome, a rise within a few mm, and takes the full trial duration.
    obj = _box()
    X_OG = _top_down_grasp(obj, 0.11)
    early = run_lift_trial(obj, X_OG, hand.OPEN)
    full = run_lift_trial(obj, X_OG, hand.OPEN, config=LiftTrialConfig(early_stop=False))
    assert early.outcome == full.outcome == "lifted"
    assert "decided" in early.note and early.sim_time < full.sim_time - 0.05
    assert abs(early.object_rise - full.object_rise) < 0.005
    # The full run holds for the whole lift and hold after the fingers settled (the settle test fires
    # between min_close_duration and close_duration).
    config = LiftTrialConfig()
    closing = full.sim_time - config.lift_duration - config.hold_duration
    assert config.min_close_duration - 0.01 <= closing <= config.close_duration + 0.01


def test_an_object_rests_on_the_table_without_sinking():
    """Drake's point contact between two boxes is one point pair, so a box resting on the earlier box
    table sank 8 mm into it; on the half-space table it rests within a millimetre."""
    bar = _box("low_bar", size=(0.2, 0.05, 0.05), density=700.0)
    far_above = _top_down_grasp(bar, 0.11, lift_above=0.3)
    resting = run_lift_trial(bar, far_above, hand.OPEN)
    assert resting.outcome == "dropped" and abs(resting.object_rise) < 1e-3, resting
    sunk = run_lift_trial(bar, far_above, hand.OPEN, config=LiftTrialConfig(table_geometry="box"))
    assert sunk.object_rise < -5e-3, sunk


# A heuristic top-down grasp across the test hammer's handle with the hammer lying flat (stable pose 0,
# 3 cm high), the hand's lowest point 4 mm above the table (the sampler's, seed 0).
_FLAT_HAMMER_X_OG = np.array([[0.1341, -0.42502, 0.89519, 0.11947],
                              [0.07805, -0.89602, -0.43711, 0.05106],
                              [0.98789, 0.12849, -0.08698, -0.16009],
                              [0.0, 0.0, 0.0, 1.0]])
_FLAT_HAMMER_JOINTS = np.array([0.10993, 0.0, -0.11258, 0.24359, 0.0, -0.24591,
                                0.05383, 0.0, -0.05662, 0.1918, -0.1918, 0.0])


def test_compliant_press_lifts_a_flat_hammer_the_held_hand_closes_over():
    from dexdrake.objects.library import get_object

    hammer = get_object("hammer")
    still = run_lift_trial(hammer, _FLAT_HAMMER_X_OG, _FLAT_HAMMER_JOINTS,
                           config=LiftTrialConfig(approach_distance=0.025))
    assert still.outcome == "dropped" and not still.pressed, still
    pressed = run_lift_trial(hammer, _FLAT_HAMMER_X_OG, _FLAT_HAMMER_JOINTS,
                             config=LiftTrialConfig(approach_distance=0.025, press_depth=0.035))
    assert pressed.pressed and pressed.outcome == "lifted", pressed


def test_the_press_applies_only_to_grasps_near_the_table():
    from dexdrake.hand_boxes import lowest_hand_height

    obj = _box()  # 6 cm high on its side; the top grasp at standoff 0.11 has the fingertips 6 mm up
    X_TO = obj.stable_poses()[0][0]
    near = _top_down_grasp(obj, 0.11)
    high = _top_down_grasp(obj, 0.11, lift_above=0.03)
    assert lowest_hand_height(X_TO @ high, hand.OPEN) == pytest.approx(lowest_hand_height(X_TO @ near, hand.OPEN) + 0.03)
    config = LiftTrialConfig(press_depth=0.035)
    assert lowest_hand_height(X_TO @ near, hand.OPEN) <= config.press_below < lowest_hand_height(X_TO @ high, hand.OPEN)
    assert run_lift_trial(obj, near, hand.OPEN, config=config).pressed
    assert not run_lift_trial(obj, high, hand.OPEN, config=config).pressed
    assert not run_lift_trial(obj, near, hand.OPEN).pressed  # press_depth 0: never


def test_trial_config_rejects_bad_press_and_table_settings_by_name():
    from dexdrake.errors import DexdrakeError

    with pytest.raises(DexdrakeError, match="press_depth"):
        LiftTrialConfig(press_depth=0.2)
    with pytest.raises(DexdrakeError, match="wrist_stiffness"):
        LiftTrialConfig(press_depth=0.02, wrist_stiffness=0.0)
    with pytest.raises(DexdrakeError, match="table_geometry"):
        LiftTrialConfig(table_geometry="plate")


def test_contact_agreement_compares_each_setting_with_the_reference_on_the_same_grasps():
    from dexdrake.benchmarks.trials import contact_agreement
    from dexdrake.errors import DexdrakeError

    with pytest.raises(DexdrakeError, match="softest"):
        contact_agreement(settings=["softest"], names=["wood_block"])
    report = contact_agreement(trials_per_object=2, names=["wood_block"], settings=["trial"])
    assert report["grasps"] >= 1 and set(report["settings"]) == {"trial", "reference"}
    reference = report["settings"]["reference"]
    assert reference["same_outcome"] == reference["same_lifted"] == reference["same_risen"] == report["grasps"]
    assert 0 <= report["settings"]["trial"]["same_lifted"] <= report["grasps"]
