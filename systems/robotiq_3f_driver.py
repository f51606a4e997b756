"""The simulated Robotiq 3-finger hand driver: the real hand's command in, the real hand's status out.

The command and status vectors carry the fields of the hand's Modbus registers (the Robotiq 3F instruction manual's Modbus TCP map), decoded,
so that a hardware interface can produce and consume exactly the same ports:

``hand.command`` (13 values; `COMMAND_SIZE`), every value a count 0-255 except the mode::

    [rPRA, rSPA, rFRA,  rPRB, rSPB, rFRB,  rPRC, rSPC, rFRC,  rPRS, rSPS, rFRS,  rMOD]

position / speed / force of finger A (the thumb, ``finger_middle``), B (``finger_1``), C (``finger_2``)
and the scissor S (position 0 = open / scissor fingers spread, 255 = closed), and the grasping mode
rMOD (0 basic, 1 pinch, 2 wide, 3 scissor). The hand is treated as activated with individual finger
and scissor control on (rACT = rGTO = rICF = rICS = 1): each actuator goes to its own request, so the
mode is only echoed. `make_command` builds the vector.

``hand.state`` (22 values; `STATUS_SIZE`), the status registers decoded::

    [gACT, gMOD, gGTO, gIMC, gSTA,  gDTA, gDTB, gDTC, gDTS,  gFLT,
     gPRA, gPOA, gCUA,  gPRB, gPOB, gCUB,  gPRC, gPOC, gCUC,  gPRS, gPOS, gCUS]

gSTA: 0 moving, 1 one or two fingers stopped before their request, 2 all stopped early, 3 all at their
request. gDT*: 0 moving, 1 stopped by contact while opening, 2 stopped by contact while closing,
3 at request. gPR* echoes the request, gPO* is the position (0-255, from the joints through
``dexdrake.hand.joints_to_command``), gCU* the actuator current (0-255, proportional to the proximal
joint's torque over its limit). `STATUS_INDEX` names the entries.
"""

import dataclasses as dc

import numpy as np
from pydrake.multibody.tree import JointActuatorIndex, PdControllerGains
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from dexdrake import hand
from dexdrake.systems.adaptive_hand_controller import AdaptiveHandController, AdaptiveHandControllerConfig

COMMAND_FIELDS = (
    "rPRA", "rSPA", "rFRA", "rPRB", "rSPB", "rFRB", "rPRC", "rSPC", "rFRC", "rPRS", "rSPS", "rFRS", "rMOD",
)
COMMAND_SIZE = len(COMMAND_FIELDS)
COMMAND_INDEX = {name: i for i, name in enumerate(COMMAND_FIELDS)}
STATUS_FIELDS = (
    "gACT", "gMOD", "gGTO", "gIMC", "gSTA", "gDTA", "gDTB", "gDTC", "gDTS", "gFLT",
    "gPRA", "gPOA", "gCUA", "gPRB", "gPOB", "gCUB", "gPRC", "gPOC", "gCUC", "gPRS", "gPOS", "gCUS",
)
STATUS_SIZE = len(STATUS_FIELDS)
STATUS_INDEX = {name: i for i, name in enumerate(STATUS_FIELDS)}
# Actuator order of the command and status: A, B, C (fingers) and S (scissor).
ACTUATORS = ("A", "B", "C", "S")
# gDT* / gSTA values.
MOVING, CONTACT_OPENING, CONTACT_CLOSING, AT_REQUEST = 0, 1, 2, 3


