"""Adaptive closing of the Robotiq 3-finger hand, as desired joint states for SAP's implicit PD actuators.

The real hand has four actuators (fingers A, B, C and the scissor S, each commanded 0-255). Each finger
closes along a contact-free joint path (``dexdrake.hand.command_to_joints``) at a limited speed; when its
proximal phalanx (joint_1) is blocked by the object, the underactuated linkage keeps closing the
unblocked phalanges (joint_2, then joint_3), and every blocked joint squeezes with a bounded torque.
The scissor joints hold the position their command asks for.
"""

import dataclasses as dc

import numpy as np
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.framework import LeafSystem

from dexdrake import hand

# Finger order of the 4-actuator command vector [A, B, C, S] in terms of FINGER_JOINTS keys is taken
# from hand.command_to_joints itself (see `_finger_joint_rows`), so no finger naming is assumed here.
_MAX_COMMAND = 255.0


@dc.dataclass
class AdaptiveHandControllerConfig:
    """Gains and limits of the adaptive closing (SI units: rad, N·m, s)."""

    # PD stiffness of every finger and scissor joint (N·m/rad), applied by SAP implicitly.
    stiffness: float = 20.0
    # PD damping of every finger and scissor joint (N·m·s/rad); stiffness / damping is the tracking
    # time constant's inverse, torque_limit / damping the free closing speed cap (rad/s).
    damping: float = 0.4
    # Force request in [0, 1] (the force byte / 255). Blocked joints squeeze with
    # ``hand.force_fraction`` of their SDF effort limit: the datasheet's 15 N (0) to 60 N (1) per finger
    # at the distal pad. The PD torque never exceeds the SDF effort limit.
    force: float = 1.0
    # The squeezing fraction that force 0 maps to (the datasheet's 15 N of 60 N).
    min_force_fraction: float = hand.MIN_FORCE_FRACTION
    # How fast the command "drive" moves toward the requested command (counts per second; 255 counts
    # is the full closing stroke). The default is the datasheet's fastest fingertip speed, 110 mm/s
    # (``hand.closing_rate(255)``, about 127 counts/s); ``hand.closing_rate`` maps any speed byte.
    closing_speed: float = float(hand.closing_rate(255))
    # A joint lagging its contact-free target by more than this (rad) counts as blocked; the lag
    # beyond it is passed on to the next phalanx of the same finger.
    blocked_lag: float = 0.1
    # Gain (rad per rad) of passing a blocked joint's lag on to the next phalanx.
    coupling: float = 1.0
    # Period (s) of the drive update (the hand's internal control loop).
    update_period: float = 0.01


