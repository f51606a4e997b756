"""The Robotiq 3F's collision geometry as oriented boxes in the grasp frame G, by forward kinematics.

`HandBoxes` turns a 12-joint vector (dexdrake.hand.JOINT_NAMES order, rad) into the boxes that bound
the hand's collision shapes (spheres and capsules become their bounding boxes), in the grasp frame G
``palm_link_robotiq`` (+x = approach), metres: one joint vector by Drake's kinematics (`boxes`, cached),
or N at once by numpy forward kinematics on the same tree (`boxes_batch`). The heuristic sampler and the
scene-consistency check (dexdrake.grasping.scene_check) both use the process-wide `hand_boxes()`;
`box_corners` gives the boxes' corners and `lowest_hand_height` the hand's lowest point above a table.
"""

from __future__ import annotations

import functools

import numpy as np
from pydrake.geometry import Box, Capsule, Cylinder, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import RevoluteJoint
from pydrake.systems.framework import DiagramBuilder

from dexdrake import hand


class HandBoxes:
    """The hand's collision geometry as oriented boxes in the grasp frame G, for a joint vector.

    Spheres and capsules become their bounding boxes. ``boxes(joints)`` returns
    (centers (K, 3), rotations (K, 3, 3) box axes as columns, half_extents (K, 3)), all in G, metres.
    Built once per process (a hand-only MultibodyPlant with the grasp frame welded to the world).
    """

    def __init__(self):
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
        instance = hand.add_hand(plant)
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(hand.GRASP_FRAME, instance), RigidTransform())
        plant.Finalize()
        self._diagram = builder.Build()
        self._plant = plant
        self._instance = instance
        self._context = self._diagram.CreateDefaultContext()
        self._plant_context = plant.GetMyMutableContextFromRoot(self._context)
        inspector = scene_graph.model_inspector()
        entries = []
        for body_index in plant.GetBodyIndices(instance):
            body = plant.get_body(body_index)
            for geometry_id in plant.GetCollisionGeometriesForBody(body):
                shape = inspector.GetShape(geometry_id)
                if isinstance(shape, Box):
                    half = np.array([shape.width(), shape.depth(), shape.height()]) / 2
                elif isinstance(shape, Sphere):
                    half = np.full(3, shape.radius())
                elif isinstance(shape, (Capsule, Cylinder)):
                    extra = shape.radius() if isinstance(shape, Capsule) else 0.0
                    half = np.array([shape.radius(), shape.radius(), shape.length() / 2 + extra])
                else:
                    raise RuntimeError(f"hand collision shape {type(shape).__name__} is not supported")
                entries.append((body, inspector.GetPoseInFrame(geometry_id), half))
        self._entries = entries
        self._half_extents = np.array([half for _, _, half in entries])
        self._build_kinematics()

    def _build_kinematics(self) -> None:
        """The hand's kinematic tree for `boxes_batch`: per body, its parent, the revolute joint's
        fixed poses and axis (or a constant parent-child pose for welds), in parent-first order."""
        plant, context = self._plant, self._plant_context
        names = list(hand.JOINT_NAMES)
        bodies = [plant.get_body(index) for index in plant.GetBodyIndices(self._instance)]
        parent_joint = {}
        for joint_index in plant.GetJointIndices(self._instance):
            joint = plant.get_joint(joint_index)
            parent_joint[joint.child_body().index()] = joint
        order, placed = [], set()
        while len(order) < len(bodies):
            progressed = False
            for body in bodies:
                if body.index() in placed:
                    continue
                joint = parent_joint.get(body.index())
                parent = None if joint is None else joint.parent_body().index()
                if joint is not None and parent in [b.index() for b in bodies] and parent not in placed:
                    continue
                placed.add(body.index())
                order.append(body)
                progressed = True
            if not progressed:
                raise RuntimeError("the hand's kinematic tree has a cycle")
        slot = {body.index(): i for i, body in enumerate(order)}
        steps = []  # (slot, parent slot or -1, X_PF (4x4), axis_F or None, joint column, X_MC (4x4))
        for body in order:
            joint = parent_joint.get(body.index())
            X_GB = plant.EvalBodyPoseInWorld(context, body).GetAsMatrix4()
            parent = None if joint is None else slot.get(joint.parent_body().index())
            if isinstance(joint, RevoluteJoint) and parent is not None:
                X_PF = joint.frame_on_parent().GetFixedPoseInBodyFrame().GetAsMatrix4()
                X_CM = joint.frame_on_child().GetFixedPoseInBodyFrame().GetAsMatrix4()
                steps.append((slot[body.index()], parent, X_PF, np.asarray(joint.revolute_axis(), dtype=float),
                              names.index(joint.name()), np.linalg.inv(X_CM)))
            elif parent is not None:
                # A weld: the constant pose of the child in its parent.
                X_GP = plant.EvalBodyPoseInWorld(context, order[parent]).GetAsMatrix4()
                steps.append((slot[body.index()], parent, np.linalg.inv(X_GP) @ X_GB, None, -1, np.eye(4)))
            else:
                steps.append((slot[body.index()], -1, X_GB, None, -1, np.eye(4)))  # the root, fixed in G
        self._steps = steps
        self._num_bodies = len(order)
        self._entry_slots = np.array([slot[body.index()] for body, _, _ in self._entries])
        self._X_BS = np.array([X_BS.GetAsMatrix4() for _, X_BS, _ in self._entries])

    @property
    def body_names(self) -> tuple[str, ...]:
        """The name of the hand body each box belongs to (K,), in the boxes' order."""
        return tuple(body.name() for body, _, _ in self._entries)

    @functools.lru_cache(maxsize=256)
    def _boxes_cached(self, key: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        hand.set_joint_positions(self._plant, self._plant_context, self._instance, np.array(key))
        centers, rotations = [], []
        for body, X_BS, _ in self._entries:
            X_GS = self._plant.EvalBodyPoseInWorld(self._plant_context, body) @ X_BS
            centers.append(X_GS.translation())
            rotations.append(X_GS.rotation().matrix())
        return np.array(centers), np.array(rotations), self._half_extents

    def boxes(self, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The boxes for one (12,) joint vector (rad), by Drake's forward kinematics (cached)."""
        key = tuple(np.round(np.asarray(joints, dtype=float), 4).tolist())
        return self._boxes_cached(key)

    def boxes_batch(self, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The boxes for N joint vectors (N, 12) (rad) at once, by numpy forward kinematics on the
        same kinematic tree: (centers (N, K, 3), rotations (N, K, 3, 3), half_extents (K, 3)), in G."""
        joints = np.asarray(joints, dtype=float).reshape(-1, hand.NUM_JOINTS)
        count = len(joints)
        X_GB = np.empty((self._num_bodies, count, 4, 4))
        for body, parent, X_PF, axis, column, X_MC in self._steps:
            if parent < 0:
                X_GB[body] = X_PF
                continue
            if axis is None:
                X_GB[body] = X_GB[parent] @ X_PF
                continue
            angle = joints[:, column]
            x, y, z = axis
            K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
            X_FM = np.zeros((count, 4, 4))
            X_FM[:, :3, :3] = (np.eye(3) + np.sin(angle)[:, None, None] * K
                               + (1.0 - np.cos(angle))[:, None, None] * (K @ K))
            X_FM[:, 3, 3] = 1.0
            X_GB[body] = X_GB[parent] @ X_PF @ X_FM @ X_MC
        X_GS = X_GB[self._entry_slots] @ self._X_BS[:, None]  # (K, N, 4, 4)
        X_GS = np.swapaxes(X_GS, 0, 1)
        return X_GS[..., :3, 3].copy(), X_GS[..., :3, :3].copy(), self._half_extents


@functools.lru_cache(maxsize=1)
def hand_boxes() -> HandBoxes:
    """The process-wide `HandBoxes` (built on first use, ~50 ms)."""
    return HandBoxes()


def box_corners(centers, rotations, half_extents) -> np.ndarray:
    """(K, 8, 3) corners of K boxes (centers (K, 3), rotations (K, 3, 3) axes as columns, half (K, 3))."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    return centers[:, None, :] + np.einsum("kij,kmj->kmi", rotations, signs[None, :, :] * half_extents[:, None, :])


def lowest_hand_height(X_TG: np.ndarray, joints: np.ndarray) -> float:
    """Height (m) above the table (frame T: z up, the surface at z = 0) of the lowest corner of the
    hand's collision boxes with the grasp frame at X_TG (4x4) and the fingers at ``joints`` (12,) rad."""
    corners_G = box_corners(*hand_boxes().boxes(np.asarray(joints, dtype=float))).reshape(-1, 3)
    X_TG = np.asarray(X_TG, dtype=float)
    return float((corners_G @ X_TG[2, :3] + X_TG[2, 3]).min())
