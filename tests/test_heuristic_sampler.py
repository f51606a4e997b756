"""Heuristic grasp sampler: valid grasps, approach into the object, no grasps from below the table."""

import numpy as np
import pytest

from dexdrake import hand
from dexdrake.datagen.heuristic_sampler import (
    hand_boxes,
    plan_heuristic_trials,
    sample_grasps_on_cloud,
    sample_grasps_on_mesh,
    sample_surface,
)
from dexdrake.objects import get_object


def _check_valid(grasps):
    assert len(grasps) > 0
    for R in grasps.rotations:
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)
    assert hand.is_within_limits(grasps.joints)
    assert np.all(grasps.joints[:, 11] == 0.0)


@pytest.mark.parametrize("name", ["mug_00", "bottle_01", "box_06"])
def test_mesh_grasps_are_valid_point_into_the_object_and_clear_the_table(name):
    obj = get_object(name)
    X_TO = obj.stable_poses()[0][0]
    mesh = obj.surface_mesh()
    grasps = sample_grasps_on_mesh(mesh, 20, np.random.default_rng(3), X_TO=X_TO)
    assert grasps.frame == "object"
    _check_valid(grasps)
    assert len(grasps) == 20
    centroid = mesh.centroid
    opening_O = grasps.translations + np.einsum("nij,j->ni", grasps.rotations, hand.OPENING_CENTER * [0.5, 1, 1])
    approach_O = grasps.rotations[:, :, 0]
    # The approach axis points from the hand toward the object.
    assert np.all(np.einsum("ni,ni->n", centroid - opening_O, approach_O) > 0)
    # Nothing from below: no approach pointing up, and every hand box above the table surface.
    up_O = X_TO[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    assert np.all(approach_O @ up_O < 0.75)
    for i in range(len(grasps)):
        centers, _, _ = hand_boxes().boxes(grasps.joints[i])  # hand collision box centres in G
        z_T = (centers @ grasps.rotations[i].T + grasps.translations[i]) @ up_O + X_TO[2, 3]
        assert np.all(z_T > 0.0)


def test_same_seed_same_grasps_and_different_seed_different_grasps():
    mesh = get_object("bottle_01").surface_mesh()
    first = sample_grasps_on_mesh(mesh, 5, np.random.default_rng(7))
    second = sample_grasps_on_mesh(mesh, 5, np.random.default_rng(7))
    third = sample_grasps_on_mesh(mesh, 5, np.random.default_rng(8))
    np.testing.assert_array_equal(first.translations, second.translations)
    np.testing.assert_array_equal(first.joints, second.joints)
    assert not np.allclose(first.translations, third.translations)


def test_object_wider_than_the_hand_gets_no_grasps():
    import trimesh

    wide = trimesh.creation.box(extents=(0.4, 0.4, 0.4))
    grasps = sample_grasps_on_mesh(wide, 5, np.random.default_rng(0))
    assert len(grasps) == 0


def test_cloud_grasps_with_estimated_normals():
    obj = get_object("bottle_01")
    X_TO = obj.stable_poses()[0][0]
    points_O, _ = sample_surface(obj.surface_mesh(), 1500, np.random.default_rng(0))
    points_T = points_O @ X_TO[:3, :3].T + X_TO[:3, 3]
    grasps = sample_grasps_on_cloud(points_T, None, num_grasps=10, rng=np.random.default_rng(1), table_height=0.0)
    assert grasps.frame == "cloud"
    _check_valid(grasps)
    assert np.all(grasps.translations[:, 2] > 0.0)
    assert np.all(grasps.rotations[:, 2, 0] < 0.75)  # approach never points up (from below)


def test_planned_trials_are_deterministic():
    obj = get_object("box_06")
    first = plan_heuristic_trials(obj, 4, seed=5)
    second = plan_heuristic_trials(obj, 4, seed=5)
    assert [p.stable_pose_index for p in first] == [p.stable_pose_index for p in second]
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a.X_OG, b.X_OG)
        assert a.yaw == b.yaw


@pytest.mark.slow
def test_lifted_fraction_on_training_objects_is_at_least_a_quarter():
    # Every training object, 4 heuristic grasps each (~2 min); grasps the sampler cannot produce
    # count as collisions. docs/trials.md holds the per-object table of this run.
    from dexdrake.benchmarks.trials import heuristic_yield

    report = heuristic_yield("train", trials_per_object=4, seed=0)
    assert report["total"]["trials"] >= 4 * 60
    assert report["total"]["fractions"]["lifted"] >= 0.25, report["total"]


