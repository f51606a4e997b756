"""Where a grasp's fingers would first touch the observed object: a kinematic closing against the cloud.

The hand closes each finger from its preshape toward fully closed (Robotiq commands, the contact-free
path of `dexdrake.hand.command_to_joints`, the scissor held). A finger's *first contact* is the first
of ``CLOSING_STEPS`` evenly spaced commands at which one of its moving links' collision boxes
(`dexdrake.hand_boxes`, grown by ``margin``) holds an observed object point; the points inside then
are what it touches. The palm's box at the grasp pose touches what it holds too. The real finger then
wraps (its distal link turns on when the proximal one stops), which this ignores: the first contact
decides which part the finger lands on.

`predict_contacts` returns, per grasp, which of the four contact sources (the three fingers, the palm)
touch and the share of part points among what each touches; the ``closing`` cost of the KNN filter
(`dexdrake.affordance.knn`) ranks grasps by how many fingers land on the part.

Frames: the grasps X_WG and the points in the world frame W, metres; boxes are posed in W.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial import cKDTree

from dexdrake import hand
from dexdrake.hand_boxes import hand_boxes
from dexdrake.learning.grasps import GraspCandidates

# Commands per finger from its preshape to closed (both included).
CLOSING_STEPS = 12
# Boxes grown by this (m): the cloud is a sampled surface, a few millimetres apart.
CONTACT_MARGIN = 0.005
# The cloud thinned to one point per cube of this side (m) before the search.
POINT_VOXEL = 0.005
# Nearest cloud points tested against each box (the exact test runs on these).
NEIGHBOURS = 32
# Contact sources, in the order of `predict_contacts`' columns.
SOURCES = ("finger_middle", "finger_1", "finger_2", "palm")


@functools.lru_cache(maxsize=1)
def _box_sources() -> np.ndarray:
    """The source (index into SOURCES) of every hand box (K,); -1 for the fingers' bases (link_0), which
    do not close."""
    names = hand_boxes().body_names
    sources = np.full(len(names), -1)
    for k, name in enumerate(names):
        if name == hand.PALM_BODY:
            sources[k] = SOURCES.index("palm")
        for finger in hand.FINGERS:
            if name in hand.FINGER_LINKS[finger][1:]:
                sources[k] = SOURCES.index(finger)
    return sources


def thin_points(points_W: np.ndarray, part_mask: np.ndarray, voxel: float = POINT_VOXEL):
    """The first point (and its part flag) of every ``voxel`` cube, in the cloud's order."""
    points = np.asarray(points_W, dtype=float).reshape(-1, 3)
    mask = np.asarray(part_mask, dtype=bool).reshape(-1)
    finite = np.isfinite(points).all(axis=1)
    points, mask = points[finite], mask[finite]
    if len(points) == 0:
        return points, mask
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    first = np.sort(first)
    return points[first], mask[first]


def closing_joints(joints: np.ndarray, steps: int = CLOSING_STEPS) -> np.ndarray:
    """(N, steps, 12): each grasp's fingers from their preshape command to closed, the scissor held."""
    joints = np.asarray(joints, dtype=float).reshape(-1, hand.NUM_JOINTS)
    start = np.clip(hand.joints_to_command(joints), 0.0, hand.COMMAND_MAX)  # (N, 4) [A, B, C, S]
    fraction = np.linspace(0.0, 1.0, steps)[None, :, None]
    fingers = start[:, None, :3] + (hand.COMMAND_MAX - start[:, None, :3]) * fraction  # (N, S, 3)
    scissor = np.broadcast_to(start[:, None, 3], fingers.shape[:2])
    return hand.command_to_joints(fingers[..., 0], fingers[..., 1], fingers[..., 2], scissor)


# Grasps per batch of the search (bounds the memory: ~60 MB per 100 grasps).
GRASPS_PER_BATCH = 100


