"""The scene-consistency check: drop grasp candidates whose hand meets what the camera saw.

Every grasp source (DexGAN, FFHNet, the heuristic sampler) can propose a palm pose that puts the hand
into the object, under the table or into space the camera cannot see. Before ranking, `check_grasps`
rejects a candidate when one of the hand's collision boxes (`dexdrake.hand_boxes`, by forward
kinematics at the candidate's joints), anywhere along the approach from its start to the grasp pose
(the guarded approach starts ``approach_distance`` behind the grasp along -x of G), meets

* the table: a box corner below the fitted table plane (perception's RANSAC plane) plus
  ``table_clearance`` (reason ``table``);
* the observed cloud: a point of the segmented cloud, thinned to one point per 3 mm cube, inside a
  box grown by ``inflation`` and swept along the approach (reason ``cloud``; exact);
* occluded space: a point of a box whose projection into the depth image lands on a pixel whose
  measured depth is smaller than the point's depth by more than ``occlusion_margin`` (reason
  ``occluded``). The points are each box's regular grid of cells no larger than
  ``occlusion_resolution`` (their centres), at ``approach_samples`` poses along the approach. The
  target's own pixels (those its cloud projects to, grown by a pixel) do not occlude unless
  ``occluded_by_target``: an enclosing grasp's fingers reach around the target into the space behind
  its visible surface, which the camera cannot see (measured in the default scene: with the target
  occluding, the best-ranked heuristic grasp, which lifts the can, and 152 of its 400 candidates were
  rejected, every one by a finger link 3-11 cm behind the can's visible side).

The tests run in that order and each runs only on the candidates still kept. `check_grasps` decides
exactly that, vectorised over candidates and boxes (numpy only), with bounds that settle most boxes
without looking at a point:

* kinematics: the palm's box (no joints) meets the table first, then forward kinematics straight into
  the camera frame for the rest, all fingers of a depth in the tree at once (`_HandKinematics`);
* cloud: each swept box is split in eight while its axis-aligned bounds hold an occupied 3 mm voxel
  (a summed-volume table answers with 8 look-ups); one with an occupied voxel inside its inscribed
  cube is a hit; once its bounds span at most CLOUD_BUCKET_SPAN 1 cm buckets (CLOUD_TAIL_SPAN for
  the last few boxes) the points of those buckets are tested exactly;
* occlusion: only the candidates' image footprint is read. Every pixel gets a ceiling, the highest
  point above the table plane it can occlude (`_ceiling`); pixels whose ceiling is under the table
  clearance cannot occlude a candidate that passed the table test and are dropped (with one object on
  a table, usually every pixel left). A hand is clear when its footprint misses the pixels left, lies
  in front of the nearest of them or above the highest ceiling; the boxes of the others by a
  summed-area table of those pixels; the grid-cell centres of the boxes left are then projected
  (OCCLUSION_DIRECT at most) or searched with min-depth and max-ceiling image pyramids.

`dexdrake.scene_check_reference.reference_check_grasps` is the first, slower implementation of the
same decisions, kept for the tests (tests/test_scene_check.py checks that both reject the same
candidates) and the benchmark (`dexdrake.benchmarks.scene_check`).

Frames: C the depth camera's optical frame (+z out of the lens, +x right, +y down), G the grasp frame
``palm_link_robotiq``, F the frame the candidates are expressed in (X_CF maps it to C). Metres. One
function serves `dexdrake evaluate`, `dexdrake generate` and the GraspRanker.
"""

# No `from __future__ import annotations`: Drake's yaml_load_typed reads SceneCheckConfig's field types
# (a scenario field, GraspingConfig.scene_check).

import dataclasses as dc
import functools
import itertools
import typing

import numpy as np

from dexdrake.errors import DexdrakeError
from dexdrake.hand_boxes import hand_boxes

# Rejection reasons; a candidate gets the first test it fails, in this order.
KEPT, TABLE, CLOUD, OCCLUDED = 0, 1, 2, 3
REASONS = ("kept", "table", "cloud", "occluded")

# The cloud test's points: one per cube of this side (m), the first in the cloud's order; those cubes are
# also the voxels of its summed-volume table.
CLOUD_POINT_VOXEL = 0.003
# The cloud test's point buckets (m): a box whose swept bounds span at most CLOUD_BUCKET_SPAN buckets
# per axis (full extent at most CLOUD_BUCKET_SPAN - 1 buckets) is tested against those buckets' points.
CLOUD_BUCKET = 0.01
CLOUD_BUCKET_SPAN = 5
# With at most CLOUD_TAIL boxes left to split, those whose bounds span up to CLOUD_TAIL_SPAN buckets
# are tested exactly at once (fewer passes for a few boxes).
CLOUD_TAIL = 400
CLOUD_TAIL_SPAN = 9
# The occlusion test evaluates the grid-cell centres of the boxes it could not clear directly when
# there are at most this many (all approach samples), else it searches them by the min-depth pyramid.
OCCLUSION_DIRECT = 30000
# Pixels around each target pixel that count as the target (for occluded_by_target false).
TARGET_GROWTH_PIXELS = 1


@dc.dataclass
class SceneCheckConfig:
    """The scene-consistency check before ranking (metres)."""

    # Reject candidates whose hand meets the observed scene; false turns the check off (ablation).
    enabled: bool = True
    # Length of the approach checked behind the grasp along -x of G: the guarded approach's start
    # (dexdrake.datagen.lift_trial.LiftTrialConfig.approach_distance in `dexdrake evaluate`).
    approach_distance: float = 0.025
    # Growth of the hand's boxes for the cloud test (negative shrinks them).
    inflation: float = 0.0
    # Every box corner must stay at least this far above the fitted table plane (negative tolerates
    # that much penetration, e.g. for a noisy plane fit).
    table_clearance: float = -0.002
    # A point is occluded when the depth image's depth at its pixel is smaller than its own depth by
    # more than this.
    occlusion_margin: float = 0.02
    # The occlusion test's points: the centres of each box's regular grid of cells whose largest full
    # edge is at most this (the box halved along every axis until it is).
    occlusion_resolution: float = 0.012
    # Approach poses sampled for the occlusion test (grasp pose and approach start included; >= 2).
    approach_samples: int = 3
    # Whether the space behind the target's own pixels counts as occluded. False (default): only
    # other surfaces occlude (the table, the robot, other objects); the fingers of an enclosing grasp
    # go behind the target's visible surface, and the cloud test keeps the hand out of that surface.
    occluded_by_target: bool = False

    def validate(self) -> None:
        if not self.approach_distance >= 0.0:
            raise DexdrakeError(f"scene_check: approach_distance must be >= 0 (m), got {self.approach_distance}")
        if not self.occlusion_margin >= 0.0:
            raise DexdrakeError(f"scene_check: occlusion_margin must be >= 0 (m), got {self.occlusion_margin}")
        if not self.occlusion_resolution > 0.0:
            raise DexdrakeError(f"scene_check: occlusion_resolution must be > 0 (m), got {self.occlusion_resolution}")
        if int(self.approach_samples) < 2:
            raise DexdrakeError(f"scene_check: approach_samples must be >= 2, got {self.approach_samples}")