@dc.dataclass
class Robotiq3FDriver:
    """Driver config for a Robotiq 3F hand (an entry of ``Scenario.model_drivers``, tag ``!Robotiq3FDriver``).

    In simulation the fingers close adaptively (``systems.adaptive_hand_controller``) at the commanded
    speed and squeeze with the commanded force; on hardware (``MakeStation(..., hardware=True)``) the same
    ``hand.command`` / ``hand.state`` ports talk Modbus TCP to the hand at ``hostname:port``
    (``dexdrake.systems.robotiq_3f_modbus_driver``).
    """

    # Seconds between driver updates (request ramp, status debounce); the real hand reports at ~100 Hz.
    status_period: float = 0.01
    # Finger drive rate (counts/s) at speed byte 0: the datasheet's 22 mm/s at the fingertip
    # (``hand.closing_rate``; a full stroke takes 10 s).
    min_speed: float = float(hand.closing_rate(0))
    # Finger drive rate (counts/s) at speed byte 255: the datasheet's 110 mm/s (a full stroke in 2 s).
    max_speed: float = float(hand.closing_rate(255))
    # The adaptive closing in simulation: the joints' PD gains (stiffness N·m/rad, damping N·m·s/rad;
    # SAP implicit PD) and the squeeze at force byte 0 (min_force_fraction, the datasheet's 15 of 60 N).
    # The driver sets its force, closing speed and update period itself from the requests.
    controller: AdaptiveHandControllerConfig = dc.field(
        default_factory=lambda: AdaptiveHandControllerConfig(damping=1.0))
    # A finger (or the scissor) counts as stopped when its actuator position (the encoder's counts, as
    # gPO* reports them) moves slower than this (counts/s; the slowest close, speed byte 0, is ~25).
    # The actuator's rate, not the joints': on an object that rolls in the grip the joints keep
    # trembling at 0.05-0.5 rad/s while the actuator creeps at ~3 counts/s, and the real hand reports
    # that as stopped on the object.
    stopped_rate: float = 5.0
    # After a new request, a finger reports "moving" for at least this long (s) unless already there.
    settle_time: float = 0.05
    # A finger is "at request" when its position is within this many counts of the request.
    position_tolerance: float = 4.0
    # Hardware only: the hand's Modbus TCP address (host name or IP).
    hostname: str = "192.168.1.11"
    # Hardware only: the Modbus TCP port.
    port: int = 502
    # Hardware only: the Modbus unit id (the manual says 2; most drivers send 0).
    unit_id: int = 0
    # Hardware only: seconds a Modbus transaction may take before it counts as failed.
    modbus_timeout: float = 0.1
    # Hardware only: first wait (s) before reconnecting after a failure; it doubles up to reconnect_delay_max.
    reconnect_delay: float = 0.1
    # Hardware only: the longest wait (s) between reconnection attempts.
    reconnect_delay_max: float = 2.0
    # Hardware only: seconds the activation (rACT = 1 until gIMC = 3) may take before it is a fault.
    activation_timeout: float = 15.0


def make_command(position, speed=255, force=255, mode: int = 0) -> np.ndarray:
    """A ``hand.command`` vector (13,) from per-actuator requests.

    Args:
        position: one count 0-255 for all of A, B, C (S then stays at the basic-mode scissor count
            `hand.SCISSOR_BASIC`), or four counts [A, B, C, S].
        speed: one count 0-255 for all four actuators, or four counts.
        force: one count 0-255 for all four actuators, or four counts.
        mode: rMOD, 0 basic, 1 pinch, 2 wide, 3 scissor (echoed only).
    """
    position = np.atleast_1d(np.asarray(position, dtype=float))
    if position.size == 1:
        position = np.array([position[0]] * 3 + [hand.SCISSOR_BASIC])
    speed = np.broadcast_to(np.asarray(speed, dtype=float), (4,))
    force = np.broadcast_to(np.asarray(force, dtype=float), (4,))
    if position.shape != (4,):
        raise ValueError(f"position must be one count or four counts [A, B, C, S], got {position.shape}")
    command = np.zeros(COMMAND_SIZE)
    for i in range(4):
        command[3 * i: 3 * i + 3] = (position[i], speed[i], force[i])
    command[12] = mode
    return np.clip(command, 0.0, 255.0)


def _actuator_rows() -> list[np.ndarray]:
    """Rows of hand.JOINT_NAMES driven by each actuator A, B, C (joint_1..3) and S (the two scissor joints)."""
    names = list(hand.JOINT_NAMES)
    rows = [np.array([names.index(n) for n in hand.FINGER_JOINTS[hand.ROBOTIQ_FINGER[a]]]) for a in "ABC"]
    rows.append(np.array([names.index(n) for n in hand.SCISSOR_JOINTS]))
    return rows


