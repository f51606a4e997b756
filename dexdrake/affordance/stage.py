"""`AffordanceStage`: naming -> part reasoning -> part segmentation for one target, and its answer.

`AffordanceStage.select` takes what the camera saw (the segmented object cloud, the part-label image
or a mask, the RGB image) and returns an `AffordanceChoice`: the task, the object's name and parts,
the chosen part and why (each backend's answer), the part's cloud points. `AffordanceFilter`
(systems/affordance_filter.py) runs it in the diagram and keeps the grasps on that part.
"""

from __future__ import annotations

import dataclasses as dc
import typing

import numpy as np

from dexdrake.affordance import parts as part_table
from dexdrake.affordance.backends import make_namer, make_reasoner, read_mask_file
from dexdrake.affordance.config import AffordanceConfig, LabelSegmentation, MaskSegmentation
from dexdrake.affordance.segmentation import mask_points, point_part_labels
from dexdrake.errors import DexdrakeError
from dexdrake.objects.families import FAMILY_PARTS
from dexdrake.perception import CameraIntrinsics


@dc.dataclass(frozen=True)
class TargetInfo:
    """What the scene knows about the target: its library name, family, part names and part render labels."""

    name: str
    family: str
    parts: tuple[str, ...]
    # Part name -> its render label in the label image (empty without per-part labels).
    part_labels: dict[str, int] = dc.field(default_factory=dict)


@dc.dataclass(frozen=True, eq=False)
class AffordanceChoice:
    """The affordance stage's answer for one view (what `dexdrake run --json` reports under "affordance")."""

    task: typing.Optional[str]
    object: str
    parts: tuple[str, ...]
    part: str
    naming: str
    reasoning: str
    segmentation: str
    # The chosen part's points (W, m), and over the whole object cloud which points are the part.
    part_points_W: np.ndarray
    part_mask: np.ndarray
    status: str = "ok"

    def summary(self) -> dict:
        return {"task": self.task, "object": self.object, "parts": list(self.parts), "part": self.part,
                "why": {"naming": self.naming, "reasoning": self.reasoning, "segmentation": self.segmentation},
                "part_points": int(len(self.part_points_W)), "status": self.status}


class AffordanceStage:
    """The three upstream stages for one scene's target (backends from an `AffordanceConfig`)."""

    def __init__(self, config: AffordanceConfig, target: TargetInfo, intrinsics: CameraIntrinsics | None = None):
        self.config = config
        self.target = target
        self.intrinsics = intrinsics
        self.namer = make_namer(config.naming)
        self.reasoner = make_reasoner(config.reasoning)
        self._mask = None
        segmentation = config.segmentation
        if isinstance(segmentation, MaskSegmentation) and segmentation.file is not None and intrinsics is not None:
            self._mask = read_mask_file(segmentation.file, intrinsics.width, intrinsics.height)

    @property
    def uses_labels(self) -> bool:
        return isinstance(self.config.segmentation, LabelSegmentation)

    @property
    def needs_rgb(self) -> bool:
        return self.namer.backend == "openai"

    @property
    def needs_mask_port(self) -> bool:
        return isinstance(self.config.segmentation, MaskSegmentation) and self.config.segmentation.file is None

    def check(self) -> None:
        """Raises the one-line error now (before any simulation) when the answer does not need the image:
        scene naming with the table (an unknown task, a part the object lacks)."""
        if self.namer.backend == "scene" and self.reasoner.backend == "table":
            self.choose_part(self.target.family)

    def choose_part(self, object_name: str) -> part_table.PartChoice:
        """The part for the configured task on the object called ``object_name`` (the naming's answer)."""
        config = self.config
        family = part_table.family_of_name(object_name)
        # The part names the library knows for what was named: the target's when the name is its family.
        parts = self.target.parts if family in (None, self.target.family) else _family_parts(family)
        if config.part is not None:
            part = part_table.check_part(config.part, object_name, parts, config.task)
            return part_table.PartChoice(part, f"scenario: grasping.affordance.part is '{config.part}'", "scenario")
        choice = self.reasoner.choose(config.task, object_name, parts, family)
        part_table.check_part(choice.part, object_name, parts, config.task)
        if choice.part not in self.target.parts:
            raise DexdrakeError(f"task '{config.task}': '{object_name}' was named, whose part '{choice.part}' the "
                                f"target '{self.target.name}' does not have (parts: {', '.join(self.target.parts)})")
        return choice

    def select(self, cloud, label_image=None, mask=None, rgb_image=None) -> AffordanceChoice:
        """The choice for one view. ``cloud`` a `SegmentedCloud`; ``label_image`` (H, W) part labels;
        ``mask`` (H, W) bool from outside; ``rgb_image`` (H, W, 3|4) uint8 for the openai namer."""
        naming = self.namer.name(rgb_image, self.target.family)
        choice = self.choose_part(naming.name)
        empty = np.zeros((0, 3))
        if cloud is None or not cloud.ok:
            return AffordanceChoice(self.config.task, naming.name, self.target.parts, choice.part, naming.reason,
                                    choice.reason, "no object cloud", empty, np.zeros(0, bool),
                                    "no object cloud: nothing to segment")
        if self.intrinsics is None:
            raise DexdrakeError("part segmentation needs the camera's intrinsics")
        if self.uses_labels:
            if label_image is None:
                raise DexdrakeError("part segmentation (labels): the camera has no label image; set label: true")
            label = self.target.part_labels.get(choice.part)
            if label is None:
                raise DexdrakeError(f"part segmentation (labels): part '{choice.part}' of '{self.target.name}' has no "
                                    "render label (the station gives each object part one in simulation only)")
            on_part = point_part_labels(label_image, cloud.points_C, self.intrinsics) == label
            how = f"labels: render label {label} of part '{choice.part}'"
        else:
            image = self._mask if self._mask is not None else mask
            if image is None:
                raise DexdrakeError("part segmentation (mask): no mask; give segmentation.file or connect the "
                                    "AffordanceFilter's part_mask port")
            on_part = mask_points(image, cloud.points_C, self.intrinsics)
            how = "mask: " + (str(self.config.segmentation.file) if self._mask is not None else "the part_mask port")
        points = cloud.points_W[on_part]
        status = "ok" if len(points) else f"the camera sees no point of part '{choice.part}'"
        return AffordanceChoice(self.config.task, naming.name, self.target.parts, choice.part, naming.reason,
                                choice.reason, f"{how}; {int(on_part.sum())} of {len(on_part)} cloud points",
                                points, on_part, status)


def _family_parts(family: str) -> tuple[str, ...]:
    return tuple(FAMILY_PARTS.get(family, ()))
