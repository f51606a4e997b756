"""Ground truth for the affordance stage in simulation: which object part each cloud point lies on.

A cloud point's true part is the part whose collision primitives are nearest to it (signed distance
in the object frame O, `Primitive.signed_distance_O`), with the object at its pose X_WO when the
camera saw it. Independent of the rendered label image, so it checks the labels-to-points path too.
"""

from __future__ import annotations

import numpy as np

from dexdrake.affordance.segmentation import iou


def true_point_parts(model, X_WO, points_W) -> np.ndarray:
    """(N,) the index in ``model.part_names`` of each world point's nearest part."""
    points = np.asarray(points_W, float).reshape(-1, 3)
    X_OW = np.linalg.inv(np.asarray(X_WO, float))
    p_OQ = points @ X_OW[:3, :3].T + X_OW[:3, 3]
    distances = np.full((len(model.parts), len(points)), np.inf)
    for index, part in enumerate(model.parts):
        for primitive in part.primitives:
            distances[index] = np.minimum(distances[index], primitive.signed_distance_O(p_OQ))
    return np.argmin(distances, axis=0)


def segmentation_iou(model, X_WO, points_W, predicted_mask, part: str) -> float:
    """IoU of the predicted part points with the points truly on ``part`` (over the object cloud)."""
    truth = true_point_parts(model, X_WO, points_W) == model.part_names.index(part)
    return iou(predicted_mask, truth)
