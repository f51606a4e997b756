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
