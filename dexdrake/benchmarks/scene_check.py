"""`dexdrake bench inference`'s scene-check figures: the check's cost on 1,000 candidates of a synthetic
scene, against its reference implementation (`dexdrake.scene_check_reference`) on the same scene.

Pure numpy (no torch, no pydrake). Frames: C the synthetic camera's optical frame; metres."""

import dataclasses as dc
import statistics
import time

import numpy as np

from dexdrake import hand
from dexdrake.benchmarks.clouds import synthetic_cloud
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.perception import CameraIntrinsics
from dexdrake.scene_check import SceneCheckConfig, SceneObservation, check_grasps
# Timed on its own: what is built once per observation (the benchmark's first figure).
from dexdrake.scene_check import _PreparedScene
from dexdrake.scene_check_reference import reference_check_grasps


def benchmark_scene(num_grasps: int = 1000, seed: int = 0):
    """(SceneObservation, GraspCandidates in C) of the benchmark: the inference benchmark's synthetic
    2,000-point box cloud (dexdrake.benchmarks.clouds.synthetic_cloud) seen by a 640 x 480 camera,
    its depth image (the cloud splatted on 3 x 3 pixels, and the table plane 1 mm under the box,
    seen up to 1.5 m), and `num_grasps` candidates: palms 8-14 cm from a cloud point, approaching it
    within 40 deg of the camera ray, random preshapes."""
    rng = np.random.default_rng(seed)
    points = synthetic_cloud(seed=seed)
    intrinsics = CameraIntrinsics(640, 480, 500.0, 500.0, 319.5, 239.5)
    depth = np.full((480, 640), np.inf, dtype=np.float32)
    u = np.floor(500.0 * points[:, 0] / points[:, 2] + 320.0).astype(int)
    v = np.floor(500.0 * points[:, 1] / points[:, 2] + 240.0).astype(int)
    for du in (-1, 0, 1):  # splat each point on 3 x 3 pixels
        for dv in (-1, 0, 1):
            np.minimum.at(depth, (np.clip(v + dv, 0, 479), np.clip(u + du, 0, 639)), points[:, 2].astype(np.float32))
    table_y = float(points[:, 1].max() + 0.001)  # C's +y is down: the table's up is -y
    rows = (np.arange(480) - 239.5) / 500.0
    with np.errstate(divide="ignore"):
        table_depth = np.where(rows > 0, table_y / rows, np.inf)
    table_depth = np.where(table_depth <= 1.5, table_depth, np.inf).astype(np.float32)
    depth = np.minimum(depth, table_depth[:, None])
    scene = SceneObservation(points, np.array([0.0, -1.0, 0.0]), table_y, depth, intrinsics)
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
    return scene, GraspCandidates.unscored(R, translations, joints, frame="camera")


def benchmark(num_grasps: int = 1000, repeats: int = 5, seed: int = 0) -> dict:
    """Median milliseconds of `check_grasps` on the `benchmark_scene` of `num_grasps` candidates (over
    ``repeats`` runs, at least 10).

    ``scene_check_prepare_ms``: what is built once per observation (the cloud test's points, voxel
    table and buckets; the target's pixels); ``scene_check_ms``: the three tests (forward kinematics
    included); ``scene_check_counts``: the reasons; ``scene_check_target_occludes_ms``: prepare and
    tests with ``occluded_by_target`` (the occlusion pyramid's search at work); ``scene_check_reference_ms``:
    `reference_check_grasps` end to end, the same decisions (``scene_check_reference_agrees``)."""
    scene, grasps = benchmark_scene(num_grasps, seed)
    config = SceneCheckConfig()
    prepare, check, occluding, reference = [], [], [], []
    for _ in range(max(int(repeats), 10)):  # a few milliseconds each: at least 10 for a steady median
        start = time.perf_counter()
        prepared = _PreparedScene(scene)
        prepared.cloud()
        prepared.target_pixels()
        middle = time.perf_counter()
        result = check_grasps(grasps, prepared, config=config)
        prepare.append(1e3 * (middle - start))
        check.append(1e3 * (time.perf_counter() - middle))
        start = time.perf_counter()
        check_grasps(grasps, scene, config=dc.replace(config, occluded_by_target=True))
        occluding.append(1e3 * (time.perf_counter() - start))
    for _ in range(max(1, min(int(repeats), 3))):
        start = time.perf_counter()
        expected = reference_check_grasps(grasps, scene, config=config)
        reference.append(1e3 * (time.perf_counter() - start))
    return {"scene_check_prepare_ms": round(statistics.median(prepare), 3),
            "scene_check_ms": round(statistics.median(check), 3), "scene_check_grasps": int(num_grasps),
            "scene_check_counts": result.counts(),
            "scene_check_target_occludes_ms": round(statistics.median(occluding), 3),
            "scene_check_reference_ms": round(statistics.median(reference), 3),
            "scene_check_reference_agrees": bool(np.array_equal(result.reason, expected.reason))}