def actuator_positions(q) -> np.ndarray:
    """Actuator positions [A, B, C, S] (counts 0-255) the hand's encoders would read for joints q (12,).

    A finger's actuator position is 140 · (joint_1's fraction of its travel) + 115 · (joint_2's): on
    the contact-free path this is exactly the command (``hand.command_to_joints``), and when joint_1 is
    blocked it keeps growing while the linkage closes joint_2, as the real actuator's does. It is also
    continuous, unlike reading the command from joint_2 once it leaves 0. S is ``hand.joints_to_command``'s.
    """
    q = hand.clip_to_limits(q)
    lower, upper = hand.LOWER_LIMITS, hand.UPPER_LIMITS
    split = hand.COMMAND_JOINT_2_START
    positions = np.zeros(4)
    for a, rows in enumerate(_actuator_rows()[:3]):
        j1, j2 = int(rows[0]), int(rows[1])
        phase_1 = (q[j1] - lower[j1]) / (upper[j1] - lower[j1])
        phase_2 = (q[j2] - lower[j2]) / (upper[j2] - lower[j2])
        positions[a] = split * phase_1 + (hand.COMMAND_MAX - split) * phase_2
    positions[3] = hand.joints_to_command(q)[3]
    return np.clip(positions, 0.0, 255.0)


# The time step (s) of the finite difference of `actuator_rates`.
_RATE_STEP = 1e-4


def actuator_rates(q, v) -> np.ndarray:
    """How fast (counts/s) the actuator positions [A, B, C, S] of `actuator_positions` move at joints q
    (12,) with joint velocities v (12,) (rad/s); a finite difference over _RATE_STEP."""
    q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
    return (actuator_positions(q + _RATE_STEP * v) - actuator_positions(q)) / _RATE_STEP


