"""The Robotiq 3-finger hand in one place: joint order, limits, actuator coupling, preshapes, loading.

Fingers. The paper (and the ROS-Industrial description this model follows) names the fingers
``finger_1``, ``finger_2`` and ``finger_middle``; Robotiq's manual calls them B, C and A:

* A = ``finger_middle``: the thumb, on its own side of the palm (grasp frame -z), no scissor joint.
* B = ``finger_1`` and C = ``finger_2``: the scissor fingers, side by side on the other side (grasp
  frame +z), finger_1 at y = -0.036 m and finger_2 at y = +0.036 m of the grasp frame. Their
  ``palm_finger_1_joint`` / ``palm_finger_2_joint`` spread them (positive palm_finger_1 turns finger_1
  away from finger_2; palm_finger_2 = -palm_finger_1 under the scissor actuator S).

Frames. The grasp frame G is ``palm_link_robotiq`` (a model-level frame on the palm): +x is the
approach direction (the fingers extend along +x), +z points from the thumb toward the scissor
fingers, +y along the line through the two scissor fingers. Measured on the model (tests check these
against forward kinematics): at all joints 0 the finger bases (link_0 origins) are at (0.0214, ∓0.036,
0.0655) (scissor fingers) and (0.0214, 0, -0.0255) (thumb), the fingertips at x = 0.1556. At OPEN
the fingertips are at x = FINGERTIP_REACH and the finger opening is centred at OPENING_CENTER, about
2 cm off the approach axis toward the scissor fingers. The palm's front face (where the fingers leave
it) is at G x = 0.0426, its back face (the mount, frame ``robotiq_mount``) at G x = -0.0624.

Joint vectors. Every (12,) joint vector in dexdrake is in the paper's order, JOINT_NAMES, in
radians; the last entry (``palm_finger_middle_joint``) is fixed and always 0.

Coupling. The real hand has 4 actuators (A, B, C and the scissor S), each commanded 0 (open) to 255
(closed). ``command_to_joints`` is the contact-free coupling after the public joint-state publisher:
for p <= 140 joint_1 closes while joint_3 opens by the same amount (the distal phalanx keeps its
orientation), for p > 140 joint_1 rests at its upper limit and joint_2 closes to 90 deg while joint_3
relaxes to -55 deg. Unlike the publisher, the map here is continuous and strictly monotone between
the SDF's joint limits (the publisher saturates below p = 6 and above p = 240 and jumps at p = 140),
so every command is a distinct in-limit configuration and ``joints_to_command`` inverts it exactly;
it differs from the publisher by at most about 4 deg on joint_1, 12 deg on joint_2 (near p = 240,
where the publisher already saturates at 90 deg) and 2 deg on the scissor. Under contact the
real linkage adapts (a blocked phalanx lets the next one keep closing); a simulation approximates that
with the per-joint effort caps of the SDF (EFFORT_LIMITS), sized so that the full force request gives
the datasheet's 60 N at the distal pad (``force_fraction`` maps the force byte, ``closing_rate`` the
speed byte onto the datasheet's figures, DATASHEET_*).

This module imports pydrake only inside the functions that take a plant, so learning code may use
its constants.
"""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree

import numpy as np

from dexdrake.errors import DexdrakeError
from dexdrake.paths import package_uri, register_package, resolve_package_uri

MODEL_URI = package_uri("robotiq_3f.sdf")
MODEL_NAME = "robotiq_3f"
PALM_BODY = "palm"
GRASP_FRAME = "palm_link_robotiq"
# Centre of the palm's back face, +z along the approach: weld an arm flange here with identity.
MOUNT_FRAME = "robotiq_mount"

