"""Kuka LBR iiwa 14 facts in one place, and the helpers that add the arm, its hand and the table.

The models live in ``models/sdf`` (``package://dexdrake/...``):

- ``iiwa14.sdf``: model ``iiwa14``, links ``iiwa_link_0`` .. ``iiwa_link_7``, joints ``iiwa_joint_1`` ..
  ``iiwa_joint_7`` (axes: +z of each child link), model-level frame ``iiwa_flange`` 0.045 m along
  ``iiwa_link_7`` +z.
- ``iiwa14_robotiq.dmd.yaml``: model directives that add the arm (base welded to the world origin,
  joints defaulting to `HOME`) and the Robotiq 3F hand (model ``robotiq_3f``, defaulting to open)
  welded to the flange.
- ``table.sdf``: model ``table``, top surface at z = 0 of its frame ``table_top``; weld it to the world
  (`add_table` puts it in front of the arm, the top 0.10 m below the base).

The hand mount (flange F, palm P, grasp frame G = ``palm_link_robotiq``): ``R_FP`` is a +90° rotation
about the flange x axis and ``p_FP = (0, 0, FLANGE_TO_PALM_ORIGIN)``, so the palm's back face (palm
y = -0.0624 m) lies on the flange plane, the palm is centred on the flange axis, and the palm's +y (the
fingers' direction) is the flange's +z. With the hand's ``X_PG`` (p = (0.02, 0, 0), rpy = (-90°, 0, 90°))
that gives ``R_FG = [[0, 0, -1], [0, 1, 0], [1, 0, 0]]`` (grasp +x = flange +z, the approach; grasp
+y = flange +y; grasp +z = flange -x) and ``p_FG = (0.02, 0, 0.0624)``. This equals welding the hand's
``robotiq_mount`` frame to the flange with the identity.

Units: metres, radians, rad/s, N·m. Importing this module does not import pydrake.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import LoadModelDirectives, Parser, ProcessModelDirectives

from dexdrake import hand
from dexdrake.errors import DexdrakeError
from dexdrake.paths import package_uri, register_package, resolve_package_uri

IIWA_MODEL_URI = package_uri("iiwa14.sdf")
IIWA_MODEL_NAME = "iiwa14"
# The base link (welded to the world) and the tool flange frame (model level, on iiwa_link_7).
BASE_LINK = "iiwa_link_0"
FLANGE_FRAME = "iiwa_flange"
# Model directives: the arm welded to the world and the Robotiq 3F hand welded to the flange.
HAND_MOUNT_DIRECTIVES = package_uri("iiwa14_robotiq.dmd.yaml")

TABLE_MODEL_URI = package_uri("table.sdf")
TABLE_MODEL_NAME = "table"
TABLE_TOP_FRAME = "table_top"
# Default p_WT (m) of the table-top frame T: the 0.8 m x 1.2 m top spans x in [0.15, 0.95] m (its back
# edge 0.15 m in front of the base axis), y in [-0.6, 0.6] m, and lies 0.10 m below the base (the base
# stands on a 10 cm riser). The scenarios put the top at the base's height instead (world z = 0); HOME
# is clear of both.
TABLE_TOP_POSITION = np.array([0.55, 0.0, -0.10])

JOINT_NAMES = tuple(f"iiwa_joint_{i}" for i in range(1, 8))
NUM_JOINTS = len(JOINT_NAMES)

# Position limits (rad): ±170° for joints 1, 3, 5; ±120° for 2, 4, 6; ±175° for 7.
POSITION_UPPER_LIMITS = np.radians([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0])
POSITION_LOWER_LIMITS = -POSITION_UPPER_LIMITS
# Velocity limits (rad/s), symmetric.
VELOCITY_LIMITS = np.array([1.4835, 1.4835, 1.7453, 1.3090, 2.2689, 2.3562, 2.3562])
# Effort limits (N·m), symmetric; the SDF parser makes one actuator per joint with these limits.
EFFORT_LIMITS = np.array([320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0])

# The home configuration (rad; the model's default, iiwa14_robotiq.dmd.yaml): the flange 0.52 m in front
# of the base and 0.43 m up, pointing straight down, so the open hand's fingertips are 0.21 m above a
# table top at the base's height (the scenarios'; 0.31 m above `add_table`'s) and clear every shipped
# scenario's objects (by >= 3 cm; tests/test_arm.py).
HOME = np.array([-0.29, 0.45, 0.44, -1.64, -0.19, 1.09, -0.86])

# Base -> flange distance (m) with every joint at 0 (the arm straight up).
BASE_TO_FLANGE_STRAIGHT = 1.306

# The weld X_FP of the hand's palm body P to the flange F (kept equal to iiwa14_robotiq.dmd.yaml):
# rotation rpy (rad) and the palm origin's height above the flange plane (m) = the distance from the
# palm origin to the palm's back face along -y of the palm.
FLANGE_PALM_RPY = (math.pi / 2, 0.0, 0.0)
FLANGE_TO_PALM_ORIGIN = 0.0624


def add_arm_and_hand(plant, parser=None):
    """Adds the iiwa 14 (base welded to the world) and the Robotiq 3F hand (welded to the flange).

    Processes `HAND_MOUNT_DIRECTIVES` into ``plant`` (not yet finalized). The directives set the arm's
    default joint positions to `HOME` and the hand's to ``dexdrake.hand.OPEN``.

    Args:
        plant: a pydrake ``MultibodyPlant`` that is not finalized and has no model named ``iiwa14`` or
            ``robotiq_3f`` yet.
        parser: a pydrake ``Parser`` for ``plant``; one is made when None. ``package://dexdrake`` is
            registered on it.

    Returns:
        (iiwa_instance, hand_instance): the two ``ModelInstanceIndex`` values.
    """
    if plant.is_finalized():
        raise DexdrakeError("add_arm_and_hand: the plant is already finalized; add the arm before Finalize()")
    for name in (IIWA_MODEL_NAME, hand.MODEL_NAME):
        if plant.HasModelInstanceNamed(name):
            raise DexdrakeError(
                f"add_arm_and_hand: the plant already has a model named '{name}'; add the arm and hand once"
            )
    if parser is None:
        parser = Parser(plant)
    elif parser.plant() is not plant:
        raise DexdrakeError("add_arm_and_hand: the parser belongs to another plant; pass Parser(plant)")
    register_package(parser)
    directives = LoadModelDirectives(str(resolve_package_uri(HAND_MOUNT_DIRECTIVES)))
    ProcessModelDirectives(directives, plant, parser)
    iiwa_instance = plant.GetModelInstanceByName(IIWA_MODEL_NAME)
    hand_instance = plant.GetModelInstanceByName(hand.MODEL_NAME)
    return iiwa_instance, hand_instance


def add_table(plant, parser=None, p_WT=None):
    """Adds the table and welds its top frame T to the world at ``p_WT`` (m), axes aligned with W.

    Args:
        plant: a pydrake ``MultibodyPlant`` that is not finalized.
        parser: a pydrake ``Parser`` for ``plant``; one is made when None.
        p_WT: position (3,) of the top surface's centre in the world; `TABLE_TOP_POSITION` when None.

    Returns:
        The table's ``ModelInstanceIndex``.
    """
    if plant.is_finalized():
        raise DexdrakeError("add_table: the plant is already finalized; add the table before Finalize()")
    p_WT = TABLE_TOP_POSITION if p_WT is None else np.asarray(p_WT, dtype=float)
    if p_WT.shape != (3,) or not np.all(np.isfinite(p_WT)):
        raise DexdrakeError(f"add_table: p_WT must be 3 finite numbers (metres), got {p_WT!r}")
    if parser is None:
        parser = Parser(plant)
    register_package(parser)
    (table_instance,) = parser.AddModels(url=TABLE_MODEL_URI)
    plant.WeldFrames(
        plant.world_frame(), plant.GetFrameByName(TABLE_TOP_FRAME, table_instance), RigidTransform(p_WT)
    )
    return table_instance
