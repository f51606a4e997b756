"""Floating-hand lift trials: place the Robotiq 3F at a grasp, close it adaptively, lift 20 cm, hold.

Frames: W world (z up; the table's top surface is the plane z = 0 and its centre is W's origin), T the
table-top frame of a stable pose (T = W here), O the object frame, G the hand's grasp frame
``palm_link_robotiq`` (+x = approach), P the palm body frame. A grasp is X_OG (4x4) plus 12 joints in
``dexdrake.hand.JOINT_NAMES`` order. The object rests in one of its stable poses, turned by ``yaw``
about W's z: X_WO = Rz(yaw) · X_TO.

The hand hangs on a world-attached gantry (prismatic x, y, z along W's axes, then revolute joints about
W's x, y, z through the palm origin; all zero at the grasp), held by SAP implicit PD actuators; gravity
is off for the hand and the gantry (a stiff arm would hold them). The plant is discrete (SAP) and rebuilt
per trial, which costs milliseconds; nothing is visualised.

The hand is the Robotiq 3F as its datasheet states it (``dexdrake.hand.DATASHEET_*``, measured by
`dexdrake bench hand`): the force request maps onto 15-60 N at the distal pad, the speed request onto
22-110 mm/s at the fingertip, the rubber pads' friction with the objects is about 1. Contact is point
contact by default; ``contact="hydroelastic"`` gives the fingers compliant hydroelastic pads against
rigid hydroelastic objects (the validation reference of docs/trials.md, about 3-4x the cost).

Outcomes:
  ``collision``  the hand penetrates the object or the table at the grasp (nothing simulated);
  ``lifted``     the object rose >= ``min_rise`` and moved less than ``max_translation`` /
                 ``max_rotation`` relative to the palm between the end of closing and the end of holding;
  ``slipped``    it rose at least ``min_slip_rise`` but moved in the hand (or did not rise fully);
  ``dropped``    not held (or it left the table region: squeezed out and thrown).
Every trial also records the paper's criterion, ``risen``: the object rose more than ``min_rise``,
whatever it did in the hand (DexGANGrasp counts a grasp as successful when the object is lifted 15 cm).
"""

from __future__ import annotations

import dataclasses as dc
import functools
import math
import time

import numpy as np
from pydrake.geometry import (
    AddCompliantHydroelasticProperties,
    AddContactMaterial,
    AddRigidHydroelasticProperties,
    Box,
    CollisionFilterDeclaration,
    HalfSpace,
    ProximityProperties,
    Role,
    RoleAssign,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    PdControllerGains,
    PrismaticJoint,
    PrismaticSpring,
    RevoluteJoint,
    SpatialInertia,
    UnitInertia,
)
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from dexdrake import hand
from dexdrake.drake_logging import quiet_half_space_notice
from dexdrake.errors import DexdrakeError
from dexdrake.hand_boxes import lowest_hand_height
from dexdrake.objects.plant import contacts_by_part
from dexdrake.paths import register_package, resolve_package_uri
from dexdrake.systems.adaptive_hand_controller import AdaptiveHandController, AdaptiveHandControllerConfig


quiet_half_space_notice()

OUTCOMES = ("lifted", "slipped", "dropped", "collision")
CONTACT_MODELS = ("point", "hydroelastic")


