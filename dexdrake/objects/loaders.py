"""Objects from user files: OBJ/STL meshes, and single-body URDF or SDFormat models.

Meshes: the object frame O is the file's frame (after ``scale``); the collision geometry is the convex
hull of the mesh, written as an .obj into the user cache (`dexdrake.objects.cache`), the surface and the
visual are the mesh itself. Mass is ``density`` times the mesh's volume when the mesh is watertight,
else times the hull's volume; the inertia follows from the same geometry.

URDF/SDF: one link, whose frame is O. Collision elements become parts named after them (unnamed ones
join a part "body"); box, cylinder, sphere, capsule, ellipsoid and mesh (convex hull) geometries are
read. The file's ``<inertial>`` is kept when it is physically valid and within a factor
`INERTIA_TOLERANCE` of what its collision geometry implies; placeholder or invalid inertias are
recomputed from the geometry (keeping a positive file mass, else density · volume).
"""

from __future__ import annotations

import logging
import re
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
import trimesh

from dexdrake.errors import DexdrakeError
from dexdrake.objects.cache import write_obj
from dexdrake.objects.inertia import MassProperties, composite
from dexdrake.objects.model import (DEFAULT_MU_DYNAMIC, DEFAULT_MU_STATIC, ObjectModel, Part,
                                    sanitize_name)
from dexdrake.objects.shapes import Primitive, box, capsule, convex, cylinder, ellipsoid, pose, rpy_of, sphere
from dexdrake.paths import resolve_package_uri

logger = logging.getLogger(__name__)

MESH_EXTENSIONS = (".obj", ".stl")
MODEL_EXTENSIONS = (".urdf", ".sdf")
SUPPORTED_EXTENSIONS = MESH_EXTENSIONS + MODEL_EXTENSIONS
# Density (kg/m³) of user objects unless given: a household object of mixed plastic, card and air.
DEFAULT_USER_DENSITY = 500.0
# A file's principal moments may differ from the geometry's by this factor before they are replaced.
INERTIA_TOLERANCE = 3.0
# Smallest volume (m³) an object may have: 1 cm³.
MIN_VOLUME = 1e-6
# Larger than this (m) in every direction means millimetres or centimetres: an error naming the scale.
UNIT_WARNING_SIZE = 1.5

USER_COLOR = (0.7, 0.55, 0.35, 1.0)


def load_object_file(path, *, density: float = DEFAULT_USER_DENSITY, scale: float = 1.0,
                     mu_static: float = DEFAULT_MU_STATIC, mu_dynamic: float = DEFAULT_MU_DYNAMIC,
                     name: str | None = None) -> ObjectModel:
    """An ObjectModel (split "user") from an OBJ, STL, URDF or SDF file; see the module docstring."""
    path = Path(path).expanduser()
    extension = path.suffix.lower()
    if extension not in SUPPORTED_EXTENSIONS:
        raise DexdrakeError(f"unsupported object file type {path.suffix or '(none)'!r} ({path.name}); use "
                            f"one of {', '.join(SUPPORTED_EXTENSIONS)} (convert other meshes to .obj)")
    if not path.exists():
        raise DexdrakeError(f"object file {str(path)!r} does not exist; check the path")
    if not path.is_file():
        raise DexdrakeError(f"{str(path)!r} is not a file; pass a mesh (OBJ/STL) or a URDF/SDF file")
    if not (np.isfinite(density) and density > 0):
        raise DexdrakeError(f"density must be positive (kg/m³), got {density}")
    if not (np.isfinite(scale) and scale > 0):
        raise DexdrakeError(f"scale must be positive, got {scale}")
    object_name = sanitize_name(name or path.stem)
    options = dict(mu_static=mu_static, mu_dynamic=mu_dynamic)
    if extension in MESH_EXTENSIONS:
        model = _load_mesh_object(path, object_name, density, scale, options)
    else:
        try:
            data = _read_urdf(path) if extension == ".urdf" else _read_sdf(path)
        except (ValueError, TypeError) as error:  # float() of a missing or non-numeric attribute
            raise DexdrakeError(f"{path.name}: a value in the file is not a number ({error}); fix the file") from None
        model = _load_model_object(path, object_name, density, scale, options, data)
    _check_size(model, scale)
    return model


