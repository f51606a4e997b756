"""The scene-consistency check: drop grasp candidates whose hand meets what the camera saw.

Every grasp source (DexGAN, FFHNet, the heuristic sampler) can propose a palm pose that puts the hand
into the object, under the table or into space the camera cannot see. Before ranking, `check_grasps`
rejects a candidate when one of the hand's collision boxes (`dexdrake.hand_boxes`, by forward
kinematics at the candidate's joints), anywhere along the approach from its start to the grasp pose
(the guarded approach starts ``approach_distance`` behind the grasp along -x of G), meets

* the table: a box corner below the fitted table plane (perception's RANSAC plane) plus
  ``table_clearance`` (reason ``table``);
* the observed cloud: a segmented object point inside a box grown by ``inflation`` (reason ``cloud``;
  exact for the swept box, via a KD-tree of the cloud);
* occluded space: a point of a box whose projection into the depth image lands on a pixel whose
  measured depth is smaller than the point's depth by more than ``occlusion_margin`` (reason
  ``occluded``), decided by a min-depth image pyramid: a box entirely in front of the nearest
  measured depth in its image footprint is clear; otherwise it is split in eight and the halves are
  tested again, down to boxes of ``occlusion_resolution``, where the centre decides.

The tests run in that order and each runs only on the candidates still kept (all vectorised over
candidates and boxes). Frames: C the depth camera's optical frame (+z out of the lens, +x right, +y
down), G the grasp frame ``palm_link_robotiq``, F the frame the candidates are expressed in (X_CF maps
it to C). Metres. One function serves `dexdrake evaluate`, `dexdrake generate` and the GraspRanker.
"""

# No `from __future__ import annotations`: Drake's yaml_load_typed reads SceneCheckConfig's field types
# (a scenario field, GraspingConfig.scene_check).

import dataclasses as dc
import itertools
import typing

import numpy as np

from dexdrake.errors import DexdrakeError

# Rejection reasons; a candidate gets the first test it fails, in this order.
KEPT, TABLE, CLOUD, OCCLUDED = 0, 1, 2, 3
REASONS = ("kept", "table", "cloud", "occluded")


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
    # The cloud test splits boxes whose bounds hold cloud points down to this size (largest full edge),
    # then tests those boxes' points exactly.
    cloud_resolution: float = 0.02
    # Decide those small boxes by their points (exact, ~50x slower) instead of their bounds' voxels
    # (conservative by about half a box and a voxel, 4 mm).
    exact_cloud_test: bool = True
    # A point is occluded when the depth image's depth at its pixel is smaller than its own depth by
    # more than this.
    occlusion_margin: float = 0.02
    # The occlusion test splits boxes down to this size (largest full edge) before the centre decides.
    occlusion_resolution: float = 0.012
    # Approach poses sampled for the occlusion test (grasp pose and approach start included; >= 2).
    approach_samples: int = 3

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


class _PreparedScene:
    """A SceneObservation with its KD-tree and depth pyramid built (once per observation)."""

    def __init__(self, scene: SceneObservation, voxel: float = 0.003):
        from scipy.spatial import cKDTree

        self.scene = scene
        points = np.asarray(scene.points_C, dtype=float).reshape(-1, 3)
        # The exact test's points: one per cube of `voxel` (a dense camera cloud holds ~10 per cube).
        self.points = points[_voxel_subset(points, voxel)] if len(points) else points
        self.tree = cKDTree(self.points) if len(points) else None
        self.grid = _VoxelCounts(points, 0.004) if len(points) else None
        self.pyramid = None
        if scene.depth is not None and scene.intrinsics is not None:
            self.pyramid = DepthPyramid(scene.depth)
            intrinsics = scene.intrinsics
            if (self.pyramid.width, self.pyramid.height) != (intrinsics.width, intrinsics.height):
                raise DexdrakeError(
                    f"scene check: the depth image is {self.pyramid.width}x{self.pyramid.height} but the "
                    f"intrinsics are {intrinsics.width}x{intrinsics.height}; pass one camera's image and intrinsics")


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
    R_CG = np.einsum("ij,njk->nik", X_CF[:3, :3], grasps.rotations)
    p_CG = np.einsum("ij,nj->ni", X_CF[:3, :3], grasps.translations) + X_CF[:3, 3]
    from dexdrake.hand_boxes import hand_boxes

    centers_G, rotations_G, half = hand_boxes().boxes_batch(grasps.joints)
    centers_C = np.einsum("nij,nkj->nki", R_CG, centers_G) + p_CG[:, None, :]  # (N, K, 3)
    rotations_C = np.einsum("nij,nkjl->nkil", R_CG, rotations_G)  # (N, K, 3, 3), box axes as columns
    sweep_C = -float(config.approach_distance) * R_CG[:, :, 0]  # (N, 3): grasp pose -> approach start

    live = np.arange(count)
    for code, test in ((TABLE, _table_hits), (CLOUD, _cloud_hits), (OCCLUDED, _occluded_hits)):
        if len(live) == 0:
            break
        hit = test(prepared, centers_C[live], rotations_C[live], half, sweep_C[live], config)
        if hit is None:
            continue
        reason[live[hit]] = code
        live = live[~hit]
    return SceneCheckResult(reason == KEPT, reason)


