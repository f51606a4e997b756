"""`GraspRanker`: scores grasp candidates (learned evaluator, or a geometric score), sorts and thresholds them."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from dexdrake import hand
from dexdrake.errors import DexdrakeError
from dexdrake.learning import bps as bps_module
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.learning.inference import GraspSampler
from dexdrake.perception import SegmentedCloud
from dexdrake.scenario import GraspingConfig
from dexdrake.scene_check import SceneCheckConfig, filter_world_grasps
from dexdrake.systems.grasp_generator import resolve_checkpoint

WORLD_FRAME = "world"
# x of the palm's front face in the grasp frame G (m): fingers leave the palm there.
PALM_FRONT = hand.PALM_FRONT_X
# Length scales (m) of the geometric score's centring and depth terms.
CENTRE_SCALE = 0.02
DEPTH_SCALE = 0.02
# The geometric score's default threshold: drops grasps with (almost) no object in front of the palm.
DEFAULT_GEOMETRIC_THRESHOLD = 0.01


def geometric_scores(grasps_W: GraspCandidates, cloud: SegmentedCloud, p_W_base=(0.0, 0.0, 0.0),
                     max_points: int = 1024) -> np.ndarray:
    """A geometric grasp quality in [0, 1] per grasp (N,), for ranking without a learned evaluator.

    For each grasp the cloud is expressed in the grasp frame G (+x approach; the finger opening is
    centred on the line through (0, 0, hand.OPENING_CENTER[2]) along +x). The *contact point* is the
    cloud point in front of the palm (x in [-0.01 m, fingertip reach]) nearest that line; r is its
    distance to the line, d its depth along +x, n its outward normal. The score is the product of

    * centring: exp(-(r / 2 cm)²) - the opening is centred on the surface;
    * depth: exp(-(e / 2 cm)²), e how far d lies outside [palm front face, fingertip reach - 1 cm] -
      the surface sits between the palm and the fingertips, where the fingers close on it;
    * alignment: 0.5 + 0.5·max(0, -n·x_G) - the approach is along the inward surface normal;
    * direction: 0.5 + 0.5·(1 + x_G·a)/2 with a the unit vector of (down + half the horizontal direction
      from the robot base ``p_W_base`` to the object) - approaches from above and away from the
      robot are preferred (easier to reach, clear of the table).

    A grasp with no cloud point in front of its palm scores 0. Frames: grasps and cloud in W (m). At most
    ``max_points`` cloud points are used (every k-th point of a larger cloud).
    """
    if grasps_W.frame != WORLD_FRAME:
        raise DexdrakeError(f"geometric_scores: grasps must be in the world frame, got frame '{grasps_W.frame}'")
    count = len(grasps_W)
    if count == 0 or len(cloud) == 0:
        return np.zeros(count)
    # A deterministic subset of at most max_points cloud points (every k-th) keeps this O(N · max_points).
    step = max(1, -(-len(cloud) // max_points))
    points = cloud.points_W[::step]
    normals = cloud.normals_W[::step]
    z_open = float(hand.OPENING_CENTER[2])
    reach = float(hand.FINGERTIP_REACH)
    horizontal = cloud.X_W_Centroid[:3, 3] - np.asarray(p_W_base, dtype=float)
    horizontal[2] = 0.0
    norm = np.linalg.norm(horizontal)
    horizontal = horizontal / norm if norm > 1e-9 else np.zeros(3)
    preferred = np.array([0.0, 0.0, -1.0]) + 0.5 * horizontal
    preferred /= np.linalg.norm(preferred)
    # Every grasp's frame at once: q[p, n, k] = (points[p] - t_n) · R_n[:, k], float32.
    rotations = grasps_W.rotations.astype(np.float32)
    offsets = np.einsum("nj,njk->nk", grasps_W.translations, grasps_W.rotations).astype(np.float32)
    q = np.einsum("pj,jm->pm", points.astype(np.float32),
                  rotations.transpose(1, 0, 2).reshape(3, 3 * count)).reshape(-1, count, 3)
    q -= offsets[None]
    in_front = (q[..., 0] > -0.01) & (q[..., 0] < reach)
    r = np.hypot(q[..., 1], q[..., 2] - z_open)
    r[~in_front] = np.inf
    nearest = np.argmin(r, axis=0)  # (N,) the contact point of each grasp
    columns = np.arange(count)
    r_min = r[nearest, columns].astype(np.float64)
    depth = q[nearest, columns, 0].astype(np.float64)
    x_G = grasps_W.rotations[:, :, 0]
    with np.errstate(over="ignore", invalid="ignore"):
        centring = np.exp(-(r_min / CENTRE_SCALE) ** 2)
        outside = np.maximum(0.0, np.maximum(PALM_FRONT - depth, depth - (reach - 0.01)))
        depth_term = np.exp(-(outside / DEPTH_SCALE) ** 2)
    alignment = 0.5 + 0.5 * np.maximum(0.0, -np.einsum("ni,ni->n", normals[nearest], x_G))
    direction = 0.5 + 0.25 * (1.0 + np.einsum("ni,i->n", x_G, preferred))
    scores = np.where(np.isfinite(r_min), centring * depth_term * alignment * direction, 0.0)
    return scores


class GraspRanker(LeafSystem):
    """Scores the grasp candidates, sorts them best first and drops those below a threshold.

    .. pydrake_system::

        name: GraspRanker
        input_ports:
        - grasps
        - object_cloud
        output_ports:
        - ranked_grasps

    Before scoring, the scene-consistency check (`dexdrake.scene_check`, ``scene_check``; on by
    default) drops candidates whose hand boxes, at the grasp pose or along the approach from
    ``approach_distance`` behind it, meet the cloud's RANSAC table plane, the observed cloud or the
    space its depth image shows to be occluded by other surfaces than the target's (the target's own
    shadow too with ``occluded_by_target``). ``grasps`` is a `GraspCandidates` in the world frame (X_WG, m; 12 joints, rad); ``object_cloud`` the
    `dexdrake.perception.SegmentedCloud` they were generated for. ``ranked_grasps`` holds the same
    grasps in the world frame with ``scores`` set, sorted descending, only those with score >= the
    threshold. With an evaluator checkpoint (the scenario's ``grasping.evaluator.checkpoint``) the score
    is the DexEvaluator's success probability for the cloud's BPS (centroid frame: camera axes, origin
    at the centroid) and the grasp in that frame, and the threshold is ``evaluator.threshold``. Without
    one (the heuristic default) the score is the geometric quality of `geometric_scores` (centring of the
    finger opening on the surface, contact depth between palm and fingertips, approach along the
    surface normal, approach from above and away from the robot base) in [0, 1], thresholded by
    ``geometric_threshold``. Scoring runs in a cache entry that depends only on the two inputs.
    """

    def __init__(self, *, evaluator_checkpoint=None, threshold: float = 0.5,
                 geometric_threshold: float = DEFAULT_GEOMETRIC_THRESHOLD, p_W_base=(0.0, 0.0, 0.0),
                 device: str = "cpu", base_dir=None, scene_check=None):
        super().__init__()

        self._scene_check = scene_check if scene_check is not None else SceneCheckConfig()
        self._scene_check.validate()
        self._p_W_base = np.asarray(p_W_base, dtype=float).reshape(3)
        # The evaluator's scorer-only `GraspSampler` (immutable after construction), None: geometric score.
        self._evaluator = None
        if evaluator_checkpoint is not None:
            self._evaluator = _load_evaluator(evaluator_checkpoint, device, base_dir)
        self._threshold = float(threshold if self._evaluator is not None else geometric_threshold)
        self._grasps_port = self.DeclareAbstractInputPort(
            "grasps", AbstractValue.Make(GraspCandidates.empty(frame=WORLD_FRAME)))
        self._cloud_port = self.DeclareAbstractInputPort(
            "object_cloud", AbstractValue.Make(SegmentedCloud.empty("not connected")))
        self._cache = self.DeclareCacheEntry(
            "ranked_grasps",
            ValueProducer(allocate=lambda: AbstractValue.Make(GraspCandidates.empty(frame=WORLD_FRAME)),
                          calc=self._calc),
            prerequisites_of_calc={self._grasps_port.ticket(), self._cloud_port.ticket()},
        )
        self.DeclareAbstractOutputPort(
            "ranked_grasps", lambda: AbstractValue.Make(GraspCandidates.empty(frame=WORLD_FRAME)),
            lambda context, output: output.set_value(self._cache.Eval(context)),
            prerequisites_of_calc={self._cache.ticket()})

    @property
    def threshold(self) -> float:
        """The threshold in use (evaluator probability, or geometric score without an evaluator)."""
        return self._threshold

    @property
    def uses_evaluator(self) -> bool:
        return self._evaluator is not None

    def _calc(self, context, value) -> None:
        empty = GraspCandidates.empty(frame=WORLD_FRAME)
        if not (self._grasps_port.HasValue(context) and self._cloud_port.HasValue(context)):
            value.set_value(empty)
            return
        value.set_value(self.rank(self._grasps_port.Eval(context), self._cloud_port.Eval(context)))

    def score(self, grasps_W: GraspCandidates, cloud: SegmentedCloud) -> np.ndarray:
        """(N,) scores of world-frame grasps for this cloud (evaluator probabilities or geometric scores)."""
        if grasps_W.frame != WORLD_FRAME:
            raise DexdrakeError(f"GraspRanker: grasps must be in the world frame, got frame '{grasps_W.frame}'")
        if len(grasps_W) == 0 or not cloud.ok or len(cloud) == 0:
            return np.zeros(len(grasps_W))
        if self._evaluator is None:
            return geometric_scores(grasps_W, cloud, self._p_W_base)

        try:
            features = self._evaluator.encode_centred(cloud.points_Centroid)
        except bps_module.PointCloudError:
            return np.zeros(len(grasps_W))
        return self._evaluator.score(features, grasps_W, cloud.X_W_Centroid).scores

    def rank(self, grasps_W: GraspCandidates, cloud: SegmentedCloud) -> GraspCandidates:
        """The distinct grasps scored, best first, score >= threshold (what ``ranked_grasps`` outputs)."""
        if len(grasps_W) == 0:
            return GraspCandidates.empty(frame=WORLD_FRAME)
        grasps_W = self.scene_checked(grasps_W.distinct(), cloud)
        return grasps_W.with_scores(self.score(grasps_W, cloud)).filter(threshold=self._threshold)

    def scene_checked(self, grasps_W: GraspCandidates, cloud: SegmentedCloud) -> GraspCandidates:
        """The world-frame candidates the scene check keeps for this cloud (all when it is off)."""
        return filter_world_grasps(grasps_W, cloud, self._scene_check)

    @staticmethod
    def AddToBuilder(*, builder, grasping=None, grasps_port=None, object_cloud_port=None, p_W_base=(0.0, 0.0, 0.0),
                     base_dir=None, name: str = "grasp_ranker") -> "GraspRanker":
        """Adds a GraspRanker configured from a scenario `GraspingConfig` (evaluator checkpoint and
        threshold, device) and connects the ports given. ``p_W_base``: the robot base in the world (m)."""
        grasping = grasping or GraspingConfig()
        system = builder.AddNamedSystem(name, GraspRanker(
            evaluator_checkpoint=grasping.evaluator.checkpoint, threshold=grasping.evaluator.threshold,
            p_W_base=p_W_base, device=grasping.device, base_dir=base_dir, scene_check=grasping.scene_check))
        if grasps_port is not None:
            builder.Connect(grasps_port, system.GetInputPort("grasps"))
        if object_cloud_port is not None:
            builder.Connect(object_cloud_port, system.GetInputPort("object_cloud"))
        return system


def _load_evaluator(checkpoint, device: str, base_dir):
    """The scorer-only `GraspSampler` of a DexEvaluator checkpoint folder (folded where it folds)."""
    path = resolve_checkpoint(checkpoint, base_dir)
    if not path.is_dir():
        raise DexdrakeError(
            f"evaluator checkpoint folder {path} does not exist; train one (`dexdrake train evaluator`) "
            "or set grasping.evaluator.checkpoint to null to rank by the geometric score")
    return GraspSampler(scorer=path, scorer_kind="evaluator", device=device, precision="auto")
