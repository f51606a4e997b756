"""A toy conditional grasp distribution for testing the learning code without the simulator.

"Objects" are boxes of random extents resting on a table. A view is a camera around the box (random
azimuth and elevation, looking at the box centre); the partial cloud is the part of the box surface
that faces the camera, and its BPS (in the centroid frame, camera axes) is the condition. Ground-truth
(lifted) grasps sit on the box's top and side faces (never the bottom): the grasp frame G is outside
the face, its origin `palm_offset` (m) along the outward normal n, approach +x_G = -n, +y_G along the
face's longer side, and the finger closure depends on the box extent between the fingers (along z_G).
Executed failures are grasps too far from the face (`dropped`), badly tilted (`slipped`) or inside the
box (`collision`).

Everything is returned as `dexdrake.learning.dataset.ObjectRecord`, so the toy data goes through the
same dataset writer, reader and training sets as the simulated data. Frames: O = box centre, z up;
camera frame axes as in Drake (x right, y down, z forward); C = centroid frame.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from dexdrake.learning import bps as bps_module
from dexdrake.learning.dataset import ObjectRecord

# Outward normals of the box faces in O, by name; grasps never use the bottom face (-z).
FACES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}
ALL_NORMALS = np.array(list(FACES.values()), dtype=np.float64)


@dc.dataclass(frozen=True)
class ToyConfig:
    """The toy distribution's parameters (metres, radians)."""

    # Box extents are drawn uniformly per axis in this range.
    size_range: tuple[float, float] = (0.04, 0.10)
    # Camera azimuth range around the box's z axis, and elevation above the table plane.
    azimuth_range: tuple[float, float] = (0.0, 2.0 * np.pi)
    elevation_range: tuple[float, float] = (0.35, 1.0)
    # Camera distance from the box centre.
    camera_distance: float = 0.6
    # Surface points of the partial cloud (spread over the visible faces by area).
    cloud_points: int = 300
    # Number of BPS basis points (the paper: 4096); the basis is bps.basis_of_size(bps_dim).
    bps_dim: int = 512
    # Faces that carry lifted grasps (names of FACES; the bottom "-z" rests on the table).
    grasp_faces: tuple[str, ...] = ("+x", "-x", "+y", "-y", "+z")
    # Lifted grasps per graspable face, and their palm distance from the face (+- jitter).
    grasps_per_face: int = 6
    palm_offset: float = 0.05
    palm_offset_jitter: float = 0.005
    # Fraction of the face half-extents over which the palm centre is spread.
    face_spread: float = 0.5
    # Executed failures per object.
    failures_per_object: int = 20


def _joints_for_width(width: np.ndarray) -> np.ndarray:
    """(N,) box extent between the fingers (m) -> (N, 12) joints: narrower boxes close the fingers more."""
    closure = np.clip(1.0 - np.asarray(width) / 0.15, 0.0, 1.0)[:, None]
    finger = np.concatenate([0.05 + 0.9 * closure, 0.6 * closure, -0.05 - 0.5 * closure], axis=1)
    spread = np.concatenate([0.15 - 0.3 * closure, -(0.15 - 0.3 * closure), np.zeros_like(closure)], axis=1)
    return np.concatenate([finger, finger, finger, spread], axis=1)


def face_grasps(size: np.ndarray, config: ToyConfig, rng: np.random.Generator):
    """Lifted grasps on a box of extents `size` (3,): R_OG (G, 3, 3), p_OG (G, 3), joints (G, 12)."""
    half = np.asarray(size, dtype=np.float64) / 2.0
    rotations, translations, widths = [], [], []
    for face in config.grasp_faces:
        if face not in FACES or face == "-z":
            raise ValueError(f"unknown or bottom grasp face {face!r}; use some of {sorted(set(FACES) - {'-z'})}")
        normal = np.array(FACES[face], dtype=np.float64)
        axis = int(np.argmax(np.abs(normal)))
        tangent_axes = [k for k in range(3) if k != axis]
        longer = max(tangent_axes, key=lambda k: half[k])
        shorter = tangent_axes[0] if longer == tangent_axes[1] else tangent_axes[1]
        x_G = -normal
        y_G = np.eye(3)[longer]
        z_G = np.cross(x_G, y_G)
        R_OG = np.stack([x_G, y_G, z_G], axis=1)
        for _ in range(config.grasps_per_face):
            p = normal * (half[axis] + config.palm_offset + rng.uniform(-1, 1) * config.palm_offset_jitter)
            for k in tangent_axes:
                p = p + np.eye(3)[k] * rng.uniform(-1, 1) * config.face_spread * half[k]
            rotations.append(R_OG)
            translations.append(p)
            widths.append(2.0 * half[shorter])
    rotations = np.array(rotations)
    return rotations, np.array(translations), _joints_for_width(np.array(widths))