def filter_grasps(grasps, scene: SceneObservation, X_CF=None, config: SceneCheckConfig | None = None):
    """(the candidates that survive, in their order and frame; the SceneCheckResult)."""
    result = check_grasps(grasps, scene, X_CF, config)
    return grasps[np.flatnonzero(result.keep)], result


# --- the three tests: (prepared scene, centers (N, K, 3), rotations (N, K, 3, 3), half (K, 3),
#     sweep (N, 3), config) -> hit (N,) bool, or None when the scene lacks what the test needs ----------


def _table_hits(prepared, centers, rotations, half, sweep, config):
    normal = prepared.scene.table_normal_C
    if normal is None:
        return None
    normal = np.asarray(normal, dtype=float)
    # Lowest point of each box along the normal: n·c - Σ_i |n·axis_i| h_i; along the sweep it moves by n·sweep.
    lowest = centers @ normal - np.einsum("nki,ki->nk", np.abs(np.einsum("nkji,j->nki", rotations, normal)), half)
    lowest = lowest.min(axis=1) + np.minimum(0.0, sweep @ normal) + prepared.scene.table_offset
    return lowest < config.table_clearance


def _cloud_hits(prepared, centers, rotations, half, sweep, config):
    grid = prepared.grid
    if grid is None:
        return None
    count, K = centers.shape[:2]
    # Every (grasp, box) swept from the grasp pose to the approach start, split in eight while its
    # axis-aligned bounds hold cloud voxels; small ones get the exact swept test on their points.
    c = centers.reshape(-1, 3)
    R = rotations.reshape(-1, 3, 3)
    h = np.tile(np.maximum(half + config.inflation, 0.0), (count, 1))
    owner = np.repeat(np.arange(count), K)
    hit = np.zeros(count, dtype=bool)
    signs = np.array(list(itertools.product((-0.5, 0.5), repeat=3)))
    d = sweep[owner]
    while len(c):
        extents = np.einsum("mij,mj->mi", np.abs(R), h) + 0.5 * np.abs(d)
        mid = c + 0.5 * d
        occupied = grid.any_in(mid - extents, mid + extents)
        # A certain hit: an occupied voxel within the box's inscribed sphere (at the sweep's middle).
        inner = (h.min(axis=1) / np.sqrt(3.0) - grid.voxel)[:, None]
        certain = occupied & (inner[:, 0] > 0) & grid.any_in(mid - inner, mid + inner)
        hit[owner[certain]] = True
        occupied &= ~hit[owner]
        size = 2.0 * h.max(axis=1)
        leaf = occupied & (size <= config.cloud_resolution) & (np.linalg.norm(d, axis=1) <= config.cloud_resolution)
        if np.any(leaf) and config.exact_cloud_test:
            inside = _points_in_swept_boxes(prepared, c[leaf], R[leaf], h[leaf], d[leaf])
            hit[owner[leaf][inside]] = True
        elif np.any(leaf):
            hit[owner[leaf]] = True  # conservative: an occupied voxel meets the small box's bounds
        split = occupied & ~leaf & ~hit[owner]
        if not np.any(split):
            break
        c, R, h, d, owner = c[split], R[split], h[split], d[split], owner[split]
        # A sweep longer than the box: its two halves; otherwise the box's eight children.
        along = np.linalg.norm(d, axis=1) > size[split]
        a, b = np.flatnonzero(along), np.flatnonzero(~along)
        children_c = (c[b, None, :] + np.einsum("mij,smj->msi", R[b], signs[:, None, :] * h[b][None])).reshape(-1, 3)
        c = np.concatenate([c[a], c[a] + 0.5 * d[a], children_c])
        R = np.concatenate([R[a], R[a], np.repeat(R[b], 8, axis=0)])
        h = np.concatenate([h[a], h[a], np.repeat(0.5 * h[b], 8, axis=0)])
        d = np.concatenate([0.5 * d[a], 0.5 * d[a], np.repeat(d[b], 8, axis=0)])
        owner = np.concatenate([owner[a], owner[a], np.repeat(owner[b], 8)])
    return hit


