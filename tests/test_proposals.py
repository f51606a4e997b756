"""Proposal labelling (`dexdrake datagen --proposals`), the evaluator's proposal share and its report
(`dexdrake metrics evaluator`): tiny runs (one object, a few scenes, 320x240 images) and synthetic data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dexdrake.errors import DexdrakeError
from dexdrake.learning.dataset import EvaluatorTrainingSet, ObjectRecord, open_dataset
from dexdrake.learning.evaluator_report import evaluator_report, roc_auc, score_proposals
from dexdrake.learning.proposal_data import ProposalRecord, read_proposals, write_proposal_shard

SMALL_VIEWS = {"width": 320, "height": 240}
BPS_DIM = 16


def _rotation(rng) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def _record(name: str, grasps: int, views: int, rng, outcomes=None, split="train") -> ObjectRecord:
    X_CO = np.repeat(np.eye(4)[None], views, axis=0)
    for k in range(views):
        X_CO[k, :3, :3] = _rotation(rng)
        X_CO[k, :3, 3] = rng.normal(scale=0.05, size=3)
    if outcomes is None:
        outcomes = rng.choice(["lifted", "slipped", "dropped", "collision"], size=grasps)
    return ObjectRecord(name=name, split=split, grasp_rotations=np.array([_rotation(rng) for _ in range(grasps)]),
                        grasp_translations=rng.normal(scale=0.05, size=(grasps, 3)),
                        grasp_joints=rng.normal(scale=0.1, size=(grasps, 12)), grasp_outcomes=np.asarray(outcomes),
                        view_bps=rng.random((views, BPS_DIM)).astype(np.float32), view_X_CO=X_CO,
                        grasp_rise=rng.random(grasps).astype(np.float32) * 0.3)


def _proposals(name: str, scenes: int, per_scene: int, rng, split="train") -> ProposalRecord:
    record = _record(name, scenes * per_scene, scenes, rng, split=split)
    view = np.repeat(np.arange(scenes), per_scene)
    proposer = np.tile(np.arange(per_scene) % 2, scenes)
    return ProposalRecord(record, view, proposer)


# --- the report ---------------------------------------------------------------------------------


def test_roc_auc_of_a_perfect_a_reversed_and_a_constant_scorer():
    labels = np.array([0, 1, 0, 1, 1, 0, 0])
    assert roc_auc(labels.astype(float), labels) == 1.0
    assert roc_auc(-labels.astype(float), labels) == 0.0
    assert roc_auc(np.zeros(7), labels) == 0.5  # ties count one half
    # One positive above two of four negatives, below the other two.
    assert roc_auc([0.1, 0.5, 0.2, 0.9, 0.8], [0, 1, 0, 0, 0]) == 0.5
    assert np.isnan(roc_auc([0.3, 0.4], [1, 1]))


def test_report_picks_against_the_oracle_for_perfect_and_reversed_scores():
    rng = np.random.default_rng(0)
    proposals = [_proposals("a_00", 5, 4, rng), _proposals("b_00", 3, 4, rng)]
    truth = [p.record.positive_mask.astype(float) for p in proposals]
    perfect = evaluator_report(proposals, truth)
    reversed_ = evaluator_report(proposals, [-t for t in truth])
    scenes = perfect["pools"]["all"]["scenes"]
    oracle = sum(bool(p.record.positive_mask[p.grasp_view == v].any()) for p in proposals for v in range(p.num_scenes))
    failing = sum(bool((~p.record.positive_mask[p.grasp_view == v]).any()) for p in proposals for v in range(p.num_scenes))
    assert scenes == 8 and len(perfect["scenes"]) == 8
    assert perfect["pools"]["all"]["auc"] == 1.0 and reversed_["pools"]["all"]["auc"] == 0.0
    # The perfect scorer picks a lifting candidate wherever one exists; the reversed one only where all lift.
    assert perfect["pools"]["all"]["picks"] == perfect["pools"]["all"]["oracle_scenes"] == oracle
    assert reversed_["pools"]["all"]["picks"] == scenes - failing
    for pool in ("generator", "heuristic"):
        assert perfect["pools"][pool]["scenes"] == 8 and perfect["pools"][pool]["candidates"] == 16
        assert perfect["pools"][pool]["pick_rate"] == perfect["pools"][pool]["oracle_rate"]
    # The scorer sees each grasp in its own scene's centroid frame: R_CG = R_CO R_OG.
    seen = []

    def scorer(bps, rotation, translation, joints):
        seen.append((bps.copy(), rotation.copy(), joints.copy()))
        return np.zeros(len(bps))

    score_proposals(proposals[:1], scorer)
    bps, rotation, joints = seen[0]
    p = proposals[0]
    np.testing.assert_allclose(bps, p.record.view_bps[p.grasp_view])
    np.testing.assert_allclose(joints, p.record.grasp_joints)  # each grasp's own preshape
    expected = p.record.view_X_CO[p.grasp_view, :3, :3] @ p.record.grasp_rotations
    np.testing.assert_allclose(rotation.reshape(-1, 3, 3), expected, atol=1e-6)


# --- the evaluator's share ----------------------------------------------------------------------


def test_the_proposal_share_is_held_in_every_epoch_and_proposals_keep_their_scene():
    rng = np.random.default_rng(1)
    objects = [_record("a_00", 40, 6, rng), _record("b_00", 25, 9, rng)]
    proposals = [_proposals("a_00", 4, 3, rng), _proposals("c_00", 2, 5, rng)]
    plain = EvaluatorTrainingSet(objects, seed=5)
    mixed = EvaluatorTrainingSet(objects, seed=5, proposals=proposals, proposal_share=0.4)
    default = EvaluatorTrainingSet(objects, seed=5, proposals=proposals)
    assert default.proposal_share == 0.3
    pool = 4 * 3 + 2 * 5
    for epoch in range(4):
        for training_set in (plain, mixed, default):
            training_set.set_epoch(epoch)
        share = mixed.is_proposal.mean()
        assert abs(share - 0.4) <= 1.0 / len(mixed) and abs(default.is_proposal.mean() - 0.3) <= 1.0 / len(default)
        base = ~mixed.is_proposal
        # The base items are those of the plain set (the proposals are drawn after them).
        assert base.sum() == len(plain)
        everything, alone = mixed.batch(np.arange(len(mixed))), plain.batch(np.arange(len(plain)))
        for key in ("bps", "rotation", "translation", "label"):
            np.testing.assert_array_equal(everything[key][base].numpy(), alone[key].numpy())
        # Every proposal comes as often as any other (fewer than a round apart), with its own scene's view.
        picked = np.flatnonzero(mixed.is_proposal)
        columns = mixed._columns
        local = columns["view"][picked] - len(mixed.view_object)
        assert local.min() >= 0 and local.max() < 6
    flat = [(p, g) for p in proposals for g in range(p.num_grasps)]
    views = [p.record.view_bps[p.grasp_view[g]] for p, g in flat]
    rotations = [p.record.view_X_CO[p.grasp_view[g], :3, :3] @ p.record.grasp_rotations[g] for p, g in flat]
    labels = [float(p.record.positive_mask[g]) for p, g in flat]
    items = mixed.batch(picked)
    counts = np.zeros(pool, int)
    for k in range(len(picked)):
        matches = [j for j in range(pool) if np.allclose(items["rotation"][k].numpy().reshape(3, 3), rotations[j], atol=1e-5)]
        assert len(matches) == 1
        j = matches[0]
        counts[j] += 1
        np.testing.assert_array_equal(items["bps"][k].numpy(), views[j])
        assert items["label"][k].item() == labels[j]
    assert counts.max() - counts.min() <= 1
    with pytest.raises(DexdrakeError, match="proposal_share"):
        EvaluatorTrainingSet(objects, proposals=proposals, proposal_share=1.0)
    with pytest.raises(DexdrakeError, match="needs proposals"):
        EvaluatorTrainingSet(objects, proposal_share=0.3)


def test_recipe_keys_and_train_evaluator_with_proposals_store_them(tmp_path, capsys):
    from dexdrake.cli.main import main
    from dexdrake.learning import checkpoints, recipes
    from dexdrake.learning.dataset import DatasetWriter

    recipe = recipes.load_recipe("evaluator", overrides={"proposals": "some/dir", "proposal_share": 0.35})
    assert recipe.proposals == "some/dir" and recipe.to_dict()["proposal_share"] == 0.35
    with pytest.raises(DexdrakeError, match="--proposals applies to `train evaluator` only"):
        recipes.load_recipe("gan", overrides={"proposals": "some/dir"})
    with pytest.raises(DexdrakeError, match="proposal_share"):
        recipes.load_recipe("evaluator", text="{proposal_share: 1.5}")

    rng = np.random.default_rng(2)
    DatasetWriter(tmp_path / "data").write_shard("a", [_record("a_00", 30, 5, rng), _record("b_00", 20, 4, rng)])
    write_proposal_shard(tmp_path / "props", "a-p00-s000", _proposals("a_00", 3, 4, rng),
                         generator_version="test", seed=0, metadata={"stable_pose_index": 0})
    write_proposal_shard(tmp_path / "props", "z-p00-s000", _proposals("z_00", 2, 2, rng, split="test"),
                         generator_version="test", seed=0)
    code = main(["train", "evaluator", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "run"),
                 "--proposals", str(tmp_path / "props"), "--proposal-share", "0.4", "--epochs", "1",
                 "--batch-size", "8", "--hidden-width", "8", "--block-width", "8", "--no-progress", "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["recipe"]["proposals"] == str(tmp_path / "props") and summary["recipe"]["proposal_share"] == 0.4
    metadata = checkpoints.load(tmp_path / "run" / "evaluator", "evaluator").checkpoint_metadata
    assert metadata["recipe"]["proposal_share"] == 0.4 and metadata["recipe"]["proposals"] == str(tmp_path / "props")
    assert metadata["proposal_grasps"] == 12  # the train split's proposals only

    # The report on the held-out split through the CLI, with the evaluator just trained.
    code = main(["metrics", "evaluator", "--data", str(tmp_path / "props"), "--model", str(tmp_path / "run"),
                 "--json", "--report", str(tmp_path / "report.md")])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["objects"] == ["z_00"] and report["pools"]["all"]["scenes"] == 2
    assert (tmp_path / "report.md").read_text().startswith("# Evaluator")

    # An evaluator that reads the joints: trained, stored (config.yaml says so; the pose-only one's stays
    # without the key) and scored on the proposals with each grasp's joints.
    with pytest.raises(DexdrakeError, match="--reads-joints applies to `train evaluator` only"):
        recipes.load_recipe("gan", overrides={"reads_joints": True})
    code = main(["train", "evaluator", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "joints"),
                 "--proposals", str(tmp_path / "props"), "--reads-joints", "--epochs", "1", "--batch-size", "8",
                 "--hidden-width", "8", "--block-width", "8", "--no-progress", "--json"])
    assert code == 0 and json.loads(capsys.readouterr().out)["recipe"]["reads_joints"] is True
    assert checkpoints.load(tmp_path / "joints" / "evaluator", "evaluator").config.joint_inputs == 12
    assert "joint_inputs: 12" in (tmp_path / "joints" / "evaluator" / "config.yaml").read_text()
    assert "joint_inputs" not in (tmp_path / "run" / "evaluator" / "config.yaml").read_text()
    code = main(["metrics", "evaluator", "--data", str(tmp_path / "props"), "--model", str(tmp_path / "joints"), "--json"])
    assert code == 0 and json.loads(capsys.readouterr().out)["pools"]["all"]["scenes"] == 2


def test_proposal_shards_read_back_with_their_scenes_and_proposers(tmp_path):
    rng = np.random.default_rng(3)
    first, second = _proposals("a_00", 3, 2, rng), _proposals("a_00", 2, 3, rng)
    write_proposal_shard(tmp_path, "a_00-p00-s000", first, generator_version="test", seed=0)
    write_proposal_shard(tmp_path, "a_00-p00-s001", second, generator_version="test", seed=0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_00-p00-s000.h5", "a_00-p00-s001.h5"]  # no staging left
    (merged,) = read_proposals(tmp_path)
    assert merged.num_scenes == 5 and merged.num_grasps == 12
    np.testing.assert_array_equal(merged.grasp_view, np.concatenate([first.grasp_view, second.grasp_view + 3]))
    np.testing.assert_array_equal(merged.grasp_proposer, np.concatenate([first.grasp_proposer, second.grasp_proposer]))
    # open_dataset reads a proposal dataset like any other.
    record = open_dataset(tmp_path).objects[0]
    np.testing.assert_allclose(record.grasp_rotations, merged.record.grasp_rotations)
    with pytest.raises(DexdrakeError, match="no objects in split 'test'"):
        read_proposals(tmp_path, split="test")

    # Several proposal datasets (the generator's, the part-aimed ones) read as one: an object's records merge.
    other = tmp_path.parent / f"{tmp_path.name}_parts"
    write_proposal_shard(other, "a_00-p00-s000", _proposals("a_00", 1, 2, rng), generator_version="test", seed=0)
    write_proposal_shard(other, "b_00-p00-s000", _proposals("b_00", 2, 2, rng), generator_version="test", seed=0)
    both = read_proposals(f"{tmp_path}, {other}")
    assert [p.name for p in both] == ["a_00", "b_00"]
    assert both[0].num_scenes == 6 and both[0].num_grasps == 14 and both[0].grasp_view.max() == 5
    assert [p.num_grasps for p in read_proposals([other])] == [2, 4]
    with pytest.raises(DexdrakeError, match="does not exist"):
        read_proposals(f"{tmp_path},{tmp_path}_missing")


# --- the proposal run ---------------------------------------------------------------------------


def _cli_args(out, *extra):
    return ["datagen", "--proposals", "pretrained", "--out", str(out), "--objects", "cylinder_00", "--seed", "4",
            "--poses-per-object", "1", "--scenes-per-object", "2", "--scenes-per-shard", "1",
            "--generated-per-scene", "2", "--heuristic-per-scene", "1", "--candidates", "40",
            "--image-size", "320", "240", "--json", *extra]


def test_an_interrupted_proposal_run_resumes_to_the_same_shards(tmp_path, monkeypatch, capsys):
    from distributed import LocalCluster

    from dexdrake.cli.main import main
    from dexdrake.datagen import proposals as proposal_lib
    from dexdrake.datagen import shards as shard_lib

    out = tmp_path / "props"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        scheduler = ["--scheduler", cluster.scheduler_address]
        # Run 1 stops short: the second shard fails on every attempt.
        monkeypatch.setenv(shard_lib.FAIL_ENV, "cylinder_00-p00-s001")
        assert main(_cli_args(out, *scheduler)) == 1
        summary = json.loads(capsys.readouterr().out)
        assert list(summary["shards"]["failed"]) == ["cylinder_00-p00-s001"] and not summary["complete"]
        finished = out / "cylinder_00-p00-s000.h5"
        before = finished.stat().st_mtime_ns
        monkeypatch.delenv(shard_lib.FAIL_ENV)
        assert main(_cli_args(out, *scheduler)) == 0
        summary = json.loads(capsys.readouterr().out)
    assert summary["complete"] and summary["shards"]["resumed"] and summary["shards"]["generated_this_run"] == 1
    assert finished.stat().st_mtime_ns == before  # nothing finished was redone
    assert sorted(p.name for p in out.glob("*.h5")) == ["cylinder_00-p00-s000.h5", "cylinder_00-p00-s001.h5"]
    assert not list(out.glob(".staging.*")) and not (out / ".dask-scratch").exists()

    # A shard is a function of its spec: generating the resumed one again gives the same data.
    plan = proposal_lib.read_proposal_plan(out)
    settings, spec = plan.settings, plan.shards[1]
    again, _ = proposal_lib.generate_proposal_shard(spec, settings, str(proposal_lib.resolve_model("pretrained")))
    reason, _, on_disk = proposal_lib.load_proposal_shard(out, spec)
    assert reason is None
    for key in ("grasp_rotations", "grasp_translations", "grasp_outcomes", "view_bps", "view_X_CO"):
        np.testing.assert_array_equal(getattr(again.record, key), getattr(on_disk.record, key))
    np.testing.assert_array_equal(again.grasp_proposer, on_disk.grasp_proposer)

    (proposals,) = read_proposals(out)
    assert proposals.num_scenes == 2 and 1 <= proposals.num_grasps <= 6
    assert set(proposals.grasp_proposer) <= {0, 1} and set(proposals.grasp_view) <= {0, 1}
    totals = summary["totals"]
    assert totals["trials"] == proposals.num_grasps and totals["scenes"] == 2
    assert sum(row["trials"] for row in totals["proposers"].values()) == proposals.num_grasps
    assert (out / "summary.md").read_text().startswith("# dexdrake datagen proposals summary")
    # Other settings on the same --out are refused before any work; so is plain datagen.
    assert main(_cli_args(out, "--candidates", "41")) == 2
    assert "candidates 40 -> 41" in capsys.readouterr().err
    assert main(["datagen", "--out", str(out), "--objects", "cylinder_00", "--json"]) == 2
    assert "other settings" in capsys.readouterr().err


def test_proposal_flags_need_proposals_and_a_model_with_a_generator(tmp_path, capsys):
    from dexdrake.cli.main import main

    assert main(["datagen", "--out", str(tmp_path / "x"), "--objects", "cylinder_00", "--candidates", "5"]) == 2
    assert "--candidates only apply to a proposal run" in capsys.readouterr().err
    assert main(["datagen", "--proposals", str(tmp_path), "--out", str(tmp_path / "x"), "--objects", "cylinder_00"]) == 2
    assert "no generator/ checkpoint" in capsys.readouterr().err


@pytest.mark.slow
def test_a_proposal_run_on_two_local_worker_processes(tmp_path, capsys):
    from dexdrake.cli.main import main

    out = tmp_path / "props"
    assert main(_cli_args(out, "--workers", "2")) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["complete"] and summary["timing"]["workers"] == 2 and summary["shards"]["done"] == 2
    (proposals,) = read_proposals(out)
    assert proposals.num_scenes == 2 and proposals.num_grasps == summary["totals"]["trials"]



@pytest.mark.slow
def test_sigterm_stops_a_proposal_run_with_its_summary_written_and_nothing_left_behind(tmp_path):
    """`kill` (SIGTERM) on a running `dexdrake datagen`: the finished shards stay, summary.json describes
    them (interrupted, incomplete), the cluster's scratch and the staging folders go, and exit status 143."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "props"
    args = _cli_args(out, "--scenes-per-object", "30", "--workers", "1")
    process = subprocess.Popen([sys.executable, "-m", "dexdrake", *args], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while not list(out.glob("*.h5")) and process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert process.poll() is None, process.communicate()[1]
        assert list(out.glob("*.h5")), "no shard finished within 4 minutes"
        process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 128 + signal.SIGTERM, err
    assert "dexdrake datagen: terminated (SIGTERM)" in err and "summary written" in err
    summary = json.loads((out / "summary.json").read_text())
    done = len(list(out.glob("*.h5")))
    assert summary["shards"]["interrupted"] and not summary["complete"]
    assert 1 <= summary["shards"]["done"] == done < 30 and summary["shards"]["planned"] == 30
    assert "(interrupted)" in (out / "summary.md").read_text()
    assert not list(out.glob(".staging.*")) and not (out / ".dask-scratch").exists()

def test_part_aimed_proposals_on_an_object_with_parts_and_none_on_one_without():
    """--part-aimed-per-scene: heuristic grasps aimed at one named part the view sees, stored with the
    proposer "part"; an object of one part gets none. A plan without them keeps its old plan.json form."""
    from dexdrake.datagen import proposals as proposal_lib
    from dexdrake.learning.proposal_data import PROPOSERS
    from dexdrake.objects import get_object

    model_dir = str(proposal_lib.resolve_model("pretrained"))
    common = dict(poses_per_object=1, scenes_per_object=2, scenes_per_shard=2, generated_per_scene=0,
                  heuristic_per_scene=0, part_aimed_per_scene=2, candidates=60, view_config=SMALL_VIEWS)
    records, stats = {}, {}
    for name in ("mug_00", "cylinder_00"):
        settings, _ = proposal_lib.proposal_settings("pretrained", objects=(name,), **common)
        (spec,) = proposal_lib.plan_proposals([get_object(name)], settings).shards
        assert spec.num_grasps == 4 and settings.to_json()["part_aimed_per_scene"] == 2
        records[name], stats[name] = proposal_lib.generate_proposal_shard(spec, settings, model_dir)
    mug = records["mug_00"]
    assert 1 <= mug.num_grasps <= 4 and set(mug.grasp_proposer) == {PROPOSERS.index("part")}
    assert stats["mug_00"]["part_passed_check"] >= mug.num_grasps and stats["mug_00"]["heuristic_candidates"] == 0
    # Stored in the object frame like every proposal: the palm within a hand's reach of the mug's surface.
    surface = get_object("mug_00").surface_mesh()
    distances = np.linalg.norm(surface.vertices[None] - mug.record.grasp_translations[:, None], axis=2).min(axis=1)
    assert np.all(distances < 0.15), distances
    assert records["cylinder_00"].num_grasps == 0 and stats["cylinder_00"]["part_candidates"] == 0  # one part

    plain, _ = proposal_lib.proposal_settings("pretrained", objects=("mug_00",), generated_per_scene=1)
    assert "part_aimed_per_scene" not in plain.to_json()
    with pytest.raises(DexdrakeError, match="--part-aimed-per-scene"):
        proposal_lib.plan_proposals([get_object("mug_00")], proposal_lib.ProposalSettings(
            objects=("mug_00",), generated_per_scene=0, heuristic_per_scene=0))
