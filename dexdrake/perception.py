"""Perception: a depth image -> the target object's segmented point cloud, its centroid frame and normals.

The pipeline (`segment_object_cloud`), all in numpy plus open3d for RANSAC, DBSCAN and normals:

1. back-project the depth image (metres) with the pinhole intrinsics into the camera frame C
   (Drake's camera convention: +x right, +y down, +z forward; pixel (u, v) centres at integer indices,
   the principal point (cx, cy) as Drake's ``CameraInfo`` gives it); pixels with depth 0 (too close),
   +inf (too far) or NaN are dropped;
2. express the points in the world frame W (``X_WC``) and keep those inside the workspace box (a
   world-frame axis-aligned box, metres);
3. remove the table: RANSAC plane fit (open3d ``segment_plane``) on a voxel-downsampled copy, accepted
   only when the plane is nearly horizontal; every point within ``table_distance`` of the plane or
   below it is removed; the plane's height at the workspace centre becomes ``table_height`` (W z, m);
4. pick the target: with a label image and the target's label, the points of that label; otherwise
   DBSCAN clusters and the one whose centroid is nearest (horizontally) to the workspace centre;
5. estimate normals (open3d, oriented toward the camera: a single view only sees surfaces facing it,
   so these are outward normals), and the centroid frame (as DexGANGrasp's released code): origin at the cloud's centroid,
   axes of the camera frame, ``X_W_Centroid = X_WC · X_C_Centroid``.

A scene where nothing is left after a step gives a `SegmentedCloud` with empty arrays and a ``status``
that says which step left nothing and what to check; it never raises for an empty scene.

Frames: C the depth camera's optical frame, W the world, Centroid the centroid frame. Poses are 4x4
numpy arrays (X_AB: frame B in frame A); point arrays are (N, 3), metres.
"""

# No `from __future__ import annotations`: Drake's yaml_load_typed reads PerceptionConfig's field types (a scenario field).

import dataclasses as dc
import typing

import numpy as np

from dexdrake.errors import DexdrakeError

STATUS_OK = "ok"

# Drake's reserved render labels (RenderLabel): pixels with these values belong to no body.
RESERVED_LABELS = (32766, 32765, 32764, 32763)  # kEmpty, kDoNotRender, kDontCare, kUnspecified


@dc.dataclass
class PerceptionConfig:
    """Numbers of the segmentation pipeline (metres unless said otherwise)."""

    # Workspace box in the world frame: lower and upper corners [x, y, z] (m). Include the table top.
    workspace_lower: list[float] = dc.field(default_factory=lambda: [0.20, -0.40, -0.03])
    workspace_upper: list[float] = dc.field(default_factory=lambda: [0.90, 0.40, 0.40])
    # Voxel size (m) of the downsampled copy used for the RANSAC plane fit and clustering.
    voxel_size: float = 0.004
    # RANSAC inlier distance (m) to the table plane; points within table_distance of it are removed.
    ransac_distance: float = 0.004
    table_distance: float = 0.008
    # RANSAC iterations (open3d segment_plane).
    ransac_iterations: int = 200
    # The table plane's normal must be within this angle (deg) of world +z to be accepted.
    max_table_tilt_deg: float = 15.0
    # A plane is a table only if it holds at least this fraction of the cropped points.
    min_table_fraction: float = 0.2
    # DBSCAN neighbourhood radius (m) and minimum neighbours for the cluster fallback.
    cluster_eps: float = 0.012
    cluster_min_points: int = 10
    # A target cloud with fewer points than this is reported as empty (too small to grasp).
    min_object_points: int = 50
    # At most this many object points are kept (uniform random subset, seeded); 0 keeps all.
    max_object_points: int = 4096
    # Normal estimation: neighbourhood radius (m) and maximum neighbours.
    normal_radius: float = 0.012
    normal_max_neighbours: int = 30

    def validate(self) -> None:
        lower, upper = np.asarray(self.workspace_lower, float), np.asarray(self.workspace_upper, float)
        if lower.shape != (3,) or upper.shape != (3,):
            raise DexdrakeError("perception: workspace_lower and workspace_upper must be [x, y, z] lists (m)")
        if np.any(lower >= upper):
            raise DexdrakeError(
                f"perception: workspace_lower {lower.tolist()} must be below workspace_upper {upper.tolist()} "
                "on every axis"
            )
        for name in ("voxel_size", "ransac_distance", "table_distance", "cluster_eps", "normal_radius"):
            if not getattr(self, name) > 0:
                raise DexdrakeError(f"perception: {name} must be > 0 (metres), got {getattr(self, name)}")

    @property
    def workspace_centre(self) -> np.ndarray:
        return 0.5 * (np.asarray(self.workspace_lower, float) + np.asarray(self.workspace_upper, float))