@dc.dataclass
class LiftTrialConfig:
    """Timing, thresholds and gains of one lift trial (SI units: s, m, rad, N/m)."""

    # Discrete time step of the MultibodyPlant (s); docs/trials.md has the agreement with the converged
    # reference (hydroelastic pads, 1e-3 s) and the costs that chose it.
    time_step: float = 2e-3
    # Contact model: "point" (the default) or "hydroelastic" (compliant pads on the fingers and the
    # palm, rigid hydroelastic objects, point contact between the object and the table).
    contact: str = "point"
    # Hydroelastic modulus (Pa) of the compliant pads and their mesh resolution hint (m), used with
    # contact="hydroelastic" (the pads are rubber over a stiff shell; 1e6 Pa gives mm-scale sinkage).
    pad_hydroelastic_modulus: float = 1.0e6
    pad_resolution_hint: float = 0.01
    # Resolution hint (m) of the objects' rigid hydroelastic meshes (curved shapes), contact="hydroelastic".
    object_resolution_hint: float = 0.005
    # Friction coefficient (static = dynamic) of every hand geometry; None keeps the hand model's own
    # (robotiq_3f.sdf: 1.2, which Drake's combination rule 2·a·b/(a + b) turns into about 1.0 against
    # the objects' default 0.9 / 0.8, the datasheet's rubber pads).
    pad_friction: float | None = None
    # Longest time (s) the fingers get to close before the lift starts (the slowest full stroke at the
    # default speed is 2.0 s). The lift starts earlier, at the first check after
    # ``min_close_duration`` at which every finger joint has moved less than ``settled_speed`` times
    # ``settle_check_period`` since the previous check (the real hand reports "all fingers stopped";
    # the displacement over a check period ignores contact chatter, which instantaneous speeds do not),
    # so no trial lifts a grasp that is still closing. 0.2 rad/s instead of 0.05 changed 1 of 106
    # outcomes and saves 5 % (docs/trials.md).
    close_duration: float = 2.4
    min_close_duration: float = 0.2
    settled_speed: float = 0.2
    settle_check_period: float = 0.05
    # Height (m) the palm rises.
    lift_height: float = 0.2
    # Seconds the lift takes (a smooth cubic, zero speed at both ends).
    lift_duration: float = 0.6
    # Seconds the hand holds still at the top before the outcome is read.
    hold_duration: float = 0.3
    # The object must rise at least this much (m) to count as lifted.
    min_rise: float = 0.15
    # A rise of at least this much (m) that is not a clean lift is `slipped`; less is `dropped`.
    min_slip_rise: float = 0.05
    # Largest motion of the object relative to the palm (m, rad) for a clean lift.
    max_translation: float = 0.02
    max_rotation: float = math.radians(15.0)
    # A hand-object or hand-table penetration deeper than this (m) at the grasp is a `collision`.
    collision_tolerance: float = 1e-3
    # The trial ends early as `dropped` when the object's origin leaves this horizontal radius (m)
    # around its start or falls this far (m) below its start.
    table_region_radius: float = 0.35
    table_region_drop: float = 0.05
    # The trial also ends early as `dropped` once the palm has risen ``left_behind_palm_rise`` (m)
    # while the object's origin has risen less than ``left_behind_rise`` (m): the hand does not hold it.
    left_behind_palm_rise: float = 0.08
    left_behind_rise: float = 0.01
    # Spacing (s) of the checks between simulator advances (table region, left behind, early decision).
    check_period: float = 0.02
    # Decide the outcome before the end of the hold once it cannot change: from
    # ``early_decision_delay`` s after the lift ends, the recent rise / in-hand motion rates (doubled)
    # are extrapolated over the rest of the hold, and the outcome is read when that envelope stays
    # ``early_decision_margin`` (a fraction of each threshold) clear of every threshold.
    early_stop: bool = True
    early_decision_delay: float = 0.1
    early_decision_margin: float = 0.25
    # Grip force request in [0, 1] (the force byte / 255: 0 ~ 15 N, 1 ~ 60 N per finger at the pad).
    grip_force: float = 1.0
    # Closing speed request in [0, 1] (the speed byte / 255: 0 ~ 22 mm/s, 1 ~ 110 mm/s at the tip).
    grip_speed: float = 1.0
    # Finger drive rate (command counts per second) overriding ``grip_speed``; None = from grip_speed
    # through ``hand.closing_rate`` (only the reproduction of earlier trials uses it).
    closing_rate: float | None = None
    # Gantry PD gains: translation (N/m, N·s/m) and rotation (N·m/rad, N·m·s/rad).
    gantry_translation_gains: tuple[float, float] = (2.0e4, 4.0e2)
    gantry_rotation_gains: tuple[float, float] = (2.0e3, 4.0e1)
    # Coulomb friction of the table top (static, dynamic).
    table_friction: tuple[float, float] = (0.9, 0.8)
    # The table's collision geometry: "half_space" (W's z <= 0) or "box" (a 1.2 x 1.2 x 0.05 m box, the
    # earlier trial). Drake's point contact between two boxes is one point pair: an object resting on
    # the box table sank 7-10 mm into it (a 5 cm box 8.1 mm, at any point stiffness), hiding the lower
    # half of a 2 cm flat object from the fingertips; on the half-space it rests within 0.1 mm.
    table_geometry: str = "half_space"
    # Gap (m) the object starts above the table, so it does not start in contact penetration.
    drop_clearance: float = 5e-4
    # Guarded approach (m; 0 = off, the hand is placed at the grasp, as the data generator does): the
    # hand starts this far behind the grasp along its approach axis (-x of G) and moves toward it in
    # ``approach_step`` increments, stopping at the last pose before any hand geometry would penetrate
    # the object or the table (a real arm's move-until-contact); the trial then closes from there. A
    # grasp whose start pose already collides is `collision`. `dexdrake evaluate` uses the paper's
    # 2.5 cm pull-back distance for this, for every method alike.
    approach_distance: float = 0.0
    approach_step: float = 0.002
    # The guarded approach may go on past the grasp (m; 0 = it ends at the grasp at the latest): up to
    # this far beyond X_OG along the approach axis, still stopping at the last pose before contact, so
    # a grasp proposed short of the surface closes from where the hand meets the object, as a real
    # arm's move-until-contact ends at contact rather than at a pose.
    approach_overshoot: float = 0.0
    # Compliant press (m; 0 = off, the gantry holds the hand still while the fingers close): the palm
    # hangs from the gantry on a vertical spring (W's z, ``wrist_stiffness`` N/m, ``wrist_damping``
    # N·s/m), and while the fingers close the gantry's target moves down by ``press_depth`` over
    # ``press_duration`` s, so fingertips that reach the table are pressed onto it (at most
    # stiffness x depth) and slide along it as the fingers close, instead of rising over a low object
    # (the fingertips move on an arc toward the palm). A real arm does it in Cartesian impedance mode.
    # The press applies only when the hand's lowest collision-box corner at the grasp it closes from
    # is at most ``press_below`` (m) above the table (`lowest_hand_height`): fingertips near the table,
    # as when pinching a low object; other grasps close with the hand held still.
    press_depth: float = 0.0
    press_below: float = 0.02
    press_duration: float = 0.8
    wrist_stiffness: float = 1000.0
    wrist_damping: float = 60.0

    def __post_init__(self):
        if self.table_geometry not in ("half_space", "box"):
            raise DexdrakeError(f"lift trial table_geometry must be 'half_space' or 'box', got {self.table_geometry!r}")
        if self.contact not in CONTACT_MODELS:
            raise DexdrakeError(f"lift trial contact must be one of {', '.join(CONTACT_MODELS)}, got {self.contact!r}")
        for name in ("grip_force", "grip_speed"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise DexdrakeError(f"lift trial {name} must be within [0, 1] (the request byte / 255), got {value!r}")
        if not self.time_step > 0.0:
            raise DexdrakeError(f"lift trial time_step must be positive (s), got {self.time_step!r}")
        if not 0.0 <= self.approach_overshoot <= 0.1:
            raise DexdrakeError(f"lift trial approach_overshoot must be within [0, 0.1] m, got {self.approach_overshoot!r}")
        if not 0.0 <= self.press_depth <= 0.05:
            raise DexdrakeError(f"lift trial press_depth must be within [0, 0.05] m, got {self.press_depth!r}")
        if self.press_depth > 0.0 and not (self.wrist_stiffness > 0.0 and self.press_duration > 0.0):
            raise DexdrakeError("lift trial press_depth > 0 needs a positive wrist_stiffness (N/m) and "
                                f"press_duration (s), got {self.wrist_stiffness!r} and {self.press_duration!r}")

    @classmethod
    def previous(cls, **changes) -> "LiftTrialConfig":
        """The trial as it was before the datasheet-faithful hand (2026-12): joint effort caps at half
        of today's (force request 1/3 reproduces them on the fingers), pads of friction 1.0, fingers
        driven at 400 counts/s (~350 mm/s at the tip) and closing for a fixed 1.2 s (the old settle
        test almost never fired), and the box table. `dexdrake bench trials` times it beside the current
        trial."""
        return cls(**{**dict(grip_force=1.0 / 3.0, closing_rate=400.0, pad_friction=1.0, close_duration=1.2,
                              min_close_duration=1.2, table_geometry="box"), **changes})

    @property
    def drive_rate(self) -> float:
        """Finger drive rate (command counts per second) of this trial's speed request."""
        return float(self.closing_rate if self.closing_rate is not None else hand.closing_rate(255.0 * self.grip_speed))

    @property
    def duration(self) -> float:
        """Longest simulated seconds of a non-colliding trial (closing may end earlier)."""
        return self.close_duration + self.lift_duration + self.hold_duration


@dc.dataclass(frozen=True)
class TrialResult:
    """One lift trial. Poses are 4x4 in the object frame O; lengths in m, angles in rad, times in s."""

    outcome: str
    X_OG: np.ndarray
    joints: np.ndarray
    final_joints: np.ndarray
    object_rise: float
    relative_motion_translation: float
    relative_motion_rotation: float
    sim_time: float
    wall_time: float
    # Why the trial ended as it did, in words (deepest penetration pair, early stop, ...).
    note: str = ""
    # How far (m) short of X_OG a guarded approach stopped (LiftTrialConfig.approach_distance); 0 when
    # the hand reached the grasp or no approach was used; negative when it went on past the grasp
    # (LiftTrialConfig.approach_overshoot).
    approach_offset: float = 0.0
    # The paper's success criterion: the object rose more than LiftTrialConfig.min_rise (held in the
    # hand or not); False for collisions.
    risen: bool = False
    # The hand's contacts with the object at the end of the trial, counted per object part ({part:
    # count}; empty for collisions and when nothing touches).
    hand_contacts: dict = dc.field(default_factory=dict)
    # Whether the fingers closed with the compliant press (LiftTrialConfig.press_depth, press_below).
    pressed: bool = False

    @property
    def success(self) -> bool:
        return self.outcome == "lifted"

    def to_json(self) -> dict:
        """A JSON-ready dict (palm_pose is X_OG, row-major 4x4)."""
        return {
            "outcome": self.outcome,
            "palm_pose": np.asarray(self.X_OG).round(6).tolist(),
            "joints": np.asarray(self.joints).round(6).tolist(),
            "final_joints": np.asarray(self.final_joints).round(6).tolist(),
            "object_rise": round(float(self.object_rise), 6),
            "relative_motion_translation": round(float(self.relative_motion_translation), 6),
            "relative_motion_rotation": round(float(self.relative_motion_rotation), 6),
            "sim_time": round(float(self.sim_time), 4),
            "wall_time": round(float(self.wall_time), 4),
            "note": self.note,
            "approach_offset": round(float(self.approach_offset), 4),
            "risen": bool(self.risen),
            "pressed": bool(self.pressed),
        }


def _rotation_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _as_pose(X) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.shape != (4, 4) or not np.all(np.isfinite(X)):
        raise DexdrakeError(f"a grasp pose must be a finite 4x4 matrix, got shape {X.shape}")
    return X


def _rotation_angle(R: np.ndarray) -> float:
    return float(math.acos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


class _TrialScene:
    """The diagram of one trial and handles into it (built by `_build_scene`)."""

    def __init__(self, **fields):
        self.__dict__.update(fields)


def _build_scene(obj, X_WO: np.ndarray, X_WG: np.ndarray, joints: np.ndarray, config: LiftTrialConfig):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=config.time_step, discrete_contact_approximation="sap",
                             contact_model="point" if config.contact == "point" else "hydroelastic_with_fallback"),
        builder)

    # Table: W's z = 0 plane, a half-space (or the earlier 1.2 m box, `table_geometry`).
    table_properties = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(*config.table_friction), properties=table_properties)
    if config.table_geometry == "half_space":
        plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform(), HalfSpace(), "table_top",
                                        table_properties)
    else:
        plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform([0.0, 0.0, -0.025]),
                                        Box(1.2, 1.2, 0.05), "table_top", table_properties)

    object_instance = obj.add_to_plant(plant)
    object_body = plant.GetBodyByName(obj.body_name, object_instance)

    parser = Parser(plant)
    register_package(parser)
    (hand_instance,) = parser.AddModelsFromString(_hand_sdf_text(), "sdf")
    palm = plant.GetBodyByName(hand.PALM_BODY, hand_instance)
    X_PG = plant.GetFrameByName(hand.GRASP_FRAME, hand_instance).GetFixedPoseInBodyFrame()
    X_WP = RigidTransform(X_WG) @ X_PG.inverse()

    # Gantry: world -> x -> y -> z -> roll -> pitch -> yaw bodies; the palm is welded to the last one.
    gantry = plant.AddModelInstance("gantry")
    inertia = SpatialInertia(mass=0.05, p_PScm_E=np.zeros(3), G_SP_E=UnitInertia.SolidSphere(0.02))
    axes = np.eye(3)
    parent_frame = plant.AddFrame(_fixed_frame(plant.world_frame(), RigidTransform(X_WP.translation()),
                                               "gantry_base"))
    joints_added = []
    for i, kind in enumerate(("x", "y", "z", "rx", "ry", "rz")):
        body = plant.AddRigidBody(f"gantry_{kind}", gantry, inertia)
        axis = axes[i % 3]
        if i < 3:
            joint = PrismaticJoint(f"gantry_{kind}", parent_frame, body.body_frame(), axis, damping=0.0)
        else:
            joint = RevoluteJoint(f"gantry_{kind}", parent_frame, body.body_frame(), axis, damping=0.0)
        joints_added.append(plant.AddJoint(joint))
        parent_frame = body.body_frame()
    if config.press_depth > 0.0:
        # The compliant wrist: a prismatic joint along W's z (the gantry's rotations hold at zero) with a
        # spring to its zero position.
        wrist = plant.AddRigidBody("gantry_wrist", gantry, inertia)
        wrist_joint = plant.AddJoint(PrismaticJoint("gantry_wrist", parent_frame, wrist.body_frame(), [0.0, 0.0, 1.0],
                                                    damping=config.wrist_damping))
        plant.AddForceElement(PrismaticSpring(wrist_joint, 0.0, config.wrist_stiffness))
        parent_frame = wrist.body_frame()
    plant.WeldFrames(parent_frame, palm.body_frame(), RigidTransform(X_WP.rotation()))
    for i, joint in enumerate(joints_added):
        actuator = plant.AddJointActuator(f"{joint.name()}_actuator", joint)
        gains = config.gantry_translation_gains if i < 3 else config.gantry_rotation_gains
        actuator.set_controller_gains(PdControllerGains(p=gains[0], d=gains[1]))
    plant.set_gravity_enabled(gantry, False)
    plant.set_gravity_enabled(hand_instance, False)

    _set_contact_properties(plant, scene_graph, hand_instance, object_instance, config)
    controller_config = AdaptiveHandControllerConfig(force=config.grip_force, closing_speed=config.drive_rate)
    AdaptiveHandController.apply_gains(plant, hand_instance, controller_config)
    plant.Finalize()

    # The hand never collides with itself (its fingers pass each other when closing on nothing).
    hand_bodies = [plant.get_body(index) for index in plant.GetBodyIndices(hand_instance)]
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(plant.CollectRegisteredGeometries(hand_bodies)))
    hand_geometries = {g for body in hand_bodies for g in plant.GetCollisionGeometriesForBody(body)}

    controller = AdaptiveHandController.AddToBuilder(
        builder=builder, plant=plant, hand_instance=hand_instance, config=controller_config,
        initial_joints=joints)
    command = np.asarray(hand.joints_to_command(joints), dtype=float).copy()
    command[:3] = 255.0  # close every finger; the scissor holds its preshape
    command_source = builder.AddSystem(ConstantVectorSource(command))
    builder.Connect(command_source.get_output_port(), controller.GetInputPort("command"))

    # Gantry: hold during closing, lift along W's z with a smooth cubic, hold at the top. The lift's
    # start time is a parameter of the source, set when the fingers have settled.
    gantry_source = builder.AddSystem(TrajectorySource(
        _gantry_trajectory(config.close_duration, config), output_derivative_order=1))
    builder.Connect(gantry_source.get_output_port(), plant.get_desired_state_input_port(gantry))

    diagram = builder.Build()
    return _TrialScene(diagram=diagram, plant=plant, scene_graph=scene_graph, controller=controller,
                       gantry_source=gantry_source,
                       hand_instance=hand_instance, object_instance=object_instance, object_body=object_body,
                       palm=palm, X_PG=X_PG, hand_geometries=hand_geometries, X_WP=X_WP,
                       RotationMatrix=RotationMatrix, RigidTransform=RigidTransform)


