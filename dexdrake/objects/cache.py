"""The user cache folder for generated files (convex hulls written as .obj for Drake's Convex shape).

``$DEXDRAKE_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/dexdrake``, else ``~/.cache/dexdrake``. Files are
named by a hash of their content, so concurrent writers and repeated loads agree.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import trimesh


def cache_dir() -> Path:
    """The dexdrake cache folder (created if missing)."""
    if os.environ.get("DEXDRAKE_CACHE_DIR"):
        folder = Path(os.environ["DEXDRAKE_CACHE_DIR"])
    else:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        folder = Path(base) / "dexdrake"
    folder = folder.expanduser() / "meshes"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def write_obj(mesh: trimesh.Trimesh, stem: str) -> Path:
    """Write ``mesh`` as a Wavefront .obj named ``<stem>_<content hash>.obj`` in the cache; returns it."""
    text = trimesh.exchange.obj.export_obj(mesh, include_normals=True, include_texture=False)  # VTK rendering needs normals
    digest = hashlib.sha1(text.encode()).hexdigest()[:16]
    path = cache_dir() / f"{stem}_{digest}.obj"
    if not path.exists():
        with tempfile.NamedTemporaryFile("w", dir=path.parent, suffix=".tmp", delete=False) as handle:
            handle.write(text)
        os.replace(handle.name, path)  # atomic: readers never see a half-written file
    return path