def _check_size(model: ObjectModel, scale: float) -> None:
    """A model larger than `UNIT_WARNING_SIZE` in every direction is in the wrong units: an error, since
    every trial on it would be meaningless; one wider than the hand's span only warns."""
    if min(model.size) > UNIT_WARNING_SIZE:
        hint = (0.001 if min(model.size) > 10 * UNIT_WARNING_SIZE else 0.01) * scale
        raise DexdrakeError(f"object {model.name!r} is {np.round(model.size, 2).tolist()} m: is the file in "
                            f"millimetres or centimetres? pass scale={hint:g} (--scale {hint:g} on the command line)")
    model.warn_if_too_large()


# --- meshes ----------------------------------------------------------------------------------------
def read_mesh(path: Path, scale: float = 1.0) -> trimesh.Trimesh:
    """A triangle mesh from an OBJ/STL file (scenes merged), scaled; DexdrakeError if unreadable/empty."""
    if path.suffix.lower() not in MESH_EXTENSIONS:
        raise DexdrakeError(f"unsupported mesh type {path.suffix!r} ({path}); use .obj or .stl")
    if not path.exists():
        raise DexdrakeError(f"mesh file {str(path)!r} does not exist; check the path")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=True)
    except Exception as error:  # trimesh raises many types for malformed files
        raise DexdrakeError(f"could not read mesh {path.name}: {error}; export it again as OBJ or STL") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise DexdrakeError(f"mesh {path.name} has no triangles; export a closed surface mesh")
    if not np.all(np.isfinite(mesh.vertices)):
        raise DexdrakeError(f"mesh {path.name} has non-finite vertices; repair the file")
    if scale != 1.0:
        mesh.apply_scale(scale)
    return mesh


def convex_hull_of(mesh: trimesh.Trimesh, label: str) -> trimesh.Trimesh:
    """The convex hull of ``mesh``; DexdrakeError if it is flat or too small to be an object."""
    try:
        with np.errstate(invalid="ignore", divide="ignore"):  # zero-volume hulls divide by zero
            hull = mesh.convex_hull
            if not hull.is_volume or hull.volume < MIN_VOLUME:
                raise ValueError("flat hull")
    except Exception:  # qhull fails on coplanar or collinear points
        hull = None
    if hull is None or len(hull.faces) < 4:
        raise DexdrakeError(f"mesh {label} is degenerate: its convex hull has no volume "
                            f"(flat, empty, or smaller than 1 cm³); use a closed 3-D mesh in metres")
    hull.fix_normals()
    return hull


def _load_mesh_object(path, object_name, density, scale, options) -> ObjectModel:
    mesh = read_mesh(path, scale)
    hull = convex_hull_of(mesh, path.name)
    stem = sanitize_name(path.stem)
    collision = convex(write_obj(hull, f"{stem}_hull"), hull)
    visual_file = str(write_obj(mesh, f"{stem}_visual"))
    body = Part(name="body", primitives=(collision,), density=density, color=USER_COLOR,
                surface_O=mesh, visual_file=visual_file)
    override = None
    if mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > MIN_VOLUME:
        override = MassProperties(float(density * mesh.volume), np.asarray(mesh.center_mass, dtype=float),
                                  density * np.asarray(mesh.moment_inertia, dtype=float))
        if not override.is_valid():
            override = None
    return ObjectModel(name=object_name, split="user", parts=(body,), family="mesh", mass_override=override,
                       source=str(path), **options)


# --- URDF and SDFormat ------------------------------------------------------------------------------
class _Collision:
    """A collision element read from a model file: name, primitive in O."""

    def __init__(self, name: str | None, primitive: Primitive):
        self.name, self.primitive = name, primitive


class _ModelData:
    """What a single-link URDF/SDF holds: collisions and the file's inertial (or None)."""

    def __init__(self, collisions, inertial: MassProperties | None, file_mass: float | None):
        self.collisions, self.inertial, self.file_mass = collisions, inertial, file_mass


# Drake's own model files (and the manipulation course's) use `drake:` elements without declaring the
# namespace; Drake's parser accepts them, and so does this one.
DRAKE_NAMESPACE = "http://drake.mit.edu"
_ROOT_TAG = re.compile(rb"<(sdf|robot)(?=[\s>/])")