@dc.dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a depth camera (pixels), as Drake's CameraInfo gives them."""

    width: int
    height: int
    focal_x: float
    focal_y: float
    center_x: float
    center_y: float

    @classmethod
    def from_camera_info(cls, info) -> "CameraIntrinsics":
        """From a pydrake.systems.sensors.CameraInfo."""
        return cls(info.width(), info.height(), info.focal_x(), info.focal_y(), info.center_x(), info.center_y())


@dc.dataclass(frozen=True, eq=False)
class SegmentedCloud:
    """The target object's cloud from one depth image (frozen; arrays are read-only).

    ``points_C`` / ``points_W`` (N, 3): the object points in the camera frame C and the world frame W (m);
    ``normals_W`` (N, 3) unit outward normals in W (``normals_C`` the same in C); ``X_WC`` (4, 4) the
    camera pose; ``X_W_Centroid`` (4, 4) the centroid frame (origin at the cloud centroid, camera axes);
    ``table_height`` the table plane's world z (m) at the workspace centre, or None when no table was
    found; ``status`` "ok", or a one-line reason why the cloud is empty; ``num_scene_points`` the
    valid depth pixels, ``num_cropped_points`` those inside the workspace box; ``table_plane`` the
    RANSAC `TablePlane` (W) or None, ``depth_image`` (H, W) the depth image (m) the cloud came from and
    ``intrinsics`` its camera's `CameraIntrinsics` (for the scene check's occlusion test), or None.
    """

    points_C: np.ndarray
    points_W: np.ndarray
    normals_C: np.ndarray
    normals_W: np.ndarray
    X_WC: np.ndarray
    X_W_Centroid: np.ndarray
    table_height: typing.Optional[float]
    status: str
    num_scene_points: int = 0
    num_cropped_points: int = 0
    table_plane: typing.Optional["TablePlane"] = None
    depth_image: typing.Optional[np.ndarray] = None
    intrinsics: typing.Optional[CameraIntrinsics] = None

    def __post_init__(self):
        for field in ("points_C", "points_W", "normals_C", "normals_W", "X_WC", "X_W_Centroid"):
            value = np.array(getattr(self, field), dtype=np.float64)
            value.setflags(write=False)
            object.__setattr__(self, field, value)

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK

    def __len__(self) -> int:
        return self.points_W.shape[0]

    @property
    def X_C_Centroid(self) -> np.ndarray:
        return np.linalg.inv(self.X_WC) @ self.X_W_Centroid

    @property
    def points_Centroid(self) -> np.ndarray:
        """(N, 3) the points in the centroid frame (what the BPS encodes)."""
        return self.points_C - self.X_C_Centroid[:3, 3]

    @classmethod
    def empty(cls, status: str, X_WC=None, table_height=None, num_scene_points: int = 0,
              num_cropped_points: int = 0, table_plane=None) -> "SegmentedCloud":
        X_WC = np.eye(4) if X_WC is None else np.asarray(X_WC, dtype=np.float64)
        zeros = np.zeros((0, 3))
        return cls(zeros, zeros, zeros, zeros, X_WC, X_WC, table_height, status, num_scene_points,
                   num_cropped_points, table_plane)


def as_pose(X) -> np.ndarray:
    """A 4x4 float array from a RigidTransform (anything with GetAsMatrix4) or an array."""
    if hasattr(X, "GetAsMatrix4"):
        return np.asarray(X.GetAsMatrix4(), dtype=np.float64)
    X = np.asarray(X, dtype=np.float64)
    if X.shape != (4, 4):
        raise DexdrakeError(f"a pose must be a 4x4 transform, got shape {X.shape}")
    return X


def transform_points(X_AB: np.ndarray, points_B: np.ndarray) -> np.ndarray:
    """(N, 3) points_B expressed in frame A.

    (einsum, not ``@``: a BLAS matmul with an inner size of 3 was 10x slower on the 2-core machines.)
    """
    return np.einsum("ij,nj->ni", X_AB[:3, :3], points_B) + X_AB[:3, 3]


