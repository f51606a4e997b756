"""The hardware interface: the real robot behind the simulated station's ports (`MakeStation(..., hardware=True)`).

Built from the same scenario as the simulation (Drake's examples/hardware_sim pattern), so the
controller side does not change:

- iiwa (the ``!IiwaDriver`` entry, on its ``lcm_bus``): Drake's LCM pieces. ``IIWA_STATUS``
  (lcmt_iiwa_status) -> ``IiwaStatusReceiver`` -> ``iiwa.position_measured`` and the other status ports;
  ``iiwa.position`` -> `IiwaCommandGuard` (stale status, position / velocity limits) ->
  ``IiwaCommandSender`` -> ``IIWA_COMMAND`` (lcmt_iiwa_command) every status period, first published one
  period after the start (so nothing goes out before the status was checked).
- Robotiq 3F (the ``!Robotiq3FDriver`` entry): `Robotiq3FModbusDriver` at ``hostname:port``, unit
  ``unit_id``; ``hand.command`` in, ``hand.state`` out, the same vectors as the simulated driver.
- Cameras: ``DRAKE_RGBD_CAMERA_IMAGES_<name>`` (lcmt_image_array, Drake's camera channel) on the
  camera's ``lcm_bus`` -> ``LcmImageArrayToImages`` -> ``<name>.rgb_image`` / ``depth_image`` /
  ``label_image`` as the camera config enables them; or a recorded replay
  (``hardware.camera_replay``, `CameraReplay`).
- ``body_poses``, ``plant_state``, ``query_object``, ``<name>.X_WC``: the scenario's plant (built exactly
  as the simulation builds it) posed from the measured joints by `StationModel`; the target follows
  the palm while the hand reports holding it.
- ``faults``: the first of the guard's and the hand driver's fault lines.

`connect` initializes a simulator of a diagram holding the interface: it waits for the first status,
images and the hand's activation and raises a `DexdrakeError` naming what did not come.
"""

from __future__ import annotations

import dataclasses as dc
import time
import typing

from drake import lcmt_iiwa_command, lcmt_iiwa_status, lcmt_image_array
from pydrake.geometry import MeshcatVisualizer, SceneGraph
from pydrake.manipulation import IiwaCommandSender, IiwaDriver, IiwaStatusReceiver, ParseIiwaControlMode, torque_enabled
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ApplyMultibodyPlantConfig, MultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import ApplyLcmBusConfig, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.primitives import Multiplexer
from pydrake.systems.sensors import LcmImageArrayToImages

from dexdrake.errors import DexdrakeError
from dexdrake.hardware.camera_replay import load_replay
from dexdrake.station import Station, _frame, _port_prefixes, build_station_plant, keep_alive
from dexdrake.systems.camera_replay import CameraReplay
from dexdrake.systems.fault_collector import FaultCollector
from dexdrake.systems.iiwa_command_guard import IiwaCommandGuard
from dexdrake.systems.robotiq_3f_driver import Robotiq3FDriver
from dexdrake.systems.robotiq_3f_modbus_driver import Robotiq3FModbusDriver
from dexdrake.systems.station_model import StationModel

IIWA_COMMAND_CHANNEL = "IIWA_COMMAND"
IIWA_STATUS_CHANNEL = "IIWA_STATUS"


@dc.dataclass
class HardwareLinks:
    """What `connect` and `close` need of a hardware station (its `dexdrake.station.Station.hardware`)."""

    # The Robotiq 3F Modbus driver system (its ``link`` is the connection thread).
    hand_driver: object
    # The IiwaCommandGuard system (reads IIWA_STATUS).
    guard: object
    # (camera name, depth image port name) pairs checked for a first image.
    image_checks: list
    # The iiwa's LCM URL and the hand's host:port, for the messages.
    iiwa_url: str
    hand_address: str
    # Seconds: the hand's activation, and each first message.
    activation_timeout: float
    connect_timeout: float


def camera_channel(name: str) -> str:
    """The LCM channel of a camera's image array (Drake's ApplyCameraConfig convention)."""
    return f"DRAKE_RGBD_CAMERA_IMAGES_{name}"