def _points_in_swept_boxes(prepared, centers, rotations, half, sweep) -> np.ndarray:
    """Whether any cloud point lies in each oriented box (centres (M, 3), axes (M, 3, 3), half extents
    (M, 3)) swept by ``sweep`` (M, 3); candidates from the KD-tree, then the exact test. -> (M,) bool."""
    mid = centers + 0.5 * sweep
    radius = np.linalg.norm(half, axis=1) + 0.5 * np.linalg.norm(sweep, axis=1)
    found = prepared.tree.query_ball_point(mid, radius, return_sorted=False)
    lengths = np.fromiter((len(f) for f in found), dtype=np.int64, count=len(mid))
    result = np.zeros(len(mid), dtype=bool)
    if lengths.sum() == 0:
        return result
    box = np.repeat(np.arange(len(mid)), lengths)
    point = np.fromiter(itertools.chain.from_iterable(found), dtype=np.int64, count=int(lengths.sum()))
    R = rotations[box]
    local = np.einsum("mji,mj->mi", R, prepared.points[point] - centers[box])
    direction = np.einsum("mji,mj->mi", R, sweep[box])
    result[box[swept_contains(local, direction, half[box])]] = True
    return result


def _voxel_subset(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of one point (the first) per occupied cube of side ``voxel``."""
    keys = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


class _VoxelCounts:
    """Occupied voxels of a point cloud as a 3-D summed-volume table: `any_in` asks whether any
    occupied voxel meets each of M axis-aligned boxes with 8 look-ups per box."""

    def __init__(self, points: np.ndarray, voxel: float):
        self.voxel = float(voxel)
        self.origin = points.min(axis=0)
        index = np.floor((points - self.origin) / self.voxel).astype(np.int64)
        self.shape = index.max(axis=0) + 1
        occupied = np.zeros(tuple(self.shape), dtype=np.int32)
        occupied[index[:, 0], index[:, 1], index[:, 2]] = 1
        table = np.zeros(tuple(self.shape + 1), dtype=np.int32)
        table[1:, 1:, 1:] = occupied.cumsum(0).cumsum(1).cumsum(2)
        self.table = table

    def any_in(self, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
        low = np.floor((lower - self.origin) / self.voxel).astype(np.int64)
        high = np.floor((upper - self.origin) / self.voxel).astype(np.int64)
        empty = np.any((high < 0) | (low > self.shape - 1), axis=1)
        low = np.clip(low, 0, self.shape - 1)
        high = np.clip(high, 0, self.shape - 1) + 1
        t = self.table
        x0, y0, z0 = low.T
        x1, y1, z1 = high.T
        total = (t[x1, y1, z1] - t[x0, y1, z1] - t[x1, y0, z1] - t[x1, y1, z0]
                 + t[x0, y0, z1] + t[x0, y1, z0] + t[x1, y0, z0] - t[x0, y0, z0])
        return ~empty & (total > 0)


def swept_contains(local: np.ndarray, direction: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Whether points (M, 3), in a box's axes relative to its centre, lie in the box swept by
    ``direction`` (M, 3) (the box at t·direction for t in [0, 1]; half extents (M, 3)). -> (M,) bool."""
    with np.errstate(divide="ignore", invalid="ignore"):
        first = (local - half) / direction
        second = (local + half) / direction
    moving = np.abs(direction) > 1e-12
    low = np.where(moving, np.minimum(first, second), np.where(np.abs(local) < half, -np.inf, np.inf))
    high = np.where(moving, np.maximum(first, second), np.where(np.abs(local) < half, np.inf, -np.inf))
    start = np.maximum(low.max(axis=1), 0.0)
    end = np.minimum(high.min(axis=1), 1.0)
    return start <= end


def _occluded_hits(prepared, centers, rotations, half, sweep, config):
    pyramid = prepared.pyramid
    if pyramid is None:
        return None
    count, K = centers.shape[:2]
    fractions = np.linspace(0.0, 1.0, int(config.approach_samples))
    # Every (grasp, box, approach sample) as an oriented box: centre, axes, half extents.
    c = (centers[:, :, None, :] + fractions[None, None, :, None] * sweep[:, None, None, :]).reshape(-1, 3)
    owner = np.repeat(np.arange(count), K * len(fractions))
    box = np.tile(np.repeat(np.arange(K), len(fractions)), count)
    R = np.repeat(rotations.reshape(-1, 3, 3), len(fractions), axis=0)
    h = half[box]
    hit = np.zeros(count, dtype=bool)
    intrinsics = prepared.scene.intrinsics
    margin = float(config.occlusion_margin)
    signs = np.array(list(itertools.product((-0.5, 0.5), repeat=3)))  # child centre offsets / half
    while len(c):
        extents = np.einsum("mij,mj->mi", np.abs(R), h)  # the box's axis-aligned half extents in C
        clear = _clear_in_depth(pyramid, intrinsics, c, extents, margin)
        leaf = ~clear & (2.0 * h.max(axis=1) <= config.occlusion_resolution)
        if np.any(leaf):
            hit[owner[leaf][_occluded_points(pyramid, intrinsics, c[leaf], margin)]] = True
        split = ~clear & ~leaf & ~hit[owner]
        if not np.any(split):
            break
        c, R, h, owner = c[split], R[split], h[split], owner[split]
        # Eight children: half the size, centres at ±h/2 along each axis.
        c = (c[:, None, :] + np.einsum("mij,smj->msi", R, signs[:, None, :] * h[None])).reshape(-1, 3)
        R = np.repeat(R, 8, axis=0)
        h = np.repeat(0.5 * h, 8, axis=0)
        owner = np.repeat(owner, 8)
    return hit


def _clear_in_depth(pyramid: DepthPyramid, intrinsics, centers, extents, margin: float) -> np.ndarray:
    """Whether each axis-aligned box (centres, half extents (M, 3), camera frame) lies entirely in front
    of the smallest measured depth (plus ``margin``) over its image footprint, or outside the image."""
    near = centers[:, 2] - extents[:, 2]
    far = centers[:, 2] + extents[:, 2]
    ahead = near > 1e-3
    safe_near = np.where(ahead, near, 1.0)
    lower, upper = centers - extents, centers + extents
    # Footprint: the extreme x/z, y/z over the box (z in [near, far], all positive when ahead).
    x_low = np.minimum(lower[:, 0] / safe_near, lower[:, 0] / far)
    x_high = np.maximum(upper[:, 0] / safe_near, upper[:, 0] / far)
    y_low = np.minimum(lower[:, 1] / safe_near, lower[:, 1] / far)
    y_high = np.maximum(upper[:, 1] / safe_near, upper[:, 1] / far)
    u0 = np.floor(intrinsics.focal_x * x_low + intrinsics.center_x + 0.5)
    u1 = np.floor(intrinsics.focal_x * x_high + intrinsics.center_x + 0.5)
    v0 = np.floor(intrinsics.focal_y * y_low + intrinsics.center_y + 0.5)
    v1 = np.floor(intrinsics.focal_y * y_high + intrinsics.center_y + 0.5)
    outside = (u1 < 0) | (v1 < 0) | (u0 > pyramid.width - 1) | (v0 > pyramid.height - 1)
    u0 = np.clip(u0, 0, pyramid.width - 1).astype(np.int64)
    u1 = np.clip(u1, 0, pyramid.width - 1).astype(np.int64)
    v0 = np.clip(v0, 0, pyramid.height - 1).astype(np.int64)
    v1 = np.clip(v1, 0, pyramid.height - 1).astype(np.int64)
    span = np.maximum(u1 - u0, v1 - v0)
    # The level where the footprint covers at most 2 x 2 cells: 2^level > span.
    level = np.zeros(len(span), dtype=np.int64)
    while True:
        grow = (span >> level) >= 1
        if not np.any(grow):
            break
        level = np.where(grow, level + 1, level)
    level = np.minimum(level, pyramid.num_levels - 1)
    width, offset = pyramid.widths[level], pyramid.offsets[level]
    i0, i1, j0, j1 = u0 >> level, u1 >> level, v0 >> level, v1 >> level
    minimum = np.minimum(np.minimum(pyramid.flat[offset + j0 * width + i0], pyramid.flat[offset + j0 * width + i1]),
                         np.minimum(pyramid.flat[offset + j1 * width + i0], pyramid.flat[offset + j1 * width + i1]))
    return outside | (ahead & (far <= minimum + margin))


def _occluded_points(pyramid: DepthPyramid, intrinsics, points_C, margin: float) -> np.ndarray:
    """Whether each point (M, 3, camera frame) is occluded: its pixel's depth is below its depth - margin."""
    z = points_C[:, 2]
    ahead = z > 1e-3
    safe = np.where(ahead, z, 1.0)
    u = np.floor(intrinsics.focal_x * points_C[:, 0] / safe + intrinsics.center_x + 0.5)
    v = np.floor(intrinsics.focal_y * points_C[:, 1] / safe + intrinsics.center_y + 0.5)
    inside = ahead & (u >= 0) & (v >= 0) & (u <= pyramid.width - 1) & (v <= pyramid.height - 1)
    index = np.where(inside, v * pyramid.width + u, 0).astype(np.int64)
    return inside & (pyramid.flat[index] < z - margin)


def benchmark(num_grasps: int = 1000, repeats: int = 5, seed: int = 0) -> dict:
    """Median milliseconds of `check_grasps` on `num_grasps` candidates around the inference benchmark's
    synthetic 2,000-point box cloud (dexdrake.benchmarks.inference.synthetic_cloud), with a 640 x 480
    depth image of that cloud and a table under it: palms 8-14 cm from a cloud point, approaching it
    within 40 deg of the camera ray, random preshapes. ``prepare_ms``: the KD-tree, voxel table and
    depth pyramid (once per cloud); ``check_ms``: the three tests; ``counts``: the reasons."""
    import statistics
    import time

    from dexdrake import hand
    from dexdrake.benchmarks.inference import synthetic_cloud
    from dexdrake.learning.grasps import GraspCandidates
    from dexdrake.perception import CameraIntrinsics

    rng = np.random.default_rng(seed)
    points = synthetic_cloud(seed=seed)
    intrinsics = CameraIntrinsics(640, 480, 500.0, 500.0, 319.5, 239.5)
    depth = np.full((480, 640), np.inf, dtype=np.float32)
    u = np.floor(500.0 * points[:, 0] / points[:, 2] + 320.0).astype(int)
    v = np.floor(500.0 * points[:, 1] / points[:, 2] + 240.0).astype(int)
    for du in (-1, 0, 1):  # splat each point on 3 x 3 pixels
        for dv in (-1, 0, 1):
            np.minimum.at(depth, (np.clip(v + dv, 0, 479), np.clip(u + du, 0, 639)), points[:, 2].astype(np.float32))
    scene = SceneObservation(points, np.array([0.0, -1.0, 0.0]), float(points[:, 1].max() + 0.001), depth, intrinsics)
    targets = points[rng.integers(0, len(points), num_grasps)]
    ray = targets / np.linalg.norm(targets, axis=1, keepdims=True)
    approach = ray + rng.normal(scale=0.35, size=ray.shape)
    approach /= np.linalg.norm(approach, axis=1, keepdims=True)
    helper = rng.normal(size=approach.shape)
    closing = np.cross(approach, helper)
    closing /= np.linalg.norm(closing, axis=1, keepdims=True)
    R = np.stack([approach, np.cross(closing, approach), closing], axis=2)
    translations = targets - approach * rng.uniform(0.08, 0.14, size=(num_grasps, 1)) - 0.02 * closing
    joints = np.array([hand.random_preshape(rng) for _ in range(num_grasps)])
    grasps = GraspCandidates.unscored(R, translations, joints, frame="camera")
    prepare, check = [], []
    for _ in range(max(int(repeats), 1)):
        start = time.perf_counter()
        prepared = _PreparedScene(scene)
        middle = time.perf_counter()
        result = check_grasps(grasps, prepared)
        prepare.append(1e3 * (middle - start))
        check.append(1e3 * (time.perf_counter() - middle))
    return {"scene_check_prepare_ms": round(statistics.median(prepare), 3),
            "scene_check_ms": round(statistics.median(check), 3), "scene_check_grasps": int(num_grasps),
            "scene_check_counts": result.counts()}
