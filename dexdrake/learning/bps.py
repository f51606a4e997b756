"""Basis Point Set (BPS) encoding of a segmented object point cloud, exactly as DexGANGrasp used it.

Tensor contract (metres):

    make_basis()      -> basis (4096, 3) float64, points uniform in the 0.2 m ball, seed 13
    basis_of_size(n)  -> the basis of a network with n BPS features (the paper's for 4096), read-only
    centroid_frame    points_C (P, 3) camera frame C -> (points_Centroid (P, 3), X_C_Centroid (4, 4))
    encode            points (P, 3) in the centroid frame -> features (4096,) float32
    encode_batch      list of B clouds (P_b, 3), each in its centroid frame -> features (B, 4096) float32

The feature of basis point k is the Euclidean distance from it to the nearest cloud point. The only
normalisation is subtracting the cloud's centroid (no scaling), and the centroid frame keeps the
camera's axes: its origin is the centroid of the segmented cloud. Grasps are predicted in that frame.

Bad clouds raise `PointCloudError` (a `DexdrakeError`): empty, wrong shape, NaN/inf, fewer than
`MIN_POINTS` points, or most points outside the basis ball (for example a cloud in millimetres, or one
that was not centred). Milder problems (some points outside the ball, a sparse cloud, an off-centre
cloud) give a `PointCloudWarning`.
"""

from __future__ import annotations

import functools
import warnings

import numpy as np
from scipy.spatial import cKDTree

from dexdrake.errors import DexdrakeError

NUM_BASIS_POINTS = 4096
BASIS_RADIUS = 0.2  # metres
BASIS_SEED = 13
# Fewer points than this cannot describe a shape: error. Points closer than DISTINCT_RESOLUTION (m) count
# as one, so one point repeated 2000 times is still one point.
MIN_POINTS = 50
DISTINCT_RESOLUTION = 1e-4
# Fewer points than this still work but the BPS gets coarse: warning.
FEW_POINTS = 200
# More than this fraction of points outside the basis ball: error; more than OUTSIDE_WARN: warning.
OUTSIDE_ERROR = 0.5
OUTSIDE_WARN = 0.05
# A centred cloud's centroid is at the origin; farther than this (metres) means it was not centred.
OFF_CENTRE_WARN = 0.02


class PointCloudError(DexdrakeError):
    """A point cloud that cannot be encoded (empty, NaN, too few points, outside the BPS ball)."""


class PointCloudWarning(UserWarning):
    """A point cloud that can be encoded but probably not as intended."""


def make_basis(n_points: int = NUM_BASIS_POINTS, radius: float = BASIS_RADIUS, seed: int = BASIS_SEED) -> np.ndarray:
    """(n_points, 3) basis points uniform in the ball of `radius` metres; the defaults give the paper's basis.

    Same recipe and random stream as ``np.random.seed(13)`` then normal directions and uniform radii
    (DexGANGrasp's released code), but through a private ``RandomState`` so the global numpy state is not touched.
    """
    random_state = np.random.RandomState(seed)
    directions = random_state.normal(size=[n_points, 3])
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radii = random_state.uniform(size=[n_points, 1])
    return radius * directions * radii ** (1.0 / 3.0)


@functools.lru_cache(maxsize=1)
def default_basis() -> np.ndarray:
    """The paper's basis, computed once (read-only array)."""
    basis = make_basis()
    basis.setflags(write=False)
    return basis


@functools.lru_cache(maxsize=8)
def basis_of_size(n_points: int) -> np.ndarray:
    """The basis a network with ``n_points`` BPS features was trained on (read-only, computed once): the
    paper's `default_basis` for 4096, else ``make_basis(n_points)`` (same radius and seed). Every encoder
    of a checkpoint's cloud (inference, evaluation, the Drake systems) takes its basis from here."""
    if int(n_points) == NUM_BASIS_POINTS:
        return default_basis()
    basis = make_basis(int(n_points))
    basis.setflags(write=False)
    return basis


