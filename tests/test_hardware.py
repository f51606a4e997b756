"""The hardware interface on one machine: port parity, the Robotiq 3F Modbus driver against the emulator
(pymodbus on 127.0.0.1), the iiwa command guard, the sequencer's hand-state waits, camera replay."""

import copy
import socket
import threading
import time

import numpy as np
import pytest
from pydrake.common.value import Value
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dexdrake import arm, hand
from dexdrake.errors import DexdrakeError
from dexdrake.hardware.robotiq_emulator import KinematicHand, Robotiq3FDevice, Robotiq3FServer
from dexdrake.hardware.robotiq_modbus import CommunicationError, Robotiq3FLink, Robotiq3FModbusClient
from dexdrake.hardware.robotiq_registers import Request, Status, request_from_command
from dexdrake.scenario import LoadScenario, default_scenario_file
from dexdrake.station import MakeStation
from dexdrake.systems.robotiq_3f_driver import STATUS_INDEX, STATUS_SIZE, make_command

MEMQ = '{lcm_buses: {default: {lcm_url: "memq://"}}}'


def _ports(diagram):
    inputs = {(diagram.get_input_port(i).get_name(), diagram.get_input_port(i).size())
              for i in range(diagram.num_input_ports())}
    outputs = {(diagram.get_output_port(i).get_name(), diagram.get_output_port(i).size())
               for i in range(diagram.num_output_ports())}
    return inputs, outputs


def test_sim_and_hardware_export_the_same_ports():
    scenario = LoadScenario(filename=default_scenario_file(), scenario_name="Default", scenario_text=MEMQ)
    from dexdrake.hardware.interface import HardwareLinks

    sim_station, hw_station = MakeStation(scenario), MakeStation(scenario, hardware=True)
    assert sim_station.hardware is None and isinstance(hw_station.hardware, HardwareLinks)
    # The same plant on both sides: same bodies, same indices, same placed objects.
    assert hw_station.plant.num_bodies() == sim_station.plant.num_bodies()
    assert [(item.model_name, item.body_name) for item in hw_station.objects] == [
        (item.model_name, item.body_name) for item in sim_station.objects]
    np.testing.assert_allclose(hw_station.target.X_WO, sim_station.target.X_WO)
    sim, hw = sim_station.diagram, hw_station.diagram
    assert _ports(sim) == _ports(hw)
    names = {name for name, _ in _ports(hw)[1]}
    assert {"iiwa.position_measured", "hand.state", "camera0.depth_image", "camera0.X_WC", "faults"} <= names


def test_hardware_interface_names_an_unknown_lcm_bus():
    scenario = LoadScenario(filename=default_scenario_file(), scenario_name="Default",
                            scenario_text='{lcm_buses: {default: {lcm_url: "memq://"}}, cameras: {camera0: {lcm_bus: cams}}}')
    with pytest.raises(DexdrakeError, match="lcm_bus 'cams'"):
        MakeStation(scenario, hardware=True)


# ----------------------------------------------------------------------------------------------------
# Registers.


def test_register_packing_puts_the_lower_byte_high():
    request = Request(rACT=1, rMOD=3, rGTO=1, rICF=1, rICS=1, position=(255, 1, 2, 3), speed=(4, 5, 6, 7),
                      force=(8, 9, 10, 11))
    registers = request.to_registers()
    assert len(registers) == 8
    assert registers[0] == 256 * (1 | 3 << 1 | 1 << 3) + (1 << 2 | 1 << 3)
    assert registers[1] == 256 * 0 + 255  # reserved byte 2, then rPRA
    assert Request.from_registers(registers) == request
    status = Status(gACT=1, gMOD=2, gGTO=1, gIMC=3, gSTA=2, gDT=(2, 2, 1, 3), gFLT=0x07, gPR=(1, 2, 3, 4),
                    gPO=(5, 6, 7, 8), gCU=(9, 10, 11, 12))
    decoded = Status.from_registers(status.to_registers())
    assert decoded == status
    vector = decoded.to_state_vector()
    assert vector.shape == (STATUS_SIZE,)
    assert vector[STATUS_INDEX["gDTC"]] == 1 and vector[STATUS_INDEX["gPOS"]] == 8 and vector[STATUS_INDEX["gFLT"]] == 7
    assert Status.from_state_vector(vector) == status
    assert request_from_command(make_command([10, 20, 30, 40], speed=50, force=60, mode=1)).position == (10, 20, 30, 40)


# ----------------------------------------------------------------------------------------------------
# The driver (link) against the emulator.