FINGERS = ("finger_1", "finger_2", "finger_middle")
# Robotiq's letters for the paper's fingers (see the module docstring).
ROBOTIQ_FINGER = {"A": "finger_middle", "B": "finger_1", "C": "finger_2"}
FINGER_JOINTS = {finger: tuple(f"{finger}_joint_{i}" for i in (1, 2, 3)) for finger in FINGERS}
SCISSOR_JOINTS = ("palm_finger_1_joint", "palm_finger_2_joint")
FIXED_JOINT = "palm_finger_middle_joint"
JOINT_NAMES = (
    *FINGER_JOINTS["finger_1"], *FINGER_JOINTS["finger_2"], *FINGER_JOINTS["finger_middle"],
    *SCISSOR_JOINTS, FIXED_JOINT,
)
MOVING_JOINT_NAMES = JOINT_NAMES[:11]
NUM_JOINTS = 12
# Model-level frames at each distal tip (0.035 m along link_3 x), and the links per finger.
FINGERTIP_FRAMES = {finger: f"{finger}_tip" for finger in FINGERS}
FINGER_LINKS = {finger: tuple(f"{finger}_link_{i}" for i in range(4)) for finger in FINGERS}

_INDEX = {name: i for i, name in enumerate(JOINT_NAMES)}


def _read_sdf_joint_limits():
    """(lower, upper, effort, velocity) per JOINT_NAMES entry, from the SDF (the one source)."""
    root = ElementTree.parse(resolve_package_uri(MODEL_URI)).getroot()
    found = {}
    for joint in root.iter("joint"):
        limit = joint.find("axis/limit")
        if joint.get("type") == "fixed" or limit is None:
            found[joint.get("name")] = (0.0, 0.0, 0.0, 0.0)
            continue
        found[joint.get("name")] = tuple(float(limit.findtext(tag)) for tag in ("lower", "upper", "effort", "velocity"))
    missing = [name for name in JOINT_NAMES if name not in found]
    if missing:
        raise DexdrakeError(f"robotiq_3f.sdf lacks joints {missing}; restore the shipped model file")
    table = np.array([found[name] for name in JOINT_NAMES])
    return table[:, 0].copy(), table[:, 1].copy(), table[:, 2].copy(), table[:, 3].copy()


# Joint position limits (rad), actuator effort caps (N m) and velocity limits (rad/s) in JOINT_NAMES
# order, read from models/sdf/robotiq_3f.sdf; the fixed joint has 0 for all.
LOWER_LIMITS, UPPER_LIMITS, EFFORT_LIMITS, VELOCITY_LIMITS = _read_sdf_joint_limits()
for _array in (LOWER_LIMITS, UPPER_LIMITS, EFFORT_LIMITS, VELOCITY_LIMITS):
    _array.setflags(write=False)

COMMAND_MAX = 255.0

# What the Robotiq 3F's datasheet states (instruction manual, 2008-2014 edition; specification sheet),
# the figures `dexdrake bench hand` measures the simulated hand against (tests/test_hand_calibration.py):
# grip force at the fingertip per finger over the force byte (0 = 15 N, 255 = 60 N; 0 is not zero
# force), fingertip closing speed over the speed byte (m/s), payload (kg) in a fingertip and in an
# encompassing grip, and the friction of the rubber pads.
DATASHEET_FINGERTIP_FORCE = (15.0, 60.0)
DATASHEET_CLOSING_SPEED = (0.022, 0.110)
DATASHEET_PAYLOAD = {"fingertip": 2.5, "encompassing": 10.0}
DATASHEET_PAD_FRICTION = 1.0
# Length (m) of the path a fingertip (finger_*_tip) travels over the full contact-free stroke, command
# 0 -> 255, by forward kinematics (tests/test_hand.py checks it); 0.81-0.97 mm per count along the way.
FINGERTIP_STROKE = 0.2201
# Squeezing torque at force byte 0 as a fraction of the torque at 255: the datasheet's 15 N of 60 N.
MIN_FORCE_FRACTION = DATASHEET_FINGERTIP_FORCE[0] / DATASHEET_FINGERTIP_FORCE[1]


def force_fraction(force_byte) -> np.ndarray | float:
    """Fraction in [MIN_FORCE_FRACTION, 1] of each joint's effort cap (EFFORT_LIMITS) that squeezes at
    a force request of ``force_byte`` (0..255, floats accepted), linear like the datasheet's
    15-60 N. The caps are sized so that 1 gives the datasheet's 60 N at the distal pad."""
    value = np.clip(np.asarray(force_byte, dtype=float), 0.0, COMMAND_MAX) / COMMAND_MAX
    return MIN_FORCE_FRACTION + (1.0 - MIN_FORCE_FRACTION) * value


