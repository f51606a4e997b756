"""`GraspSequencer`: the pick state machine that plays an `ApproachPlan` on the arm and the hand."""

from __future__ import annotations

import dataclasses as dc
import enum

import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.systems.framework import EventStatus, LeafSystem

from dexdrake import arm, hand
from dexdrake.systems.robotiq_3f_driver import COMMAND_SIZE, STATUS_INDEX, STATUS_SIZE, make_command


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
    """The sequencer's abstract state: the phase, when the planned motion started (s, simulation time;
    moved later while the arm waits for the hand), the arm positions held while there is no motion (7,),
    why it failed ("" unless FAILED), when the current wait for the hand began (s, or None), the hand
    command held after a fault (13,) or None, and when the hand reported closed (s, or None)."""

    phase: Phase = Phase.WAIT_FOR_PLAN
    motion_start_time: float | None = None
    q_hold: np.ndarray | None = None
    reason: str = ""
    wait_start_time: float | None = None
    hand_hold: np.ndarray | None = None
    hand_done_time: float | None = None


@dc.dataclass
class SequencerOptions:
    """Hand command bytes (0-255) of the Robotiq 3F for the preshape and the close."""

    # Finger speed while moving to the preshape (rSP*).
    preshape_speed: int = 128
    # Finger speed while closing on the object. Full speed and force, as the lift trial that labels the
    # training data and judges `dexdrake evaluate` closes (LiftTrialConfig.grip_speed = grip_force = 1).
    close_speed: int = 255
    # Grip force when closing (rFR*; 0 = 15 N, 255 = 60 N per finger).
    close_force: int = 255
    # Finger position request when closing (rPR* of A, B, C; 255 = fully closed).
    close_position: int = 255
    # With a hand.state input: seconds to wait for the hand to report its preshape / its close before
    # the sequence fails. A full stroke takes 2 s at speed 255 and 10 s at speed 0 (the datasheet's
    # 110-22 mm/s); 128 needs about 3.3 s, and the fingers stop only once they have wrapped.
    hand_timeout: float = 10.0
    # With a hand.state input: seconds the arm keeps still after the hand reported closed, before lifting.
    close_settle_time: float = 0.1


