"""`StationModel`: on hardware, the scenario's plant posed from what the robot measures."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import FramePoseVector
from pydrake.math import RigidTransform
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from dexdrake import arm, hand
from dexdrake.systems.robotiq_3f_driver import CONTACT_CLOSING, MOVING, STATUS_INDEX, STATUS_SIZE

# At least this many of the fingers A, B, C must report contact while closing (gDT = 2) for the hand to hold.
HOLDING_FINGERS = 2


@dc.dataclass(frozen=True)
class _Estimate:
    # Body index -> X_WO (4x4) of every free object where it was last known.
    X_WO: tuple = ()
    # X_PO (4x4) of the target in the palm frame while the hand holds it; None otherwise.
    X_PO: np.ndarray | None = None


class StationModel(LeafSystem):
    """The station's plant (a model, not simulated) posed from the measured arm and hand positions.

    .. pydrake_system::

        name: StationModel
        input_ports:
        - iiwa.position_measured
        - iiwa.velocity_estimated
        - hand.state
        output_ports:
        - body_poses
        - plant_state
        - geometry_pose
        - <camera>.X_WB (one per camera)

    ``plant`` is a finalized MultibodyPlant built from the scenario exactly as the simulated station
    builds its own (same bodies, same indices), registered with the interface's SceneGraph but not in
    the diagram. The arm joints come from ``iiwa.position_measured`` / ``iiwa.velocity_estimated``
    (rad, rad/s), the hand joints from the positions in ``hand.state`` (gPO*, through
    ``dexdrake.hand.command_to_joints``). Free objects stay at their scenario poses, except the target
    while the hand holds it: from the periodic event (every ``period`` s) at which at least two fingers
    report contact while closing (gDT = 2) the target moves with the palm, until fewer than two are in
    contact or still closing (they reached their request: the object is gone, or the hand opens); then
    it stays where it was. That estimate is abstract state. ``body_poses`` (X_WB of
    every body), ``plant_state`` ([q, v], the simulated station's size) and ``geometry_pose`` (for the
    SceneGraph) follow; ``<camera>.X_WB`` is the pose of a camera's sensor body B (its parent body's pose
    composed with the fixed ``X_PB`` given per camera in ``camera_bodies``), as the simulated station's
    ``<camera>.X_WC`` (an RgbdSensor's body pose) is.
    """

    def __init__(self, plant, *, iiwa_instance, hand_instance, target_body_index: int | None,
                 camera_bodies: dict | None = None, period: float = 0.01):
        super().__init__()
        self._plant = plant
        self._iiwa = iiwa_instance
        self._hand = hand_instance
        self._target = None if target_body_index is None else int(target_body_index)
        self._palm = int(plant.GetBodyByName(hand.PALM_BODY, hand_instance).index())
        self._hand_joints = []
        for i, name in enumerate(hand.JOINT_NAMES):
            joint = plant.GetJointByName(name, hand_instance)
            if joint.num_positions() == 1:
                self._hand_joints.append((i, joint))
        # A scratch context: every calc sets all of its positions first, so nothing carries over.
        self._scratch = plant.CreateDefaultContext()
        free_bodies = sorted(plant.GetFloatingBaseBodies(), key=int)
        self._initial = _Estimate(X_WO=tuple((int(b), plant.get_body(b).EvalPoseInWorld(self._scratch).GetAsMatrix4())
                                             for b in free_bodies))
        self._q_port = self.DeclareVectorInputPort("iiwa.position_measured", arm.NUM_JOINTS)
        self._v_port = self.DeclareVectorInputPort("iiwa.velocity_estimated", arm.NUM_JOINTS)
        self._hand_port = self.DeclareVectorInputPort("hand.state", STATUS_SIZE)
        self._estimate_index = self.DeclareAbstractState(AbstractValue.Make(self._initial))
        self.DeclareAbstractOutputPort("body_poses", lambda: AbstractValue.Make([RigidTransform()] * plant.num_bodies()),
                                       self._calc_body_poses)
        self.DeclareVectorOutputPort("plant_state", BasicVector(plant.num_multibody_states()), self._calc_plant_state)
        self.DeclareAbstractOutputPort("geometry_pose", lambda: AbstractValue.Make(FramePoseVector()),
                                       self._calc_geometry_pose)
        for name, (body_index, X_PB) in (camera_bodies or {}).items():
            self.DeclareAbstractOutputPort(
                f"{name}.X_WB", lambda: AbstractValue.Make(RigidTransform()),
                lambda context, output, b=int(body_index), X=RigidTransform(X_PB):
                    output.set_value(self._posed(context)[b] @ X))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    # -- the model --------------------------------------------------------------------------------

    def _hand_joint_values(self, context) -> np.ndarray:
        state = np.asarray(self._hand_port.Eval(context), dtype=float)
        counts = [state[STATUS_INDEX[f"gPO{a}"]] for a in "ABCS"]
        return hand.command_to_joints(*counts)

    def _fingers_holding(self, context, holding: bool) -> bool:
        """Starts holding when two fingers report contact while closing (gDT = 2); keeps holding while two
        are still in contact or moving (a finger that moves on while closing has not lost the object
        yet); stops when that is no longer so (fingers at their request: the object is gone; or
        opening)."""
        state = np.asarray(self._hand_port.Eval(context), dtype=float)
        detection = [int(round(state[STATUS_INDEX[f"gDT{a}"]])) for a in "ABC"]
        if state[STATUS_INDEX["gACT"]] != 1:
            return False
        if not holding:
            return sum(d == CONTACT_CLOSING for d in detection) >= HOLDING_FINGERS
        return sum(d in (CONTACT_CLOSING, MOVING) for d in detection) >= HOLDING_FINGERS

    def _set_context(self, context, estimate: _Estimate | None = None):
        plant, scratch = self._plant, self._scratch
        plant.SetPositions(scratch, self._iiwa, np.asarray(self._q_port.Eval(context), dtype=float))
        plant.SetVelocities(scratch, self._iiwa, np.asarray(self._v_port.Eval(context), dtype=float))
        q_hand = self._hand_joint_values(context)
        for i, joint in self._hand_joints:
            joint.set_angle(scratch, float(q_hand[i]))
        estimate = estimate or context.get_abstract_state(self._estimate_index).get_value()
        for body_index, X_WO in estimate.X_WO:
            plant.SetFreeBodyPose(scratch, plant.get_body(_body_index(body_index)), RigidTransform(X_WO))
        if estimate.X_PO is not None and self._target is not None:
            X_WP = plant.get_body(_body_index(self._palm)).EvalPoseInWorld(scratch)
            plant.SetFreeBodyPose(scratch, plant.get_body(_body_index(self._target)), X_WP @ RigidTransform(estimate.X_PO))
        return scratch

    def _posed(self, context) -> list:
        scratch = self._set_context(context)
        return list(self._plant.get_body_poses_output_port().Eval(scratch))

    def _update(self, context, state):
        if self._target is None:
            return EventStatus.DidNothing()
        estimate = context.get_abstract_state(self._estimate_index).get_value()
        holding = self._fingers_holding(context, estimate.X_PO is not None)
        if (estimate.X_PO is not None) == holding:
            return EventStatus.DidNothing()
        poses = self._posed(context)
        X_WP, X_WO = poses[self._palm], poses[self._target]
        others = tuple((b, X) for b, X in estimate.X_WO if b != self._target)
        if holding:
            new = _Estimate(X_WO=others + ((self._target, X_WO.GetAsMatrix4()),),
                            X_PO=(X_WP.inverse() @ X_WO).GetAsMatrix4())
        else:
            new = _Estimate(X_WO=others + ((self._target, X_WO.GetAsMatrix4()),), X_PO=None)
        state.get_mutable_abstract_state(self._estimate_index).set_value(new)
        return EventStatus.Succeeded()

    # -- outputs ----------------------------------------------------------------------------------

    def _calc_body_poses(self, context, output):
        output.set_value(self._posed(context))

    def _calc_plant_state(self, context, output):
        scratch = self._set_context(context)
        output.SetFromVector(self._plant.GetPositionsAndVelocities(scratch))

    def _calc_geometry_pose(self, context, output):
        scratch = self._set_context(context)
        output.set_value(self._plant.get_geometry_pose_output_port().Eval(scratch))


def _body_index(index: int):
    return BodyIndex(int(index))