class Robotiq3FSimInterface(LeafSystem):
    """Converts the hand's command to the adaptive controller's inputs and computes the hand's status.

    .. pydrake_system::

        name: Robotiq3FSimInterface
        input_ports:
        - command
        - hand_state
        - controller_desired_state
        output_ports:
        - controller_command
        - desired_state
        - status

    ``command`` is the 13-vector of the module docstring. ``hand_state`` is the plant's [q, v] of the
    hand instance (rad, rad/s). ``controller_desired_state`` is the AdaptiveHandController's [qd, vd]
    (actuator order). ``controller_command`` (4 counts, A B C S) is each position request ramped at the
    requested speed; ``desired_state`` is the controller's [qd, vd] with each actuator's qd kept within
    force(byte) / stiffness of the measured joint, so the squeeze follows the force request; ``status``
    is the 22-vector of the module docstring. The discrete state (updated every ``status_period``)
    holds the ramped requests (4), the last requests (4) and when each last changed (4, s).
    """

    def __init__(self, plant, hand_instance, config: Robotiq3FDriver, *, initial_joints=None):
        super().__init__()
        self._config = dc.replace(config)
        names = list(hand.JOINT_NAMES)
        num_q = plant.num_positions(hand_instance)
        num_v = plant.num_velocities(hand_instance)
        q_all = list(plant.GetPositionsFromArray(hand_instance, np.arange(plant.num_positions())))
        v_all = list(plant.GetVelocitiesFromArray(hand_instance, np.arange(plant.num_velocities())))
        self._q_index = np.full(len(names), -1)
        self._v_index = np.full(len(names), -1)
        for i, name in enumerate(names):
            joint = plant.GetJointByName(name, hand_instance)
            if joint.num_positions() == 1:
                self._q_index[i] = q_all.index(joint.position_start())
                self._v_index[i] = v_all.index(joint.velocity_start())
        self._num_q, self._num_v = num_q, num_v
        # Actuator (desired_state) order -> joint row, and each actuator's effort limit (N·m).
        self._actuator_rows = []
        effort = []
        for actuator_index in plant.GetJointActuatorIndices(hand_instance):
            actuator = plant.get_joint_actuator(actuator_index)
            self._actuator_rows.append(names.index(actuator.joint().name()))
            effort.append(actuator.effort_limit())
        self._actuator_rows = np.array(self._actuator_rows)
        self._effort = np.array(effort)
        self._num_actuators = len(effort)
        rows = _actuator_rows()
        # Which of A, B, C, S moves each actuator (desired_state order).
        owner = {int(r): a for a, group in enumerate(rows) for r in group}
        self._actuator_owner = np.array([owner[int(r)] for r in self._actuator_rows])
        self._rows = rows
        # The proximal joint of each finger (and palm_finger_1 for S): its torque gives the current.
        self._current_rows = [int(group[0]) for group in rows]

        if initial_joints is None:
            initial_request = np.array([0.0, 0.0, 0.0, hand.SCISSOR_BASIC])
        else:
            initial_request = np.clip(hand.joints_to_command(initial_joints), 0.0, 255.0)
        self._initial_request = initial_request
        self._ramp_index = self.DeclareDiscreteState(initial_request.copy())
        self._request_index = self.DeclareDiscreteState(initial_request.copy())
        self._changed_index = self.DeclareDiscreteState(np.full(4, -np.inf))
        self.DeclareVectorInputPort("command", COMMAND_SIZE)
        self.DeclareVectorInputPort("hand_state", num_q + num_v)
        self.DeclareVectorInputPort("controller_desired_state", 2 * self._num_actuators)
        self.DeclareVectorOutputPort(
            "controller_command", BasicVector(4), self._calc_controller_command,
            prerequisites_of_calc={self.xd_ticket()},
        )
        self.DeclareVectorOutputPort(
            "desired_state", BasicVector(2 * self._num_actuators), self._calc_desired_state,
            prerequisites_of_calc={self.all_input_ports_ticket()},
        )
        self.DeclareVectorOutputPort(
            "status", BasicVector(STATUS_SIZE), self._calc_status,
            prerequisites_of_calc={self.xd_ticket(), self.all_input_ports_ticket(), self.time_ticket()},
        )
        self.DeclarePeriodicDiscreteUpdateEvent(self._config.status_period, 0.0, self._update)

    # --- helpers -----------------------------------------------------------------------------------
    def _command(self, context) -> np.ndarray:
        return np.clip(np.asarray(self.get_input_port(0).Eval(context), dtype=float), 0.0, 255.0)

    def _joints(self, context) -> tuple[np.ndarray, np.ndarray]:
        state = self.get_input_port(1).Eval(context)
        q = np.zeros(len(hand.JOINT_NAMES))
        v = np.zeros(len(hand.JOINT_NAMES))
        valid = self._q_index >= 0
        q[valid] = state[self._q_index[valid]]
        v[valid] = state[self._num_q + self._v_index[valid]]
        return q, v

    def _speed(self, speed_byte: np.ndarray) -> np.ndarray:
        c = self._config
        return c.min_speed + (c.max_speed - c.min_speed) * speed_byte / 255.0

    def _force_fraction(self, force_byte: np.ndarray) -> np.ndarray:
        c = self._config
        fraction = c.controller.min_force_fraction
        return fraction + (1.0 - fraction) * force_byte / 255.0

    # --- events and outputs -------------------------------------------------------------------------
    def _update(self, context, discrete_state):
        command = self._command(context)
        request = command[[0, 3, 6, 9]]
        speed = self._speed(command[[1, 4, 7, 10]])
        ramp = context.get_discrete_state(self._ramp_index).get_value()
        step = speed * self._config.status_period
        discrete_state.get_mutable_vector(self._ramp_index).set_value(ramp + np.clip(request - ramp, -step, step))
        last = context.get_discrete_state(self._request_index).get_value()
        changed = context.get_discrete_state(self._changed_index).get_value().copy()
        changed[np.abs(request - last) > 0.5] = context.get_time()
        discrete_state.get_mutable_vector(self._request_index).set_value(request)
        discrete_state.get_mutable_vector(self._changed_index).set_value(changed)

    def _calc_controller_command(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._ramp_index).get_value())

    def _calc_desired_state(self, context, output):
        desired = np.array(self.get_input_port(2).Eval(context), dtype=float)
        q, _ = self._joints(context)
        command = self._command(context)
        fraction = self._force_fraction(command[[2, 5, 8, 11]])[self._actuator_owner]
        leash = fraction * self._effort / self._config.controller.stiffness
        q_actuated = q[self._actuator_rows]
        n = self._num_actuators
        desired[:n] = np.clip(desired[:n], q_actuated - leash, q_actuated + leash)
        output.SetFromVector(desired)

    def _calc_status(self, context, output):
        c = self._config
        command = self._command(context)
        request = command[[0, 3, 6, 9]]
        q, v = self._joints(context)
        position = actuator_positions(q)
        rate = actuator_rates(q, v)
        changed = context.get_discrete_state(self._changed_index).get_value()
        last = context.get_discrete_state(self._request_index).get_value()
        time = context.get_time()
        desired = np.array(self.get_input_port(2).Eval(context), dtype=float)[: self._num_actuators]
        torque_fraction = np.zeros(4)
        for a in range(4):
            mask = self._actuator_rows == self._current_rows[a]
            if np.any(mask):
                k = int(np.flatnonzero(mask)[0])
                torque = c.controller.stiffness * abs(desired[k] - q[self._actuator_rows[k]])
                torque_fraction[a] = min(1.0, torque / max(self._effort[k], 1e-9))
        detection = np.zeros(4)
        for a in range(4):
            if abs(position[a] - request[a]) <= c.position_tolerance:
                detection[a] = AT_REQUEST
                continue
            # A request that the driver has not seen yet, or saw only just now, means the finger is starting.
            settling = abs(request[a] - last[a]) > 0.5 or time - changed[a] < c.settle_time
            moving = abs(rate[a]) > c.stopped_rate
            if settling or moving:
                detection[a] = MOVING
            else:
                detection[a] = CONTACT_CLOSING if request[a] > position[a] else CONTACT_OPENING
        fingers = detection[:3]
        if np.any(detection == MOVING):
            motion = MOVING
        elif np.all(detection == AT_REQUEST):
            motion = AT_REQUEST
        elif np.all(fingers != AT_REQUEST):
            motion = 2  # all fingers stopped before their request
        else:
            motion = 1  # one or two fingers stopped before their request
        status = np.zeros(STATUS_SIZE)
        status[STATUS_INDEX["gACT"]] = 1
        status[STATUS_INDEX["gMOD"]] = int(np.clip(round(command[12]), 0, 3))
        status[STATUS_INDEX["gGTO"]] = 1
        status[STATUS_INDEX["gIMC"]] = 3
        status[STATUS_INDEX["gSTA"]] = motion
        for a, name in enumerate(ACTUATORS):
            status[STATUS_INDEX[f"gDT{name}"]] = detection[a]
            status[STATUS_INDEX[f"gPR{name}"]] = round(request[a])
            status[STATUS_INDEX[f"gPO{name}"]] = round(position[a])
            status[STATUS_INDEX[f"gCU{name}"]] = round(255.0 * torque_fraction[a])
        output.SetFromVector(status)


