"""The scene-consistency check (dexdrake.scene_check) on a synthetic camera scene, and in the GraspRanker.

The scene: a camera at the origin looking along +z (its optical frame C is the frame of everything
here), the observed front face of a box object at z = 0.6 m (x in [-2, 2] cm, y in [-3, 3] cm), a depth image that
shows that face (and nothing elsewhere), and a table plane at y = +0.10 m (C's +y points down, so the
table's up is -y). The hand approaches along +z (its grasp frame's +x) with the hand's open preshape.
"""

import numpy as np
import pytest

from dexdrake import hand
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.perception import CameraIntrinsics
from dexdrake.scene_check import (
    CLOUD,
    KEPT,
    OCCLUDED,
    TABLE,
    SceneCheckConfig,
    SceneObservation,
    check_grasps,
    filter_grasps,
    swept_contains,
)
from dexdrake.scene_check_reference import reference_check_grasps

FACE_Z = 0.6
INTRINSICS = CameraIntrinsics(width=160, height=120, focal_x=150.0, focal_y=150.0, center_x=79.5, center_y=59.5)


def _face_points():
    x, y = np.meshgrid(np.linspace(-0.02, 0.02, 21), np.linspace(-0.03, 0.03, 31))
    return np.column_stack([x.ravel(), y.ravel(), np.full(x.size, FACE_Z)])


def _depth_of_face():
    u, v = np.meshgrid(np.arange(INTRINSICS.width), np.arange(INTRINSICS.height))
    x = (u - INTRINSICS.center_x) * FACE_Z / INTRINSICS.focal_x
    y = (v - INTRINSICS.center_y) * FACE_Z / INTRINSICS.focal_y
    return np.where((np.abs(x) <= 0.02) & (np.abs(y) <= 0.03), FACE_Z, np.inf).astype(np.float32)


def _scene(depth=True, table=True):
    return SceneObservation(
        points_C=_face_points(),
        table_normal_C=np.array([0.0, -1.0, 0.0]) if table else None,
        table_offset=0.10,  # -y + 0.10 = 0 at y = 0.10 (m)
        depth=_depth_of_face() if depth else None,
        intrinsics=INTRINSICS if depth else None)


