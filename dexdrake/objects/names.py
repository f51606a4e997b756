"""Names the object modules share (a leaf: imports nothing of dexdrake.objects).

`model.py` (the pure object model), `sdf.py` (its SDFormat text) and `plant.py` (adding it to a plant)
all use these; keeping them here means sdf.py and plant.py need `ObjectModel` only as a type, so the
three modules import without a cycle.
"""

from __future__ import annotations

import re

# Identifiers for object and part names (Drake/SDF-safe).
NAME_PATTERN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
# Suffix of the visual geometry beside each collision geometry of the same name.
VISUAL_SUFFIX = "_visual"


def sanitize_name(text: str) -> str:
    """A Drake/SDF-safe identifier from any text (letters, digits, underscores; no leading digit)."""
    name = re.sub(r"[^A-Za-z0-9_]+", "_", text).strip("_") or "object"
    return name if not name[0].isdigit() else f"object_{name}"