@pytest.fixture
def emulator():
    hand_model = KinematicHand(speed_range=(400.0, 2000.0))
    device = Robotiq3FDevice(hand_model, activation_time=0.2, mode_change_time=0.1)
    server = Robotiq3FServer(device).start()
    yield server, device, hand_model
    server.stop()


def _link(server, **kwargs):
    return Robotiq3FLink("127.0.0.1", server.port, period=0.01, timeout=0.2, reconnect_delay=0.05,
                         reconnect_delay_max=0.2, **kwargs).start()


def test_activation_goes_through_gimc_and_close_on_an_object_stops_early(emulator):
    server, device, hand_model = emulator
    seen = []
    link = _link(server)
    try:
        snapshot = link.wait_until(lambda s: (seen.append(s.status.gIMC) if s.status else None) or s.activated, 3.0)
        assert snapshot.activated and snapshot.fault == ""
        assert 1 in seen and seen[-1] == 3  # activating, then done
        hand_model.set_contact(0, 90)
        hand_model.set_contact(1, 100)
        hand_model.set_contact(2, 110)
        link.set_command(make_command(255, speed=255, force=100))
        snapshot = link.wait_until(lambda s: s.status.gSTA != 0 and s.status.gPR[0] == 255, 3.0)
        status = snapshot.status
        assert status.gSTA == 2 and status.gDT[:3] == (2, 2, 2)
        assert status.gPO[:3] == (90, 100, 110) and status.gFLT == 0
        link.set_command(make_command(0, speed=255))  # open
        snapshot = link.wait_until(lambda s: s.status.gSTA == 3 and s.status.gPR[0] == 0, 3.0)
        assert snapshot.status.gPO[:3] == (0, 0, 0) and snapshot.status.gDT == (3, 3, 3, 3)
    finally:
        link.stop()


def test_individual_finger_and_scissor_control(emulator):
    server, device, _ = emulator
    link = _link(server)
    try:
        assert link.wait_until(lambda s: s.activated, 3.0).activated
        link.set_command(make_command([40, 120, 200, 30], speed=255))
        snapshot = link.wait_until(lambda s: s.status.gSTA == 3 and s.status.gPR == (40, 120, 200, 30), 3.0)
        assert snapshot.status.gPO == (40, 120, 200, 30)
    finally:
        link.stop()
    # Without rICF every finger follows A; without rICS the scissor follows the mode (wide: spread).
    client = Robotiq3FModbusClient("127.0.0.1", server.port, unit_id=2)
    client.connect()
    client.write_request(Request(rACT=1, rMOD=2, rGTO=1, position=(150, 0, 0, 0), speed=(255,) * 4))
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        status = client.read_status()
        if status.gIMC == 3 and status.gSTA == 3 and status.gPR[0] == 150:
            break
        time.sleep(0.02)
    assert status.gMOD == 2 and status.gPO == (150, 150, 150, 0)
    client.close()


def test_a_command_before_activation_is_fault_0x07_named_by_the_driver(emulator):
    server, device, _ = emulator
    client = Robotiq3FModbusClient("127.0.0.1", server.port)
    client.connect()
    client.write_request(Request(rACT=0, rGTO=1, position=(255, 255, 255, 0)))
    assert client.read_status().gFLT == 0x07
    client.close()
    link = Robotiq3FLink("127.0.0.1", server.port, activation_timeout=60.0)
    # The link reads first, sees the fault, then resets and activates.
    link._client.connect()
    link._transact()
    assert "gFLT 0x07 (the activation bit (rACT) must be set before an action)" in link.snapshot().fault
    link.stop()


def test_dropped_connection_mid_motion_stops_requests_and_reconnects(emulator):
    server, device, hand_model = emulator
    link = _link(server)
    try:
        assert link.wait_until(lambda s: s.activated, 3.0).activated
        link.set_command(make_command(255, speed=0))  # slow: still moving when the connection drops
        assert link.wait_until(lambda s: s.status.gPR[0] == 255, 2.0).status.gSTA == 0
        server.stop()
        snapshot = link.wait_until(lambda s: not s.connected and s.fault, 3.0)
        assert "reconnecting" in snapshot.fault and snapshot.latched
        sent = snapshot.requests_sent
        link.set_command(make_command(0, speed=255))  # a new target while disconnected: never sent
        server.start()
        snapshot = link.wait_until(lambda s: s.connected and s.reconnects == 1 and s.status_time > time.monotonic() - 0.05, 5.0)
        assert snapshot.reconnects == 1
        time.sleep(0.1)
        snapshot = link.snapshot()
        assert snapshot.requests_sent == sent and snapshot.latched
        assert "motion requests stopped after a communication loss" in snapshot.fault
        link.rearm()
        snapshot = link.wait_until(lambda s: s.requests_sent > sent and s.status.gPR[0] == 0, 3.0)
        assert snapshot.fault == ""
    finally:
        link.stop()