def _as_cloud(points, what: str = "point cloud") -> np.ndarray:
    """(P, 3) float64 array, or PointCloudError naming the problem."""
    try:
        cloud = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise PointCloudError(f"{what} is not a numeric array ({error}); pass a (P, 3) array in metres") from None
    if cloud.ndim != 2 or cloud.shape[1] != 3:
        raise PointCloudError(f"{what} has shape {cloud.shape}; expected (P, 3) xyz points in metres")
    if cloud.shape[0] == 0:
        raise PointCloudError(f"{what} is empty; check the segmentation (no object points were found)")
    bad = ~np.isfinite(cloud).all(axis=1)
    if bad.any():
        raise PointCloudError(
            f"{what} has {int(bad.sum())} of {cloud.shape[0]} points with NaN or inf; remove them first, "
            "e.g. points[np.isfinite(points).all(axis=1)]"
        )
    if cloud.shape[0] < MIN_POINTS:
        raise PointCloudError(
            f"{what} has only {cloud.shape[0]} points (at least {MIN_POINTS} needed); "
            "move the camera closer or check the segmentation"
        )
    distinct = _distinct_points(cloud)
    if distinct < MIN_POINTS:
        raise PointCloudError(
            f"{what} has {cloud.shape[0]} points but only {distinct} distinct ones (at least {MIN_POINTS} needed); "
            "check the segmentation or the file"
        )
    if cloud.shape[0] < FEW_POINTS:
        warnings.warn(
            f"{what} has only {cloud.shape[0]} points (fewer than {FEW_POINTS}); grasps may be poor",
            PointCloudWarning,
            stacklevel=3,
        )
    return cloud


