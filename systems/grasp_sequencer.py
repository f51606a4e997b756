"""`GraspSequencer`: the pick state machine that plays an `ApproachPlan` on the arm and the hand."""

from __future__ import annotations

import dataclasses as dc
import enum

import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.systems.framework import EventStatus, LeafSystem

from dexdrake import arm, hand
from dexdrake.systems.robotiq_3f_driver import COMMAND_SIZE, make_command


class Phase(enum.IntEnum):
    """The sequencer's phases, in order (the ``phase`` output carries the integer value)."""

    WAIT_FOR_PLAN = 0
    MOVE_TO_PREGRASP = 1
    APPROACH = 2
    CLOSE_HAND = 3
    LIFT = 4
    HOLD = 5
    DONE = 6
    FAILED = 7


@dc.dataclass(frozen=True)
class SequencerState:
    """The sequencer's abstract state: the phase, when the planned motion started (s, simulation time),
    the arm positions held while there is no motion (7,), and why it failed ("" unless FAILED)."""

    phase: Phase = Phase.WAIT_FOR_PLAN
    motion_start_time: float | None = None
    q_hold: np.ndarray | None = None
    reason: str = ""


@dc.dataclass
class SequencerOptions:
    """Hand command bytes (0-255) of the Robotiq 3F for the preshape and the close."""

    # Finger speed while moving to the preshape (rSP*).
    preshape_speed: int = 128
    # Finger speed while closing on the object.
    close_speed: int = 128
    # Grip force when closing (rFR*; 0 = 15 N, 255 = 60 N per finger).
    close_force: int = 128
    # Finger position request when closing (rPR* of A, B, C; 255 = fully closed).
    close_position: int = 255


