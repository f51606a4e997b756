"""`FaultCollector`: the non-empty fault lines of several sources, joined, as the station's ``faults`` port."""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem


class FaultCollector(LeafSystem):
    """Joins one-line fault strings ("" = no fault) into the first non-empty one.

    .. pydrake_system::

        name: FaultCollector
        input_ports:
        - <name> (one per source, in the order given)
        output_ports:
        - faults

    Inputs are abstract ``str`` values; ``faults`` joins the non-empty ones in port order with "; ", or
    is "" (an unconnected input counts as ""). Recomputed when an input changes.
    """

    def __init__(self, names):
        super().__init__()
        self._ports = [self.DeclareAbstractInputPort(name, AbstractValue.Make("")) for name in names]
        self.DeclareAbstractOutputPort("faults", lambda: AbstractValue.Make(""), self._calc,
                                       prerequisites_of_calc={self.all_input_ports_ticket()})

    def _calc(self, context, output):
        values = [port.Eval(context) for port in self._ports if port.HasValue(context)]
        output.set_value("; ".join(value for value in values if value))