class _BadServer:
    """A TCP server on 127.0.0.1 that answers every request with ``reply(request_bytes)``."""

    def __init__(self, reply):
        self._reply = reply
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._socket.bind(("127.0.0.1", 0))
        self._socket.listen(4)
        self._socket.settimeout(0.2)
        self.port = self._socket.getsockname()[1]
        self.requests = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self):
        while not self._stop.is_set():
            try:
                connection, _ = self._socket.accept()
            except OSError:
                continue
            connection.settimeout(0.2)
            with connection:
                while not self._stop.is_set():
                    try:
                        data = connection.recv(260)
                    except OSError:
                        continue
                    if not data:
                        break
                    self.requests.append(data)
                    connection.sendall(self._reply(data))

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        self._socket.close()


def _short_reply(request: bytes) -> bytes:
    # A well-formed MBAP header and function code 4, but 3 registers instead of 8.
    pdu = bytes([4, 6, 0, 1, 0, 2, 0, 3])
    return request[:4] + len(pdu + b"\x00").to_bytes(2, "big") + request[6:7] + pdu


@pytest.mark.parametrize("reply", [lambda request: b"\xde\xad\xbe\xef garbage", _short_reply],
                         ids=["garbage", "short"])
def test_garbage_and_short_replies_are_errors_and_nothing_is_sent_blind(reply):
    server = _BadServer(reply)
    try:
        client = Robotiq3FModbusClient("127.0.0.1", server.port, timeout=0.2)
        client.connect()
        with pytest.raises(CommunicationError):
            client.read_status()
        client.close()
        link = Robotiq3FLink("127.0.0.1", server.port, timeout=0.2, reconnect_delay=0.05).start()
        link.set_command(make_command(255))
        snapshot = link.wait_until(lambda s: s.failed_transactions >= 2, 5.0)
        link.stop()
        assert snapshot.failed_transactions >= 2 and snapshot.fault and not snapshot.activated
        # Only status reads (function code 4) went out: no write (16) without a good read first.
        assert server.requests and all(request[7] == 4 for request in server.requests)
        assert snapshot.requests_sent == 0
    finally:
        server.close()


# ----------------------------------------------------------------------------------------------------
# The iiwa guard.


def _guard_diagram(position, clock):
    from drake import lcmt_iiwa_status
    from pydrake.systems.primitives import ConstantValueSource
    from pydrake.common.value import AbstractValue

    from dexdrake.systems.iiwa_command_guard import IiwaCommandGuard

    builder = DiagramBuilder()
    guard = builder.AddSystem(IiwaCommandGuard(period=0.005, timeout_periods=3, clock=clock))
    source = builder.AddSystem(ConstantVectorSource(np.asarray(position, dtype=float)))
    builder.Connect(source.get_output_port(), guard.GetInputPort("position"))
    builder.ExportInput(guard.GetInputPort("iiwa_status"), "status")
    diagram = builder.Build()
    status = lcmt_iiwa_status()
    status.num_joints = 7
    status.joint_position_measured = list(arm.HOME)
    return diagram, guard, status, lcmt_iiwa_status, AbstractValue


def test_guard_holds_and_names_a_stale_status():
    now = [0.0]
    diagram, guard, status, _, AbstractValue = _guard_diagram(arm.HOME, lambda: now[0])
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.GetInputPort("status").FixValue(context, AbstractValue.Make(status))
    simulator.Initialize()
    for step in range(1, 4):  # fresh status every period
        now[0] = 0.005 * step
        status.utime = step * 5000
        diagram.GetInputPort("status").FixValue(context, AbstractValue.Make(status))
        simulator.AdvanceTo(0.005 * step + 1e-4)
    guard_context = guard.GetMyContextFromRoot(context)
    assert guard.GetOutputPort("fault").Eval(guard_context) == ""
    for step in range(4, 9):  # no new status for 5 periods
        now[0] = 0.005 * step
        simulator.AdvanceTo(0.005 * step + 1e-4)
    fault = guard.GetOutputPort("fault").Eval(guard_context)
    assert fault.startswith("iiwa: no new IIWA_STATUS for") and "more than 3 status periods" in fault
    np.testing.assert_allclose(guard.GetOutputPort("position").Eval(guard_context), arm.HOME)


