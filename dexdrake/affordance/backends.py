"""The naming and part-reasoning backends: the offline ones and the OpenAI-compatible chat endpoint.

`make_namer(config, ...)` / `make_reasoner(config)` turn the scenario's tagged configs
(`dexdrake.affordance.config`) into callables:

- a namer: ``name(rgb_image, truth) -> NamingAnswer``; ``rgb_image`` (H, W, 3|4) uint8 or None,
  ``truth`` the scene's ground truth (the target's family name);
- a reasoner: ``choose(task, object_name, parts, family) -> PartChoice``.

The OpenAI-compatible backends use the `openai` client (``pip install dexdrake[openai]``) against any
endpoint that speaks ``POST {base_url}/chat/completions`` (OpenAI, vLLM, Ollama, llama.cpp's server),
with ``max_retries=0`` and the scenario's timeout: a down or slow endpoint is one `DexdrakeError`
naming the URL, never a hang. The key comes from the environment variable the scenario names and is
never printed, logged or put in a message. Answers are remembered per (prompt, image) in the backend
object (a pure function's memo: the same question is not sent twice within a run).
"""

from __future__ import annotations

import base64
import dataclasses as dc
import hashlib
import os
import warnings
from pathlib import Path

import cv2
import numpy as np

from dexdrake.affordance import parts as part_table
from dexdrake.affordance.config import ChatEndpointConfig, OpenAINaming, OpenAIReasoning, SceneNaming, TableReasoning
from dexdrake.errors import DexdrakeError

# The paper's naming prompt (its "Affordance Prompting" block).
NAMING_PROMPT = ("Given an image, list the object name on the table with simple words such as cup, bottle, "
                 "and book. Only answer the object's name. Don't say anything else.")
# The paper's few-shot examples (the released prompt), as (affordance, object, part name).
FEW_SHOT = (
    ("pour", "cup", "cup handle"),
    ("hand over", "hammer", "hammer head"),
    ("use", "hammer", "hammer handle"),
    ("use", "drill", "drill handle"),
    ("open", "drawer", "drawer handle"),
    ("open", "bottle", "bottle lid"),
    ("pour", "pan", "pan handle"),
    ("use", "spray", "spray handle (trigger)"),
)
# A placeholder key for endpoints that need none (local servers) when the key variable is unset.
NO_KEY = "not-needed"


class AffordanceWarning(UserWarning):
    """A backend's answer was not usable and a fallback answered instead."""


@dc.dataclass(frozen=True)
class NamingAnswer:
    """The naming stage's answer: the object's name and where it came from."""

    name: str
    reason: str
    backend: str


class SceneNamer:
    """The simulator's ground truth: the target's family name."""

    backend = "scene"

    def name(self, rgb_image, truth: str) -> NamingAnswer:
        return NamingAnswer(truth, "scene ground truth (the target's family)", self.backend)


class TableReasoner:
    """The built-in task x family table (`dexdrake.affordance.parts.table_part`)."""

    backend = "table"

    def choose(self, task: str, object_name: str, parts, family: str | None = None) -> part_table.PartChoice:
        return part_table.table_part(task, object_name, parts, family)


class ChatEndpoint:
    """One OpenAI-compatible chat-completions endpoint (the `openai` client, no retries, a timeout), from
    its `ChatEndpointConfig`; ``stage`` names the DexAfford-Prompt stage in error messages."""

    def __init__(self, config: ChatEndpointConfig, *, stage: str):
        self.base_url = config.base_url.rstrip("/")
        self.model = config.model
        self.api_key_env = config.api_key_env
        self.timeout = float(config.timeout)
        self.stage = stage
        self._client = None
        self._answers: dict[str, str] = {}

    def _make_client(self):
        try:
            import openai  # optional: the [openai] extra
        except ImportError:
            raise DexdrakeError(f"{self.stage}: the openai backend needs the openai client; "
                                "pip install 'dexdrake[openai]'") from None
        key = os.environ.get(self.api_key_env) if self.api_key_env else None
        if not key:
            if "api.openai.com" in self.base_url:
                raise DexdrakeError(f"{self.stage}: {self.base_url} needs an API key; set the environment variable "
                                    f"{self.api_key_env} (the scenario's endpoint.api_key_env)")
            key = NO_KEY
        return openai.OpenAI(base_url=self.base_url, api_key=key, timeout=self.timeout, max_retries=0)

    def ask(self, messages: list[dict], memo_key: str) -> str:
        """The endpoint's answer text to ``messages`` (temperature 0), or a DexdrakeError naming the URL."""
        if memo_key in self._answers:
            return self._answers[memo_key]
        import openai  # optional: the [openai] extra

        if self._client is None:
            self._client = self._make_client()
        where = f"{self.stage}: the endpoint {self.base_url} (model '{self.model}')"
        try:
            response = self._client.chat.completions.create(model=self.model, messages=messages, temperature=0,
                                                            max_tokens=32)
        except openai.APITimeoutError:
            raise DexdrakeError(f"{where} did not answer within {self.timeout:g} s; check that it is up "
                                "(or raise the endpoint's timeout)") from None
        except openai.APIConnectionError as error:
            cause = error.__cause__ or error
            raise DexdrakeError(f"{where} is not reachable ({type(cause).__name__}); check base_url and that "
                                "the server is running") from None
        except openai.AuthenticationError:
            raise DexdrakeError(f"{where} refused the API key from ${self.api_key_env} (HTTP 401)") from None
        except openai.APIStatusError as error:
            raise DexdrakeError(f"{where} answered HTTP {error.status_code}; check the model name") from None
        except (openai.APIError, ValueError) as error:  # a body that is not a chat completion (or not JSON)
            raise DexdrakeError(f"{where} sent an answer that is not a chat completion "
                                f"({type(error).__name__})") from None
        try:
            text = response.choices[0].message.content
        except (AttributeError, IndexError, TypeError):
            text = None
        if not isinstance(text, str) or not text.strip():
            raise DexdrakeError(f"{where} sent an answer with no message text")
        self._answers[memo_key] = text.strip()
        return self._answers[memo_key]


