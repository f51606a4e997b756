"""The Robotiq 3F model (models/sdf/robotiq_3f.sdf) and its facts module (dexdrake/hand.py)."""

import numpy as np
import pytest

from dexdrake import hand
from dexdrake.errors import DexdrakeError


class HandScene:
    """A diagram with a plant + scene graph holding only the hand (palm floating at the origin)."""

    def __init__(self):
        from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
        from pydrake.systems.framework import DiagramBuilder

        builder = DiagramBuilder()
        self.plant, self.scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
        self.instance = hand.add_hand(self.plant)
        self.plant.Finalize()
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = self.plant.GetMyContextFromRoot(self.context)
        self.scene_context = self.scene_graph.GetMyContextFromRoot(self.context)
        self.grasp_frame = self.plant.GetFrameByName(hand.GRASP_FRAME, self.instance)

    def set(self, joints):
        hand.set_joint_positions(self.plant, self.plant_context, self.instance, joints)

    def p_G(self, frame_name, p_FQ=(0.0, 0.0, 0.0)):
        """Position (3,) in the grasp frame of point Q given in frame ``frame_name``."""
        X_GF = self.plant.GetFrameByName(frame_name, self.instance).CalcPose(self.plant_context, self.grasp_frame)
        return X_GF @ np.asarray(p_FQ, dtype=float)

    def tips(self, joints):
        self.set(joints)
        return {finger: self.p_G(hand.FINGERTIP_FRAMES[finger]) for finger in hand.FINGERS}

    def query(self):
        return self.scene_graph.get_query_output_port().Eval(self.scene_context)

    def collisions(self, joints):
        """(name A, name B, depth) of every unfiltered penetrating pair, and the least signed distance."""
        self.set(joints)
        query = self.query()
        inspector = query.inspector()
        pairs = [(inspector.GetName(p.id_A), inspector.GetName(p.id_B), p.depth)
                 for p in query.ComputePointPairPenetration()]
        distances = [d.distance for d in query.ComputeSignedDistancePairwiseClosestPoints(0.2)]
        return pairs, min(distances)


@pytest.fixture(scope="module")
def scene():
    return HandScene()


def test_sdf_parses_with_eleven_actuators_and_the_agreed_names(scene):
    plant, instance = scene.plant, scene.instance
    assert plant.GetModelInstanceName(instance) == hand.MODEL_NAME
    assert plant.GetBodyByName(hand.PALM_BODY, instance).index() == plant.GetBodyByName("palm").index()
    assert plant.num_actuators() == 11
    assert set(hand.actuated_joint_names(plant, instance)) == set(hand.MOVING_JOINT_NAMES)
    assert plant.GetJointByName(hand.FIXED_JOINT, instance).type_name() == "weld"
    for frame in (hand.GRASP_FRAME, hand.MOUNT_FRAME, *hand.FINGERTIP_FRAMES.values()):
        assert plant.HasFrameNamed(frame, instance)
    assert len(hand.JOINT_NAMES) == 12 and len(set(hand.JOINT_NAMES)) == 12
    assert hand.JOINT_NAMES[:3] == hand.FINGER_JOINTS["finger_1"]
    assert hand.JOINT_NAMES[9:] == ("palm_finger_1_joint", "palm_finger_2_joint", "palm_finger_middle_joint")


def test_module_limits_and_efforts_agree_with_the_parsed_model(scene):
    plant, instance = scene.plant, scene.instance
    for i, name in enumerate(hand.MOVING_JOINT_NAMES):
        joint = plant.GetJointByName(name, instance)
        assert joint.position_lower_limits()[0] == pytest.approx(hand.LOWER_LIMITS[i])
        assert joint.position_upper_limits()[0] == pytest.approx(hand.UPPER_LIMITS[i])
        assert joint.velocity_upper_limits()[0] == pytest.approx(hand.VELOCITY_LIMITS[i])
    for index in plant.GetJointActuatorIndices(instance):
        actuator = plant.get_joint_actuator(index)
        expected = hand.EFFORT_LIMITS[hand.JOINT_NAMES.index(actuator.joint().name())]
        assert actuator.effort_limit() == pytest.approx(expected)
    # Grip force class: joint_1's cap gives 15-60 N at a 5-20 cm lever.
    joint_1_cap = hand.EFFORT_LIMITS[hand.JOINT_NAMES.index("finger_1_joint_1")]
    assert 15 * 0.05 <= joint_1_cap <= 60 * 0.2
    masses = sum(plant.get_body(b).default_mass() for b in plant.GetBodyIndices(instance))
    assert masses == pytest.approx(1.3 + 3 * 0.4)