def closing_rate(speed_byte) -> np.ndarray | float:
    """Command counts per second that a speed request of ``speed_byte`` (0..255, floats accepted)
    moves a finger's drive by: the datasheet's fingertip speed (22-110 mm/s, linear in the byte)
    divided by the fingertip's mean travel per count (FINGERTIP_STROKE / 255)."""
    value = np.clip(np.asarray(speed_byte, dtype=float), 0.0, COMMAND_MAX) / COMMAND_MAX
    low, high = DATASHEET_CLOSING_SPEED
    return (low + (high - low) * value) * COMMAND_MAX / FINGERTIP_STROKE
# Finger command where joint_1 reaches its limit and joint_2 starts closing (the publisher's 140).
COMMAND_JOINT_2_START = 140.0
# joint_3 at full close (the publisher's -55 deg).
JOINT_3_CLOSED = float(np.deg2rad(-55.0))


def _finger_limits(finger: str):
    j1, j2, j3 = (_INDEX[name] for name in FINGER_JOINTS[finger])
    return ((LOWER_LIMITS[j1], UPPER_LIMITS[j1]), (LOWER_LIMITS[j2], UPPER_LIMITS[j2]),
            (LOWER_LIMITS[j3], UPPER_LIMITS[j3]))


def _check_commands(values, name: str) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(array)) or np.any(array < 0.0) or np.any(array > COMMAND_MAX):
        raise DexdrakeError(f"{name} command must be within 0..255 (0 open, 255 closed), got {values!r}")
    return array


def _finger_command_to_joints(finger: str, command: np.ndarray) -> np.ndarray:
    (lo1, hi1), (lo2, hi2), (lo3, hi3) = _finger_limits(finger)
    phase_1 = np.minimum(command, COMMAND_JOINT_2_START) / COMMAND_JOINT_2_START
    phase_2 = np.maximum(command - COMMAND_JOINT_2_START, 0.0) / (COMMAND_MAX - COMMAND_JOINT_2_START)
    joint_1 = lo1 + (hi1 - lo1) * phase_1
    joint_2 = lo2 + (hi2 - lo2) * phase_2
    joint_3 = hi3 + (lo3 - hi3) * phase_1 + (JOINT_3_CLOSED - lo3) * phase_2
    return np.stack([joint_1, joint_2, joint_3], axis=-1)


def _finger_joints_to_command(finger: str, joints: np.ndarray) -> np.ndarray:
    # The contact-free path in (joint_1, joint_2) has two legs: joint_1 closing with joint_2 at lo2, then
    # joint_2 closing with joint_1 at hi1. The command is that of the leg nearer the (clipped) joints: a
    # half-open joint_1 with joint_2 a hair above lo2 (a generator's output) is a half-open finger, not a
    # finger whose joint_1 must first close to its limit.
    (lo1, hi1), (lo2, hi2), _ = _finger_limits(finger)
    from_joint_1 = COMMAND_JOINT_2_START * np.clip((joints[..., 0] - lo1) / (hi1 - lo1), 0.0, 1.0)
    phase_2 = np.clip((joints[..., 1] - lo2) / (hi2 - lo2), 0.0, 1.0)
    from_joint_2 = COMMAND_JOINT_2_START + (COMMAND_MAX - COMMAND_JOINT_2_START) * phase_2
    off_first_leg = np.abs(joints[..., 1] - lo2)
    off_second_leg = np.abs(hi1 - joints[..., 0])
    return np.where(off_second_leg < off_first_leg, from_joint_2, from_joint_1)


def command_to_joints(finger_a, finger_b, finger_c, scissor) -> np.ndarray:
    """Joint angles (rad, JOINT_NAMES order) for Robotiq position commands, without contact.

    Commands are 0 (open) .. 255 (closed) per actuator: finger A (the thumb, finger_middle), B
    (finger_1), C (finger_2) and the scissor S (0 spreads the scissor fingers fully apart, 255 turns
    them fully toward each other). Floats are accepted; arguments broadcast, so arrays of shape (N,)
    give (N, 12). Raises DexdrakeError for a command outside 0..255.
    """
    a = _check_commands(finger_a, "finger A")
    b = _check_commands(finger_b, "finger B")
    c = _check_commands(finger_c, "finger C")
    s = _check_commands(scissor, "scissor")
    a, b, c, s = np.broadcast_arrays(a, b, c, s)
    joints = np.zeros(a.shape + (NUM_JOINTS,))
    for finger, command in (("finger_1", b), ("finger_2", c), ("finger_middle", a)):
        start = _INDEX[FINGER_JOINTS[finger][0]]
        joints[..., start:start + 3] = _finger_command_to_joints(finger, command)
    i1, i2 = _INDEX[SCISSOR_JOINTS[0]], _INDEX[SCISSOR_JOINTS[1]]
    spread_1 = UPPER_LIMITS[i1] + (LOWER_LIMITS[i1] - UPPER_LIMITS[i1]) * s / COMMAND_MAX
    joints[..., i1] = spread_1
    joints[..., i2] = -spread_1
    return joints


