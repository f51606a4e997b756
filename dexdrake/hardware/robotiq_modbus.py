"""Talking to a Robotiq 3F over Modbus TCP (pymodbus): one client, and the link that owns it on a thread.

`Robotiq3FModbusClient` does one transaction at a time: `read_status` (function code 4, 8 input
registers from 0) and `write_request` (function code 16, 8 registers from 0); any timeout, refused or
dropped connection, exception response, garbage or short reply is a `CommunicationError`.

`Robotiq3FLink` runs the client on a background thread at the hand's command rate (``period``, at
least 10 ms: the hand takes commands at about 100 Hz). Every period it first reads the status; only
when that read succeeded does it write (the activation sequence, then the latest command when it
changed), so nothing is sent blind. A failed transaction closes the connection, stops motion requests
and reconnects with exponential backoff (``reconnect_delay`` doubling to ``reconnect_delay_max``);
after a loss the link keeps reading the status but sends no motion request until `rearm` is called.
Activation: reset (rACT = 0) when the hand is not active, then rACT = 1, then poll until gIMC = 3.
"""

from __future__ import annotations

import dataclasses as dc
import logging
import threading
import time

import numpy as np
from pymodbus.client import ModbusTcpClient
from pymodbus.exceptions import ModbusException

from dexdrake.hardware.robotiq_registers import (
    IMC_DONE,
    NUM_REGISTERS,
    PENDING_FAULTS,
    Request,
    Status,
    fault_name,
    request_from_command,
)


# pymodbus logs every failed transaction with its last frames; the link and the emulator report their own.
logging.getLogger("pymodbus.logging").setLevel(logging.CRITICAL)

class CommunicationError(RuntimeError):
    """A Modbus transaction with the hand failed (timeout, connection, exception response, bad reply)."""


class Robotiq3FModbusClient:
    """One Modbus TCP connection to a Robotiq 3F (synchronous; one transaction at a time)."""

    def __init__(self, host: str, port: int = 502, unit_id: int = 0, *, timeout: float = 0.1):
        self.host, self.port, self.unit_id, self.timeout = host, int(port), int(unit_id), float(timeout)
        self._client = None

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def connect(self) -> None:
        self.close()
        # retries=0: a failed transaction is reported at once; the link does its own reconnecting.
        client = ModbusTcpClient(self.host, port=self.port, timeout=self.timeout, retries=0, reconnect_delay=0)
        try:
            connected = client.connect()
        except Exception as error:  # noqa: BLE001 - pymodbus / socket errors of any kind
            connected = False
            reason = " ".join(str(error).split())
        else:
            reason = "connection refused or timed out"
        if not connected:
            client.close()
            raise CommunicationError(f"cannot connect to {self.address}: {reason}")
        self._client = client

    def close(self) -> None:
        if self._client is not None:
            try:
                self._client.close()
            finally:
                self._client = None

    @property
    def connected(self) -> bool:
        return self._client is not None

    def _call(self, what: str, function, *args, **kwargs):
        if self._client is None:
            raise CommunicationError(f"{what}: not connected to {self.address}")
        try:
            response = function(*args, **kwargs)
        except (ModbusException, OSError, ValueError, TypeError, IndexError, KeyError, AttributeError) as error:
            raise CommunicationError(f"{what} from {self.address}: {' '.join(str(error).split()) or type(error).__name__}") \
                from None
        if response is None or response.isError():
            raise CommunicationError(f"{what} from {self.address}: exception response {response}")
        return response

    def read_status(self) -> Status:
        """The hand's status (function code 4, registers 0-7)."""
        response = self._call("reading the status", self._client.read_input_registers if self._client else None,
                              0, count=NUM_REGISTERS, device_id=self.unit_id)
        registers = list(getattr(response, "registers", []) or [])
        if len(registers) != NUM_REGISTERS:
            raise CommunicationError(f"reading the status from {self.address}: short reply "
                                     f"({len(registers)} registers of {NUM_REGISTERS})")
        return Status.from_registers(registers)

    def write_request(self, request: Request) -> None:
        """Writes an action request (function code 16, registers 0-7)."""
        self._call("writing the request", self._client.write_registers if self._client else None,
                   0, request.to_registers(), device_id=self.unit_id)


@dc.dataclass(frozen=True)
class LinkSnapshot:
    """What the link knows now (a consistent copy, taken under its lock)."""

    # The last status read (None before the first), and time.monotonic() when it was read.
    status: Status | None
    status_time: float
    connected: bool
    # Activation finished (gACT = 1, gIMC = 3 seen after the link's activation request or at connect).
    activated: bool
    # Motion requests stopped after a communication loss (until `Robotiq3FLink.rearm`).
    latched: bool
    # One line on the current problem ("" when none): communication, activation, gripper fault.
    fault: str
    reconnects: int
    requests_sent: int
    failed_transactions: int