def test_forward_kinematics_at_zero_matches_the_anchors(scene):
    scene.set(np.zeros(12))
    expected_bases = {"finger_1": (0.021, -0.036, 0.066), "finger_2": (0.021, 0.036, 0.066),
                      "finger_middle": (0.021, 0.0, -0.026)}
    for finger, p_expected in expected_bases.items():
        p = scene.p_G(hand.FINGER_LINKS[finger][0])
        np.testing.assert_allclose(p, p_expected, atol=0.003)
        tip = scene.p_G(hand.FINGERTIP_FRAMES[finger])
        assert tip[0] == pytest.approx(0.156, abs=0.003)
        assert tip[1] == pytest.approx(p_expected[1], abs=1e-5)  # the ROS rpy use 1.57, 3.1416
    # The grasp frame is 2 cm along the palm's +y... expressed as: its origin 0.02 m from the palm's.
    X_PG = scene.grasp_frame.CalcPoseInBodyFrame(scene.plant_context)
    np.testing.assert_allclose(X_PG.translation(), [0.02, 0.0, 0.0], atol=1e-9)
    # The mount frame's +z is the grasp frame's +x (the approach), on the approach axis.
    X_GM = scene.plant.GetFrameByName(hand.MOUNT_FRAME).CalcPose(scene.plant_context, scene.grasp_frame)
    np.testing.assert_allclose(X_GM.rotation().matrix()[:, 2], [1.0, 0.0, 0.0], atol=1e-4)
    np.testing.assert_allclose(X_GM.translation(), [-0.0624, 0.0, 0.02], atol=1e-4)


def test_documented_reach_span_and_opening_centre_match_the_model(scene):
    tips = scene.tips(hand.OPEN)
    for tip in tips.values():
        assert tip[0] == pytest.approx(hand.FINGERTIP_REACH, abs=0.001)
    scissor_mid = 0.5 * (tips["finger_1"] + tips["finger_2"])
    np.testing.assert_allclose(0.5 * (scissor_mid + tips["finger_middle"]), hand.OPENING_CENTER, atol=0.001)
    # SPAN: gap along z between the pad-face ends (distal box end, pad side +y of link_3).
    pad_end = (0.0225, 0.013, 0.0)
    gap = scene.p_G("finger_1_link_3", pad_end)[2] - scene.p_G("finger_middle_link_3", pad_end)[2]
    assert gap == pytest.approx(hand.SPAN, abs=0.001)
    assert 0.13 < hand.SPAN < 0.2


def test_closing_moves_the_fingertips_toward_each_other(scene):
    gaps = []
    for fraction in np.linspace(0.0, 1.0, 6):
        tips = scene.tips(hand.preshape(fraction))
        gaps.append(tips["finger_1"][2] - tips["finger_middle"][2])
        assert tips["finger_1"][2] == pytest.approx(tips["finger_2"][2], abs=1e-5)
    assert np.all(np.diff(gaps) < -0.005)
    closed = scene.tips(hand.CLOSED)
    # Fully closed, the fingers have passed each other (the thumb runs between the scissor fingers).
    assert closed["finger_1"][2] < closed["finger_middle"][2]
    assert closed["finger_1"][0] < hand.FINGERTIP_REACH - 0.05


def test_positive_scissor_spreads_finger_1_away_from_finger_2(scene):
    spread = hand.OPEN.copy()
    spread[9], spread[10] = 0.15, -0.15
    open_tips, spread_tips = scene.tips(hand.OPEN), scene.tips(spread)
    assert spread_tips["finger_1"][1] < open_tips["finger_1"][1] - 0.01
    assert spread_tips["finger_2"][1] > open_tips["finger_2"][1] + 0.01
    # Scissor command 0 is fully spread.
    assert hand.command_to_joints(0, 0, 0, 0)[9] == pytest.approx(hand.UPPER_LIMITS[9])


