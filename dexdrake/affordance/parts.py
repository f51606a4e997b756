"""Part reasoning's vocabulary: tasks, object names -> library families, and the task x family -> part table.

The table (`PART_TABLE`) answers the paper's few-shot examples (pour + cup -> handle, hand over +
hammer -> head, use + hammer -> handle, use + drill -> handle, open + bottle -> cap (the paper's lid),
pour + pan -> handle, use + spray -> trigger) and one row per task for every family of the object
library with named parts (`dexdrake.objects.families.FAMILY_PARTS`). A family with a single part (box,
can, ball, ...) answers that part for every task. `docs/affordance.md` prints the table.

Tasks are canonical phrases ("use", "hand over", "grab", "pour", "open"); `TASK_SYNONYMS` maps other
phrasings onto them ("handover", "give", "pick up", ...). An object name (the naming stage's answer:
"cup", "frying pan", "spray bottle") maps to a family by `family_of_name`.
"""

from __future__ import annotations

import dataclasses as dc
import re

from dexdrake.errors import DexdrakeError
from dexdrake.objects.families import FAMILY_PARTS

# Canonical tasks and what each means for the grasp (the paper's prompt leaves this to the LLM).
TASKS = {
    "use": "hold the object the way it is used (the tool's handle, the spray's trigger)",
    "hand over": "hold the part away from the one the receiver takes (the hammer's head, the knife's blade)",
    "grab": "pick the object up where a person would hold it (the handle when there is one)",
    "pour": "hold a container so that it can be tipped (the handle, else the body)",
    "open": "hold the part that opens (the bottle's cap, the marker's cap)",
}
TASK_SYNONYMS = {
    "handover": "hand over", "hand-over": "hand over", "hand it over": "hand over", "give": "hand over",
    "pass": "hand over", "hand": "hand over",
    "grasp": "grab", "pick up": "grab", "pick": "grab", "hold": "grab", "lift": "grab", "carry": "grab",
    "take": "grab",
    "tip": "pour", "empty": "pour",
    "unscrew": "open", "uncap": "open", "twist off": "open",
    "operate": "use", "work with": "use", "swing": "use", "spray": "use", "drill": "use", "brush": "use",
    "scrub": "use", "cut": "use", "flip": "use", "hammer": "use", "write": "use",
}

# (task, family) -> part, for every library family with more than one named part.
PART_TABLE: dict[tuple[str, str], str] = {
    # The paper's examples first.
    ("pour", "mug"): "handle",
    ("hand over", "hammer"): "head",
    ("use", "hammer"): "handle",
    ("use", "drill"): "handle",
    ("open", "bottle"): "cap",
    ("pour", "pan"): "handle",
    ("use", "spray_bottle"): "trigger_head",
    # The paper's real-robot task table: pan grab, brush grab.
    ("grab", "pan"): "handle",
    ("grab", "brush"): "handle",
    # The rest of the library.
    ("grab", "hammer"): "handle",
    ("use", "mug"): "handle", ("grab", "mug"): "handle", ("hand over", "mug"): "body",
    ("use", "pan"): "handle", ("hand over", "pan"): "pan",
    ("grab", "spray_bottle"): "bottle", ("hand over", "spray_bottle"): "bottle",
    ("open", "spray_bottle"): "trigger_head",
    ("use", "brush"): "handle", ("hand over", "brush"): "bristles",
    ("grab", "drill"): "handle", ("hand over", "drill"): "body",
    ("use", "bottle"): "body", ("grab", "bottle"): "body", ("pour", "bottle"): "body",
    ("hand over", "bottle"): "body",
    ("use", "knife"): "handle", ("grab", "knife"): "handle", ("hand over", "knife"): "blade",
    ("use", "spatula"): "handle", ("grab", "spatula"): "handle", ("hand over", "spatula"): "blade",
    ("use", "marker"): "body", ("grab", "marker"): "body", ("open", "marker"): "cap",
    ("hand over", "marker"): "body",
    ("use", "pitcher"): "handle", ("grab", "pitcher"): "handle", ("pour", "pitcher"): "handle",
    ("hand over", "pitcher"): "body",
    ("grab", "l_shape"): "base", ("hand over", "l_shape"): "upright",
    ("grab", "t_shape"): "stem", ("hand over", "t_shape"): "bar",
    ("grab", "dumbbell"): "bar", ("use", "dumbbell"): "bar", ("hand over", "dumbbell"): "bar",
    ("grab", "cross"): "beam", ("hand over", "cross"): "crossbeam",
}

