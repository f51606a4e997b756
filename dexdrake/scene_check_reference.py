"""The scene check's reference: its first implementation, about 50x slower than `dexdrake.scene_check`'s.

`reference_check_grasps` makes the same decisions as `scene_check.check_grasps` (the same boxes, sweep,
table clearance, cloud and occlusion tests, in the same order) the direct way: every swept box split
down to a fixed size and its points tested through a KD-tree, the occlusion test over the whole depth
image. It is kept as the portable, obviously-correct twin of the fast path: tests/test_scene_check.py
holds both to the same rejections, and `dexdrake bench inference` times both
(`dexdrake.benchmarks.scene_check`). Frames and units as in `dexdrake.scene_check`.
"""

# No `from __future__ import annotations`, as in dexdrake.scene_check.

import dataclasses as dc
import functools
import itertools
import types

import numpy as np
from scipy.spatial import cKDTree

from dexdrake.errors import DexdrakeError
from dexdrake.hand_boxes import hand_boxes
from dexdrake.scene_check import (
    CLOUD,
    CLOUD_POINT_VOXEL,
    KEPT,
    OCCLUDED,
    TABLE,
    DepthPyramid,
    SceneCheckConfig,
    SceneCheckResult,
    SceneObservation,
    occluding_depth,
    swept_contains,
)

# The reference's summed-volume table: occupied voxels of this side (m).
REFERENCE_TABLE_VOXEL = 0.004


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




def reference_check_grasps(grasps, scene: SceneObservation, X_CF=None, config: SceneCheckConfig | None = None,
                           cloud_resolution: float = 0.02, exact_cloud_test: bool = True) -> SceneCheckResult:
    """`check_grasps` as it was first written: boxes by `HandBoxes.boxes_batch`, the cloud test's boxes
    split while the bounds of their sweep hold voxels of the whole cloud (a box holding an occupied voxel
    within its inscribed sphere is a hit) down to boxes of ``cloud_resolution``, whose points are then
    tested exactly through a KD-tree (or, without ``exact_cloud_test``, which count as hits: conservative
    by about half a box), the occlusion test on the whole depth image. The occluding depth is
    `occluding_depth`, as in `check_grasps`."""
    config = config or SceneCheckConfig()
    count = len(grasps)
    reason = np.zeros(count, dtype=np.int64)
    if count == 0 or not config.enabled:
        return SceneCheckResult(reason == KEPT, reason)
    config.validate()
    if scene.depth is not None and scene.intrinsics is not None:
        scene = dc.replace(scene, depth=occluding_depth(scene, config.occluded_by_target))
    prepared = _ReferenceScene(scene)
    X_CF = np.eye(4) if X_CF is None else np.asarray(X_CF, dtype=float)
    R_CG = np.einsum("ij,njk->nik", X_CF[:3, :3], grasps.rotations)
    p_CG = np.einsum("ij,nj->ni", X_CF[:3, :3], grasps.translations) + X_CF[:3, 3]

    centers_G, rotations_G, half = hand_boxes().boxes_batch(grasps.joints)
    centers_C = np.einsum("nij,nkj->nki", R_CG, centers_G) + p_CG[:, None, :]  # (N, K, 3)
    rotations_C = np.einsum("nij,nkjl->nkil", R_CG, rotations_G)  # (N, K, 3, 3), box axes as columns
    sweep_C = -float(config.approach_distance) * R_CG[:, :, 0]  # (N, 3): grasp pose -> approach start
    cloud_options = types.SimpleNamespace(resolution=float(cloud_resolution), exact=bool(exact_cloud_test))

    live = np.arange(count)
    for code, test in ((TABLE, _reference_table_hits), (CLOUD, functools.partial(_reference_cloud_hits, cloud_options)),
                       (OCCLUDED, _reference_occluded_hits)):
        if len(live) == 0:
            break
        hit = test(prepared, centers_C[live], rotations_C[live], half, sweep_C[live], config)
        if hit is None:
            continue
        reason[live[hit]] = code
        live = live[~hit]
    return SceneCheckResult(reason == KEPT, reason)


