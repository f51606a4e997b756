"""The Robotiq 3F's Modbus TCP register map (the instruction manual's), packed and decoded; no I/O, no pydrake.

The hand takes its request as 15 bytes written with function code 16 (write multiple registers) from
register 0, and reports its status as 15 bytes read with function code 4 (read input registers) from
register 0. Two bytes per register, the lower-numbered byte in the high half: ``reg = 256 * byte0 +
byte1``; 15 bytes fill 8 registers (the last low byte is padding).

Request bytes: 0 action (bit0 rACT, bits1-2 rMOD, bit3 rGTO, bit4 rATR), 1 options (bit2 rICF,
bit3 rICS), 2 reserved, then position / speed / force of finger A (3-5), B (6-8), C (9-11) and the
scissor S (12-14). Status bytes: 0 gripper status (bit0 gACT, bits1-2 gMOD, bit3 gGTO, bits4-5 gIMC,
bits6-7 gSTA), 1 object status (2 bits each: gDTA, gDTB, gDTC, gDTS), 2 gFLT, then request echo /
position / current of A (3-5), B (6-8), C (9-11) and S (12-14).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

# Number of registers of the request and of the status (15 bytes each, padded to 16).
NUM_REGISTERS = 8
NUM_BYTES = 15
ACTUATORS = ("A", "B", "C", "S")
# rMOD / gMOD values.
MODE_NAMES = {0: "basic", 1: "pinch", 2: "wide", 3: "scissor"}
# gIMC values.
IMC_RESET, IMC_ACTIVATING, IMC_CHANGING_MODE, IMC_DONE = 0, 1, 2, 3
# gFLT codes and what they mean (the instruction manual's fault table).
FAULT_NAMES = {
    0x00: "no fault",
    0x05: "action delayed: activation must complete first",
    0x06: "action delayed: mode change must complete first",
    0x07: "the activation bit (rACT) must be set before an action",
    0x09: "the communication chip is not ready",
    0x0A: "changing mode fault: interference detected on the scissor axis",
    0x0B: "automatic release in progress",
    0x0D: "activation fault: verify that no interference or other error occurred",
    0x0E: "changing mode fault: interference detected on the scissor axis for more than 20 s",
    0x0F: "automatic release completed: reset and activate the hand",
}
# Faults that only say an action waits (the hand goes on by itself); every other non-zero code stops a run.
PENDING_FAULTS = (0x05, 0x06)


def fault_name(code: int) -> str:
    """"0x07 (the activation bit (rACT) must be set before an action)"; unknown codes are named as such."""
    return f"0x{int(code):02X} ({FAULT_NAMES.get(int(code), 'unknown fault code')})"


def _byte(value, name: str) -> int:
    value = int(round(float(value)))
    if not 0 <= value <= 255:
        raise ValueError(f"Robotiq 3F request: {name} = {value} is outside 0-255")
    return value


@dc.dataclass(frozen=True)
class Request:
    """One action request: the bits of bytes 0-1 and position / speed / force (0-255) of A, B, C, S."""

    rACT: int = 0
    rMOD: int = 0
    rGTO: int = 0
    rATR: int = 0
    rICF: int = 0
    rICS: int = 0
    position: tuple = (0, 0, 0, 0)
    speed: tuple = (0, 0, 0, 0)
    force: tuple = (0, 0, 0, 0)

    def to_bytes(self) -> bytes:
        if self.rMOD not in MODE_NAMES:
            raise ValueError(f"Robotiq 3F request: rMOD = {self.rMOD} is not 0-3")
        action = (self.rACT & 1) | ((self.rMOD & 3) << 1) | ((self.rGTO & 1) << 3) | ((self.rATR & 1) << 4)
        options = ((self.rICF & 1) << 2) | ((self.rICS & 1) << 3)
        data = [action, options, 0]
        for i, name in enumerate(ACTUATORS):
            data += [_byte(self.position[i], f"rPR{name}"), _byte(self.speed[i], f"rSP{name}"),
                     _byte(self.force[i], f"rFR{name}")]
        return bytes(data)

    def to_registers(self) -> list[int]:
        return bytes_to_registers(self.to_bytes())

    @classmethod
    def from_registers(cls, registers) -> "Request":
        data = registers_to_bytes(registers)
        action, options = data[0], data[1]
        return cls(rACT=action & 1, rMOD=(action >> 1) & 3, rGTO=(action >> 3) & 1, rATR=(action >> 4) & 1,
                   rICF=(options >> 2) & 1, rICS=(options >> 3) & 1,
                   position=tuple(data[3 + 3 * i] for i in range(4)), speed=tuple(data[4 + 3 * i] for i in range(4)),
                   force=tuple(data[5 + 3 * i] for i in range(4)))


@dc.dataclass(frozen=True)
class Status:
    """The decoded status registers (field names as in the manual)."""

    gACT: int = 0
    gMOD: int = 0
    gGTO: int = 0
    gIMC: int = 0
    gSTA: int = 0
    gDT: tuple = (0, 0, 0, 0)
    gFLT: int = 0
    gPR: tuple = (0, 0, 0, 0)
    gPO: tuple = (0, 0, 0, 0)
    gCU: tuple = (0, 0, 0, 0)

    def to_bytes(self) -> bytes:
        gripper = (self.gACT & 1) | ((self.gMOD & 3) << 1) | ((self.gGTO & 1) << 3) | ((self.gIMC & 3) << 4) \
            | ((self.gSTA & 3) << 6)
        detection = sum((int(self.gDT[i]) & 3) << (2 * i) for i in range(4))
        data = [gripper, detection, int(self.gFLT) & 0xFF]
        for i in range(4):
            data += [int(self.gPR[i]) & 0xFF, int(self.gPO[i]) & 0xFF, int(self.gCU[i]) & 0xFF]
        return bytes(data)

    def to_registers(self) -> list[int]:
        return bytes_to_registers(self.to_bytes())

    @classmethod
    def from_registers(cls, registers) -> "Status":
        data = registers_to_bytes(registers)
        gripper, detection = data[0], data[1]
        return cls(gACT=gripper & 1, gMOD=(gripper >> 1) & 3, gGTO=(gripper >> 3) & 1, gIMC=(gripper >> 4) & 3,
                   gSTA=(gripper >> 6) & 3, gDT=tuple((detection >> (2 * i)) & 3 for i in range(4)), gFLT=data[2],
                   gPR=tuple(data[3 + 3 * i] for i in range(4)), gPO=tuple(data[4 + 3 * i] for i in range(4)),
                   gCU=tuple(data[5 + 3 * i] for i in range(4)))

    def to_state_vector(self) -> np.ndarray:
        """The ``hand.state`` vector (22,) of `dexdrake.systems.robotiq_3f_driver.STATUS_FIELDS`."""
        values = [self.gACT, self.gMOD, self.gGTO, self.gIMC, self.gSTA, *self.gDT, self.gFLT]
        for i in range(4):
            values += [self.gPR[i], self.gPO[i], self.gCU[i]]
        return np.array(values, dtype=float)

    @classmethod
    def from_state_vector(cls, vector) -> "Status":
        v = [int(round(float(x))) for x in np.asarray(vector).reshape(-1)]
        if len(v) != 22:
            raise ValueError(f"a hand.state vector has 22 values, got {len(v)}")
        return cls(gACT=v[0], gMOD=v[1], gGTO=v[2], gIMC=v[3], gSTA=v[4], gDT=tuple(v[5:9]), gFLT=v[9],
                   gPR=tuple(v[10::3][:4]), gPO=tuple(v[11::3][:4]), gCU=tuple(v[12::3][:4]))


def bytes_to_registers(data: bytes) -> list[int]:
    """15 (or 16) bytes -> 8 registers, byte 2k in the high half of register k."""
    data = bytes(data) + b"\x00" * (2 * NUM_REGISTERS - len(data))
    return [256 * data[2 * k] + data[2 * k + 1] for k in range(NUM_REGISTERS)]


def registers_to_bytes(registers) -> bytes:
    registers = list(registers)
    if len(registers) != NUM_REGISTERS:
        raise ValueError(f"expected {NUM_REGISTERS} registers, got {len(registers)}")
    data = []
    for value in registers:
        value = int(value)
        if not 0 <= value <= 0xFFFF:
            raise ValueError(f"register value {value} is not 16 bits")
        data += [value >> 8, value & 0xFF]
    return bytes(data)


def request_from_command(command, *, activate: bool = True, go: bool = True) -> Request:
    """The request of a ``hand.command`` vector (13,: rPR/rSP/rFR of A, B, C, S, then rMOD), with
    individual finger and scissor control on (each actuator goes to its own request, as the simulated
    driver does)."""
    command = np.clip(np.asarray(command, dtype=float).reshape(-1), 0.0, 255.0)
    if command.size != 13:
        raise ValueError(f"a hand.command vector has 13 values, got {command.size}")
    position = tuple(int(round(command[3 * i])) for i in range(4))
    speed = tuple(int(round(command[3 * i + 1])) for i in range(4))
    force = tuple(int(round(command[3 * i + 2])) for i in range(4))
    return Request(rACT=int(activate), rMOD=int(np.clip(round(command[12]), 0, 3)), rGTO=int(go), rICF=1, rICS=1,
                   position=position, speed=speed, force=force)
