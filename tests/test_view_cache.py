"""Compact shards: the views' BPS moves to a cache that renders back bit for bit."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from dexdrake.datagen import view_cache
from dexdrake.errors import DexdrakeError
from dexdrake.learning.dataset import open_dataset, view_cache_path


def _shard(directory: Path) -> Path:
    """The one shard of a test dataset directory."""
    (shard,) = sorted(directory.glob("*.h5"))
    return shard


@pytest.fixture(scope="module")
def made_shard(tmp_path_factory) -> Path:
    """A datagen run of one small object, not compact: (plan.json, one shard with its BPS inline)."""
    from dexdrake.cli.main import main

    out = tmp_path_factory.mktemp("datagen")
    assert main(["datagen", "--out", str(out), "--objects", "cylinder_00", "--grasps-per-object", "2",
                 "--views-per-object", "3", "--poses-per-object", "1", "--grasps-per-shard", "2",
                 "--image-size", "320", "240", "--workers", "1", "--seed", "3", "--json"]) == 0
    return _shard(out)


@pytest.fixture
def dataset(tmp_path, made_shard):
    shutil.copy(made_shard, tmp_path / made_shard.name)
    shutil.copy(made_shard.parent / "plan.json", tmp_path / "plan.json")
    return tmp_path


def test_compacting_keeps_the_data_and_a_lost_cache_renders_back_identically(dataset):
    original = open_dataset(dataset).objects[0]
    size = _shard(dataset).stat().st_size
    assert view_cache.compact_dataset(dataset) == 1
    assert view_cache.compact_dataset(dataset) == 0  # already compact
    assert _shard(dataset).stat().st_size < size
    compact = open_dataset(dataset).objects[0]
    np.testing.assert_array_equal(compact.view_bps, original.view_bps.astype(np.float32))
    np.testing.assert_array_equal(compact.grasp_outcomes, original.grasp_outcomes)

    view_cache_path(_shard(dataset)).unlink()
    with pytest.raises(DexdrakeError, match=r"`dexdrake datagen --out \S+ --render-views`") as error:
        open_dataset(dataset)
    # The command the message names is one the command line accepts.
    from dexdrake.cli.main import main

    command = str(error.value).split("`")[1].split()
    assert command[:2] == ["dexdrake", "datagen"] and main(command[1:] + ["--json"]) == 0
    view_cache_path(_shard(dataset)).unlink()
    counts = view_cache.render_view_cache(dataset)
    assert counts["rendered_views"] == original.num_views
    np.testing.assert_array_equal(open_dataset(dataset).objects[0].view_bps, original.view_bps.astype(np.float32))


def test_a_view_that_renders_differently_is_refused(dataset):
    import h5py

    view_cache.compact_dataset(dataset)
    view_cache_path(_shard(dataset)).unlink()
    with h5py.File(_shard(dataset), "r+") as file:
        group = next(iter(file["objects"].values()))
        X_CO = group["views/X_CO"][()]
        X_CO[0, 0, 3] += 0.01  # the stored centroid no longer matches the render
        group["views/X_CO"][...] = X_CO
    with pytest.raises(DexdrakeError, match="renders differently"):
        view_cache.render_view_cache(dataset)


def test_a_resting_pose_this_machine_solves_another_way_renders_as_the_shard_recorded_it(dataset, monkeypatch):
    """Another trimesh / qhull can turn a near-symmetric object's stable pose about its own axes; the
    cache then renders the rotation the shard's views recorded, and still checks every centroid."""
    from dexdrake.objects.model import ObjectModel

    original = open_dataset(dataset).objects[0]
    view_cache.compact_dataset(dataset)
    view_cache_path(_shard(dataset)).unlink()
    solved = ObjectModel.stable_poses
    turn = np.eye(4)
    turn[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # 90 deg about O's z

    def turned(self, max_count=8):
        return [(X_TO @ turn, probability) for X_TO, probability in solved(self, max_count)]

    monkeypatch.setattr(ObjectModel, "stable_poses", turned)
    assert view_cache.render_view_cache(dataset)["rendered_views"] == original.num_views
    np.testing.assert_allclose(open_dataset(dataset).objects[0].view_bps, original.view_bps, atol=1e-6)


def test_a_parallel_render_writes_the_same_caches(dataset):
    """Two shards rendered by two spawned workers: each cache as a render in this process makes it."""
    original = open_dataset(dataset).objects[0]
    view_cache.compact_dataset(dataset)
    shard = _shard(dataset)
    twin = shard.with_name(shard.name.replace(".h5", "-twin.h5"))
    shutil.copy(shard, twin)
    for path in (shard, twin):
        view_cache_path(path).unlink(missing_ok=True)
    counts = view_cache.render_view_cache(dataset, workers=2)
    assert counts == {"rendered_shards": 2, "rendered_views": 2 * original.num_views, "cached_shards": 0}
    (record,) = open_dataset(dataset).objects  # one object: the two shards' records joined
    np.testing.assert_array_equal(record.view_bps, np.concatenate([original.view_bps] * 2).astype(np.float32))
    assert view_cache.render_view_cache(dataset, workers=2)["cached_shards"] == 2  # nothing left to render


def test_the_committed_splits_record_one_physical_pose_per_pose_index_and_a_flipped_shard_is_found(tmp_path):
    import h5py

    from dexdrake.paths import TEST_SPLIT, TRAINING_SPLIT

    repository = Path(__file__).resolve().parents[1]
    for split in (TRAINING_SPLIT, TEST_SPLIT):
        assert view_cache.mixed_pose_groups(repository / split) == {}, split
    # Two shards of one (object, pose index) group, one of them recorded with the object the other end up.
    first = sorted((repository / TEST_SPLIT).glob("*.h5"))[0]
    with h5py.File(first, "r") as file:
        pose = int(file.attrs["meta_stable_pose_index"])
    for name in ("a.h5", "b.h5"):
        shutil.copyfile(first, tmp_path / name)
    assert view_cache.mixed_pose_groups(tmp_path) == {}
    with h5py.File(tmp_path / "b.h5", "r+") as file:
        name = next(iter(file["objects"]))
        X_CO = file["objects"][name]["views/X_CO"]
        flipped = X_CO[()]
        flipped[:, :3, :3] = flipped[:, :3, :3] @ np.diag([1.0, -1.0, -1.0])
        X_CO[...] = flipped
    assert view_cache.mixed_pose_groups(tmp_path) == {(name, pose): 2}
