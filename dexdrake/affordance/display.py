"""Meshcat drawings of the affordance stage, under ``/dexdrake/affordance``:

- ``/dexdrake/affordance/part_points``: the chosen part's cloud points (world frame W), magenta, drawn
  over the cyan object cloud (`dexdrake.visualization.draw_cloud`);
- ``/dexdrake/affordance/kept/<rank>``: every grasp the filter kept that passed the ranking, as the
  candidate markers of `dexdrake.visualization` (a rod along the approach axis, a stub toward the
  scissor fingers), coloured by score from red (lowest) to green (highest).
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import Rgba
from pydrake.perception import BaseField, Fields, PointCloud

from dexdrake.visualization import ROOT, draw_candidates

PATH = f"{ROOT}/affordance"
PART_RGBA = Rgba(1.0, 0.0, 0.8, 1.0)


def draw_affordance(meshcat, result, ranked, *, point_size: float = 0.006) -> int:
    """Draws the part points of an `AffordanceResult` and the kept, ranked grasps; returns how many grasps."""
    meshcat.Delete(PATH)
    choice = getattr(result, "choice", None)
    if choice is not None and len(choice.part_points_W):
        cloud = PointCloud(len(choice.part_points_W), Fields(BaseField.kXYZs))
        cloud.mutable_xyzs()[:] = np.asarray(choice.part_points_W).T
        meshcat.SetObject(f"{PATH}/part_points", cloud, point_size, PART_RGBA)
    if ranked is None or len(ranked) == 0:
        return 0
    return draw_candidates(meshcat, ranked, num_candidates=len(ranked), path=f"{PATH}/kept")
