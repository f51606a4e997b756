"""Grasp candidates aimed at the chosen part: the heuristic sampler on the part's cloud points.

A generator conditioned on the whole object (DexGAN, FFHNet) proposes the grasps that lift the object,
and those mostly close around its bulk: on the benchmark's tasks hardly one in ten of them has the
hand's contacts on a handle, a cap or a trigger, so no filter can keep many. `part_grasps` adds the
heuristic sampler's grasps aimed at the part's points (the whole cloud still decides the opening
width and the clearance; `dexdrake.datagen.heuristic_sampler.sample_grasps_on_cloud` with anchors),
which the scene check, the KNN filter and the evaluator then treat like every other candidate.

Frames: the world W (z up), metres.
"""

from __future__ import annotations

import numpy as np

from dexdrake.learning.grasps import GraspCandidates

# Normal estimation of a cloud without normals: the heuristic sampler's (open3d radius m, neighbours).
NORMAL_RADIUS = 0.01
NORMAL_NEIGHBOURS = 30


def part_grasps(points_W, part_mask, count: int, rng: np.random.Generator, *, normals_W=None, p_W_camera=None,
                table_height: float | None = 0.0) -> GraspCandidates:
    """Up to ``count`` heuristic grasps (world frame) aimed at the points flagged by ``part_mask`` (P,).

    ``normals_W`` (P, 3) the cloud's normals, or None to estimate them (turned toward the camera at
    ``p_W_camera`` when given: every visible surface faces it; else away from the cloud's centroid);
    ``table_height`` the table top's z (m), None without a table. Fewer (possibly none) when the part
    is small or hidden.
    """
    from dexdrake.datagen.heuristic_sampler import estimate_normals, sample_grasps_on_cloud
    from dexdrake.perception import estimate_normals_toward

    points_W = np.asarray(points_W, dtype=float).reshape(-1, 3)
    part_mask = np.asarray(part_mask, dtype=bool).reshape(-1)
    if count <= 0 or not part_mask.any() or len(points_W) < 10:
        return GraspCandidates.empty(frame="world")
    if normals_W is None and p_W_camera is not None:
        normals_W = estimate_normals_toward(points_W, p_W_camera, radius=NORMAL_RADIUS,
                                            max_neighbours=NORMAL_NEIGHBOURS)
    elif normals_W is None:
        normals_W = estimate_normals(points_W, radius=NORMAL_RADIUS, max_neighbours=NORMAL_NEIGHBOURS)
    grasps = sample_grasps_on_cloud(points_W, np.asarray(normals_W, dtype=float), int(count), rng,
                                    table_height=table_height, anchors=part_mask)
    return GraspCandidates(grasps.rotations, grasps.translations, grasps.joints, grasps.scores, "world")
