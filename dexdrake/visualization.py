"""Meshcat drawings of a grasp run: candidates coloured by score, the chosen grasp, the planned path.

The scene itself (plant geometry) is drawn by the station (Drake's MeshcatVisualizer through
ApplyVisualizationConfig, see `dexdrake.station.MakeStation`); this module adds, under ``/dexdrake``:

- ``/dexdrake/cloud``: the segmented object cloud (world frame W);
- ``/dexdrake/candidates/<rank>``: a small marker per top candidate at its grasp frame X_WG (a rod
  along the approach axis +x of G as long as the fingers' reach, and a stub along +z of G toward the
  scissor fingers, so the palm's roll shows), coloured by score from red (lowest drawn) to green
  (highest drawn);
- ``/dexdrake/chosen``: the chosen grasp highlighted: a thicker magenta rod and an RGB triad (x red,
  y green, z blue) of G;
- ``/dexdrake/path``: the planned path of the grasp frame's origin (forward kinematics of the planned
  iiwa trajectory), a polyline.

Frames: W the world, G the grasp frame ``palm_link_robotiq``. Lengths in metres.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import Cylinder, Rgba, Sphere
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.perception import BaseField, Fields, PointCloud

from dexdrake import hand

ROOT = "/dexdrake"
# Marker dimensions (m).
CANDIDATE_RADIUS = 0.003
CHOSEN_RADIUS = 0.006
TRIAD_LENGTH = 0.08
TRIAD_RADIUS = 0.004
CHOSEN_RGBA = Rgba(1.0, 0.0, 1.0, 1.0)
PATH_RGBA = Rgba(1.0, 0.55, 0.0, 1.0)

# A cylinder's axis is its z; these put it along x / y of the marker frame.
_Z_TO_X = RollPitchYaw(0.0, np.pi / 2, 0.0).ToRotationMatrix()
_Z_TO_Y = RollPitchYaw(-np.pi / 2, 0.0, 0.0).ToRotationMatrix()


def score_colour(value: float, low: float, high: float, alpha: float = 1.0) -> Rgba:
    """Red (at ``low``) -> yellow -> green (at ``high``); a single value (low == high) is green."""
    s = 1.0 if high <= low else float(np.clip((value - low) / (high - low), 0.0, 1.0))
    return Rgba(min(1.0, 2.0 * (1.0 - s)), min(1.0, 2.0 * s), 0.0, alpha)


def _rod(meshcat, path: str, X_WG: RigidTransform, length: float, radius: float, rgba: Rgba, axis: str = "x") -> None:
    """A cylinder from G's origin along its ``axis`` (x, y or z) of ``length`` (m)."""
    meshcat.SetObject(path, Cylinder(radius, length), rgba)
    rotation = {"x": _Z_TO_X, "y": _Z_TO_Y, "z": RollPitchYaw(0.0, 0.0, 0.0).ToRotationMatrix()}[axis]
    offset = {"x": [0.5 * length, 0.0, 0.0], "y": [0.0, 0.5 * length, 0.0], "z": [0.0, 0.0, 0.5 * length]}[axis]
    meshcat.SetTransform(path, X_WG @ RigidTransform(rotation, offset))


def draw_triad(meshcat, path: str, X_WF: RigidTransform, length: float = TRIAD_LENGTH,
               radius: float = TRIAD_RADIUS, opacity: float = 1.0) -> None:
    """An RGB triad of frame F (x red, y green, z blue) at X_WF."""
    for axis, rgba in (("x", Rgba(1, 0, 0, opacity)), ("y", Rgba(0, 1, 0, opacity)), ("z", Rgba(0, 0, 1, opacity))):
        _rod(meshcat, f"{path}/{axis}", X_WF, length, radius, rgba, axis)


