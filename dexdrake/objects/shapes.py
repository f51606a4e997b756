"""Collision primitives posed in an object frame O: the building blocks of every object part.

A `Primitive` is one Drake shape (Box, Cylinder, Sphere, Capsule, Ellipsoid, or Convex from an .obj
file) with its pose ``X_OP`` (4x4, metres) in the object frame O. Cylinders and capsules have their axis
along +z of their own frame P, as in Drake. Each primitive knows its volume, its own centre of mass and
central inertia (per unit density), a triangle mesh in O, an approximate signed distance (for trimming
faces buried inside other primitives), its Drake shape and its SDFormat ``<geometry>`` element.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
import trimesh
from pydrake.geometry import Box, Capsule, Convex, Cylinder, Ellipsoid, Sphere

from dexdrake.errors import DexdrakeError

KINDS = ("box", "cylinder", "sphere", "capsule", "ellipsoid", "convex")

# Tessellation of round primitives for surface meshes: sections around an axis, and the latitude and
# longitude counts of spheres/ellipsoids (UV spheres, so the poles and the equator's ±x, ±y points are
# vertices and the mesh's bounding box is exact).
CIRCLE_SECTIONS = 32
SPHERE_LATITUDES = 16  # even: the equator is a ring of vertices
SPHERE_LONGITUDES = 32  # a multiple of 4: ±x and ±y are vertices


def pose(xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> np.ndarray:
    """A 4x4 homogeneous transform from a translation (m) and roll-pitch-yaw (rad), R = Rz·Ry·Rx."""
    roll, pitch, yaw = rpy
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    transform = np.eye(4)
    transform[:3, :3] = np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])
    transform[:3, 3] = xyz
    return transform


def rpy_of(rotation: np.ndarray) -> tuple[float, float, float]:
    """Roll-pitch-yaw (rad) of a rotation matrix, the inverse of `pose` (R = Rz·Ry·Rx)."""
    pitch = math.asin(-max(-1.0, min(1.0, rotation[2, 0])))
    if abs(rotation[2, 0]) < 1.0 - 1e-9:
        roll = math.atan2(rotation[2, 1], rotation[2, 2])
        yaw = math.atan2(rotation[1, 0], rotation[0, 0])
    else:  # gimbal lock: put everything in yaw
        roll = 0.0
        yaw = math.atan2(-rotation[0, 1], rotation[1, 1])
    return roll, pitch, yaw


def unit_sphere_mesh() -> trimesh.Trimesh:
    """A closed unit-sphere polyhedron whose vertices include the poles and the ±x, ±y equator points."""
    polar = np.linspace(0.0, math.pi, SPHERE_LATITUDES + 1)[1:-1]
    azimuth = np.arange(SPHERE_LONGITUDES) * (2.0 * math.pi / SPHERE_LONGITUDES)
    theta, phi = np.meshgrid(polar, azimuth, indexing="ij")
    ring = np.column_stack([(np.sin(theta) * np.cos(phi)).ravel(), (np.sin(theta) * np.sin(phi)).ravel(),
                            np.cos(theta).ravel()])
    points = np.vstack([[0.0, 0.0, 1.0], ring, [0.0, 0.0, -1.0]])
    return trimesh.convex.convex_hull(points)


@dc.dataclass(frozen=True, eq=False)
class Primitive:
    """One convex shape with pose ``X_OP`` in the object frame O.

    ``dimensions`` (metres) by kind: box (x, y, z) full extents; cylinder (radius, length); sphere
    (radius,); capsule (radius, length of the cylindrical section); ellipsoid (a, b, c) semi-axes along
    x, y, z of P; convex: unused (the shape is ``vertices_P``/``faces``, written to ``mesh_file``).
    """

    kind: str
    dimensions: tuple[float, ...]
    X_OP: np.ndarray = dc.field(default_factory=lambda: np.eye(4))
    mesh_file: str | None = None  # convex only: an .obj file holding exactly this hull (frame P)
    vertices_P: np.ndarray | None = None  # convex only: (V, 3) hull vertices in P (m)
    faces: np.ndarray | None = None  # convex only: (F, 3) triangle indices

    def __post_init__(self):
        if self.kind not in KINDS:
            raise DexdrakeError(f"unknown primitive kind {self.kind!r}; use one of {', '.join(KINDS)}")
        X_OP = np.asarray(self.X_OP, dtype=float)
        if X_OP.shape != (4, 4):
            raise DexdrakeError(f"primitive pose must be a 4x4 transform, got shape {X_OP.shape}")
        object.__setattr__(self, "X_OP", X_OP)
        object.__setattr__(self, "dimensions", tuple(float(d) for d in self.dimensions))
        if self.kind != "convex" and (not self.dimensions or min(self.dimensions) <= 0.0):
            raise DexdrakeError(f"{self.kind} dimensions must be positive, got {self.dimensions}")

    # --- geometry -------------------------------------------------------------------------------
    def volume(self) -> float:
        """Volume (m³)."""
        d = self.dimensions
        if self.kind == "box":
            return d[0] * d[1] * d[2]
        if self.kind == "cylinder":
            return math.pi * d[0] ** 2 * d[1]
        if self.kind == "sphere":
            return 4.0 / 3.0 * math.pi * d[0] ** 3
        if self.kind == "capsule":
            return math.pi * d[0] ** 2 * d[1] + 4.0 / 3.0 * math.pi * d[0] ** 3
        if self.kind == "ellipsoid":
            return 4.0 / 3.0 * math.pi * d[0] * d[1] * d[2]
        return float(self._convex_mesh_P().volume)

    def center_of_mass_O(self) -> np.ndarray:
        """Centre of mass (uniform density) in O (m), shape (3,)."""
        if self.kind == "convex":
            p_PC = np.asarray(self._convex_mesh_P().center_mass)
            return self.X_OP[:3, :3] @ p_PC + self.X_OP[:3, 3]
        return self.X_OP[:3, 3].copy()

    def central_inertia_O(self, density: float) -> np.ndarray:
        """Rotational inertia (kg·m²) about this primitive's own centre of mass, expressed in O."""
        d = self.dimensions
        mass = density * self.volume()
        if self.kind == "box":
            x, y, z = d
            inertia_P = mass / 12.0 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])
        elif self.kind == "cylinder":
            r, length = d
            transverse = mass * (3.0 * r * r + length * length) / 12.0
            inertia_P = np.diag([transverse, transverse, 0.5 * mass * r * r])
        elif self.kind == "sphere":
            inertia_P = 0.4 * mass * d[0] ** 2 * np.eye(3)
        elif self.kind == "capsule":
            r, length = d
            mass_cylinder = density * math.pi * r * r * length
            mass_hemisphere = density * 2.0 / 3.0 * math.pi * r ** 3
            axial = 0.5 * mass_cylinder * r * r + 2.0 * 0.4 * mass_hemisphere * r * r
            # A hemisphere's central transverse inertia is 83/320 m r², its COM 3r/8 from its flat face.
            transverse = (mass_cylinder * (3.0 * r * r + length * length) / 12.0
                          + 2.0 * mass_hemisphere * (83.0 / 320.0 * r * r + (length / 2 + 3.0 * r / 8) ** 2))
            inertia_P = np.diag([transverse, transverse, axial])
        elif self.kind == "ellipsoid":
            a, b, c = d
            inertia_P = mass / 5.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
        else:
            inertia_P = density * np.asarray(self._convex_mesh_P().moment_inertia)
        R_OP = self.X_OP[:3, :3]
        return R_OP @ inertia_P @ R_OP.T

    def mesh_O(self) -> trimesh.Trimesh:
        """A closed triangle mesh of the primitive in O (round shapes tessellated)."""
        d = self.dimensions
        if self.kind == "box":
            mesh = trimesh.creation.box(extents=d)
        elif self.kind == "cylinder":
            mesh = trimesh.creation.cylinder(radius=d[0], height=d[1], sections=CIRCLE_SECTIONS)
        elif self.kind == "sphere":
            mesh = unit_sphere_mesh()
            mesh.apply_scale(d[0])
        elif self.kind == "capsule":
            mesh = trimesh.creation.capsule(height=d[1], radius=d[0], count=[CIRCLE_SECTIONS, CIRCLE_SECTIONS])
        elif self.kind == "ellipsoid":
            mesh = unit_sphere_mesh()
            mesh.apply_scale(d)
        else:
            mesh = self._convex_mesh_P().copy()
        mesh.apply_transform(self.X_OP)
        return mesh

    def signed_distance_O(self, p_OQ: np.ndarray) -> np.ndarray:
        """Approximate signed distance (m, negative inside) of points (N, 3) in O to this primitive.

        Exact for boxes (outside the edges, an underestimate), spheres, cylinders and capsules;
        a scaled estimate for ellipsoids; convex hulls use their face planes.
        """
        X_PO = np.linalg.inv(self.X_OP)
        p_PQ = np.asarray(p_OQ, dtype=float) @ X_PO[:3, :3].T + X_PO[:3, 3]
        d = self.dimensions
        if self.kind == "box":
            return np.max(np.abs(p_PQ) - 0.5 * np.asarray(d), axis=1)
        if self.kind == "sphere":
            return np.linalg.norm(p_PQ, axis=1) - d[0]
        if self.kind == "cylinder":
            radial = np.linalg.norm(p_PQ[:, :2], axis=1) - d[0]
            axial = np.abs(p_PQ[:, 2]) - 0.5 * d[1]
            return np.maximum(radial, axial)
        if self.kind == "capsule":
            z = np.clip(p_PQ[:, 2], -0.5 * d[1], 0.5 * d[1])
            nearest = np.column_stack([np.zeros_like(z), np.zeros_like(z), z])
            return np.linalg.norm(p_PQ - nearest, axis=1) - d[0]
        if self.kind == "ellipsoid":
            radii = np.asarray(d)
            return (np.linalg.norm(p_PQ / radii, axis=1) - 1.0) * radii.min()
        mesh = self._convex_mesh_P()
        offsets = p_PQ @ mesh.face_normals.T - np.sum(mesh.face_normals * mesh.triangles[:, 0], axis=1)
        return offsets.max(axis=1)

    def _convex_mesh_P(self) -> trimesh.Trimesh:
        if self.vertices_P is None or self.faces is None:
            raise DexdrakeError("a convex primitive needs its hull vertices and faces")
        return trimesh.Trimesh(vertices=self.vertices_P, faces=self.faces, process=False)

    # --- Drake ----------------------------------------------------------------------------------
    def drake_shape(self):
        """The pydrake.geometry shape (in frame P)."""
        d = self.dimensions
        if self.kind == "box":
            return Box(*d)
        if self.kind == "cylinder":
            return Cylinder(d[0], d[1])
        if self.kind == "sphere":
            return Sphere(d[0])
        if self.kind == "capsule":
            return Capsule(d[0], d[1])
        if self.kind == "ellipsoid":
            return Ellipsoid(*d)
        return Convex(self.mesh_file)

    def sdf_geometry(self) -> str:
        """The SDFormat ``<geometry>`` element for this shape (in frame P)."""
        d = self.dimensions
        if self.kind == "box":
            inner = f"<box><size>{d[0]:.6g} {d[1]:.6g} {d[2]:.6g}</size></box>"
        elif self.kind == "cylinder":
            inner = f"<cylinder><radius>{d[0]:.6g}</radius><length>{d[1]:.6g}</length></cylinder>"
        elif self.kind == "sphere":
            inner = f"<sphere><radius>{d[0]:.6g}</radius></sphere>"
        elif self.kind == "capsule":
            inner = f"<capsule><radius>{d[0]:.6g}</radius><length>{d[1]:.6g}</length></capsule>"
        elif self.kind == "ellipsoid":
            inner = f"<ellipsoid><radii>{d[0]:.6g} {d[1]:.6g} {d[2]:.6g}</radii></ellipsoid>"
        else:
            if self.mesh_file is None:
                raise DexdrakeError("a convex primitive needs an .obj file for Drake")
            inner = f"<mesh><uri>file://{self.mesh_file}</uri><drake:declare_convex/></mesh>"
        return f"<geometry>{inner}</geometry>"

    def sdf_pose(self) -> str:
        """``x y z roll pitch yaw`` of X_OP for an SDFormat ``<pose>``."""
        roll, pitch, yaw = rpy_of(self.X_OP[:3, :3])
        x, y, z = self.X_OP[:3, 3]
        return " ".join(f"{v:.9g}" for v in (x, y, z, roll, pitch, yaw))

    def moved(self, X_NO: np.ndarray) -> "Primitive":
        """The same primitive expressed in a new frame N, given X_NO (the pose of O in N)."""
        return dc.replace(self, X_OP=np.asarray(X_NO, dtype=float) @ self.X_OP)


