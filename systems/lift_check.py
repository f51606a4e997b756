"""`LiftCheck`: did the object rise at least 15 cm and stay in the hand?

The rule is the floating-hand lift trial's (`dexdrake.datagen.lift_trial.LiftTrialConfig`: ``min_rise``,
``max_translation``, ``max_rotation``), so the dataset's labels and the diagram's success agree: the
defaults of `LiftCheckOptions` are read from there, not written twice.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import EventStatus, LeafSystem

from dexdrake import hand
from dexdrake.datagen.lift_trial import LiftTrialConfig
from dexdrake.errors import DexdrakeError

# Phase value (dexdrake.systems.grasp_sequencer.Phase.LIFT) from which the palm->object pose is the
# reference for "stayed in the hand"; kept as a number so this module does not need the sequencer.
LIFT_PHASE = 4
# Phase.FAILED: a failed sequence never sets the reference.
FAILED_PHASE = 7


@dc.dataclass
class LiftCheckOptions:
    """Success thresholds (defaults: the lift trial's, `LiftTrialConfig`)."""

    # The object's origin must rise at least this much (m, world z) above its initial height.
    success_height: float = LiftTrialConfig.min_rise
    # It stays in the hand while its position in the palm frame moves less than this (m) ...
    max_slip_distance: float = LiftTrialConfig.max_translation
    # ... and its orientation relative to the palm turns less than this (rad).
    max_slip_angle: float = LiftTrialConfig.max_rotation
    # Without a ``phase`` input: the in-hand reference is taken when the object has risen this much (m).
    reference_rise: float = 0.01


@dc.dataclass(frozen=True)
class LiftStatus:
    """What LiftCheck saw: ``rise`` (m) of the object above its initial height, the slip in the palm
    frame since the reference (``slip_distance`` m, ``slip_angle`` rad; NaN before the reference),
    ``in_hand`` and ``success`` (rose >= success_height and in hand)."""

    rise: float
    slip_distance: float
    slip_angle: float
    in_hand: bool
    success: bool


@dc.dataclass(frozen=True)
class _LiftState:
    # 4x4 poses: the object's initial X_WO, and the palm->object X_PO reference (None until taken).
    X_WO_initial: np.ndarray | None = None
    X_PO_reference: np.ndarray | None = None


class LiftCheck(LeafSystem):
    """Reports success when the object rose at least ``success_height`` and did not slip in the hand.

    .. pydrake_system::

        name: LiftCheck
        input_ports:
        - body_poses
        - phase (optional)
        output_ports:
        - success
        - status

    ``body_poses`` is a plant's body-pose output (a list of RigidTransform X_WB indexed by body index);
    ``phase`` the GraspSequencer's phase (1,). The object's initial pose X_WO is recorded in abstract
    state at initialization; the in-hand reference X_PO (object in the palm frame) at the first periodic
    event (every ``period`` s) where the phase is LIFT or later (without a phase input: where the object
    has risen ``reference_rise``), i.e. after the hand closed. ``success`` (1,) is 1.0 or 0.0 and
    ``status`` a `LiftStatus`, both from the current poses.
    """

    def __init__(self, object_body_index: int, palm_body_index: int, options: LiftCheckOptions | None = None, *,
                 period: float = 0.01):
        super().__init__()
        self._options = options or LiftCheckOptions()
        self._object = int(object_body_index)
        self._palm = int(palm_body_index)
        self._poses_port = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self._phase_port = self.DeclareVectorInputPort("phase", 1)
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(_LiftState()))
        self.DeclareVectorOutputPort("success", 1, lambda context, output: output.SetAtIndex(
            0, 1.0 if self._status(context).success else 0.0))
        self.DeclareAbstractOutputPort("status", lambda: AbstractValue.Make(LiftStatus(0.0, math.nan, math.nan,
                                                                                    False, False)),
                                       lambda context, output: output.set_value(self._status(context)))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    @classmethod
    def from_plant(cls, plant, object_body_name: str, object_model_name: str | None = None,
                   options: LiftCheckOptions | None = None, *, period: float = 0.01) -> "LiftCheck":
        """A LiftCheck for the named object body and the Robotiq palm of ``plant``."""
        if object_model_name is not None:
            body = plant.GetBodyByName(object_body_name, plant.GetModelInstanceByName(object_model_name))
        elif plant.HasBodyNamed(object_body_name):
            body = plant.GetBodyByName(object_body_name)
        else:
            raise DexdrakeError(f"LiftCheck: the plant has no body named '{object_body_name}'")
        palm = plant.GetBodyByName(hand.PALM_BODY, plant.GetModelInstanceByName(hand.MODEL_NAME))
        return cls(int(body.index()), int(palm.index()), options, period=period)

    def _poses(self, context) -> tuple[RigidTransform, RigidTransform]:
        poses = self._poses_port.Eval(context)
        return poses[self._object], poses[self._palm]

    def _update(self, context, state):
        current = context.get_abstract_state(self._state_index).get_value()
        X_WO, X_WP = self._poses(context)
        if current.X_WO_initial is None:
            new = _LiftState(X_WO_initial=X_WO.GetAsMatrix4())
        elif current.X_PO_reference is None:
            if self._phase_port.HasValue(context):
                ready = LIFT_PHASE <= self._phase_port.Eval(context)[0] < FAILED_PHASE
            else:
                ready = X_WO.translation()[2] - current.X_WO_initial[2, 3] >= self._options.reference_rise
            if not ready:
                return EventStatus.DidNothing()
            new = dc.replace(current, X_PO_reference=(X_WP.inverse() @ X_WO).GetAsMatrix4())
        else:
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(self._state_index).set_value(new)
        return EventStatus.Succeeded()

    def _status(self, context) -> LiftStatus:
        current = context.get_abstract_state(self._state_index).get_value()
        X_WO, X_WP = self._poses(context)
        if current.X_WO_initial is None:
            return LiftStatus(0.0, math.nan, math.nan, False, False)
        rise = float(X_WO.translation()[2] - current.X_WO_initial[2, 3])
        if current.X_PO_reference is None:
            return LiftStatus(rise, math.nan, math.nan, False, False)
        X_PO_reference = RigidTransform(current.X_PO_reference)
        X_PO = X_WP.inverse() @ X_WO
        slip_distance = float(np.linalg.norm(X_PO.translation() - X_PO_reference.translation()))
        slip_angle = float(abs(X_PO_reference.rotation().InvertAndCompose(X_PO.rotation()).ToAngleAxis().angle()))
        in_hand = slip_distance < self._options.max_slip_distance and slip_angle < self._options.max_slip_angle
        return LiftStatus(rise, slip_distance, slip_angle, in_hand, in_hand and rise >= self._options.success_height)

    @staticmethod
    def AddToBuilder(*, builder, station, object_body_name: str, object_model_name: str | None = None,
                     phase_port=None, options: LiftCheckOptions | None = None, period: float = 0.01,
                     name: str = "lift_check") -> "LiftCheck":
        """Adds a LiftCheck for an object of ``station`` (a `dexdrake.station.Station`); connects the
        station's body_poses and ``phase_port`` (the GraspSequencer's phase) when given."""
        check = builder.AddNamedSystem(name, LiftCheck.from_plant(station.plant, object_body_name, object_model_name,
                                                                  options, period=period))
        builder.Connect(station.diagram.GetOutputPort("body_poses"), check.GetInputPort("body_poses"))
        if phase_port is not None:
            builder.Connect(phase_port, check.GetInputPort("phase"))
        return check