def image_data_url(rgb_image) -> str:
    """A ``data:image/png;base64,...`` URL of an (H, W, 3|4) uint8 image (what chat endpoints take)."""
    image = np.asarray(rgb_image)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise DexdrakeError(f"object naming: the RGB image must be (H, W, 3|4), got shape {image.shape}")
    bgr = cv2.cvtColor(image[:, :, :3].astype(np.uint8), cv2.COLOR_RGB2BGR)
    ok, encoded = cv2.imencode(".png", bgr)
    if not ok:
        raise DexdrakeError("object naming: could not encode the RGB image as PNG")
    return "data:image/png;base64," + base64.b64encode(encoded.tobytes()).decode("ascii")


class OpenAINamer:
    """Names the object in the RGB image with the paper's naming prompt (its MLLM step)."""

    backend = "openai"

    def __init__(self, config: OpenAINaming):
        self.endpoint = ChatEndpoint(config.endpoint, stage="object naming")

    def name(self, rgb_image, truth: str) -> NamingAnswer:
        if rgb_image is None:
            raise DexdrakeError("object naming: the openai backend needs the camera's RGB image; set rgb: true on "
                                "grasping.camera")
        url = image_data_url(rgb_image)
        messages = [{"role": "user", "content": [
            {"type": "text", "text": NAMING_PROMPT},
            {"type": "image_url", "image_url": {"url": url}}]}]
        memo = hashlib.sha1(url.encode()).hexdigest()
        answer = self.endpoint.ask(messages, memo)
        name = " ".join(answer.strip().strip(".").split()[:6]).lower()
        return NamingAnswer(name, f"{self.endpoint.model} at {self.endpoint.base_url} answered '{answer[:60]}'",
                            self.backend)


def few_shot_prompt(task: str, object_name: str, parts) -> list[dict]:
    """The paper's part-reasoning prompt with its few-shot examples, constrained to ``parts`` when known."""
    examples = "\n".join(f"Q: object is: {obj}; affordance is: {aff}. A: {answer}" for aff, obj, answer in FEW_SHOT)
    constraint = (f" Answer with exactly one of these part names: {', '.join(parts)}." if parts else "")
    system = ("You name the object part a robot hand should grasp for a task. Answer with the object part "
              "name only." + constraint)
    question = (f"Q: object is: {object_name}; affordance is: {task}, please answer the object part name "
                f"based on the given affordance.{constraint}")
    return [{"role": "system", "content": system},
            {"role": "user", "content": f"Examples:\n{examples}\n\n{question}"}]


class OpenAIReasoner:
    """The paper's few-shot part prompt (its LLM step); an answer naming no known part falls back to the table."""

    backend = "openai"

    def __init__(self, config: OpenAIReasoning):
        self.endpoint = ChatEndpoint(config.endpoint, stage="part reasoning")

    def choose(self, task: str, object_name: str, parts, family: str | None = None) -> part_table.PartChoice:
        parts = tuple(parts)
        if part_table.canonical_task(task) is None and not parts:
            raise DexdrakeError(f"unknown task '{task}' for {part_table.describe(object_name, parts)}")
        messages = few_shot_prompt(task, object_name, parts)
        answer = self.endpoint.ask(messages, hashlib.sha1(repr(messages).encode()).hexdigest())
        part = part_table.match_part_name(answer, parts) if parts else answer.strip().split()[-1]
        where = f"{self.endpoint.model} at {self.endpoint.base_url}"
        if part is not None:
            return part_table.PartChoice(part, f"{where} answered '{answer[:60]}'", self.backend)
        fallback = part_table.table_part(task, object_name, parts, family)
        warnings.warn(f"part reasoning: {where} answered '{answer[:60]}', which names none of the parts "
                      f"{', '.join(parts)}; using the table's '{fallback.part}'", AffordanceWarning, stacklevel=2)
        return dc.replace(fallback, reason=f"{where} answered '{answer[:60]}' (no known part); {fallback.reason}",
                          backend="table (fallback)")


def make_namer(config):
    if isinstance(config, SceneNaming):
        return SceneNamer()
    if isinstance(config, OpenAINaming):
        return OpenAINamer(config)
    raise DexdrakeError(f"grasping.affordance.naming: unknown backend {type(config).__name__}")


def make_reasoner(config):
    if isinstance(config, TableReasoning):
        return TableReasoner()
    if isinstance(config, OpenAIReasoning):
        return OpenAIReasoner(config)
    raise DexdrakeError(f"grasping.affordance.reasoning: unknown backend {type(config).__name__}")


def read_mask_file(path, width: int, height: int) -> np.ndarray:
    """A part mask (H, W) bool from a .png / .npy file of the camera's size (non-zero = the part)."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise DexdrakeError(f"part segmentation: mask file {path} does not exist")
    if path.suffix.lower() == ".npy":
        try:
            mask = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as error:
            raise DexdrakeError(f"part segmentation: cannot read mask {path}: {error}") from None
    else:
        mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if mask is None:
            raise DexdrakeError(f"part segmentation: cannot read mask {path} (use a .png or .npy file)")
    mask = np.asarray(mask)
    if mask.ndim == 3:
        mask = mask.max(axis=2)
    if mask.shape != (height, width):
        raise DexdrakeError(f"part segmentation: mask {path} is {mask.shape[1]}x{mask.shape[0]}, the camera is "
                            f"{width}x{height}")
    return mask != 0

