"""The offline comparison of rankings of the filter's kept grasps (dexdrake.affordance.rankings)."""

from __future__ import annotations

import json

import pytest

from dexdrake.affordance import rankings


def _grasp(score, fingers_off, touches_off=0, distance=0.01, lifted=False, on_part=False):
    return {"score": score, "filter_cost": 100.0 * fingers_off + 10.0 * touches_off + distance,
            "lifted": lifted, "on_part": on_part, "risen": lifted, "hand_contacts": {}}


def _record(task, grasps):
    return {"task": task, "oracle": None if grasps is None else {"kept": len(grasps), "grasps": grasps}}


def test_each_rule_picks_by_its_own_keys_and_the_rows_count_the_task_done():
    # Evaluator order: a body grasp (2 fingers predicted off the part) that lifts, then a part grasp that does the task.
    body_first = [_grasp(0.9, 2, lifted=True), _grasp(0.6, 0, lifted=True, on_part=True), _grasp(0.2, 1)]
    assert rankings.pick_by_evaluator(body_first) == 0
    assert rankings.pick_best_tier(body_first) == 1
    assert rankings.pick_with_tier_penalty(0.2)(body_first) == 1  # 0.9 - 2 x 0.2 < 0.6
    assert rankings.pick_with_tier_penalty(0.1)(body_first) == 0  # 0.9 - 2 x 0.1 > 0.6
    assert rankings.pick_with_tier_penalty(0.1)([_grasp(0.9, 1), _grasp(0.85, 0)]) == 1
    assert rankings.pick_with_tier_penalty(0.01)([_grasp(0.9, 1), _grasp(0.85, 0)]) == 0
    assert rankings.pick_by_filter([_grasp(0.9, 0, distance=0.5), _grasp(0.1, 0, distance=0.2)]) == 1
    assert rankings.pick_among_filter_first(1)([_grasp(0.9, 1), _grasp(0.1, 0)]) == 1
    assert rankings.fingers_off_part(213.5) == 2 and rankings.touches_off_part(213.5) == 1

    records = [_record("mug pour", body_first), _record("mug pour", None),  # a trial that executed nothing
               _record("drill use", [_grasp(0.8, 0, lifted=True, on_part=True), _grasp(0.7, 0)])]
    comparison = rankings.compare(records)
    rows = comparison["rows"]
    assert comparison["tasks"] == ["mug pour", "drill use"]
    assert rows["evaluator (the stage today)"] == {"mug pour": 0.0, "drill use": 1.0, "average": 0.5}
    assert rows["fewest fingers off the part, then evaluator"]["mug pour"] == 0.5
    assert rows["ceiling (any kept grasp)"]["mug pour"] == 0.5
    assert rows["random pick"]["drill use"] == 0.5 and rows["random pick"]["mug pour"] == pytest.approx(1 / 6)
    table = rankings.markdown(comparison)
    assert "| evaluator (the stage today) | 0 % | 100 % | **50.0 %** |" in table


def test_trial_files_without_the_oracle_are_refused(tmp_path, capsys):
    path = tmp_path / "task_oriented_floating_trials.json"
    path.write_text(json.dumps({"closing": [{"task": "mug pour", "lifted": True}]}))
    with pytest.raises(SystemExit, match="--oracle"):
        rankings.main([str(path)])
    path.write_text(json.dumps({"closing": [_record("mug pour", [_grasp(0.5, 0, lifted=True, on_part=True)])]}))
    assert rankings.main([str(path)]) == 0
    assert "| ceiling (any kept grasp) | 100 % | **100.0 %** |" in capsys.readouterr().out


def test_an_oracle_run_s_grasps_are_rescored_offline_by_another_evaluator(tmp_path):
    """write_oracle_inputs moves the views and grasps out of the records into an npz; rescore puts another
    evaluator's scores on the same grasps (what the rules then compare), equal to scoring them directly."""
    import numpy as np

    from dexdrake.learning import checkpoints
    from dexdrake.learning.grasps import GraspCandidates
    from dexdrake.learning.inference import GraspSampler
    from dexdrake.learning.networks import DexEvaluator, EvaluatorConfig
    from dexdrake.learning.rotations import euler_to_matrix

    rng = np.random.default_rng(0)
    checkpoints.save(tmp_path / "model" / "evaluator", DexEvaluator(EvaluatorConfig(bps_dim=16, hidden_width=8, block_width=16)))
    rotations = euler_to_matrix(rng.uniform(-3, 3, size=(3, 3)))
    inputs = {"bps": rng.random(16).astype(np.float32), "rotations": rotations.astype(np.float32),
              "translations": rng.normal(scale=0.1, size=(3, 3)).astype(np.float32),
              "joints": rng.uniform(0, 0.5, size=(3, 12)).astype(np.float32), "X_WCentroid": np.eye(4, dtype=np.float32)}
    grasps = [_grasp(0.5, 0, lifted=k == 2, on_part=True) for k in range(3)]
    trials = {"closing": [_record("mug pour", None), {**_record("mug pour", grasps), "oracle_inputs": inputs}]}
    path = tmp_path / "task_oriented_floating_oracle_inputs.npz"
    assert rankings.write_oracle_inputs(path, trials)
    assert all("oracle_inputs" not in record for record in trials["closing"])  # the JSON stays plain
    assert not rankings.write_oracle_inputs(tmp_path / "none.npz", {"closing": [_record("mug pour", None)]})

    rankings.rescore(trials, path, tmp_path / "model")
    scorer = GraspSampler(scorer=tmp_path / "model" / "evaluator", scorer_kind="evaluator", precision="float32")
    expected = scorer.scores(inputs["bps"], GraspCandidates.unscored(
        inputs["rotations"].astype(float), inputs["translations"].astype(float), inputs["joints"].astype(float),
        frame="centroid"))
    np.testing.assert_allclose([g["score"] for g in trials["closing"][1]["oracle"]["grasps"]], expected, atol=1e-4)
    # The command reads the npz beside the trials file; a trials file without one is refused for --rescore.
    (tmp_path / "task_oriented_floating_trials.json").write_text(json.dumps(trials))
    assert rankings.main([str(tmp_path / "task_oriented_floating_trials.json"), "--rescore", str(tmp_path / "model")]) == 0
    (tmp_path / "other_trials.json").write_text(json.dumps(trials))
    with pytest.raises(SystemExit, match="--rescore needs"):
        rankings.main([str(tmp_path / "other_trials.json"), "--rescore", str(tmp_path / "model")])