def test_every_configuration_the_module_produces_is_within_limits():
    assert np.all(hand.LOWER_LIMITS <= hand.UPPER_LIMITS)
    produced = [hand.OPEN, hand.HALF_CLOSED, hand.CLOSED]
    produced += [hand.preshape(f) for f in np.linspace(0.0, 1.0, 11)]
    rng = np.random.default_rng(7)
    produced += [hand.random_preshape(rng) for _ in range(200)]
    commands = np.arange(256.0)
    zeros = np.zeros_like(commands)
    produced += list(hand.command_to_joints(commands, zeros, zeros, zeros))
    produced += list(hand.command_to_joints(zeros, commands, 255 - commands, commands))
    produced += list(hand.command_to_joints(*np.random.default_rng(1).uniform(0, 255, size=(4, 500))))
    produced = np.array(produced)
    assert produced.shape[1] == 12
    assert hand.is_within_limits(produced)
    assert np.all(produced[:, 11] == 0.0)
    np.testing.assert_allclose(produced[:, 10], -produced[:, 9])


def test_command_joints_command_round_trip():
    commands = np.arange(256.0)
    fixed = np.full_like(commands, 128.0)
    for column in range(4):
        args = [fixed, fixed, fixed, fixed]
        args[column] = commands
        back = hand.joints_to_command(hand.command_to_joints(*args))
        np.testing.assert_allclose(back[:, column], commands, atol=1e-9)
        np.testing.assert_allclose(np.delete(back, column, axis=1), 128.0, atol=1e-9)
    for joints in (hand.OPEN, hand.HALF_CLOSED, hand.CLOSED):
        np.testing.assert_allclose(hand.command_to_joints(*hand.joints_to_command(joints)), joints, atol=1e-12)


def test_a_half_open_finger_with_joint_2_a_hair_above_zero_is_commanded_half_open():
    # A generated preshape: every joint_1 at ~0.3 rad, joint_2 a few mrad closed (network output noise).
    joints = hand.command_to_joints(30.0, 36.0, 24.0, hand.SCISSOR_BASIC)
    for finger in hand.FINGERS:
        joints[hand.JOINT_NAMES.index(hand.FINGER_JOINTS[finger][1])] = 0.004
    command = hand.joints_to_command(joints)
    np.testing.assert_allclose(command, [30.0, 36.0, 24.0, hand.SCISSOR_BASIC], atol=1e-9)
    # The free-motion joints of that command are the preshape but for the hair on joint_2.
    np.testing.assert_allclose(hand.command_to_joints(*command), joints, atol=0.005)
    # A finger whose joint_1 is nearly closed and joint_2 well on its way is on the second leg.
    curled = hand.command_to_joints(128.0, 200.0, 128.0, hand.SCISSOR_BASIC)
    curled[hand.JOINT_NAMES.index("finger_1_joint_1")] -= 0.01
    assert hand.joints_to_command(curled)[1] == pytest.approx(200.0, abs=1e-6)
    # The hand controller (AdaptiveHandController.preshape_state) starts it from this drive with an
    # offset of a few mrad to fade out, not the 0.9 rad of a joint_1 that the drive says is closed.
    offset = joints - hand.command_to_joints(*np.clip(command, 0.0, 255.0))
    assert np.abs(offset).max() < 0.005


def test_command_mapping_follows_the_public_coupling():
    j = hand.command_to_joints
    np.testing.assert_allclose(j(0, 0, 0, 0)[6:9], [hand.LOWER_LIMITS[6], 0.0, hand.UPPER_LIMITS[8]])
    at_140 = j(140, 140, 140, 0)
    assert at_140[0] == pytest.approx(hand.UPPER_LIMITS[0]) and at_140[1] == 0.0
    np.testing.assert_allclose(j(255, 0, 0, 0)[6:9], np.deg2rad([70.0, 90.0, -55.0]), atol=1e-3)
    commands = np.arange(256.0)
    fingers = hand.command_to_joints(commands, 0, 0, 0)[:, 6:9]
    assert np.all(np.diff(fingers[:, 0]) >= 0) and np.all(np.diff(fingers[:, 1]) >= 0)
    assert np.all(np.diff(fingers[:, 0]) + np.diff(fingers[:, 1]) > 0)  # strictly closing
    # Within a few degrees of the public joint-state publisher (its saturations clipped to limits).
    publisher_1 = np.clip(np.deg2rad(np.where(commands <= 140, 70 / 148 * commands, 70)), hand.LOWER_LIMITS[6], hand.UPPER_LIMITS[6])
    publisher_2 = np.deg2rad(np.clip(0.9 * (commands - 140), 0, 90))
    assert np.max(np.abs(fingers[:, 0] - publisher_1)) < np.deg2rad(5)
    assert np.max(np.abs(fingers[:, 1] - publisher_2)) < np.deg2rad(12)
    scissor = hand.command_to_joints(0, 0, 0, commands)[:, 9]
    publisher_s = np.clip(np.deg2rad(np.interp(commands, [15, 240], [11, -11])), hand.LOWER_LIMITS[9], hand.UPPER_LIMITS[9])
    assert np.max(np.abs(scissor - publisher_s)) < np.deg2rad(2)