def _set_contact_properties(plant, scene_graph, hand_instance, object_instance, config: LiftTrialConfig) -> None:
    """Replace the hand's pad friction (``config.pad_friction``) and, for contact="hydroelastic", give
    the hand compliant and the object rigid hydroelastic properties (before Finalize)."""
    if config.pad_friction is None and config.contact == "point":
        return

    inspector = scene_graph.model_inspector()
    source = plant.get_source_id()

    def replace(instance, is_hand: bool) -> None:
        for body_index in plant.GetBodyIndices(instance):
            for geometry in plant.GetCollisionGeometriesForBody(plant.get_body(body_index)):
                old = inspector.GetProperties(geometry, Role.kProximity)
                friction = old.GetProperty("material", "coulomb_friction")
                if is_hand and config.pad_friction is not None:
                    friction = CoulombFriction(config.pad_friction, config.pad_friction)
                properties = ProximityProperties()
                AddContactMaterial(friction=friction, properties=properties)
                if config.contact == "hydroelastic":
                    if is_hand:
                        AddCompliantHydroelasticProperties(config.pad_resolution_hint,
                                                           config.pad_hydroelastic_modulus, properties)
                    else:
                        AddRigidHydroelasticProperties(config.object_resolution_hint, properties)
                scene_graph.AssignRole(source, geometry, properties, RoleAssign.kReplace)

    replace(hand_instance, True)
    if config.contact == "hydroelastic":
        replace(object_instance, False)