def joints_to_command(q) -> np.ndarray:
    """Robotiq commands [A, B, C, S] (floats in 0..255) for joint angles q (..., 12) in JOINT_NAMES order.

    The inverse of ``command_to_joints`` on its image (exact up to rounding); any other q is first
    clipped to the limits, then each finger's command is that of the nearest point of its contact-free
    path in (joint_1, joint_2) (joint_3 is ignored): read from joint_1 while joint_2 is nearer its open
    limit than joint_1 is to its closed one, else from joint_2. S comes from the mean of palm_finger_1
    and -palm_finger_2. Round to integers for the wire.

    Until session 20 a finger's command was read from joint_2 as soon as joint_2 left 0, so the
    generators' preshapes (joint_2 a few mrad above 0 at a half-open joint_1, 88 % of the v3 generator's
    proposals) asked for joint_1 fully closed: the diagram's hand closed those fingers' joint_1 to its
    limit while it moved to the pre-grasp, and the lift trial closed joint_1 and joint_2 together.
    """
    joints = clip_to_limits(q)
    out = np.zeros(joints.shape[:-1] + (4,))
    for column, finger in enumerate(("finger_middle", "finger_1", "finger_2")):
        start = _INDEX[FINGER_JOINTS[finger][0]]
        out[..., column] = _finger_joints_to_command(finger, joints[..., start:start + 3])
    i1, i2 = _INDEX[SCISSOR_JOINTS[0]], _INDEX[SCISSOR_JOINTS[1]]
    spread_1 = 0.5 * (joints[..., i1] - joints[..., i2])
    fraction = (UPPER_LIMITS[i1] - spread_1) / (UPPER_LIMITS[i1] - LOWER_LIMITS[i1])
    out[..., 3] = COMMAND_MAX * np.clip(fraction, 0.0, 1.0)
    return out


def clip_to_limits(q) -> np.ndarray:
    """q (..., 12) in JOINT_NAMES order (rad) clipped to [LOWER_LIMITS, UPPER_LIMITS] (a new array)."""
    array = np.asarray(q, dtype=float)
    if array.ndim == 0 or array.shape[-1] != NUM_JOINTS:
        raise DexdrakeError(f"hand joint vectors have {NUM_JOINTS} entries in hand.JOINT_NAMES order, got shape {array.shape}")
    return np.clip(array, LOWER_LIMITS, UPPER_LIMITS)


def is_within_limits(q, tolerance: float = 1e-9) -> bool:
    """Whether every entry of q (..., 12) lies within the joint limits (rad), up to ``tolerance``."""
    array = np.asarray(q, dtype=float)
    return bool(np.all(array >= LOWER_LIMITS - tolerance) and np.all(array <= UPPER_LIMITS + tolerance))


# Scissor command that leaves the scissor fingers parallel (palm_finger joints 0): "basic mode".
SCISSOR_BASIC = float(COMMAND_MAX * UPPER_LIMITS[_INDEX[SCISSOR_JOINTS[0]]]
                      / (UPPER_LIMITS[_INDEX[SCISSOR_JOINTS[0]]] - LOWER_LIMITS[_INDEX[SCISSOR_JOINTS[0]]]))
# Finger command of HALF_CLOSED: halfway through joint_1's travel.
COMMAND_HALF_CLOSED = COMMAND_JOINT_2_START / 2.0