class AdaptiveHandController(LeafSystem):
    """Turns a 4-actuator hand command into desired joint states that close the fingers adaptively.

    .. pydrake_system::

        name: AdaptiveHandController
        input_ports:
        - command
        - hand_state
        output_ports:
        - desired_state

    ``command`` is [A, B, C, S] in counts 0-255 (0 open, 255 closed; S is the scissor, 0 wide), or
    closure fractions in [0, 1] when built with ``command_in_counts=False``. ``hand_state`` is the
    plant's state output of the hand's model instance ([q, v], rad and rad/s). ``desired_state`` is
    [qd, vd] for the hand's joint actuators in increasing JointActuatorIndex order, the layout of
    ``MultibodyPlant.get_desired_state_input_port(hand_instance)``; vd is zero, so the PD acts as a
    spring toward qd plus damping.

    The discrete state holds the drive (4 counts, moved toward ``command`` at ``closing_speed``), the
    drive it started from (4), a per-joint preshape offset (12, rad, hand.JOINT_NAMES order) that lets
    the hand start from any preshape and fades out as a finger's drive reaches 255, and the
    ``desired_state`` itself. All are updated every ``update_period`` s (the hand's own control loop,
    100 Hz by default), so ``desired_state`` has no direct feedthrough: each joint's target
    is kept within ``torque / stiffness`` of its measured position, so a blocked joint squeezes with
    that torque and a finger that loses contact cannot snap shut faster than ``torque / damping``.
    Call `ApplyGains` on the plant (before Finalize) so its actuators are PD-controlled with these gains.
    """

    def __init__(self, plant, hand_instance, config: AdaptiveHandControllerConfig | None = None,
                 *, initial_joints: np.ndarray | None = None, command_in_counts: bool = True):
        super().__init__()
        self._config = dc.replace(config) if config is not None else AdaptiveHandControllerConfig()
        self._command_scale = 1.0 if command_in_counts else _MAX_COMMAND
        names = list(hand.JOINT_NAMES)
        self._num_joints = len(names)

        # Where each of the 12 paper-order joints sits in the instance's q and v (fixed joints: -1).
        position_indices = list(plant.GetPositionsFromArray(hand_instance, np.arange(plant.num_positions())))
        velocity_indices = list(plant.GetVelocitiesFromArray(hand_instance, np.arange(plant.num_velocities())))
        self._q_index = np.full(self._num_joints, -1)
        self._v_index = np.full(self._num_joints, -1)
        for i, name in enumerate(names):
            joint = plant.GetJointByName(name, hand_instance)
            if joint.num_positions() == 1:
                self._q_index[i] = position_indices.index(joint.position_start())
                self._v_index[i] = velocity_indices.index(joint.velocity_start())
        self._num_q = len(position_indices)
        self._num_v = len(velocity_indices)

        # Actuator order (desired_state layout) -> paper joint index; and each joint's torque limit.
        actuator_joints = []
        effort = np.zeros(self._num_joints)
        for actuator_index in plant.GetJointActuatorIndices(hand_instance):
            actuator = plant.get_joint_actuator(actuator_index)
            joint_index = names.index(actuator.joint().name())
            actuator_joints.append(joint_index)
            effort[joint_index] = actuator.effort_limit()
        self._actuator_joints = np.array(actuator_joints, dtype=int)
        self._num_actuators = len(actuator_joints)
        self._effort = effort
        self._lower = np.asarray(hand.LOWER_LIMITS, dtype=float)
        self._upper = np.asarray(hand.UPPER_LIMITS, dtype=float)
        self._fingers = _finger_joint_rows()
        self._leash = self._leash_from_config()

        # The contact-free command path, tabulated at every integer count (it is piecewise linear in
        # the command with kinks at integers, so linear interpolation reproduces it exactly).
        self._grid = np.arange(int(_MAX_COMMAND) + 1, dtype=float)
        self._path = np.asarray(hand.command_to_joints(self._grid, self._grid, self._grid, self._grid), dtype=float)
        self._actuator_of_joint = np.full(self._num_joints, -1)
        for actuator, rows in enumerate(self._fingers):
            self._actuator_of_joint[rows] = actuator
        # Per joint: the actuator whose drive it follows (0 for unactuated joints, masked by
        # _actuated), whether it is on the path at all, and whether its preshape offset fades (fingers).
        self._actuated = self._actuator_of_joint >= 0
        self._joint_actuator = np.where(self._actuated, self._actuator_of_joint, 0)
        self._joint_rows = np.arange(self._num_joints)
        self._fades = self._actuated & (self._actuator_of_joint < 3)

        initial_drive, initial_offset = self.preshape_state(initial_joints)
        initial_joints_clipped = (np.zeros(self._num_joints) if initial_joints is None
                                  else hand.clip_to_limits(np.asarray(initial_joints, dtype=float)))
        self._drive_index = self.DeclareDiscreteState(initial_drive)
        self._start_drive_index = self.DeclareDiscreteState(initial_drive.copy())
        self._offset_index = self.DeclareDiscreteState(initial_offset)
        self._desired_index = self.DeclareDiscreteState(self._desired_state_vector(initial_joints_clipped))
        self.DeclareVectorInputPort("command", 4)
        self.DeclareVectorInputPort("hand_state", self._num_q + self._num_v)
        self.DeclareStateOutputPort("desired_state", self._desired_index)
        self.DeclarePeriodicDiscreteUpdateEvent(self._config.update_period, 0.0, self._update)

    # --- set-up helpers ---------------------------------------------------------------------------
    @property
    def config(self) -> AdaptiveHandControllerConfig:
        return dc.replace(self._config)

    def _leash_from_config(self) -> np.ndarray:
        """Largest target lead (rad) per joint: squeezing torque / stiffness."""
        config = self._config
        fraction = config.min_force_fraction + (1.0 - config.min_force_fraction) * float(
            np.clip(config.force, 0.0, 1.0))
        torque = np.where(np.isfinite(self._effort) & (self._effort > 0), self._effort, 0.0) * fraction
        return torque / config.stiffness

    def ApplyGains(self, plant, hand_instance) -> None:
        """Make the hand's actuators SAP PD actuators with this controller's gains (before Finalize)."""
        self.apply_gains(plant, hand_instance, self._config)

    @staticmethod
    def apply_gains(plant, hand_instance, config: AdaptiveHandControllerConfig | None = None) -> None:
        """Static form of `ApplyGains`, usable before the controller exists (the plant is not final)."""
        config = config or AdaptiveHandControllerConfig()
        gains = PdControllerGains(p=config.stiffness, d=config.damping)
        # GetJointActuatorIndices(instance) is empty before Finalize: filter all actuators instead.
        for actuator_index in plant.GetJointActuatorIndices():
            actuator = plant.get_joint_actuator(actuator_index)
            if actuator.model_instance() == hand_instance:
                actuator.set_controller_gains(gains)

    def preshape_state(self, joints: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(drive (4,) counts, offset (12,) rad) that make the contact-free path start at ``joints``."""
        if joints is None:
            return np.zeros(4), np.zeros(self._num_joints)
        joints = hand.clip_to_limits(np.asarray(joints, dtype=float))
        drive = np.clip(np.asarray(hand.joints_to_command(joints), dtype=float), 0.0, _MAX_COMMAND)
        offset = joints - np.asarray(hand.command_to_joints(*drive), dtype=float)
        return drive, offset

    def SetPreshape(self, context, joints: np.ndarray) -> None:
        """Start the fingers from ``joints`` (12,): sets the drive and the preshape offset in ``context``."""
        drive, offset = self.preshape_state(joints)
        context.SetDiscreteState(self._drive_index, drive)
        context.SetDiscreteState(self._start_drive_index, drive.copy())
        context.SetDiscreteState(self._offset_index, offset)
        context.SetDiscreteState(self._desired_index,
                                 self._desired_state_vector(hand.clip_to_limits(np.asarray(joints, dtype=float))))

    # --- dynamics --------------------------------------------------------------------------------
    def _desired_state_vector(self, desired_joints: np.ndarray) -> np.ndarray:
        values = np.zeros(2 * self._num_actuators)
        values[: self._num_actuators] = desired_joints[self._actuator_joints]
        return values

    def _update(self, context, discrete_state):
        """Every ``update_period``: move the drive toward the command, then recompute desired_state."""
        command = np.clip(self.get_input_port(0).Eval(context) * self._command_scale, 0.0, _MAX_COMMAND)
        drive = context.get_discrete_state(self._drive_index).get_value()
        step = self._config.closing_speed * self._config.update_period
        drive = drive + np.clip(command - drive, -step, step)
        discrete_state.get_mutable_vector(self._drive_index).set_value(drive)

        offset = context.get_discrete_state(self._offset_index).get_value()
        start_drive = context.get_discrete_state(self._start_drive_index).get_value()
        state = self.get_input_port(1).Eval(context)
        q = np.zeros(self._num_joints)
        valid = self._q_index >= 0
        q[valid] = state[self._q_index[valid]]
        desired = self.adaptive_targets(self.free_targets(drive, offset, start_drive), q)
        discrete_state.get_mutable_vector(self._desired_index).set_value(self._desired_state_vector(desired))

    def free_targets(self, drive: np.ndarray, offset: np.ndarray, start_drive: np.ndarray) -> np.ndarray:
        """Contact-free joint targets (12,) for a drive (4,): the command path plus the preshape offset,
        which fades linearly from 1 at ``start_drive`` to 0 at full closure (the scissor keeps it)."""
        # Vectorised linear interpolation of the tabulated path (integer-count grid) at each joint's
        # drive; joints no actuator moves (the fixed joint) stay at 0.
        drive = np.clip(np.asarray(drive, dtype=float), 0.0, _MAX_COMMAND)
        x = drive[self._joint_actuator]
        i = np.minimum(x.astype(int), int(_MAX_COMMAND) - 1)
        f = x - i
        q_free = (self._path[i, self._joint_rows] * (1.0 - f) + self._path[i + 1, self._joint_rows] * f)
        q_free = np.where(self._actuated, q_free, 0.0)
        remaining = np.maximum(_MAX_COMMAND - np.asarray(start_drive, dtype=float)[:3], 1e-6)
        finger_fade = np.clip((_MAX_COMMAND - drive[:3]) / remaining, 0.0, 1.0)
        fade = np.where(self._fades, finger_fade[np.minimum(self._joint_actuator, 2)], 1.0)
        return np.clip(q_free + offset * fade, self._lower, self._upper)

    def adaptive_targets(self, target: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Desired joints (12,) from contact-free targets and measured joints (12,), both in rad.

        Per finger, a joint lagging its target by more than ``blocked_lag`` is blocked: its lag beyond
        that passes to the next phalanx (joint_1 -> joint_2 -> joint_3, toward closing). Every target
        is then kept within the leash (squeezing torque / stiffness) of the measured joint.
        """
        config = self._config
        desired = target.copy()
        for finger, rows in enumerate(self._fingers):
            if finger == 3:
                continue
            carry = 0.0
            for row in rows:
                desired[row] = min(target[row] + config.coupling * carry, self._upper[row])
                carry = max(0.0, desired[row] - q[row] - config.blocked_lag)
        return np.clip(desired, q - self._leash, q + self._leash)

    # --- builder ---------------------------------------------------------------------------------
    @staticmethod
    def AddToBuilder(*, builder, plant, hand_instance, config: AdaptiveHandControllerConfig | None = None,
                     initial_joints: np.ndarray | None = None, command_in_counts: bool = True,
                     name: str = "adaptive_hand_controller") -> "AdaptiveHandController":
        """Add the controller and wire hand_state from and desired_state to ``plant``; ``command`` is
        left for the caller. The plant's hand actuators must already carry PD gains (`apply_gains`)."""
        controller = builder.AddSystem(AdaptiveHandController(
            plant, hand_instance, config, initial_joints=initial_joints, command_in_counts=command_in_counts))
        controller.set_name(name)
        builder.Connect(plant.get_state_output_port(hand_instance), controller.GetInputPort("hand_state"))
        builder.Connect(controller.GetOutputPort("desired_state"),
                        plant.get_desired_state_input_port(hand_instance))
        return controller


def _finger_joint_rows() -> list[np.ndarray]:
    """Rows of hand.JOINT_NAMES moved by each of the 4 commands [A, B, C, S], found by probing
    `hand.command_to_joints`; finger rows are ordered joint_1, joint_2, joint_3."""
    names = list(hand.JOINT_NAMES)
    base = np.asarray(hand.command_to_joints(0, 0, 0, 0), dtype=float)
    finger_rows = {}
    for finger_name, joint_names in hand.FINGER_JOINTS.items():
        finger_rows[finger_name] = np.array([names.index(n) for n in joint_names])
    rows = []
    for actuator in range(3):
        command = np.zeros(4)
        command[actuator] = 200.0
        moved = set(np.flatnonzero(np.abs(np.asarray(hand.command_to_joints(*command)) - base) > 1e-9))
        match = [r for r in finger_rows.values() if moved & set(r.tolist())]
        if len(match) != 1:
            raise RuntimeError(f"hand.command_to_joints: command {actuator} moves joints {sorted(moved)}, "
                               "not exactly one finger of hand.FINGER_JOINTS")
        rows.append(match[0])
    command = np.array([0.0, 0.0, 0.0, 200.0])
    scissor = np.flatnonzero(np.abs(np.asarray(hand.command_to_joints(*command)) - base) > 1e-9)
    rows.append(scissor)
    return rows
