"""The KNN filter of DexAfford-Prompt: keep the k grasps that act on the chosen part.

Three costs, all on the part points cropped to ±``crop_half_width`` (per axis, the paper's 0.2 m) of
the object centroid:

- ``palm`` (the paper's): squared distance (m²) from each grasp's palm position p_WG to the centroid
  of the part points; the k smallest are kept, nearest first.
- ``contact`` (contact-aware): what the fingers would close on. The closing region is a box in the
  grasp frame G (`CLOSING_REGION_G`: from the palm to the open fingertips along +x, the thumb-to-
  scissor gap along z); the object cloud's points inside it are the ones the hand closes around. Cost
  = 1 - (part points inside / object points inside), in steps of 0.1, then the squared distance from
  the region's centre to the part centroid (a grasp with no object point in its region costs 1 + that
  distance). Without the whole object cloud it is the ``palm`` cost. (A variant that ordered the
  grasps with at least half part points by the palm cost measured worse: docs/affordance.md.)
- ``closing`` (predicted contacts): each finger closed kinematically from its preshape against the
  object cloud (`dexdrake.affordance.closing`); a finger lands on the part when at least half of the
  points it first touches are part points. Cost: fewer fingers on the part first, then more touches
  (fingers or palm) off the part, then the ``palm`` distance. Without the whole object cloud it is
  the ``palm`` cost.

The scenario default is ``closing``: it measured the better task success (docs/affordance.md).

Frames: everything in the world frame W (m); grasps are `GraspCandidates` X_WG.
"""

from __future__ import annotations

import numpy as np

from dexdrake import hand
from dexdrake.affordance.closing import predict_contacts
from dexdrake.affordance.config import DEFAULT_NUM_NEAREST, FILTERS, PART_CROP_HALF_WIDTH
from dexdrake.errors import DexdrakeError
from dexdrake.learning.grasps import GraspCandidates

# The closing region in the grasp frame G (m): x from the palm surface to the open fingertips
# (hand.FINGERTIP_REACH), y across the finger pads, z across the thumb-to-scissor opening (hand.SPAN)
# centred on hand.OPENING_CENTER's z.
CLOSING_REGION_G = (np.array([0.0, -0.045, float(hand.OPENING_CENTER[2]) - 0.5 * hand.SPAN]),
                    np.array([float(hand.FINGERTIP_REACH), 0.045, float(hand.OPENING_CENTER[2]) + 0.5 * hand.SPAN]))
# The region's centre in G (m), for the distance tie-break.
CLOSING_CENTER_G = np.array([0.09, 0.0, float(hand.OPENING_CENTER[2])])
# The closing-region fractions use at most this many object points (evenly strided).
MAX_REGION_POINTS = 1024
# The part fraction is compared in steps of this (then the distance decides).
FRACTION_STEP = 0.1


def crop_part_points(part_points_W, p_W_object=None, crop_half_width: float = PART_CROP_HALF_WIDTH) -> np.ndarray:
    """Finite part points, without those farther than ``crop_half_width`` (per axis) from ``p_W_object``."""
    points = np.asarray(part_points_W, dtype=np.float64).reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    if p_W_object is not None and len(points):
        points = points[np.all(np.abs(points - np.asarray(p_W_object, float)) <= crop_half_width, axis=1)]
    return points


def palm_costs(grasps: GraspCandidates, part_points_W: np.ndarray) -> np.ndarray:
    """The paper's cost (N,): squared distance (m²) from each palm position to the part points' centroid."""
    centroid = np.asarray(part_points_W, float).reshape(-1, 3).mean(axis=0)
    return np.sum((grasps.translations - centroid) ** 2, axis=1)