# Preshapes (rad, JOINT_NAMES order), all in basic mode (scissor joints 0).
OPEN = command_to_joints(0.0, 0.0, 0.0, SCISSOR_BASIC)
HALF_CLOSED = command_to_joints(COMMAND_HALF_CLOSED, COMMAND_HALF_CLOSED, COMMAND_HALF_CLOSED, SCISSOR_BASIC)
CLOSED = command_to_joints(COMMAND_MAX, COMMAND_MAX, COMMAND_MAX, SCISSOR_BASIC)
for _array in (OPEN, HALF_CLOSED, CLOSED):
    _array.setflags(write=False)

# Scissor joint range (rad, palm_finger_1_joint; palm_finger_2_joint is its negative) that
# random_preshape draws from: the upper limit (fully spread) down to -0.12 rad. Turned further toward
# each other (palm_finger_1 below about -0.146 rad, scissor command above about 230) the scissor
# fingers' distal links touch each other at OPEN, as B and C meet on the real hand in pinch mode;
# -0.12 keeps at least 6 mm between them for every preshape between OPEN and HALF_CLOSED.
RANDOM_SCISSOR_RANGE = (-0.12, float(UPPER_LIMITS[_INDEX[SCISSOR_JOINTS[0]]]))

# G x (m) of the palm's front face, where the fingers leave it (the module docstring).
PALM_FRONT_X = 0.0426

# Measured on the model by forward kinematics at OPEN (tests/test_hand.py checks them):
# FINGERTIP_REACH: fingertip (finger_*_tip frame) x in the grasp frame, m (0.1556 at all joints 0).
FINGERTIP_REACH = 0.1578
# SPAN: the gap along grasp z between the thumb's and the scissor fingers' distal pads at the ends
# of their pad faces (the widest object the open hand can close around), m. The fingertip centres
# are 0.2126 m apart; the knuckles (joint_1 axes) 0.091 m.
SPAN = 0.177
# OPENING_CENTER: p_GO, the centre of the finger opening at OPEN in the grasp frame, m: halfway
# between the thumb tip and the scissor tips, which is also on the z midway between the finger bases.
OPENING_CENTER = np.array([0.1578, 0.0, 0.02])
OPENING_CENTER.setflags(write=False)


def preshape(fraction: float) -> np.ndarray:
    """Joint angles (rad, (12,)) interpolating OPEN (fraction 0) to HALF_CLOSED (fraction 1)."""
    value = float(fraction)
    if not 0.0 <= value <= 1.0:
        raise DexdrakeError(f"preshape fraction must be within [0, 1] (0 open, 1 half closed), got {fraction!r}")
    return OPEN + value * (HALF_CLOSED - OPEN)


def random_preshape(rng: np.random.Generator) -> np.ndarray:
    """A random preshape (rad, (12,)): each finger independently between OPEN and HALF_CLOSED, the
    scissor uniform in RANDOM_SCISSOR_RANGE (FFHNet's data pipeline: "a random preshape between open
    and half-closed")."""
    fractions = rng.uniform(0.0, 1.0, size=3)
    spread = rng.uniform(*RANDOM_SCISSOR_RANGE)
    joints = command_to_joints(fractions[2] * COMMAND_HALF_CLOSED, fractions[0] * COMMAND_HALF_CLOSED,
                               fractions[1] * COMMAND_HALF_CLOSED, SCISSOR_BASIC)
    joints[_INDEX[SCISSOR_JOINTS[0]]] = spread
    joints[_INDEX[SCISSOR_JOINTS[1]]] = -spread
    return clip_to_limits(joints)


# ---------------------------------------------------------------------------------------------
# Plant helpers (pydrake imported lazily).


def add_hand(plant, parser=None):
    """Add the hand (models/sdf/robotiq_3f.sdf) to ``plant`` (not yet finalized) -> ModelInstanceIndex.

    The palm is free (a floating body) unless the caller welds it, e.g. ``plant.WeldFrames(
    plant.world_frame(), plant.GetFrameByName(GRASP_FRAME, instance), X_WG)``. With ``parser`` given
    (to share its package map / auto-renaming), it is used; otherwise a new Parser is made.
    ``package://dexdrake`` is registered on it. The model instance is named MODEL_NAME unless the
    parser renames it.
    """
    from pydrake.multibody.parsing import Parser  # lazy: this module imports no pydrake (see 'Plant helpers')

    if parser is None:
        parser = Parser(plant)
    register_package(parser)
    instances = parser.AddModels(url=MODEL_URI)
    return instances[0]