def _parse_xml(path: Path) -> ElementTree.Element:
    try:
        text = path.read_bytes()
    except OSError as error:
        raise DexdrakeError(f"cannot read {path}: {error.strerror}") from None
    if b"drake:" in text and b"xmlns:drake" not in text:
        text = _ROOT_TAG.sub(lambda match: match.group(0) + f' xmlns:drake="{DRAKE_NAMESPACE}"'.encode(), text, count=1)
    try:
        return ElementTree.fromstring(text)
    except ElementTree.ParseError as error:
        raise DexdrakeError(f"{path.name} is not valid XML ({error}); fix the file") from None


def _floats(text: str | None, count: int, what: str, path: Path) -> list[float]:
    values = [float(v) for v in (text or "").split()]
    if len(values) != count or not all(np.isfinite(values)):
        raise DexdrakeError(f"{path.name}: {what} needs {count} numbers, got {text!r}")
    return values


def _resolve_uri(uri: str, path: Path) -> Path:
    if uri.startswith("package://dexdrake/"):
        return resolve_package_uri(uri)
    if uri.startswith("file://"):
        return Path(uri[len("file://"):])
    if "://" in uri:
        raise DexdrakeError(f"{path.name}: cannot resolve mesh URI {uri!r}; use a path relative to the file")
    candidate = Path(uri)
    return candidate if candidate.is_absolute() else path.parent / candidate


def _mesh_primitive(uri: str, scale_values, X_OG, path: Path) -> Primitive:
    mesh_path = _resolve_uri(uri, path)
    mesh = read_mesh(mesh_path)
    if not np.allclose(scale_values, 1.0):
        mesh.apply_scale(np.asarray(scale_values, dtype=float))
    hull = convex_hull_of(mesh, mesh_path.name)
    return convex(write_obj(hull, f"{sanitize_name(mesh_path.stem)}_hull"), hull, X_OG)


def _inertial(mass: float, xyz, rpy, moments) -> tuple[MassProperties | None, float | None]:
    """(MassProperties or None when invalid, mass or None when not positive)."""
    ixx, ixy, ixz, iyy, iyz, izz = moments
    inertia_I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    R_OI = pose(rpy=rpy)[:3, :3]
    file_mass = mass if np.isfinite(mass) and mass > 0 else None
    if file_mass is None:
        return None, None
    properties = MassProperties(mass, np.asarray(xyz, dtype=float), R_OI @ inertia_I @ R_OI.T)
    return (properties if properties.is_valid() else None), file_mass


def _read_urdf(path: Path) -> _ModelData:
    root = _parse_xml(path)
    if root.tag != "robot":
        raise DexdrakeError(f"{path.name}: a URDF's root element is <robot>, found <{root.tag}>")
    links = root.findall("link")
    if len(links) != 1 or root.findall("joint"):
        raise DexdrakeError(f"{path.name} has {len(links)} links and {len(root.findall('joint'))} joints; "
                            f"an object must be one rigid link")
    link = links[0]
    collisions = []
    for element in link.findall("collision"):
        origin = element.find("origin")
        xyz = _floats(origin.get("xyz", "0 0 0"), 3, "origin xyz", path) if origin is not None else [0, 0, 0]
        rpy = _floats(origin.get("rpy", "0 0 0"), 3, "origin rpy", path) if origin is not None else [0, 0, 0]
        X_OG = pose(xyz, rpy)
        geometry = element.find("geometry")
        shape = None if geometry is None or len(geometry) == 0 else geometry[0]
        if shape is None:
            raise DexdrakeError(f"{path.name}: a <collision> has no <geometry>")
        tag = shape.tag.split("}")[-1]
        if tag == "box":
            primitive = box(_floats(shape.get("size"), 3, "box size", path))
        elif tag == "cylinder":
            primitive = cylinder(float(shape.get("radius")), float(shape.get("length")))
        elif tag == "sphere":
            primitive = sphere(float(shape.get("radius")))
        elif tag == "capsule":
            primitive = capsule(float(shape.get("radius")), float(shape.get("length")))
        elif tag == "ellipsoid":
            primitive = ellipsoid(float(shape.get("a")), float(shape.get("b")), float(shape.get("c")))
        elif tag == "mesh":
            scale_values = _floats(shape.get("scale", "1 1 1"), 3, "mesh scale", path)
            collisions.append(_Collision(element.get("name"),
                                         _mesh_primitive(shape.get("filename", ""), scale_values, X_OG, path)))
            continue
        else:
            raise DexdrakeError(f"{path.name}: unsupported collision geometry <{tag}>")
        collisions.append(_Collision(element.get("name"), primitive.moved(X_OG)))
    inertial, file_mass = None, None
    element = link.find("inertial")
    if element is not None:
        origin = element.find("origin")
        xyz = _floats(origin.get("xyz", "0 0 0"), 3, "inertial xyz", path) if origin is not None else [0, 0, 0]
        rpy = _floats(origin.get("rpy", "0 0 0"), 3, "inertial rpy", path) if origin is not None else [0, 0, 0]
        mass_element, inertia_element = element.find("mass"), element.find("inertia")
        mass = float(mass_element.get("value", "0")) if mass_element is not None else 0.0
        keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
        moments = [float(inertia_element.get(k, "0")) for k in keys] if inertia_element is not None else [0] * 6
        inertial, file_mass = _inertial(mass, xyz, rpy, moments)
    return _ModelData(collisions, inertial, file_mass)


