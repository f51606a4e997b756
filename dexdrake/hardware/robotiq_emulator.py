"""A Robotiq 3F emulator: the hand's register-level behaviour, served on Modbus TCP with pymodbus.

`Robotiq3FDevice` is what the hand's firmware does with the registers: activation takes
``activation_time`` (gIMC 0 reset -> 1 activating -> 3 done), a mode change takes ``mode_change_time``
(gIMC 2), gACT / gMOD / gGTO echo the request, gPR* echo the position request in effect (individual
finger control rICF, individual scissor control rICS, else every finger follows A and the scissor the
mode), and bad requests raise the manual's fault codes: an action (rGTO) without rACT is 0x07, one
during activation 0x05, one during a mode change 0x06; auto-release (rATR) opens every actuator and
reports 0x0B, then 0x0F when done. Fingers move only when active, done and rGTO = 1.

The fingers themselves are a backend with ``command(position, speed, force)`` / ``hold()`` and
``actuators() -> (position, detection, current)`` (4 each, A B C S):

- `KinematicHand`: fingers move at the commanded speed (the ``Robotiq3FDriver`` speed mapping) and
  stop, with gDT = 2, where an obstacle is set (``contact_at``); for driver tests without physics.
- `StationHand`: the simulated station's hand (``dexdrake sim-hardware``): the station's ``hand.command``
  input takes the targets and its ``hand.state`` output gives the actuators.

`Robotiq3FServer` serves a device on 127.0.0.1 (or any host) with pymodbus: function code 4 reads
the status from register 0, 16 writes the request at register 0; any unit id is accepted; other
addresses are an illegal-address exception.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
import time

import numpy as np
from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from dexdrake import hand
from dexdrake.hardware.robotiq_registers import (
    IMC_ACTIVATING,
    IMC_CHANGING_MODE,
    IMC_DONE,
    IMC_RESET,
    NUM_REGISTERS,
    Request,
    Status,
    registers_to_bytes,
)
from dexdrake.systems.robotiq_3f_driver import COMMAND_SIZE, STATUS_INDEX, Robotiq3FDriver, make_command

# pymodbus logs every failed transaction with its last frames; the link and the emulator report their own.
logging.getLogger("pymodbus.logging").setLevel(logging.CRITICAL)

MOVING, CONTACT_OPENING, CONTACT_CLOSING, AT_REQUEST = 0, 1, 2, 3


def motion_status(detection) -> int:
    """gSTA from gDT of A, B, C, S: 0 moving, 1 one or two fingers stopped early, 2 all, 3 all at request."""
    detection = np.asarray(detection)
    if np.any(detection == MOVING):
        return 0
    if np.all(detection == AT_REQUEST):
        return 3
    if np.all(detection[:3] != AT_REQUEST):
        return 2
    return 1


def scissor_position_for_mode(mode: int) -> float:
    """The scissor count a mode sets without rICS (basic keeps dexdrake's basic-mode spread)."""
    return {0: hand.SCISSOR_BASIC, 1: 255.0, 2: 0.0, 3: hand.SCISSOR_BASIC}[int(mode)]


class KinematicHand:
    """Four actuators moving at the commanded speed; an obstacle stops one while closing (gDT = 2).

    ``speed_range`` (counts/s at speed byte 0 and 255) is the simulated driver's mapping
    (``Robotiq3FDriver.min_speed`` / ``max_speed``) unless given. ``contact_at[i]`` is the position
    (counts) where actuator i meets an object while closing (None: free). ``clock`` returns seconds.
    """

    def __init__(self, *, speed_range=None, contact_at=None, initial=(0.0, 0.0, 0.0, None), clock=time.monotonic):
        if speed_range is None:
            config = Robotiq3FDriver()
            speed_range = (config.min_speed, config.max_speed)
        self._speed_range = tuple(float(s) for s in speed_range)
        self._clock = clock
        initial = [hand.SCISSOR_BASIC if value is None else float(value) for value in initial]
        self._position = np.array(initial, dtype=float)
        self._target = self._position.copy()
        self._speed = np.zeros(4)
        self._force = np.zeros(4)
        self._contact_at = list(contact_at) if contact_at is not None else [None] * 4
        self._time = clock()
        self._lock = threading.Lock()

    def set_contact(self, actuator: int, position) -> None:
        with self._lock:
            self._advance()
            self._contact_at[actuator] = position

    def _advance(self) -> None:
        now = self._clock()
        dt = max(0.0, now - self._time)
        self._time = now
        low, high = self._speed_range
        rate = low + (high - low) * self._speed / 255.0
        step = rate * dt
        new = self._position + np.clip(self._target - self._position, -step, step)
        for i, contact in enumerate(self._contact_at):
            if contact is not None and self._target[i] > self._position[i] and new[i] > contact:
                new[i] = max(self._position[i], float(contact))
        self._position = new

    def command(self, position, speed, force) -> None:
        with self._lock:
            self._advance()
            self._target = np.clip(np.asarray(position, dtype=float), 0.0, 255.0)
            self._speed = np.clip(np.asarray(speed, dtype=float), 0.0, 255.0)
            self._force = np.clip(np.asarray(force, dtype=float), 0.0, 255.0)

    def hold(self) -> None:
        with self._lock:
            self._advance()
            self._target = self._position.copy()

    def actuators(self):
        with self._lock:
            self._advance()
            position = self._position.copy()
            detection = np.full(4, MOVING)
            current = np.full(4, 3.0)
            for i in range(4):
                contact = self._contact_at[i]
                if abs(self._target[i] - position[i]) < 0.5:
                    detection[i] = AT_REQUEST
                elif contact is not None and self._target[i] > position[i] and position[i] >= float(contact) - 1e-9:
                    detection[i] = CONTACT_CLOSING
                    current[i] = 40.0 + 0.8 * self._force[i]
            return np.round(position), detection, current


class StationHand:
    """The simulated station's hand as the emulator's backend (thread-safe; see `Robotiq3FEmulatorBridge`).

    The device sets targets (`command` / `hold`); the bridge system reads them as the station's
    ``hand.command`` and pushes the station's ``hand.state`` back (`push_state`).
    """

    def __init__(self, initial_state=None):
        self._lock = threading.Lock()
        self._state = None if initial_state is None else np.asarray(initial_state, dtype=float).copy()
        self._command = None
        self._hold = True
        self._command_size = COMMAND_SIZE

    def command(self, position, speed, force, mode: int = 0) -> None:
        with self._lock:
            self._command = make_command(np.asarray(position, dtype=float), speed=np.asarray(speed, dtype=float),
                                         force=np.asarray(force, dtype=float), mode=mode)
            self._hold = False

    def hold(self) -> None:
        with self._lock:
            self._hold = True

    def station_command(self, default) -> np.ndarray:
        """The ``hand.command`` for the station now: the targets, or (holding) the current positions."""
        with self._lock:
            if not self._hold and self._command is not None:
                return self._command.copy()
            if self._state is None:
                return np.asarray(default, dtype=float).copy()
            state = self._state
            position = [state[STATUS_INDEX[f"gPO{a}"]] for a in "ABCS"]
            # Holding: request where the actuators are, at the commanded speed / force of the last request.
            if self._command is not None:
                speed, force = self._command[[1, 4, 7, 10]], self._command[[2, 5, 8, 11]]
            else:
                speed, force = 128.0, 128.0
            return make_command(position, speed=speed, force=force)

    def push_state(self, state) -> None:
        with self._lock:
            self._state = np.asarray(state, dtype=float).copy()

    def actuators(self):
        with self._lock:
            state = self._state
        if state is None:
            return np.zeros(4), np.full(4, AT_REQUEST), np.zeros(4)
        position = np.array([state[STATUS_INDEX[f"gPO{a}"]] for a in "ABCS"])
        detection = np.array([state[STATUS_INDEX[f"gDT{a}"]] for a in "ABCS"])
        current = np.array([state[STATUS_INDEX[f"gCU{a}"]] for a in "ABCS"])
        if self._hold:
            detection = np.where(detection == MOVING, AT_REQUEST, detection)
        return position, detection, current


class Robotiq3FDevice:
    """The hand's register semantics over an actuator backend (module docstring). Thread-safe."""

    def __init__(self, backend, *, activation_time: float = 0.5, mode_change_time: float = 0.3,
                 clock=time.monotonic):
        self._backend = backend
        self._activation_time = float(activation_time)
        self._mode_change_time = float(mode_change_time)
        self._clock = clock
        self._lock = threading.RLock()
        self._request = Request()
        self._active = False
        self._imc = IMC_RESET
        self._busy_until = 0.0
        self._mode = 0
        self._fault = 0
        self._releasing = False
        self._echo = (0, 0, 0, 0)
        # Counters the tests read.
        self.writes = 0
        self.reads = 0

    @property
    def request(self) -> Request:
        with self._lock:
            return self._request

    def _update(self) -> None:
        """Advances activation / mode change and (re)issues the actuator targets."""
        now = self._clock()
        request = self._request
        if self._imc in (IMC_ACTIVATING, IMC_CHANGING_MODE) and now >= self._busy_until:
            self._imc = IMC_DONE
            if self._fault in (0x05, 0x06):
                self._fault = 0
        ready = self._active and self._imc == IMC_DONE
        if self._releasing:
            position, _, _ = self._backend.actuators()
            if np.all(position <= 1.0):
                self._fault = 0x0F
            return
        if not (ready and request.rGTO):
            self._backend.hold()
            return
        fingers = range(3)
        position = [request.position[i] if request.rICF else request.position[0] for i in fingers]
        speed = [request.speed[i] if request.rICF else request.speed[0] for i in fingers]
        force = [request.force[i] if request.rICF else request.force[0] for i in fingers]
        if request.rICS:
            position.append(request.position[3])
            speed.append(request.speed[3])
            force.append(request.force[3])
        else:
            position.append(scissor_position_for_mode(request.rMOD))
            speed.append(speed[0])
            force.append(force[0])
        self._echo = tuple(int(round(p)) for p in position)
        if isinstance(self._backend, StationHand):
            self._backend.command(position, speed, force, mode=request.rMOD)
        else:
            self._backend.command(position, speed, force)

    def write(self, registers) -> None:
        """A function-code-16 write of the 8 request registers."""
        request = Request.from_registers(registers)
        with self._lock:
            self.writes += 1
            now = self._clock()
            previous = self._request
            self._request = request
            if not request.rACT:
                self._active = False
                self._imc = IMC_RESET
                self._releasing = False
                self._fault = 0x07 if request.rGTO else 0
                self._backend.hold()
                return
            if not self._active:
                self._active = True
                self._imc = IMC_ACTIVATING
                self._busy_until = now + self._activation_time
                self._mode = request.rMOD
                self._fault = 0x05 if request.rGTO else 0
            elif request.rMOD != self._mode and self._imc == IMC_DONE:
                self._mode = request.rMOD
                self._imc = IMC_CHANGING_MODE
                self._busy_until = now + self._mode_change_time
                self._fault = 0x06 if request.rGTO else 0
            elif self._imc == IMC_ACTIVATING and request.rGTO:
                self._fault = 0x05
            elif self._imc == IMC_CHANGING_MODE and request.rGTO:
                self._fault = 0x06
            elif self._fault == 0x07:
                self._fault = 0
            if request.rATR and not previous.rATR and self._active:
                self._releasing = True
                self._fault = 0x0B
                self._backend.command([0, 0, 0, 0], [255] * 4, [0] * 4)
            self._update()

    def status(self) -> Status:
        """The status the hand reports now (what a function-code-4 read returns)."""
        with self._lock:
            self.reads += 1
            self._update()
            position, detection, current = self._backend.actuators()
            request = self._request
            moving_allowed = self._active and self._imc == IMC_DONE and request.rGTO
            if not moving_allowed:
                # Not moving: a finger is "at request" only when it is where the echo says.
                detection = np.array([AT_REQUEST if abs(position[i] - self._echo[i]) < 2.0 else
                                      (CONTACT_CLOSING if detection[i] == CONTACT_CLOSING else AT_REQUEST)
                                      for i in range(4)])
            sta = motion_status(detection) if self._active and self._imc == IMC_DONE else 0
            return Status(gACT=int(self._active), gMOD=int(self._mode if self._active else request.rMOD),
                          gGTO=int(request.rGTO), gIMC=int(self._imc), gSTA=int(sta),
                          gDT=tuple(int(d) for d in detection), gFLT=int(self._fault),
                          gPR=tuple(int(e) for e in self._echo),
                          gPO=tuple(int(np.clip(round(p), 0, 255)) for p in position),
                          gCU=tuple(int(np.clip(round(c), 0, 255)) for c in current))


class Robotiq3FServer:
    """Serves a `Robotiq3FDevice` on Modbus TCP (pymodbus) from a background thread.

    ``port=0`` picks a free port (read `port` after `start`). `stop` closes the listening socket and
    every connection (a client sees the connection drop); `start` again serves on the same port.
    """

    def __init__(self, device: Robotiq3FDevice, host: str = "127.0.0.1", port: int = 0):
        self.device = device
        self.host = host
        self.port = int(port)
        self._thread = None
        self._loop = None
        self._server = None
        self._ready = threading.Event()
        self._error = None

    def _pick_port(self) -> int:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            sock.bind((self.host, 0))
            return sock.getsockname()[1]

    async def _action(self, function_code, start_address, address, count, registers, values):
        if address != 0 or count != NUM_REGISTERS:
            return ExcCodes.ILLEGAL_ADDRESS
        if function_code == 4:
            registers[:NUM_REGISTERS] = self.device.status().to_registers()
            return None
        if function_code == 16 and values is not None:
            try:
                registers_to_bytes(values)
                self.device.write(list(values))
            except ValueError:
                return ExcCodes.ILLEGAL_VALUE
            return None
        return ExcCodes.ILLEGAL_FUNCTION

    def _serve(self) -> None:
        async def main():
            def block(read_only: bool):
                return [SimData(0, count=NUM_REGISTERS, values=0, datatype=DataType.REGISTERS, readonly=read_only)]

            bits = [SimData(0, count=1, values=False, datatype=DataType.BITS)]
            device = SimDevice(0, simdata=(bits, bits, block(False), block(True)), action=self._action)
            self._server = ModbusTcpServer(device, address=(self.host, self.port))
            await self._server.serve_forever(background=True)
            self._ready.set()
            await self._server.serving

        self._loop = asyncio.new_event_loop()
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(main())
        except Exception as error:  # noqa: BLE001 - reported to start()
            self._error = error
            self._ready.set()
        finally:
            self._loop.close()

    def start(self, timeout: float = 5.0) -> "Robotiq3FServer":
        if self._thread is not None:
            return self
        if self.port == 0:
            self.port = self._pick_port()
        self._ready.clear()
        self._error = None
        self._thread = threading.Thread(target=self._serve, name=f"robotiq-emulator-{self.port}", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout) or self._error is not None:
            raise RuntimeError(f"Robotiq 3F emulator: cannot serve on {self.host}:{self.port}: {self._error}")
        return self

    def stop(self) -> None:
        if self._thread is None:
            return
        loop, server = self._loop, self._server
        if loop is not None and server is not None and loop.is_running():
            asyncio.run_coroutine_threadsafe(server.shutdown(), loop)
        self._thread.join(timeout=5.0)
        self._thread = None
        self._server = None
