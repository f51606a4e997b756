"""The station: exported ports, the iiwa holding position, the Robotiq 3F driver, the camera."""

import numpy as np
import pytest

from dexdrake.scenario import LoadScenario, default_scenario_file
from dexdrake.systems.robotiq_3f_driver import (
    AT_REQUEST,
    CONTACT_CLOSING,
    COMMAND_SIZE,
    MOVING,
    STATUS_INDEX,
    STATUS_SIZE,
    Robotiq3FDriver,
    Robotiq3FSimInterface,
    actuator_positions,
    make_command,
)


@pytest.fixture(scope="module")
def default_scenario():
    return LoadScenario(filename=default_scenario_file(), scenario_name="Default")


def _station(scenario, **kwargs):
    """The station Diagram of ``scenario`` (MakeStation's ``diagram``)."""
    from dexdrake.station import MakeStation

    return MakeStation(scenario, **kwargs).diagram


def _fixed_context(station, hand_command):
    context = station.CreateDefaultContext()
    q0 = station.GetOutputPort("iiwa.position_measured").Eval(context).copy()
    station.GetInputPort("iiwa.position").FixValue(context, q0)
    station.GetInputPort("hand.command").FixValue(context, hand_command)
    return context, q0


def test_exported_port_names(default_scenario):
    station = _station(default_scenario)
    inputs = {station.get_input_port(i).get_name() for i in range(station.num_input_ports())}
    outputs = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
    assert inputs == {"iiwa.position", "hand.command"}
    assert {
        "iiwa.position_measured", "iiwa.velocity_estimated", "iiwa.state_estimated", "iiwa.position_commanded",
        "iiwa.torque_measured", "iiwa.torque_external", "hand.state",
        "camera0.rgb_image", "camera0.depth_image", "camera0.label_image",
        "body_poses", "query_object",
    } <= outputs
    assert station.GetInputPort("hand.command").size() == COMMAND_SIZE
    assert station.GetOutputPort("hand.state").size() == STATUS_SIZE


def test_make_station_returns_a_typed_station_and_hangs_nothing_on_the_diagram(default_scenario):
    import dataclasses
    import typing

    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.systems.framework import Diagram

    from dexdrake.hardware.interface import HardwareLinks
    from dexdrake.station import MakeStation, Station

    station = MakeStation(default_scenario)
    assert isinstance(station, Station) and station.hardware is None
    hints = typing.get_type_hints(Station, localns=locals())
    for field in dataclasses.fields(Station):
        if field.name != "objects":
            assert isinstance(getattr(station, field.name), hints[field.name]), field.name
    assert station.plant is station.diagram.GetSubsystemByName("plant")
    assert [item.name for item in station.objects] == ["tomato_soup_can"] and station.target is station.objects[0]
    # No Python attribute on the pydrake Diagram: what the systems need kept alive is a subsystem.
    assert not [name for name in vars(station.diagram) if not name.startswith("_pydrake_internal")]
    from pydrake.manipulation import IiwaDriver

    (iiwa_name,) = [name for name, driver in default_scenario.model_drivers.items() if isinstance(driver, IiwaDriver)]
    assert station.diagram.HasSubsystemNamed(f"{iiwa_name}.controller_plant")


def test_the_station_diagram_alone_outlives_the_station_object(default_scenario):
    """Only the Diagram kept (the iiwa driver's controller plant lives inside it): it still simulates."""
    import gc

    from pydrake.systems.analysis import Simulator

    from dexdrake.station import MakeStation

    diagram = MakeStation(default_scenario).diagram
    gc.collect()
    context, q0 = _fixed_context(diagram, make_command(0))
    Simulator(diagram, context).AdvanceTo(0.2)
    assert np.max(np.abs(diagram.GetOutputPort("iiwa.position_measured").Eval(context) - q0)) < 2e-3


def test_iiwa_holds_its_position(default_scenario):
    from pydrake.systems.analysis import Simulator

    station = _station(default_scenario)
    context, q0 = _fixed_context(station, make_command(0))
    Simulator(station, context).AdvanceTo(0.5)
    q = station.GetOutputPort("iiwa.position_measured").Eval(context)
    v = station.GetOutputPort("iiwa.velocity_estimated").Eval(context)
    assert np.max(np.abs(q - q0)) < 2e-3
    assert np.max(np.abs(v)) < 0.05


