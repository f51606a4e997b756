"""Heuristic grasp sampler (FFHNet's data pipeline) adapted to the Robotiq 3-finger hand.

FFHNet's planner puts the palm on an outward surface normal n with noise, approach = -n, and a random
preshape between open and half closed, skipping bottom faces and faces wider than the hand. Done
naively with this hand, ~90 % of samples put it inside the object or the table (ANCHORS §3): the grasp
frame's origin is inside the palm, the finger opening is centred ~2 cm off the approach axis (toward
+z of the grasp frame), the palm is 13 cm wide and the fingers reach 0.156 m. This sampler therefore:

* closes the fingers across the object's narrowest local width: the grasp frame's z (the closing
  direction, thumb at -z, scissor fingers at +z) is the tangent direction with the smallest extent of
  the object points in the hand's reach, and the face is skipped if even that is wider than the hand;
* centres the finger opening (hand.OPENING_CENTER, ~(x, 0, +0.02) in G) on the object's mid-line
  along that direction, instead of putting the grasp frame's origin on the normal;
* ties the standoff to the finger reach: the surface point sits between just in front of the palm
  face and a few centimetres inside the fingertips' reach, deeper for wide objects (the open fingers
  splay outward, so the opening is 9 cm wide at the palm and ~20 cm at the fingertips);
* orients low side grasps away from the table: it tilts the approach downward (palm up) until the
  hand's collision boxes clear the table, and drops the grasp if no tilt does;
* rejects candidates whose hand boxes (at the chosen preshape, by forward kinematics) contain object
  points, then retries with fresh noise and a fresh preshape.

Frames: O the object (or cloud) frame in which points, normals and the returned grasps are expressed;
T the table frame (z up, the table surface is z = 0); G the grasp frame ``palm_link_robotiq``. Lengths in
metres, angles in radians. Grasps are `GraspCandidates` with frame "object" (mesh) or "cloud" (cloud).
"""

from __future__ import annotations

import dataclasses as dc
import functools

import numpy as np

from dexdrake import hand
from dexdrake.errors import DexdrakeError
from dexdrake.learning.grasps import GraspCandidates


@dc.dataclass
class HeuristicSamplerConfig:
    """Tunable numbers of the heuristic sampler (m, rad)."""

    # Surface points sampled from a mesh (candidate grasp points and collision/width probes).
    num_surface_points: int = 3000
    # Normals pointing down more than this (cos of the angle to -z of the table) are bottom faces.
    bottom_face_cos: float = 0.5
    # Clearance (m) between the palm's front face and the surface point, range of the standoff beyond it.
    palm_clearance: float = 0.006
    # The surface point lies at most this far (m) behind the open fingertips along the approach.
    min_finger_overlap: float = 0.03
    # The object's middle along the approach lies at most this far (m) behind the open fingertips.
    wrap_depth: float = 0.05
    # Half-width (m) of the band (along G's y) whose object points must all fit between the fingers.
    hand_half_width: float = 0.1
    # Width margin (m): local widths above hand.SPAN minus this are skipped.
    span_margin: float = 0.03
    # Half-width (m) of the slab around the grasp axis (along G's y) whose points set the local width.
    slab_half_width: float = 0.045
    # Position noise (uniform, m, per axis) and rotation noise (uniform, rad) about the approach
    # (roll) and the two other axes (pitch, yaw) (FFHNet: 0.01, 0.7, 0.3, 0.3).
    position_noise: float = 0.01
    roll_noise: float = 0.3
    tilt_noise: float = 0.15
    # Downward approach tilts (rad) tried, in order, until the hand clears the table.
    table_tilts: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75)
    # Hand-table clearance (m) and growth of the hand boxes (m) for the object-point test.
    table_clearance: float = 0.004
    collision_inflation: float = 0.002
    # Thin objects (depth along the approach below 2 * min_finger_overlap): the surface point lies at
    # most this fraction of the depth behind the open fingertips (low flat objects lying on the table
    # need the fingertips near the table, so beside the object's lower part).
    thin_overlap_fraction: float = 0.5
    # Standoffs tried per candidate orientation (a shuffled, jittered grid between palm and fingertips).
    num_standoffs: int = 6
    # Candidates tried per requested grasp before giving up.
    max_attempts_per_grasp: int = 40
    # Number of tangent directions examined for the closing axis.
    num_closing_directions: int = 12


# --- the hand's collision boxes by forward kinematics ---------------------------------------------