def draw_candidates(meshcat, grasps, *, num_candidates: int = 20, path: str = f"{ROOT}/candidates") -> int:
    """Markers for the first ``num_candidates`` grasps (world frame, best first), coloured by score.

    Returns how many were drawn. Unscored (NaN) grasps are drawn in the middle colour.
    """
    meshcat.Delete(path)
    count = min(int(num_candidates), len(grasps))
    if count == 0:
        return 0
    scores = np.asarray(grasps.scores[:count], dtype=float)
    finite = scores[np.isfinite(scores)]
    low, high = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 1.0)
    for rank in range(count):
        value = scores[rank] if np.isfinite(scores[rank]) else 0.5 * (low + high)
        rgba = score_colour(value, low, high, alpha=0.9)
        X_WG = RigidTransform(np.asarray(grasps.poses[rank]))
        _rod(meshcat, f"{path}/{rank}/approach", X_WG, hand.FINGERTIP_REACH, CANDIDATE_RADIUS, rgba, "x")
        _rod(meshcat, f"{path}/{rank}/scissor", X_WG, 0.04, CANDIDATE_RADIUS, rgba, "z")
    return count


def draw_chosen(meshcat, X_WG, *, path: str = f"{ROOT}/chosen") -> None:
    """The chosen grasp X_WG (4x4 or RigidTransform): a thick magenta rod along the approach and a triad."""
    meshcat.Delete(path)
    X_WG = X_WG if isinstance(X_WG, RigidTransform) else RigidTransform(np.asarray(X_WG, dtype=float))
    _rod(meshcat, f"{path}/approach", X_WG, hand.FINGERTIP_REACH, CHOSEN_RADIUS, CHOSEN_RGBA, "x")
    meshcat.SetObject(f"{path}/origin", Sphere(0.012), CHOSEN_RGBA)
    meshcat.SetTransform(f"{path}/origin", X_WG)
    draw_triad(meshcat, f"{path}/triad", X_WG)


def grasp_frame_path(scene, trajectory, num_points: int = 120) -> np.ndarray:
    """(3, num_points) positions p_WG (m) of the grasp frame along a planned `ApproachTrajectory`."""
    context = scene.CreateDefaultContext()
    times = np.linspace(0.0, trajectory.end_time, int(num_points))
    return np.column_stack([scene.grasp_frame_pose(context, trajectory.value(t)).translation() for t in times])


def draw_path(meshcat, scene, trajectory, *, path: str = f"{ROOT}/path", line_width: float = 4.0) -> np.ndarray:
    """The planned path of the grasp frame as a polyline; returns its (3, N) points (m, world)."""
    points = grasp_frame_path(scene, trajectory)
    meshcat.SetLine(path, points, line_width, PATH_RGBA)
    return points


def draw_cloud(meshcat, cloud, *, path: str = f"{ROOT}/cloud", point_size: float = 0.004) -> None:
    """The segmented object cloud (a dexdrake.perception.SegmentedCloud), world frame, in cyan."""
    meshcat.Delete(path)
    if len(cloud) == 0:
        return
    drake_cloud = PointCloud(len(cloud.points_W), Fields(BaseField.kXYZs))
    drake_cloud.mutable_xyzs()[:] = np.asarray(cloud.points_W).T
    meshcat.SetObject(path, drake_cloud, point_size, Rgba(0.0, 0.8, 1.0, 1.0))


def look_at_the_table(meshcat, target_W=(0.5, 0.0, 0.1), camera_W=None) -> None:
    """Points Meshcat's view camera at ``target_W`` (m, world) from ``camera_W`` (m; default 0.8 m in
    front of it, 0.9 m to its right and 0.65 m up, so the arm, the table and the target are in view)."""
    target_W = np.asarray(target_W, dtype=float)
    camera_W = target_W + [0.8, -0.9, 0.65] if camera_W is None else np.asarray(camera_W, dtype=float)
    meshcat.SetCameraPose(camera_W, target_W)


def draw_grasp_result(meshcat, scene, ranked, plan, *, cloud=None, num_candidates: int = 20) -> None:
    """Everything of one planning result: the cloud (if given), the top ranked candidates, and, when a
    grasp was reachable, the chosen grasp and the planned path."""
    if cloud is not None:
        draw_cloud(meshcat, cloud)
    draw_candidates(meshcat, ranked, num_candidates=num_candidates)
    meshcat.Delete(f"{ROOT}/chosen")
    meshcat.Delete(f"{ROOT}/path")
    if plan is not None and plan.success:
        draw_chosen(meshcat, plan.X_WG)
        draw_path(meshcat, scene, plan.trajectory)