def closing_region_fractions(grasps: GraspCandidates, object_points_W: np.ndarray,
                             part_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per grasp: (object points inside its closing region, the fraction of them that are part points)."""
    points = np.asarray(object_points_W, float).reshape(-1, 3)
    part_mask = np.asarray(part_mask, bool).reshape(-1)
    if len(points) > MAX_REGION_POINTS:  # every k-th point: the fractions, at a quarter of the cost
        step = int(np.ceil(len(points) / MAX_REGION_POINTS))
        points, part_mask = points[::step], part_mask[::step]
    lower, upper = CLOSING_REGION_G
    counts = np.zeros(len(grasps), dtype=np.int64)
    fractions = np.zeros(len(grasps))
    chunk = max(1, 2_000_000 // max(len(points), 1))
    for start in range(0, len(grasps), chunk):
        R = grasps.rotations[start:start + chunk]
        p = grasps.translations[start:start + chunk]
        # p_GP = R_WGᵀ (p_WP - p_WG) for every grasp and point: (B, P, 3).
        local = np.einsum("bji,bpj->bpi", R, points[None, :, :] - p[:, None, :])
        inside = np.all((local >= lower) & (local <= upper), axis=2)
        count = inside.sum(axis=1)
        on_part = (inside & part_mask[None, :]).sum(axis=1)
        counts[start:start + chunk] = count
        fractions[start:start + chunk] = np.where(count > 0, on_part / np.maximum(count, 1), 0.0)
    return counts, fractions


def contact_costs(grasps: GraspCandidates, part_points_W: np.ndarray, object_points_W: np.ndarray,
                  part_mask: np.ndarray) -> np.ndarray:
    """The contact-aware cost (N,) (module docstring): the missing part fraction, then the distance (m²)."""
    centroid = np.asarray(part_points_W, float).reshape(-1, 3).mean(axis=0)
    counts, fractions = closing_region_fractions(grasps, object_points_W, part_mask)
    p_WC = grasps.translations + np.einsum("nij,j->ni", grasps.rotations, CLOSING_CENTER_G)
    distance = np.sum((p_WC - centroid) ** 2, axis=1)
    missing = np.where(counts > 0, np.round((1.0 - fractions) / FRACTION_STEP) * FRACTION_STEP, 1.0)
    # The distance (< 1 m² on a table) only orders grasps with the same rounded fraction.
    return missing * 10.0 + np.minimum(distance, 9.0)


def closing_costs(grasps: GraspCandidates, part_points_W: np.ndarray, object_points_W: np.ndarray,
                  part_mask: np.ndarray) -> np.ndarray:
    """The closing cost (N,) (module docstring): fewer fingers landing on the part first, then more touches
    off the part, then the palm's squared distance (m²) to the part centroid."""
    touches, shares = predict_contacts(grasps, object_points_W, part_mask)
    fingers_on_part = np.sum(touches[:, :3] & (shares[:, :3] >= 0.5), axis=1)
    touches_off_part = np.sum(touches & (shares < 0.5), axis=1)
    distance = palm_costs(grasps, part_points_W)
    # Each key dominates the next: fingers on the part (0-3), touches off it (0-4), distance (< 1 m² on a table).
    return (3 - fingers_on_part) * 100.0 + touches_off_part * 10.0 + np.minimum(distance, 9.0)


def filter_grasps(grasps: GraspCandidates, part_points_W, *, method: str = "palm",
                  num_nearest: int = DEFAULT_NUM_NEAREST, object_points_W=None, part_mask=None,
                  p_W_object=None, crop_half_width: float = PART_CROP_HALF_WIDTH
                  ) -> tuple[GraspCandidates, np.ndarray]:
    """The ``num_nearest`` grasps of least cost (``method`` one of config.FILTERS), least first, and their costs.

    ``object_points_W`` (P, 3) with ``part_mask`` (P,) bool is the whole object cloud and which of its
    points are the part (the contact cost needs them; without them it is the palm cost). No part points
    left after the crop: every grasp, unchanged (costs all zero).
    """
    if method not in FILTERS:
        raise DexdrakeError(f"affordance filter: unknown method '{method}' ({', '.join(FILTERS)})")
    points = crop_part_points(part_points_W, p_W_object, crop_half_width)
    if len(points) == 0 or len(grasps) == 0:
        return grasps, np.zeros(len(grasps))
    whole_cloud = object_points_W is not None and part_mask is not None and len(object_points_W)
    if method == "contact" and whole_cloud:
        costs = contact_costs(grasps, points, object_points_W, part_mask)
    elif method == "closing" and whole_cloud:
        costs = closing_costs(grasps, points, object_points_W, part_mask)
    else:
        costs = palm_costs(grasps, points)
    order = np.argsort(costs, kind="stable")[: max(int(num_nearest), 0)]
    return grasps[order], costs[order]
