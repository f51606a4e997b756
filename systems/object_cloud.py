"""`ObjectCloud`: a depth image (and optional label image) -> the target object's segmented point cloud."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.perception import BaseField, Fields, PointCloud
from pydrake.systems.framework import LeafSystem, ValueProducer
from pydrake.systems.sensors import ImageDepth32F, ImageLabel16I

from dexdrake.perception import (
    CameraIntrinsics,
    PerceptionConfig,
    SegmentedCloud,
    as_pose,
    segment_object_cloud,
)


class ObjectCloud(LeafSystem):
    """Segments the target object's point cloud out of one depth image.

    .. pydrake_system::

        name: ObjectCloud
        input_ports:
        - depth_image
        - label_image (optional)
        - camera_pose (optional)
        output_ports:
        - object_cloud
        - point_cloud_C
        - point_cloud_W
        - X_W_Centroid
        - status

    ``depth_image`` is an ImageDepth32F (metres) of the camera whose intrinsics were given at
    construction; ``label_image`` an ImageLabel16I of the same camera (used only with a
    ``target_label``: with Drake's MultibodyPlant the label of a body's geometry is its body index);
    ``camera_pose`` the RigidTransform X_WB of the camera body (the station's ``<camera>.X_WC``), composed
    with the depth sensor's fixed pose X_BC given at construction; unconnected, the fixed ``X_WC`` given
    at construction is used. ``object_cloud`` is a frozen `dexdrake.perception.SegmentedCloud` (points and
    outward normals in the camera frame C and the world frame W, metres; the centroid frame X_W_Centroid
    with origin at the cloud centroid and the camera's axes; the table height; a status string, "ok" or
    why the cloud is empty). ``point_cloud_C`` / ``point_cloud_W`` are the same points as Drake
    PointClouds (xyz + normals) for visualisation, ``X_W_Centroid`` a RigidTransform and ``status`` the
    string. The segmentation runs in one cache entry that depends only on the three inputs, so it
    reruns only when an image or the camera pose changes, not every simulator step.
    """

    def __init__(self, intrinsics: CameraIntrinsics, *, X_WC=None, X_BC=None, config: PerceptionConfig | None = None,
                 target_label: int | None = None, seed: int = 0):
        super().__init__()
        config = config or PerceptionConfig()
        config.validate()
        self._intrinsics = intrinsics
        self._config = config
        self._fixed_X_WC = None if X_WC is None else as_pose(X_WC)
        self._X_BC = np.eye(4) if X_BC is None else as_pose(X_BC)
        self._target_label = None if target_label is None else int(target_label)
        self._seed = int(seed)
        self._depth_port = self.DeclareAbstractInputPort(
            "depth_image", AbstractValue.Make(ImageDepth32F(intrinsics.width, intrinsics.height)))
        self._label_port = self.DeclareAbstractInputPort(
            "label_image", AbstractValue.Make(ImageLabel16I(intrinsics.width, intrinsics.height)))
        self._pose_port = self.DeclareAbstractInputPort("camera_pose", AbstractValue.Make(RigidTransform()))
        self._cache = self.DeclareCacheEntry(
            "segmented_cloud",
            ValueProducer(allocate=lambda: AbstractValue.Make(SegmentedCloud.empty("not computed")),
                          calc=self._calc_segmented),
            prerequisites_of_calc={
                self._depth_port.ticket(), self._label_port.ticket(), self._pose_port.ticket()},
        )
        prerequisites = {self._cache.ticket()}
        self.DeclareAbstractOutputPort(
            "object_cloud", lambda: AbstractValue.Make(SegmentedCloud.empty("not computed")),
            self._calc_object_cloud, prerequisites_of_calc=prerequisites)
        fields = Fields(BaseField.kXYZs | BaseField.kNormals)
        self.DeclareAbstractOutputPort(
            "point_cloud_C", lambda: AbstractValue.Make(PointCloud(0, fields)),
            lambda context, output: output.set_value(self._to_point_cloud(context, "C")),
            prerequisites_of_calc=prerequisites)
        self.DeclareAbstractOutputPort(
            "point_cloud_W", lambda: AbstractValue.Make(PointCloud(0, fields)),
            lambda context, output: output.set_value(self._to_point_cloud(context, "W")),
            prerequisites_of_calc=prerequisites)
        self.DeclareAbstractOutputPort(
            "X_W_Centroid", lambda: AbstractValue.Make(RigidTransform()),
            lambda context, output: output.set_value(
                RigidTransform(self._cache.Eval(context).X_W_Centroid)),
            prerequisites_of_calc=prerequisites)
        self.DeclareAbstractOutputPort(
            "status", lambda: AbstractValue.Make(""),
            lambda context, output: output.set_value(self._cache.Eval(context).status),
            prerequisites_of_calc=prerequisites)

    def _camera_pose(self, context) -> np.ndarray | None:
        if self._pose_port.HasValue(context):
            return as_pose(self._pose_port.Eval(context)) @ self._X_BC
        return self._fixed_X_WC

    def _calc_segmented(self, context, value) -> None:
        X_WC = self._camera_pose(context)
        if X_WC is None:
            value.set_value(SegmentedCloud.empty(
                "no camera pose: connect ObjectCloud's 'camera_pose' input or give X_WC at construction"))
            return
        if not self._depth_port.HasValue(context):
            value.set_value(SegmentedCloud.empty("no depth image: connect ObjectCloud's 'depth_image' input", X_WC))
            return
        depth = self._depth_port.Eval(context).data
        labels = self._label_port.Eval(context).data if self._label_port.HasValue(context) else None
        value.set_value(segment_object_cloud(
            depth, self._intrinsics, X_WC, self._config, labels=labels,
            target_label=self._target_label if labels is not None else None, seed=self._seed))

    def _calc_object_cloud(self, context, output) -> None:
        output.set_value(self._cache.Eval(context))

    def _to_point_cloud(self, context, frame: str) -> PointCloud:
        cloud = self._cache.Eval(context)
        points = cloud.points_C if frame == "C" else cloud.points_W
        normals = cloud.normals_C if frame == "C" else cloud.normals_W
        result = PointCloud(len(points), Fields(BaseField.kXYZs | BaseField.kNormals))
        result.mutable_xyzs()[:] = points.T
        result.mutable_normals()[:] = normals.T
        return result

    @staticmethod
    def AddToBuilder(*, builder, camera_config, station=None, camera_name: str | None = None,
                     config: PerceptionConfig | None = None, target_label: int | None = None, seed: int = 0,
                     use_labels: bool = True, name: str = "object_cloud") -> "ObjectCloud":
        """Adds an ObjectCloud for a scenario camera and, with ``station``, connects its images and pose.

        Args:
            builder: the DiagramBuilder.
            camera_config: the camera's pydrake CameraConfig (its depth intrinsics and X_BD are used).
            station: the `dexdrake.station.Station` whose diagram exports ``<camera>.depth_image``,
                ``<camera>.label_image`` and ``<camera>.X_WC``; None leaves the inputs unconnected (then the camera pose is
                fixed: the config's X_PB when its base frame is the world).
            camera_name: the port prefix; default ``camera_config.name``.
            target_label: the target's render label (its plant body index); None clusters instead.
            use_labels: connect the label image when the station exports one.
        """
        camera_name = camera_name or camera_config.name
        _, depth_camera = camera_config.MakeCameras()
        core = depth_camera.core()
        intrinsics = CameraIntrinsics.from_camera_info(core.intrinsics())
        X_BC = core.sensor_pose_in_camera_body()
        fixed_X_WC = None
        base = camera_config.X_PB.base_frame
        if base in (None, "", "world") and camera_config.X_PB.IsDeterministic():
            fixed_X_WC = camera_config.X_PB.GetDeterministicValue() @ X_BC
        system = builder.AddNamedSystem(name, ObjectCloud(
            intrinsics, X_WC=fixed_X_WC, X_BC=X_BC, config=config, target_label=target_label, seed=seed))
        if station is not None:
            diagram = station.diagram
            builder.Connect(diagram.GetOutputPort(f"{camera_name}.depth_image"), system.GetInputPort("depth_image"))
            if diagram.HasOutputPort(f"{camera_name}.X_WC"):
                builder.Connect(diagram.GetOutputPort(f"{camera_name}.X_WC"), system.GetInputPort("camera_pose"))
            if use_labels and target_label is not None and diagram.HasOutputPort(f"{camera_name}.label_image"):
                builder.Connect(diagram.GetOutputPort(f"{camera_name}.label_image"), system.GetInputPort("label_image"))
        return system


def target_render_label(station) -> int | None:
    """The render label of the station's grasp target (its plant body index), or None without a target.

    ``station``: the `dexdrake.station.Station` from MakeStation.
    """
    target = station.target
    if target is None:
        return None
    plant = station.plant
    return int(plant.GetBodyByName(target.body_name, plant.GetModelInstanceByName(target.model_name)).index())