def _sdf_pose(element, path: Path, link_name: str) -> np.ndarray:
    pose_element = element.find("pose")
    if pose_element is None:
        return np.eye(4)
    relative_to = pose_element.get("relative_to")
    if relative_to not in (None, "", link_name):
        raise DexdrakeError(f"{path.name}: poses relative to {relative_to!r} are not supported; give poses "
                            f"in the link frame")
    values = _floats(pose_element.text, 6, "pose", path)
    return pose(values[:3], values[3:])


def _child_float(element, tag: str, path: Path, default: float | None = None) -> float:
    child = element.find(tag)
    if child is None or child.text is None:
        if default is None:
            raise DexdrakeError(f"{path.name}: <{element.tag}> needs <{tag}>")
        return default
    value = float(child.text)
    if not np.isfinite(value):
        raise DexdrakeError(f"{path.name}: <{element.tag}><{tag}> is {child.text.strip()!r}; give a finite number")
    return value


def _read_sdf(path: Path) -> _ModelData:
    root = _parse_xml(path)
    models = root.findall("model") if root.tag == "sdf" else []
    if len(models) != 1:
        raise DexdrakeError(f"{path.name}: expected one <model> directly under <sdf>, found {len(models)}")
    model = models[0]
    links = model.findall("link")
    if len(links) != 1 or model.findall("joint") or model.findall("model") or model.findall("include"):
        raise DexdrakeError(f"{path.name} has {len(links)} links (and maybe joints or nested models); an "
                            f"object must be one rigid link")
    link = links[0]
    link_name = link.get("name", "")
    collisions = []
    for element in link.findall("collision"):
        X_OG = _sdf_pose(element, path, link_name)
        geometry = element.find("geometry")
        shape = None if geometry is None or len(geometry) == 0 else geometry[0]
        if shape is None:
            raise DexdrakeError(f"{path.name}: a <collision> has no <geometry>")
        tag = shape.tag
        if tag == "box":
            primitive = box(_floats(shape.findtext("size"), 3, "box size", path))
        elif tag == "cylinder":
            primitive = cylinder(_child_float(shape, "radius", path), _child_float(shape, "length", path))
        elif tag == "sphere":
            primitive = sphere(_child_float(shape, "radius", path))
        elif tag == "capsule":
            primitive = capsule(_child_float(shape, "radius", path), _child_float(shape, "length", path))
        elif tag == "ellipsoid":
            primitive = ellipsoid(*_floats(shape.findtext("radii"), 3, "ellipsoid radii", path))
        elif tag == "mesh":
            scale_text = shape.findtext("scale") or "1 1 1"
            scale_values = _floats(scale_text, 3, "mesh scale", path)
            collisions.append(_Collision(element.get("name"),
                                         _mesh_primitive((shape.findtext("uri") or "").strip(), scale_values,
                                                         X_OG, path)))
            continue
        else:
            raise DexdrakeError(f"{path.name}: unsupported collision geometry <{tag}>")
        collisions.append(_Collision(element.get("name"), primitive.moved(X_OG)))
    inertial, file_mass = None, None
    element = link.find("inertial")
    if element is not None:
        X_OI = _sdf_pose(element, path, link_name)
        mass = _child_float(element, "mass", path, default=1.0)  # SDFormat's default mass is 1 kg
        inertia_element = element.find("inertia")
        keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
        defaults = {"ixx": 1.0, "iyy": 1.0, "izz": 1.0}
        moments = [(_child_float(inertia_element, k, path, defaults.get(k, 0.0))
                    if inertia_element is not None else defaults.get(k, 0.0)) for k in keys]
        rpy = _rpy_of_transform(X_OI)
        inertial, file_mass = _inertial(mass, X_OI[:3, 3], rpy, moments)
    return _ModelData(collisions, inertial, file_mass)


