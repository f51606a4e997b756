"""`ObjectModel`: one rigid object made of named parts, each part a set of collision primitives.

Frames: O is the object frame (for library objects: z up in the object's natural upright pose, origin
at the centre of its bounding box); the Drake body frame is O. Every collision geometry is named after
its part: the first primitive of part "handle" is "handle", the next ones "handle_1", "handle_2", ...;
`ObjectModel.geometry_parts` maps each collision and visual geometry name back to its part.
"""

from __future__ import annotations

import dataclasses as dc
import warnings
from pathlib import Path

import numpy as np
import trimesh

from dexdrake import hand
from dexdrake.errors import DexdrakeError
from dexdrake.objects.inertia import MassProperties, composite
from dexdrake.objects.names import NAME_PATTERN as _NAME_PATTERN
from dexdrake.objects.names import VISUAL_SUFFIX, sanitize_name  # noqa: F401 (re-exported)
from dexdrake.objects.plant import add_object_to_plant
from dexdrake.objects.sdf import object_sdf
from dexdrake.objects.shapes import Primitive
from dexdrake.objects.stable import compute_stable_poses, smooth_primitive_stable_poses

# Coulomb friction of every object unless it overrides it (dimensionless).
DEFAULT_MU_STATIC = 0.9
DEFAULT_MU_DYNAMIC = 0.8
# The narrowest grip the hand's fingertips can hold reliably (m).
MIN_GRASP_WIDTH = 0.015
# Surface faces whose centroid is deeper than this inside another primitive are buried (m).
_BURIED_DEPTH = 5e-4



class ObjectSizeWarning(UserWarning):
    """The object is wider than the hand's span in every direction: it can be pushed, not grasped."""


def hand_span() -> float:
    """Widest object (m) the Robotiq 3F closes around (``dexdrake.hand.SPAN``, the one place it is defined)."""
    return float(hand.SPAN)


@dc.dataclass(frozen=True, eq=False)
class Part:
    """A named part: primitives (poses in O) of one ``density`` (kg/m³) and one display ``color`` (rgba).

    ``surface_O`` optionally replaces the primitives' meshes as the part's surface (e.g. the original,
    non-convex user mesh whose convex hull is the collision primitive); ``visual_file`` optionally names
    an .obj file (in O) drawn instead of the primitives.
    """

    name: str
    primitives: tuple[Primitive, ...]
    density: float
    color: tuple[float, float, float, float] = (0.6, 0.6, 0.6, 1.0)
    surface_O: trimesh.Trimesh | None = None
    visual_file: str | None = None

    def __post_init__(self):
        if not _NAME_PATTERN.match(self.name):
            raise DexdrakeError(f"part name {self.name!r} must be an identifier (letters, digits, _)")
        object.__setattr__(self, "primitives", tuple(self.primitives))
        if not self.primitives:
            raise DexdrakeError(f"part {self.name!r} has no collision primitives")
        if not (np.isfinite(self.density) and self.density > 0):
            raise DexdrakeError(f"part {self.name!r}: density must be positive, got {self.density}")

    def geometry_names(self) -> list[str]:
        """Collision geometry names: "name", "name_1", "name_2", ..."""
        return [self.name if i == 0 else f"{self.name}_{i}" for i in range(len(self.primitives))]

    def volume(self) -> float:
        """Sum of the primitives' volumes (m³)."""
        return float(sum(p.volume() for p in self.primitives))

    def mass(self) -> float:
        """density · volume (kg)."""
        return self.density * self.volume()