class HandBoxes:
    """The hand's collision geometry as oriented boxes in the grasp frame G, for a joint vector.

    Spheres and capsules become their bounding boxes. ``boxes(joints)`` returns
    (centers (K, 3), rotations (K, 3, 3) box axes as columns, half_extents (K, 3)), all in G, metres.
    Built once per process (a hand-only MultibodyPlant with the grasp frame welded to the world).
    """

    def __init__(self):
        from pydrake.geometry import Box, Capsule, Cylinder, Sphere
        from pydrake.math import RigidTransform
        from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
        from pydrake.systems.framework import DiagramBuilder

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
        from pydrake.multibody.tree import RevoluteJoint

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


def _points_in_boxes(points_G: np.ndarray, centers, rotations, half_extents, margin: float) -> bool:
    """Whether any point (M, 3) lies inside any box shrunk by ``margin``."""
    for center, rotation, half in zip(centers, rotations, half_extents):
        local = (points_G - center) @ rotation
        if np.any(np.all(np.abs(local) < half - margin, axis=1)):
            return True
    return False


def _box_corners(centers, rotations, half_extents) -> np.ndarray:
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    # (K, 8, 3): center + R @ (sign * half)
    return centers[:, None, :] + np.einsum("kij,kmj->kmi", rotations, signs[None, :, :] * half_extents[:, None, :])