class DepthPyramid:
    """Min-pooled copies of a depth image (levels of 2x2 minima), flattened into one array.

    Invalid pixels (0, NaN, +inf: too near, missing, too far) count as +inf: they show no surface.
    """

    def __init__(self, depth: np.ndarray):
        depth = np.asarray(depth, dtype=np.float32)
        if depth.ndim == 3:
            depth = depth[..., 0]
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.inf).astype(np.float32)
        self.height, self.width = depth.shape
        levels, offsets, widths = [], [], []
        offset, level = 0, depth
        while True:
            levels.append(level.reshape(-1))
            offsets.append(offset)
            widths.append(level.shape[1])
            offset += level.size
            if level.shape[0] == 1 and level.shape[1] == 1:
                break
            rows, cols = -(-level.shape[0] // 2) * 2, -(-level.shape[1] // 2) * 2
            padded = np.full((rows, cols), np.inf, dtype=np.float32)
            padded[:level.shape[0], :level.shape[1]] = level
            level = padded.reshape(rows // 2, 2, cols // 2, 2).min(axis=(1, 3))
        self.flat = np.concatenate(levels)
        self.offsets = np.array(offsets, dtype=np.int64)
        self.widths = np.array(widths, dtype=np.int64)
        self.num_levels = len(levels)
        self.heights = np.array([-(-self.height // (1 << k)) for k in range(self.num_levels)], dtype=np.int64)


@dc.dataclass(frozen=True, eq=False)
class SceneObservation:
    """What the camera saw, in its optical frame C (metres).

    ``points_C`` (P, 3) the segmented object cloud; ``table_normal_C`` (3,) / ``table_offset`` the table
    plane n · p + d = 0 with n pointing up (away from the table), or None without a table;
    ``depth`` (H, W) the depth image and ``intrinsics`` (dexdrake.perception.CameraIntrinsics) its
    camera, or None (then occluded space is not tested).
    """

    points_C: np.ndarray
    table_normal_C: typing.Optional[np.ndarray] = None
    table_offset: float = 0.0
    depth: typing.Optional[np.ndarray] = None
    intrinsics: typing.Any = None

    @classmethod
    def from_world(cls, X_WC, points_C, table_normal_W=None, table_offset_W: float = 0.0, depth=None,
                   intrinsics=None) -> "SceneObservation":
        """An observation whose table plane n_W · p_W + d_W = 0 is given in the world (X_WC the camera)."""
        X_WC = np.asarray(X_WC, dtype=float)
        normal_C, offset_C = None, 0.0
        if table_normal_W is not None:
            normal_W = np.asarray(table_normal_W, dtype=float)
            normal_C = X_WC[:3, :3].T @ normal_W
            offset_C = float(table_offset_W + normal_W @ X_WC[:3, 3])
        return cls(np.asarray(points_C, dtype=float).reshape(-1, 3), normal_C, offset_C, depth, intrinsics)

    @classmethod
    def from_segmented_cloud(cls, cloud, depth=None, intrinsics=None) -> "SceneObservation":
        """From a `dexdrake.perception.SegmentedCloud`: its points, its RANSAC table plane (or a level
        plane at ``table_height``) and, when it carries them, its depth image and intrinsics."""
        plane = getattr(cloud, "table_plane", None)
        normal_W, offset_W = None, 0.0
        if plane is not None:
            normal_W, offset_W = np.asarray(plane.normal, dtype=float), float(plane.offset)
        elif cloud.table_height is not None:
            normal_W, offset_W = np.array([0.0, 0.0, 1.0]), -float(cloud.table_height)
        depth = depth if depth is not None else getattr(cloud, "depth_image", None)
        intrinsics = intrinsics if intrinsics is not None else getattr(cloud, "intrinsics", None)
        return cls.from_world(cloud.X_WC, cloud.points_C, normal_W, offset_W, depth, intrinsics)


@dc.dataclass(frozen=True)
class SceneCheckResult:
    """Per candidate (N,): ``keep`` (bool) and ``reason`` (index into REASONS; 0 = kept)."""

    keep: np.ndarray
    reason: np.ndarray

    def counts(self) -> dict:
        """{reason name: number of candidates} (``kept`` included)."""
        return {name: int(np.sum(self.reason == code)) for code, name in enumerate(REASONS)}


def valid_depth(depth) -> np.ndarray:
    """(H, W) float32 depth with invalid pixels (0, NaN, +inf) as +inf; a (H, W, 1) image is squeezed."""
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim == 3:
        depth = depth[..., 0]
    return np.where(np.isfinite(depth) & (depth > 0), depth, np.float32(np.inf))


def occluding_depth(scene: SceneObservation, occluded_by_target: bool = False) -> typing.Optional[np.ndarray]:
    """The depth image whose finite pixels occlude (valid_depth); with ``occluded_by_target`` false the
    target's pixels (where its cloud projects, grown by TARGET_GROWTH_PIXELS) are +inf. None without
    a depth image and intrinsics."""
    if scene.depth is None or scene.intrinsics is None:
        return None
    depth = valid_depth(scene.depth)
    intrinsics = scene.intrinsics
    if (depth.shape[1], depth.shape[0]) != (intrinsics.width, intrinsics.height):
        raise DexdrakeError(
            f"scene check: the depth image is {depth.shape[1]}x{depth.shape[0]} but the intrinsics are "
            f"{intrinsics.width}x{intrinsics.height}; pass one camera's image and intrinsics")
    if not occluded_by_target:
        depth[_target_mask(scene)] = np.inf
    return depth


def _target_mask(scene: SceneObservation) -> np.ndarray:
    """(H, W) bool: the pixels the target's cloud projects to, grown by TARGET_GROWTH_PIXELS."""
    intrinsics = scene.intrinsics
    grow = TARGET_GROWTH_PIXELS
    height, width = intrinsics.height, intrinsics.width
    mask = np.zeros((height + 2 * grow, width + 2 * grow), dtype=bool)  # padded by `grow`
    points = np.asarray(scene.points_C, dtype=float).reshape(-1, 3)
    points = points[points[:, 2] > 1e-3]
    u = np.floor(intrinsics.focal_x * points[:, 0] / points[:, 2] + intrinsics.center_x + 0.5) + grow
    v = np.floor(intrinsics.focal_y * points[:, 1] / points[:, 2] + intrinsics.center_y + 0.5) + grow
    inside = (u >= 0) & (v >= 0) & (u < width + 2 * grow) & (v < height + 2 * grow)
    if np.any(inside):
        u, v = u[inside].astype(np.int64), v[inside].astype(np.int64)
        u0, u1, v0, v1 = u.min(), u.max(), v.min(), v.max()
        seen = np.zeros((v1 - v0 + 1 + 2 * grow, u1 - u0 + 1 + 2 * grow), dtype=bool)
        seen[v - v0 + grow, u - u0 + grow] = True
        # Grown by `grow` pixels along rows, then along columns (a square neighbourhood).
        for axis in (0, 1):
            grown = seen.copy()
            for step in range(1, grow + 1):
                if axis == 0:
                    grown[step:] |= seen[:-step]
                    grown[:-step] |= seen[step:]
                else:
                    grown[:, step:] |= seen[:, :-step]
                    grown[:, :-step] |= seen[:, step:]
            seen = grown
        top, left = v0 - grow, u0 - grow  # in padded pixels
        rows = slice(max(top, 0), min(top + seen.shape[0], mask.shape[0]))
        columns = slice(max(left, 0), min(left + seen.shape[1], mask.shape[1]))
        mask[rows, columns] = seen[rows.start - top:rows.stop - top, columns.start - left:columns.stop - left]
    return mask[grow:grow + height, grow:grow + width]


class _HandKinematics:
    """The hand's boxes (`dexdrake.hand_boxes.HandBoxes`) for N grasps at once, by forward kinematics
    straight into the camera frame: each revolute joint as a constant transform, a rotation about z
    (two columns mixed) and a constant transform, so every product is a batch times a constant (one
    BLAS call) instead of a batch of 4 x 4 products."""

    def __init__(self):
        boxes = hand_boxes()
        self.half = np.array(boxes._half_extents, dtype=float)  # (K, 3)
        # Per body in parent-first order: (parent slot or -1, constant after the parent's rotated
        # frame, joint column or -1); its own constant after its rotation is kept in `post`.
        steps, post = [], {}
        for slot, parent, X_PF, axis, column, X_MC in boxes._steps:
            if axis is None:
                pre, own_post, column = X_PF, np.eye(4), -1
            else:
                Q = np.eye(4)
                Q[:3, :3] = _frame_with_z(np.asarray(axis, dtype=float))
                pre, own_post = X_PF @ Q, Q.T @ X_MC
            constant = pre if parent < 0 else post[parent] @ pre
            steps.append((slot, parent, constant, int(column)))
            post[slot] = own_post
        self.steps = steps
        self.boxes = [(int(slot), post[int(slot)] @ X_BS) for slot, X_BS in zip(boxes._entry_slots, boxes._X_BS)]
        # The same steps grouped by depth in the tree (the fingers side by side), for `poses`: per depth
        # the bodies' parents (rows of the previous depth), constants (B, 4, 4) and joint columns (a weld
        # turns by 0: the identity), and the boxes on those bodies (rows, constants, box indices).
        depth_of, row_of, levels = {}, {}, []
        for slot, parent, constant, column in steps:
            depth = 0 if parent < 0 else depth_of[parent] + 1
            depth_of[slot] = depth
            if depth == len(levels):
                levels.append([])
            row_of[slot] = len(levels[depth])
            levels[depth].append((slot, parent, constant, column))
        self.levels = []
        for depth, bodies in enumerate(levels):
            parents = np.array([0 if parent < 0 else row_of[parent] for _, parent, _, _ in bodies])
            constants = np.array([constant for _, _, constant, _ in bodies])
            columns = np.array([column for _, _, _, column in bodies])
            on = [(row_of[slot], constant, k) for k, (slot, constant) in enumerate(self.boxes) if depth_of[slot] == depth]
            self.levels.append((parents, constants, columns, np.array([r for r, _, _ in on]),
                                np.array([c for _, c, _ in on]), np.array([k for _, _, k in on])))

    def root_poses(self, X_CG: np.ndarray) -> tuple[np.ndarray, list]:
        """(the poses (R, N, 4, 4) in C of the boxes on the root body (the palm), their indices): they do
        not depend on the joints."""
        _, constants, _, rows, box_constants, chosen = self.levels[0]
        out = (X_CG.reshape(1, -1, 4) @ (constants[rows] @ box_constants)).reshape(len(chosen), len(X_CG), 4, 4)
        return out, list(chosen)

    def poses(self, X_CG: np.ndarray, joints: np.ndarray) -> np.ndarray:
        """(K, N, 4, 4) the boxes' poses in C (box axes as columns) for grasp poses X_CG (N, 4, 4) and
        joints (N, 12) (rad)."""
        count = len(X_CG)
        angles = np.concatenate([joints, np.zeros((count, 1))], axis=1)  # column -1: a weld, angle 0
        cosines, sines = np.cos(angles).T, np.sin(angles).T  # (13, N)
        out = np.empty((len(self.boxes), count, 4, 4))
        previous = X_CG.reshape(1, count * 4, 4)
        for parents, constants, columns, rows, box_constants, indices in self.levels:
            # Every body of this depth at once: its parent's rotated frame times its constant, turned.
            frame = (previous[parents] @ constants).reshape(len(parents), count, 4, 4)
            c, s = cosines[columns][:, :, None], sines[columns][:, :, None]
            x = frame[..., 0].copy()
            frame[..., 0] = c * x + s * frame[..., 1]
            frame[..., 1] = c * frame[..., 1] - s * x
            previous = frame.reshape(len(parents), count * 4, 4)
            out[indices] = (previous[rows] @ box_constants).reshape(len(indices), count, 4, 4)
        return out


def _frame_with_z(axis: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit vector ``axis`` (the identity for +z)."""
    z = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = helper - (helper @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


@functools.lru_cache(maxsize=1)
def _kinematics() -> _HandKinematics:
    return _HandKinematics()


class _PreparedScene:
    """A SceneObservation with what the tests look up built once: the cloud test's points, voxel table
    and buckets (`cloud`), and the target's pixels (`target_pixels`)."""

    def __init__(self, scene: SceneObservation):
        self.scene = scene
        self._cloud = None
        self._target = None
        if scene.depth is not None and scene.intrinsics is not None:
            height, width = np.shape(scene.depth)[:2]
            if (width, height) != (scene.intrinsics.width, scene.intrinsics.height):
                raise DexdrakeError(
                    f"scene check: the depth image is {width}x{height} but the intrinsics are "
                    f"{scene.intrinsics.width}x{scene.intrinsics.height}; pass one camera's image and intrinsics")

    def cloud(self) -> typing.Optional["_CloudIndex"]:
        if self._cloud is None:
            points = np.asarray(self.scene.points_C, dtype=float).reshape(-1, 3)
            self._cloud = _CloudIndex(points) if len(points) else False
        return self._cloud or None

    def target_pixels(self) -> np.ndarray:
        """(H, W) bool: the target's pixels (where its cloud projects, grown by TARGET_GROWTH_PIXELS)."""
        if self._target is None:
            self._target = _target_mask(self.scene)
        return self._target


def _prepare(scene) -> _PreparedScene:
    return scene if isinstance(scene, _PreparedScene) else _PreparedScene(scene)


def check_grasps(grasps, scene: SceneObservation, X_CF=None, config: SceneCheckConfig | None = None
                 ) -> SceneCheckResult:
    """Which candidates (a `GraspCandidates` in frame F) survive the scene (module docstring).

    X_CF (4, 4): frame F in the camera frame C (default identity: the candidates are in C). With
    ``config.enabled`` false every candidate is kept.
    """
    config = config or SceneCheckConfig()
    count = len(grasps)
    reason = np.zeros(count, dtype=np.int64)
    if count == 0 or not config.enabled:
        return SceneCheckResult(reason == KEPT, reason)
    config.validate()
    prepared = _prepare(scene)
    X_CF = np.eye(4) if X_CF is None else np.asarray(X_CF, dtype=float)
    X_FG = np.zeros((count, 4, 4))
    X_FG[:, :3, :3] = grasps.rotations
    X_FG[:, :3, 3] = grasps.translations
    X_FG[:, 3, 3] = 1.0
    # X_CG = X_CF X_FG, as (X_FG^T X_CF^T)^T: one product with a constant.
    X_CG = (X_FG.transpose(0, 2, 1).reshape(-1, 4) @ X_CF.T).reshape(count, 4, 4).transpose(0, 2, 1).copy()
    kinematics = _kinematics()
    half = kinematics.half
    sweep = -float(config.approach_distance) * X_CG[:, :3, 0]  # (N, 3): grasp pose -> approach start
    live = np.arange(count)
    if prepared.scene.table_normal_C is not None:
        # The palm's boxes first (no kinematics): a candidate whose palm meets the table is rejected.
        palm, chosen = kinematics.root_poses(X_CG)
        hit = _table_hits(prepared, palm, half[chosen], sweep, config, False)
        reason[hit] = TABLE
        live = live[~hit]
    if len(live) == 0:
        return SceneCheckResult(reason == KEPT, reason)
    joints = np.asarray(grasps.joints, dtype=float)
    X_C_boxes = kinematics.poses(X_CG if len(live) == count else X_CG[live], joints[live])  # (K, live, 4, 4)
    posed = live.copy()  # the candidates X_C_boxes holds, in its order

    table_tested = False
    for code, test in ((TABLE, _table_hits), (CLOUD, _cloud_hits), (OCCLUDED, _occluded_hits)):
        if len(live) == 0:
            break
        boxes = X_C_boxes if len(live) == len(posed) else X_C_boxes[:, np.searchsorted(posed, live)]
        hit = test(prepared, boxes, half, sweep[live], config, table_tested)
        if hit is None:
            continue
        table_tested |= code == TABLE
        reason[live[hit]] = code
        live = live[~hit]
    return SceneCheckResult(reason == KEPT, reason)


def filter_grasps(grasps, scene: SceneObservation, X_CF=None, config: SceneCheckConfig | None = None):
    """(the candidates that survive, in their order and frame; the SceneCheckResult)."""
    result = check_grasps(grasps, scene, X_CF, config)
    return grasps[np.flatnonzero(result.keep)], result


def filter_world_grasps(grasps_W, cloud, config: SceneCheckConfig):
    """The world-frame candidates that survive the scene a `dexdrake.perception.SegmentedCloud` saw (its
    points, table plane and depth image), in their order; all of them when the check is off, there is
    nothing to check or the cloud is not ok. What the GraspRanker and the AffordanceFilter apply."""
    if not config.enabled or len(grasps_W) == 0 or cloud is None or not cloud.ok:
        return grasps_W
    kept, _ = filter_grasps(grasps_W, SceneObservation.from_segmented_cloud(cloud), np.linalg.inv(cloud.X_WC), config)
    return kept


# --- the three tests: (prepared scene, box poses (K, N, 4, 4) in C, half extents (K, 3), sweep (N, 3),
#     config, whether the table test ran) -> hit (N,) bool, or None when the scene lacks what it needs -


def _table_hits(prepared, boxes, half, sweep, config, table_tested):
    normal = prepared.scene.table_normal_C
    if normal is None:
        return None
    normal = np.asarray(normal, dtype=float)
    # n · (each column of the pose): the box axes' components along the normal, then n · centre.
    along = normal[0] * boxes[..., 0, :] + normal[1] * boxes[..., 1, :] + normal[2] * boxes[..., 2, :]
    # Lowest point of each box along the normal: n·c - Σ_i |n·axis_i| h_i; along the sweep it moves by n·sweep.
    lowest = along[..., 3] - (np.abs(along[..., 0]) * half[:, None, 0] + np.abs(along[..., 1]) * half[:, None, 1]
                              + np.abs(along[..., 2]) * half[:, None, 2])
    lowest = lowest.min(axis=0) + np.minimum(0.0, sweep @ normal) + prepared.scene.table_offset
    return lowest < config.table_clearance


class _CloudIndex:
    """The cloud test's points (P, 3) with a summed-volume table of their occupied voxels and the
    points sorted by bucket (CLOUD_BUCKET cubes, x-major flat index; `before` per bucket)."""

    def __init__(self, cloud: np.ndarray):
        # The first point per CLOUD_POINT_VOXEL cube (`_first_per_voxel`); those cubes are the table's voxels.
        origin = cloud.min(axis=0)
        keys = np.floor((cloud - origin) / CLOUD_POINT_VOXEL).astype(np.int64)
        shape = keys.max(axis=0) + 1
        _, first = np.unique((keys[:, 0] * shape[1] + keys[:, 1]) * shape[2] + keys[:, 2], return_index=True)
        first.sort()
        points = cloud.take(first, axis=0)
        self.points = points
        self.table = _VoxelTable(origin, CLOUD_POINT_VOXEL, shape, keys.take(first, axis=0))
        self.origin = origin  # the buckets' too (at or below every point)
        index = np.floor((points - self.origin) / CLOUD_BUCKET).astype(np.int64)
        self.shape = index.max(axis=0) + 1
        self.strides = np.array([self.shape[1] * self.shape[2], self.shape[2], 1], dtype=np.int64)
        flat = index @ self.strides
        order = np.argsort(flat, kind="stable")
        self.sorted_points = points[order]
        counts = np.bincount(flat, minlength=int(np.prod(self.shape)))
        # before[f]: the sorted points in buckets before bucket f (f up to the number of buckets).
        self.before = np.concatenate([[0], np.cumsum(counts)])


def _cloud_hits(prepared, boxes, half, sweep, config, table_tested):
    cloud = prepared.cloud()
    if cloud is None:
        return None
    K, count = boxes.shape[:2]
    total = K * count
    # Every (box, grasp), box-major (index k * count + n): its axes, half extents, half-axis vectors
    # (columns), their axis-aligned half extents in C, the half edge of the largest axis-aligned cube
    # about its centre inside it (min_i h_i / |axis_i|_1), its largest full edge, its grasp.
    axes0 = np.ascontiguousarray(boxes[..., :3, :3]).reshape(total, 3, 3)
    half0 = np.broadcast_to(np.maximum(half + config.inflation, 0.0)[:, None, :], (K, count, 3)).reshape(total, 3)
    scaled0 = axes0 * half0[:, None, :]
    absolute = np.abs(scaled0)
    extent0 = absolute[:, :, 0] + absolute[:, :, 1] + absolute[:, :, 2]
    absolute = np.abs(axes0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = half0 / (absolute[:, 0, :] + absolute[:, 1, :] + absolute[:, 2, :])
    inscribed0 = np.minimum(np.minimum(ratio[:, 0], ratio[:, 1]), ratio[:, 2])
    size0 = 2.0 * _largest(half0)
    owner0 = np.broadcast_to(np.arange(count)[None], (K, count)).reshape(total)
    # Per box: sweep (3), axis-aligned half extents (3), inscribed cube's half edge, largest full edge.
    table0 = np.empty((total, 8))
    table0[:, 0:3] = np.broadcast_to(sweep[None], (K, count, 3)).reshape(total, 3)
    table0[:, 3:6] = extent0
    table0[:, 6] = inscribed0
    table0[:, 7] = size0
    length = float(config.approach_distance)
    table = cloud.table
    hit = np.zeros(count, dtype=bool)
    signs = np.array(list(itertools.product((-0.5, 0.5), repeat=3))).T  # (3, 8) child centre offsets / half
    # Nodes, one row each: centre (3), box, scale, fraction: a part of the box (half extents scale * half0)
    # swept by fraction * its sweep from the centre.
    node = np.empty((total, 6))
    node[:, 0:3] = boxes[..., :3, 3].reshape(total, 3)
    node[:, 3] = np.arange(total)
    node[:, 4:6] = 1.0
    while len(node):
        box = node[:, 3].astype(np.intp)
        row = table0.take(box, axis=0)
        half_sweep = (0.5 * node[:, 5:6]) * row[:, 0:3]
        middle = node[:, 0:3] + half_sweep
        extent = node[:, 4:5] * row[:, 3:6] + np.abs(half_sweep)
        occupied = table.any_in(middle - extent, middle + extent)
        # A certain hit: an occupied voxel entirely inside the part's cube at the sweep's middle.
        inner = node[:, 4] * row[:, 6]
        tried = np.flatnonzero(occupied & (inner >= 0.5 * table.voxel))
        if len(tried):
            radius = inner[tried, None]
            around = middle.take(tried, axis=0)
            certain = tried[table.any_within(around - radius, around + radius)]
            if len(certain):
                hit[owner0[box[certain]]] = True
                occupied &= ~hit[owner0[box]]
        # Few boxes left: test them exactly when their bounds span up to CLOUD_TAIL_SPAN buckets.
        span = CLOUD_TAIL_SPAN if np.count_nonzero(occupied) <= CLOUD_TAIL else CLOUD_BUCKET_SPAN
        leaf = occupied & (_largest(extent) <= 0.5 * (span - 1) * CLOUD_BUCKET)
        leaves = np.flatnonzero(leaf)
        if len(leaves):
            leaf_box = box[leaves]
            inside = _points_in_nodes(cloud, node[leaves, 0:3], axes0.take(leaf_box, axis=0),
                                      node[leaves, 4:5] * half0.take(leaf_box, axis=0),
                                      2.0 * half_sweep.take(leaves, axis=0), middle.take(leaves, axis=0),
                                      extent.take(leaves, axis=0), span)
            hit[owner0[leaf_box[inside]]] = True
            leaf |= hit[owner0[box]]
        kept = np.flatnonzero(occupied & ~leaf)
        if len(kept) == 0:
            break
        # A sweep longer than the part: its two halves; otherwise the part's eight children.
        along = node[kept, 5] * length > node[kept, 4] * row[kept, 7]
        a, b = kept[along], kept[~along]
        first = node.take(a, axis=0)
        first[:, 5] *= 0.5
        second = first.copy()
        second[:, 0:3] += half_sweep.take(a, axis=0)
        parents = node.take(b, axis=0)
        offsets = (scaled0.take(box[b], axis=0).reshape(-1, 3) @ signs).reshape(len(b), 3, 8)
        children = np.repeat(parents[:, None, :], 8, axis=1)
        children[:, :, 0:3] += parents[:, 4, None, None] * offsets.transpose(0, 2, 1)
        children[:, :, 4] *= 0.5
        node = np.concatenate([first, second, children.reshape(-1, 6)])
    return hit


def _eight_each(values: np.ndarray) -> np.ndarray:
    """Each value eight times in a row (np.repeat(values, 8), which is slower)."""
    return np.broadcast_to(values[:, None], (len(values), 8)).reshape(-1)


def _points_in_nodes(cloud, centres, axes, half, sweep, middle, extent, span: int = 0) -> np.ndarray:
    """Whether a cloud point lies in each oriented box (centres (M, 3), axes (M, 3, 3) as columns, half
    extents (M, 3)) swept by ``sweep`` (M, 3), whose axis-aligned bounds (middle ± extent) span at most
    CLOUD_BUCKET_SPAN buckets per axis: the points of those buckets (a contiguous run of the sorted
    points per bucket row along z), then the exact swept test. -> (M,) bool."""
    count = len(centres)
    result = np.zeros(count, dtype=bool)
    low = np.floor((middle - extent - cloud.origin) / CLOUD_BUCKET).astype(np.int64)
    high = np.floor((middle + extent - cloud.origin) / CLOUD_BUCKET).astype(np.int64)
    out = (high < 0) | (low > cloud.shape - 1)
    low = np.maximum(low, 0)
    high = np.minimum(high, cloud.shape - 1)
    sx, sy, _ = cloud.strides
    span = span or CLOUD_BUCKET_SPAN
    # Every bucket row (x, y) of the bounds: its points are sorted.before[f(x, y, z_low)] up to
    # before[f(x, y, z_high) + 1].
    dx, dy = np.divmod(np.arange(span * span), span)
    valid = ((low[:, 0, None] + dx <= high[:, 0, None]) & (low[:, 1, None] + dy <= high[:, 1, None])
             & ~(out[:, 0] | out[:, 1] | out[:, 2])[:, None])
    row = (low[:, 0] * sx + low[:, 1] * sy)[:, None] + (dx * sx + dy * sy)
    start = cloud.before.take(np.where(valid, row + low[:, 2, None], 0)).reshape(-1)
    lengths = np.where(valid, cloud.before.take(np.where(valid, row + high[:, 2, None] + 1, 0)), 0).reshape(-1)
    lengths -= np.where(valid.reshape(-1), start, 0)
    total = int(lengths.sum())
    if total == 0:
        return result
    run = np.repeat(np.arange(len(lengths)), lengths)
    first = np.cumsum(lengths) - lengths
    point = start.take(run) + (np.arange(total) - first.take(run))
    node = run // (span * span)
    relative = cloud.sorted_points.take(point, axis=0) - centres.take(node, axis=0)
    # Inside the node's axis-aligned bounds first (cheap), then the exact swept test on those pairs.
    outside = np.abs(relative - (0.5 * sweep).take(node, axis=0)) > extent.take(node, axis=0)
    near = np.flatnonzero(~(outside[:, 0] | outside[:, 1] | outside[:, 2]))
    if len(near) == 0:
        return result
    node, relative = node.take(near), relative.take(near, axis=0)
    R = axes.take(node, axis=0)
    # In the box's axes: local_i = sum_j R[j, i] relative_j (likewise the sweep, once per box).
    local = R[:, 0] * relative[:, 0, None] + R[:, 1] * relative[:, 1, None] + R[:, 2] * relative[:, 2, None]
    direction = (axes[:, 0] * sweep[:, 0, None] + axes[:, 1] * sweep[:, 1, None]
                 + axes[:, 2] * sweep[:, 2, None]).take(node, axis=0)
    result[node[swept_contains(local, direction, half.take(node, axis=0))]] = True
    return result


def _first_per_voxel(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of one point (the first) per occupied cube of side ``voxel``, ascending (the same
    points as `scene_check_reference._voxel_subset`, from one integer key per point)."""
    keys = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    shape = keys.max(axis=0) + 1
    _, first = np.unique((keys[:, 0] * shape[1] + keys[:, 1]) * shape[2] + keys[:, 2], return_index=True)
    return np.sort(first)


def _ceiling(depth: np.ndarray, u: np.ndarray, v: np.ndarray, intrinsics, normal, offset: float,
             margin: float) -> np.ndarray:
    """The highest point above the table plane (n · p + offset, m) that each pixel (u, v) of depth
    ``depth`` (each (M,)) can occlude: every point more than ``margin`` behind it along its ray is
    lower (+inf where that space rises).

    A point at depth z that projects to pixel (u, v) is at plane distance z · a + offset with
    a = n · (x / z, y / z, 1), x / z within half a pixel of (u - cx) / fx (y / z likewise): with a's
    largest value over the pixel below zero the distance falls with depth, and every occluded point
    (z > depth + margin) lies below (depth + margin) · a + offset.

    A box whose lowest point lies above the ceilings of every pixel of its footprint holds no occluded
    point; a pixel whose ceiling is below the table test's clearance occludes nothing in a candidate
    that passed the table test (`_table_hits`, whose lowest point covers the whole approach)."""
    a = (normal[0] * (u - intrinsics.center_x) / intrinsics.focal_x + normal[1] * (v - intrinsics.center_y) / intrinsics.focal_y
         + normal[2] + 0.5 * (abs(normal[0]) / intrinsics.focal_x + abs(normal[1]) / intrinsics.focal_y))
    return np.where(a < 0, (depth + margin) * a + offset, np.inf)


def _occluded_hits(prepared, boxes, half, sweep, config, table_tested):
    scene = prepared.scene
    if scene.depth is None or scene.intrinsics is None:
        return None
    K, count = boxes.shape[:2]
    intrinsics = prepared.scene.intrinsics
    hit = np.zeros(count, dtype=bool)
    # Each box over the whole approach, then each grasp's hand, as axis-aligned bounds in C.
    absolute = np.abs(boxes[..., :3, :3])
    extent = (absolute[..., 0] * half[:, None, None, 0] + absolute[..., 1] * half[:, None, None, 1]
              + absolute[..., 2] * half[:, None, None, 2])  # (K, count, 3)
    centre = boxes[..., :3, 3]
    box_low = np.minimum(centre, centre + sweep[None]) - extent
    box_high = np.maximum(centre, centre + sweep[None]) + extent
    low, high = box_low.min(axis=0), box_high.max(axis=0)  # (count, 3)
    normal = scene.table_normal_C
    plane = table_tested and normal is not None
    if plane:
        # Each box's lowest point above the table plane over the approach (as in `_table_hits`).
        normal, offset = np.asarray(normal, dtype=float), float(scene.table_offset)
        along = normal[0] * boxes[..., 0, :] + normal[1] * boxes[..., 1, :] + normal[2] * boxes[..., 2, :]
        reach = (np.abs(along[..., 0]) * half[:, None, 0] + np.abs(along[..., 1]) * half[:, None, 1]
                 + np.abs(along[..., 2]) * half[:, None, 2])  # (K, count): centre height - lowest corner height
        box_lowest = along[..., 3] - reach + np.minimum(0.0, sweep @ normal)[None] + offset
        lowest = box_lowest.min(axis=0)
    # The hands' footprint in the image (every box point projects into it), or the whole image when a
    # hand reaches behind the camera's z = 1 mm plane.
    height, width = scene.intrinsics.height, scene.intrinsics.width
    if np.all(low[:, 2] > 1e-3):
        u_low, u_high, v_low, v_high = _footprint(intrinsics, low, high)
        u0, u1 = int(np.clip(u_low.min(), 0, width - 1)), int(np.clip(u_high.max(), 0, width - 1))
        v0, v1 = int(np.clip(v_low.min(), 0, height - 1)), int(np.clip(v_high.max(), 0, height - 1))
    else:
        u0, u1, v0, v1 = 0, width - 1, 0, height - 1
    # The occluding pixels there (`occluding_depth`, on the crop only), less those whose ceiling is under
    # the clearance.
    raw = np.asarray(scene.depth)
    raw = raw[v0:v1 + 1, u0:u1 + 1, 0] if raw.ndim == 3 else raw[v0:v1 + 1, u0:u1 + 1]
    rows, columns = np.divmod(np.flatnonzero(raw < np.inf), u1 - u0 + 1)  # row-major; NaN is not < inf
    depth = raw[rows, columns].astype(np.float32)
    valid = depth > 0
    if not config.occluded_by_target:
        valid &= ~prepared.target_pixels()[rows + v0, columns + u0]
    valid = np.flatnonzero(valid)
    rows, columns, depth = rows.take(valid), columns.take(valid), depth.take(valid)
    ceiling = None
    if plane and len(rows):
        # Drop the pixels whose ceiling is below the clearance: they occlude nothing here.
        ceiling = _ceiling(depth, columns + u0, rows + v0, intrinsics, normal, offset, float(config.occlusion_margin))
        keep = np.flatnonzero(ceiling > float(config.table_clearance) - 1e-6)
        rows, columns, depth, ceiling = rows[keep], columns[keep], depth[keep], ceiling[keep]
    if len(rows) == 0:
        return hit  # nothing left that could occlude a box point
    # Hands clear of every occluding pixel at once: footprint beside their bounding rectangle, entirely
    # in front of the nearest of them (plus the margin), or above the highest ceiling.
    r0, r1, c0, c1 = rows[0], rows[-1], columns.min(), columns.max()
    u_low, u_high, v_low, v_high = _footprint(intrinsics, low, high)
    ahead = low[:, 2] > 1e-3
    beside = (u_high < u0 + c0) | (u_low > u0 + c1) | (v_high < v0 + r0) | (v_low > v0 + r1)
    clear = ahead & (beside | (high[:, 2] <= depth.min() + float(config.occlusion_margin)))
    if ceiling is not None:
        clear |= lowest >= ceiling.max() + 1e-9
    rest = np.flatnonzero(~clear)
    if len(rest) == 0:
        return hit
    if np.all(ahead[rest]):
        # Only the occluding pixels in those hands' footprint matter.
        inside = ((columns + u0 >= u_low[rest].min()) & (columns + u0 <= u_high[rest].max())
                  & (rows + v0 >= v_low[rest].min()) & (rows + v0 <= v_high[rest].max()))
        rows, columns, depth = rows[inside], columns[inside], depth[inside]
        ceiling = None if ceiling is None else ceiling[inside]
        if len(rows) == 0:
            return hit
        r0, r1, c0, c1 = rows.min(), rows.max(), columns.min(), columns.max()
    occluding = np.full((r1 - r0 + 1, c1 - c0 + 1), np.inf, dtype=np.float32)
    occluding[rows - r0, columns - c0] = depth
    ceilings = None
    if ceiling is not None:
        ceilings = np.full(occluding.shape, -np.inf)
        ceilings[rows - r0, columns - c0] = ceiling
    view = _DepthView(occluding, ceilings, (u0 + c0, v0 + r0), intrinsics, float(config.occlusion_margin))
    # The boxes of those hands, by the occluding pixels in their footprint (summed-area table) and the
    # nearest depth and highest ceiling of all.
    pairs = np.flatnonzero(~view.clear_roughly(box_low[:, rest].reshape(-1, 3), box_high[:, rest].reshape(-1, 3),
                                               box_lowest[:, rest].reshape(-1) if plane else None))
    if len(pairs) == 0:
        return hit
    k, j = pairs // len(rest), pairs % len(rest)
    index = k * count + rest[j]  # into the box-major (K * count) arrays
    flat = boxes.reshape(-1, 4, 4)
    grids = _occlusion_grids(half, float(config.occlusion_resolution))
    samples = int(config.approach_samples)
    if grids[2].take(k).sum() * samples <= OCCLUSION_DIRECT:
        # Few cell centres: test them all.
        hit[rest[j[_occluded_cells(view, flat[:, :3, 3].take(index, axis=0), flat[:, :3, :3].take(index, axis=0),
                                   k, grids, sweep[rest[j]], samples, (normal, offset) if plane else None)]]] = True
        return hit
    hit[rest] = _occlusion_search_fast(
        view, flat[:, :3, 3].take(index, axis=0), flat[:, :3, :3].take(index, axis=0), half[k], sweep[rest[j]], j,
        len(rest), config, (normal, offset, reach.reshape(-1).take(index)) if plane else None)
    return hit


@functools.lru_cache(maxsize=8)
def _grids(half_bytes: bytes, resolution: float) -> tuple:
    half = np.frombuffer(half_bytes).reshape(-1, 3)
    grids = []
    for box_half in half:
        levels = 0
        while 2.0 * box_half.max() * 0.5 ** levels > resolution:  # halved as the search halves
            levels += 1
        parts = (2.0 * np.arange(2 ** levels) + 1.0) / 2 ** levels - 1.0
        grids.append(np.array(list(itertools.product(parts, repeat=3))) * box_half)
    counts = np.array([len(grid) for grid in grids])
    return np.concatenate(grids), np.cumsum(counts) - counts, counts


def _occlusion_grids(half: np.ndarray, resolution: float) -> tuple:
    """The boxes' grid cells' centres in their own axes, all boxes' one after the other (G, 3), with
    each box's first row and count: each box halved along every axis until its largest full edge is at
    most ``resolution`` (`_occlusion_search_fast`'s leaves)."""
    return _grids(np.ascontiguousarray(half, dtype=float).tobytes(), float(resolution))


def _occluded_cells(view, centres, axes, boxes, grids, sweep, samples: int, plane=None) -> np.ndarray:
    """Whether a grid-cell centre of each box (centres (M, 3), axes (M, 3, 3), box indices (M,) into
    ``grids``, swept by (M, 3)) is occluded at one of the ``samples`` approach poses; only the centres
    behind the nearest occluding depth (plus the margin) and, given ``plane`` (table normal, offset),
    below the highest ceiling can be. -> (M,) bool."""
    cells, first, counts = grids
    number = counts.take(boxes)
    pair = np.repeat(np.arange(len(boxes)), number)
    before = np.cumsum(number) - number
    offset = cells.take(first.take(boxes).take(pair) + (np.arange(len(pair)) - before.take(pair)), axis=0)
    R = axes.take(pair, axis=0)
    offset = R[:, :, 0] * offset[:, 0, None] + R[:, :, 1] * offset[:, 1, None] + R[:, :, 2] * offset[:, 2, None]
    # (centre + fraction * sweep) + R @ cell, for every cell and sample.
    fractions = np.linspace(0.0, 1.0, samples)
    centre, step = centres.take(pair, axis=0), sweep.take(pair, axis=0)
    points = np.empty((len(pair), samples, 3))
    for sample, fraction in enumerate(fractions):
        np.add(centre + fraction * step, offset, out=points[:, sample])
    points = points.reshape(-1, 3)
    candidates = points[:, 2] > view.nearest + view.margin - 1e-9
    if plane is not None and view.highest is not None:
        candidates &= points @ plane[0] + plane[1] < view.highest + 1e-9
    candidates = np.flatnonzero(candidates)
    result = np.zeros(len(boxes), dtype=bool)
    result[pair.take(candidates[view.occluded(points.take(candidates, axis=0))] // samples)] = True
    return result


def _footprint(intrinsics, lower: np.ndarray, upper: np.ndarray, offset=(0, 0)):
    """The pixel rectangles (u0, u1, v0, v1 as floats, unclipped, minus ``offset``) of axis-aligned boxes
    (lower / upper corners (M, 3) in C, lower z > 0): every point of a box projects inside its own."""
    near, far = lower[:, 2], upper[:, 2]
    x_low = np.minimum(lower[:, 0] / near, lower[:, 0] / far)
    x_high = np.maximum(upper[:, 0] / near, upper[:, 0] / far)
    y_low = np.minimum(lower[:, 1] / near, lower[:, 1] / far)
    y_high = np.maximum(upper[:, 1] / near, upper[:, 1] / far)
    return (np.floor(intrinsics.focal_x * x_low + intrinsics.center_x + 0.5) - offset[0],
            np.floor(intrinsics.focal_x * x_high + intrinsics.center_x + 0.5) - offset[0],
            np.floor(intrinsics.focal_y * y_low + intrinsics.center_y + 0.5) - offset[1],
            np.floor(intrinsics.focal_y * y_high + intrinsics.center_y + 0.5) - offset[1])


class _DepthView:
    """The occluding depth in a rectangle of the image (top-left pixel ``offset``; outside it nothing
    occludes) with a summed-area table of its occluding pixels and its min-depth pyramid."""

    def __init__(self, depth: np.ndarray, ceilings, offset, intrinsics, margin: float):
        finite = depth < np.inf
        self.height, self.width = depth.shape
        self.depth = depth
        self.nearest = float(depth.min())
        self._ceiling_image = ceilings
        self.highest = None if ceilings is None else float(ceilings.max())
        self._pyramid = self._ceilings = None
        self.offset = (int(offset[0]), int(offset[1]))
        self.intrinsics = intrinsics
        self.margin = margin
        table = np.zeros((self.height + 1, self.width + 1), dtype=np.int32)
        table[1:, 1:] = finite.cumsum(axis=0, dtype=np.int32).cumsum(axis=1, dtype=np.int32)
        self.table = table.ravel()

    @property
    def pyramid(self) -> DepthPyramid:
        """The depth's min-pyramid (built on first use)."""
        if self._pyramid is None:
            self._pyramid = DepthPyramid(self.depth)
        return self._pyramid

    @property
    def ceilings(self):
        """The max-pyramid of the pixels' ceilings (`_ceiling`; -inf where nothing occludes), or None."""
        if self._ceilings is None and self._ceiling_image is not None:
            self._ceilings = _max_pyramid(self._ceiling_image)
        return self._ceilings

    def _rectangles(self, lower, upper):
        """(clipped u0, u1, v0, v1 (int), outside) of the boxes' footprints in the rectangle."""
        u0, u1, v0, v1 = _footprint(self.intrinsics, lower, upper, self.offset)
        outside = (u1 < 0) | (v1 < 0) | (u0 > self.width - 1) | (v0 > self.height - 1)
        u0 = np.minimum(np.maximum(u0, 0), self.width - 1).astype(np.int64)
        u1 = np.minimum(np.maximum(u1, 0), self.width - 1).astype(np.int64)
        v0 = np.minimum(np.maximum(v0, 0), self.height - 1).astype(np.int64)
        v1 = np.minimum(np.maximum(v1, 0), self.height - 1).astype(np.int64)
        return u0, u1, v0, v1, outside

    def _occluding(self, u0, u1, v0, v1) -> np.ndarray:
        """The occluding pixels in each rectangle (summed-area table)."""
        stride = self.width + 1
        t = self.table
        return (t.take((v1 + 1) * stride + u1 + 1) - t.take(v0 * stride + u1 + 1)
                - t.take((v1 + 1) * stride + u0) + t.take(v0 * stride + u0))

    def clear_roughly(self, lower: np.ndarray, upper: np.ndarray, lowest=None) -> np.ndarray:
        """As `clear`, but with the nearest depth and highest ceiling of the whole rectangle (no pyramid)."""
        result = np.zeros(len(lower), dtype=bool)
        tested = np.flatnonzero(lower[:, 2] > 1e-3)
        if len(tested) == 0:
            return result
        lower, upper = lower.take(tested, axis=0), upper.take(tested, axis=0)
        u0, u1, v0, v1, outside = self._rectangles(lower, upper)
        clear = outside | (self._occluding(u0, u1, v0, v1) == 0) | (upper[:, 2] <= self.nearest + self.margin)
        if lowest is not None and self.highest is not None:
            clear |= lowest.take(tested) >= self.highest + 1e-9
        result[tested] = clear
        return result

    def clear(self, lower: np.ndarray, upper: np.ndarray, lowest=None) -> np.ndarray:
        """Whether no point of each axis-aligned box (corners (M, 3) in C) can be occluded: its footprint
        lies outside the rectangle, holds no occluding pixel, the box lies entirely in front of the
        smallest depth there plus the margin, or (given ``lowest`` (M,), a lower bound on the heights
        of the box's points above the table plane) above the highest ceiling there (2 x 2 look-ups in
        the pyramids). A box that reaches behind the z = 1 mm plane is not clear."""
        ahead = lower[:, 2] > 1e-3
        result = np.zeros(len(lower), dtype=bool)
        tested = np.flatnonzero(ahead)
        if len(tested) == 0:
            return result
        lower, upper = lower.take(tested, axis=0), upper.take(tested, axis=0)
        u0, u1, v0, v1, outside = self._rectangles(lower, upper)
        occluding = self._occluding(u0, u1, v0, v1)
        # The pyramid level where the footprint covers at most 2 x 2 cells: 2^level > span.
        pyramid = self.pyramid
        span = np.maximum(u1 - u0, v1 - v0)
        level = np.minimum(np.where(span > 0, np.frexp(span.astype(np.float64))[1], 0), pyramid.num_levels - 1)
        width, base = pyramid.widths.take(level), pyramid.offsets.take(level)
        i0, i1, j0, j1 = u0 >> level, u1 >> level, v0 >> level, v1 >> level
        cells = np.stack([base + j0 * width + i0, base + j0 * width + i1, base + j1 * width + i0, base + j1 * width + i1])
        clear = outside | (occluding == 0) | (upper[:, 2] <= pyramid.flat.take(cells).min(axis=0) + self.margin)
        if lowest is not None and self.ceilings is not None:
            clear |= lowest.take(tested) >= self.ceilings.take(cells).max(axis=0) + 1e-9
        result[tested] = clear
        return result

    def occluded(self, points_C: np.ndarray) -> np.ndarray:
        """Whether each point (M, 3, C) is occluded: its pixel's depth is below its depth - margin."""
        z = points_C[:, 2]
        ahead = z > 1e-3
        safe = np.where(ahead, z, 1.0)
        u = np.floor(self.intrinsics.focal_x * points_C[:, 0] / safe + self.intrinsics.center_x + 0.5) - self.offset[0]
        v = np.floor(self.intrinsics.focal_y * points_C[:, 1] / safe + self.intrinsics.center_y + 0.5) - self.offset[1]
        inside = ahead & (u >= 0) & (v >= 0) & (u <= self.width - 1) & (v <= self.height - 1)
        index = np.where(inside, v * self.width + u, 0).astype(np.int64)
        return inside & (self.depth.reshape(-1).take(index) < z - self.margin)


def _max_pyramid(image: np.ndarray) -> np.ndarray:
    """Max-pooled copies of ``image`` (levels of 2 x 2 maxima, -inf padding), flattened like a
    DepthPyramid's (same level shapes)."""
    levels, level = [], np.asarray(image, dtype=float)
    while True:
        levels.append(level.reshape(-1))
        if level.shape[0] == 1 and level.shape[1] == 1:
            break
        rows, cols = -(-level.shape[0] // 2) * 2, -(-level.shape[1] // 2) * 2
        padded = np.full((rows, cols), -np.inf)
        padded[:level.shape[0], :level.shape[1]] = level
        level = padded.reshape(rows // 2, 2, cols // 2, 2).max(axis=(1, 3))
    return np.concatenate(levels)


def _occlusion_search_fast(view: _DepthView, centres, axes, half, sweep, owner, count: int, config,
                           plane=None) -> np.ndarray:
    """Whether a grid-cell centre of a box (centres (M, 3), axes (M, 3, 3) as columns, half extents
    (M, 3), swept by (M, 3), of grasp ``owner`` (M,) of ``count``) at one of the approach samples is
    occluded: a box that `_DepthView.clear` clears has none; otherwise it is split in eight and the
    halves are tested again, down to boxes of ``occlusion_resolution``, where the centre decides.
    ``plane``: (table normal, offset, each box's height from its lowest corner to its centre (M,)), for
    the ceilings' test, or None."""
    samples = int(config.approach_samples)
    fractions = np.linspace(0.0, 1.0, samples)
    scaled0 = axes * half[:, None, :]  # half-axis vectors as columns
    absolute = np.abs(scaled0)
    extent0 = absolute[:, :, 0] + absolute[:, :, 1] + absolute[:, :, 2]
    size0 = 2.0 * _largest(half)
    c = (centres[:, None, :] + fractions[None, :, None] * sweep[:, None, :]).reshape(-1, 3)
    box = np.broadcast_to(np.arange(len(centres))[:, None], (len(centres), samples)).reshape(-1)
    scale = np.ones(len(box))
    hit = np.zeros(count, dtype=bool)
    signs = np.array(list(itertools.product((-0.5, 0.5), repeat=3))).T  # (3, 8)
    while len(box):
        extent = scale[:, None] * extent0.take(box, axis=0)
        lowest = None if plane is None else c @ plane[0] + plane[1] - scale * plane[2].take(box)
        blocked = ~view.clear(c - extent, c + extent, lowest)
        leaf = blocked & (scale * size0.take(box) <= config.occlusion_resolution)
        leaves = np.flatnonzero(leaf)
        if len(leaves):
            occluded = view.occluded(c.take(leaves, axis=0))
            hit[owner[box[leaves[occluded]]]] = True
            leaf |= hit[owner[box]]
        kept = np.flatnonzero(blocked & ~leaf)
        if len(kept) == 0:
            break
        box, scale = box[kept], scale[kept]
        offsets = (scaled0.take(box, axis=0).reshape(-1, 3) @ signs).reshape(len(kept), 3, 8)
        c = (c.take(kept, axis=0)[:, :, None] + scale[:, None, None] * offsets).transpose(0, 2, 1).reshape(-1, 3)
        box = _eight_each(box)
        scale = _eight_each(0.5 * scale)
    return hit


def swept_contains(local: np.ndarray, direction: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Whether points (M, 3), in a box's axes relative to its centre, lie in the box swept by
    ``direction`` (M, 3) (the box at t·direction for t in [0, 1]; half extents (M, 3)). -> (M,) bool."""
    with np.errstate(divide="ignore", invalid="ignore"):
        first = (local - half) / direction
        second = (local + half) / direction
    low, high = np.minimum(first, second), np.maximum(first, second)
    still = np.abs(direction) <= 1e-12
    if still.any():
        # Along an axis it does not move: inside the slab for all t, or never.
        inside = np.abs(local) < half
        low = np.where(still, np.where(inside, -np.inf, np.inf), low)
        high = np.where(still, np.where(inside, np.inf, -np.inf), high)
    start = np.maximum(np.maximum(np.maximum(low[:, 0], low[:, 1]), low[:, 2]), 0.0)
    end = np.minimum(np.minimum(np.minimum(high[:, 0], high[:, 1]), high[:, 2]), 1.0)
    return start <= end


def _largest(values: np.ndarray) -> np.ndarray:
    """The largest of each row's three values (M, 3) -> (M,) (a reduction over a short axis is slow)."""
    return np.maximum(np.maximum(values[:, 0], values[:, 1]), values[:, 2])


class _VoxelTable:
    """Occupied voxels of a point cloud as a 3-D summed-volume table, flattened: `any_in` asks whether an
    occupied voxel meets each of M axis-aligned boxes, `any_within` whether one lies entirely inside,
    with 8 look-ups per box."""

    # Inclusion-exclusion signs of the 8 corners (x, y, z each low 0 / high 1, z fastest).
    SIGNS = np.array([(-1.0) ** (3 - sum(corner)) for corner in itertools.product((0, 1), repeat=3)])

    def __init__(self, origin: np.ndarray, voxel: float, shape: np.ndarray, occupied: np.ndarray):
        """The voxels of side ``voxel`` from ``origin`` (3,), ``shape`` (3,) of them, those at integer
        indices ``occupied`` (M, 3) occupied (a point in voxel i lies in origin + voxel * [i, i + 1))."""
        self.voxel, self.origin, self.shape = float(voxel), origin, shape
        self.strides = np.array([(shape[1] + 1) * (shape[2] + 1), shape[2] + 1, 1], dtype=np.int64)
        # The table over one more plane on the low side of each axis, zero: cumulative sums in place.
        table = np.zeros(tuple(shape + 1), dtype=np.float64)
        table.reshape(-1)[(occupied + 1) @ self.strides] = 1.0
        for axis in range(3):
            np.cumsum(table, axis=axis, out=table)
        self.flat = table.reshape(-1)

    def _count(self, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """Occupied voxels with index in [low, high) per axis ((M, 3) each, within [0, shape])."""
        corners = np.stack([low, high], axis=1) * self.strides  # (M, 2, 3)
        index = corners[:, :, 0, None, None] + corners[:, None, :, 1, None] + corners[:, None, None, :, 2]
        return self.flat.take(index).reshape(len(low), 8) @ self.SIGNS

    def any_in(self, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
        # Divided as the points were (so a point on a bound gets the same voxel).
        bounds = np.floor((np.stack([lower, upper]) - self.origin) / self.voxel).astype(np.int64)
        low, high = bounds
        out = (high < 0) | (low >= self.shape)
        low = np.minimum(np.maximum(low, 0), self.shape - 1)
        high = np.minimum(np.maximum(high, 0), self.shape - 1) + 1
        return ~(out[:, 0] | out[:, 1] | out[:, 2]) & (self._count(low, high) > 0.5)

    def any_within(self, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
        scaled = (np.stack([lower, upper]) - self.origin) / self.voxel
        low = np.minimum(np.maximum(np.ceil(scaled[0]).astype(np.int64), 0), self.shape)
        high = np.minimum(np.maximum(np.floor(scaled[1]).astype(np.int64), 0), self.shape)  # one past the last
        out = high <= low
        return ~(out[:, 0] | out[:, 1] | out[:, 2]) & (self._count(low, high) > 0.5)