def depth_to_points_C(depth, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a depth image (H, W) or (H, W, 1), metres, into the camera frame C.

    Returns (points_C (M, 3), pixel_index (M,)): the valid pixels only (finite, > 0), with their flat
    indices v · W + u into the image (to look up labels).
    """
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim == 3:
        depth = depth[..., 0]
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise DexdrakeError(
            f"depth image is {depth.shape[1]}x{depth.shape[0]} but the camera intrinsics are "
            f"{intrinsics.width}x{intrinsics.height}; use the intrinsics of the camera that rendered it"
        )
    flat = depth.reshape(-1)
    valid = np.flatnonzero(np.isfinite(flat) & (flat > 0))
    z = flat[valid].astype(np.float64)
    u = (valid % intrinsics.width).astype(np.float64)
    v = (valid // intrinsics.width).astype(np.float64)
    x = (u - intrinsics.center_x) * z / intrinsics.focal_x
    y = (v - intrinsics.center_y) * z / intrinsics.focal_y
    return np.column_stack([x, y, z]), valid


def crop_to_box(points_W: np.ndarray, lower, upper) -> np.ndarray:
    """Boolean mask (N,) of the points inside the world-frame box [lower, upper]."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    return np.all((points_W >= lower) & (points_W <= upper), axis=1)


def _o3d_cloud(points: np.ndarray):
    import open3d as o3d  # noqa: PLC0415 (heavy)

    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))


@dc.dataclass(frozen=True)
class TablePlane:
    """The table plane in W: unit normal (3,) pointing up and offset d with normal · p + d = 0."""

    normal: np.ndarray
    offset: float

    def signed_distance(self, points_W: np.ndarray) -> np.ndarray:
        return np.einsum("nj,j->n", points_W, self.normal) + self.offset

    def height_at(self, x: float, y: float) -> float:
        """World z of the plane above (x, y)."""
        n = self.normal
        return float(-(self.offset + n[0] * x + n[1] * y) / n[2])


def fit_table_plane(points_W: np.ndarray, config: PerceptionConfig, seed: int = 0) -> TablePlane | None:
    """RANSAC plane (open3d segment_plane) of a nearly horizontal table, or None when there is none."""
    if len(points_W) < 3:
        return None
    import open3d as o3d  # noqa: PLC0415

    o3d.utility.random.seed(int(seed))
    cloud = _o3d_cloud(points_W).voxel_down_sample(config.voxel_size)
    count = len(cloud.points)
    if count < 3:
        return None
    model, inliers = cloud.segment_plane(
        distance_threshold=config.ransac_distance, ransac_n=3, num_iterations=config.ransac_iterations
    )
    normal = np.asarray(model[:3], dtype=np.float64)
    norm = np.linalg.norm(normal)
    if norm < 1e-9:
        return None
    normal, offset = normal / norm, float(model[3]) / norm
    if normal[2] < 0:
        normal, offset = -normal, -offset
    if normal[2] < np.cos(np.radians(config.max_table_tilt_deg)):
        return None
    if len(inliers) < config.min_table_fraction * count:
        return None
    return TablePlane(normal, offset)