class Robotiq3FLink:
    """The Modbus link to one hand on a background thread (see the module docstring)."""

    def __init__(self, host: str, port: int = 502, unit_id: int = 0, *, period: float = 0.01,
                 timeout: float = 0.1, reconnect_delay: float = 0.1, reconnect_delay_max: float = 2.0,
                 activation_timeout: float = 10.0, name: str = "hand"):
        if period < 0.01:
            raise ValueError(f"Robotiq 3F link: period {period} s is below the hand's 10 ms command period")
        self._client = Robotiq3FModbusClient(host, port, unit_id, timeout=timeout)
        self._period = float(period)
        self._reconnect_delay = float(reconnect_delay)
        self._reconnect_delay_max = float(reconnect_delay_max)
        self._activation_timeout = float(activation_timeout)
        self._name = name
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None
        # Shared with the thread, under the lock.
        self._command = None
        self._status = None
        self._status_time = -np.inf
        self._activated = False
        self._latched = False
        self._comm_fault = ""
        self._activation_fault = ""
        self._reconnects = 0
        self._requests_sent = 0
        self._failed = 0
        # The thread's own.
        self._last_sent = None
        self._activation_step = 0
        self._activation_start = None
        self._ever_connected = False

    @property
    def address(self) -> str:
        return self._client.address

    # -- the caller's side ------------------------------------------------------------------------

    def start(self) -> "Robotiq3FLink":
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"robotiq-link-{self.address}", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._client.close()

    def set_command(self, command) -> None:
        """The ``hand.command`` vector (13,) to request next (sent when it changes)."""
        command = np.asarray(command, dtype=float).reshape(-1).copy()
        with self._lock:
            self._command = command

    def rearm(self) -> None:
        """Allows motion requests again after a communication loss (the next command is sent)."""
        with self._lock:
            self._latched = False
            self._last_sent = None

    def snapshot(self) -> LinkSnapshot:
        with self._lock:
            status = self._status
            fault = self._comm_fault or self._activation_fault
            if not fault and status is not None and status.gFLT and status.gFLT not in PENDING_FAULTS:
                fault = f"gripper fault gFLT {fault_name(status.gFLT)}"
            if not fault and self._latched:
                fault = "motion requests stopped after a communication loss"
            if fault:
                fault = f"{self._name} (Modbus {self.address}): {fault}"
            return LinkSnapshot(status=status, status_time=self._status_time, connected=self._client.connected,
                                activated=self._activated, latched=self._latched, fault=fault,
                                reconnects=self._reconnects, requests_sent=self._requests_sent,
                                failed_transactions=self._failed)

    def wait_until(self, predicate, timeout: float) -> LinkSnapshot:
        """Polls `snapshot` until ``predicate(snapshot)`` or ``timeout`` s; returns the last snapshot."""
        deadline = time.monotonic() + timeout
        while True:
            snapshot = self.snapshot()
            if predicate(snapshot) or time.monotonic() >= deadline:
                return snapshot
            time.sleep(0.005)

    # -- the thread -------------------------------------------------------------------------------

    def _run(self) -> None:
        delay = self._reconnect_delay
        next_time = time.monotonic()
        while not self._stop.is_set():
            if not self._client.connected:
                try:
                    self._client.connect()
                except CommunicationError as error:
                    self._on_error(error)
                    self._stop.wait(delay)
                    delay = min(2.0 * delay, self._reconnect_delay_max)
                    continue
                with self._lock:
                    if self._ever_connected:
                        self._reconnects += 1
                    self._ever_connected = True
            try:
                self._transact()
            except CommunicationError as error:
                self._on_error(error)
                self._stop.wait(delay)
                delay = min(2.0 * delay, self._reconnect_delay_max)
                continue
            delay = self._reconnect_delay
            next_time = max(next_time + self._period, time.monotonic())
            self._stop.wait(max(0.0, next_time - time.monotonic()))

    def _on_error(self, error: CommunicationError) -> None:
        self._client.close()
        with self._lock:
            self._failed += 1
            self._comm_fault = f"{error}; reconnecting"
            if self._activated or self._last_sent is not None:
                self._latched = True
            self._last_sent = None

    def _write(self, request: Request) -> None:
        self._client.write_request(request)
        with self._lock:
            self._requests_sent += 1

    def _transact(self) -> None:
        status = self._client.read_status()
        now = time.monotonic()
        with self._lock:
            self._status = status
            self._status_time = now
            self._comm_fault = ""
            command = self._command
            latched = self._latched
            activated = self._activated
        if not activated:
            self._activate(status, now)
            return
        if latched or command is None:
            return
        request = request_from_command(command)
        if request != self._last_sent:
            self._write(request)
            self._last_sent = request

    def _activate(self, status: Status, now: float) -> None:
        if status.gACT == 1 and status.gIMC == IMC_DONE and (self._activation_step == 2 or status.gFLT == 0):
            with self._lock:
                self._activated = True
                self._activation_fault = ""
            return
        if self._activation_step == 0:
            # Reset first (clears a latched fault), then activate on the next period.
            self._write(Request())
            self._activation_step = 1
            self._activation_start = now
        elif self._activation_step == 1:
            self._write(Request(rACT=1))
            self._activation_step = 2
        elif now - self._activation_start > self._activation_timeout:
            with self._lock:
                self._activation_fault = (f"activation did not complete within {self._activation_timeout:g} s "
                                          f"(gIMC {status.gIMC}, gFLT {fault_name(status.gFLT)})")