def box(size, xyz=(0, 0, 0), rpy=(0, 0, 0)) -> Primitive:
    """A box with full extents ``size`` (m) centred at xyz."""
    return Primitive("box", tuple(size), pose(xyz, rpy))


def cylinder(radius, length, xyz=(0, 0, 0), rpy=(0, 0, 0)) -> Primitive:
    """A cylinder (axis +z of its frame before rpy) of ``radius`` and ``length`` (m) centred at xyz."""
    return Primitive("cylinder", (radius, length), pose(xyz, rpy))


def sphere(radius, xyz=(0, 0, 0)) -> Primitive:
    """A sphere of ``radius`` (m) centred at xyz."""
    return Primitive("sphere", (radius,), pose(xyz))


def capsule(radius, length, xyz=(0, 0, 0), rpy=(0, 0, 0)) -> Primitive:
    """A capsule (axis +z before rpy); ``length`` (m) of the cylindrical section, total length+2·radius."""
    return Primitive("capsule", (radius, length), pose(xyz, rpy))


def ellipsoid(a, b, c, xyz=(0, 0, 0), rpy=(0, 0, 0)) -> Primitive:
    """An ellipsoid with semi-axes a, b, c (m) along its x, y, z, centred at xyz."""
    return Primitive("ellipsoid", (a, b, c), pose(xyz, rpy))


def convex(mesh_file: str, hull: trimesh.Trimesh, X_OP=None) -> Primitive:
    """A convex hull (vertices in P) stored in ``mesh_file`` (.obj, for Drake's Convex shape)."""
    return Primitive("convex", (), np.eye(4) if X_OP is None else X_OP, mesh_file=str(mesh_file),
                     vertices_P=np.asarray(hull.vertices, dtype=float),
                     faces=np.asarray(hull.faces, dtype=np.int64))
