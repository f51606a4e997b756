"""Compact shards: the views' BPS moved out of the shard into a regenerable cache, and rendered back.

A view's BPS is a deterministic function of the object, its resting pose on the table (stable pose
index and yaw, the shard's ``meta_stable_pose_index`` / ``meta_yaw``), the camera model and the camera
pose X_WCamera the shard keeps. A compact shard keeps everything else (grasps, X_CO, X_WCamera) and
the attribute ``views_bps = "view-cache"``; its BPS lives in ``<dataset>/.view-cache/<shard>.npz``
(`dexdrake.learning.dataset.view_cache_path`), which `open_dataset` reads. The repository commits
compact shards (20,000 views of 4096 float32 distances are 330 MB; their poses are 2 MB) and
`dexdrake datagen --out DIR --render-views` renders the cache on a fresh clone; each rendered view is
checked against the X_CO the shard stored, so a cache never silently differs from the generated data.
Where this machine's stable-pose solver turns a near-symmetric object's resting pose another way than
the generating machine's did (trimesh / qhull versions: 237 of sim_train_v2's 1,278 shards), the object
rests as the shard's views recorded it (R_WO = R_WCamera · R_CO) and the centroid check still applies.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import h5py
import numpy as np

from dexdrake.datagen.shards import _view_kwargs
from dexdrake.datagen.views import ViewConfig, ViewRenderer, object_pose_on_table
from dexdrake.errors import DexdrakeError
from dexdrake.learning import bps as bps_lib
from dexdrake.learning.dataset import SHARD_SUFFIX, VIEWS_IN_CACHE, view_cache_path
from dexdrake.objects import get_object
from dexdrake.objects.stable import rest_on_table

# Rendered views must reproduce the stored object pose in the centroid frame to this tolerance (m,
# and the same number for the rotation entries): the centroid moves if the cloud does.
X_CO_TOLERANCE = 1e-5


def _shards(directory: Path) -> list[Path]:
    return sorted(p for p in directory.glob(f"*{SHARD_SUFFIX}") if p.is_file() and not p.name.startswith("."))


def _write_cache(path: Path, arrays: dict[str, np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.parent / f".{path.name}.{os.getpid()}.tmp"
    try:
        with open(temporary, "wb") as file:
            np.savez(file, **arrays)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    finally:
        if temporary.exists():
            temporary.unlink()


def compact_shard(path) -> bool:
    """Move the views' BPS of shard ``path`` into its cache file and rewrite the shard without it
    (both atomically, cache first, so an interruption leaves a valid shard). -> False when the shard
    was already compact."""
    path = Path(path)
    with h5py.File(path, "r") as source:
        if source.attrs.get("views_bps") == VIEWS_IN_CACHE:
            return False
        arrays = {str(group.attrs["name"]): group["views/bps"][()].astype(np.float32)
                  for group in source["objects"].values()}
    _write_cache(view_cache_path(path), arrays)
    temporary = path.parent / f".{path.name}.{os.getpid()}.tmp"
    try:
        with h5py.File(path, "r") as source, h5py.File(temporary, "w") as target:
            for key, value in source.attrs.items():
                target.attrs[key] = value
            target.attrs["views_bps"] = VIEWS_IN_CACHE
            objects = target.create_group("objects")
            for name, group in source["objects"].items():
                copy = objects.create_group(name)
                for key, value in group.attrs.items():
                    copy.attrs[key] = value
                source.copy(group["grasps"], copy, name="grasps")
                views = copy.create_group("views")
                for key in group["views"]:
                    if key != "bps":
                        source.copy(group["views"][key], views, name=key)
            target.flush()
        os.replace(temporary, path)
    finally:
        if temporary.exists():
            temporary.unlink()
    return True


def compact_dataset(directory) -> int:
    """Compact every shard of ``directory``; -> how many were rewritten."""
    directory = Path(directory)
    return sum(compact_shard(path) for path in _shards(directory))


def _plan_sources(directory: Path) -> tuple[dict[str, str], dict]:
    """Shard name -> object source (library name or file) and the view config, from plan.json."""
    plan_path = directory / "plan.json"
    if not plan_path.exists():
        return {}, {}
    try:
        plan = json.loads(plan_path.read_text())
    except (OSError, ValueError) as error:
        raise DexdrakeError(f"{plan_path} is not a readable plan ({error}); restore it from the repository "
                            "or rerun the dataset's datagen command") from None
    sources = {shard["name"]: shard["source"] for shard in plan.get("shards", [])}
    return sources, dict(plan.get("settings", {}).get("view_config", {}))


def render_shard_cache(path, source: str | None = None, view_config: dict | None = None) -> int:
    """Render the views of compact shard ``path`` into its cache; -> the number of views.

    ``source`` is what `get_object` loads (default: the shard's object name); ``view_config`` the plan's
    camera settings. Raises DexdrakeError when a view does not reproduce its stored X_CO.
    """
    path = Path(path)
    try:
        with h5py.File(path, "r") as file:
            attributes = dict(file.attrs)
            if attributes.get("views_bps") != VIEWS_IN_CACHE:
                return 0
            groups = {str(group.attrs["name"]): (group["views/X_WCamera"][()], group["views/X_CO"][()])
                      for group in file["objects"].values()}
    except (OSError, KeyError):
        return 0  # unreadable: the shard check reports it and the run regenerates it
    if "meta_stable_pose_index" not in attributes or "meta_yaw" not in attributes:
        raise DexdrakeError(f"shard {path} does not record its resting pose (meta_stable_pose_index, meta_yaw); "
                            "its views cannot be rendered again: regenerate the shard")
    config = ViewConfig(**_view_kwargs(view_config))
    basis = bps_lib.default_basis()
    arrays = {}
    for name, (X_WCameras, X_COs) in groups.items():
        obj = get_object(source or name)
        X_TO = obj.stable_poses()[int(attributes["meta_stable_pose_index"])][0]
        X_WO = object_pose_on_table(X_TO, float(attributes["meta_yaw"]))
        if len(X_COs) and not np.allclose(stored_rotation(X_WCameras[0], X_COs[0]), X_WO[:3, :3], atol=X_CO_TOLERANCE):
            # This machine's stable-pose solver turned the pose another way (trimesh / qhull versions differ
            # on near-symmetric hulls): rest the object as the shard recorded it instead.
            X_WO = recorded_pose_on_table(obj, X_WCameras, X_COs, path)
        renderer = ViewRenderer(obj, X_WO, config)
        features = np.zeros((len(X_WCameras), bps_lib.NUM_BASIS_POINTS), dtype=np.float32)
        for k, (X_WCamera, X_CO) in enumerate(zip(X_WCameras, X_COs)):
            view, reason = renderer.view(X_WCamera, basis=basis)
            if view is None or not np.allclose(view.X_CO, X_CO, atol=X_CO_TOLERANCE):
                raise DexdrakeError(f"view {k} of shard {path} renders differently from when it was generated "
                                    f"({reason or 'another centroid'}); regenerate the shard")
            features[k] = view.bps
        arrays[name] = features
    _write_cache(view_cache_path(path), arrays)
    return sum(len(value) for value in arrays.values())


def stored_rotation(X_WCamera, X_CO) -> np.ndarray:
    """R_WO of a stored view: the centroid frame has the camera's axes, so R_WO = R_WCamera · R_CO."""
    return np.asarray(X_WCamera, dtype=float)[:3, :3] @ np.asarray(X_CO, dtype=float)[:3, :3]


def recorded_pose_on_table(obj, X_WCameras, X_COs, path) -> np.ndarray:
    """X_WO (4, 4) of the object as shard ``path`` recorded it: the views' stored rotation, placed on the
    table as every resting pose is (`dexdrake.objects.stable.rest_on_table`; the yaw turns about the
    table origin, which the centre of mass stands above)."""
    rotations = [stored_rotation(X_WCamera, X_CO) for X_WCamera, X_CO in zip(X_WCameras, X_COs)]
    if any(not np.allclose(R, rotations[0], atol=X_CO_TOLERANCE) for R in rotations[1:]):
        raise DexdrakeError(f"the views of shard {path} record different object rotations; its views cannot be "
                            "rendered again: regenerate the shard")
    X_WO = np.eye(4)
    X_WO[:3, :3] = rotations[0]
    return rest_on_table(X_WO, np.asarray(obj.surface_mesh().convex_hull.vertices), obj.mass_properties().p_OScm)


def mixed_pose_groups(directory) -> dict[tuple[str, int], int]:
    """{(object, meta_stable_pose_index): number of distinct resting rotations} for the groups of a
    dataset's shards whose views record more than one physical pose (the table's up in the object frame,
    R_WO^T e_z, which the yaw leaves alone, apart by more than 1e-3). Empty for a consistent dataset:
    training pairs every view with the grasps of its pose index across shards, and shards made on machines
    whose stable-pose solver orders near-ties differently would pair one end of a cylinder with the other's."""
    ups: dict[tuple[str, int], list[np.ndarray]] = {}
    for path in _shards(Path(directory)):
        with h5py.File(path, "r") as file:
            pose = int(file.attrs.get("meta_stable_pose_index", -1))
            for name, group in file["objects"].items():
                X_COs, X_WCameras = group["views/X_CO"], group["views/X_WCamera"]
                if len(X_COs):
                    up = stored_rotation(X_WCameras[0], X_COs[0]).T @ np.array([0.0, 0.0, 1.0])
                    ups.setdefault((str(name), pose), []).append(up)
    mixed = {}
    for key, vectors in ups.items():
        distinct: list[np.ndarray] = []
        for up in vectors:
            if not any(np.allclose(up, seen, atol=1e-3) for seen in distinct):
                distinct.append(up)
        if len(distinct) > 1:
            mixed[key] = len(distinct)
    return mixed


def render_view_cache(directory, progress: bool = False, workers: int = 1) -> dict:
    """Render the cache of every compact shard of ``directory`` that lacks one; -> counts.

    ``workers`` > 1 renders that many shards at a time in spawned processes (one torch thread each);
    every shard's cache is the same either way (each is rendered alone, from its own record)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise DexdrakeError(f"dataset directory {directory} does not exist")
    sources, view_config = _plan_sources(directory)
    present, missing = 0, []
    for path in _shards(directory):
        if view_cache_path(path).exists():
            present += 1
        else:
            missing.append(path)
    counts = {"rendered_shards": 0, "rendered_views": 0, "cached_shards": present}

    def account(path: Path, views: int) -> None:
        if views:
            counts["rendered_shards"] += 1
            counts["rendered_views"] += views
            if progress:
                print(f"dexdrake datagen: rendered {views} views of {path.name}", file=sys.stderr, flush=True)

    def source(path: Path):
        return sources.get(path.name[: -len(SHARD_SUFFIX)])

    if int(workers) <= 1 or len(missing) <= 1:
        for path in missing:
            account(path, render_shard_cache(path, source(path), view_config))
        return counts
    import concurrent.futures  # lazy: only a parallel render needs them
    import multiprocessing

    with concurrent.futures.ProcessPoolExecutor(max_workers=min(int(workers), len(missing)),
                                                mp_context=multiprocessing.get_context("spawn"),
                                                initializer=_render_worker_init) as pool:
        futures = {pool.submit(render_shard_cache, path, source(path), view_config): path for path in missing}
        for future in concurrent.futures.as_completed(futures):
            account(futures[future], future.result())
    return counts


def _render_worker_init() -> None:
    import torch  # lazy: the worker's own import

    torch.set_num_threads(1)
