"""`Robotiq3FEmulatorBridge`: the simulated station's hand behind the Modbus emulator (sim-hardware)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from dexdrake import hand
from dexdrake.systems.robotiq_3f_driver import COMMAND_SIZE, STATUS_SIZE, make_command


class Robotiq3FEmulatorBridge(LeafSystem):
    """Feeds an emulator's targets to the station's hand and the station's hand status to the emulator.

    .. pydrake_system::

        name: Robotiq3FEmulatorBridge
        input_ports:
        - hand.state
        output_ports:
        - hand.command

    ``backend`` is a `dexdrake.hardware.robotiq_emulator.StationHand` shared with the emulator's
    server thread. ``hand.command`` (13,) is what the emulated hand's firmware requests now (the
    request in effect once activated with rGTO = 1, else the current positions: the fingers hold);
    it is recomputed at every time step. A periodic publish event every ``period`` s hands
    ``hand.state`` (22,) to the backend, which the emulator's status registers report.
    """

    def __init__(self, backend, *, period: float = 0.01):
        super().__init__()
        self._backend = backend
        self._default = make_command(np.clip(hand.joints_to_command(hand.OPEN), 0.0, 255.0), speed=128, force=128)
        self._state_port = self.DeclareVectorInputPort("hand.state", STATUS_SIZE)
        self.DeclareVectorOutputPort("hand.command", BasicVector(COMMAND_SIZE),
                                     lambda context, output: output.SetFromVector(
                                         self._backend.station_command(self._default)),
                                     prerequisites_of_calc={self.time_ticket()})
        self.DeclarePeriodicPublishEvent(period, 0.0, self._push)
        self.DeclareInitializationPublishEvent(self._push)

    def _push(self, context):
        self._backend.push_state(self._state_port.Eval(context))
        return EventStatus.Succeeded()