@pytest.mark.parametrize("joint, value, words", [(3, 2.5, "position 2.500 rad is outside its limits"),
                                                   (0, None, "would move at")])
def test_guard_refuses_commands_outside_the_limits_naming_the_joint(joint, value, words):
    target = arm.HOME.copy()
    target[joint] = value if value is not None else target[joint] + 0.05  # 0.05 rad in 5 ms = 10 rad/s
    diagram, guard, status, _, AbstractValue = _guard_diagram(target, time.monotonic)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.GetInputPort("status").FixValue(context, AbstractValue.Make(status))
    simulator.Initialize()
    simulator.AdvanceTo(0.001)
    guard_context = guard.GetMyContextFromRoot(context)
    fault = guard.GetOutputPort("fault").Eval(guard_context)
    assert f"command refused: iiwa_joint_{joint + 1}" in fault and words in fault
    np.testing.assert_allclose(guard.GetOutputPort("position").Eval(guard_context), arm.HOME)


# ----------------------------------------------------------------------------------------------------
# The sequencer decides from hand.state.


def test_sequencer_waits_for_the_hand_to_report_closed_and_stops_on_a_fault():
    from tests.test_sequencer import fake_plan

    from dexdrake.systems.grasp_sequencer import GraspSequencer, Phase

    builder = DiagramBuilder()
    measured = builder.AddSystem(ConstantVectorSource(arm.HOME))
    sequencer = GraspSequencer.AddToBuilder(builder=builder, iiwa_position_port=measured.get_output_port())
    for name in ("plan", "hand.state", "faults"):
        builder.ExportInput(sequencer.GetInputPort(name), name)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plan = fake_plan()
    diagram.GetInputPort("plan").FixValue(context, Value[object](plan))
    diagram.GetInputPort("faults").FixValue(context, Value[str](""))
    preshape = np.round(np.clip(hand.joints_to_command(plan.hand_joints), 0, 255))
    state = np.zeros(STATUS_SIZE)
    state[[STATUS_INDEX["gACT"], STATUS_INDEX["gIMC"]]] = (1, 3)

    def report(echo, sta):
        state[[STATUS_INDEX[f"gPR{a}"] for a in "ABCS"]] = echo
        state[STATUS_INDEX["gSTA"]] = sta
        diagram.GetInputPort("hand.state").FixValue(context, state.copy())

    report(preshape, 3)
    simulator.Initialize()
    phase = lambda: Phase(int(sequencer.GetOutputPort("phase").Eval(sequencer.GetMyContextFromRoot(context))[0]))
    trajectory = plan.trajectory
    simulator.AdvanceTo(trajectory.close_end_time + 0.5)  # the fixed time would have lifted by now
    assert phase() == Phase.CLOSE_HAND
    report([255, 255, 255, preshape[3]], 2)  # all fingers stopped on the object
    simulator.AdvanceTo(context.get_time() + 0.3)
    assert phase() == Phase.LIFT
    diagram.GetInputPort("faults").FixValue(context, Value[str]("iiwa: no new IIWA_STATUS for 0.020 s"))
    simulator.AdvanceTo(context.get_time() + 0.05)
    status = sequencer.GetOutputPort("status").Eval(sequencer.GetMyContextFromRoot(context))
    assert phase() == Phase.FAILED and status.reason.startswith("iiwa: no new IIWA_STATUS")
    np.testing.assert_allclose(sequencer.GetOutputPort("iiwa.position").Eval(sequencer.GetMyContextFromRoot(context)),
                               arm.HOME)


# ----------------------------------------------------------------------------------------------------
# Camera replay.


