"""Rendered partial views of an object resting on a table: depth + label images -> BPS + X_CO per view.

Frames: W world = table-top frame (z up, the table surface is z = 0), O the object frame, Camera the
camera's optical frame as Drake's RgbdSensor uses it (+z out of the lens, +x right, +y down in the
image), Centroid the view's centroid frame (as the paper defines it: the axes of Camera, origin at
the centroid of the segmented object cloud). Lengths in metres, angles in radians unless a name says ``_deg``.

A `ViewRenderer` builds the render scene once per object pose (a MultibodyPlant holding the object as
a posed body and the table top as a world visual, a SceneGraph with a headless RenderEngineVtk, one
RgbdSensor on the world frame) and then only moves the camera (`RgbdSensor.SetX_PB` on its context),
so one view costs one depth render, one label render, a back-projection and the BPS encoding.

Per view the object is segmented by its render label (the label image; the table and background have
other labels), back-projected into the camera frame, expressed in its centroid frame and encoded with
the paper's BPS (dexdrake.learning.bps). A view whose object cloud has fewer than
`ViewConfig.min_points` points (object mostly out of the image or hidden) is skipped and counted.
"""

from __future__ import annotations

import dataclasses as dc
import math
import warnings

import numpy as np
from pydrake.geometry import (
    Box,
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from dexdrake.learning import bps

# Reasons a rendered view is not kept (the keys of the `skipped` counts).
SKIP_TOO_FEW_POINTS = "too_few_points"
SKIP_BPS_REJECTED = "bps_rejected"
SKIP_REASONS = (SKIP_TOO_FEW_POINTS, SKIP_BPS_REJECTED)

RENDERER_NAME = "dexdrake_views_vtk"


@dc.dataclass
class ViewConfig:
    """Camera model and view sampling (like a RealSense D415 looking down at a table)."""

    # Image size in pixels. 640x480 is the D415's depth mode; smaller is faster and coarser.
    width: int = 640
    height: int = 480
    # Horizontal field of view (deg); the D415's depth camera has about 65 deg.
    fov_x_deg: float = 65.0
    # Valid depth range (m); nearer or farther pixels are dropped.
    depth_range: tuple[float, float] = (0.1, 3.0)
    # Camera distance (m) from the look-at point, uniform in this range.
    distance_range: tuple[float, float] = (0.5, 0.9)
    # Camera elevation above the table plane (deg), uniform in this range; azimuth is uniform in 360 deg.
    elevation_range_deg: tuple[float, float] = (25.0, 65.0)
    # The look-at point is the object's bounding-box centre plus a uniform jitter of this half-width (m)
    # per axis, so the object is not always at the image centre.
    target_jitter: float = 0.03
    # A view with fewer segmented object points than this is skipped (reason `too_few_points`).
    min_points: int = 200
    # Up to this many rendered views per requested view are tried before giving up on the rest.
    max_attempts_per_view: int = 4
    # Half-size (m) of the square table top drawn under the object (the background of every view).
    table_half_size: float = 1.0

    @property
    def fov_y(self) -> float:
        """Vertical field of view (rad) of the pinhole camera with square pixels."""
        focal = (self.width / 2.0) / math.tan(math.radians(self.fov_x_deg) / 2.0)
        return 2.0 * math.atan((self.height / 2.0) / focal)


@dc.dataclass(frozen=True)
class View:
    """One kept view. bps (D,) float32 metres; X_CO (4, 4) the object O in the centroid frame C;
    X_WCamera (4, 4) the camera (optical frame) in W; X_CameraCentroid (4, 4); num_points of the cloud."""

    bps: np.ndarray
    X_CO: np.ndarray
    X_WCamera: np.ndarray
    X_CameraCentroid: np.ndarray
    num_points: int


def look_at(p_WCamera, p_WTarget) -> np.ndarray:
    """X_WCamera (4, 4) of an optical camera at p_WCamera whose +z points at p_WTarget, image +y down
    (toward -z of W as far as possible). Raises ValueError when the camera looks straight up or down."""
    p_WCamera = np.asarray(p_WCamera, dtype=float)
    forward = np.asarray(p_WTarget, dtype=float) - p_WCamera
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-6:
        raise ValueError("the camera looks straight up or down; the image's right axis is undefined")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    X_WCamera = np.eye(4)
    X_WCamera[:3, :3] = np.column_stack([right, down, forward])
    X_WCamera[:3, 3] = p_WCamera
    return X_WCamera


def sample_camera_pose(rng: np.random.Generator, p_WTarget, config: ViewConfig) -> np.ndarray:
    """A random X_WCamera around p_WTarget: distance, elevation and azimuth uniform in the config's ranges."""
    distance = rng.uniform(*config.distance_range)
    elevation = math.radians(rng.uniform(*config.elevation_range_deg))
    azimuth = rng.uniform(0.0, 2.0 * math.pi)
    p_WTarget = np.asarray(p_WTarget, dtype=float) + rng.uniform(-config.target_jitter, config.target_jitter, 3)
    offset = distance * np.array([math.cos(elevation) * math.cos(azimuth),
                                  math.cos(elevation) * math.sin(azimuth),
                                  math.sin(elevation)])
    return look_at(p_WTarget + offset, p_WTarget)


class ViewRenderer:
    """Renders one object in one pose X_WO (4, 4) on the table from any camera pose X_WCamera.

    The diagram is built once here; `render` moves the camera and evaluates the sensor's outputs.
    """

    def __init__(self, obj, X_WO, config: ViewConfig | None = None):
        self.obj = obj
        self.config = config or ViewConfig()
        self.X_WO = np.asarray(X_WO, dtype=float).copy()
        cfg = self.config
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
        instance = obj.add_to_plant(plant)
        body_indices = plant.GetBodyIndices(instance)
        if len(body_indices) != 1:
            raise ValueError(f"object {obj.name!r} added {len(body_indices)} bodies; expected one")
        self._body = plant.get_body(body_indices[0])
        half = cfg.table_half_size
        plant.RegisterVisualGeometry(plant.world_body(), RigidTransform([0.0, 0.0, -0.02]),
                                     Box(2 * half, 2 * half, 0.04), "table_top_visual",
                                     np.array([0.55, 0.45, 0.35, 1.0]))
        plant.Finalize()
        scene_graph.AddRenderer(RENDERER_NAME, MakeRenderEngineVtk(RenderEngineVtkParams()))
        intrinsics = CameraInfo(width=cfg.width, height=cfg.height, fov_y=cfg.fov_y)
        near, far = cfg.depth_range
        core = RenderCameraCore(RENDERER_NAME, intrinsics, ClippingRange(near * 0.5, far * 1.5), RigidTransform())
        self.camera_info = intrinsics
        sensor = RgbdSensor(parent_id=scene_graph.world_frame_id(), X_PB=RigidTransform(),
                            color_camera=ColorRenderCamera(core, False),
                            depth_camera=DepthRenderCamera(core, DepthRange(near, far)))
        builder.AddSystem(sensor)
        builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
        self._diagram = builder.Build()
        self._plant, self._sensor = plant, sensor
        self._context = self._diagram.CreateDefaultContext()
        plant_context = plant.GetMyMutableContextFromRoot(self._context)
        plant.SetFreeBodyPose(plant_context, self._body, RigidTransform(self.X_WO))
        self._sensor_context = sensor.GetMyMutableContextFromRoot(self._context)
        self._RigidTransform = RigidTransform
        # MultibodyPlant labels each body's perception geometry with the body's index.
        self.object_label = int(self._body.index())
        # Pixel grids for back-projection (u right, v down).
        self._u, self._v = np.meshgrid(np.arange(cfg.width, dtype=np.float64),
                                       np.arange(cfg.height, dtype=np.float64))
        bounds = obj.surface_mesh().bounds
        p_OCenter = 0.5 * (bounds[0] + bounds[1])
        self.p_WCenter = self.X_WO[:3, :3] @ p_OCenter + self.X_WO[:3, 3]

    def render(self, X_WCamera) -> tuple[np.ndarray, np.ndarray]:
        """Depth (H, W) float32 metres (inf / 0 outside the depth range) and label (H, W) int32."""
        self._sensor.SetX_PB(self._sensor_context, self._RigidTransform(np.asarray(X_WCamera, dtype=float)))
        depth = self._sensor.depth_image_32F_output_port().Eval(self._sensor_context)
        label = self._sensor.label_image_output_port().Eval(self._sensor_context)
        return (np.array(depth.data, dtype=np.float32).reshape(self.config.height, self.config.width),
                np.array(label.data, dtype=np.int32).reshape(self.config.height, self.config.width))

    def object_cloud(self, X_WCamera) -> np.ndarray:
        """The segmented object's points (P, 3) in the camera frame (metres), from one rendered view."""
        depth, label = self.render(X_WCamera)
        near, far = self.config.depth_range
        mask = (label == self.object_label) & np.isfinite(depth) & (depth >= near) & (depth <= far)
        z = depth[mask].astype(np.float64)
        info = self.camera_info
        x = (self._u[mask] - info.center_x()) * z / info.focal_x()
        y = (self._v[mask] - info.center_y()) * z / info.focal_y()
        return np.column_stack([x, y, z])

    def view(self, X_WCamera, basis: np.ndarray | None = None) -> tuple[View | None, str | None]:
        """Render and encode one view: (View, None), or (None, skip reason) for an unusable cloud."""
        points_Camera = self.object_cloud(X_WCamera)
        if len(points_Camera) < max(self.config.min_points, bps.MIN_POINTS):
            return None, SKIP_TOO_FEW_POINTS
        points_Centroid, X_CameraCentroid = bps.centroid_frame(points_Camera)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", bps.PointCloudWarning)
                features = bps.encode(points_Centroid, basis=basis)
        except bps.PointCloudError:
            return None, SKIP_BPS_REJECTED
        X_WCamera = np.asarray(X_WCamera, dtype=float)
        X_CO = np.linalg.inv(X_CameraCentroid) @ np.linalg.inv(X_WCamera) @ self.X_WO
        return View(bps=features, X_CO=X_CO, X_WCamera=X_WCamera.copy(), X_CameraCentroid=X_CameraCentroid,
                    num_points=len(points_Camera)), None

    def sample_views(self, num_views: int, rng: np.random.Generator,
                     basis: np.ndarray | None = None) -> tuple[list[View], dict[str, int]]:
        """Up to `num_views` views from random cameras around the object; -> (views, skipped counts).

        At most ``num_views * max_attempts_per_view`` renders are tried.
        """
        views: list[View] = []
        skipped = {reason: 0 for reason in SKIP_REASONS}
        attempts = 0
        while len(views) < num_views and attempts < num_views * self.config.max_attempts_per_view:
            attempts += 1
            view, reason = self.view(sample_camera_pose(rng, self.p_WCenter, self.config), basis=basis)
            if view is None:
                skipped[reason] += 1
            else:
                views.append(view)
        return views, skipped


def object_pose_on_table(X_TO, yaw: float) -> np.ndarray:
    """X_WO (4, 4) of a stable pose X_TO turned by `yaw` (rad) about the table normal: Rz(yaw) · X_TO."""
    c, s = math.cos(yaw), math.sin(yaw)
    X_WT = np.eye(4)
    X_WT[:2, :2] = [[c, -s], [s, c]]
    return X_WT @ np.asarray(X_TO, dtype=float)