# Object names an MLLM (or a person) may use -> library family.
NAME_SYNONYMS = {
    "cup": "mug", "coffee mug": "mug", "tea cup": "mug", "teacup": "mug",
    "frying pan": "pan", "skillet": "pan", "saucepan": "pan", "green pan": "pan",
    "spray": "spray_bottle", "spray bottle": "spray_bottle", "sprayer": "spray_bottle",
    "spray can": "spray_bottle", "cleaning spray": "spray_bottle",
    "scrub brush": "brush", "red brush": "brush", "scrubber": "brush", "hairbrush": "brush",
    "power drill": "drill", "cordless drill": "drill",
    "water bottle": "bottle", "mustard bottle": "bottle", "mustard": "bottle", "bleach bottle": "bottle",
    "bleach cleanser": "bottle", "soda bottle": "bottle",
    "kitchen knife": "knife", "pen": "marker", "felt pen": "marker", "large marker": "marker",
    "jug": "pitcher", "pitcher base": "pitcher",
    "soup can": "can", "tin": "can", "tin can": "can", "tomato soup can": "can",
    "cube": "box", "block": "box", "brick": "box", "cracker box": "box", "sugar box": "box",
    "cylinder": "cylinder", "tube": "cylinder", "ball": "ball", "tennis ball": "ball", "baseball": "ball",
    "soccer ball": "ball", "orb": "sphere", "egg": "ellipsoid", "pill": "capsule", "weight": "dumbbell",
}


@dc.dataclass(frozen=True)
class PartChoice:
    """A part reasoning answer: the part (a name of the object's parts) and why it was chosen."""

    part: str
    reason: str
    # The backend that answered ("table", "openai", "scenario" for a part given in the scenario).
    backend: str = "table"


def _normalize(text: str) -> str:
    text = re.sub(r"[^a-z0-9 _-]+", " ", str(text).lower())
    text = re.sub(r"\b(a|an|the|it|this|that)\b", " ", text)
    return " ".join(text.replace("_", " ").split())


def canonical_task(task: str) -> str:
    """The canonical task of a phrasing ("Hand over" -> "hand over", "pick up" -> "grab"), or None."""
    text = _normalize(task)
    if text in TASKS:
        return text
    if text in TASK_SYNONYMS:
        return TASK_SYNONYMS[text]
    for phrase in sorted(list(TASKS) + list(TASK_SYNONYMS), key=len, reverse=True):
        if re.search(rf"\b{re.escape(phrase)}\b", text):
            return phrase if phrase in TASKS else TASK_SYNONYMS[phrase]
    return None


def family_of_name(name: str, known_families=None) -> str | None:
    """The library family an object name denotes ("cup" -> "mug", "hammer_03" -> "hammer"), or None."""
    families = set(FAMILY_PARTS) if known_families is None else set(known_families)
    text = _normalize(name)
    text = re.sub(r"\s\d+$", "", text)  # "hammer 03" (a library variant) -> "hammer"
    candidates = [text, text.rstrip("s") if text.endswith("s") and not text.endswith("ss") else text]
    for candidate in candidates:
        if candidate.replace(" ", "_") in families:
            return candidate.replace(" ", "_")
        if candidate in NAME_SYNONYMS and NAME_SYNONYMS[candidate] in families:
            return NAME_SYNONYMS[candidate]
    # A longer answer ("a red hammer on the table"): the longest family or synonym it contains.
    phrases = {f.replace("_", " "): f for f in families}
    phrases.update({k: v for k, v in NAME_SYNONYMS.items() if v in families})
    for phrase in sorted(phrases, key=len, reverse=True):
        if re.search(rf"\b{re.escape(phrase)}s?\b", text):
            return phrases[phrase]
    return None