def _rpy_of_transform(X: np.ndarray):
    return rpy_of(X[:3, :3])


def _part_groups(collisions) -> dict[str, list[Primitive]]:
    """Part name -> primitives; "handle_2" joins "handle" when both are present; unnamed -> "body"."""
    names = [sanitize_name(c.name) if c.name else "body" for c in collisions]
    present = set(names)
    groups: dict[str, list[Primitive]] = {}
    for name, collision in zip(names, collisions):
        match = re.match(r"^(.*)_\d+$", name)
        if match and match.group(1) in present:
            name = match.group(1)
        groups.setdefault(name, []).append(collision.primitive)
    return groups


def _consistent(file_inertia: np.ndarray, geometry_inertia: np.ndarray) -> bool:
    """Principal moments agree within INERTIA_TOLERANCE (same mass assumed)."""
    file_moments = np.sort(np.linalg.eigvalsh(file_inertia))
    geometry_moments = np.sort(np.linalg.eigvalsh(geometry_inertia))
    if np.any(file_moments <= 0) or np.any(geometry_moments <= 0):
        return False
    ratio = file_moments / geometry_moments
    return bool(np.all(ratio < INERTIA_TOLERANCE) and np.all(ratio > 1.0 / INERTIA_TOLERANCE))


def _load_model_object(path, object_name, density, scale, options, data: _ModelData) -> ObjectModel:
    if not data.collisions:
        raise DexdrakeError(f"{path.name} has no <collision> geometry; an object needs collision shapes")
    collisions = data.collisions
    if scale != 1.0:  # scale the whole model about O
        collisions = [_Collision(c.name, _scaled(c.primitive, scale)) for c in collisions]
    parts = []
    palette = ((0.7, 0.55, 0.35, 1.0), (0.35, 0.55, 0.8, 1.0), (0.55, 0.75, 0.35, 1.0), (0.85, 0.4, 0.4, 1.0))
    for index, (part_name, primitives) in enumerate(_part_groups(collisions).items()):
        parts.append(Part(name=part_name, primitives=tuple(primitives), density=density,
                          color=palette[index % len(palette)]))
    geometry = composite((p, density) for part in parts for p in part.primitives)
    if geometry.mass < density * MIN_VOLUME:
        raise DexdrakeError(f"{path.name}: the collision geometry's volume is below 1 cm³; check units")
    override, source = None, "geometry"
    if data.file_mass is not None and scale == 1.0:
        from_geometry = geometry.with_mass(data.file_mass)
        if data.inertial is not None and _consistent(data.inertial.I_SScm_O, from_geometry.I_SScm_O):
            override, source = data.inertial, "file"
        else:
            override = from_geometry
            logger.info("%s: inertia recomputed from the collision geometry (file inertia %s)", path.name,
                        "invalid" if data.inertial is None else "inconsistent with the geometry")
    model = ObjectModel(name=object_name, split="user", parts=tuple(parts), family=path.suffix.lower()[1:],
                        mass_override=override, source=str(path), inertia_source=source, **options)
    return model


def _scaled(primitive: Primitive, scale: float) -> Primitive:
    X_OP = primitive.X_OP.copy()
    X_OP[:3, 3] *= scale
    if primitive.kind == "convex":
        hull = trimesh.Trimesh(primitive.vertices_P * scale, primitive.faces, process=False)
        return convex(write_obj(hull, "scaled_hull"), hull, X_OP)
    dimensions = tuple(d * scale for d in primitive.dimensions)
    return Primitive(primitive.kind, dimensions, X_OP)