def _distinct_points(cloud: np.ndarray) -> int:
    """The number of distinct points (at DISTINCT_RESOLUTION), or a lower bound >= MIN_POINTS.

    A strided sample of 256 points answers for almost every real cloud in ~50 us; only clouds whose sample
    repeats points are counted in full.
    """
    step = max(1, cloud.shape[0] // 256)
    sample = np.unique(np.round(cloud[::step] / DISTINCT_RESOLUTION), axis=0).shape[0]
    if sample >= MIN_POINTS:
        return sample
    return int(np.unique(np.round(cloud / DISTINCT_RESOLUTION), axis=0).shape[0])


def check_centred(cloud: np.ndarray, radius: float = BASIS_RADIUS, what: str = "point cloud") -> None:
    """Error when most points lie outside the basis ball, warnings when some do or the centroid is off."""
    distances = np.linalg.norm(cloud, axis=1)
    outside = float(np.mean(distances > radius))
    if outside > OUTSIDE_ERROR:
        raise PointCloudError(
            f"{outside:.0%} of the {what}'s points are farther than {radius:.3g} m from the origin "
            f"(max {distances.max():.3g}); the BPS needs a cloud in metres, centred on its centroid "
            "(use bps.centroid_frame) and smaller than the basis ball"
        )
    if outside > OUTSIDE_WARN:
        warnings.warn(
            f"{outside:.0%} of the {what}'s points lie outside the {radius} m BPS ball; the object may be "
            "too large or the cloud may contain background points",
            PointCloudWarning,
            stacklevel=3,
        )
    centroid_offset = float(np.linalg.norm(cloud.mean(axis=0)))
    if centroid_offset > OFF_CENTRE_WARN:
        warnings.warn(
            f"the {what}'s centroid is {centroid_offset:.3f} m from the origin; encode expects a cloud in its "
            "centroid frame (use bps.centroid_frame)",
            PointCloudWarning,
            stacklevel=3,
        )


def centroid_frame(points_C) -> tuple[np.ndarray, np.ndarray]:
    """Express a cloud in its centroid frame.

    points_C: (P, 3) points in the camera frame C (metres). Returns ``(points_Centroid (P, 3),
    X_C_Centroid (4, 4))``: the centroid frame has the camera's axes and its origin at the cloud's
    centroid, so ``points_Centroid = points_C - p_C_Centroid``. Raises PointCloudError for empty, NaN or
    tiny clouds.
    """
    cloud = _as_cloud(points_C)
    p_C_Centroid = cloud.mean(axis=0)
    X_C_Centroid = np.eye(4)
    X_C_Centroid[:3, 3] = p_C_Centroid
    return cloud - p_C_Centroid, X_C_Centroid


@functools.lru_cache(maxsize=1)
def _open3d_core():
    try:
        import open3d.core as o3c  # noqa: PLC0415 (optional, heavy)
    except Exception:  # noqa: BLE001 - any import failure (missing libusb, ...) falls back to scipy
        return None
    return o3c


@functools.lru_cache(maxsize=4)
def _basis_tensor(basis_bytes: bytes, count: int):
    o3c = _open3d_core()
    return o3c.Tensor(np.frombuffer(basis_bytes, dtype=np.float32).reshape(count, 3).copy())


def nearest_distances(points: np.ndarray, queries: np.ndarray, backend: str = "auto") -> np.ndarray:
    """(Q,) distance from each query point to its nearest neighbour among `points`; float64 or float32.

    backend: "open3d" (its KD-tree is the fastest measured here), "scipy" (cKDTree), or "auto" (open3d when importable).
    """
    if backend not in ("auto", "open3d", "scipy"):
        raise ValueError(f"unknown nearest-neighbour backend {backend!r}; use auto, open3d or scipy")
    o3c = _open3d_core() if backend in ("auto", "open3d") else None
    if backend == "open3d" and o3c is None:
        raise DexdrakeError("open3d cannot be imported; install open3d-cpu or use backend='scipy'")
    if o3c is not None:
        queries32 = np.ascontiguousarray(queries, dtype=np.float32)
        search = o3c.nns.NearestNeighborSearch(o3c.Tensor(np.ascontiguousarray(points, dtype=np.float32)))
        search.knn_index()
        query_tensor = _basis_tensor(queries32.tobytes(), queries32.shape[0])
        _, squared = search.knn_search(query_tensor, 1)
        return np.sqrt(squared.numpy()[:, 0])

    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    return tree.query(queries, k=1)[0]


def encode(points, basis: np.ndarray | None = None, backend: str = "auto") -> np.ndarray:
    """BPS features (n_basis,) float32: distance (m) from each basis point to the nearest cloud point.

    points: (P, 3) cloud already in its centroid frame (see `centroid_frame`). basis: (n_basis, 3),
    default the paper's 4096-point basis. Raises PointCloudError for unusable clouds (module docstring).
    """
    if basis is None or basis is default_basis():
        basis, radius = default_basis(), BASIS_RADIUS
    else:
        basis = np.asarray(basis, dtype=np.float64)
        radius = max(float(np.linalg.norm(basis, axis=1).max()), 1e-9)
    cloud = _as_cloud(points)
    check_centred(cloud, radius=radius)
    return nearest_distances(cloud, basis, backend).astype(np.float32)


def encode_batch(clouds, basis: np.ndarray | None = None, backend: str = "auto") -> np.ndarray:
    """(B, n_basis) float32 features of B clouds, each (P_b, 3) in its own centroid frame."""
    clouds = list(clouds)
    if basis is not None:
        basis = np.asarray(basis, dtype=np.float64)
    count = NUM_BASIS_POINTS if basis is None else basis.shape[0]
    features = np.empty((len(clouds), count), dtype=np.float32)
    for index, cloud in enumerate(clouds):
        features[index] = encode(cloud, basis=basis, backend=backend)
    return features


def encode_cloud(points_C, basis: np.ndarray | None = None, backend: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """Centre a camera-frame cloud and encode it: -> (features (n_basis,) float32, X_C_Centroid (4, 4))."""
    points_Centroid, X_C_Centroid = centroid_frame(points_C)
    return encode(points_Centroid, basis=basis, backend=backend), X_C_Centroid