def test_bad_inputs_raise_dexdrake_error():
    with pytest.raises(DexdrakeError, match="0..255"):
        hand.command_to_joints(300, 0, 0, 0)
    with pytest.raises(DexdrakeError, match="0..255"):
        hand.command_to_joints(0, -1, 0, 0)
    with pytest.raises(DexdrakeError, match="fraction"):
        hand.preshape(1.5)
    with pytest.raises(DexdrakeError, match="12"):
        hand.clip_to_limits(np.zeros(11))
    np.testing.assert_allclose(hand.clip_to_limits(np.full(12, 10.0)), hand.UPPER_LIMITS)


def test_no_self_collision_at_open_half_closed_and_closed(scene):
    for joints in (hand.OPEN, hand.HALF_CLOSED, hand.CLOSED):
        pairs, least_distance = scene.collisions(joints)
        assert pairs == []
        assert least_distance > 0.002


def test_no_self_collision_for_random_preshapes(scene):
    rng = np.random.default_rng(3)
    for _ in range(25):
        pairs, least_distance = scene.collisions(hand.random_preshape(rng))
        assert pairs == [] and least_distance > 0.002


def test_collision_filters_spare_only_contacts_between_fingers(scene):
    inspector = scene.query().inspector()
    plant = scene.plant

    def geometries(body_name):
        return plant.GetCollisionGeometriesForBody(plant.GetBodyByName(body_name, scene.instance))

    palm, = geometries("palm")
    for finger in hand.FINGERS:
        for link in hand.FINGER_LINKS[finger]:
            for geometry in geometries(link):
                assert inspector.CollisionFiltered(palm, geometry)
        own = [g for link in hand.FINGER_LINKS[finger] for g in geometries(link)]
        assert all(inspector.CollisionFiltered(a, b) for a in own for b in own if a != b)
    # A scissor finger's distal link still collides with the thumb's (the test fails if the SDF
    # filtered every pair inside the hand).
    for a in geometries("finger_1_link_3"):
        for b in geometries("finger_middle_link_3") + geometries("finger_2_link_2"):
            assert not inspector.CollisionFiltered(a, b)
    # The fingers collide with the world: pad friction mu = 1.2 on every hand geometry, which Drake's
    # combination rule 2ab / (a + b) makes about 1.0 against an object's default 0.9 / 0.8.
    from dexdrake.objects.model import DEFAULT_MU_DYNAMIC, DEFAULT_MU_STATIC

    for body in ["palm"] + [link for links in hand.FINGER_LINKS.values() for link in links]:
        for geometry in geometries(body):
            friction = inspector.GetProximityProperties(geometry).GetProperty("material", "coulomb_friction")
            for pad, other in ((friction.static_friction(), DEFAULT_MU_STATIC),
                               (friction.dynamic_friction(), DEFAULT_MU_DYNAMIC)):
                assert 2 * pad * other / (pad + other) == pytest.approx(hand.DATASHEET_PAD_FRICTION, abs=0.05)


