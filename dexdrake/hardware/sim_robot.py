"""The simulated station as the robot (`dexdrake sim-hardware`): it speaks what the real robot speaks.

Drake's examples/hardware_sim pattern: the same scenario builds the simulation, and the simulation
talks LCM so that a separate controller process (`dexdrake run --hardware`) drives it like a robot:

- iiwa: ``IIWA_COMMAND`` -> Drake's ``IiwaCommandReceiver`` (it holds the measured position until the
  first command) -> the station's ``iiwa.position``; the station's iiwa outputs -> ``IiwaStatusSender``
  -> ``IIWA_STATUS`` every ``lcm_status_period`` (5 ms), on the driver's ``lcm_bus``.
- Robotiq 3F: a pymodbus server (`Robotiq3FServer`) with the hand's register semantics
  (`Robotiq3FDevice`: activation time, gIMC states, faults for bad requests) over the station's own
  hand (`StationHand`, `Robotiq3FEmulatorBridge`): fingers move at the commanded speed and stop on
  contact within the force limit, as the simulated driver does.
- Cameras: each camera's images -> ``ImageToLcmImageArrayT`` (zlib) -> ``DRAKE_RGBD_CAMERA_IMAGES_<name>``
  at the camera's ``fps`` on its ``lcm_bus``.

The simulator runs at real time (`RealTimeClock`). `target_report` is the ground truth the controller cannot
see (the target's rise), printed by sim-hardware when it ends.
"""

from __future__ import annotations

import dataclasses as dc
import typing

import numpy as np
from drake import lcmt_iiwa_command, lcmt_iiwa_status, lcmt_image_array
from pydrake.manipulation import IiwaCommandReceiver, IiwaStatusSender, ParseIiwaControlMode
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import ApplyLcmBusConfig, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.sensors import ImageToLcmImageArrayT, PixelType

from dexdrake.errors import DexdrakeError
from dexdrake.hardware.interface import (
    IIWA_COMMAND_CHANNEL,
    IIWA_STATUS_CHANNEL,
    camera_channel,
    lcm_bus,
    single_drivers,
)
from dexdrake.hardware.realtime import RealTimeClock
from dexdrake.hardware.robotiq_emulator import Robotiq3FDevice, Robotiq3FServer, StationHand
from dexdrake.station import MakeStation, _port_prefixes
from dexdrake.systems.robotiq_3f_emulator_bridge import Robotiq3FEmulatorBridge

if typing.TYPE_CHECKING:
    from dexdrake.station import Station


@dc.dataclass
class SimulatedRobot:
    """The built simulated robot: its diagram, the station in it, and the (not yet started) hand server."""

    diagram: object
    # The simulated station (`dexdrake.station.Station`); ``station.diagram`` is the subsystem "station".
    station: Station
    server: object
    device: object
    modbus_address: str
    # The LCM buses the diagram's publishers and subscribers use (kept alive with it).
    lcm_buses: object = None