def _random_rotations(count: int, rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=(count, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


def failure_grasps(size, R_pos, p_pos, joints_pos, count: int, rng: np.random.Generator):
    """`count` executed failures derived from the lifted grasps: (R, p, joints, outcome names)."""
    half = np.asarray(size) / 2.0
    pick = rng.integers(0, len(p_pos), count)
    kind = rng.integers(0, 3, count)
    R, p, joints = R_pos[pick].copy(), p_pos[pick].copy(), joints_pos[pick].copy()
    outcomes = np.empty(count, dtype=object)
    approach = R[:, :, 0]  # +x_G in O, points into the box
    # dropped: palm 6-12 cm further out along the approach axis
    far = kind == 0
    p[far] -= approach[far] * rng.uniform(0.06, 0.12, (far.sum(), 1))
    outcomes[far] = "dropped"
    # slipped: a random orientation
    tilted = kind == 1
    R[tilted] = _random_rotations(int(tilted.sum()), rng)
    outcomes[tilted] = "slipped"
    # collision: palm inside the box
    inside = kind == 2
    p[inside] = rng.uniform(-1, 1, (inside.sum(), 3)) * half
    outcomes[inside] = "collision"
    return R, p, joints, outcomes


def _look_at(p_OCamera: np.ndarray) -> np.ndarray:
    """Camera orientation R_OCamera looking at the origin of O (z forward, x right, y down)."""
    z = -p_OCamera / np.linalg.norm(p_OCamera)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def visible_cloud(size, p_OCamera: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 3) points in O on the box faces that face the camera (area-weighted)."""
    half = np.asarray(size) / 2.0
    faces, areas = [], []
    for normal in ALL_NORMALS:
        axis = int(np.argmax(np.abs(normal)))
        centre = normal * half[axis]
        if np.dot(normal, p_OCamera - centre) > 1e-9:
            tangent = [k for k in range(3) if k != axis]
            faces.append((centre, tangent))
            areas.append(4.0 * half[tangent[0]] * half[tangent[1]])
    areas = np.array(areas) / np.sum(areas)
    which = rng.choice(len(faces), size=count, p=areas)
    points = np.empty((count, 3))
    for index, (centre, tangent) in enumerate(faces):
        rows = which == index
        value = np.tile(centre, (rows.sum(), 1))
        for k in tangent:
            value[:, k] = rng.uniform(-half[k], half[k], rows.sum())
        points[rows] = value
    return points


def make_toy_object(name: str, num_views: int, rng: np.random.Generator, config: ToyConfig = ToyConfig(),
                    split: str = "train", basis: np.ndarray | None = None) -> ObjectRecord:
    """One random box with its lifted grasps, executed failures and `num_views` partial views."""
    size = rng.uniform(*config.size_range, 3)
    R_pos, p_pos, joints_pos = face_grasps(size, config, rng)
    R_fail, p_fail, joints_fail, outcomes_fail = failure_grasps(size, R_pos, p_pos, joints_pos, config.failures_per_object, rng)
    basis = bps_module.basis_of_size(config.bps_dim) if basis is None else basis
    bps_rows, X_CO_rows, X_WCamera_rows = [], [], []
    for _ in range(num_views):
        azimuth = rng.uniform(*config.azimuth_range)
        elevation = rng.uniform(*config.elevation_range)
        p_OCamera = config.camera_distance * np.array(
            [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
        )
        R_OCamera = _look_at(p_OCamera)
        points_O = visible_cloud(size, p_OCamera, config.cloud_points, rng)
        points_Camera = (points_O - p_OCamera) @ R_OCamera  # R_CameraO = R_OCameraᵀ
        centroid = points_Camera.mean(axis=0)
        points_C = points_Camera - centroid
        X_CO = np.eye(4)
        X_CO[:3, :3] = R_OCamera.T
        X_CO[:3, 3] = -R_OCamera.T @ p_OCamera - centroid
        X_WCamera = np.eye(4)  # world = object frame shifted up to the table: W has O's axes
        X_WCamera[:3, :3] = R_OCamera
        X_WCamera[:3, 3] = p_OCamera + np.array([0.0, 0.0, size[2] / 2.0])
        bps_rows.append(bps_module.encode(points_C, basis))
        X_CO_rows.append(X_CO)
        X_WCamera_rows.append(X_WCamera)
    return ObjectRecord(
        name=name,
        split=split,
        grasp_rotations=np.concatenate([R_pos, R_fail]),
        grasp_translations=np.concatenate([p_pos, p_fail]),
        grasp_joints=np.concatenate([joints_pos, joints_fail]),
        grasp_outcomes=np.concatenate([np.array(["lifted"] * len(p_pos), dtype=object), outcomes_fail]),
        view_bps=np.array(bps_rows, dtype=np.float32),
        view_X_CO=np.array(X_CO_rows),
        view_X_WCamera=np.array(X_WCamera_rows),
    )


def make_toy_objects(count: int, num_views: int = 8, seed: int = 0, config: ToyConfig = ToyConfig(),
                     split: str = "train", prefix: str = "box") -> list[ObjectRecord]:
    """`count` toy boxes named f"{prefix}_{i:03d}", `num_views` views each, all drawn from `seed`."""
    rng = np.random.default_rng(seed)
    basis = bps_module.basis_of_size(config.bps_dim)
    return [make_toy_object(f"{prefix}_{i:03d}", num_views, rng, config, split, basis) for i in range(count)]