def single_drivers(scenario):
    """(iiwa model name, IiwaDriver, hand model name, Robotiq3FDriver) of a scenario with one of each."""
    iiwas = [(n, d) for n, d in scenario.model_drivers.items() if isinstance(d, IiwaDriver)]
    hands = [(n, d) for n, d in scenario.model_drivers.items() if isinstance(d, Robotiq3FDriver)]
    if len(iiwas) != 1 or len(hands) != 1:
        raise DexdrakeError(f"hardware: the scenario has {len(iiwas)} !IiwaDriver and {len(hands)} !Robotiq3FDriver "
                            "entries in model_drivers; the hardware interface drives exactly one of each")
    return iiwas[0][0], iiwas[0][1], hands[0][0], hands[0][1]


def lcm_bus(lcm_buses, scenario, bus_name: str, who: str):
    if bus_name not in scenario.lcm_buses:
        raise DexdrakeError(f"scenario: {who} uses lcm_bus '{bus_name}', which is not in lcm_buses "
                            f"(buses: {', '.join(scenario.lcm_buses) or 'none'}); add it")
    return lcm_buses.Find(who, bus_name)


def MakeHardwareInterface(scenario, meshcat=None) -> Station:
    """The hardware interface of ``scenario`` (module docstring): a `dexdrake.station.Station` whose
    diagram is named "station" and whose ``hardware`` holds the `HardwareLinks`."""
    iiwa_name, iiwa_driver, hand_name, hand_driver = single_drivers(scenario)
    prefixes = _port_prefixes(scenario)
    iiwa_prefix, hand_prefix = prefixes[iiwa_name], prefixes[hand_name]
    config = scenario.hardware
    for name in config.camera_replay:
        if name not in scenario.cameras:
            raise DexdrakeError(f"scenario hardware.camera_replay: '{name}' is not a camera "
                                f"(cameras: {', '.join(scenario.cameras) or 'none'})")

    builder = DiagramBuilder()
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    plant = MultibodyPlant(scenario.plant_config.time_step)
    ApplyMultibodyPlantConfig(scenario.plant_config, plant)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    plant.set_name("plant")
    placed = build_station_plant(plant, scenario)
    lcm_buses = ApplyLcmBusConfig(scenario.lcm_buses, builder)
    keep_alive(builder, "lcm_buses", lcm_buses)
    timeout = float(config.connect_timeout)

    # The iiwa over LCM.
    lcm = lcm_bus(lcm_buses, scenario, iiwa_driver.lcm_bus, f"model_drivers.{iiwa_name}")
    period = float(iiwa_driver.lcm_status_period)
    control_mode = ParseIiwaControlMode(iiwa_driver.control_mode)
    status_subscriber = builder.AddNamedSystem("iiwa.status_subscriber", LcmSubscriberSystem.Make(
        IIWA_STATUS_CHANNEL, lcmt_iiwa_status, lcm, use_cpp_serializer=True,
        wait_for_message_on_initialization_timeout=timeout))
    # The same messages decoded in Python, for the guard's freshness and presence checks.
    status_monitor = builder.AddNamedSystem("iiwa.status_monitor", LcmSubscriberSystem.Make(
        IIWA_STATUS_CHANNEL, lcmt_iiwa_status, lcm))
    receiver = builder.AddNamedSystem("iiwa.status_receiver", IiwaStatusReceiver())
    builder.Connect(status_subscriber.get_output_port(), receiver.get_input_port())
    guard = builder.AddNamedSystem("iiwa.guard", IiwaCommandGuard(
        period=period, timeout_periods=config.iiwa_status_timeout_periods))
    builder.Connect(status_monitor.get_output_port(), guard.GetInputPort("iiwa_status"))
    sender = builder.AddNamedSystem("iiwa.command_sender", IiwaCommandSender(control_mode=control_mode))
    builder.Connect(guard.GetOutputPort("position"), sender.GetInputPort("position"))
    publisher = builder.AddNamedSystem("iiwa.command_publisher", LcmPublisherSystem.Make(
        IIWA_COMMAND_CHANNEL, lcmt_iiwa_command, lcm, publish_period=period, publish_offset=period,
        use_cpp_serializer=True))
    builder.Connect(sender.get_output_port(), publisher.get_input_port())
    builder.ExportInput(guard.GetInputPort("position"), f"{iiwa_prefix}.position")
    if torque_enabled(control_mode):
        builder.ExportInput(sender.GetInputPort("torque"), f"{iiwa_prefix}.torque")
    builder.ExportOutput(guard.GetOutputPort("velocity_commanded"), f"{iiwa_prefix}.velocity_commanded")
    for port in ("position_commanded", "position_measured", "velocity_estimated", "torque_commanded",
                 "torque_measured", "torque_external"):
        builder.ExportOutput(receiver.GetOutputPort(port), f"{iiwa_prefix}.{port}")
    mux = builder.AddNamedSystem("iiwa.state_mux", Multiplexer([7, 7]))
    builder.Connect(receiver.GetOutputPort("position_measured"), mux.get_input_port(0))
    builder.Connect(receiver.GetOutputPort("velocity_estimated"), mux.get_input_port(1))
    builder.ExportOutput(mux.get_output_port(), f"{iiwa_prefix}.state_estimated")

    # The Robotiq 3F over Modbus TCP.
    hand = builder.AddNamedSystem(f"{hand_prefix}.driver", Robotiq3FModbusDriver(hand_driver))
    builder.ExportInput(hand.GetInputPort("command"), f"{hand_prefix}.command")
    builder.ExportOutput(hand.GetOutputPort("status"), f"{hand_prefix}.state")

    # The model of the station, posed from the measurements.
    target = next((item for item in placed if item.target), None)
    target_index = None
    if target is not None:
        target_index = int(plant.GetBodyByName(target.body_name, plant.GetModelInstanceByName(target.model_name)).index())
    camera_bodies, camera_mounts = {}, {}
    for name, camera in scenario.cameras.items():
        frame = _frame(plant, camera.X_PB.base_frame or "world", f"cameras.{name}.X_PB.base_frame")
        X_FB = camera.X_PB.GetDeterministicValue() if camera.X_PB.IsDeterministic() else camera.X_PB.Mean()
        camera_bodies[name] = (int(frame.body().index()), RigidTransform(frame.GetFixedPoseInBodyFrame()) @ X_FB)
        camera_mounts[name] = camera.X_BD.GetDeterministicValue() if camera.X_BD.IsDeterministic() \
            else camera.X_BD.Mean()
    model = builder.AddNamedSystem("station_model", StationModel(
        plant, iiwa_instance=plant.GetModelInstanceByName(iiwa_name),
        hand_instance=plant.GetModelInstanceByName(hand_name), target_body_index=target_index,
        camera_bodies=camera_bodies))
    builder.Connect(receiver.GetOutputPort("position_measured"), model.GetInputPort("iiwa.position_measured"))
    builder.Connect(receiver.GetOutputPort("velocity_estimated"), model.GetInputPort("iiwa.velocity_estimated"))
    builder.Connect(hand.GetOutputPort("status"), model.GetInputPort("hand.state"))
    builder.Connect(model.GetOutputPort("geometry_pose"), scene_graph.get_source_pose_port(plant.get_source_id()))
    builder.ExportOutput(model.GetOutputPort("body_poses"), "body_poses")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    builder.ExportOutput(model.GetOutputPort("plant_state"), "plant_state")

    # Cameras.
    image_checks = []
    for name, camera in scenario.cameras.items():
        if not (camera.rgb or camera.depth or camera.label):
            continue
        if name in config.camera_replay:
            replay = load_replay(config.camera_replay[name], camera, name=name)
            source = builder.AddNamedSystem(f"{name}.replay", CameraReplay(replay, camera_mounts[name]))
            if camera.depth:
                builder.ExportOutput(source.GetOutputPort("depth_image"), f"{name}.depth_image")
            if camera.label and source.HasOutputPort("label_image"):
                builder.ExportOutput(source.GetOutputPort("label_image"), f"{name}.label_image")
            builder.ExportOutput(source.GetOutputPort("X_WB"), f"{name}.X_WC")
            continue
        camera_lcm = lcm_bus(lcm_buses, scenario, camera.lcm_bus, f"cameras.{name}")
        subscriber = builder.AddNamedSystem(f"{name}.image_subscriber", LcmSubscriberSystem.Make(
            camera_channel(name), lcmt_image_array, camera_lcm, use_cpp_serializer=True,
            wait_for_message_on_initialization_timeout=timeout))
        images = builder.AddNamedSystem(f"{name}.images", LcmImageArrayToImages())
        builder.Connect(subscriber.get_output_port(), images.get_input_port())
        if camera.rgb:
            builder.ExportOutput(images.GetOutputPort("color_image"), f"{name}.rgb_image")
        if camera.depth:
            builder.ExportOutput(images.GetOutputPort("depth_image"), f"{name}.depth_image")
            image_checks.append((name, f"{name}.depth_image"))
        if camera.label:
            builder.ExportOutput(images.GetOutputPort("label_image"), f"{name}.label_image")
        builder.ExportOutput(model.GetOutputPort(f"{name}.X_WB"), f"{name}.X_WC")

    faults = builder.AddNamedSystem("faults", FaultCollector(["iiwa", "hand"]))
    builder.Connect(guard.GetOutputPort("fault"), faults.GetInputPort("iiwa"))
    builder.Connect(hand.GetOutputPort("fault"), faults.GetInputPort("hand"))
    builder.ExportOutput(faults.GetOutputPort("faults"), "faults")

    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)

    station = builder.Build()
    station.set_name("station")
    links = HardwareLinks(hand_driver=hand, guard=guard, image_checks=image_checks,
                          iiwa_url=scenario.lcm_buses[iiwa_driver.lcm_bus].lcm_url, hand_address=hand.link.address,
                          activation_timeout=float(hand_driver.activation_timeout), connect_timeout=timeout)
    return Station(diagram=station, plant=plant, objects=tuple(placed), hardware=links)


