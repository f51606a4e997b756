"""Perception: back-projection, table removal, object selection, centroid frame, the ObjectCloud system."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraConfig, ImageDepth32F, ImageLabel16I

from dexdrake import perception
from dexdrake.errors import DexdrakeError
from dexdrake.perception import CameraIntrinsics, PerceptionConfig, segment_object_cloud
from dexdrake.systems.object_cloud import ObjectCloud

WIDTH, HEIGHT = 320, 240
INTRINSICS = CameraIntrinsics(WIDTH, HEIGHT, 300.0, 300.0, WIDTH / 2 - 0.5, HEIGHT / 2 - 0.5)
# Box on the table (world, m): x, y, z ranges; the table top is z = 0.
BOX = np.array([[0.45, 0.55], [-0.04, 0.03], [0.0, 0.12]])
# A second, smaller box far from the workspace centre (for the clustering choice).
OTHER_BOX = np.array([[0.72, 0.78], [0.25, 0.31], [0.0, 0.08]])
BOX_LABEL, OTHER_LABEL, TABLE_LABEL = 7, 9, 3


def camera_pose() -> np.ndarray:
    """A camera 0.6 m above the table, 0.55 m beyond the box, looking down at it about 50 degrees."""
    # Drake camera axes: +z forward, +y down. Rpy(-130 deg, 0, 90 deg) looks along -x and down.
    X_WC = RigidTransform(RollPitchYaw(np.radians([-130.0, 0.0, 90.0])), [1.05, 0.0, 0.6])
    return X_WC.GetAsMatrix4()


def _ray_box(origin, directions, box):
    """Ray parameter t (N,) of the first hit of each ray with an axis-aligned box (inf: miss)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (box[:, 0] - origin) / directions
        t2 = (box[:, 1] - origin) / directions
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (t_far >= t_near) & (t_near > 0)
    return np.where(hit, t_near, np.inf)


def render(X_WC, boxes=(BOX,), table=True, labels=(BOX_LABEL,)):
    """Analytic depth (H, W, 1) float32 and label (H, W, 1) int16 images of boxes on the table plane z = 0.

    Returns (depth, label, hit points of each box in W).
    """
    u, v = np.meshgrid(np.arange(WIDTH), np.arange(HEIGHT))
    d_C = np.stack([(u.ravel() - INTRINSICS.center_x) / INTRINSICS.focal_x,
                    (v.ravel() - INTRINSICS.center_y) / INTRINSICS.focal_y, np.ones(u.size)], axis=1)
    d_W = d_C @ X_WC[:3, :3].T
    origin = X_WC[:3, 3]
    # z_C of a hit at ray parameter t is t, since d_C has z = 1.
    best = np.full(u.size, np.inf)
    label = np.full(u.size, 32766, dtype=np.int16)  # Drake's kEmpty
    if table:
        with np.errstate(divide="ignore"):
            t_table = -origin[2] / d_W[:, 2]
        t_table = np.where(t_table > 0, t_table, np.inf)
        best = t_table
        label[np.isfinite(t_table)] = TABLE_LABEL
    owners = np.full(u.size, -1)
    for index, box in enumerate(boxes):
        t_box = _ray_box(origin, d_W, box)
        closer = t_box < best
        best = np.where(closer, t_box, best)
        label[closer] = labels[index]
        owners[closer] = index
    hits = [origin + best[owners == i, None] * d_W[owners == i] for i in range(len(boxes))]
    return best.reshape(HEIGHT, WIDTH, 1).astype(np.float32), label.reshape(HEIGHT, WIDTH, 1), hits


