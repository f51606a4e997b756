"""`AffordanceFilter`: keeps the grasps on the object part that suits a task (DexAfford-Prompt in the diagram)."""

from __future__ import annotations

import dataclasses as dc
import typing

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer
from pydrake.systems.sensors import ImageLabel16I, ImageRgba8U

from dexdrake.affordance.config import DEFAULT_NUM_NEAREST, FILTERS, PART_CROP_HALF_WIDTH, AffordanceConfig
from dexdrake.affordance.knn import filter_grasps
from dexdrake.affordance.part_grasps import part_grasps
from dexdrake.affordance.segmentation import PartLabels, merge_part_labels
from dexdrake.affordance.stage import AffordanceChoice, AffordanceStage, TargetInfo
from dexdrake.errors import DexdrakeError
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.perception import SegmentedCloud
from dexdrake.scene_check import SceneCheckConfig, filter_world_grasps


@dc.dataclass(frozen=True, eq=False)
class PartSelection:
    """A task / part choice made outside the diagram (e.g. by a real segmenter).

    ``task`` (e.g. "hand over") and ``part`` (e.g. "head") name the choice; ``part_points_W`` (P, 3)
    are the chosen part's points in the world frame (m), e.g. a part mask projected onto the cloud.
    Without part points the filter does not use it (the names alone select nothing).
    """

    task: typing.Optional[str] = None
    part: typing.Optional[str] = None
    part_points_W: typing.Optional[np.ndarray] = None

    def __post_init__(self):
        if self.part_points_W is not None:
            points = np.array(self.part_points_W, dtype=np.float64).reshape(-1, 3)
            points.setflags(write=False)
            object.__setattr__(self, "part_points_W", points)


@dc.dataclass(frozen=True, eq=False)
class AffordanceResult:
    """What the filter did: the stage's choice (or None), the kept grasps' costs, the filter and a line."""

    choice: typing.Optional[AffordanceChoice] = None
    costs: np.ndarray = dc.field(default_factory=lambda: np.zeros(0))
    method: str = "palm"
    num_in: int = 0
    num_kept: int = 0
    message: str = "no task: every grasp passes"

    def summary(self) -> dict | None:
        """The JSON-ready report (`dexdrake run --json` "affordance"), None when no task was set."""
        if self.choice is None:
            return None
        summary = self.choice.summary()
        summary.update({"filter": self.method, "candidates_in": self.num_in, "kept": self.num_kept,
                        "message": self.message})
        return summary


def keep_nearest_to_part(grasps: GraspCandidates, part_points_W: np.ndarray, num_nearest: int = DEFAULT_NUM_NEAREST,
                         p_W_object: np.ndarray | None = None,
                         crop_half_width: float = PART_CROP_HALF_WIDTH) -> GraspCandidates:
    """The paper's KNN step: the ``num_nearest`` grasps whose palm position is nearest the part points'
    centroid (squared distance), nearest first, after the crop around ``p_W_object``
    (`dexdrake.affordance.knn.filter_grasps` with method "palm")."""
    kept, _ = filter_grasps(grasps, part_points_W, method="palm", num_nearest=num_nearest, p_W_object=p_W_object,
                            crop_half_width=crop_half_width)
    return kept