def test_fingertip_stroke_and_the_datasheet_maps(scene):
    """FINGERTIP_STROKE is the fingertip's path over the full stroke (forward kinematics); the force
    and speed maps hit the datasheet's ends."""
    plant, instance, context = scene.plant, scene.instance, scene.plant_context
    tip = plant.GetFrameByName(hand.FINGERTIP_FRAMES["finger_1"], instance)
    G = plant.GetFrameByName(hand.GRASP_FRAME, instance)
    points = []
    for count in np.arange(256.0):
        hand.set_joint_positions(plant, context, instance, hand.command_to_joints(count, count, count, hand.SCISSOR_BASIC))
        points.append(tip.CalcPose(context, G).translation())
    stroke = np.linalg.norm(np.diff(points, axis=0), axis=1).sum()
    assert stroke == pytest.approx(hand.FINGERTIP_STROKE, abs=1e-3)
    assert hand.force_fraction(0) == pytest.approx(15.0 / 60.0)
    assert hand.force_fraction(255) == pytest.approx(1.0)
    assert hand.closing_rate(255) * hand.FINGERTIP_STROKE / 255 == pytest.approx(0.110)
    assert hand.closing_rate(0) * hand.FINGERTIP_STROKE / 255 == pytest.approx(0.022)


def test_plant_order_helpers_round_trip(scene):
    plant, instance = scene.plant, scene.instance
    rng = np.random.default_rng(5)
    joints = hand.random_preshape(rng)
    q = hand.joints_to_plant_positions(plant, instance, joints, q=plant.GetPositions(scene.plant_context))
    plant.SetPositions(scene.plant_context, q)
    np.testing.assert_allclose(hand.get_joint_positions(plant, scene.plant_context, instance), joints)
    np.testing.assert_allclose(hand.plant_positions_to_joints(plant, instance, q), joints)
    indices = hand.moving_joint_position_indices(plant, instance)
    assert len(set(indices.tolist())) == 11
    names = hand.actuated_joint_names(plant, instance)
    ordered = hand.joints_to_actuator_order(plant, instance, joints)
    np.testing.assert_allclose(ordered, [joints[hand.JOINT_NAMES.index(n)] for n in names])
    with pytest.raises(DexdrakeError):
        hand.set_joint_positions(plant, scene.plant_context, instance, np.zeros(11))


def test_pd_closing_holds_a_box_against_gravity_along_the_fingers_line():
    """Physics sanity of the efforts, damping, friction and collision geometry (SAP, dt 2 ms): the
    hand, welded, closes on a free 6 cm, 0.2 kg box with gravity along grasp -y (parallel to the
    pads, so only friction holds it): the box slips less than 5 mm along gravity. The two scissor
    fingers out-push the thumb, so the box settles toward the thumb and the palm by a couple of cm."""
    from pydrake.geometry import AddContactMaterial, Box, ProximityProperties
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    config = MultibodyPlantConfig(time_step=2e-3, discrete_contact_approximation="sap")
    plant, _ = AddMultibodyPlant(config, builder)
    instance = hand.add_hand(plant)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(hand.GRASP_FRAME, instance), RigidTransform())
    size = 0.06
    box = plant.AddRigidBody("box", plant.AddModelInstance("object"), SpatialInertia.SolidBoxWithMass(0.2, size, size, size))
    properties = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(1.0, 1.0), properties=properties)
    plant.RegisterCollisionGeometry(box, RigidTransform(), Box(size, size, size), "box", properties)
    plant.mutable_gravity_field().set_gravity_vector([0.0, -9.81, 0.0])
    hand.set_pd_gains(plant, instance, proportional=20.0, derivative=0.5)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    desired = np.concatenate([hand.joints_to_actuator_order(plant, instance, hand.CLOSED), np.zeros(11)])
    plant.get_desired_state_input_port(instance).FixValue(plant_context, desired)
    hand.set_joint_positions(plant, plant_context, instance, hand.OPEN)
    p_W_start = np.array([0.11, 0.0, 0.02])
    plant.SetFreeBodyPose(plant_context, box, RigidTransform(p_W_start))
    Simulator(diagram, context).AdvanceTo(1.0)
    p_W_end = plant.EvalBodyPoseInWorld(plant_context, box).translation()
    assert abs(p_W_end[1] - p_W_start[1]) < 0.005
    assert np.linalg.norm(p_W_end - p_W_start) < 0.03
    joints = hand.get_joint_positions(plant, plant_context, instance)
    # The box blocks the proximal phalanges well short of CLOSED.
    assert np.all(joints[[0, 3, 6]] < hand.CLOSED[[0, 3, 6]] - 0.5)