# --- small rotation helpers -------------------------------------------------------------------


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    x, y, z = axis
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def _orthonormalize(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    result = u @ vt
    if np.linalg.det(result) < 0:
        u[:, -1] *= -1
        result = u @ vt
    return result


def _tangent_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(normal, u)


# --- the sampler ------------------------------------------------------------------------------


@dc.dataclass(frozen=True)
class _Table:
    """The table plane in frame O: points p with up · p < height are below the table surface."""

    up_O: np.ndarray
    height: float


def _sample(points_O, normals_O, probes_O, num_grasps: int, rng: np.random.Generator, table: _Table | None,
            frame: str, config: HeuristicSamplerConfig, diagnostics: dict | None = None) -> GraspCandidates:
    if num_grasps < 0:
        raise DexdrakeError(f"num_grasps must be >= 0, got {num_grasps}")
    if num_grasps == 0 or len(points_O) == 0:
        return GraspCandidates.empty(frame)
    boxes = hand_boxes()
    opening = np.asarray(hand.OPENING_CENTER, dtype=float)
    palm_front = 0.0426  # x of the palm's front face in G (hand.py's docstring; fingers leave it there)
    reach = float(hand.FINGERTIP_REACH)
    max_width = float(hand.SPAN) - config.span_margin

    candidates = np.arange(len(points_O))
    if table is not None:
        facing_down = normals_O @ table.up_O < -config.bottom_face_cos
        candidates = candidates[~facing_down]
    if len(candidates) == 0:
        return GraspCandidates.empty(frame)

    rotations, translations, joints = [], [], []
    rejected = diagnostics if diagnostics is not None else {}
    for reason in ("nothing_in_reach", "too_wide", "table", "object"):
        rejected.setdefault(reason, 0)
    attempts = 0
    max_attempts = config.max_attempts_per_grasp * num_grasps
    while len(rotations) < num_grasps and attempts < max_attempts:
        attempts += 1
        index = candidates[rng.integers(len(candidates))]
        p, n = points_O[index], normals_O[index]
        x_axis = -n
        # Object points within reach in front of the palm along the approach, relative to p.
        relative = probes_O - p
        depth = relative @ x_axis
        in_reach = (depth > -0.01) & (depth < reach - palm_front)
        near = relative[in_reach]
        if len(near) == 0:
            rejected["nothing_in_reach"] += 1
            continue
        # Closing direction: the tangent direction with the smallest local width (random sign).
        u, v = _tangent_basis(n)
        angles = rng.uniform(0, np.pi) + np.arange(config.num_closing_directions) * np.pi / config.num_closing_directions
        best = None
        for angle in angles:
            z_axis = np.cos(angle) * u + np.sin(angle) * v
            y_axis = np.cross(z_axis, x_axis)
            across = np.abs(near @ y_axis)
            slab = near[across < config.slab_half_width]
            if len(slab) == 0:
                continue
            along = slab @ z_axis
            width = along.max() - along.min()
            # The hand's whole width must fit too (a corner of a big box is narrow only locally).
            wide = near[across < config.hand_half_width] @ z_axis
            if wide.max() - wide.min() > max_width:
                continue
            if best is None or width < best[0]:
                best = (width, z_axis, 0.5 * (along.max() + along.min()), float((slab @ x_axis).max()))
        if best is None or best[0] > max_width:
            rejected["too_wide"] += 1
            continue
        width, z_axis, mid, object_depth = best
        if rng.random() < 0.5:
            z_axis = -z_axis
            mid = -mid
        y_axis = np.cross(z_axis, x_axis)
        R = np.column_stack([x_axis, y_axis, z_axis])
        # Noise: roll about the approach, small pitch / yaw.
        R = R @ _axis_angle(np.array([1.0, 0.0, 0.0]), rng.uniform(-config.roll_noise, config.roll_noise))
        R = R @ _axis_angle(np.array([0.0, 1.0, 0.0]), rng.uniform(-config.tilt_noise, config.tilt_noise))
        R = R @ _axis_angle(np.array([0.0, 0.0, 1.0]), rng.uniform(-config.tilt_noise, config.tilt_noise))
        # Standoff: the surface point between just in front of the palm and min_finger_overlap behind
        # the open fingertips; the fingers splay outward, so wide objects need deep standoffs: try a
        # shuffled grid and keep the first that clears the object and the table.
        # The object's middle (half its depth behind the surface point) sits within wrap_depth of
        # the fingertips, so the closing fingers reach past it instead of squeezing it out.
        low = max(palm_front + config.palm_clearance, reach - 0.5 * object_depth - config.wrap_depth)
        # (thin objects: the surface point may sit closer to the fingertips, so they clear the table)
        high = max(low, reach - min(config.min_finger_overlap, config.thin_overlap_fraction * max(object_depth, 0.0)))
        standoffs = rng.permutation(np.linspace(low, high, config.num_standoffs))
        standoffs = np.clip(standoffs + rng.uniform(-0.5, 0.5, size=len(standoffs)) * (high - low)
                            / max(config.num_standoffs - 1, 1), low, high)
        target = p + mid * R[:, 2]  # the object's mid-line along the closing direction
        noise = rng.uniform(-config.position_noise, config.position_noise, size=3)
        q = np.asarray(hand.random_preshape(rng), dtype=float)
        centers, box_rotations, half = boxes.boxes(q)
        corners_G = _box_corners(centers, box_rotations, half).reshape(-1, 3)

        accepted, reason = None, "table"
        for tilt in (config.table_tilts if table is not None else (0.0,)):
            R_tilted = R
            if tilt > 0.0:
                # Tilt the approach toward -up (palm up), about the horizontal axis perpendicular to it.
                horizontal = np.cross(R[:, 0], table.up_O)
                if np.linalg.norm(horizontal) < 1e-6:
                    break  # a vertical approach cannot be tilted away from the table this way
                R_tilted = _orthonormalize(_axis_angle(horizontal, -tilt) @ R)
            for standoff in standoffs:
                p_OG = target - R_tilted @ np.array([standoff, 0.0, opening[2]]) + noise
                if table is not None:
                    corners_O = corners_G @ R_tilted.T + p_OG
                    if np.min(corners_O @ table.up_O) < table.height + config.table_clearance:
                        continue
                probes_G = (probes_O - p_OG) @ R_tilted
                if _points_in_boxes(probes_G, centers, box_rotations, half, -config.collision_inflation):
                    reason = "object"
                    continue
                accepted = (R_tilted, p_OG)
                break
            if accepted is not None:
                break
        if accepted is None:
            rejected[reason] += 1
            continue
        rotations.append(accepted[0])
        translations.append(accepted[1])
        joints.append(q)

    if not rotations:
        return GraspCandidates.empty(frame)
    return GraspCandidates.unscored(np.array(rotations), np.array(translations), np.array(joints), frame=frame)


def sample_surface(mesh, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted random surface points (count, 3) and their face normals (count, 3) of a trimesh."""
    areas = np.asarray(mesh.area_faces, dtype=float)
    if len(areas) == 0 or areas.sum() <= 0:
        raise DexdrakeError("the object's surface mesh has no area; pass a closed, non-degenerate mesh")
    faces = rng.choice(len(areas), size=count, p=areas / areas.sum())
    r1, r2 = rng.random(count), rng.random(count)
    flip = r1 + r2 > 1
    r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
    triangles = np.asarray(mesh.triangles)[faces]
    points = triangles[:, 0] + r1[:, None] * (triangles[:, 1] - triangles[:, 0]) + r2[:, None] * (
        triangles[:, 2] - triangles[:, 0])
    return points, np.asarray(mesh.face_normals)[faces]


def sample_grasps_on_mesh(mesh, num_grasps: int, rng: np.random.Generator, X_TO: np.ndarray | None = None,
                          config: HeuristicSamplerConfig | None = None, diagnostics: dict | None = None
                          ) -> GraspCandidates:
    """Heuristic grasps on a surface mesh (trimesh, frame O) -> GraspCandidates in frame "object".

    ``X_TO`` (4x4), when given, is the object's pose in a table frame T (z up, surface z = 0): grasps
    from below the table, bottom faces and grasps whose hand would hit the table are avoided. Returns
    at most ``num_grasps`` grasps (fewer if the object offers no feasible ones). ``diagnostics``, when
    given, receives counts of rejected candidates per reason.
    """
    config = config or HeuristicSamplerConfig()
    points, normals = sample_surface(mesh, config.num_surface_points, rng)
    table = None
    if X_TO is not None:
        X_TO = np.asarray(X_TO, dtype=float)
        up_O = X_TO[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        # z_T(p) = up_O · p + z_T(origin of O), so the surface z_T = 0 is up_O · p = -X_TO[2, 3].
        table = _Table(up_O=up_O, height=-float(X_TO[2, 3]))
    return _sample(points, normals, points, num_grasps, rng, table, "object", config, diagnostics)


def estimate_normals(points: np.ndarray, radius: float = 0.01, max_neighbours: int = 30) -> np.ndarray:
    """Unit normals (N, 3) for a point cloud with open3d, oriented away from the cloud's centroid."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=float)))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_neighbours))
    normals = np.asarray(cloud.normals).copy()
    outward = np.einsum("ij,ij->i", normals, points - points.mean(axis=0)) < 0
    normals[outward] *= -1
    return normals


def sample_grasps_on_cloud(points: np.ndarray, normals: np.ndarray | None = None, num_grasps: int = 100,
                           rng: np.random.Generator | None = None, table_height: float | None = None,
                           config: HeuristicSamplerConfig | None = None, diagnostics: dict | None = None
                           ) -> GraspCandidates:
    """Heuristic grasps on an object point cloud (N, 3) with outward normals -> frame "cloud".

    The cloud's frame must have z up when ``table_height`` (the table surface's z, m) is given.
    Normals are estimated with open3d (oriented away from the centroid) when not given.
    """
    config = config or HeuristicSamplerConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 10:
        raise DexdrakeError(f"a point cloud must be (N, 3) with N >= 10, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise DexdrakeError("the point cloud contains NaN or inf; remove invalid points first")
    if normals is None:
        normals = estimate_normals(points)
    normals = np.asarray(normals, dtype=float)
    if normals.shape != points.shape:
        raise DexdrakeError(f"normals must match the points' shape {points.shape}, got {normals.shape}")
    normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    table = None if table_height is None else _Table(up_O=np.array([0.0, 0.0, 1.0]), height=float(table_height))
    return _sample(points, normals, points, num_grasps, rng, table, "cloud", config, diagnostics)


@dc.dataclass(frozen=True)
class PlannedTrial:
    """One heuristic grasp and the scene it is tried in: stable pose index, yaw (rad), X_OG, joints."""

    stable_pose_index: int
    yaw: float
    X_OG: np.ndarray
    joints: np.ndarray


def plan_heuristic_trials(obj, num_trials: int, seed: int = 0,
                          config: HeuristicSamplerConfig | None = None) -> list[PlannedTrial]:
    """``num_trials`` heuristic grasps on ``obj`` (an ObjectModel), each with a stable pose drawn by
    its probability and a uniform yaw. Deterministic in ``seed``; fewer when the object offers none."""
    rng = np.random.default_rng(seed)
    poses = obj.stable_poses()
    if not poses:
        raise DexdrakeError(f"object {obj.name!r} has no stable pose on a table")
    probabilities = np.array([probability for _, probability in poses], dtype=float)
    probabilities = probabilities / probabilities.sum()
    pose_indices = rng.choice(len(poses), size=num_trials, p=probabilities)
    mesh = obj.surface_mesh()
    planned = []
    for pose_index in sorted(set(pose_indices.tolist())):
        count = int(np.sum(pose_indices == pose_index))
        grasps = sample_grasps_on_mesh(mesh, count, rng, X_TO=poses[pose_index][0], config=config)
        for i in range(len(grasps)):
            planned.append(PlannedTrial(pose_index, float(rng.uniform(0.0, 2.0 * np.pi)), grasps.poses[i],
                                        grasps.joints[i]))
    order = rng.permutation(len(planned))
    return [planned[i] for i in order]