def test_hand_closes_on_command_and_reports_motion_complete(default_scenario):
    from pydrake.systems.analysis import Simulator

    station = _station(default_scenario)
    context, _ = _fixed_context(station, make_command(0))
    simulator = Simulator(station, context)
    simulator.AdvanceTo(0.3)
    status = station.GetOutputPort("hand.state").Eval(context)
    assert status[STATUS_INDEX["gSTA"]] == AT_REQUEST  # open, as requested
    assert status[STATUS_INDEX["gPOA"]] < 10

    station.GetInputPort("hand.command").FixValue(context, make_command(255))
    simulator.AdvanceTo(0.4)
    status = station.GetOutputPort("hand.state").Eval(context)
    assert status[STATUS_INDEX["gSTA"]] == MOVING
    assert status[STATUS_INDEX["gPRA"]] == 255
    simulator.AdvanceTo(2.8)
    status = station.GetOutputPort("hand.state").Eval(context)
    assert status[STATUS_INDEX["gSTA"]] == AT_REQUEST
    for finger in "ABC":
        assert status[STATUS_INDEX[f"gDT{finger}"]] == AT_REQUEST
        assert status[STATUS_INDEX[f"gPO{finger}"]] >= 250
    plant = station.GetSubsystemByName("plant")
    plant_context = plant.GetMyContextFromRoot(context)
    for finger in ("finger_1", "finger_2", "finger_middle"):  # the joints really closed
        assert plant.GetJointByName(f"{finger}_joint_1").get_angle(plant_context) > 1.1
        assert plant.GetJointByName(f"{finger}_joint_2").get_angle(plant_context) > 1.3


def test_status_reports_contact_while_closing_for_a_blocked_finger():
    """Fixed inputs: finger A requested closed but stopped half way with zero speed -> gDTA = 2."""
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.parsing import Parser

    from dexdrake import hand
    from dexdrake.paths import register_package

    plant = MultibodyPlant(0.002)
    parser = Parser(plant)
    register_package(parser)
    (instance,) = parser.AddModels(url=hand.MODEL_URI)
    plant.Finalize()
    config = Robotiq3FDriver()
    interface = Robotiq3FSimInterface(plant, instance, config, initial_joints=hand.OPEN)
    context = interface.CreateDefaultContext()
    q_joints = hand.command_to_joints(100, 255, 255, hand.SCISSOR_BASIC)  # A stopped at 100, B, C closed
    x = np.zeros(plant.num_positions() + plant.num_velocities())
    for i, name in enumerate(hand.JOINT_NAMES):
        joint = plant.GetJointByName(name)
        if joint.num_positions() == 1:
            x[joint.position_start()] = q_joints[i]
    interface.GetInputPort("command").FixValue(context, make_command(255))
    interface.GetInputPort("hand_state").FixValue(context, x)
    interface.GetInputPort("controller_desired_state").FixValue(context, np.zeros(2 * plant.num_actuators()))
    # The command changed at t = 0: the driver has not seen it yet, so the fingers count as moving.
    status = interface.GetOutputPort("status").Eval(context)
    assert status[STATUS_INDEX["gDTA"]] == MOVING
    # After the driver's update and the settle time, A is blocked, B and C are at their request.
    from pydrake.systems.analysis import Simulator

    Simulator(interface, context).AdvanceTo(0.2)
    status = interface.GetOutputPort("status").Eval(context)
    assert status[STATUS_INDEX["gDTA"]] == CONTACT_CLOSING
    assert status[STATUS_INDEX["gDTB"]] == AT_REQUEST and status[STATUS_INDEX["gDTC"]] == AT_REQUEST
    assert status[STATUS_INDEX["gSTA"]] == 1  # one or two fingers stopped early
    assert abs(status[STATUS_INDEX["gPOA"]] - 100) <= 1
    assert status[STATUS_INDEX["gPRA"]] == 255


