"""`dexdrake datagen`: rendered views, shard planning, and Dask runs with a killed worker, a failed shard
and a corrupted shard (tiny counts and 320x240 images so the default run stays short)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dexdrake.datagen import shards as shard_lib
from dexdrake.errors import DexdrakeError

SMALL_VIEWS = {"width": 320, "height": 240}


def _settings(**overrides) -> shard_lib.PlanSettings:
    values = dict(seed=3, objects=("cylinder_00", "mug_00"), grasps_per_object=4, views_per_object=4,
                  poses_per_object=1, grasps_per_shard=2, view_config=SMALL_VIEWS)
    values.update(overrides)
    return shard_lib.PlanSettings(**values)


def test_views_have_finite_bps_and_a_centroid_frame_on_the_object():
    from scipy.spatial import cKDTree

    from dexdrake.datagen.heuristic_sampler import sample_surface
    from dexdrake.datagen.views import SKIP_TOO_FEW_POINTS, ViewConfig, ViewRenderer, look_at, object_pose_on_table
    from dexdrake.learning import bps
    from dexdrake.objects import get_object

    obj = get_object("cylinder_00")
    X_WO = object_pose_on_table(obj.stable_poses()[0][0], yaw=0.7)
    config = ViewConfig(**SMALL_VIEWS)
    renderer = ViewRenderer(obj, X_WO, config)
    views, skipped = renderer.sample_views(5, np.random.default_rng(0))
    assert len(views) == 5 and sum(skipped.values()) == 0
    surface_O, _ = sample_surface(obj.surface_mesh(), 20000, np.random.default_rng(1))
    for view in views:
        assert view.bps.shape == (bps.NUM_BASIS_POINTS,) and view.bps.dtype == np.float32
        assert np.all(np.isfinite(view.bps)) and view.bps.min() >= 0 and view.bps.max() < 0.5
        assert view.num_points >= config.min_points
        # The camera is where the sampler puts it: 0.5-0.9 m from the object, 25-65 deg up.
        offset = view.X_WCamera[:3, 3] - renderer.p_WCenter
        assert 0.5 - 0.06 < np.linalg.norm(offset) < 0.9 + 0.06
        elevation = math.degrees(math.asin(offset[2] / np.linalg.norm(offset)))
        assert 20 < elevation < 70
        # X_CO maps the object into the centroid frame: its points lie around the origin, and the
        # rendered cloud (re-derived here) lies on the transformed surface.
        surface_C = surface_O @ view.X_CO[:3, :3].T + view.X_CO[:3, 3]
        assert np.linalg.norm(surface_C.mean(axis=0)) < 0.5 * np.linalg.norm(obj.size)
        points_Camera = renderer.object_cloud(view.X_WCamera)
        points_C = points_Camera - view.X_CameraCentroid[:3, 3]
        assert np.linalg.norm(points_C.mean(axis=0)) < 1e-9
        gap, _ = cKDTree(surface_C).query(points_C)
        assert np.percentile(gap, 95) < 0.006
        np.testing.assert_allclose(bps.encode(points_C), view.bps, atol=1e-6)
    # A camera that looks away from the object sees no object: the view is skipped with its reason.
    X_away = look_at(renderer.p_WCenter + [0.6, 0.0, 0.4], renderer.p_WCenter + [1.5, 0.0, 0.4])
    view, reason = renderer.view(X_away)
    assert view is None and reason == SKIP_TOO_FEW_POINTS


def test_plan_is_deterministic_and_a_different_plan_is_refused(tmp_path):
    from dexdrake.objects import get_object

    objects = [get_object(name) for name in ("cylinder_00", "mug_00")]
    plan = shard_lib.plan_run(objects, _settings(grasps_per_object=7, views_per_object=5, poses_per_object=2))
    again = shard_lib.plan_run(objects, _settings(grasps_per_object=7, views_per_object=5, poses_per_object=2))
    assert plan == again
    # Budgets are split over poses and blocks without loss.
    for obj in objects:
        mine = [s for s in plan.shards if s.object_name == obj.name]
        assert sum(s.num_grasps for s in mine) == 7 and sum(s.num_views for s in mine) == 5
        assert max(s.num_grasps for s in mine) <= 2 and {s.pose_slot for s in mine} == {0, 1}
    assert len({s.seed for s in plan.shards}) == len(plan.shards)
    other = shard_lib.plan_run(objects, _settings(seed=4, grasps_per_object=7, views_per_object=5, poses_per_object=2))
    assert {s.seed for s in other.shards}.isdisjoint({s.seed for s in plan.shards})

    assert shard_lib.load_or_write_plan(tmp_path, plan) is False
    assert shard_lib.load_or_write_plan(tmp_path, plan) is True
    with pytest.raises(DexdrakeError, match="grasps_per_object"):
        shard_lib.load_or_write_plan(tmp_path, shard_lib.plan_run(objects, _settings(grasps_per_object=9)))
    finished, pending, corrupt = shard_lib.check_shards(tmp_path, plan)
    assert finished == [] and len(pending) == len(plan.shards) and corrupt == {}


def _run_cli(capsys, out, *extra) -> tuple[int, dict, str]:
    from dexdrake.cli.main import main

    code = main(["datagen", "--out", str(out), "--objects", "cylinder_00", "mug_00", "--grasps-per-object", "4",
                 "--views-per-object", "4", "--poses-per-object", "1", "--grasps-per-shard", "2",
                 "--image-size", "320", "240", "--workers", "2", "--seed", "3", "--json", *extra])
    captured = capsys.readouterr()
    return code, json.loads(captured.out), captured.err


def _shard_fingerprint(path):
    import h5py

    with h5py.File(path, "r") as file:
        group = next(iter(file["objects"].values()))
        return (group["grasps/translations"][()].tobytes(), group["grasps/outcomes"][()].tobytes(),
                group["views/bps"][()].tobytes())


def test_two_worker_run_survives_a_killed_worker_resumes_and_regenerates_a_corrupt_shard(tmp_path, monkeypatch, capsys):
    from dexdrake.learning.dataset import open_dataset

    out = tmp_path / "data"
    marker = tmp_path / "crashed.txt"
    # Run 1: the worker running mug_00-p00-b000 dies (os._exit) mid-shard on its first attempt, and
    # cylinder_00-p00-b001 fails on every attempt (as a crash of the whole run would leave it).
    monkeypatch.setenv(shard_lib.CRASH_ONCE_ENV, f"mug_00-p00-b000:{marker}")
    monkeypatch.setenv(shard_lib.FAIL_ENV, "cylinder_00-p00-b001")
    code, summary, err = _run_cli(capsys, out)
    assert marker.exists(), "the crash hook did not fire"
    assert code == 1 and list(summary["shards"]["failed"]) == ["cylinder_00-p00-b001"]
    done = sorted(p.name for p in out.glob("*.h5"))
    assert done == ["cylinder_00-p00-b000.h5", "mug_00-p00-b000.h5", "mug_00-p00-b001.h5"]
    assert not summary["complete"] and summary["shards"]["done"] == 3
    before = {name: (out / name).stat().st_mtime_ns for name in done}
    fingerprint = _shard_fingerprint(out / "mug_00-p00-b001.h5")

    # Corrupt one finished shard (truncate it), then resume with the same command and no hooks.
    monkeypatch.delenv(shard_lib.CRASH_ONCE_ENV)
    monkeypatch.delenv(shard_lib.FAIL_ENV)
    corrupt = out / "mug_00-p00-b001.h5"
    corrupt.write_bytes(corrupt.read_bytes()[:500])
    code, summary, err = _run_cli(capsys, out)
    assert code == 0 and summary["complete"] and summary["shards"]["resumed"]
    assert "mug_00-p00-b001" in err and "corrupt" in err
    assert summary["shards"]["corrupt_regenerated"] == ["mug_00-p00-b001"]
    assert summary["shards"]["generated_this_run"] == 2
    # Nothing finished was redone: the two intact shards are untouched; the regenerated one is identical.
    for name in ("cylinder_00-p00-b000.h5", "mug_00-p00-b000.h5"):
        assert (out / name).stat().st_mtime_ns == before[name]
    assert _shard_fingerprint(corrupt) == fingerprint

    dataset = open_dataset(out)
    assert [record.name for record in dataset.objects] == ["cylinder_00", "mug_00"]
    for record in dataset.objects:
        assert record.num_views == 4 and 1 <= record.num_grasps <= 4
        assert np.all(np.isfinite(record.view_X_WCamera)) and np.all(np.isfinite(record.view_bps))
        assert summary["per_object"][record.name]["trials"] == record.num_grasps
        assert sum(summary["per_object"][record.name]["outcomes"].values()) == record.num_grasps
    assert summary["totals"]["trials"] == sum(r.num_grasps for r in dataset.objects)
    assert summary["timing"]["workers"] == 2 and summary["timing"]["trials_per_s"] > 0
    written = json.loads((out / "summary.json").read_text())
    assert written["totals"] == summary["totals"]
    assert (out / "summary.md").read_text().startswith("# dexdrake datagen summary")
    assert not (out / ".dask-scratch").exists()


def test_scheduler_address_uses_an_existing_cluster(tmp_path):
    from distributed import LocalCluster

    from dexdrake.datagen.runner import DatagenOptions, run_datagen
    from dexdrake.learning.dataset import open_dataset

    settings = _settings(objects=("mug_00",), grasps_per_object=1, views_per_object=1)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        summary = run_datagen(DatagenOptions(out=tmp_path, settings=settings, scheduler=cluster.scheduler_address,
                                             progress=False))
    assert summary["complete"] and summary["timing"]["workers"] == 1
    record = open_dataset(tmp_path).objects[0]
    assert record.name == "mug_00" and record.num_grasps == 1 and record.num_views == 1
    # The summary rebuilt from the shards and the stored plan alone is the run's own.
    from dexdrake.datagen.runner import refresh_summary

    (tmp_path / "summary.md").unlink()
    rebuilt = refresh_summary(tmp_path)
    assert rebuilt["per_object"] == summary["per_object"] and rebuilt["totals"] == summary["totals"]
    assert rebuilt["per_family"]["mug"]["trials"] == 1 and (tmp_path / "summary.md").is_file()


def test_the_plan_and_every_shard_record_the_lift_trial_and_another_trial_is_refused(tmp_path):
    import h5py
    from distributed import LocalCluster

    from dexdrake.datagen.runner import DatagenOptions, run_datagen

    # Only what differs from the default trial is planned; a plan of the default trial has no "trial".
    assert shard_lib.trial_overrides(contact="point", press_depth=0.0) == {}
    assert "trial" not in _settings().to_json()
    with pytest.raises(DexdrakeError, match="'pad_grip'"):
        shard_lib.trial_overrides(pad_grip=2.0)
    with pytest.raises(DexdrakeError, match="contact must be one of"):
        shard_lib.trial_overrides(contact="soft")

    pressed = shard_lib.trial_overrides(press_depth=0.03)
    assert pressed == {"press_depth": 0.03}
    settings = _settings(objects=("mug_00",), grasps_per_object=1, views_per_object=1, trial=pressed)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        summary = run_datagen(DatagenOptions(out=tmp_path, settings=settings, scheduler=cluster.scheduler_address,
                                             progress=False))
        assert summary["complete"] and summary["trial"]["press_depth"] == 0.03
        assert json.loads((tmp_path / "plan.json").read_text())["settings"]["trial"] == {"press_depth": 0.03}
        assert "changed from the default trial: press_depth 0.03" in (tmp_path / "summary.md").read_text()
        (shard,) = tmp_path.glob("*.h5")
        with h5py.File(shard, "r") as file:
            recorded = json.loads(file.attrs["meta_trial"])
        assert recorded == shard_lib.trial_description(shard_lib.trial_config(pressed))
        # The same directory with another trial: refused before anything runs, naming the setting.
        with pytest.raises(DexdrakeError, match="trial"):
            run_datagen(DatagenOptions(out=tmp_path, settings=_settings(objects=("mug_00",), grasps_per_object=1,
                                                                        views_per_object=1),
                                       scheduler=cluster.scheduler_address, progress=False))
    # A shard labelled by another trial than its plan's (the code's default changed since) is stale.
    from dexdrake.objects import get_object

    plan = shard_lib.plan_run([get_object("mug_00")], settings)
    assert shard_lib.check_shards(tmp_path, plan)[2] == {}
    with h5py.File(shard, "r+") as file:
        file.attrs["meta_trial"] = json.dumps({**recorded, "press_depth": 0.02})
    finished, pending, corrupt = shard_lib.check_shards(tmp_path, plan)
    assert finished == [] and list(corrupt) == [shard.stem]
    assert "another lift trial (press_depth 0.02 -> 0.03)" in corrupt[shard.stem]
    # A shard written before trials were recorded is judged by its generator version alone.
    with h5py.File(shard, "r+") as file:
        del file.attrs["meta_trial"]
    assert shard_lib.check_shards(tmp_path, plan)[2] == {}


def test_family_rates_group_variants_and_keep_both_criteria():
    from dexdrake.datagen.runner import family_of, family_rates, summary_markdown

    assert family_of("mug_03") == "mug" and family_of("power_drill") == "power_drill" and family_of("l_shape_00") == "l_shape"

    def entry(trials, lifted, risen, collision, poses):
        outcomes = {"lifted": lifted, "slipped": 0, "dropped": trials - lifted - collision, "collision": collision}
        return {"split": "train", "trials": trials, "outcomes": outcomes, "risen": risen, "views": 3,
                "positive_rate": 0.0, "risen_rate": 0.0, "collision_rate": 0.0,
                "poses": {str(k): {"trials": 5, "lifted": v} for k, v in enumerate(poses)}}

    per_object = {"mug_00": entry(10, 4, 5, 0, [4, 0]), "mug_01": entry(12, 2, 3, 2, [2]),
                  "knife_00": entry(6, 0, 1, 0, [0])}
    families = family_rates(per_object)
    assert list(families) == ["knife", "mug"]
    mug = families["mug"]
    assert (mug["objects"], mug["trials"], mug["simulated"], mug["lifted"], mug["risen"]) == (2, 22, 20, 6, 8)
    assert mug["lifted_rate"] == 0.3 and mug["risen_rate"] == 0.4
    assert (mug["poses"], mug["poses_without_lifted"]) == (3, 1) and families["knife"]["poses_without_lifted"] == 1
    summary = {"settings": {"seed": 0}, "complete": True, "shards": {"done": 1, "planned": 1},
               "totals": {"objects": 3, "trials": 28, "outcomes": {}, "positive_rate": 0.0, "risen_rate": 0.0,
                          "collision_rate": 0.0, "views": 9, "views_skipped": {}},
               "timing": {"wall_time_s": 1.0, "trials_this_run": 0, "workers": 1, "trials_per_s": 0.0,
                          "trials_per_s_per_worker": 0.0},
               "per_object": per_object}
    text = summary_markdown(summary)
    assert "| mug | 2 | 22 | 20 | 30.0% | 40.0% | 1 of 3 |" in text and text.index("Per family") < text.index("| mug_00 |")


def test_refresh_summary_needs_a_datagen_output(tmp_path):
    from dexdrake.datagen import runner

    with pytest.raises(DexdrakeError, match="plan.json"):
        runner.refresh_summary(tmp_path)


def test_stop_after_keeps_the_finished_shards_and_the_same_command_resumes(tmp_path):
    """--stop-after: a run past its time stops with what it finished (nothing half-written), says so in
    its summary, and the same settings resume to the complete dataset."""
    from distributed import LocalCluster

    from dexdrake.datagen.runner import DatagenOptions, run_datagen

    settings = _settings(objects=("mug_00",), grasps_per_object=2, views_per_object=2, grasps_per_shard=1)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        stopped = run_datagen(DatagenOptions(out=tmp_path, settings=settings, scheduler=cluster.scheduler_address,
                                             progress=False, stop_after=0.0))
        assert stopped["shards"]["stopped"] and not stopped["complete"] and stopped["shards"]["done"] < 2
        assert "stopped by --stop-after" in (tmp_path / "summary.md").read_text()
        assert not list(tmp_path.glob(".*.tmp"))
        resumed = run_datagen(DatagenOptions(out=tmp_path, settings=settings, scheduler=cluster.scheduler_address,
                                             progress=False))
    assert resumed["complete"] and not resumed["shards"]["stopped"] and resumed["shards"]["done"] == 2


def test_a_second_run_on_the_same_directory_is_refused_while_the_first_holds_it(tmp_path, capsys):
    from dexdrake.cli.main import main
    from dexdrake.datagen.run_lock import exclusive_run

    out = tmp_path / "data"
    with exclusive_run(out):
        code = main(["datagen", "--out", str(out), "--objects", "mug_00", "--grasps-per-object", "1",
                     "--views-per-object", "1", "--workers", "1"])
        assert code == 2 and "another dexdrake datagen is running on" in capsys.readouterr().err
        assert list(out.iterdir()) == []  # nothing planned or written
    with exclusive_run(out):  # released with the first holder; a killed holder's lock goes with it
        pass
