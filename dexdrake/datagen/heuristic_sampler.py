"""Heuristic grasp sampler (FFHNet's data pipeline) adapted to the Robotiq 3-finger hand.

FFHNet's planner puts the palm on an outward surface normal n with noise, approach = -n, and a random
preshape between open and half closed, skipping bottom faces and faces wider than the hand. Done
naively with this hand, ~90 % of samples put it inside the object or the table (measured on a prototype
of this hand): the grasp frame's origin is inside the palm, the finger opening is centred ~2 cm off the
approach axis (toward +z of the grasp frame), the palm is 13 cm wide and the fingers reach 0.156 m.
This sampler therefore:

* closes the fingers across the object's narrowest local width: the grasp frame's z (the closing
  direction, thumb at -z, scissor fingers at +z) is the tangent direction with the smallest extent of
  the object points in the hand's reach, and the face is skipped if even that is wider than the hand;
* centres the finger opening (hand.OPENING_CENTER, ~(x, 0, +0.02) in G) on the object's mid-line
  along that direction, instead of putting the grasp frame's origin on the normal;
* ties the standoff to the finger reach: the surface point sits between just in front of the palm
  face and a few centimetres inside the fingertips' reach, deeper for wide objects (the open fingers
  splay outward, so the opening is 9 cm wide at the palm and ~20 cm at the fingertips);
* orients low side grasps away from the table: it tilts the approach downward (palm up) until the
  hand's collision boxes clear the table, and drops the grasp if no tilt does;
* rejects candidates whose hand boxes (at the chosen preshape, by forward kinematics) contain object
  points, then retries with fresh noise and a fresh preshape.

Frames: O the object (or cloud) frame in which points, normals and the returned grasps are expressed;
T the table frame (z up, the table surface is z = 0); G the grasp frame ``palm_link_robotiq``. Lengths in
metres, angles in radians. Grasps are `GraspCandidates` with frame "object" (mesh) or "cloud" (cloud).
"""

from __future__ import annotations

import dataclasses as dc
import functools
import itertools

import numpy as np
from scipy.spatial import cKDTree

from dexdrake import hand
from dexdrake.errors import DexdrakeError
# The hand's collision boxes live with the hand; re-exported for the sampler's callers.
from dexdrake.hand_boxes import HandBoxes, hand_boxes  # noqa: F401
from dexdrake.hand_boxes import box_corners as _box_corners  # noqa: F401 (the tests' name)
from dexdrake.learning.grasps import GraspCandidates


@dc.dataclass
class HeuristicSamplerConfig:
    """Tunable numbers of the heuristic sampler (m, rad)."""

    # Surface points sampled from a mesh (candidate grasp points and collision/width probes).
    num_surface_points: int = 3000
    # Normals pointing down more than this (cos of the angle to -z of the table) are bottom faces.
    bottom_face_cos: float = 0.5
    # Clearance (m) between the palm's front face and the surface point, range of the standoff beyond it.
    palm_clearance: float = 0.006
    # The surface point lies at most this far (m) behind the open fingertips along the approach.
    min_finger_overlap: float = 0.03
    # The object's middle along the approach lies at most this far (m) behind the open fingertips.
    wrap_depth: float = 0.05
    # Half-width (m) of the band (along G's y) whose object points must all fit between the fingers.
    hand_half_width: float = 0.1
    # Width margin (m): local widths above hand.SPAN minus this are skipped.
    span_margin: float = 0.03
    # Half-width (m) of the slab around the grasp axis (along G's y) whose points set the local width.
    slab_half_width: float = 0.045
    # Position noise (uniform, m, per axis) and rotation noise (uniform, rad) about the approach
    # (roll) and the two other axes (pitch, yaw) (FFHNet: 0.01, 0.7, 0.3, 0.3).
    position_noise: float = 0.01
    roll_noise: float = 0.3
    tilt_noise: float = 0.15
    # Downward approach tilts (rad) tried, in order, until the hand clears the table.
    table_tilts: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75)
    # Hand-table clearance (m) and growth of the hand boxes (m) for the object-point test.
    table_clearance: float = 0.004
    collision_inflation: float = 0.002
    # Thin objects (depth along the approach below 2 * min_finger_overlap): the surface point lies at
    # most this fraction of the depth behind the open fingertips (low flat objects lying on the table
    # need the fingertips near the table, so beside the object's lower part).
    thin_overlap_fraction: float = 0.5
    # Standoffs tried per candidate orientation (a shuffled, jittered grid between palm and fingertips).
    num_standoffs: int = 6
    # Candidates tried per requested grasp before giving up.
    max_attempts_per_grasp: int = 40
    # Number of tangent directions examined for the closing axis.
    num_closing_directions: int = 12
    # Table retreat (off by default): a pose whose hand would reach below the table clearance moves back
    # along its approach until it clears, where the approach points down (its rise per metre of retreat
    # is at least ``retreat_min_rise``) and the hand's lowest point stays ``retreat_min_overlap`` (m)
    # below the grasped surface point; for flat objects and a compliant press (docs/trials.md).
    table_retreat: bool = False
    retreat_min_rise: float = 0.7
    retreat_min_overlap: float = 0.008
    # The local widths are measured on one probe per cube of this side (m; 0 for all probes). The
    # object-collision test always uses every probe.
    width_probe_voxel: float = 0.005