def test_actuator_positions_invert_the_contact_free_path():
    from dexdrake import hand

    for command in (0, 50, 140, 200, 255):
        q = hand.command_to_joints(command, command, command, hand.SCISSOR_BASIC)
        assert np.allclose(actuator_positions(q)[:3], command, atol=1e-6)


def test_camera_sees_the_object(default_scenario):
    from dexdrake.station import MakeStation

    made = MakeStation(default_scenario)
    station = made.diagram
    context, _ = _fixed_context(station, make_command(0))
    plant = made.plant
    target = made.target
    body = plant.GetBodyByName(target.body_name, plant.GetModelInstanceByName(target.model_name))
    label = np.asarray(station.GetOutputPort("camera0.label_image").Eval(context).data)[..., 0]
    depth = np.asarray(station.GetOutputPort("camera0.depth_image").Eval(context).data)[..., 0]
    mask = label == int(body.index())
    assert mask.sum() > 200  # the can covers a few hundred pixels
    X_WC = station.GetOutputPort("camera0.X_WC").Eval(context)
    distance = np.linalg.norm(target.X_WO[:3, 3] - X_WC.translation())
    assert np.all(np.abs(depth[mask] - distance) < 0.15)  # depth along the optical axis, near the object
    assert np.isfinite(depth).mean() > 0.5


def test_a_finger_counts_as_moving_by_its_actuator_not_by_trembling_joints():
    """The status reads the actuator's rate (counts/s): a finger closing on the contact-free path at 30
    counts/s moves at 30; its distal joint trembling alone (0.5 rad/s) does not move the actuator, so the
    hand can report a finger stopped on an object that rolls in the grip (the drill of the task table)."""
    from dexdrake import hand
    from dexdrake.systems.robotiq_3f_driver import actuator_rates

    step = 1e-3
    q0 = hand.command_to_joints(100.0, 0.0, 0.0, 0.0)
    q1 = hand.command_to_joints(100.0 + 30.0 * step, 0.0, 0.0, 0.0)
    rates = actuator_rates(q0, (q1 - q0) / step)
    np.testing.assert_allclose(rates, [30.0, 0.0, 0.0, 0.0], atol=1e-6)
    trembling = np.zeros(hand.NUM_JOINTS)
    trembling[hand.JOINT_NAMES.index(hand.FINGER_JOINTS["finger_middle"][2])] = 0.5
    np.testing.assert_allclose(actuator_rates(q0, trembling), 0.0, atol=1e-9)


def _lowest_point_above_table(station, context, name: str) -> float:
    """Height (m) of the lowest point of object ``name``'s surface above the table top (world z = 0)."""
    from dexdrake.objects import get_object

    plant = station.GetSubsystemByName("plant")
    plant_context = plant.GetMyContextFromRoot(context)
    body = plant.GetBodyByName(get_object(name).body_name, plant.GetModelInstanceByName(name))
    X_WO = plant.EvalBodyPoseInWorld(plant_context, body).GetAsMatrix4()
    vertices_O = get_object(name).surface_mesh().vertices
    return float((vertices_O @ X_WO[2, :3] + X_WO[2, 3]).min())


@pytest.mark.parametrize("resting_pose", [0, 2])
def test_a_box_rests_on_the_station_table_without_sinking(default_scenario, resting_pose):
    """Box-box point contact is one point pair: the sugar box sank 9 mm into the table's box top. The
    station's table carries an anchored half-space on its top, as the lift trial's table is."""
    import copy

    from pydrake.systems.analysis import Simulator

    from dexdrake.scenario import SceneObject

    scenario = copy.deepcopy(default_scenario)
    resting = SceneObject(name="sugar_box", resting_pose=resting_pose, target=True)
    resting.pose.translation = [-0.05, 0.0, 0.0]
    scenario.objects = [resting]
    station = _station(scenario)
    context, _ = _fixed_context(station, make_command(0))
    assert abs(_lowest_point_above_table(station, context, "sugar_box")) < 2e-3
    Simulator(station, context).AdvanceTo(1.0)
    assert _lowest_point_above_table(station, context, "sugar_box") > -1.5e-3