@functools.lru_cache(maxsize=1)
def _hand_sdf_text() -> str:
    """The hand's SDF, read once per process: parsing it from a string is ~20 ms faster per trial
    than from its package URL (the model uses primitives only, so nothing needs resolving)."""
    return resolve_package_uri(hand.MODEL_URI).read_text()


def _gantry_trajectory(start: float, config: LiftTrialConfig):
    """The gantry's desired positions (6: x, y, z, rx, ry, rz; m, rad) over time (s): zero until
    ``start``, then z rises by ``lift_height`` along a cubic with zero speed at both ends over
    ``lift_duration``, then holds. With a compliant press (``press_depth`` > 0) z first moves down by
    ``press_depth`` over ``press_duration`` (or until ``start``, if sooner) and the lift starts from
    there. A `TrajectorySource` with derivative order 1 turns it into the desired state [q (6), v (6)]
    in C++, without a Python call per time step."""
    if config.press_depth > 0.0:
        press_end = min(config.press_duration, start)
        depth = config.press_depth * (press_end / config.press_duration)
        breaks = [0.0, press_end, start, start + config.lift_duration, start + config.lift_duration + 1e3]
        heights = [0.0, -depth, -depth, config.lift_height - depth, config.lift_height - depth]
        if press_end >= start - 1e-9:
            del breaks[2], heights[2]
        if press_end <= 0.0:
            del breaks[0], heights[0]
    else:
        breaks = [0.0, start, start + config.lift_duration, start + config.lift_duration + 1e3]
        heights = [0.0, 0.0, config.lift_height, config.lift_height]
        if start <= 0.0:
            del breaks[0], heights[0]
    positions = np.zeros((6, len(breaks)))
    positions[2] = heights
    return PiecewisePolynomial.CubicHermite(breaks, positions, np.zeros_like(positions))