def MakeSimulatedRobot(scenario, *, modbus_host: str = "127.0.0.1", modbus_port: int | None = None,
                       activation_time: float = 0.5, meshcat=None) -> SimulatedRobot:
    """Builds the simulated robot of ``scenario``; the Modbus server is started by `run_simulated_robot`
    (or the caller: ``robot.server.start()``), not here. ``modbus_port`` None serves on the hand driver's
    ``port``."""
    iiwa_name, iiwa_driver, hand_name, hand_driver = single_drivers(scenario)
    prefixes = _port_prefixes(scenario)
    iiwa_prefix, hand_prefix = prefixes[iiwa_name], prefixes[hand_name]
    builder = DiagramBuilder()
    made = MakeStation(scenario, meshcat=meshcat)
    station = builder.AddNamedSystem("station", made.diagram)
    lcm_buses = ApplyLcmBusConfig(scenario.lcm_buses, builder)

    lcm = lcm_bus(lcm_buses, scenario, iiwa_driver.lcm_bus, f"model_drivers.{iiwa_name}")
    control_mode = ParseIiwaControlMode(iiwa_driver.control_mode)
    command_subscriber = builder.AddNamedSystem("iiwa.command_subscriber", LcmSubscriberSystem.Make(
        IIWA_COMMAND_CHANNEL, lcmt_iiwa_command, lcm, use_cpp_serializer=True))
    receiver = builder.AddNamedSystem("iiwa.command_receiver", IiwaCommandReceiver(control_mode=control_mode))
    builder.Connect(command_subscriber.get_output_port(), receiver.GetInputPort("lcmt_iiwa_command"))
    builder.Connect(station.GetOutputPort(f"{iiwa_prefix}.position_measured"), receiver.GetInputPort("position_measured"))
    builder.Connect(receiver.GetOutputPort("position"), station.GetInputPort(f"{iiwa_prefix}.position"))
    if station.HasInputPort(f"{iiwa_prefix}.torque"):
        builder.Connect(receiver.GetOutputPort("torque"), station.GetInputPort(f"{iiwa_prefix}.torque"))
    status_sender = builder.AddNamedSystem("iiwa.status_sender", IiwaStatusSender())
    for port in ("position_commanded", "position_measured", "velocity_estimated", "torque_commanded",
                 "torque_measured", "torque_external"):
        builder.Connect(station.GetOutputPort(f"{iiwa_prefix}.{port}"), status_sender.GetInputPort(port))
    status_publisher = builder.AddNamedSystem("iiwa.status_publisher", LcmPublisherSystem.Make(
        IIWA_STATUS_CHANNEL, lcmt_iiwa_status, lcm, publish_period=iiwa_driver.lcm_status_period,
        use_cpp_serializer=True))
    builder.Connect(status_sender.get_output_port(), status_publisher.get_input_port())

    backend = StationHand()
    device = Robotiq3FDevice(backend, activation_time=activation_time)
    bridge = builder.AddNamedSystem("hand.emulator_bridge", Robotiq3FEmulatorBridge(
        backend, period=max(hand_driver.status_period, 0.005)))
    builder.Connect(station.GetOutputPort(f"{hand_prefix}.state"), bridge.GetInputPort("hand.state"))
    builder.Connect(bridge.GetOutputPort("hand.command"), station.GetInputPort(f"{hand_prefix}.command"))
    port = hand_driver.port if modbus_port is None else int(modbus_port)
    server = Robotiq3FServer(device, host=modbus_host, port=port)

    for name, camera in scenario.cameras.items():
        ports = [(f"{name}.rgb_image", PixelType.kRgba8U, "color"), (f"{name}.depth_image", PixelType.kDepth32F, "depth"),
                 (f"{name}.label_image", PixelType.kLabel16I, "label")]
        ports = [p for p in ports if station.HasOutputPort(p[0])]
        if not ports:
            continue
        camera_lcm = lcm_bus(lcm_buses, scenario, camera.lcm_bus, f"cameras.{name}")
        to_lcm = builder.AddNamedSystem(f"{name}.to_lcm", ImageToLcmImageArrayT(do_compress=True))
        for port_name, pixel_type, image_name in ports:
            builder.Connect(station.GetOutputPort(port_name), to_lcm.DeclareImageInputPort[pixel_type](image_name))
        publisher = builder.AddNamedSystem(f"{name}.image_publisher", LcmPublisherSystem.Make(
            camera_channel(name), lcmt_image_array, camera_lcm, publish_period=1.0 / max(camera.fps, 1e-3),
            use_cpp_serializer=True))
        builder.Connect(to_lcm.image_array_t_msg_output_port(), publisher.get_input_port())

    diagram = builder.Build()
    diagram.set_name("sim_hardware")
    return SimulatedRobot(diagram=diagram, station=made, server=server, device=device,
                          modbus_address=f"{modbus_host}:{port}", lcm_buses=lcm_buses)


def target_report(robot: SimulatedRobot, context) -> dict:
    """Ground truth of the target object now: its name, rise (m) above its initial height, position."""
    target = robot.station.target
    if target is None:
        return {"object": None}
    plant = robot.station.plant
    plant_context = plant.GetMyContextFromRoot(context)
    body = plant.GetBodyByName(target.body_name, plant.GetModelInstanceByName(target.model_name))
    p_WO = body.EvalPoseInWorld(plant_context).translation()
    return {"object": target.name, "rise": round(float(p_WO[2] - target.X_WO[2, 3]), 4),
            "p_WO": np.asarray(p_WO).round(4).tolist(), "time": round(float(context.get_time()), 3)}


def run_simulated_robot(robot: SimulatedRobot, scenario, *, duration: float | None = None, on_ready=None,
                        should_stop=None) -> dict:
    """Serves the hand, then simulates at real time until ``duration`` s (None: until ``should_stop()``
    returns True or KeyboardInterrupt); returns `target_report` at the end."""
    try:
        robot.server.start()
    except RuntimeError as error:
        raise DexdrakeError(f"sim-hardware: {error}; pick another port (--modbus-port)") from None
    try:
        simulator = Simulator(robot.diagram)
        ApplySimulatorConfig(scenario.simulator_config, simulator)
        # Paced in Python (RealTimeClock), not by Drake, so the Modbus server thread keeps running.
        simulator.set_target_realtime_rate(0.0)
        simulator.Initialize()
        if on_ready is not None:
            on_ready()
        context = simulator.get_context()
        end = np.inf if duration is None else float(duration)
        clock = RealTimeClock(simulator)
        try:
            while context.get_time() < end:
                clock.advance_to(min(context.get_time() + 0.1, end), should_stop=should_stop)
                if should_stop is not None and should_stop():
                    break
        except KeyboardInterrupt:
            pass
        return target_report(robot, context)
    finally:
        robot.server.stop()