def _points_in_boxes(points_G: np.ndarray, centers, rotations, half_extents, margin: float) -> bool:
    """Whether any point (M, 3) lies inside any box shrunk by ``margin``."""
    for center, rotation, half in zip(centers, rotations, half_extents):
        local = (points_G - center) @ rotation
        if np.any(np.all(np.abs(local) < half - margin, axis=1)):
            return True
    return False


# --- small rotation helpers -------------------------------------------------------------------


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    x, y, z = axis
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def _orthonormalize(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    result = u @ vt
    if np.linalg.det(result) < 0:
        u[:, -1] *= -1
        result = u @ vt
    return result


def _tangent_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(normal, u)


# --- the sampler ------------------------------------------------------------------------------


@dc.dataclass(frozen=True)
class _Table:
    """The table plane in frame O: points p with up · p < height are below the table surface."""

    up_O: np.ndarray
    height: float


@dc.dataclass
class _Draws:
    """The random numbers of B candidates (drawn at once; one row per candidate)."""

    index: np.ndarray  # (B,) int, the surface point of each candidate
    angle: np.ndarray  # (B,) rad, the first closing direction tried (in the tangent basis)
    flip: np.ndarray  # (B,) bool, whether the closing direction's sign is flipped
    rpy: np.ndarray  # (B, 3) rad, the roll / pitch / yaw noise
    standoff_order: np.ndarray  # (B, S) int, the permutation of the standoff grid
    standoff_jitter: np.ndarray  # (B, S) in [-0.5, 0.5), jitter in grid steps
    noise: np.ndarray  # (B, 3) m, the position noise in O
    joints: np.ndarray  # (B, 12) rad, the preshape

    def __len__(self) -> int:
        return len(self.index)


def _random_preshapes(rng: np.random.Generator, count: int) -> np.ndarray:
    """(count, 12) preshapes, row i distributed (and, for count 1, drawn) as `hand.random_preshape`."""
    fractions = rng.uniform(0.0, 1.0, size=(count, 3))
    spread = rng.uniform(*hand.RANDOM_SCISSOR_RANGE, size=count)
    joints = hand.command_to_joints(fractions[:, 2] * hand.COMMAND_HALF_CLOSED, fractions[:, 0] * hand.COMMAND_HALF_CLOSED,
                                    fractions[:, 1] * hand.COMMAND_HALF_CLOSED, hand.SCISSOR_BASIC)
    names = list(hand.JOINT_NAMES)
    joints[:, names.index(hand.SCISSOR_JOINTS[0])] = spread
    joints[:, names.index(hand.SCISSOR_JOINTS[1])] = -spread
    return hand.clip_to_limits(joints)


def _draw(rng: np.random.Generator, candidates: np.ndarray, count: int, config: HeuristicSamplerConfig) -> _Draws:
    S = config.num_standoffs
    return _Draws(
        index=candidates[rng.integers(len(candidates), size=count)],
        angle=rng.uniform(0.0, np.pi, size=count),
        flip=rng.random(count) < 0.5,
        rpy=rng.uniform(-1.0, 1.0, size=(count, 3)) * [config.roll_noise, config.tilt_noise, config.tilt_noise],
        standoff_order=rng.permuted(np.tile(np.arange(S), (count, 1)), axis=1),
        standoff_jitter=rng.uniform(-0.5, 0.5, size=(count, S)),
        noise=rng.uniform(-config.position_noise, config.position_noise, size=(count, 3)),
        joints=_random_preshapes(rng, count))


def _axis_rotations(axis: int, angles: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations by ``angles`` (N,) about coordinate axis 0, 1 or 2."""
    c, s = np.cos(angles), np.sin(angles)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.zeros((len(angles), 3, 3))
    R[:, axis, axis] = 1.0
    R[:, i, i], R[:, i, j], R[:, j, i], R[:, j, j] = c, -s, s, c
    return R


def _batch_axis_angle(axes: np.ndarray, angle: float) -> np.ndarray:
    """(N, 3, 3) rotations by ``angle`` about the (N, 3) axes (normalised here)."""
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    K = np.zeros((len(axes), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
    K = K - np.swapaxes(K, 1, 2)
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def _batch_orthonormalize(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    flip = np.linalg.det(u @ vt) < 0
    u[flip, :, -1] *= -1
    return u @ vt


def _batch_tangent_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(normals, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(normals, u)


# Rejection codes of `_evaluate` (0: accepted).
_REASONS = ("accepted", "nothing_in_reach", "too_wide", "table", "object")
_ACCEPTED, _NOTHING_IN_REACH, _TOO_WIDE, _TABLE, _OBJECT = range(5)
_CHUNK = 32  # candidates per chunk of the closing-direction search (bounds (chunk, points, directions) arrays)


@functools.lru_cache(maxsize=8)
def _direction_table(count: int) -> tuple[np.ndarray, np.ndarray]:
    """(count, 2) float32 rows mapping tangent coordinates (a, b) to along z_k and along y_k (up to
    sign) for the closing directions at angles k pi / count."""
    angles = np.arange(count) * np.pi / count
    c, s = np.cos(angles), np.sin(angles)
    return np.stack([c, s], axis=1).astype(np.float32), np.stack([-s, c], axis=1).astype(np.float32)


def _closing_directions(p_O, n_O, angle0, probes_O, config):
    """The closing-direction search for B candidates at surface points p_O (B, 3) with normals n_O.

    Returns (code (B,) int: 0, _NOTHING_IN_REACH or _TOO_WIDE; z_O (B, 3) the chosen closing
    direction; mid (B,) the object's mid-line along it, m; object_depth (B,) the slab's deepest point
    along the approach -n, m). Same rules as the per-candidate search: among the directions whose
    hand-wide band fits max_width, the one with the narrowest slab.
    """
    reach = float(hand.FINGERTIP_REACH)
    palm_front = hand.PALM_FRONT_X
    max_width = float(hand.SPAN) - config.span_margin
    D = config.num_closing_directions
    count = len(p_O)
    u_O, v_O = _batch_tangent_basis(n_O)
    code = np.zeros(count, dtype=int)
    z_O = np.zeros((count, 3))
    mid = np.zeros(count)
    object_depth = np.zeros(count)
    for start in range(0, count, _CHUNK):
        sl = slice(start, min(start + _CHUNK, count))
        relative = probes_O[None, :, :] - p_O[sl, None, :]  # (b, P, 3)
        depth = -np.einsum("bpi,bi->bp", relative, n_O[sl])  # along the approach x = -n
        in_reach = (depth > -0.01) & (depth < reach - palm_front)
        # Tangent coordinates in the basis rotated by each candidate's first angle, so that direction
        # k (angle0 + k pi / D) is the same fixed rotation for every candidate: one matmul each.
        c0, s0 = np.cos(angle0[sl])[:, None, None], np.sin(angle0[sl])[:, None, None]
        first = c0 * u_O[sl, None, :] + s0 * v_O[sl, None, :]
        second = c0 * v_O[sl, None, :] - s0 * u_O[sl, None, :]
        basis = np.concatenate([first, second], axis=1)  # (b, 2, 3)
        ab = np.einsum("bji,bpi->bjp", basis, relative).astype(np.float32)  # (b, 2, P)
        along = np.einsum("dj,bjp->bdp", _direction_table(D)[0], ab)  # (b, D, P): the point along z
        across = np.abs(np.einsum("dj,bjp->bdp", _direction_table(D)[1], ab))  # |along y = z x x|
        reach3 = in_reach[:, None, :]
        slab = reach3 & (across < config.slab_half_width)
        band = reach3 & (across < config.hand_half_width)
        high = np.where(slab, along, -np.inf).max(axis=2).astype(float)  # (b, D)
        low = np.where(slab, along, np.inf).min(axis=2).astype(float)
        band_width = (np.where(band, along, -np.inf).max(axis=2) - np.where(band, along, np.inf).min(axis=2)).astype(float)
        angles = angle0[sl, None] + np.arange(D) * np.pi / D  # (b, D)
        valid = np.isfinite(high) & (band_width <= max_width)
        width = np.where(valid, high - low, np.inf)
        best = np.argmin(width, axis=1)
        rows = np.arange(len(best))
        best_width = width[rows, best]
        chunk_code = np.where(best_width > max_width, _TOO_WIDE, 0)  # also: no valid direction
        chunk_code[~in_reach.any(axis=1)] = _NOTHING_IN_REACH
        code[sl] = chunk_code
        best_angle = angles[rows, best]
        z_O[sl] = np.cos(best_angle)[:, None] * u_O[sl] + np.sin(best_angle)[:, None] * v_O[sl]
        mid[sl] = np.where(chunk_code == 0, 0.5 * (high[rows, best] + low[rows, best]), 0.0)
        best_slab = slab[rows, best, :]
        object_depth[sl] = np.where(best_slab, depth, -np.inf).max(axis=1)
    return code, z_O, mid, object_depth


def _evaluate(draws: _Draws, points_O, normals_O, probes_O, levels, table: _Table | None,
              config: HeuristicSamplerConfig):
    """Decide B candidates at once. -> (code (B,) int, R_OG (B, 3, 3), p_OG (B, 3)).

    ``code`` is _ACCEPTED or the rejection reason (index into _REASONS); the pose is valid where
    accepted. ``probes_O`` are the width probes; ``levels`` is `_probe_levels(probes_O)`: (cKDTree, probes) pairs, coarse subsets first,
    all probes last.
    """
    count = len(draws)
    boxes = hand_boxes()
    opening_z = float(hand.OPENING_CENTER[2])
    palm_front = hand.PALM_FRONT_X
    reach = float(hand.FINGERTIP_REACH)
    p_O, n_O = points_O[draws.index], normals_O[draws.index]
    code, z_O, mid, object_depth = _closing_directions(p_O, n_O, draws.angle, probes_O, config)
    R_OG = np.zeros((count, 3, 3))
    p_OG = np.zeros((count, 3))
    live = np.flatnonzero(code == 0)
    if len(live) == 0:
        return code, R_OG, p_OG
    # The frame: x the approach -n, z the closing direction (random sign), then roll / pitch / yaw noise.
    x_O = -n_O[live]
    sign = np.where(draws.flip[live], -1.0, 1.0)
    z = z_O[live] * sign[:, None]
    m = mid[live] * sign
    R = np.stack([x_O, np.cross(z, x_O), z], axis=2)
    rpy = draws.rpy[live]
    R = R @ _axis_rotations(0, rpy[:, 0]) @ _axis_rotations(1, rpy[:, 1]) @ _axis_rotations(2, rpy[:, 2])
    # Standoffs: a shuffled, jittered grid between low and high (see the module docstring).
    depth = object_depth[live]
    low = np.maximum(palm_front + config.palm_clearance, reach - 0.5 * depth - config.wrap_depth)
    high = np.maximum(low, reach - np.minimum(config.min_finger_overlap,
                                              config.thin_overlap_fraction * np.maximum(depth, 0.0)))
    S = config.num_standoffs
    step = (high - low) / max(S - 1, 1)
    standoffs = low[:, None] + draws.standoff_order[live] * step[:, None]  # linspace(low, high, S), permuted
    standoffs = np.clip(standoffs + draws.standoff_jitter[live] * step[:, None], low[:, None], high[:, None])
    target = p_O[live] + m[:, None] * R[:, :, 2]
    noise = draws.noise[live]
    centers_G, rotations_G, half = boxes.boxes_batch(draws.joints[live])
    L = len(live)
    # Poses in the tried order: tilt-major, standoff-minor. (L, T, 3, 3) rotations, (L, T, S, 3) origins.
    tilts = config.table_tilts if table is not None else (0.0,)
    T = len(tilts)
    R_tilted = np.repeat(R[:, None], T, axis=1)
    tilt_ok = np.ones((L, T), dtype=bool)
    if table is not None:
        horizontal = np.cross(R[:, :, 0], table.up_O)
        vertical = np.linalg.norm(horizontal, axis=1) < 1e-6  # cannot be tilted away from the table
        safe = np.where(vertical[:, None], [[1.0, 0.0, 0.0]], horizontal)
        for t, tilt in enumerate(tilts):
            if tilt > 0.0:
                R_tilted[:, t] = _batch_orthonormalize(_batch_axis_angle(safe, -tilt) @ R)
                tilt_ok[:, t] = ~vertical
    offsets_G = np.zeros((L, S, 3))
    offsets_G[:, :, 0] = standoffs
    offsets_G[:, :, 2] = opening_z
    origins = (target + noise)[:, None, None, :] - np.einsum("ltij,lsj->ltsi", R_tilted, offsets_G)  # (L, T, S, 3)
    ok = np.repeat(tilt_ok[:, :, None], S, axis=2)
    if table is not None:
        corners_G = _box_corners_batch(centers_G, rotations_G, half)  # (L, 8K, 3)
        up_G = np.einsum("ltij,i->ltj", R_tilted, table.up_O)  # the table's up in each tilted G
        lowest_G = np.einsum("lcj,ltj->ltc", corners_G, up_G).min(axis=2)  # (L, T)
        lowest = origins @ table.up_O + lowest_G[:, :, None]
        if config.table_retreat:
            lowest = _retreat_from_table(origins, lowest, R_tilted, target + noise, table, config)
        ok &= lowest >= table.height + config.table_clearance - 1e-9
    ok = ok.reshape(L, T * S)
    origins = origins.reshape(L, T * S, 3)
    # Object collisions: each candidate's table-clear poses in order, in vectorised rounds; the
    # first pose whose boxes hold no probe wins.
    result = np.full(L, _TABLE)
    chosen = np.full(L, -1)
    pointer = np.where(ok.any(axis=1), ok.argmax(axis=1), -1)
    result[pointer >= 0] = _OBJECT
    while True:
        pending = np.flatnonzero(pointer >= 0)
        if len(pending) == 0:
            break
        pose = pointer[pending]
        R_try = R_tilted[pending, pose // S]
        p_try = origins[pending, pose]
        hit = np.zeros(len(pending), dtype=bool)
        for level_tree, level_probes in levels:  # coarse subsets first: a hit there is a hit
            open_ = np.flatnonzero(~hit)
            if len(open_) == 0:
                break
            hit[open_] = _probes_in_boxes(level_tree, level_probes, R_try[open_], p_try[open_],
                                          centers_G[pending[open_]], rotations_G[pending[open_]], half,
                                          config.collision_inflation)
        clear = pending[~hit]
        chosen[clear] = pointer[clear]
        result[clear] = _ACCEPTED
        pointer[clear] = -1
        blocked = pending[hit]
        later = ok[blocked].copy()
        later[np.arange(T * S)[None, :] <= pointer[blocked, None]] = False
        pointer[blocked] = np.where(later.any(axis=1), later.argmax(axis=1), -1)
    code[live] = result
    accepted = np.flatnonzero(result == _ACCEPTED)
    R_OG[live[accepted]] = R_tilted[accepted, chosen[accepted] // S]
    p_OG[live[accepted]] = origins[accepted, chosen[accepted]]
    return code, R_OG, p_OG


def _retreat_from_table(origins, lowest, R_tilted, targets, table: _Table, config: HeuristicSamplerConfig):
    """Move the poses whose hand would reach below the table clearance back along their approach until
    it clears (``origins`` (L, T, S, 3) updated in place), where the approach points down steeply enough
    and the hand's lowest point still lies ``retreat_min_overlap`` below the grasped surface point
    (``targets`` (L, 3)). -> the new lowest heights (L, T, S) of the hand boxes along the table's up (m);
    the rest stay as they were.

    For low, flat objects: with a compliant press (`LiftTrialConfig.press_depth`) fingertips that start
    just above the table are pressed onto it and slide under the object's sides as the fingers close."""
    rise_per_metre = -np.einsum("lti,i->lt", R_tilted[:, :, :, 0], table.up_O)[:, :, None]  # up per m of retreat
    deficit = table.height + config.table_clearance - lowest
    steep = rise_per_metre >= config.retreat_min_rise
    retreat = np.where((deficit > 0.0) & steep, deficit / np.where(steep, rise_per_metre, 1.0), 0.0)
    overlap = (targets @ table.up_O)[:, None, None] - (lowest + retreat * rise_per_metre)
    retreat = np.where(overlap >= config.retreat_min_overlap, retreat, 0.0)
    origins -= retreat[..., None] * R_tilted[:, :, None, :, 0]
    return lowest + retreat * rise_per_metre


def _box_corners_batch(centers, rotations, half_extents) -> np.ndarray:
    """(N, 8K, 3) corners of N sets of K boxes (centers (N, K, 3), rotations (N, K, 3, 3), half (K, 3))."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    corners = centers[:, :, None, :] + np.einsum("nkij,kmj->nkmi", rotations, signs[None] * half_extents[:, None])
    return corners.reshape(len(centers), -1, 3)


def _probes_in_boxes(tree, probes_O, R_OG, p_OG, centers_G, rotations_G, half_extents, inflation: float) -> np.ndarray:
    """Whether any probe lies inside any of the hand's boxes grown by ``inflation``, for N poses at once.

    R_OG (N, 3, 3), p_OG (N, 3): the grasp frames; centers_G (N, K, 3), rotations_G (N, K, 3, 3): the
    boxes in G at each pose's joints; half_extents (K, 3). Candidate probes come from the KD-tree
    (the box's circumscribed sphere), then the exact box test. -> (N,) bool.
    """
    count, K = centers_G.shape[:2]
    grown = half_extents + inflation
    centers_O = np.einsum("nij,nkj->nki", R_OG, centers_G) + p_OG[:, None, :]
    rotations_O = np.einsum("nij,nkjl->nkil", R_OG, rotations_G)
    radii = np.broadcast_to(np.linalg.norm(grown, axis=1), (count, K))
    neighbours = tree.query_ball_point(centers_O.reshape(-1, 3), radii.reshape(-1), return_sorted=False)
    lengths = np.fromiter((len(found) for found in neighbours), dtype=int, count=count * K)
    if lengths.sum() == 0:
        return np.zeros(count, dtype=bool)
    box = np.repeat(np.arange(count * K), lengths)
    point = np.fromiter(itertools.chain.from_iterable(neighbours), dtype=int, count=int(lengths.sum()))
    local = np.einsum("mi,mij->mj", probes_O[point] - centers_O.reshape(-1, 3)[box], rotations_O.reshape(-1, 3, 3)[box])
    inside = np.all(np.abs(local) < np.tile(grown, (count, 1))[box], axis=1)
    hit = np.zeros(count, dtype=bool)
    hit[box[inside] // K] = True
    return hit


def _voxel_subset(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of one point (the first) per occupied cube of side ``voxel`` (m)."""
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


def _probe_levels(probes_O: np.ndarray) -> list:
    """(cKDTree, probes) for the collision test: subsets of the probes (one per 2 cm, then 1 cm
    cube) and then all of them. A candidate pose hit by a subset's points is hit; only poses clear
    of every subset are tested against all probes, which gives the same answer as testing all."""
    levels = []
    for voxel in (0.02, 0.01):
        subset = probes_O[_voxel_subset(probes_O, voxel)]
        if len(subset) < 0.5 * len(probes_O):
            levels.append((cKDTree(subset), subset))
    levels.append((cKDTree(probes_O), probes_O))
    return levels


def _sample(points_O, normals_O, probes_O, num_grasps: int, rng: np.random.Generator, table: _Table | None,
            frame: str, config: HeuristicSamplerConfig, diagnostics: dict | None = None,
            anchors: np.ndarray | None = None) -> GraspCandidates:
    """Draw candidates in vectorised rounds until ``num_grasps`` are accepted or the attempts run out.
    ``anchors`` (bool, one per point): draw the grasped surface point among these only.

    Candidates are decided in draw order, so the result is what a one-by-one loop over the same draws
    would keep; only the draws up to the last grasp kept count as attempts (and in ``diagnostics``).
    """
    if num_grasps < 0:
        raise DexdrakeError(f"num_grasps must be >= 0, got {num_grasps}")
    if num_grasps == 0 or len(points_O) == 0:
        return GraspCandidates.empty(frame)
    rejected = diagnostics if diagnostics is not None else {}
    for reason in _REASONS[1:]:
        rejected.setdefault(reason, 0)
    candidates = np.arange(len(points_O)) if anchors is None else np.flatnonzero(anchors)
    if table is not None:
        facing_down = normals_O[candidates] @ table.up_O < -config.bottom_face_cos
        candidates = candidates[~facing_down]
    if len(candidates) == 0:
        return GraspCandidates.empty(frame)
    levels = _probe_levels(probes_O)
    width_probes_O = probes_O if config.width_probe_voxel <= 0 else probes_O[_voxel_subset(probes_O, config.width_probe_voxel)]
    rotations, translations, joints = [], [], []
    attempts, kept = 0, 0
    max_attempts = config.max_attempts_per_grasp * num_grasps
    tried, accepted_so_far = 0, 0
    while kept < num_grasps and attempts < max_attempts:
        needed = num_grasps - kept
        rate = max((accepted_so_far + 1) / (tried + 2), 0.02)  # acceptance rate so far (prior 1 in 2)
        count = int(min(max(np.ceil(1.1 * needed / rate), 16), 4096, max_attempts - attempts))
        draws = _draw(rng, candidates, count, config)
        code, R_OG, p_OG = _evaluate(draws, points_O, normals_O, width_probes_O, levels, table, config)
        tried += count
        accepted = np.flatnonzero(code == _ACCEPTED)
        accepted_so_far += len(accepted)
        take = accepted[:needed]
        used = count if len(take) < needed else int(take[-1]) + 1
        attempts += used
        for reason_code in range(1, len(_REASONS)):
            rejected[_REASONS[reason_code]] += int(np.sum(code[:used] == reason_code))
        rotations.append(R_OG[take])
        translations.append(p_OG[take])
        joints.append(draws.joints[take])
        kept += len(take)
    if kept == 0:
        return GraspCandidates.empty(frame)
    return GraspCandidates.unscored(np.concatenate(rotations), np.concatenate(translations), np.concatenate(joints),
                                    frame=frame)


def sample_surface(mesh, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted random surface points (count, 3) and their face normals (count, 3) of a trimesh."""
    areas = np.asarray(mesh.area_faces, dtype=float)
    if len(areas) == 0 or areas.sum() <= 0:
        raise DexdrakeError("the object's surface mesh has no area; pass a closed, non-degenerate mesh")
    faces = rng.choice(len(areas), size=count, p=areas / areas.sum())
    r1, r2 = rng.random(count), rng.random(count)
    flip = r1 + r2 > 1
    r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
    triangles = np.asarray(mesh.triangles)[faces]
    points = triangles[:, 0] + r1[:, None] * (triangles[:, 1] - triangles[:, 0]) + r2[:, None] * (
        triangles[:, 2] - triangles[:, 0])
    return points, np.asarray(mesh.face_normals)[faces]


def sample_grasps_on_mesh(mesh, num_grasps: int, rng: np.random.Generator, X_TO: np.ndarray | None = None,
                          config: HeuristicSamplerConfig | None = None, diagnostics: dict | None = None
                          ) -> GraspCandidates:
    """Heuristic grasps on a surface mesh (trimesh, frame O) -> GraspCandidates in frame "object".

    ``X_TO`` (4x4), when given, is the object's pose in a table frame T (z up, surface z = 0): grasps
    from below the table, bottom faces and grasps whose hand would hit the table are avoided. Returns
    at most ``num_grasps`` grasps (fewer if the object offers no feasible ones). ``diagnostics``, when
    given, receives counts of rejected candidates per reason.
    """
    config = config or HeuristicSamplerConfig()
    points, normals = sample_surface(mesh, config.num_surface_points, rng)
    table = None
    if X_TO is not None:
        X_TO = np.asarray(X_TO, dtype=float)
        up_O = X_TO[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        # z_T(p) = up_O · p + z_T(origin of O), so the surface z_T = 0 is up_O · p = -X_TO[2, 3].
        table = _Table(up_O=up_O, height=-float(X_TO[2, 3]))
    return _sample(points, normals, points, num_grasps, rng, table, "object", config, diagnostics)


def estimate_normals(points: np.ndarray, radius: float = 0.01, max_neighbours: int = 30) -> np.ndarray:
    """Unit normals (N, 3) for a point cloud with open3d, oriented away from the cloud's centroid."""
    import open3d as o3d  # noqa: PLC0415 (heavy: one function needs it, as in perception)

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=float)))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_neighbours))
    normals = np.asarray(cloud.normals).copy()
    outward = np.einsum("ij,ij->i", normals, points - points.mean(axis=0)) < 0
    normals[outward] *= -1
    return normals