def predict_contacts(grasps: GraspCandidates, object_points_W, part_mask, *, steps: int = CLOSING_STEPS,
                     margin: float = CONTACT_MARGIN) -> tuple[np.ndarray, np.ndarray]:
    """Per grasp (world frame) and source (SOURCES): (touches (N, 4) bool, part share (N, 4) in [0, 1] of
    the points it first touches; 0 where it touches nothing). ``part_mask`` (P,) flags the part's points."""
    count = len(grasps)
    touches = np.zeros((count, len(SOURCES)), dtype=bool)
    shares = np.zeros((count, len(SOURCES)))
    points, mask = thin_points(object_points_W, part_mask)
    if count == 0 or len(points) == 0:
        return touches, shares
    tree = cKDTree(points)
    for start in range(0, count, GRASPS_PER_BATCH):
        rows = slice(start, start + GRASPS_PER_BATCH)
        touches[rows], shares[rows] = _batch_contacts(grasps[rows], points, mask, tree, steps, margin)
    return touches, shares


def _batch_contacts(grasps: GraspCandidates, points, mask, tree, steps: int, margin: float):
    count = len(grasps)
    touches = np.zeros((count, len(SOURCES)), dtype=bool)
    shares = np.zeros((count, len(SOURCES)))
    neighbours = min(NEIGHBOURS, len(points))
    sources = _box_sources()
    moving = np.flatnonzero(sources >= 0)
    centers_G, rotations_G, half = hand_boxes().boxes_batch(closing_joints(grasps.joints, steps).reshape(-1, 12))
    centers_G = centers_G.reshape(count, steps, -1, 3)[:, :, moving]
    rotations_G = rotations_G.reshape(count, steps, -1, 3, 3)[:, :, moving]
    half = half[moving] + margin
    R_WG, p_WG = grasps.rotations, grasps.translations
    # Every moving box at every step, posed in W: (N, S, B, 3) centres and (N, S, B, 3, 3) axes.
    centers_W = np.einsum("nij,nsbj->nsbi", R_WG, centers_G) + p_WG[:, None, None, :]
    axes_W = np.einsum("nij,nsbjk->nsbik", R_WG, rotations_G)
    radius = float(np.linalg.norm(half, axis=1).max())
    _, index = tree.query(centers_W.reshape(-1, 3), k=neighbours, distance_upper_bound=radius)
    index = index.reshape(-1, neighbours)
    # Only boxes with a point within their circumscribed sphere can hold one: test those exactly.
    near = np.flatnonzero(index[:, 0] < len(points))
    box_of_row = np.tile(np.arange(len(moving)), count * steps)[near]
    candidates = index[near]
    valid = candidates < len(points)
    safe = np.where(valid, candidates, 0)
    # Each neighbour in its box's axes: inside when within the grown half extents on every axis.
    offsets = points[safe] - centers_W.reshape(-1, 3)[near][:, None, :]  # (M, k, 3)
    local = offsets @ axes_W.reshape(-1, 3, 3)[near]  # (M, k, 3): offset · each box axis
    inside_near = valid & np.all(np.abs(local) <= half[box_of_row][:, None, :], axis=-1)
    hits = np.zeros((count * steps * len(moving),), dtype=np.int64)
    part_hits = np.zeros_like(hits)
    hits[near] = inside_near.sum(axis=1)
    part_hits[near] = (inside_near & mask[safe]).sum(axis=1)
    hits = hits.reshape(count, steps, len(moving))
    part_hits = part_hits.reshape(count, steps, len(moving))
    box_source = sources[moving]
    rows = np.arange(count)
    for source, name in enumerate(SOURCES):
        boxes = np.flatnonzero(box_source == source)
        total_by_step = hits[:, :, boxes].sum(axis=2)  # (N, S): points inside this source's boxes
        part_by_step = part_hits[:, :, boxes].sum(axis=2)
        if name == "palm":
            step = np.zeros(count, dtype=np.int64)  # the palm does not move: the grasp pose
            hit_any = total_by_step[:, 0] > 0
        else:
            hit_any = (total_by_step > 0).any(axis=1)
            step = np.argmax(total_by_step > 0, axis=1)
        total, part = total_by_step[rows, step], part_by_step[rows, step]
        touches[:, source] = hit_any
        shares[:, source] = np.where(hit_any, part / np.maximum(total, 1), 0.0)
    return touches, shares
