"""`IiwaCommandGuard`: what stands between the controller's iiwa targets and IIWA_COMMAND on hardware."""

from __future__ import annotations

import time

import numpy as np
from drake import lcmt_iiwa_status
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from dexdrake import arm

# Discrete state layout: [have_status, armed, latched, last_utime, last_new_wall, last_check_wall, q_out(7),
# q_prev(7), v_out(7)].
_HAVE, _ARMED, _LATCHED, _UTIME, _WALL, _CHECK = range(6)
_Q_OUT = slice(6, 13)
_Q_PREV = slice(13, 20)
_V_OUT = slice(20, 27)
_SIZE = 27


def _empty_status():
    return lcmt_iiwa_status()


class IiwaCommandGuard(LeafSystem):
    """Passes checked iiwa position targets on, and holds the arm when the robot's status goes stale.

    .. pydrake_system::

        name: IiwaCommandGuard
        input_ports:
        - position
        - iiwa_status
        output_ports:
        - position
        - velocity_commanded
        - fault

    ``position`` in is the controller's target (7,), rad; ``iiwa_status`` the last ``lcmt_iiwa_status``
    received on IIWA_STATUS (a Python LCM message; ``num_joints`` 0 until the first). ``position`` out
    goes to Drake's IiwaCommandSender; ``velocity_commanded`` (7,) rad/s is its finite difference;
    ``fault`` is "" while all is well, else one line naming the problem.

    Every ``period`` s (the status period) a periodic event checks, in order: that a status arrived at
    all; that a new one (a changed ``utime``) arrived within ``timeout_periods`` periods of wall-clock
    time (Drake's iiwa status comes every 5 ms; when this event itself ran late by more than that, the
    window restarts: a stalled controller is not a stale robot); and that the target is within every
    joint's position limits and moves no faster than its velocity limit (``velocity_limits``, rad/s)
    over the period (a target within one period's motion of the measured position is a hold and always
    passes). The first failure latches: from then on ``position`` is the last measured position
    (no new targets are sent) and ``fault`` says why, naming the joint for a refused command. Before the
    first periodic event ``position`` is the measured position of the status.
    """

    def __init__(self, *, period: float = 0.005, timeout_periods: float = 3.0, velocity_limits=None,
                 position_lower=None, position_upper=None, clock=time.monotonic):
        super().__init__()
        self._period = float(period)
        self._timeout_periods = float(timeout_periods)
        self._timeout = self._period * self._timeout_periods
        self._velocity_limits = np.asarray(arm.VELOCITY_LIMITS if velocity_limits is None else velocity_limits, float)
        self._lower = np.asarray(arm.POSITION_LOWER_LIMITS if position_lower is None else position_lower, float)
        self._upper = np.asarray(arm.POSITION_UPPER_LIMITS if position_upper is None else position_upper, float)
        self._clock = clock
        self._position_port = self.DeclareVectorInputPort("position", arm.NUM_JOINTS)
        self._status_port = self.DeclareAbstractInputPort("iiwa_status", AbstractValue.Make(_empty_status()))
        self._state_index = self.DeclareDiscreteState(np.zeros(_SIZE))
        self._fault_index = self.DeclareAbstractState(AbstractValue.Make(""))
        self.DeclareVectorOutputPort("position", BasicVector(arm.NUM_JOINTS), self._calc_position,
                                     prerequisites_of_calc={self.all_state_ticket(), self._status_port.ticket()})
        self.DeclareVectorOutputPort("velocity_commanded", BasicVector(arm.NUM_JOINTS),
                                     lambda context, output: output.SetFromVector(self._x(context)[_V_OUT]),
                                     prerequisites_of_calc={self.all_state_ticket()})
        self.DeclareStateOutputPort("fault", self._fault_index)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._update)

    def _x(self, context) -> np.ndarray:
        return context.get_discrete_state(self._state_index).get_value()

    def _status(self, context):
        return self._status_port.Eval(context) if self._status_port.HasValue(context) else _empty_status()

    @staticmethod
    def _measured(status) -> np.ndarray:
        if status.num_joints != arm.NUM_JOINTS:
            return np.zeros(arm.NUM_JOINTS)
        return np.asarray(status.joint_position_measured, dtype=float)

    def _initialize(self, context, state):
        status = self._status(context)
        x = np.zeros(_SIZE)
        if status.num_joints == arm.NUM_JOINTS:
            x[_HAVE], x[_UTIME], x[_WALL] = 1.0, float(status.utime), self._clock()
            x[_CHECK] = x[_WALL]
            x[_Q_OUT] = x[_Q_PREV] = self._measured(status)
            fault = ""
        else:
            fault = "iiwa: no IIWA_STATUS received yet"
        state.get_mutable_discrete_state(self._state_index).set_value(x)
        state.get_mutable_abstract_state(self._fault_index).set_value(fault)
        return EventStatus.Succeeded()

    def _latch(self, state, x, q_hold, fault: str):
        x[_LATCHED] = 1.0
        x[_Q_OUT] = q_hold
        x[_V_OUT] = 0.0
        state.get_mutable_discrete_state(self._state_index).set_value(x)
        state.get_mutable_abstract_state(self._fault_index).set_value(fault)
        return EventStatus.Succeeded()

    def _update(self, context, state):
        x = self._x(context).copy()
        if x[_LATCHED]:
            return EventStatus.DidNothing()
        status = self._status(context)
        now = self._clock()
        if status.num_joints != arm.NUM_JOINTS:
            state.get_mutable_abstract_state(self._fault_index).set_value("iiwa: no IIWA_STATUS received yet")
            return EventStatus.Succeeded()
        measured = self._measured(status)
        if x[_HAVE] and now - x[_CHECK] > self._timeout:
            # This process itself did not run for a while (its messages were not read meanwhile):
            # the robot gets a fresh window from now rather than a verdict on our own stall.
            x[_WALL] = now
        x[_CHECK] = now
        if not x[_HAVE] or float(status.utime) != x[_UTIME]:
            if not x[_HAVE]:
                x[_Q_OUT] = x[_Q_PREV] = measured
            x[_HAVE], x[_UTIME], x[_WALL] = 1.0, float(status.utime), now
        age = now - x[_WALL]
        if age > self._timeout:
            return self._latch(state, x, measured, (
                f"iiwa: no new IIWA_STATUS for {age:.3f} s (more than {self._timeout_periods:g} status periods "
                f"of {1e3 * self._period:g} ms); holding the last measured position and sending no new targets"))
        q = np.asarray(self._position_port.Eval(context), dtype=float)
        q_previous = x[_Q_PREV] if x[_ARMED] else measured
        for j, name in enumerate(arm.JOINT_NAMES):
            if not np.isfinite(q[j]) or not self._lower[j] <= q[j] <= self._upper[j]:
                return self._latch(state, x, measured, (
                    f"iiwa: command refused: {name} position {q[j]:.3f} rad is outside its limits "
                    f"[{self._lower[j]:.3f}, {self._upper[j]:.3f}]; holding the last measured position"))
            speed = abs(q[j] - q_previous[j]) / self._period
            # A target where the arm already is (a hold after a stop) moves nothing: never refused.
            holding = abs(q[j] - measured[j]) <= self._velocity_limits[j] * self._period
            if speed > self._velocity_limits[j] * (1.0 + 1e-6) and not holding:
                return self._latch(state, x, measured, (
                    f"iiwa: command refused: {name} would move at {speed:.2f} rad/s, above its limit "
                    f"{self._velocity_limits[j]:.2f} rad/s; holding the last measured position"))
        x[_V_OUT] = (q - q_previous) / self._period
        x[_Q_OUT] = q
        x[_Q_PREV] = q
        x[_ARMED] = 1.0
        state.get_mutable_discrete_state(self._state_index).set_value(x)
        state.get_mutable_abstract_state(self._fault_index).set_value("")
        return EventStatus.Succeeded()

    def _calc_position(self, context, output):
        x = self._x(context)
        if x[_ARMED] or x[_LATCHED]:
            output.SetFromVector(x[_Q_OUT])
        else:
            output.SetFromVector(self._measured(self._status(context)))