def test_back_projection_inverts_the_pinhole_model():
    depth = np.full((HEIGHT, WIDTH, 1), 2.0, dtype=np.float32)
    depth[0, 0, 0] = np.inf  # too far
    depth[1, 0, 0] = 0.0  # too close
    points_C, pixels = perception.depth_to_points_C(depth, INTRINSICS)
    assert len(points_C) == WIDTH * HEIGHT - 2
    assert not np.isin([0, WIDTH], pixels).any()
    # The pixel at (u, v) = (cx + 30, cy - 15) is at x = 30 z / f, y = -15 z / f.
    u, v = int(INTRINSICS.center_x + 0.5) + 30, int(INTRINSICS.center_y + 0.5) - 15
    row = np.flatnonzero(pixels == v * WIDTH + u)[0]
    expected_x = (u - INTRINSICS.center_x) * 2.0 / INTRINSICS.focal_x
    expected_y = (v - INTRINSICS.center_y) * 2.0 / INTRINSICS.focal_y
    np.testing.assert_allclose(points_C[row], [expected_x, expected_y, 2.0], atol=1e-9)
    with pytest.raises(DexdrakeError, match="intrinsics"):
        perception.depth_to_points_C(np.ones((10, 10)), INTRINSICS)


def test_box_on_table_gives_the_box_cloud_without_table_points():
    X_WC = camera_pose()
    depth, _, hits = render(X_WC)
    cloud = segment_object_cloud(depth, INTRINSICS, X_WC)
    assert cloud.ok, cloud.status
    assert len(cloud) >= 500
    visible_centroid = hits[0].mean(axis=0)
    assert np.linalg.norm(cloud.points_W.mean(axis=0) - visible_centroid) < 0.01
    # No table points: all points are box surface points, above the table surface.
    assert cloud.points_W[:, 2].min() > 0.005
    margin = 0.002
    assert np.all((cloud.points_W >= BOX[:, 0] - margin) & (cloud.points_W <= BOX[:, 1] + margin))
    assert cloud.table_height == pytest.approx(0.0, abs=0.003)
    # The centroid frame: origin at the centroid, axes of the camera frame.
    np.testing.assert_allclose(cloud.X_W_Centroid[:3, :3], X_WC[:3, :3], atol=1e-12)
    np.testing.assert_allclose(cloud.X_W_Centroid[:3, 3], cloud.points_W.mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(cloud.points_Centroid.mean(axis=0), 0.0, atol=1e-9)
    np.testing.assert_allclose(perception.transform_points(X_WC, cloud.points_C), cloud.points_W, atol=1e-9)
    # Normals are unit, outward: those on the top face point up, all face the camera.
    np.testing.assert_allclose(np.linalg.norm(cloud.normals_W, axis=1), 1.0, atol=1e-6)
    top = cloud.points_W[:, 2] > BOX[2, 1] - 0.002
    top &= np.all(np.abs(cloud.points_W[:, :2] - BOX[:2].mean(axis=1)) < 0.02, axis=1)
    assert top.sum() > 20
    assert np.all(cloud.normals_W[top, 2] > 0.95)
    to_camera = X_WC[:3, 3] - cloud.points_W
    assert np.all(np.einsum("ij,ij->i", cloud.normals_W, to_camera) > 0)


def test_cluster_nearest_the_workspace_centre_or_the_labelled_target():
    X_WC = camera_pose()
    depth, labels, hits = render(X_WC, boxes=(BOX, OTHER_BOX), labels=(BOX_LABEL, OTHER_LABEL))
    config = PerceptionConfig(workspace_lower=[0.2, -0.4, -0.03], workspace_upper=[0.9, 0.4, 0.4])
    nearest = segment_object_cloud(depth, INTRINSICS, X_WC, config)
    assert nearest.ok
    assert np.linalg.norm(nearest.points_W.mean(axis=0) - hits[0].mean(axis=0)) < 0.01
    labelled = segment_object_cloud(depth, INTRINSICS, X_WC, config, labels=labels, target_label=OTHER_LABEL)
    assert labelled.ok, labelled.status
    assert np.linalg.norm(labelled.points_W.mean(axis=0) - hits[1].mean(axis=0)) < 0.01
    missing = segment_object_cloud(depth, INTRINSICS, X_WC, config, labels=labels, target_label=42)
    assert not missing.ok and "label 42" in missing.status


def test_empty_scenes_give_a_clear_status():
    X_WC = camera_pose()
    table_only, _, _ = render(X_WC, boxes=())
    cloud = segment_object_cloud(table_only, INTRINSICS, X_WC)
    assert not cloud.ok
    assert "no object" in cloud.status and len(cloud) == 0
    assert cloud.table_height == pytest.approx(0.0, abs=0.003)
    nothing = np.full((HEIGHT, WIDTH, 1), np.inf, dtype=np.float32)
    assert "empty depth image" in segment_object_cloud(nothing, INTRINSICS, X_WC).status
    away = RigidTransform([5.0, 5.0, 0.0]).GetAsMatrix4() @ X_WC
    assert "workspace box" in segment_object_cloud(table_only, INTRINSICS, away).status
    with pytest.raises(DexdrakeError, match="workspace_lower"):
        segment_object_cloud(table_only, INTRINSICS, X_WC, PerceptionConfig(workspace_lower=[1, 0, 0],
                                                                              workspace_upper=[0, 1, 1]))


def _image(image_type, array):
    image = image_type(WIDTH, HEIGHT)
    image.mutable_data[:] = array
    return image


def test_object_cloud_system_ports_and_caching():
    X_WC = camera_pose()
    depth, labels, hits = render(X_WC)
    builder = DiagramBuilder()
    # The camera body pose X_WB is the port value; X_BC (a small offset) comes from construction.
    X_BC = RigidTransform([0.0, 0.01, 0.0])
    system = builder.AddSystem(ObjectCloud(INTRINSICS, X_BC=X_BC, target_label=BOX_LABEL))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    system_context = system.GetMyContextFromRoot(context)
    system.GetInputPort("depth_image").FixValue(system_context, _image(ImageDepth32F, depth))
    system.GetInputPort("label_image").FixValue(system_context, _image(ImageLabel16I, labels))
    X_WB = RigidTransform(X_WC) @ X_BC.inverse()
    system.GetInputPort("camera_pose").FixValue(system_context, X_WB)
    cloud = system.GetOutputPort("object_cloud").Eval(system_context)
    assert system.GetOutputPort("status").Eval(system_context) == "ok"
    assert np.linalg.norm(cloud.points_W.mean(axis=0) - hits[0].mean(axis=0)) < 0.01
    cloud_W = system.GetOutputPort("point_cloud_W").Eval(system_context)
    np.testing.assert_allclose(cloud_W.xyzs().T, cloud.points_W)
    np.testing.assert_allclose(system.GetOutputPort("point_cloud_C").Eval(system_context).normals().T,
                               cloud.normals_C)
    X_W_Centroid = system.GetOutputPort("X_W_Centroid").Eval(system_context)
    np.testing.assert_allclose(X_W_Centroid.translation(), cloud.points_W.mean(axis=0), atol=1e-9)
    # Cached: a second evaluation (time advanced, inputs unchanged) returns the same object.
    context.SetTime(1.0)
    assert system.GetOutputPort("object_cloud").Eval(system_context) is cloud
    # A fresh context does not see the first one's result.
    other = diagram.CreateDefaultContext()
    other_status = system.GetOutputPort("status").Eval(system.GetMyContextFromRoot(other))
    assert "no camera pose" in other_status
    system.GetInputPort("camera_pose").FixValue(system.GetMyContextFromRoot(other), X_WB)
    assert "no depth image" in system.GetOutputPort("status").Eval(system.GetMyContextFromRoot(other))


def test_add_to_builder_with_a_camera_config_uses_its_intrinsics_and_pose():
    config = CameraConfig(name="cam", width=WIDTH, height=HEIGHT, depth=True, label=True)
    config.focal = CameraConfig.FocalLength(x=300.0, y=300.0)
    X_WC = camera_pose()
    from pydrake.common.schema import Transform

    config.X_PB = Transform(RigidTransform(X_WC))
    builder = DiagramBuilder()
    system = ObjectCloud.AddToBuilder(builder=builder, camera_config=config)
    diagram = builder.Build()
    context = system.GetMyContextFromRoot(diagram.CreateDefaultContext())
    depth, _, hits = render(X_WC)
    system.GetInputPort("depth_image").FixValue(context, _image(ImageDepth32F, depth))
    cloud = system.GetOutputPort("object_cloud").Eval(context)
    assert cloud.ok, cloud.status
    assert np.linalg.norm(cloud.points_W.mean(axis=0) - hits[0].mean(axis=0)) < 0.01