def describe(object_name: str, parts) -> str:
    return f"object '{object_name}' (parts: {', '.join(parts) if parts else 'none known'})"


def table_part(task: str, object_name: str, parts, family: str | None = None) -> PartChoice:
    """The table's part for ``task`` on the object named ``object_name`` with part names ``parts``.

    Raises:
        DexdrakeError: one line naming the task, the object and its parts, when the task is unknown,
            the object's family is unknown, or the table has no part for the pair / the object lacks it.
    """
    parts = tuple(parts)
    canonical = canonical_task(task)
    if canonical is None:
        raise DexdrakeError(f"unknown task '{task}' for {describe(object_name, parts)}; known tasks: "
                            f"{', '.join(TASKS)}")
    family = family or family_of_name(object_name)
    if len(parts) == 1:
        return PartChoice(parts[0], f"'{object_name}' has one part, '{parts[0]}': every task grasps it")
    if family is None:
        raise DexdrakeError(f"task '{task}': no table entry for {describe(object_name, parts)} (an unknown kind "
                            "of object); name the part with grasping.affordance.part")
    part = PART_TABLE.get((canonical, family))
    if part is None:
        raise DexdrakeError(f"task '{task}' has no part on {describe(object_name, parts)} in the table "
                            f"(a {family.replace('_', ' ')} affords: {', '.join(tasks_for_family(family)) or 'none'}); "
                            "name the part with grasping.affordance.part")
    if part not in parts:
        raise DexdrakeError(f"task '{task}' needs the part '{part}', which {describe(object_name, parts)} "
                            "does not have")
    why = f"table: {canonical} + {family.replace('_', ' ')} -> {part} ({TASKS[canonical]})"
    return PartChoice(part, why)


def tasks_for_family(family: str) -> list[str]:
    """The canonical tasks the table has a part for on ``family``, in `TASKS` order."""
    return [task for task in TASKS if (task, family) in PART_TABLE]


def check_part(part: str, object_name: str, parts, task: str | None = None) -> str:
    """``part`` if it is one of ``parts`` (also "trigger" for "trigger_head", any case), else a one-line error."""
    parts = tuple(parts)
    match = match_part_name(part, parts)
    if match is None:
        what = f"task '{task}': " if task else ""
        raise DexdrakeError(f"{what}part '{part}' is not a part of {describe(object_name, parts)}")
    return match


def match_part_name(answer: str, parts) -> str | None:
    """The part of ``parts`` an answer names ("the hammer's head" -> "head", "trigger" -> "trigger_head"),
    or None when it names none (or two equally well)."""
    text = _normalize(answer)
    scored = []
    for part in parts:
        phrase = part.replace("_", " ")
        if re.search(rf"\b{re.escape(phrase)}s?\b", text):
            scored.append((2 * len(phrase), part))
            continue
        words = [w for w in phrase.split() if len(w) >= 4]
        if any(re.search(rf"\b{re.escape(w)}s?\b", text) for w in words):
            scored.append((len(phrase), part))
    if not scored:
        return None
    scored.sort(reverse=True)
    if len(scored) > 1 and scored[0][0] == scored[1][0]:
        # "handle" and "head" both named ("the handle, not the head"): the one named first.
        positions = [(text.find(p.replace("_", " ")) % (len(text) + 1), p) for s, p in scored if s == scored[0][0]]
        return min(positions)[1]
    return scored[0][1]
