"""Resting poses of a rigid object on a flat table, from the convex hull of its surface mesh.

Uses trimesh's quasi-static analysis (``compute_stable_poses``, no noise, so deterministic): each hull
facet the centre of mass projects into is a resting face, with the probability of landing on it when
dropped from a random orientation. The returned X_TO puts O in a table-top frame T (z up, origin on the
table surface) with the lowest point of the object exactly at z = 0; the yaw about T's z and the x-y
position are free and left to callers.
"""

from __future__ import annotations

import numpy as np
import trimesh
from trimesh import poses as trimesh_poses

from dexdrake.objects.shapes import pose

# Hulls with more vertices are thinned (farthest-point sampling) before the facet analysis: round
# primitives are finely tessellated and every facet of a sphere would be analysed.
MAX_HULL_VERTICES = 160
# Poses whose up-direction (T's z seen in O) differs by less than this are the same pose up to yaw.
_SAME_UP_TOLERANCE = 1e-3


def smooth_primitive_stable_poses(primitive, max_count: int = 8) -> list[tuple[np.ndarray, float]] | None:
    """Exact resting poses of a lone sphere, ellipsoid or capsule (None for other shapes).

    A tessellated round shape has many spurious facet poses; the smooth shape rests on the end of its
    shortest semi-axis (ellipsoid; both ends, 1/2 each), anywhere (sphere), or on its side (capsule).
    """
    if primitive.kind not in ("sphere", "ellipsoid", "capsule"):
        return None
    d = primitive.dimensions
    if primitive.kind == "sphere":
        rotations, height = [np.eye(3)], d[0]
    elif primitive.kind == "capsule":
        rotations, height = [pose(rpy=(0.0, np.pi / 2, 0.0))[:3, :3]], d[0]  # axis (P's z) along T's x
    else:
        axis = int(np.argmin(d))
        to_z = {0: pose(rpy=(0.0, -np.pi / 2, 0.0)), 1: pose(rpy=(np.pi / 2, 0.0, 0.0)), 2: np.eye(4)}[axis]
        flip = pose(rpy=(np.pi, 0.0, 0.0))
        rotations, height = [to_z[:3, :3], flip[:3, :3] @ to_z[:3, :3]], d[axis]
    result = []
    X_PO = np.linalg.inv(primitive.X_OP)
    for R_TP in rotations[:max_count]:
        X_TP = np.eye(4)
        X_TP[:3, :3] = R_TP
        X_TP[2, 3] = height
        result.append((X_TP @ X_PO, 1.0 / min(len(rotations), max_count)))
    return result


def compute_stable_poses(surface_O: trimesh.Trimesh, p_OScm: np.ndarray,
                         max_count: int = 8) -> list[tuple[np.ndarray, float]]:
    """The ``max_count`` most probable resting poses, as (X_TO 4x4, probability), most probable first.

    Probabilities of the kept poses are renormalised to sum to 1.
    """
    hull = surface_O.convex_hull
    analysed = _thinned_hull(hull, MAX_HULL_VERTICES)
    transforms, probabilities = trimesh_poses.compute_stable_poses(
        analysed, center_mass=np.asarray(p_OScm, dtype=float), sigma=0.0, n_samples=1)
    order = np.lexsort((np.arange(len(probabilities)), -np.round(np.asarray(probabilities), 12)))
    kept: list[tuple[np.ndarray, float]] = []
    ups: list[np.ndarray] = []
    vertices_O = np.asarray(hull.vertices)
    for index in order:
        X_TO = np.asarray(transforms[index], dtype=float).copy()
        up_O = X_TO[2, :3]  # T's z axis expressed in O (third row of R_TO)
        if any(np.linalg.norm(up_O - other) < _SAME_UP_TOLERANCE for other in ups):
            continue
        kept.append((rest_on_table(X_TO, vertices_O, p_OScm), float(probabilities[index])))
        ups.append(up_O)
        if len(kept) >= max_count:
            break
    if not kept:  # a degenerate hull: rest it on its lowest point as is
        X_TO = np.eye(4)
        X_TO[2, 3] = -vertices_O[:, 2].min()
        kept = [(X_TO, 1.0)]
    total = sum(probability for _, probability in kept)
    if total > 0:
        kept = [(X_TO, probability / total) for X_TO, probability in kept]
    return kept


def rest_on_table(X_TO: np.ndarray, vertices_O: np.ndarray, p_OScm: np.ndarray) -> np.ndarray:
    """X_TO (4, 4) moved so the object rests on the table as every resting pose here does: its centre
    of mass above T's origin and its lowest vertex (of ``vertices_O``, (V, 3) in O) at z = 0. The
    rotation is kept; -> a new array."""
    X_TO = np.array(X_TO, dtype=float)
    p_TV = vertices_O @ X_TO[:3, :3].T + X_TO[:3, 3]
    X_TO[:2, 3] -= (X_TO[:3, :3] @ p_OScm + X_TO[:3, 3])[:2]  # centre of mass above T's origin
    X_TO[2, 3] -= p_TV[:, 2].min()  # lowest point on the table
    return X_TO


def _thinned_hull(hull: trimesh.Trimesh, max_vertices: int) -> trimesh.Trimesh:
    """The hull of at most ``max_vertices`` of its vertices, chosen by farthest-point sampling."""
    vertices = np.asarray(hull.vertices)
    if len(vertices) <= max_vertices:
        return hull
    chosen = [int(np.argmin(vertices[:, 2]))]  # deterministic start: the lowest vertex
    distance = np.linalg.norm(vertices - vertices[chosen[0]], axis=1)
    for _ in range(max_vertices - 1):
        index = int(np.argmax(distance))
        chosen.append(index)
        distance = np.minimum(distance, np.linalg.norm(vertices - vertices[index], axis=1))
    return trimesh.Trimesh(vertices=vertices[chosen]).convex_hull