def test_batched_box_kinematics_match_drake():
    from dexdrake.datagen.heuristic_sampler import _random_preshapes

    rng = np.random.default_rng(4)
    joints = np.round(_random_preshapes(rng, 30), 4)  # boxes() caches on joints rounded to 1e-4 rad
    centers, rotations, half = hand_boxes().boxes_batch(joints)
    assert centers.shape == (30, len(half), 3) and rotations.shape == (30, len(half), 3, 3)
    for i in range(len(joints)):
        c, r, h = hand_boxes().boxes(joints[i])  # Drake's forward kinematics
        np.testing.assert_allclose(centers[i], c, atol=1e-12)
        np.testing.assert_allclose(rotations[i], r, atol=1e-12)
        np.testing.assert_array_equal(half, h)
    # One batched preshape is drawn exactly like hand.random_preshape.
    np.testing.assert_array_equal(_random_preshapes(np.random.default_rng(9), 1)[0],
                                  hand.random_preshape(np.random.default_rng(9)))


def _reference_decision(draws, i, points, normals, probes, up, height, config):
    """The per-candidate rules written as an explicit loop (Drake FK, every probe, every box)."""
    import dexdrake.datagen.heuristic_sampler as hs

    reach, palm_front, max_width = hand.FINGERTIP_REACH, 0.0426, hand.SPAN - config.span_margin
    p, n = points[draws.index[i]], normals[draws.index[i]]
    x = -n
    rel = probes - p
    depth = rel @ x
    near = rel[(depth > -0.01) & (depth < reach - palm_front)]
    if len(near) == 0:
        return "nothing_in_reach", None
    helper = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    best = None
    for k in range(config.num_closing_directions):
        angle = draws.angle[i] + k * np.pi / config.num_closing_directions
        z = np.cos(angle) * u + np.sin(angle) * v
        y = np.cross(z, x)
        across = np.abs(near @ y)
        slab = near[across < config.slab_half_width]
        if len(slab) == 0:
            continue
        wide = near[across < config.hand_half_width] @ z
        if wide.max() - wide.min() > max_width:
            continue
        along = slab @ z
        if best is None or along.max() - along.min() < best[0]:
            best = (along.max() - along.min(), z, 0.5 * (along.max() + along.min()), (slab @ x).max())
    if best is None or best[0] > max_width:
        return "too_wide", None
    _, z, mid, object_depth = best
    if draws.flip[i]:
        z, mid = -z, -mid
    R = np.column_stack([x, np.cross(z, x), z])
    roll, pitch, yaw = draws.rpy[i]
    R = R @ hs._axis_angle(np.array([1.0, 0, 0]), roll) @ hs._axis_angle(np.array([0, 1.0, 0]), pitch)
    R = R @ hs._axis_angle(np.array([0, 0, 1.0]), yaw)
    low = max(palm_front + config.palm_clearance, reach - 0.5 * object_depth - config.wrap_depth)
    high = max(low, reach - min(config.min_finger_overlap, config.thin_overlap_fraction * max(object_depth, 0.0)))
    grid = np.linspace(low, high, config.num_standoffs)[draws.standoff_order[i]]
    step = (high - low) / max(config.num_standoffs - 1, 1)
    standoffs = np.clip(grid + draws.standoff_jitter[i] * step, low, high)
    centers, rotations, half = hand_boxes().boxes(draws.joints[i])
    corners = hs._box_corners(centers, rotations, half).reshape(-1, 3)
    reason = "table"
    for tilt in config.table_tilts:
        R_t = R
        if tilt > 0:
            horizontal = np.cross(R[:, 0], up)
            if np.linalg.norm(horizontal) < 1e-6:
                break
            R_t = hs._orthonormalize(hs._axis_angle(horizontal, -tilt) @ R)
        for standoff in standoffs:
            p_OG = p + mid * R[:, 2] - R_t @ np.array([standoff, 0.0, hand.OPENING_CENTER[2]]) + draws.noise[i]
            if np.min((corners @ R_t.T + p_OG) @ up) < height + config.table_clearance:
                continue
            if hs._points_in_boxes((probes - p_OG) @ R_t, centers, rotations, half, -config.collision_inflation):
                reason = "object"
                continue
            return "accepted", (R_t, p_OG)
    return reason, None