@dc.dataclass(frozen=True, eq=False)
class ObjectModel:
    """A graspable rigid object: named parts, mass properties, friction, and its Drake model.

    ``split`` is "train", "test" (the library's held-out objects) or "user" (loaded from a file).
    ``mass_override`` replaces the geometry-derived mass properties (a user file's valid inertial).
    """

    name: str
    split: str
    parts: tuple[Part, ...]
    family: str = "shape"
    mu_static: float = DEFAULT_MU_STATIC
    mu_dynamic: float = DEFAULT_MU_DYNAMIC
    mass_override: MassProperties | None = None
    source: str = "procedural"
    inertia_source: str = "geometry"  # "file" when a user model kept its file's valid inertial
    _cache: dict = dc.field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        if not _NAME_PATTERN.match(self.name):
            raise DexdrakeError(f"object name {self.name!r} must be an identifier (letters, digits, _)")
        object.__setattr__(self, "parts", tuple(self.parts))
        names = [part.name for part in self.parts]
        if len(set(names)) != len(names):
            raise DexdrakeError(f"object {self.name!r} has duplicate part names {names}")
        geometry_names = [g for part in self.parts for g in part.geometry_names()]
        if len(set(geometry_names)) != len(geometry_names):
            raise DexdrakeError(f"object {self.name!r}: part names collide with numbered geometry names")
        if not (0.0 < self.mu_dynamic <= self.mu_static):
            raise DexdrakeError(f"friction needs 0 < mu_dynamic <= mu_static, got {self.mu_dynamic}, "
                                f"{self.mu_static}")

    # --- names ----------------------------------------------------------------------------------
    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(part.name for part in self.parts)

    @property
    def body_name(self) -> str:
        """Name of the object's single rigid body in a MultibodyPlant (its frame is O)."""
        return self.name

    @property
    def geometry_parts(self) -> dict[str, str]:
        """Geometry name (collision "handle_1" and visual "handle_1_visual") -> part name."""
        mapping = {}
        for part in self.parts:
            for geometry_name in part.geometry_names():
                mapping[geometry_name] = part.name
                mapping[geometry_name + VISUAL_SUFFIX] = part.name
        return mapping

    def part_of_geometry(self, geometry_name: str) -> str:
        """The part a (possibly model-scoped, "model::handle_1") geometry name belongs to."""
        short = geometry_name.rsplit("::", 1)[-1]
        try:
            return self.geometry_parts[short]
        except KeyError:
            raise DexdrakeError(f"{geometry_name!r} is not a geometry of object {self.name!r}") from None

    def primitives(self) -> list[tuple[str, Primitive, Part]]:
        """(geometry name, primitive, part) for every collision primitive."""
        return [(g, p, part) for part in self.parts for g, p in zip(part.geometry_names(), part.primitives)]

    # --- mass and size --------------------------------------------------------------------------
    def mass_properties(self) -> MassProperties:
        """Mass, centre of mass and central inertia in O (from the geometry unless overridden)."""
        if "mass" not in self._cache:
            if self.mass_override is not None:
                self._cache["mass"] = self.mass_override
            else:
                self._cache["mass"] = composite((p, part.density) for _, p, part in self.primitives())
        return self._cache["mass"]

    @property
    def mass(self) -> float:
        """Total mass (kg)."""
        return float(self.mass_properties().mass)

    def volume(self) -> float:
        """Sum of the collision primitives' volumes (m³)."""
        return float(sum(part.volume() for part in self.parts))

    @property
    def size(self) -> np.ndarray:
        """Axis-aligned bounding-box extents (m) in O, shape (3,)."""
        if "size" not in self._cache:
            vertices = np.vstack([p.mesh_O().vertices for _, p, _ in self.primitives()])
            self._cache["size"] = vertices.max(axis=0) - vertices.min(axis=0)
        return self._cache["size"].copy()

    def grasp_width(self) -> float:
        """Narrowest width (m) of the object's convex hull over all directions (for the hand span)."""
        if "width" not in self._cache:
            hull = self.surface_mesh().convex_hull
            # The hull's minimum width is attained across one of its face normals.
            heights = hull.vertices @ hull.face_normals.T
            self._cache["width"] = float((heights.max(axis=0) - heights.min(axis=0)).min())
        return self._cache["width"]

    def fits_hand(self, span: float | None = None) -> bool:
        """True if the object is narrower than the hand's span (m) in some direction."""
        return self.grasp_width() <= (hand_span() if span is None else span) + 1e-9

    def warn_if_too_large(self) -> None:
        """Issue an `ObjectSizeWarning` when the hand cannot close around the object."""
        if not self.fits_hand():
            warnings.warn(f"object {self.name!r} is {self.grasp_width():.3f} m across at its narrowest, "
                          f"wider than the hand's span {hand_span():.3f} m: it can be pushed, not grasped",
                          ObjectSizeWarning, stacklevel=3)

    # --- meshes ---------------------------------------------------------------------------------
    def part_meshes(self) -> dict[str, trimesh.Trimesh]:
        """Part name -> its surface mesh in O, without faces buried inside other primitives."""
        if "part_meshes" not in self._cache:
            everything = self.primitives()
            result = {}
            for part in self.parts:
                if part.surface_O is not None:
                    result[part.name] = part.surface_O.copy()
                    continue
                pieces = []
                for primitive in part.primitives:
                    mesh = primitive.mesh_O()
                    centroids = mesh.triangles_center
                    buried = np.zeros(len(centroids), dtype=bool)
                    for _, other, _ in everything:
                        if other is primitive:
                            continue
                        buried |= other.signed_distance_O(centroids) < -_BURIED_DEPTH
                    if buried.all():
                        continue
                    mesh.update_faces(~buried)
                    mesh.remove_unreferenced_vertices()
                    pieces.append(mesh)
                if not pieces:  # entirely inside other parts: keep it so the part still has a surface
                    pieces = [p.mesh_O() for p in part.primitives]
                result[part.name] = trimesh.util.concatenate(pieces)
            self._cache["part_meshes"] = result
        return {name: mesh.copy() for name, mesh in self._cache["part_meshes"].items()}

    def surface_mesh(self) -> trimesh.Trimesh:
        """The whole object's outer surface in O (all parts concatenated; m)."""
        if "surface" not in self._cache:
            self._cache["surface"] = trimesh.util.concatenate(list(self.part_meshes().values()))
        return self._cache["surface"].copy()

    def part_face_labels(self) -> tuple[trimesh.Trimesh, np.ndarray]:
        """The surface mesh and, per face, the index of its part in `part_names`."""
        meshes = self.part_meshes()
        labels = np.concatenate([np.full(len(meshes[n].faces), i) for i, n in enumerate(self.part_names)])
        return trimesh.util.concatenate([meshes[n] for n in self.part_names]), labels

    def stable_poses(self, max_count: int = 8) -> list[tuple[np.ndarray, float]]:
        """Most probable resting poses on a table: (X_TO 4x4, probability), most probable first.

        T is a table-top frame (z up, origin on the surface); the object's lowest point is at z = 0
        and its centre of mass above T's origin. Callers choose the yaw about z and the x-y position.
        """
        key = ("stable", int(max_count))
        if key not in self._cache:
            everything = self.primitives()
            poses = None
            if len(everything) == 1 and self.mass_override is None:
                poses = smooth_primitive_stable_poses(everything[0][1], max_count)
            if poses is None:
                poses = compute_stable_poses(self.surface_mesh(), self.mass_properties().p_OScm,
                                             max_count=max_count)
            self._cache[key] = poses
        return [(X_TO.copy(), probability) for X_TO, probability in self._cache[key]]

    # --- Drake ----------------------------------------------------------------------------------
    def sdf_text(self, model_name: str | None = None) -> str:
        """An SDFormat model of this object: one link (``body_name``) with part-named geometries."""
        return object_sdf(self, model_name or self.name)

    def write_sdf(self, path, model_name: str | None = None) -> None:
        """Write `sdf_text` to ``path``."""
        Path(path).write_text(self.sdf_text(model_name))

    def add_to_plant(self, plant, model_name: str | None = None):
        """Add the object as one free body to a MultibodyPlant (before Finalize); returns its instance."""
        return add_object_to_plant(self, plant, model_name)

    def summary(self) -> dict:
        """A JSON-ready description: name, split, family, parts, size (m), mass (kg), fits_hand."""
        return {
            "name": self.name,
            "split": self.split,
            "family": self.family,
            "parts": list(self.part_names),
            "size": [round(float(v), 4) for v in self.size],
            "mass": round(self.mass, 4),
            "fits_hand": self.fits_hand(),
        }