def _grasps(palm_positions_C):
    """Grasps whose approach (+x of G) is +z of C and closing direction (+z of G) +x of C, with the
    finger opening (centred 2 cm along +z of G) on x = 0: the grasp frame sits at x = -2 cm."""
    palm_positions_C = np.atleast_2d(np.asarray(palm_positions_C, dtype=float)) + [-0.02, 0.0, 0.0]
    R_CG = np.column_stack([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
    count = len(palm_positions_C)
    return GraspCandidates.unscored(np.repeat(R_CG[None], count, axis=0), palm_positions_C,
                                    np.repeat(hand.OPEN[None], count, axis=0), frame="camera")


# The palm's front face is ~4.3 cm ahead of the grasp frame along +x of G; its box reaches ~2.4 cm behind.
PALM_FRONT = 0.0426


def test_a_grasp_clear_of_the_scene_is_kept_and_one_through_the_cloud_is_rejected():
    clean = [0.0, 0.0, FACE_Z - PALM_FRONT - 0.03]  # palm 3 cm in front of the face
    through = [0.0, 0.0, FACE_Z - PALM_FRONT + 0.02]  # palm 2 cm into the face
    result = check_grasps(_grasps([clean, through]), _scene())
    assert result.reason.tolist() == [KEPT, CLOUD]
    kept, _ = filter_grasps(_grasps([clean, through]), _scene())
    assert len(kept) == 1 and np.allclose(kept.translations[0], _grasps([clean]).translations[0])


def test_the_approach_from_its_start_is_checked():
    # A point 1.3 cm behind the palm's back face (x = -6.2 cm in G) is outside the hand at the grasp
    # pose, inside it at the approach start 2.5 cm further back.
    grasp = _grasps([[0.0, 0.0, FACE_Z - PALM_FRONT - 0.03]])
    scene = _scene(depth=False, table=False)
    behind_palm = np.array([[0.0, 0.0, FACE_Z - PALM_FRONT - 0.03 - 0.075]])
    with_point = SceneObservation(np.vstack([scene.points_C, behind_palm]))
    assert check_grasps(grasp, with_point, config=SceneCheckConfig(approach_distance=0.0)).reason[0] == KEPT
    assert check_grasps(grasp, with_point, config=SceneCheckConfig(approach_distance=0.025)).reason[0] == CLOUD


def test_occluded_space_behind_the_observed_surface_is_rejected():
    # No cloud point where the hand is (the cloud is cleared), but its boxes lie behind the face as
    # the depth image shows it: occluded.
    behind = _grasps([[0.0, 0.0, FACE_Z + 0.05]])
    scene = _scene(table=False)
    no_cloud = SceneObservation(np.zeros((0, 3)), depth=scene.depth, intrinsics=INTRINSICS)
    assert check_grasps(behind, no_cloud).reason[0] == OCCLUDED
    # The same pose with nothing observed in front of it is not occluded.
    empty_depth = np.full_like(scene.depth, np.inf)
    assert check_grasps(behind, SceneObservation(np.zeros((0, 3)), depth=empty_depth, intrinsics=INTRINSICS)
                        ).reason[0] == KEPT


def test_the_targets_own_shadow_occludes_only_when_asked():
    # Far behind the observed face (clear of its cloud along the whole approach) the hand is in the
    # face's own shadow: an enclosing grasp's fingers go there, so by default it does not occlude.
    behind = _grasps([[0.0, 0.0, FACE_Z + 0.15]])
    scene = _scene(table=False)
    assert check_grasps(behind, scene).reason[0] == KEPT
    assert check_grasps(behind, scene, config=SceneCheckConfig(occluded_by_target=True)).reason[0] == OCCLUDED
    # Another surface's shadow still occludes: the same depth image with no target cloud.
    other = SceneObservation(np.zeros((0, 3)), depth=scene.depth, intrinsics=INTRINSICS)
    assert check_grasps(behind, other).reason[0] == OCCLUDED


def test_the_table_plane_is_a_wall():
    low = _grasps([[0.0, 0.09, FACE_Z - PALM_FRONT - 0.03]])  # the palm box reaches below y = 0.10
    assert check_grasps(low, _scene()).reason[0] == TABLE
    assert check_grasps(low, _scene(table=False)).reason[0] == KEPT


def test_the_switch_keeps_everything():
    through = _grasps([[0.0, 0.0, FACE_Z - PALM_FRONT + 0.02]])
    result = check_grasps(through, _scene(), config=SceneCheckConfig(enabled=False))
    assert result.keep.all()


def test_swept_containment_matches_sampling_the_sweep():
    rng = np.random.default_rng(0)
    local = rng.uniform(-0.05, 0.05, size=(4000, 3))
    direction = np.tile(rng.normal(size=3) * 0.02, (4000, 1))
    half = np.tile([0.02, 0.01, 0.015], (4000, 1))
    exact = swept_contains(local, direction, half)
    sampled = np.zeros(len(local), dtype=bool)
    for t in np.linspace(0.0, 1.0, 401):
        sampled |= np.all(np.abs(local - t * direction) < half, axis=1)
    assert np.mean(exact != sampled) < 0.005 and exact.sum() > 100


def test_the_grasp_ranker_drops_what_the_check_rejects():
    from dexdrake.perception import SegmentedCloud, TablePlane
    from dexdrake.systems.grasp_ranker import GraspRanker

    X_WC = np.eye(4)
    X_WC[:3, 3] = [0.3, -0.1, 0.5]
    points_C = _face_points()
    points_W = points_C + X_WC[:3, 3]
    normals = np.tile([0.0, 0.0, -1.0], (len(points_C), 1))
    X_W_Centroid = X_WC.copy()
    X_W_Centroid[:3, 3] = points_W.mean(axis=0)
    plane = TablePlane(np.array([0.0, -1.0, 0.0]), 0.10 + X_WC[1, 3])  # y_W = 0.10 + y of the camera
    cloud = SegmentedCloud(points_C, points_W, normals, normals, X_WC, X_W_Centroid, None, "ok",
                           table_plane=plane, depth_image=_depth_of_face(), intrinsics=INTRINSICS)
    grasps_C = _grasps([[0.0, 0.0, FACE_Z - PALM_FRONT - 0.03], [0.0, 0.0, FACE_Z - PALM_FRONT + 0.02]])
    grasps_W = grasps_C.transformed(X_WC, "world")
    ranker = GraspRanker(geometric_threshold=-1.0)
    ranked = ranker.rank(grasps_W, cloud)
    assert len(ranked) == 1 and np.allclose(ranked.translations[0], grasps_W.translations[0])
    unchecked = GraspRanker(geometric_threshold=-1.0, scene_check=SceneCheckConfig(enabled=False))
    assert len(unchecked.rank(grasps_W, cloud)) == 2


@pytest.mark.parametrize("frame_offset", [0.0, 0.2])
def test_candidates_in_another_frame_are_mapped_to_the_camera(frame_offset):
    X_CF = np.eye(4)
    X_CF[:3, 3] = [0.0, 0.0, frame_offset]
    grasps_C = _grasps([[0.0, 0.0, FACE_Z - PALM_FRONT + 0.02]])
    grasps_F = grasps_C.transformed(np.linalg.inv(X_CF), "other")
    assert check_grasps(grasps_F, _scene(), X_CF=X_CF).reason[0] == CLOUD


def test_the_box_kinematics_match_hand_boxes():
    from dexdrake.hand_boxes import hand_boxes
    from dexdrake.scene_check import _kinematics

    rng = np.random.default_rng(0)
    joints = np.array([hand.random_preshape(rng) for _ in range(50)])
    centers, rotations, half = hand_boxes().boxes_batch(joints)
    X_CG = np.tile(np.eye(4), (50, 1, 1))
    X_CG[:, :3, 3] = rng.normal(size=(50, 3))
    poses = _kinematics().poses(X_CG, joints)  # (K, N, 4, 4)
    assert np.allclose(np.swapaxes(poses[..., :3, 3], 0, 1), centers + X_CG[:, None, :3, 3], atol=1e-12)
    assert np.allclose(np.swapaxes(poses[..., :3, :3], 0, 1), rotations, atol=1e-12)
    assert np.array_equal(_kinematics().half, half)


def test_the_cloud_points_are_the_references():
    from dexdrake.scene_check import _first_per_voxel
    from dexdrake.scene_check_reference import _voxel_subset

    points = np.random.default_rng(1).normal(scale=0.03, size=(5000, 3))
    assert np.array_equal(_first_per_voxel(points, 0.003), _voxel_subset(points, 0.003))


def _perturbed(grasps, rng, count, scale):
    """`count` of the candidates moved by N(0, scale) (m) and turned by up to ~0.2 rad, half of them with
    random preshapes: candidates that meet the cloud and the table as well as clear ones."""
    from scipy.spatial.transform import Rotation

    index = rng.integers(0, len(grasps), count)
    turn = Rotation.from_rotvec(rng.normal(scale=0.1, size=(count, 3))).as_matrix()
    joints = grasps.joints[index].copy()
    joints[::2] = [hand.random_preshape(rng) for _ in range(len(joints[::2]))]
    return GraspCandidates.unscored(grasps.rotations[index] @ turn,
                                    grasps.translations[index] + rng.normal(scale=scale, size=(count, 3)), joints,
                                    frame=grasps.frame)


def _rendered_scene(name):
    """A rendered view of `name` on the table (`dexdrake evaluate`'s first trial, small images) and heuristic
    candidates on its cloud, in the camera frame."""
    from dexdrake import evaluation
    from dexdrake.datagen.heuristic_sampler import estimate_normals, sample_grasps_on_cloud
    from dexdrake.datagen.views import ViewConfig
    from dexdrake.objects import get_object

    config = evaluation.EvaluationConfig(trials=1, batch=8, view=ViewConfig(width=240, height=180, min_points=150))
    scene = evaluation.sample_scene(get_object(name), seed=0, trial=0, config=config)
    X_WC = scene.X_WCamera
    points_W = scene.points_Camera @ X_WC[:3, :3].T + X_WC[:3, 3]
    normals_W = estimate_normals(points_W)
    normals_W[np.einsum("ij,ij->i", normals_W, X_WC[:3, 3] - points_W) < 0] *= -1
    grasps_W = sample_grasps_on_cloud(points_W, normals_W, 150, np.random.default_rng(0), table_height=0.0)
    return scene.observation(), grasps_W.transformed(np.linalg.inv(X_WC), "camera")


@pytest.mark.parametrize("occluded_by_target", [False, True])
def test_the_check_rejects_exactly_what_the_reference_rejects(occluded_by_target):
    """The vectorised check against the first implementation (`reference_check_grasps`), on the
    benchmark's scene and on rendered views with heuristic candidates, as drawn and moved about."""
    from dexdrake.benchmarks.scene_check import benchmark_scene

    rng = np.random.default_rng(2)
    config = SceneCheckConfig(occluded_by_target=occluded_by_target)
    synthetic, drawn = benchmark_scene(300, seed=1)
    cases = [(synthetic, drawn)]
    for name in ("tomato_soup_can", "mug"):
        observation, grasps = _rendered_scene(name)
        cases += [(observation, grasps), (observation, _perturbed(grasps, rng, 200, 0.01)),
                  (observation, _perturbed(grasps, rng, 200, 0.03))]
    seen = set()
    for observation, grasps in cases:
        fast = check_grasps(grasps, observation, config=config)
        expected = reference_check_grasps(grasps, observation, config=config)
        assert np.array_equal(fast.reason, expected.reason), (fast.counts(), expected.counts())
        seen |= {code for code, number in enumerate(np.bincount(fast.reason, minlength=4)) if number}
    # Every reason occurs (the occluded one only where the target occludes: one object on a table).
    assert seen >= ({KEPT, TABLE, CLOUD, OCCLUDED} if occluded_by_target else {KEPT, TABLE, CLOUD})


@pytest.mark.parametrize("change", ["depth_with_channel", "nan_pixels", "no_cloud", "no_table", "near_camera"])
def test_odd_inputs_get_the_references_decisions(change):
    import dataclasses

    from dexdrake.benchmarks.scene_check import benchmark_scene

    scene, grasps = benchmark_scene(60, seed=2)
    X_CF = None
    if change == "depth_with_channel":
        scene = dataclasses.replace(scene, depth=scene.depth[..., None])
    elif change == "nan_pixels":
        noisy = np.where(np.random.default_rng(0).random(scene.depth.shape) < 0.1, np.nan, scene.depth)
        scene = dataclasses.replace(scene, depth=noisy.astype(np.float32))
    elif change == "no_cloud":
        scene = dataclasses.replace(scene, points_C=np.zeros((0, 3)))
    elif change == "no_table":
        scene = dataclasses.replace(scene, table_normal_C=None)
    else:  # hands reaching behind the camera's z = 1 mm plane
        X_CF = np.eye(4)
        X_CF[2, 3] = -0.55
    for occluded_by_target in (False, True):
        config = SceneCheckConfig(occluded_by_target=occluded_by_target)
        assert np.array_equal(check_grasps(grasps, scene, X_CF, config).reason,
                              reference_check_grasps(grasps, scene, X_CF, config).reason)