def connect(station: Station, simulator) -> None:
    """Initializes ``simulator`` (of a diagram holding ``station.diagram``) against the robot.

    Waits (up to ``hardware.connect_timeout`` s each) for the first IIWA_STATUS and camera images,
    initializes again so every system starts from the measured state, then waits for the hand's
    activation. Raises `DexdrakeError` naming what did not come.
    """
    info = station.hardware
    if info is None:
        raise DexdrakeError("hardware: connect needs a station built with MakeStation(..., hardware=True)")
    try:
        simulator.Initialize()
    except RuntimeError as error:
        close(station)
        message = " ".join(str(error).split())
        if "Timed out without receiving any message" not in message:
            raise
        channel = message.split("on channel ", 1)[-1].split(" ", 1)[0]
        if channel == IIWA_STATUS_CHANNEL:
            raise DexdrakeError(f"hardware: no IIWA_STATUS on {info.iiwa_url or 'the default LCM URL'} within "
                                f"{info.connect_timeout:g} s; is the robot driver (or `dexdrake sim-hardware`) "
                                "running?") from None
        raise DexdrakeError(f"hardware: nothing on {channel} within {info.connect_timeout:g} s; is the camera "
                            "driver (or `dexdrake sim-hardware`) publishing?") from None
    root = simulator.get_mutable_context()
    context = station.diagram.GetMyMutableContextFromRoot(root)
    guard = info.guard
    status = guard.GetInputPort("iiwa_status").Eval(guard.GetMyContextFromRoot(root))
    if status.num_joints != 7:
        close(station)
        raise DexdrakeError(f"hardware: no IIWA_STATUS on {info.iiwa_url or 'the default LCM URL'} within "
                            f"{info.connect_timeout:g} s; is the robot driver (or `dexdrake sim-hardware`) running?")
    for name, port in info.image_checks:
        image = station.diagram.GetOutputPort(port).Eval(context)
        if image.width() == 0 or image.height() == 0:
            close(station)
            raise DexdrakeError(f"hardware: no image from camera '{name}' on {camera_channel(name)} within "
                                f"{info.connect_timeout:g} s; is its driver publishing?")
    # Again, now that the status is in: the sequencer and the guard start from the measured position.
    simulator.Initialize()
    link = info.hand_driver.link
    snapshot = link.wait_until(lambda s: s.activated, info.activation_timeout + info.connect_timeout)
    if not snapshot.activated:
        close(station)
        reason = snapshot.fault or "no status"
        raise DexdrakeError(f"hardware: the Robotiq 3F at {info.hand_address} did not activate: {reason}")
    # Let the driver's next event see the activated status (gACT = 1, gIMC = 3).
    time.sleep(0.02)


def close(station: Station) -> None:
    """Stops the hand link's thread (the LCM buses close with the diagram); nothing for a simulated station."""
    if station.hardware is not None:
        station.hardware.hand_driver.close()
