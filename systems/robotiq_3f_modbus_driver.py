"""`Robotiq3FModbusDriver`: the real Robotiq 3F behind the simulated driver's ports, over Modbus TCP."""

from __future__ import annotations

import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from dexdrake.hardware.robotiq_modbus import Robotiq3FLink
from dexdrake.systems.robotiq_3f_driver import COMMAND_SIZE, STATUS_SIZE, Robotiq3FDriver

# The status counts as stale when no read succeeded for this many driver periods (and at least twice
# the Modbus timeout).
STALE_PERIODS = 5


class Robotiq3FModbusDriver(LeafSystem):
    """Sends ``command`` to a Robotiq 3F over Modbus TCP and reports its status registers as ``status``.

    .. pydrake_system::

        name: Robotiq3FModbusDriver
        input_ports:
        - command
        output_ports:
        - status
        - fault

    ``command`` is the 13-vector of ``dexdrake.systems.robotiq_3f_driver`` (rPR / rSP / rFR of A, B, C,
    S and rMOD; counts 0-255); ``status`` the same 22-vector of decoded status registers the simulated
    driver outputs (all zeros until the first read); ``fault`` a one-line string, "" while the link is
    healthy, else what is wrong (connection lost or timed out and reconnecting, activation not done, a
    gripper fault gFLT by name, motion requests stopped after a loss).

    The Modbus I/O runs on a `dexdrake.hardware.robotiq_modbus.Robotiq3FLink` thread (started by the
    initialization event) so the diagram never waits on the network: every ``status_period`` s a
    periodic event hands the command to the link and copies the link's latest status and fault into
    the discrete / abstract state the outputs read. The link reads the status every period and writes
    only after a successful read, and only the requests that changed.
    """

    def __init__(self, config: Robotiq3FDriver, *, link: Robotiq3FLink | None = None):
        super().__init__()
        self._config = config
        period = max(float(config.status_period), 0.01)
        self._period = period
        self._link = link or Robotiq3FLink(
            config.hostname, config.port, config.unit_id, period=period, timeout=config.modbus_timeout,
            reconnect_delay=config.reconnect_delay, reconnect_delay_max=config.reconnect_delay_max,
            activation_timeout=config.activation_timeout,
        )
        self._stale_after = max(STALE_PERIODS * period, 2.0 * config.modbus_timeout)
        self._command_port = self.DeclareVectorInputPort("command", COMMAND_SIZE)
        self._status_index = self.DeclareDiscreteState(np.zeros(STATUS_SIZE))
        self._fault_index = self.DeclareAbstractState(AbstractValue.Make(""))
        self.DeclareStateOutputPort("status", self._status_index)
        self.DeclareStateOutputPort("fault", self._fault_index)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    @property
    def link(self) -> Robotiq3FLink:
        return self._link

    def _initialize(self, context, state):
        self._link.start()
        return self._update(context, state)

    def _update(self, context, state):
        if self._command_port.HasValue(context):
            self._link.set_command(self._command_port.Eval(context))
        snapshot = self._link.snapshot()
        fault = snapshot.fault
        if snapshot.status is not None:
            state.get_mutable_discrete_state(self._status_index).set_value(snapshot.status.to_state_vector())
            age = time.monotonic() - snapshot.status_time
            if not fault and age > self._stale_after:
                fault = f"hand (Modbus {self._link.address}): no status for {age:.2f} s; reconnecting"
        state.get_mutable_abstract_state(self._fault_index).set_value(fault)
        return EventStatus.Succeeded()

    def close(self) -> None:
        """Stops the link's thread and closes its connection."""
        self._link.stop()

    @staticmethod
    def AddToBuilder(*, builder, config: Robotiq3FDriver, name: str = "hand.driver") -> "Robotiq3FModbusDriver":
        """Adds a driver for the hand at ``config.hostname:config.port``; the caller exports its ports."""
        return builder.AddNamedSystem(name, Robotiq3FModbusDriver(config))

