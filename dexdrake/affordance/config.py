"""The scenario's ``grasping.affordance``: the task and the backend of each DexAfford-Prompt stage.

Backends are tagged unions, like the grasp generator: ``naming: !OpenAINaming {endpoint: {base_url:
...}}``. The first member of each union is the offline default. Both OpenAI backends nest one
`ChatEndpointConfig` (the way Drake nests its configs), so the endpoint keys are defined once. Pure
dataclasses (no pydrake import): the scenario loads them with ``yaml_load_typed``, which can read a
nested dataclass only from real type annotations, so this module has no
``from __future__ import annotations``.
"""

import dataclasses as dc
import math
import typing

from dexdrake.errors import DexdrakeError

# The KNN filter's costs (dexdrake.affordance.knn): "palm" is the paper's, "contact" and "closing" the
# contact-aware ones (the hand's closing region; the fingers closed kinematically against the cloud).
FILTERS = ("palm", "contact", "closing")
# The paper's crop of the part points around the object centroid (m, per axis) and its k.
PART_CROP_HALF_WIDTH = 0.2
DEFAULT_NUM_NEAREST = 30
# Heuristic grasps aimed at the chosen part per view (grasping.affordance.part_samples).
DEFAULT_PART_SAMPLES = 400


@dc.dataclass
class SceneNaming:
    """Object naming from the simulator's ground truth: the target object's family name (offline)."""


@dc.dataclass
class ChatEndpointConfig:
    """An OpenAI-compatible chat-completions endpoint (`dexdrake.affordance.backends.ChatEndpoint`)."""

    # The endpoint's base URL: OpenAI's, or a local server's (vLLM, Ollama, llama.cpp: http://HOST:PORT/v1).
    base_url: str = "https://api.openai.com/v1"
    # The model name the endpoint serves (each backend has the paper's as its default).
    model: str = "gpt-4o"
    # The environment variable holding the API key (read at run time, never printed); a local server
    # without keys works with the variable unset.
    api_key_env: str = "OPENAI_API_KEY"
    # Seconds before a request counts as failed (the endpoint is down or too slow).
    timeout: float = 30.0

    def validate(self, where: str) -> None:
        """One-line errors naming ``where`` (the key path of this endpoint) for a bad URL or timeout."""
        if not (math.isfinite(self.timeout) and self.timeout > 0):
            raise DexdrakeError(f"scenario: {where}.timeout must be > 0 s, got {self.timeout}")
        if not self.base_url.startswith(("http://", "https://")):
            raise DexdrakeError(f"scenario: {where}.base_url must be an http(s) URL, got '{self.base_url}'")


@dc.dataclass
class OpenAINaming:
    """Object naming by an OpenAI-compatible chat endpoint with image input, on the camera's RGB image."""

    # The endpoint; the model defaults to GPT-4o, which the paper used for naming.
    endpoint: ChatEndpointConfig = dc.field(default_factory=lambda: ChatEndpointConfig(model="gpt-4o"))


@dc.dataclass
class TableReasoning:
    """Part reasoning from the built-in task x family table (dexdrake.affordance.parts; offline)."""


@dc.dataclass
class OpenAIReasoning:
    """Part reasoning by an OpenAI-compatible chat endpoint: the paper's few-shot prompt, constrained to
    the object's known part names; an answer naming none of them falls back to the table (a warning)."""

    # The endpoint; the model defaults to GPT-4, which the paper used for part reasoning.
    endpoint: ChatEndpointConfig = dc.field(default_factory=lambda: ChatEndpointConfig(model="gpt-4"))


@dc.dataclass
class LabelSegmentation:
    """Part masks from the simulated camera's label image: every named object part renders with its own
    label (offline; simulation only)."""


@dc.dataclass
class MaskSegmentation:
    """A part mask from outside (a real segmenter such as VLPart): an image of the camera's size whose
    non-zero pixels are the chosen part."""

    # A .png or .npy mask file of the camera's width x height; null reads the AffordanceFilter's
    # ``part_mask`` input port instead (connect a segmenter's output there).
    file: typing.Optional[str] = None


@dc.dataclass
class AffordanceConfig:
    """Task-oriented grasping (DexAfford-Prompt); pass-through when ``task`` is null."""

    # The task, e.g. "hand over", "use", "grab", "pour", "open"; null keeps every grasp.
    task: typing.Optional[str] = None
    # The object part to grasp; null lets the part reasoning choose it from the task.
    part: typing.Optional[str] = None
    # How many grasps nearest to the part are kept (the paper's k).
    num_nearest: int = DEFAULT_NUM_NEAREST
    # Object naming: !SceneNaming {} (ground truth) or
    # !OpenAINaming {endpoint: {base_url, model, api_key_env, timeout}}.
    naming: typing.Union[SceneNaming, OpenAINaming] = dc.field(default_factory=SceneNaming)
    # Part reasoning: !TableReasoning {} (the built-in table) or !OpenAIReasoning {endpoint: {...}}.
    reasoning: typing.Union[TableReasoning, OpenAIReasoning] = dc.field(default_factory=TableReasoning)
    # Part segmentation: !LabelSegmentation {} (per-part render labels) or !MaskSegmentation {file}.
    segmentation: typing.Union[LabelSegmentation, MaskSegmentation] = dc.field(default_factory=LabelSegmentation)
    # The KNN filter's cost: "closing" (where the fingers, closed against the cloud, first touch; the
    # default: measured the better task success, docs/affordance.md), "palm" (the paper's: palm position
    # to the part points' centroid) or "contact" (the hand's closing region on the part).
    filter: str = "closing"
    # Part points farther than this (m, per axis) from the object cloud's centroid are dropped (the paper's crop).
    crop_half_width: float = PART_CROP_HALF_WIDTH
    # Heuristic grasps aimed at the chosen part's cloud points, added to the generator's candidates
    # before the scene check and the KNN step (dexdrake.affordance.part_grasps; task success 10 % -> 30 %
    # with 400 in docs/affordance.md); 0: the generator's only.
    part_samples: int = DEFAULT_PART_SAMPLES

    @property
    def enabled(self) -> bool:
        return self.task is not None or self.part is not None

    def validate(self) -> None:
        """One-line errors for values the stages would reject later (called by the scenario's checks)."""
        if self.num_nearest < 1:
            raise DexdrakeError(f"scenario: grasping.affordance.num_nearest must be >= 1, got {self.num_nearest}")
        if self.filter not in FILTERS:
            raise DexdrakeError(f"scenario: grasping.affordance.filter must be one of {', '.join(FILTERS)}, "
                                f"got '{self.filter}'")
        if self.part_samples < 0:
            raise DexdrakeError(f"scenario: grasping.affordance.part_samples must be >= 0, got {self.part_samples}")
        if not (math.isfinite(self.crop_half_width) and self.crop_half_width > 0):
            raise DexdrakeError(f"scenario: grasping.affordance.crop_half_width must be > 0 m, got "
                                f"{self.crop_half_width}")
        for key in ("naming", "reasoning"):
            backend = getattr(self, key)
            if isinstance(backend, (OpenAINaming, OpenAIReasoning)):
                backend.endpoint.validate(f"grasping.affordance.{key}.endpoint")
