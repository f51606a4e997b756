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
    from dexdrake.datagen.benchmark import heuristic_yield

    report = heuristic_yield("train", trials_per_object=4, seed=0)
    assert report["total"]["trials"] >= 4 * 60
    assert report["total"]["fractions"]["lifted"] >= 0.25, report["total"]