def sample_grasps_on_cloud(points: np.ndarray, normals: np.ndarray | None = None, num_grasps: int = 100,
                           rng: np.random.Generator | None = None, table_height: float | None = None,
                           config: HeuristicSamplerConfig | None = None, diagnostics: dict | None = None,
                           anchors: np.ndarray | None = None) -> GraspCandidates:
    """Heuristic grasps on an object point cloud (N, 3) with outward normals -> frame "cloud".

    The cloud's frame must have z up when ``table_height`` (the table surface's z, m) is given.
    Normals are estimated with open3d (oriented away from the centroid) when not given. ``anchors``
    (N,) bool: every grasp is aimed at one of these points (e.g. an object part's), while the whole
    cloud still decides the hand's width and clearance.
    """
    config = config or HeuristicSamplerConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 10:
        raise DexdrakeError(f"a point cloud must be (N, 3) with N >= 10, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise DexdrakeError("the point cloud contains NaN or inf; remove invalid points first")
    if normals is None:
        normals = estimate_normals(points)
    normals = np.asarray(normals, dtype=float)
    if normals.shape != points.shape:
        raise DexdrakeError(f"normals must match the points' shape {points.shape}, got {normals.shape}")
    normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    if anchors is not None:
        anchors = np.asarray(anchors, dtype=bool).reshape(-1)
        if anchors.shape != (len(points),):
            raise DexdrakeError(f"anchors must be one flag per point ({len(points)}), got shape {anchors.shape}")
    table = None if table_height is None else _Table(up_O=np.array([0.0, 0.0, 1.0]), height=float(table_height))
    return _sample(points, normals, points, num_grasps, rng, table, "cloud", config, diagnostics, anchors)


@dc.dataclass(frozen=True)
class PlannedTrial:
    """One heuristic grasp and the scene it is tried in: stable pose index, yaw (rad), X_OG, joints."""

    stable_pose_index: int
    yaw: float
    X_OG: np.ndarray
    joints: np.ndarray


def plan_heuristic_trials(obj, num_trials: int, seed: int = 0,
                          config: HeuristicSamplerConfig | None = None) -> list[PlannedTrial]:
    """``num_trials`` heuristic grasps on ``obj`` (an ObjectModel), each with a stable pose drawn by
    its probability and a uniform yaw. Deterministic in ``seed``; fewer when the object offers none."""
    rng = np.random.default_rng(seed)
    poses = obj.stable_poses()
    if not poses:
        raise DexdrakeError(f"object {obj.name!r} has no stable pose on a table")
    probabilities = np.array([probability for _, probability in poses], dtype=float)
    probabilities = probabilities / probabilities.sum()
    pose_indices = rng.choice(len(poses), size=num_trials, p=probabilities)
    mesh = obj.surface_mesh()
    planned = []
    for pose_index in sorted(set(pose_indices.tolist())):
        count = int(np.sum(pose_indices == pose_index))
        grasps = sample_grasps_on_mesh(mesh, count, rng, X_TO=poses[pose_index][0], config=config)
        for i in range(len(grasps)):
            planned.append(PlannedTrial(pose_index, float(rng.uniform(0.0, 2.0 * np.pi)), grasps.poses[i],
                                        grasps.joints[i]))
    order = rng.permutation(len(planned))
    return [planned[i] for i in order]