def _fixed_frame(parent, X_PF, name):
    return FixedOffsetFrame(name, parent, X_PF)


def _deepest_hand_penetration(scene, query) -> tuple[float, str]:
    """Deepest penetration (m, >= 0) of any hand geometry into anything, and the pair's names."""
    inspector = query.inspector()
    hand_ids = scene.hand_geometries
    deepest, names = 0.0, ""
    for pair in query.ComputePointPairPenetration():
        ids = (pair.id_A, pair.id_B)
        if not (ids[0] in hand_ids or ids[1] in hand_ids):
            continue
        if pair.depth > deepest:
            deepest = float(pair.depth)
            names = f"{inspector.GetName(pair.id_A)} / {inspector.GetName(pair.id_B)}"
    return deepest, names


def _guarded_approach(scene, plant_context, X_WG: np.ndarray, config: LiftTrialConfig):
    """Move the hand from ``approach_distance`` behind X_WG toward it along the approach axis (W-frame
    offsets of the gantry's prismatic joints), and on up to ``approach_overshoot`` past it -> (offset (m)
    behind X_WG of the last collision-free pose before contact: 0 at the grasp, negative past it; or None
    when the start pose collides, depth (m), pair)."""
    plant = scene.plant
    gantry = [plant.GetJointByName(f"gantry_{axis}") for axis in ("x", "y", "z")]
    approach_W = np.asarray(X_WG[:3, 0], dtype=float)
    steps = max(int(math.ceil(config.approach_distance / config.approach_step - 1e-9)), 1)
    offsets = np.linspace(config.approach_distance, 0.0, steps + 1)
    if config.approach_overshoot > 0.0:  # the same steps to the grasp, then on past it
        beyond = max(int(math.ceil(config.approach_overshoot / config.approach_step - 1e-9)), 1)
        offsets = np.concatenate([offsets, -np.linspace(0.0, config.approach_overshoot, beyond + 1)[1:]])
    previous = None
    depth, pair = 0.0, ""
    for offset in offsets:
        for joint, value in zip(gantry, -offset * approach_W):
            joint.set_translation(plant_context, float(value))
        query = plant.get_geometry_query_input_port().Eval(plant_context)
        depth, pair = _deepest_hand_penetration(scene, query)
        if depth > config.collision_tolerance:
            break
        previous = float(offset)
    for joint in gantry:
        joint.set_translation(plant_context, 0.0)
    return previous, depth, pair