class GraspSequencer(LeafSystem):
    """Moves to the pre-grasp, approaches, closes the hand, lifts and holds, following the plan.

    .. pydrake_system::

        name: GraspSequencer
        input_ports:
        - plan
        - iiwa.position_measured
        output_ports:
        - iiwa.position
        - hand.command
        - phase
        - status

    ``plan`` is the ApproachPlanner's output (None until planned, then a `dexdrake.planning.ApproachPlan`);
    ``iiwa.position_measured`` (7,) rad is read once, at initialization, as the position to hold while
    waiting. ``iiwa.position`` (7,) rad is the plan's trajectory sampled at the time since the motion
    started (the held position while waiting or after a failure); ``hand.command`` is the Robotiq 3F
    command (13,) of dexdrake.systems.robotiq_3f_driver: the hand opens while waiting, goes to the
    chosen grasp's preshape from the start of the motion and closes (``SequencerOptions``) from the
    grasp time on; ``phase`` (1,) is the `Phase` as a number, ``status`` the `SequencerState`.

    The phase lives in abstract state and changes only in the periodic update (every ``period`` s):
    WAIT_FOR_PLAN until a plan arrives, then FAILED (no reachable grasp; the reason is the plan's
    message) or MOVE_TO_PREGRASP -> APPROACH -> CLOSE_HAND -> LIFT -> HOLD -> DONE at the plan's knot
    times.
    """

    def __init__(self, options: SequencerOptions | None = None, *, period: float = 0.01):
        super().__init__()
        self._options = options or SequencerOptions()
        self._plan_port = self.DeclareAbstractInputPort("plan", Value[object](None))
        self._measured_port = self.DeclareVectorInputPort("iiwa.position_measured", arm.NUM_JOINTS)
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(SequencerState()))
        self.DeclareVectorOutputPort("iiwa.position", arm.NUM_JOINTS, self._calc_iiwa_position,
                                     prerequisites_of_calc={self.time_ticket(), self.all_state_ticket(),
                                                            self._plan_port.ticket()})
        self.DeclareVectorOutputPort("hand.command", COMMAND_SIZE, self._calc_hand_command,
                                     prerequisites_of_calc={self.all_state_ticket(), self._plan_port.ticket()})
        self.DeclareVectorOutputPort("phase", 1, self._calc_phase, prerequisites_of_calc={self.all_state_ticket()})
        self.DeclareStateOutputPort("status", self._state_index)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    # -- state -------------------------------------------------------------------------------------

    def _state(self, context) -> SequencerState:
        return context.get_abstract_state(self._state_index).get_value()

    def _initialize(self, context, state):
        q_hold = np.array(self._measured_port.Eval(context), dtype=float)
        state.get_mutable_abstract_state(self._state_index).set_value(SequencerState(q_hold=q_hold))
        return EventStatus.Succeeded()

    @staticmethod
    def phase_at(plan, elapsed: float) -> Phase:
        """The motion phase ``elapsed`` seconds after the start of a successful plan's trajectory."""
        trajectory = plan.trajectory
        for phase, end in ((Phase.MOVE_TO_PREGRASP, trajectory.pregrasp_time), (Phase.APPROACH, trajectory.grasp_time),
                           (Phase.CLOSE_HAND, trajectory.close_end_time), (Phase.LIFT, trajectory.lift_time),
                           (Phase.HOLD, trajectory.end_time)):
            if elapsed < end:
                return phase
        return Phase.DONE

    def _update(self, context, state):
        current = self._state(context)
        if current.phase in (Phase.DONE, Phase.FAILED):
            return EventStatus.DidNothing()
        plan = self._plan_port.Eval(context) if self._plan_port.HasValue(context) else None
        now = context.get_time()
        if current.phase == Phase.WAIT_FOR_PLAN:
            if plan is None:
                return EventStatus.DidNothing()
            if not plan.success:
                new = dc.replace(current, phase=Phase.FAILED, reason=plan.message)
            else:
                new = dc.replace(current, phase=Phase.MOVE_TO_PREGRASP, motion_start_time=now)
        else:
            phase = self.phase_at(plan, now - current.motion_start_time)
            if phase == current.phase:
                return EventStatus.DidNothing()
            new = dc.replace(current, phase=phase)
        state.get_mutable_abstract_state(self._state_index).set_value(new)
        return EventStatus.Succeeded()

    # -- outputs -----------------------------------------------------------------------------------

    def _calc_iiwa_position(self, context, output):
        current = self._state(context)
        if current.motion_start_time is None:
            q = current.q_hold if current.q_hold is not None else self._measured_port.Eval(context)
        else:
            plan = self._plan_port.Eval(context)
            q = plan.trajectory.value(context.get_time() - current.motion_start_time)
        output.SetFromVector(q)

    def _calc_hand_command(self, context, output):
        options = self._options
        current = self._state(context)
        if current.motion_start_time is None:
            output.SetFromVector(make_command(np.clip(hand.joints_to_command(hand.OPEN), 0, 255),
                                              speed=options.preshape_speed))
            return
        preshape = np.clip(hand.joints_to_command(self._plan_port.Eval(context).hand_joints), 0.0, 255.0)
        if current.phase in (Phase.MOVE_TO_PREGRASP, Phase.APPROACH):
            command = make_command(preshape, speed=options.preshape_speed)
        else:
            position = np.array([options.close_position] * 3 + [preshape[3]], dtype=float)
            command = make_command(position, speed=options.close_speed, force=options.close_force)
        output.SetFromVector(command)

    def _calc_phase(self, context, output):
        output.SetAtIndex(0, float(self._state(context).phase))

    @staticmethod
    def AddToBuilder(*, builder, plan_port=None, station=None, iiwa_position_port=None,
                     options: SequencerOptions | None = None, period: float = 0.01,
                     name: str = "grasp_sequencer") -> "GraspSequencer":
        """Adds a GraspSequencer; connects ``plan_port`` and, with ``station``, its iiwa.position_measured
        (or ``iiwa_position_port``) in, and the sequencer's iiwa.position and hand.command to the
        station's inputs of the same names."""
        sequencer = builder.AddNamedSystem(name, GraspSequencer(options, period=period))
        if plan_port is not None:
            builder.Connect(plan_port, sequencer.GetInputPort("plan"))
        if iiwa_position_port is None and station is not None:
            iiwa_position_port = station.GetOutputPort("iiwa.position_measured")
        if iiwa_position_port is not None:
            builder.Connect(iiwa_position_port, sequencer.GetInputPort("iiwa.position_measured"))
        if station is not None:
            builder.Connect(sequencer.GetOutputPort("iiwa.position"), station.GetInputPort("iiwa.position"))
            builder.Connect(sequencer.GetOutputPort("hand.command"), station.GetInputPort("hand.command"))
        return sequencer
