"""`AffordanceFilter`: keeps the grasps on the object part that suits a task (DexAfford-Prompt's KNN step)."""

from __future__ import annotations

import dataclasses as dc
import typing

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from dexdrake.errors import DexdrakeError
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.perception import SegmentedCloud

# DexAfford-Prompt's step 4: keep the k grasps nearest the part's points (the paper's k), after cropping
# the part points to a box around the object centroid.
DEFAULT_NUM_NEAREST = 30
PART_CROP_HALF_WIDTH = 0.2  # m


@dc.dataclass(frozen=True, eq=False)
class PartSelection:
    """A task / part choice for task-oriented grasping.

    ``task`` (e.g. "hand over") and ``part`` (e.g. "head") name the choice; ``part_points_W`` (P, 3)
    are the chosen part's points in the world frame (m), e.g. a part mask projected onto the cloud.
    Without part points the filter passes every grasp through (the names alone select nothing yet).
    """

    task: typing.Optional[str] = None
    part: typing.Optional[str] = None
    part_points_W: typing.Optional[np.ndarray] = None

    def __post_init__(self):
        if self.part_points_W is not None:
            points = np.array(self.part_points_W, dtype=np.float64).reshape(-1, 3)
            points.setflags(write=False)
            object.__setattr__(self, "part_points_W", points)


def keep_nearest_to_part(grasps: GraspCandidates, part_points_W: np.ndarray, num_nearest: int = DEFAULT_NUM_NEAREST,
                         p_W_object: np.ndarray | None = None,
                         crop_half_width: float = PART_CROP_HALF_WIDTH) -> GraspCandidates:
    """The ``num_nearest`` grasps whose palm position p_WG is nearest the part points' centroid, nearest first.

    Cost = squared distance from each grasp's translation to the centroid of the part points (m²). With
    ``p_W_object`` (the object centroid), part points outside the cube of half-width ``crop_half_width``
    around it are ignored first (the paper's crop). No part points (after the crop): all grasps, unchanged.
    """
    points = np.asarray(part_points_W, dtype=np.float64).reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    if p_W_object is not None and len(points):
        points = points[np.all(np.abs(points - np.asarray(p_W_object, float)) <= crop_half_width, axis=1)]
    if len(points) == 0 or len(grasps) == 0:
        return grasps
    centroid = points.mean(axis=0)
    cost = np.sum((grasps.translations - centroid) ** 2, axis=1)
    order = np.argsort(cost, kind="stable")[: max(int(num_nearest), 0)]
    return grasps[order]


class AffordanceFilter(LeafSystem):
    """Keeps the k grasps nearest to the selected object part; passes everything through without one.

    .. pydrake_system::

        name: AffordanceFilter
        input_ports:
        - grasps
        - part_selection (optional)
        - object_cloud (optional)
        output_ports:
        - grasps

    ``grasps`` in and out are `GraspCandidates` in the world frame (X_WG, m). ``part_selection`` is a
    `PartSelection` whose ``part_points_W`` (world frame, m) select the part; when the port is
    unconnected or holds no part points, the output is the input unchanged. With part points, the
    output is the ``num_nearest`` (the paper's k = 30) grasps whose palm position is nearest the part
    points' centroid (squared distance), nearest first; with ``object_cloud`` connected, part points
    farther than 0.2 m (per axis) from the object's centroid are dropped first. Recomputed (an output
    calc, cheap) only when an input changes.
    """

    def __init__(self, *, num_nearest: int = DEFAULT_NUM_NEAREST):
        super().__init__()
        if int(num_nearest) < 1:
            raise DexdrakeError(f"AffordanceFilter: num_nearest must be >= 1, got {num_nearest}")
        self._num_nearest = int(num_nearest)
        self._grasps_port = self.DeclareAbstractInputPort(
            "grasps", AbstractValue.Make(GraspCandidates.empty(frame="world")))
        self._selection_port = self.DeclareAbstractInputPort("part_selection", AbstractValue.Make(PartSelection()))
        self._cloud_port = self.DeclareAbstractInputPort(
            "object_cloud", AbstractValue.Make(SegmentedCloud.empty("not connected")))
        self.DeclareAbstractOutputPort(
            "grasps", lambda: AbstractValue.Make(GraspCandidates.empty(frame="world")), self._calc,
            prerequisites_of_calc={self._grasps_port.ticket(), self._selection_port.ticket(),
                                   self._cloud_port.ticket()})

    def _calc(self, context, output) -> None:
        grasps = self._grasps_port.Eval(context) if self._grasps_port.HasValue(context) else \
            GraspCandidates.empty(frame="world")
        selection = self._selection_port.Eval(context) if self._selection_port.HasValue(context) else None
        if selection is None or selection.part_points_W is None or len(selection.part_points_W) == 0:
            output.set_value(grasps)
            return
        p_W_object = None
        if self._cloud_port.HasValue(context):
            cloud = self._cloud_port.Eval(context)
            if cloud.ok:
                p_W_object = cloud.X_W_Centroid[:3, 3]
        output.set_value(keep_nearest_to_part(grasps, selection.part_points_W, self._num_nearest, p_W_object))

    @staticmethod
    def AddToBuilder(*, builder, affordance=None, grasps_port=None, object_cloud_port=None,
                     part_selection_port=None, name: str = "affordance_filter") -> "AffordanceFilter":
        """Adds an AffordanceFilter (k from a scenario `AffordanceConfig`'s ``num_nearest``) and connects
        the ports given."""
        num_nearest = DEFAULT_NUM_NEAREST if affordance is None else affordance.num_nearest
        system = builder.AddNamedSystem(name, AffordanceFilter(num_nearest=num_nearest))
        for port, input_name in ((grasps_port, "grasps"), (object_cloud_port, "object_cloud"),
                                 (part_selection_port, "part_selection")):
            if port is not None:
                builder.Connect(port, system.GetInputPort(input_name))
        return system