def AddRobotiq3FSimDriver(*, builder: DiagramBuilder, plant, hand_instance, config: Robotiq3FDriver,
                          name: str = "robotiq_3f_driver", initial_joints=None):
    """Adds the simulated hand driver (interface + adaptive controller) and wires it to ``plant``.

    The plant's hand actuators must already be PD actuators with ``config``'s gains
    (`ApplyRobotiq3FGains`, before Finalize). Returns the `Robotiq3FSimInterface`, whose ``command``
    input and ``status`` output the caller exports (as ``hand.command`` / ``hand.state``).
    """
    controller_config = dc.replace(
        config.controller, force=1.0,
        # The interface ramps the requests at the commanded speed; the controller just follows.
        closing_speed=max(config.max_speed, 1.0) * 4.0, update_period=config.status_period,
    )
    controller = builder.AddSystem(
        AdaptiveHandController(plant, hand_instance, controller_config, initial_joints=initial_joints)
    )
    controller.set_name(f"{name}.adaptive_controller")
    interface = builder.AddSystem(Robotiq3FSimInterface(plant, hand_instance, config, initial_joints=initial_joints))
    interface.set_name(name)
    builder.Connect(plant.get_state_output_port(hand_instance), controller.GetInputPort("hand_state"))
    builder.Connect(plant.get_state_output_port(hand_instance), interface.GetInputPort("hand_state"))
    builder.Connect(interface.GetOutputPort("controller_command"), controller.GetInputPort("command"))
    builder.Connect(controller.GetOutputPort("desired_state"), interface.GetInputPort("controller_desired_state"))
    builder.Connect(interface.GetOutputPort("desired_state"), plant.get_desired_state_input_port(hand_instance))
    return interface


def ApplyRobotiq3FGains(plant, hand_instance, config: Robotiq3FDriver) -> None:
    """Makes the hand's joint actuators SAP implicit-PD actuators with ``config``'s gains (before Finalize)."""
    gains = PdControllerGains(p=config.controller.stiffness, d=config.controller.damping)
    # (GetJointActuatorIndices(instance) is empty before Finalize, so walk every actuator.)
    for i in range(plant.num_actuators()):
        actuator = plant.get_joint_actuator(JointActuatorIndex(i))
        if actuator.model_instance() == hand_instance:
            actuator.set_controller_gains(gains)