def cluster_labels(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """DBSCAN (open3d) cluster index per point (N,), -1 for noise."""
    if len(points) == 0:
        return np.zeros(0, dtype=int)
    return np.asarray(_o3d_cloud(points).cluster_dbscan(eps=eps, min_points=min_points), dtype=int)


def estimate_normals_toward(points: np.ndarray, viewpoint: np.ndarray, radius: float, max_neighbours: int) -> np.ndarray:
    """Unit normals (N, 3) of a cloud, each flipped to face `viewpoint` (same frame as the points)."""
    import open3d as o3d  # noqa: PLC0415

    cloud = _o3d_cloud(points)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_neighbours))
    normals = np.asarray(cloud.normals, dtype=np.float64).copy()
    if normals.shape != points.shape:  # open3d gives none for < 3 points
        normals = np.tile(np.asarray(viewpoint, float) - points.mean(axis=0), (len(points), 1))
    away = np.einsum("ij,ij->i", normals, np.asarray(viewpoint, float) - points) < 0
    normals[away] *= -1
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def segment_object_cloud(depth, intrinsics: CameraIntrinsics, X_WC, config: PerceptionConfig | None = None,
                         labels=None, target_label: int | None = None, seed: int = 0) -> SegmentedCloud:
    """The target object's cloud from one depth image (module docstring: the steps).

    Args:
        depth: (H, W[, 1]) depth image in metres (Drake ImageDepth32F ``.data``).
        intrinsics: the depth camera's intrinsics.
        X_WC: the depth camera's optical frame in the world (4x4 or RigidTransform).
        config: segmentation numbers; default `PerceptionConfig()`.
        labels: optional (H, W[, 1]) label image (Drake ImageLabel16I ``.data``).
        target_label: the target's render label (with Drake's MultibodyPlant: its body index); used
            only together with ``labels``. Otherwise the cluster nearest the workspace centre is taken.
        seed: seeds RANSAC and the point subsampling.
    """
    config = config or PerceptionConfig()
    config.validate()
    X_WC = as_pose(X_WC)
    points_C, pixels = depth_to_points_C(depth, intrinsics)
    num_scene = len(points_C)
    if num_scene == 0:
        return SegmentedCloud.empty(
            "empty depth image: no pixel has a valid depth; check that the camera sees the table "
            "(its pose, z_near / z_far)", X_WC)
    points_W = transform_points(X_WC, points_C)
    inside = crop_to_box(points_W, config.workspace_lower, config.workspace_upper)
    points_C, points_W, pixels = points_C[inside], points_W[inside], pixels[inside]
    num_cropped = len(points_W)
    if num_cropped == 0:
        return SegmentedCloud.empty(
            f"no depth points inside the workspace box {config.workspace_lower}..{config.workspace_upper} (m, "
            "world); check the camera pose and the workspace box", X_WC, num_scene_points=num_scene)

    plane = fit_table_plane(points_W, config, seed)
    table_height = None
    if plane is not None:
        centre = config.workspace_centre
        table_height = plane.height_at(centre[0], centre[1])
        above = plane.signed_distance(points_W) > config.table_distance
        points_C, points_W, pixels = points_C[above], points_W[above], pixels[above]

    def empty(status):
        return SegmentedCloud.empty(status, X_WC, table_height, num_scene, num_cropped, plane)

    if len(points_W) == 0:
        return empty("no object: every point in the workspace box lies on the table plane; "
                     "check that an object is in the workspace and in the camera's view")
    if labels is not None and target_label is not None:
        label_values = np.asarray(labels).reshape(-1)
        if label_values.size != intrinsics.width * intrinsics.height:
            raise DexdrakeError("the label image and the depth image have different sizes; use one camera's images")
        keep = label_values[pixels] == int(target_label)
        points_C, points_W = points_C[keep], points_W[keep]
        if len(points_W) == 0:
            return empty(f"no object: no point above the table has the target's label {int(target_label)}; "
                         "the target is hidden or outside the workspace box")
    else:
        cluster = cluster_labels(points_W, config.cluster_eps, config.cluster_min_points)
        ids = np.unique(cluster[cluster >= 0])
        if len(ids) == 0:
            return empty(f"no object: the {len(points_W)} points above the table form no cluster "
                         f"(DBSCAN eps {config.cluster_eps} m, min {config.cluster_min_points} points)")
        centre_xy = config.workspace_centre[:2]
        distances = [np.linalg.norm(points_W[cluster == i, :2].mean(axis=0) - centre_xy) for i in ids]
        keep = cluster == ids[int(np.argmin(distances))]
        points_C, points_W = points_C[keep], points_W[keep]
    if len(points_W) < config.min_object_points:
        return empty(f"object cloud too small: {len(points_W)} points (at least {config.min_object_points} "
                     "needed); move the camera closer or enlarge the workspace box")
    if config.max_object_points and len(points_W) > config.max_object_points:
        rng = np.random.default_rng(seed)
        subset = np.sort(rng.choice(len(points_W), size=config.max_object_points, replace=False))
        points_C, points_W = points_C[subset], points_W[subset]

    normals_C = estimate_normals_toward(points_C, np.zeros(3), config.normal_radius, config.normal_max_neighbours)
    normals_W = np.einsum("ij,nj->ni", X_WC[:3, :3], normals_C)
    X_C_Centroid = np.eye(4)
    X_C_Centroid[:3, 3] = points_C.mean(axis=0)
    depth_image = np.asarray(depth, dtype=np.float32)
    depth_image = depth_image[..., 0] if depth_image.ndim == 3 else depth_image
    return SegmentedCloud(points_C, points_W, normals_C, normals_W, X_WC, X_WC @ X_C_Centroid, table_height,
                          STATUS_OK, num_scene, num_cropped, plane, depth_image, intrinsics)
