"""The iiwa 14 model, its hand mount and the table: kinematics, limits, collisions, reach."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.geometry import Box
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.solvers import Solve
from pydrake.systems.framework import DiagramBuilder

from dexdrake import arm, hand
from dexdrake.errors import DexdrakeError
from dexdrake.paths import register_package




class Station:
    """A finalized plant + scene graph with the arm and hand (and, optionally, the table)."""

    def __init__(self, with_table: bool = False):
        builder = DiagramBuilder()
        self.plant, self.scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
        self.iiwa, self.hand = arm.add_arm_and_hand(self.plant)
        if with_table:
            self.table = arm.add_table(self.plant)
        self.plant.Finalize()
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = self.plant.GetMyMutableContextFromRoot(self.context)

    def set_arm(self, q_arm):
        self.plant.SetPositions(self.plant_context, self.iiwa, np.asarray(q_arm, dtype=float))

    def query(self):
        return self.scene_graph.get_query_output_port().Eval(
            self.scene_graph.GetMyContextFromRoot(self.context)
        )

    def body_name(self, geometry_id) -> str:
        frame_id = self.query().inspector().GetFrameId(geometry_id)
        body = self.plant.GetBodyFromFrameId(frame_id)
        return f"{self.plant.GetModelInstanceName(body.model_instance())}::{body.name()}"

    def penetrating_body_pairs(self) -> dict[tuple[str, str], float]:
        """Body pairs whose collision geometries touch or overlap, with the most negative distance (m)."""
        pairs: dict[tuple[str, str], float] = {}
        for result in self.query().ComputeSignedDistancePairwiseClosestPoints(max_distance=0.0):
            key = tuple(sorted((self.body_name(result.id_A), self.body_name(result.id_B))))
            pairs[key] = min(result.distance, pairs.get(key, np.inf))
        return pairs


@pytest.fixture(scope="module")
def station():
    return Station()


def test_arm_alone_matches_the_facts():
    plant = MultibodyPlant(time_step=0.0)
    parser = Parser(plant)
    register_package(parser)
    (iiwa,) = parser.AddModels(url=arm.IIWA_MODEL_URI)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(arm.BASE_LINK, iiwa))
    plant.Finalize()
    assert plant.GetModelInstanceName(iiwa) == arm.IIWA_MODEL_NAME
    assert plant.num_positions() == plant.num_actuators() == arm.NUM_JOINTS == 7
    assert [plant.get_joint(index).name() for index in plant.GetJointIndices(iiwa)
            if plant.get_joint(index).num_positions() == 1] == list(arm.JOINT_NAMES)
    np.testing.assert_allclose(plant.GetPositionLowerLimits(), arm.POSITION_LOWER_LIMITS)
    np.testing.assert_allclose(plant.GetPositionUpperLimits(), arm.POSITION_UPPER_LIMITS)
    np.testing.assert_allclose(plant.GetVelocityUpperLimits(), arm.VELOCITY_LIMITS)
    np.testing.assert_allclose(plant.GetVelocityLowerLimits(), -arm.VELOCITY_LIMITS)
    np.testing.assert_allclose(plant.GetEffortUpperLimits(), arm.EFFORT_LIMITS)
    np.testing.assert_allclose(np.degrees(arm.POSITION_UPPER_LIMITS), [170, 120, 170, 120, 170, 120, 175])
    for name in arm.JOINT_NAMES:
        assert plant.GetJointByName(name).default_damping_vector()[0] > 0
    masses = [plant.GetBodyByName(f"iiwa_link_{i}").default_mass() for i in range(8)]
    np.testing.assert_allclose(masses, [5, 5.76, 6.35, 3.5, 3.5, 3.5, 1.8, 1.2])

    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.zeros(7))
    flange = plant.GetFrameByName(arm.FLANGE_FRAME)
    X_BaseFlange = flange.CalcPose(context, plant.GetFrameByName(arm.BASE_LINK))
    # Straight up: the flange lies on the base z axis, 1.306 m up, its axes aligned with the base's.
    np.testing.assert_allclose(X_BaseFlange.translation(), [0, 0, arm.BASE_TO_FLANGE_STRAIGHT], atol=1e-12)
    assert arm.BASE_TO_FLANGE_STRAIGHT == pytest.approx(1.306)
    # The flange is 0.045 m along link 7's z axis.
    X_L7Flange = flange.CalcPose(context, plant.GetFrameByName("iiwa_link_7"))
    np.testing.assert_allclose(X_L7Flange.GetAsMatrix4(), RigidTransform([0, 0, 0.045]).GetAsMatrix4(),
                               atol=1e-12)


def test_arm_and_hand_parse_into_one_plant(station):
    plant = station.plant
    assert plant.num_actuated_dofs(station.iiwa) == 7
    assert plant.num_actuated_dofs(station.hand) == 11
    assert plant.num_actuators() == 18
    assert plant.num_positions() == 18  # both welded: no floating base
    # The default configuration: arm at HOME, hand open.
    default_context = plant.CreateDefaultContext()
    np.testing.assert_allclose(plant.GetPositions(default_context, station.iiwa), arm.HOME)
    for name, value in zip(hand.JOINT_NAMES, hand.OPEN):
        joint = plant.GetJointByName(name, station.hand)
        if joint.num_positions() == 1:
            assert joint.GetOnePosition(default_context) == pytest.approx(value)


def test_hand_mount_transform(station):
    plant, context = station.plant, station.plant_context
    flange = plant.GetFrameByName(arm.FLANGE_FRAME, station.iiwa)
    X_FP = plant.GetFrameByName(hand.PALM_BODY, station.hand).CalcPose(context, flange)
    X_FP_expected = RigidTransform(RollPitchYaw(arm.FLANGE_PALM_RPY), [0, 0, arm.FLANGE_TO_PALM_ORIGIN])
    np.testing.assert_allclose(X_FP.GetAsMatrix4(), X_FP_expected.GetAsMatrix4(), atol=1e-12)

    X_FG = plant.GetFrameByName(hand.GRASP_FRAME, station.hand).CalcPose(context, flange)
    # The grasp frame's +x (approach) is the flange's +z; G's origin is on the palm midplane.
    np.testing.assert_allclose(X_FG.rotation().matrix(), [[0, 0, -1], [0, 1, 0], [1, 0, 0]], atol=1e-4)
    np.testing.assert_allclose(X_FG.translation(), [0.02, 0, arm.FLANGE_TO_PALM_ORIGIN], atol=1e-9)

    # The palm's back face lies on the flange plane, the palm box in front of it (flange +z).
    inspector = station.query().inspector()
    palm_body = plant.GetBodyByName(hand.PALM_BODY, station.hand)
    (palm_box,) = [
        geometry_id
        for geometry_id in plant.GetCollisionGeometriesForBody(palm_body)
        if isinstance(inspector.GetShape(geometry_id), Box)
    ]
    shape = inspector.GetShape(palm_box)
    X_PBox = inspector.GetPoseInFrame(palm_box)
    half = np.array([shape.width(), shape.depth(), shape.height()]) / 2
    corners_Box = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    corners_F = (X_FP @ X_PBox).multiply(corners_Box.T).T
    assert corners_F[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    assert corners_F[:, 2].max() == pytest.approx(0.105, abs=1e-3)
    # Centred on the flange axis.
    np.testing.assert_allclose(corners_F[:, :2].mean(axis=0), [0, 0], atol=1e-9)
    # The same as the hand's own mount frame M welded with the identity (its rpy is rounded to 1e-4).
    X_FM = plant.GetFrameByName(hand.MOUNT_FRAME, station.hand).CalcPose(context, flange)
    np.testing.assert_allclose(X_FM.GetAsMatrix4(), np.eye(4), atol=1e-4)


def test_collision_filters(station):
    inspector = station.query().inspector()
    plant = station.plant

    def geometry(link):
        (geometry_id,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName(link, station.iiwa))
        return geometry_id

    for i in range(7):
        assert inspector.CollisionFiltered(geometry(f"iiwa_link_{i}"), geometry(f"iiwa_link_{i + 1}"))
    assert inspector.CollisionFiltered(geometry("iiwa_link_5"), geometry("iiwa_link_7"))
    # Non-adjacent links outside the 5-7 group do collide.
    assert not inspector.CollisionFiltered(geometry("iiwa_link_3"), geometry("iiwa_link_5"))
    assert not inspector.CollisionFiltered(geometry("iiwa_link_0"), geometry("iiwa_link_7"))
    # The hand against the arm: only the flange link (welded to the palm) is filtered.
    (palm,) = [g for g in plant.GetCollisionGeometriesForBody(plant.GetBodyByName("palm", station.hand))]
    assert inspector.CollisionFiltered(geometry("iiwa_link_7"), palm)
    assert not inspector.CollisionFiltered(geometry("iiwa_link_5"), palm)


def test_no_collision_at_home_with_the_hand_open():
    """Arm, open hand and the table at its default place: no pair of bodies touches."""
    station = Station(with_table=True)
    station.set_arm(arm.HOME)
    hand.set_joint_positions(station.plant, station.plant_context, station.hand, hand.OPEN)
    assert station.penetrating_body_pairs() == {}
    assert not station.query().HasCollisions()
    # The fingertips clear the table top (T) by more than 5 cm.
    X_WT = station.plant.GetFrameByName(arm.TABLE_TOP_FRAME).CalcPoseInWorld(station.plant_context)
    for frame in hand.FINGERTIP_FRAMES.values():
        p_WTip = station.plant.GetFrameByName(frame, station.hand).CalcPoseInWorld(station.plant_context)
        assert (X_WT.inverse() @ p_WTip).translation()[2] > 0.05


def test_home_is_clear_of_the_table_and_the_objects_in_every_shipped_scenario():
    """HOME is the model's default pose: in every scenario's station (the table top at the base's height,
    the objects at their initial poses) the arm and the open hand keep >= 2 cm from everything else and
    the fingertips are >= 15 cm above the table top."""
    from pydrake.geometry import HalfSpace, Role

    from dexdrake.paths import scenarios_dir
    from dexdrake.scenario import HAND_MODEL_NAME, LoadScenario, scenario_names
    from dexdrake.station import MakeStation

    checked = 0
    for path in sorted(scenarios_dir().glob("*.yaml")):
        for name in scenario_names(path) or [None]:
            scenario = LoadScenario(filename=path, scenario_name=name)
            scenario.cameras = {}  # no renderer: only the geometry matters here
            station = MakeStation(scenario)
            plant, diagram = station.plant, station.diagram
            context = diagram.CreateDefaultContext()
            plant_context = plant.GetMyMutableContextFromRoot(context)
            iiwa = plant.GetModelInstanceByName(arm.IIWA_MODEL_NAME)
            hand_instance = plant.GetModelInstanceByName(HAND_MODEL_NAME)
            plant.SetPositions(plant_context, iiwa, arm.HOME)
            hand.set_joint_positions(plant, plant_context, hand_instance, hand.OPEN)
            scene_graph = diagram.GetSubsystemByName("scene_graph")
            query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
            robot = {*plant.GetBodyIndices(iiwa), *plant.GetBodyIndices(hand_instance)}

            inspector = query.inspector()

            def body(geometry_id):
                return plant.GetBodyFromFrameId(inspector.GetFrameId(geometry_id))

            # Pair by pair: signed distance to the table's half-space is defined for spheres only (the
            # fingertip check below covers the table's height).
            geometries = [g for g in inspector.GetAllGeometryIds(Role.kProximity)
                          if not isinstance(inspector.GetShape(g), HalfSpace)]
            mine = [g for g in geometries if body(g).index() in robot]
            others = [g for g in geometries if body(g).index() not in robot]
            for id_robot in mine:
                for id_other in others:
                    distance = query.ComputeSignedDistancePairClosestPoints(id_robot, id_other).distance
                    assert distance >= 0.02, (f"{path.name} {name}: {body(id_robot).name()} and {body(id_other).name()} "
                                              f"are {100 * distance:.1f} cm apart at HOME")
            X_WT = plant.GetFrameByName(arm.TABLE_TOP_FRAME).CalcPoseInWorld(plant_context)
            for frame in hand.FINGERTIP_FRAMES.values():
                p_WTip = plant.GetFrameByName(frame, hand_instance).CalcPoseInWorld(plant_context)
                assert (X_WT.inverse() @ p_WTip).translation()[2] > 0.15, (path.name, name, frame)
            checked += 1
    assert checked >= 25


@pytest.mark.parametrize(
    "q_arm, pair",
    [
        # The palm folded back onto link 5 (hand against arm).
        ([-2.59, -1.36, 0.89, -1.25, -0.75, -2.06, 2.52], ("iiwa14::iiwa_link_5", "robotiq_3f::palm")),
        # Link 5 swung down onto the base (arm against itself).
        ([2.67, -1.97, -2.57, -1.98, 0.98, -1.17, 0.47], ("iiwa14::iiwa_link_0", "iiwa14::iiwa_link_5")),
    ],
)
def test_the_collision_check_sees_self_collisions(station, q_arm, pair):
    """Negative controls for the home-configuration check: folded configurations do collide."""
    station.set_arm(q_arm)
    try:
        pairs = station.penetrating_body_pairs()
    finally:
        station.set_arm(arm.HOME)
    assert pair in pairs, pairs
    assert pairs[pair] < 0


def test_flange_reaches_the_table_in_front_of_the_base():
    station = Station(with_table=True)
    plant = station.plant
    flange = plant.GetFrameByName(arm.FLANGE_FRAME, station.iiwa)
    table_top = plant.GetFrameByName(arm.TABLE_TOP_FRAME, station.table)
    p_WT = table_top.CalcPoseInWorld(station.plant_context).translation()
    np.testing.assert_allclose(p_WT, arm.TABLE_TOP_POSITION)
    # 0.6 m in front of the base (+x), at table height.
    p_W_target = np.array([0.6, 0.0, p_WT[2]])

    ik = InverseKinematics(plant, station.plant_context, with_joint_limits=True)
    ik.AddPositionConstraint(flange, np.zeros(3), plant.world_frame(), p_W_target, p_W_target)
    q = ik.q()
    # Hold the hand's 11 joints at their defaults (open); the arm starts from HOME.
    default_positions = plant.GetPositions(plant.CreateDefaultContext())
    hand_indices = [
        plant.GetJointByName(name, station.hand).position_start()
        for name in hand.JOINT_NAMES
        if plant.GetJointByName(name, station.hand).num_positions() == 1
    ]
    hand_open = default_positions[hand_indices]
    ik.prog().AddBoundingBoxConstraint(hand_open, hand_open, q[hand_indices])
    arm_indices = [plant.GetJointByName(name, station.iiwa).position_start() for name in arm.JOINT_NAMES]
    result = Solve(ik.prog(), default_positions)
    assert result.is_success(), result.get_solver_id().name()

    q_solution = result.GetSolution(q)
    q_arm = q_solution[arm_indices]
    assert np.all(q_arm >= arm.POSITION_LOWER_LIMITS - 1e-6)
    assert np.all(q_arm <= arm.POSITION_UPPER_LIMITS + 1e-6)
    plant.SetPositions(station.plant_context, q_solution)
    p_W_flange = flange.CalcPoseInWorld(station.plant_context).translation()
    assert np.linalg.norm(p_W_flange - p_W_target) < 1e-3


def test_table_top_surface_is_z_zero_of_its_frame():
    plant = MultibodyPlant(time_step=0.0)
    table = arm.add_table(plant, p_WT=[0.3, -0.2, 0.05])
    plant.Finalize()
    context = plant.CreateDefaultContext()
    X_WT = plant.GetFrameByName(arm.TABLE_TOP_FRAME, table).CalcPoseInWorld(context)
    np.testing.assert_allclose(X_WT.translation(), [0.3, -0.2, 0.05])
    assert plant.num_positions() == 0  # welded to the world

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    table = arm.add_table(plant)
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    top_z, extents = [], None
    body = plant.GetBodyByName("table_link", table)
    X_BT = plant.GetFrameByName(arm.TABLE_TOP_FRAME, table).GetFixedPoseInBodyFrame()
    for geometry_id in plant.GetCollisionGeometriesForBody(body):
        shape = inspector.GetShape(geometry_id)
        X_TGeometry = X_BT.inverse() @ inspector.GetPoseInFrame(geometry_id)
        top_z.append(X_TGeometry.translation()[2] + shape.height() / 2)
        if inspector.GetName(geometry_id).endswith("top"):
            extents = sorted([shape.width(), shape.depth()])
        friction = inspector.GetProximityProperties(geometry_id).GetProperty("material", "coulomb_friction")
        assert friction.static_friction() >= friction.dynamic_friction() > 0.5
    assert max(top_z) == pytest.approx(0.0, abs=1e-12)
    assert extents == pytest.approx([0.8, 1.2])
    with pytest.raises(DexdrakeError, match="p_WT"):
        arm.add_table(MultibodyPlant(time_step=0.0), p_WT=[0.0, np.nan, 0.0])


def test_add_arm_and_hand_rejects_bad_plants():
    plant = MultibodyPlant(time_step=0.0)
    arm.add_arm_and_hand(plant)
    with pytest.raises(DexdrakeError, match="already has a model named 'iiwa14'"):
        arm.add_arm_and_hand(plant)
    plant.Finalize()
    with pytest.raises(DexdrakeError, match="finalized"):
        arm.add_arm_and_hand(plant)
    with pytest.raises(DexdrakeError, match="another plant"):
        arm.add_arm_and_hand(MultibodyPlant(time_step=0.0), Parser(MultibodyPlant(time_step=0.0)))