class GraspSequencer(LeafSystem):
    """Moves to the pre-grasp, approaches, closes the hand, lifts and holds, following the plan.

    .. pydrake_system::

        name: GraspSequencer
        input_ports:
        - plan
        - iiwa.position_measured
        - hand.state (optional)
        - faults (optional)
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
    times. With ``hand.state`` (the Robotiq 3F status, 22,) connected, the hand, not the clock, decides
    the two hand steps, so the same sequence works on the real hand, whose timing differs: the approach
    starts only once the status echoes the preshape request (gPR*) and the fingers stopped (gSTA != 0),
    and the lift only ``close_settle_time`` after the status echoes the close request and gSTA says the
    fingers stopped (on the object: gSTA 1 / 2, gDT* = 2; or at the request: 3); meanwhile the arm holds
    the knot's pose (the trajectory is rest-to-rest there) and the rest of the trajectory is played
    later by the wait. No such status within ``hand_timeout`` s is FAILED. A non-empty ``faults``
    string (the station's) makes the sequence FAILED with that reason at once: the arm holds the last
    measured position and the hand keeps its last command.
    """

    def __init__(self, options: SequencerOptions | None = None, *, period: float = 0.01):
        super().__init__()
        self._options = options or SequencerOptions()
        self._plan_port = self.DeclareAbstractInputPort("plan", Value[object](None))
        self._measured_port = self.DeclareVectorInputPort("iiwa.position_measured", arm.NUM_JOINTS)
        self._hand_state_port = self.DeclareVectorInputPort("hand.state", STATUS_SIZE)
        self._faults_port = self.DeclareAbstractInputPort("faults", AbstractValue.Make(""))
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

    def _hand_reports(self, context, request) -> bool:
        """Whether hand.state echoes ``request`` (4 counts, A B C S) and its fingers have stopped."""
        status = np.asarray(self._hand_state_port.Eval(context), dtype=float)
        echo = np.array([status[STATUS_INDEX[f"gPR{a}"]] for a in "ABCS"])
        stopped = int(round(status[STATUS_INDEX["gSTA"]])) != 0
        active = status[STATUS_INDEX["gACT"]] == 1 and status[STATUS_INDEX["gIMC"]] == 3
        return bool(active and stopped and np.all(np.abs(echo - np.round(request)) <= 1.0))

    def _fail(self, context, current: SequencerState, reason: str) -> SequencerState:
        return dc.replace(current, phase=Phase.FAILED, reason=reason, motion_start_time=None,
                          q_hold=np.array(self._measured_port.Eval(context), dtype=float),
                          hand_hold=np.array(self.get_output_port(1).Eval(context), dtype=float))

    def _update(self, context, state):
        current = self._state(context)
        if current.phase in (Phase.DONE, Phase.FAILED):
            return EventStatus.DidNothing()
        if self._faults_port.HasValue(context):
            fault = self._faults_port.Eval(context)
            if fault:
                state.get_mutable_abstract_state(self._state_index).set_value(self._fail(context, current, fault))
                return EventStatus.Succeeded()
        plan = self._plan_port.Eval(context) if self._plan_port.HasValue(context) else None
        now = context.get_time()
        if current.phase == Phase.WAIT_FOR_PLAN:
            if plan is None:
                return EventStatus.DidNothing()
            if not plan.success:
                new = dc.replace(current, phase=Phase.FAILED, reason=plan.message)
            else:
                new = dc.replace(current, phase=Phase.MOVE_TO_PREGRASP, motion_start_time=now)
        elif self._hand_state_port.HasValue(context) and current.phase in (Phase.MOVE_TO_PREGRASP, Phase.CLOSE_HAND):
            new = self._wait_for_hand(context, current, plan, now)
            if new is None:
                return EventStatus.DidNothing()
        else:
            phase = self.phase_at(plan, now - current.motion_start_time)
            if phase == current.phase:
                return EventStatus.DidNothing()
            new = dc.replace(current, phase=phase)
        state.get_mutable_abstract_state(self._state_index).set_value(new)
        return EventStatus.Succeeded()

    def _wait_for_hand(self, context, current: SequencerState, plan, now: float) -> SequencerState | None:
        """MOVE_TO_PREGRASP / CLOSE_HAND with the hand's status: leave them when the hand reports done."""
        options = self._options
        trajectory = plan.trajectory
        elapsed = now - current.motion_start_time
        preshape = np.clip(hand.joints_to_command(plan.hand_joints), 0.0, 255.0)
        if current.phase == Phase.MOVE_TO_PREGRASP:
            knot = trajectory.pregrasp_time
            if elapsed < knot:
                return None
            if self._hand_reports(context, preshape):
                return dc.replace(current, phase=Phase.APPROACH, motion_start_time=now - knot, wait_start_time=None)
            return self._wait_or_fail(context, current, now, knot, "its preshape", preshape)
        # CLOSE_HAND: the close request went out when the phase began.
        knot = trajectory.close_end_time
        request = np.array([options.close_position] * 3 + [preshape[3]], dtype=float)
        if current.hand_done_time is None:
            if not self._hand_reports(context, request):
                return self._wait_or_fail(context, current, now, knot, "closed", request, hold=elapsed > knot)
            current = dc.replace(current, hand_done_time=now)
        if now - current.hand_done_time >= options.close_settle_time:
            return dc.replace(current, phase=Phase.LIFT, motion_start_time=now - knot, wait_start_time=None,
                              hand_done_time=None)
        return dc.replace(current, motion_start_time=now - min(elapsed, knot))

    def _wait_or_fail(self, context, current: SequencerState, now: float, knot: float, what: str, request,
                      hold: bool = True) -> SequencerState:
        """Waits for the hand (the arm held at ``knot`` s of the trajectory when ``hold``), or fails after
        ``hand_timeout`` s of waiting."""
        wait_start = current.wait_start_time if current.wait_start_time is not None else now
        if now - wait_start > self._options.hand_timeout:
            status = np.asarray(self._hand_state_port.Eval(context), dtype=float)
            echo = [int(status[STATUS_INDEX[f"gPR{a}"]]) for a in "ABCS"]
            return self._fail(context, current, (
                f"the hand did not report {what} within {self._options.hand_timeout:g} s (gSTA "
                f"{int(status[STATUS_INDEX['gSTA']])}, gPR {echo} for the request {[int(round(r)) for r in request]})"))
        motion_start = now - knot if hold else current.motion_start_time
        return dc.replace(current, wait_start_time=wait_start, motion_start_time=motion_start)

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
        if current.hand_hold is not None:
            output.SetFromVector(current.hand_hold)
            return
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
        """Adds a GraspSequencer; connects ``plan_port`` and, with ``station`` (a `dexdrake.station.Station`),
        its diagram's iiwa.position_measured (or ``iiwa_position_port``), hand.state and faults in, and the
        sequencer's iiwa.position and hand.command to the station's inputs of the same names."""
        diagram = station.diagram if station is not None else None
        sequencer = builder.AddNamedSystem(name, GraspSequencer(options, period=period))
        if plan_port is not None:
            builder.Connect(plan_port, sequencer.GetInputPort("plan"))
        if iiwa_position_port is None and diagram is not None:
            iiwa_position_port = diagram.GetOutputPort("iiwa.position_measured")
        if iiwa_position_port is not None:
            builder.Connect(iiwa_position_port, sequencer.GetInputPort("iiwa.position_measured"))
        if diagram is not None:
            builder.Connect(sequencer.GetOutputPort("iiwa.position"), diagram.GetInputPort("iiwa.position"))
            builder.Connect(sequencer.GetOutputPort("hand.command"), diagram.GetInputPort("hand.command"))
            if diagram.HasOutputPort("hand.state"):
                builder.Connect(diagram.GetOutputPort("hand.state"), sequencer.GetInputPort("hand.state"))
            if diagram.HasOutputPort("faults"):
                builder.Connect(diagram.GetOutputPort("faults"), sequencer.GetInputPort("faults"))
        return sequencer