def moving_joint_position_indices(plant, model_instance) -> np.ndarray:
    """Indices (11,) into the plant's full position vector q of MOVING_JOINT_NAMES, in that order."""
    return np.array([plant.GetJointByName(name, model_instance).position_start() for name in MOVING_JOINT_NAMES])


def joints_to_plant_positions(plant, model_instance, joints, q=None) -> np.ndarray:
    """A full plant position vector (plant.num_positions(),) with the hand's joints set from
    ``joints`` (12,) (JOINT_NAMES order, rad); other entries come from ``q`` (default: zeros)."""
    values = _as_joint_vector(joints)
    out = np.zeros(plant.num_positions()) if q is None else np.array(q, dtype=float, copy=True)
    out[moving_joint_position_indices(plant, model_instance)] = values[:11]
    return out


def plant_positions_to_joints(plant, model_instance, q) -> np.ndarray:
    """The hand's (12,) joint vector (JOINT_NAMES order, rad) from a full plant position vector."""
    joints = np.zeros(NUM_JOINTS)
    joints[:11] = np.asarray(q, dtype=float)[moving_joint_position_indices(plant, model_instance)]
    return joints


def set_joint_positions(plant, plant_context, model_instance, joints) -> None:
    """Set the hand's joints in ``plant_context`` from (12,) ``joints`` (JOINT_NAMES order, rad)."""
    values = _as_joint_vector(joints)
    for name, value in zip(MOVING_JOINT_NAMES, values[:11]):
        plant.GetJointByName(name, model_instance).set_angle(plant_context, float(value))


def get_joint_positions(plant, plant_context, model_instance) -> np.ndarray:
    """The hand's (12,) joint vector (JOINT_NAMES order, rad) in ``plant_context``."""
    joints = np.zeros(NUM_JOINTS)
    for i, name in enumerate(MOVING_JOINT_NAMES):
        joints[i] = plant.GetJointByName(name, model_instance).get_angle(plant_context)
    return joints


def set_pd_gains(plant, model_instance, proportional: float, derivative: float) -> None:
    """Give every hand actuator an implicit PD controller (SAP): u = clamp(-Kp (q - qd) - Kd (v - vd)
    + u_ff, +-effort limit), Kp in N m/rad, Kd in N m s/rad. Call before ``plant.Finalize()``; then feed
    ``plant.get_desired_state_input_port(model_instance)`` with [qd; vd] in actuator order (see
    joints_to_actuator_order). (Before Finalize, plant.GetJointActuatorIndices(instance) is empty, so
    the actuators are looked up by name here.)"""
    from pydrake.multibody.tree import PdControllerGains  # lazy: this module imports no pydrake (see 'Plant helpers')

    for name in MOVING_JOINT_NAMES:
        index = plant.GetJointActuatorByName(name, model_instance).index()
        plant.get_mutable_joint_actuator(index).set_controller_gains(PdControllerGains(p=proportional, d=derivative))


def actuated_joint_names(plant, model_instance) -> tuple[str, ...]:
    """Names of the joints of the hand's actuators, in the plant's actuator order for the instance
    (the order of ``get_actuation_input_port(model_instance)`` and of its desired-state port).
    Needs a finalized plant."""
    return tuple(plant.get_joint_actuator(index).joint().name()
                 for index in plant.GetJointActuatorIndices(model_instance))


def joints_to_actuator_order(plant, model_instance, joints) -> np.ndarray:
    """(11,) values from a (12,) JOINT_NAMES-ordered vector, reordered to the instance's actuators
    (e.g. desired positions for the plant's per-instance desired-state input, or efforts).
    Needs a finalized plant."""
    values = _as_joint_vector(joints)
    return np.array([values[_INDEX[name]] for name in actuated_joint_names(plant, model_instance)])


def _as_joint_vector(joints) -> np.ndarray:
    values = np.asarray(joints, dtype=float)
    if values.shape != (NUM_JOINTS,):
        raise DexdrakeError(f"a hand joint vector has shape ({NUM_JOINTS},) in hand.JOINT_NAMES order, got {values.shape}")
    return values