def test_vectorised_decisions_match_a_per_candidate_loop():
    import dexdrake.datagen.heuristic_sampler as hs

    obj = get_object("mug_00")
    X_TO = obj.stable_poses()[0][0]
    points_O, normals_O = sample_surface(obj.surface_mesh(), 1500, np.random.default_rng(0))
    points, normals = points_O @ X_TO[:3, :3].T + X_TO[:3, 3], normals_O @ X_TO[:3, :3].T
    config = hs.HeuristicSamplerConfig()
    up = np.array([0.0, 0.0, 1.0])
    draws = hs._draw(np.random.default_rng(2), np.flatnonzero(normals[:, 2] >= -0.5), 60, config)
    draws.joints = np.round(draws.joints, 4)  # the reference's Drake boxes() rounds to 1e-4 rad
    table = hs._Table(up_O=up, height=0.0)
    code, R_OG, p_OG = hs._evaluate(draws, points, normals, points, hs._probe_levels(points), table, config)
    decisions = []
    for i in range(len(draws)):
        reason, pose = _reference_decision(draws, i, points, normals, points, up, 0.0, config)
        decisions.append(reason)
        assert hs._REASONS[code[i]] == reason, i
        if pose is not None:
            np.testing.assert_allclose(R_OG[i], pose[0], atol=1e-9)
            np.testing.assert_allclose(p_OG[i], pose[1], atol=1e-9)
    # The fixed draws exercise acceptance and both main rejections.
    assert {"accepted", "table", "object"} <= set(decisions), decisions


def test_cloud_sampling_returns_the_requested_count_on_a_full_cloud():
    # Speed is a benchmark's business (`dexdrake bench pipeline`); here only the count and validity.
    obj = get_object("bottle_01")
    X_TO = obj.stable_poses()[0][0]
    points_O, normals_O = sample_surface(obj.surface_mesh(), 3000, np.random.default_rng(0))
    points, normals = points_O @ X_TO[:3, :3].T + X_TO[:3, 3], normals_O @ X_TO[:3, :3].T
    grasps = sample_grasps_on_cloud(points, normals, 100, np.random.default_rng(1), table_height=0.0)
    assert len(grasps) == 100
    assert np.allclose(grasps.rotations @ grasps.rotations.transpose(0, 2, 1), np.eye(3), atol=1e-9)


def test_anchored_cloud_grasps_aim_at_the_anchor_points_only():
    """Anchored on the upper fifth of a standing bottle, the grasps' opening centres lie by those points
    (within 7 cm, the standoff and the noise); without anchors many sit lower. A mask of the wrong
    length is refused."""
    from scipy.spatial import cKDTree

    from dexdrake.errors import DexdrakeError

    obj = get_object("bottle_01")
    X_TO = obj.stable_poses()[0][0]
    points_O, normals_O = sample_surface(obj.surface_mesh(), 3000, np.random.default_rng(0))
    points, normals = points_O @ X_TO[:3, :3].T + X_TO[:3, 3], normals_O @ X_TO[:3, :3].T
    top = points[:, 2] > np.quantile(points[:, 2], 0.8)
    anchors = cKDTree(points[top])

    def distance_to_anchors(grasps):
        return anchors.query(grasps.translations + grasps.rotations @ hand.OPENING_CENTER)[0]

    anchored = sample_grasps_on_cloud(points, normals, 40, np.random.default_rng(1), table_height=0.0, anchors=top)
    free = sample_grasps_on_cloud(points, normals, 40, np.random.default_rng(1), table_height=0.0)
    _check_valid(anchored)
    assert len(anchored) == 40 and np.all(distance_to_anchors(anchored) < 0.07)
    assert np.mean(distance_to_anchors(anchored) > 0.04) < 0.15 < 0.25 < np.mean(distance_to_anchors(free) > 0.04)
    with pytest.raises(DexdrakeError, match="one flag per point"):
        sample_grasps_on_cloud(points, normals, 5, np.random.default_rng(1), anchors=top[:-1])


def test_table_retreat_finds_grasps_on_a_spatula_lying_flat():
    """The spatula lying flat is 2 cm high: every candidate's open fingertips reach below the table, so
    the default sampler finds none; with the table retreat the top-down ones move back along their
    approach until the hand clears the table, its lowest point still below the grasped top surface."""
    from dexdrake.datagen.heuristic_sampler import HeuristicSamplerConfig
    from dexdrake.hand_boxes import lowest_hand_height

    spatula = get_object("spatula")
    X_TO = spatula.stable_poses()[0][0]
    mesh = spatula.surface_mesh()
    diagnostics = {}
    assert len(sample_grasps_on_mesh(mesh, 6, np.random.default_rng(0), X_TO=X_TO, diagnostics=diagnostics)) == 0
    assert diagnostics["table"] > 0
    config = HeuristicSamplerConfig(table_retreat=True)
    grasps = sample_grasps_on_mesh(mesh, 6, np.random.default_rng(0), X_TO=X_TO, config=config)
    _check_valid(grasps)
    top = (X_TO[:3, :3] @ np.asarray(mesh.vertices).T)[2].max() + X_TO[2, 3]
    for X_OG, joints in zip(grasps.poses, grasps.joints):
        X_TG = X_TO @ X_OG
        assert X_TG[2, 0] < -config.retreat_min_rise + 1e-9  # the approach points down
        lowest = lowest_hand_height(X_TG, joints)
        assert config.table_clearance - 1e-6 <= lowest < top - config.retreat_min_overlap + 1e-6