class AffordanceFilter(LeafSystem):
    """Keeps the k grasps on the object part that suits the task; passes everything through without one.

    .. pydrake_system::

        name: AffordanceFilter
        input_ports:
        - grasps
        - part_selection (optional)
        - object_cloud (optional)
        - label_image (optional)
        - part_mask (optional)
        - rgb_image (optional)
        output_ports:
        - grasps
        - affordance
        - part_labels_merged

    ``grasps`` in and out are `GraspCandidates` in the world frame (X_WG, m). With a ``stage`` (an
    `AffordanceStage`: the scenario's task and backends for the target), the stage names the object
    (from ``rgb_image`` for the openai namer), chooses the part and segments it from ``label_image``
    (the station's per-part render labels) or ``part_mask`` / a mask file, projecting the mask onto
    ``object_cloud``; the part points are cropped to ±0.2 m (per axis) of the cloud's centroid and the
    ``num_nearest`` (the paper's k = 30) grasps of least cost (``method``: the paper's "palm",
    "contact" or "closing", `dexdrake.affordance.knn`) are kept, least first. Before the k are chosen,
    repeated candidates count once and, with ``scene_check`` enabled (the GraspRanker's check, the same
    config), those the scene check rejects are dropped: the k are chosen among grasps the ranker keeps.
    With ``part_samples``, that many heuristic grasps aimed at the stage's part points (seeded by
    ``seed``; `dexdrake.affordance.part_grasps`) join the input's candidates first. A ``part_selection``
    with part points (from outside the diagram, without a mask over the cloud, so no part-aimed grasps)
    takes precedence over the stage. Neither: the output is the input.
    ``affordance`` is an `AffordanceResult` (the choice and why, the costs). ``part_labels_merged`` is
    ``label_image`` with every part label turned back into its body's index (what `ObjectCloud`
    segments by). The stage's answer lives in a cache entry that depends on the cloud and the images
    only, so new grasps do not re-ask a backend; the outputs recompute only when an input changes.
    """

    def __init__(self, *, num_nearest: int = DEFAULT_NUM_NEAREST, method: str = "palm",
                 crop_half_width: float = PART_CROP_HALF_WIDTH, stage: AffordanceStage | None = None,
                 part_labels: PartLabels | None = None, image_size: tuple[int, int] = (1, 1),
                 scene_check: SceneCheckConfig | None = None, part_samples: int = 0, seed: int = 0):
        super().__init__()
        if int(num_nearest) < 1:
            raise DexdrakeError(f"AffordanceFilter: num_nearest must be >= 1, got {num_nearest}")
        if method not in FILTERS:
            raise DexdrakeError(f"AffordanceFilter: method must be one of {', '.join(FILTERS)}, got '{method}'")
        self._num_nearest = int(num_nearest)
        self._method = method
        self._crop = float(crop_half_width)
        self._scene_check = scene_check or SceneCheckConfig(enabled=False)
        if int(part_samples) < 0:
            raise DexdrakeError(f"AffordanceFilter: part_samples must be >= 0, got {part_samples}")
        self._part_samples = int(part_samples)
        self._seed = int(seed)
        self._stage = stage
        self._part_labels = part_labels or PartLabels()
        width, height = image_size
        self._grasps_port = self.DeclareAbstractInputPort(
            "grasps", AbstractValue.Make(GraspCandidates.empty(frame="world")))
        self._selection_port = self.DeclareAbstractInputPort("part_selection", AbstractValue.Make(PartSelection()))
        self._cloud_port = self.DeclareAbstractInputPort(
            "object_cloud", AbstractValue.Make(SegmentedCloud.empty("not connected")))
        self._label_port = self.DeclareAbstractInputPort("label_image", AbstractValue.Make(ImageLabel16I(width, height)))
        self._mask_port = self.DeclareAbstractInputPort("part_mask", AbstractValue.Make(np.zeros((0, 0), bool)))
        self._rgb_port = self.DeclareAbstractInputPort("rgb_image", AbstractValue.Make(ImageRgba8U(width, height)))
        image_tickets = {self._cloud_port.ticket(), self._label_port.ticket(), self._mask_port.ticket(),
                         self._rgb_port.ticket()}
        self._choice_cache = self.DeclareCacheEntry(
            "affordance_choice",
            ValueProducer(allocate=lambda: AbstractValue.Make(_NoChoice()), calc=self._calc_choice),
            prerequisites_of_calc=image_tickets)
        tickets = image_tickets | {self._grasps_port.ticket(), self._selection_port.ticket()}
        self._result_cache = self.DeclareCacheEntry(
            "affordance_result",
            ValueProducer(allocate=lambda: AbstractValue.Make((GraspCandidates.empty(frame="world"), AffordanceResult())),
                          calc=self._calc_result),
            prerequisites_of_calc=tickets | {self._choice_cache.ticket()})
        self.DeclareAbstractOutputPort(
            "grasps", lambda: AbstractValue.Make(GraspCandidates.empty(frame="world")),
            lambda context, output: output.set_value(self._result_cache.Eval(context)[0]),
            prerequisites_of_calc={self._result_cache.ticket()})
        self.DeclareAbstractOutputPort(
            "affordance", lambda: AbstractValue.Make(AffordanceResult()),
            lambda context, output: output.set_value(self._result_cache.Eval(context)[1]),
            prerequisites_of_calc={self._result_cache.ticket()})
        self.DeclareAbstractOutputPort(
            "part_labels_merged", lambda: AbstractValue.Make(ImageLabel16I(width, height)), self._calc_merged,
            prerequisites_of_calc={self._label_port.ticket()})

    @property
    def stage(self) -> AffordanceStage | None:
        return self._stage

    def _calc_merged(self, context, output) -> None:
        image = self._label_port.Eval(context)
        merged = ImageLabel16I(image.width(), image.height())
        merged.mutable_data[:] = merge_part_labels(image.data, self._part_labels)
        output.set_value(merged)

    def _calc_choice(self, context, cache_value) -> None:
        if self._stage is None:
            cache_value.set_value(_NoChoice())
            return
        cloud = self._cloud_port.Eval(context) if self._cloud_port.HasValue(context) else None
        labels = self._label_port.Eval(context).data[:, :, 0] if self._label_port.HasValue(context) else None
        mask = self._mask_port.Eval(context) if self._mask_port.HasValue(context) else None
        rgb = self._rgb_port.Eval(context).data if self._rgb_port.HasValue(context) else None
        cache_value.set_value(self._stage.select(cloud, labels, mask, rgb))

    def _calc_result(self, context, cache_value) -> None:
        grasps = self._grasps_port.Eval(context) if self._grasps_port.HasValue(context) else \
            GraspCandidates.empty(frame="world")
        selection = self._selection_port.Eval(context) if self._selection_port.HasValue(context) else None
        cloud = self._cloud_port.Eval(context) if self._cloud_port.HasValue(context) else None
        p_W_object = cloud.X_W_Centroid[:3, 3] if cloud is not None and cloud.ok else None
        if selection is not None and selection.part_points_W is not None and len(selection.part_points_W):
            candidates, checked = self._checked(grasps, cloud)
            kept, costs = filter_grasps(candidates, selection.part_points_W, method="palm",
                                        num_nearest=self._num_nearest, p_W_object=p_W_object,
                                        crop_half_width=self._crop)
            cache_value.set_value((kept, AffordanceResult(None, costs, "palm", len(grasps), len(kept),
                                                          f"part points from the part_selection port; {checked}")))
            return
        choice = self._choice_cache.Eval(context)
        if isinstance(choice, _NoChoice):
            cache_value.set_value((grasps, AffordanceResult(num_in=len(grasps), num_kept=len(grasps))))
            return
        if len(choice.part_points_W) == 0:
            message = f"{choice.status}; every grasp passes"
            cache_value.set_value((grasps, AffordanceResult(choice, np.zeros(len(grasps)), self._method, len(grasps),
                                                            len(grasps), message)))
            return
        if self._part_samples:
            aimed = part_grasps(cloud.points_W, choice.part_mask, self._part_samples,
                                np.random.default_rng(self._seed), normals_W=cloud.normals_W,
                                table_height=cloud.table_height)
            grasps = GraspCandidates.concatenate([grasps, aimed]) if len(aimed) else grasps
        candidates, checked = self._checked(grasps, cloud)
        kept, costs = filter_grasps(candidates, choice.part_points_W, method=self._method,
                                    num_nearest=self._num_nearest, object_points_W=cloud.points_W,
                                    part_mask=choice.part_mask, p_W_object=p_W_object, crop_half_width=self._crop)
        message = (f"task '{choice.task}' -> part '{choice.part}' of '{choice.object}': kept {len(kept)} of "
                   f"{len(grasps)} grasps ({checked}; {self._method} cost)")
        cache_value.set_value((kept, AffordanceResult(choice, costs, self._method, len(grasps), len(kept), message)))

    def _checked(self, grasps: GraspCandidates, cloud) -> tuple[GraspCandidates, str]:
        """The distinct candidates the scene check keeps (all distinct ones when it is off), and a phrase."""
        distinct = grasps.distinct()
        if not self._scene_check.enabled:
            return distinct, f"{len(distinct)} distinct"
        kept = filter_world_grasps(distinct, cloud, self._scene_check)
        return kept, f"{len(distinct)} distinct, {len(kept)} past the scene check"

    @staticmethod
    def AddToBuilder(*, builder, affordance: AffordanceConfig | None = None, grasps_port=None,
                     object_cloud_port=None, part_selection_port=None, label_image_port=None, rgb_image_port=None,
                     part_mask_port=None, stage: AffordanceStage | None = None, part_labels: PartLabels | None = None,
                     image_size: tuple[int, int] = (1, 1), scene_check: SceneCheckConfig | None = None,
                     seed: int = 0, name: str = "affordance_filter") -> "AffordanceFilter":
        """Adds an AffordanceFilter (k, cost, crop and part-aimed samples from a scenario `AffordanceConfig`;
        ``scene_check`` the GraspRanker's, applied before the k are chosen; ``seed`` that of the part-aimed
        grasps) and connects the ports given."""
        config = affordance or AffordanceConfig()
        system = builder.AddNamedSystem(name, AffordanceFilter(
            num_nearest=config.num_nearest, method=config.filter, crop_half_width=config.crop_half_width,
            stage=stage, part_labels=part_labels, image_size=image_size, scene_check=scene_check,
            part_samples=config.part_samples, seed=seed))
        for port, input_name in ((grasps_port, "grasps"), (object_cloud_port, "object_cloud"),
                                 (part_selection_port, "part_selection"), (label_image_port, "label_image"),
                                 (rgb_image_port, "rgb_image"), (part_mask_port, "part_mask")):
            if port is not None:
                builder.Connect(port, system.GetInputPort(input_name))
        return system


class _NoChoice:
    """The choice cache's value without a stage."""


__all__ = ["AffordanceFilter", "AffordanceResult", "PartSelection", "TargetInfo", "keep_nearest_to_part"]