def test_camera_replay_feeds_the_same_cloud_as_the_camera(tmp_path):
    from dexdrake.hardware.camera_replay import save_replay
    from dexdrake.pipeline import BuildPipeline

    scenario = LoadScenario(filename=default_scenario_file(), scenario_name="Default", scenario_text=MEMQ)
    sim = MakeStation(scenario).diagram
    context = sim.CreateDefaultContext()
    camera = scenario.cameras["camera0"]
    depth = sim.GetOutputPort("camera0.depth_image").Eval(context).data[:, :, 0].copy()
    label = sim.GetOutputPort("camera0.label_image").Eval(context).data[:, :, 0].copy()
    X_WB = sim.GetOutputPort("camera0.X_WC").Eval(context)
    X_WC = X_WB.GetAsMatrix4() @ camera.X_BD.GetDeterministicValue().GetAsMatrix4()
    save_replay(tmp_path / "replay", depth=depth, label=label, X_WC=X_WC, camera_config=camera)
    replayed = LoadScenario(filename=default_scenario_file(), scenario_name="Default",
                            scenario_text=MEMQ[:-1] + f', hardware: {{camera_replay: {{camera0: "{tmp_path / "replay"}"}}}}}}')
    station = MakeStation(replayed, hardware=True).diagram
    station_context = station.CreateDefaultContext()
    np.testing.assert_allclose(station.GetOutputPort("camera0.depth_image").Eval(station_context).data[:, :, 0], depth)
    np.testing.assert_allclose(station.GetOutputPort("camera0.X_WC").Eval(station_context).GetAsMatrix4(),
                               X_WB.GetAsMatrix4(), atol=1e-9)
    # The grasp pipeline on the hardware interface segments the replayed can as it does the camera's.
    clouds = []
    for pipeline in (BuildPipeline(scenario), BuildPipeline(replayed, hardware=True)):
        system = pipeline.object_cloud
        clouds.append(system.GetOutputPort("object_cloud").Eval(system.GetMyContextFromRoot(
            pipeline.diagram.CreateDefaultContext())))
    assert clouds[0].ok and clouds[1].ok
    np.testing.assert_allclose(clouds[1].X_W_Centroid, clouds[0].X_W_Centroid, atol=1e-6)
    from dexdrake.hardware.camera_replay import load_replay

    other = copy.copy(camera)
    other.width = 320
    with pytest.raises(DexdrakeError, match="width 640 .* differs from the scenario camera's 320"):
        load_replay(tmp_path / "replay", other, name="camera0")


def test_camera_replay_holds_the_camera_intrinsics_and_reads_a_hand_written_camera_yaml(tmp_path):
    """camera.yaml keeps its flat keys (width ... center_y, X_WC, fps): a file written by hand, or before
    the replay held one CameraIntrinsics, loads into the same CameraIntrinsics as save_replay's."""
    from pydrake.systems.sensors import CameraConfig

    from dexdrake.hardware.camera_replay import load_replay, save_replay
    from dexdrake.perception import CameraIntrinsics

    camera = CameraConfig(width=64, height=48, focal=CameraConfig.FovDegrees(y=45.0))
    X_WC = np.eye(4)
    X_WC[:3, 3] = [0.5, 0.0, 0.8]
    depth = np.full((48, 64), 0.75, dtype=np.float32)
    saved = load_replay(save_replay(tmp_path / "saved", depth=depth, X_WC=X_WC, camera_config=camera), camera)
    _, depth_camera = camera.MakeCameras()
    assert saved.intrinsics == CameraIntrinsics.from_camera_info(depth_camera.core().intrinsics())
    assert saved.intrinsics.width == 64 and saved.intrinsics.height == 48 and saved.label is None

    by_hand = tmp_path / "by_hand"
    by_hand.mkdir()
    i = saved.intrinsics
    (by_hand / "camera.yaml").write_text(
        f"width: {i.width}\nheight: {i.height}\nfocal_x: {i.focal_x}\nfocal_y: {i.focal_y}\n"
        f"center_x: {i.center_x}\ncenter_y: {i.center_y}\nX_WC: {X_WC.tolist()}\n")  # no fps: 10
    np.save(by_hand / "depth_0000.npy", depth)
    replay = load_replay(by_hand, camera, name="camera0")
    assert replay.intrinsics == saved.intrinsics and replay.fps == 10.0
    np.testing.assert_allclose(replay.X_WC, X_WC)
    np.testing.assert_allclose(replay.depth[0], depth)

    (by_hand / "camera.yaml").write_text("width: 64\nheight: 48\nX_WC: []\n")
    with pytest.raises(DexdrakeError, match="lacks focal_x, focal_y, center_x, center_y"):
        load_replay(by_hand)
    (by_hand / "camera.yaml").write_text((tmp_path / "saved" / "camera.yaml").read_text().replace(
        "focal_x: ", "focal_x: wide # "))
    with pytest.raises(DexdrakeError, match="non-numeric"):
        load_replay(by_hand)
    (by_hand / "camera.yaml").write_text("[1, 2]\n")
    with pytest.raises(DexdrakeError, match="must be a YAML mapping"):
        load_replay(by_hand)