def _hand_joint_vector(plant, plant_context, hand_instance) -> np.ndarray:
    values = np.zeros(len(hand.JOINT_NAMES))
    for i, name in enumerate(hand.JOINT_NAMES):
        joint = plant.GetJointByName(name, hand_instance)
        if joint.num_positions() == 1:
            values[i] = joint.GetOnePosition(plant_context)
    return values


def run_lift_trial(obj, X_OG, joints, *, stable_pose_index: int = 0, yaw: float = 0.0,
                   config: LiftTrialConfig | None = None, resting_pose=None) -> TrialResult:
    """Simulate one floating-hand lift trial of grasp (X_OG, joints) on ``obj`` (an ObjectModel).

    ``X_OG`` (4x4) is the grasp frame G in the object frame O (metres); ``joints`` (12,) the preshape
    in rad (clipped to the hand's limits). The object rests in ``obj.stable_poses()[stable_pose_index]``
    turned by ``yaw`` (rad) about the table normal, or at ``resting_pose`` (4x4 X_WO, its lowest point on
    the table at z = 0, e.g. as a stored view recorded it) when given. Deterministic: the same inputs
    give the same result.
    """
    config = config or LiftTrialConfig()
    start = time.perf_counter()
    X_OG = _as_pose(X_OG)
    joints = np.asarray(joints, dtype=float).reshape(-1)
    if joints.shape != (len(hand.JOINT_NAMES),) or not np.all(np.isfinite(joints)):
        raise DexdrakeError(f"grasp joints must be {len(hand.JOINT_NAMES)} finite values, got {joints.shape}")
    joints = np.asarray(hand.clip_to_limits(joints), dtype=float)
    if resting_pose is not None:
        X_WO = np.array(resting_pose, dtype=float)
        if X_WO.shape != (4, 4) or not np.all(np.isfinite(X_WO)):
            raise DexdrakeError(f"resting_pose must be a finite 4x4 X_WO, got shape {X_WO.shape}")
    else:
        poses = obj.stable_poses()
        if not 0 <= stable_pose_index < len(poses):
            raise DexdrakeError(f"object {obj.name!r} has {len(poses)} stable poses; "
                                f"stable_pose_index {stable_pose_index} is out of range")
        X_TO = poses[stable_pose_index][0]
        X_WO = np.eye(4)
        X_WO[:3, :3] = _rotation_z(yaw) @ X_TO[:3, :3]
        X_WO[:3, 3] = _rotation_z(yaw) @ X_TO[:3, 3]
    X_WO[2, 3] += config.drop_clearance
    X_WG = X_WO @ X_OG

    # The press applies only to a grasp whose hand reaches near the table (decided at the grasp pose
    # the hand closes from); the guarded approach and every other trial run without the wrist spring.
    still = dc.replace(config, press_depth=0.0)

    def prepare(X_WG, trial_config):
        scene = _build_scene(obj, X_WO, X_WG, joints, trial_config)
        context = scene.diagram.CreateDefaultContext()
        plant_context = scene.plant.GetMyMutableContextFromRoot(context)
        scene.plant.SetFreeBodyPose(plant_context, scene.object_body, scene.RigidTransform(X_WO))
        for i, name in enumerate(hand.JOINT_NAMES):
            joint = scene.plant.GetJointByName(name, scene.hand_instance)
            if joint.num_positions() == 1:
                joint.set_angle(plant_context, float(joints[i]))
        return scene, context, plant_context

    scene, context, plant_context = prepare(X_WG, still)
    approach_offset = 0.0
    pressed = False

    def result(outcome, final_joints, rise=0.0, translation=0.0, rotation=0.0, sim_time=0.0, note="", contacts=None):
        return TrialResult(outcome=outcome, X_OG=X_OG.copy(), joints=joints.copy(),
                           final_joints=np.asarray(final_joints, dtype=float), object_rise=float(rise),
                           relative_motion_translation=float(translation),
                           relative_motion_rotation=float(rotation), sim_time=float(sim_time),
                           wall_time=time.perf_counter() - start, note=note, approach_offset=approach_offset,
                           risen=outcome != "collision" and float(rise) > config.min_rise,
                           hand_contacts=dict(contacts or {}), pressed=pressed)

    if config.approach_distance > 0.0 or config.approach_overshoot > 0.0:
        approach_offset, depth, pair = _guarded_approach(scene, plant_context, X_WG, config)
        if approach_offset is None:
            approach_offset = config.approach_distance
            return result("collision", joints, note=f"approach start pose collides, penetration {depth * 1000:.1f} mm: {pair}")
        if approach_offset != 0.0:
            X_WG = X_WG.copy()
            X_WG[:3, 3] -= approach_offset * X_WG[:3, 0]
    trial_config = still
    if config.press_depth > 0.0 and lowest_hand_height(X_WG, joints) <= config.press_below:
        trial_config, pressed = config, True
    if approach_offset != 0.0 or pressed:
        scene, context, plant_context = prepare(X_WG, trial_config)
    plant, diagram = scene.plant, scene.diagram
    RigidTransform = scene.RigidTransform

    query = plant.get_geometry_query_input_port().Eval(plant_context)
    depth, pair = _deepest_hand_penetration(scene, query)
    if depth > config.collision_tolerance:
        return result("collision", joints, note=f"penetration {depth * 1000:.1f} mm: {pair}")

    simulator = Simulator(diagram, context)
    simulator.Initialize()
    p_WO_start = X_WO[:3, 3].copy()
    p_WP_start_z = float(scene.X_WP.translation()[2])
    object_body, palm = scene.object_body, scene.palm

    def X_GO_now():
        X_WO_now = plant.EvalBodyPoseInWorld(plant_context, object_body)
        X_WG_now = plant.EvalBodyPoseInWorld(plant_context, palm) @ scene.X_PG
        return X_WG_now.inverse() @ X_WO_now

    def left_table(p_WO) -> bool:
        return bool(np.linalg.norm(p_WO[:2] - p_WO_start[:2]) > config.table_region_radius
                    or p_WO[2] < p_WO_start[2] - config.table_region_drop)

    # Close until every finger joint has settled (or close_duration), checking the table region every
    # check_period; then lift and hold.
    finger_q = np.array([plant.GetJointByName(name, scene.hand_instance).position_start()
                         for name in hand.JOINT_NAMES[:9]])
    q_fingers_checked = plant.GetPositions(plant_context)[finger_q]
    ended = ""  # why the trial stopped early as dropped
    t = 0.0
    period = config.settle_check_period
    next_settle_check = period
    while True:
        t = min(t + config.check_period, next_settle_check, config.close_duration)
        simulator.AdvanceTo(t)
        if left_table(plant.EvalBodyPoseInWorld(plant_context, object_body).translation()):
            ended = "left the table region"
            break
        if t >= config.close_duration - 1e-9:
            break
        if t >= next_settle_check - 1e-9:
            next_settle_check += config.settle_check_period
            q_fingers = plant.GetPositions(plant_context)[finger_q]
            moved = np.max(np.abs(q_fingers - q_fingers_checked))
            q_fingers_checked = q_fingers
            if t >= config.min_close_duration - 1e-9 and moved < config.settled_speed * config.settle_check_period:
                break
    t_lift = context.get_time()
    if abs(t_lift - config.close_duration) > 1e-9:
        # The fingers settled early: lift from now. Up to now the old trajectory (zero) applied.
        scene.gantry_source.UpdateTrajectory(_gantry_trajectory(t_lift, trial_config))
    t_end = t_lift + config.lift_duration + config.hold_duration
    t_top = t_lift + config.lift_duration
    X_GO_closed = X_GO_now() if not ended else None
    early = ""  # an outcome decided before t_end
    previous = None
    while not ended and not early and context.get_time() < t_end - 1e-9:
        t = min(context.get_time() + config.check_period, t_end)
        simulator.AdvanceTo(t)
        p_WO = plant.EvalBodyPoseInWorld(plant_context, object_body).translation()
        rise = float(p_WO[2] - p_WO_start[2])
        if left_table(p_WO):
            ended = "left the table region"
            break
        palm_rise = plant.EvalBodyPoseInWorld(plant_context, palm).translation()[2] - p_WP_start_z
        if rise < config.left_behind_rise and palm_rise > config.left_behind_palm_rise:
            ended = "left behind on the table"
            break
        if not config.early_stop or t < t_top - 1e-9:
            continue
        X_GO = X_GO_now()
        translation = float(np.linalg.norm(X_GO.translation() - X_GO_closed.translation()))
        rotation = _rotation_angle(X_GO_closed.rotation().matrix().T @ X_GO.rotation().matrix())
        current = (t, rise, translation, rotation)
        if previous is not None and t_top + config.early_decision_delay - 1e-9 <= t < t_end - 1e-9:
            # Extrapolate the recent rates (doubled) over the rest of the hold; decide only when
            # the outcome cannot change within that envelope.
            dt = t - previous[0]
            reach = 2.0 * (t_end - t) / dt
            fall = max(previous[1] - rise, 0.0) * reach
            d_translation = abs(translation - previous[2]) * reach
            d_rotation = abs(rotation - previous[3]) * reach
            m = config.early_decision_margin
            if (rise - fall >= config.min_rise + m * 0.05
                    and translation + d_translation < (1.0 - m) * config.max_translation
                    and rotation + d_rotation < (1.0 - m) * config.max_rotation):
                early = "lifted"
            elif (rise - fall >= config.min_slip_rise + m * 0.05
                  and (translation - d_translation > (1.0 + m) * config.max_translation
                       or rotation - d_rotation > (1.0 + m) * config.max_rotation)):
                early = "slipped"
            elif rise + max(rise - previous[1], 0.0) * reach < (1.0 - m) * config.min_slip_rise:
                early = "dropped"
        previous = current
    sim_time = context.get_time()
    final_joints = _hand_joint_vector(plant, plant_context, scene.hand_instance)
    p_WO_end = plant.EvalBodyPoseInWorld(plant_context, object_body).translation()
    rise = float(p_WO_end[2] - p_WO_start[2])
    contacts = contacts_by_part(plant, plant_context, obj, object_body, scene.hand_geometries)
    if ended:
        return result("dropped", final_joints, rise, sim_time=sim_time,
                      note=f"object {ended} at t = {sim_time:.2f} s", contacts=contacts)
    X_GO_end = X_GO_now()
    translation = float(np.linalg.norm(X_GO_end.translation() - X_GO_closed.translation()))
    rotation = _rotation_angle(X_GO_closed.rotation().matrix().T @ X_GO_end.rotation().matrix())
    if early:
        return result(early, final_joints, rise, translation, rotation, sim_time,
                      note=f"decided at t = {sim_time:.2f} s (settled before the end of the hold)", contacts=contacts)
    held = translation < config.max_translation and rotation < config.max_rotation
    if rise >= config.min_rise and held:
        outcome = "lifted"
    elif rise >= config.min_slip_rise:
        outcome = "slipped"
    else:
        outcome = "dropped"
    return result(outcome, final_joints, rise, translation, rotation, sim_time, contacts=contacts)


def summarize(results: list[TrialResult]) -> dict:
    """Counts per outcome and the success rate (lifted / all, collisions counted)."""
    counts = {name: 0 for name in OUTCOMES}
    for trial in results:
        counts[trial.outcome] += 1
    total = len(results)
    return {"success_rate": counts["lifted"] / total if total else 0.0, "outcomes": counts}