class _ReferenceScene:
    """A SceneObservation with its KD-tree, voxel table and depth pyramid built (the reference's)."""

    def __init__(self, scene: SceneObservation, voxel: float = CLOUD_POINT_VOXEL):
        self.scene = scene
        points = np.asarray(scene.points_C, dtype=float).reshape(-1, 3)
        # The exact test's points: one per cube of `voxel` (a dense camera cloud holds ~10 per cube).
        self.points = points[_voxel_subset(points, voxel)] if len(points) else points
        self.tree = cKDTree(self.points) if len(points) else None
        self.grid = _VoxelCounts(points, REFERENCE_TABLE_VOXEL) if len(points) else None
        self.pyramid = None
        if scene.depth is not None and scene.intrinsics is not None:
            self.pyramid = DepthPyramid(scene.depth)
            intrinsics = scene.intrinsics
            if (self.pyramid.width, self.pyramid.height) != (intrinsics.width, intrinsics.height):
                raise DexdrakeError(
                    f"scene check: the depth image is {self.pyramid.width}x{self.pyramid.height} but the "
                    f"intrinsics are {intrinsics.width}x{intrinsics.height}; pass one camera's image and intrinsics")


# The reference's tests: (prepared scene, centers (N, K, 3), rotations (N, K, 3, 3), half (K, 3),
# sweep (N, 3), config) -> hit (N,) bool, or None when the scene lacks what the test needs.


def _reference_table_hits(prepared, centers, rotations, half, sweep, config):
    normal = prepared.scene.table_normal_C
    if normal is None:
        return None
    normal = np.asarray(normal, dtype=float)
    # Lowest point of each box along the normal: n·c - Σ_i |n·axis_i| h_i; along the sweep it moves by n·sweep.
    lowest = centers @ normal - np.einsum("nki,ki->nk", np.abs(np.einsum("nkji,j->nki", rotations, normal)), half)
    lowest = lowest.min(axis=1) + np.minimum(0.0, sweep @ normal) + prepared.scene.table_offset
    return lowest < config.table_clearance


def _reference_cloud_hits(options, prepared, centers, rotations, half, sweep, config):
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
        leaf = occupied & (size <= options.resolution) & (np.linalg.norm(d, axis=1) <= options.resolution)
        if np.any(leaf) and options.exact:
            inside = _reference_points_in_swept_boxes(prepared, c[leaf], R[leaf], h[leaf], d[leaf])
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


def _reference_points_in_swept_boxes(prepared, centers, rotations, half, sweep) -> np.ndarray:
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


def _reference_occluded_hits(prepared, centers, rotations, half, sweep, config):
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
        clear = _reference_clear_in_depth(pyramid, intrinsics, c, extents, margin)
        leaf = ~clear & (2.0 * h.max(axis=1) <= config.occlusion_resolution)
        if np.any(leaf):
            hit[owner[leaf][_reference_occluded_points(pyramid, intrinsics, c[leaf], margin)]] = True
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


def _reference_clear_in_depth(pyramid: DepthPyramid, intrinsics, centers, extents, margin: float) -> np.ndarray:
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


def _reference_occluded_points(pyramid: DepthPyramid, intrinsics, points_C, margin: float) -> np.ndarray:
    """Whether each point (M, 3, camera frame) is occluded: its pixel's depth is below its depth - margin."""
    z = points_C[:, 2]
    ahead = z > 1e-3
    safe = np.where(ahead, z, 1.0)
    u = np.floor(intrinsics.focal_x * points_C[:, 0] / safe + intrinsics.center_x + 0.5)
    v = np.floor(intrinsics.focal_y * points_C[:, 1] / safe + intrinsics.center_y + 0.5)
    inside = ahead & (u >= 0) & (v >= 0) & (u <= pyramid.width - 1) & (v <= pyramid.height - 1)
    index = np.where(inside, v * pyramid.width + u, 0).astype(np.int64)
    return inside & (pyramid.flat[index] < z - margin)
