"""`dexdrake datagen --relabel`: a proposal dataset's stored grasps executed again, their labels rewritten
in place, resumable, the other proposers' labels and everything else kept."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from dexdrake.datagen import relabel as relabel_lib
from dexdrake.datagen import shards as shard_lib
from dexdrake.datagen.proposals import LABEL_VERSION
from dexdrake.learning.dataset import OUTCOMES
from dexdrake.learning.proposal_data import read_proposal_shard

SHARDS = ("cylinder_00-p00-s000", "cylinder_00-p00-s001")


def _proposal_args(out, *extra):
    return ["datagen", "--proposals", "pretrained", "--out", str(out), "--objects", "cylinder_00", "--seed", "4",
            "--poses-per-object", "1", "--scenes-per-object", "2", "--scenes-per-shard", "1",
            "--generated-per-scene", "2", "--heuristic-per-scene", "1", "--candidates", "40",
            "--image-size", "320", "240", "--json", *extra]


def _make_stale(path, wrong_outcome: int):
    """Turn a shard into one of label version 1 whose every outcome reads ``wrong_outcome`` (rise 9 m)."""
    with h5py.File(path, "r+") as file:
        del file.attrs[relabel_lib.LABEL_VERSION_ATTRIBUTE]
        grasps = file["objects"]["cylinder_00"]["grasps"]
        grasps["outcomes"][...] = wrong_outcome
        grasps["rise"][...] = 9.0


@pytest.fixture(scope="module")
def proposal_dataset(tmp_path_factory):
    """A two-shard proposal dataset of the shipped generator (made once) and its true labels per shard."""
    from distributed import LocalCluster

    from dexdrake.cli.main import main

    out = tmp_path_factory.mktemp("relabel") / "props"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        assert main(_proposal_args(out, "--scheduler", cluster.scheduler_address)) == 0
    truth = {}
    for name in SHARDS:
        attributes, proposals = read_proposal_shard(out / f"{name}.h5")
        assert relabel_lib.label_version(attributes) == LABEL_VERSION  # new shards carry today's version
        truth[name] = (proposals.record.grasp_outcomes.copy(), proposals.record.grasp_rise.copy(),
                       proposals.grasp_proposer.copy())
    return out, truth


def _relabel(out, scheduler, *extra):
    from dexdrake.cli.main import main

    return main(["datagen", "--out", str(out), "--relabel", "--scheduler", scheduler, "--json", *extra])


def test_relabel_restores_the_labels_of_the_chosen_proposers_and_resumes(proposal_dataset, tmp_path, capsys,
                                                                         monkeypatch):
    from distributed import LocalCluster

    source, truth = proposal_dataset
    out = tmp_path / "props"
    import shutil

    shutil.copytree(source, out)
    # Both shards labelled "collision" by an older execution: the trial is deterministic, so executing
    # the stored grasps again gives back the true labels.
    collision = OUTCOMES.index("collision")
    for name in SHARDS:
        _make_stale(out / f"{name}.h5", collision)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        scheduler = cluster.scheduler_address
        # The second shard fails on every attempt: the first is relabelled and kept, the run says so.
        monkeypatch.setenv(shard_lib.FAIL_ENV, SHARDS[1])
        assert _relabel(out, scheduler, "--relabel-proposers", "generator") == 1
        summary = json.loads(capsys.readouterr().out)
        assert summary["relabel"]["shards_relabelled"] == 1 and summary["relabel"]["shards_left"] == 1
        first = out / f"{SHARDS[0]}.h5"
        before = first.stat().st_mtime_ns
        monkeypatch.delenv(shard_lib.FAIL_ENV)
        assert _relabel(out, scheduler, "--relabel-proposers", "generator") == 0
        summary = json.loads(capsys.readouterr().out)
        assert first.stat().st_mtime_ns == before  # the finished shard was not redone
        assert summary["relabel"]["shards_relabelled"] == 1 and summary["relabel"]["shards_left"] == 0
        # Nothing left to do: a third run executes nothing and touches no shard.
        assert _relabel(out, scheduler) == 0
        assert json.loads(capsys.readouterr().out)["relabel"]["trials"] == 0
        assert first.stat().st_mtime_ns == before
    generated_trials = 0
    for name in SHARDS:
        attributes, proposals = read_proposal_shard(out / f"{name}.h5")
        outcomes, rise, proposer = truth[name]
        generated = proposer == 0
        generated_trials += int(generated.sum())
        np.testing.assert_array_equal(proposals.record.grasp_outcomes[generated], outcomes[generated])
        # The shard stores the grasp in float32: executed again from it, the rise agrees to a millimetre.
        np.testing.assert_allclose(proposals.record.grasp_rise[generated], rise[generated], atol=1e-3)
        # The heuristic grasps were not executed again: they keep the stale label.
        assert np.all(proposals.record.grasp_outcomes[~generated] == collision)
        assert relabel_lib.label_version(attributes) == LABEL_VERSION
        assert attributes[relabel_lib.RELABELLED_PROPOSERS_ATTRIBUTE] == "generator"
        assert attributes[relabel_lib.RELABEL_CHANGED_ATTRIBUTE] == int((outcomes[generated] != collision).sum())
        np.testing.assert_array_equal(proposals.grasp_proposer, proposer)  # the rest of the shard is kept
    assert generated_trials >= 1
    assert not list(out.glob(".staging.*")) and not (out / ".dask-scratch").exists()
    # The summary is the shards': the generated proposals' lifted count is the true one.
    lifted = sum(int(((truth[name][2] == 0) & (truth[name][0] == 0)).sum()) for name in SHARDS)
    assert json.loads((out / "summary.json").read_text())["totals"]["proposers"]["generator"]["lifted"] == lifted


def test_relabel_refuses_what_it_cannot_do(tmp_path, capsys):
    from dexdrake.cli.main import main

    assert main(["datagen", "--out", str(tmp_path / "none"), "--relabel"]) == 2
    assert "none does not exist: --relabel needs a proposal dataset" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()  # nothing made
    (tmp_path / "empty").mkdir()
    assert main(["datagen", "--out", str(tmp_path / "empty"), "--relabel"]) == 2
    assert "has no plan.json: --relabel needs a proposal dataset" in capsys.readouterr().err
    assert main(["datagen", "--out", str(tmp_path / "empty"), "--relabel", "--candidates", "5"]) == 2
    assert "--candidates: a relabel run keeps the dataset's plan" in capsys.readouterr().err
    assert main(["datagen", "--out", str(tmp_path / "x"), "--relabel-proposers", "generator"]) == 2
    assert "--relabel-proposers only applies to a relabel run; add --relabel" in capsys.readouterr().err


def test_the_resting_pose_is_the_one_the_views_recorded_when_the_solver_orders_a_tie_another_way():
    from dexdrake.datagen.views import object_pose_on_table
    from dexdrake.objects import get_object

    obj = get_object("cylinder_00")
    poses = obj.stable_poses()
    assert abs(poses[0][1] - poses[1][1]) < 1e-9  # its two ends: a tie the solver may order either way
    spec = shard_lib.ShardSpec(name="cylinder_00-p00-s000", object_name="cylinder_00", source="cylinder_00",
                               split="train", pose_slot=0, stable_pose_index=0, yaw=0.9, block=0, num_grasps=1,
                               num_views=1, seed=1)
    X_WCamera = np.eye(4)
    X_WCamera[:3, :3] = object_pose_on_table(np.eye(4), 0.4)[:3, :3]  # any camera; R_CO follows from it

    def recorded(X_WO):
        X_CO = np.eye(4)
        X_CO[:3, :3] = X_WCamera[:3, :3].T @ X_WO[:3, :3]
        return X_CO

    # Recorded as the shard says: its own index and yaw, exactly.
    rest = relabel_lib.recorded_rest(obj, spec, X_WCamera, recorded(object_pose_on_table(poses[0][0], 0.9)))
    assert rest == {"stable_pose_index": 0, "yaw": 0.9}
    # Recorded with the other end down (the generating machine's pose 0 was this machine's pose 1).
    rest = relabel_lib.recorded_rest(obj, spec, X_WCamera, recorded(object_pose_on_table(poses[1][0], 0.9)))
    assert rest["stable_pose_index"] == 1
    np.testing.assert_allclose(object_pose_on_table(poses[1][0], rest["yaw"])[:3, :3],
                               object_pose_on_table(poses[1][0], 0.9)[:3, :3], atol=1e-9)
    # A rotation none of this machine's stable poses has: the recorded one, rested on the table.
    tilted = object_pose_on_table(poses[0][0], 0.9)
    tilted[:3, :3] = tilted[:3, :3] @ np.array([[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]])
    rest = relabel_lib.recorded_rest(obj, spec, X_WCamera, recorded(tilted))
    X_WO = rest["resting_pose"]
    np.testing.assert_allclose(X_WO[:3, :3], tilted[:3, :3], atol=1e-12)
    hull_W = obj.surface_mesh().convex_hull.vertices @ X_WO[:3, :3].T + X_WO[:3, 3]
    assert abs(hull_W[:, 2].min()) < 1e-9  # on the table


def test_a_trial_at_a_resting_pose_is_the_trial_at_that_stable_pose(proposal_dataset):
    from dexdrake.datagen.lift_trial import LiftTrialConfig, run_lift_trial
    from dexdrake.datagen.views import object_pose_on_table
    from dexdrake.objects import get_object

    source, _ = proposal_dataset
    _, proposals = read_proposal_shard(source / f"{SHARDS[0]}.h5")
    record, obj = proposals.record, get_object("cylinder_00")
    X_OG = np.eye(4)
    X_OG[:3, :3], X_OG[:3, 3] = record.grasp_rotations[0], record.grasp_translations[0]
    config = LiftTrialConfig(approach_distance=0.025, approach_overshoot=0.02)
    by_index = run_lift_trial(obj, X_OG, record.grasp_joints[0], stable_pose_index=1, yaw=0.5, config=config)
    at_pose = run_lift_trial(obj, X_OG, record.grasp_joints[0], config=config,
                             resting_pose=object_pose_on_table(obj.stable_poses()[1][0], 0.5))
    assert at_pose.outcome == by_index.outcome and abs(at_pose.object_rise - by_index.object_rise) < 1e-3
    with pytest.raises(relabel_lib.DexdrakeError, match="resting_pose must be a finite 4x4"):
        run_lift_trial(obj, X_OG, record.grasp_joints[0], resting_pose=np.eye(3))


def test_a_stopped_relabel_says_how_many_shards_are_left(tmp_path, capsys):
    import argparse

    from dexdrake.cli import datagen as datagen_cli

    (tmp_path / "summary.md").write_text("# summary\n")
    summary = {"shards": {"stopped": True, "failed": {}, "done": 710, "planned": 710}}
    args = argparse.Namespace(json=False, out=str(tmp_path))
    assert datagen_cli._report(args, summary, "shards", progress="290 shards left to relabel") == 0
    assert "stopped after --stop-after with 290 shards left to relabel; rerun" in capsys.readouterr().err
    assert datagen_cli._report(args, summary, "shards") == 0  # a generating run counts the plan's
    assert "with 710 of 710 shards done; rerun" in capsys.readouterr().err
