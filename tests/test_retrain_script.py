"""scripts/retrain.sh: the v3 retrain's steps in order, each skipped once complete, resumed when started,
and stopped at the first unfinished one (with stand-in commands: no simulation, no training)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]
SCRIPT = REPOSITORY / "scripts" / "retrain.sh"

# Records every call; a datagen run (but --render-views) marks its --out complete unless
# STUB_INCOMPLETE names that folder, or (STUB_SLICES=N) writes one more shard per call and completes at
# the Nth; a training run leaves a checkpoint in its --out; an evaluation
# writes its --report's sim_benchmark.json, or (its folder named by STUB_INCOMPLETE) a journal and exits 1.
STUB = r"""#!/usr/bin/env bash
echo "$*" >> "$STUB_LOG"
out=""; report=""; previous=""
for argument in "$@"; do
    [[ $previous == --out ]] && out=$argument
    [[ $previous == --report ]] && report=$argument
    previous=$argument
done
case $1 in
    datagen)
        if [[ " $* " != *" --render-views "* ]]; then
            mkdir -p "$out"
            shards=$(find "$out" -maxdepth 1 -name '*.h5' | wc -l)
            if [[ -n "${STUB_SLICES:-}" ]]; then touch "$out/shard-$shards.h5"; fi
            if [[ -n "${STUB_SLICES:-}" && $(( shards + 1 )) -lt ${STUB_SLICES:-0} ]]; then
                echo '{"complete": false}' > "$out/summary.json"
            elif [[ "$out" == *"${STUB_INCOMPLETE:-none}" ]]; then
                echo '{"complete": false}' > "$out/summary.json"
            else
                echo '{"complete": true}' > "$out/summary.json"
            fi
        fi ;;
    train)
        # FFHNet's run (in the background) takes a moment, so that a step not waiting for it shows.
        if [[ " $* " == *" vae "* ]]; then sleep 1; echo "finished $out" >> "$STUB_LOG"; fi
        # So does the evaluator's first `train all`.
        if [[ " $* " == *" all "* && ! -e "$out/training_state.pt" ]]; then
            sleep 1; echo "finished $out" >> "$STUB_LOG"
        fi
        mkdir -p "$out"; touch "$out/training_state.pt"
        # `train all` writes the model folder's generator/ (a set generator's config, without fill_slots).
        if [[ " $* " == *" all "* ]]; then
            mkdir -p "$out/generator"; printf 'kind: generator\nconfig: {slots: 4}\n' > "$out/generator/config.yaml"
        fi ;;
    evaluate)
        mkdir -p "$report"
        if [[ "$report" == *"${STUB_INCOMPLETE:-none}" ]]; then touch "$report/evaluate_journal.jsonl"; exit 1; fi
        rm -f "$report/evaluate_journal.jsonl"; echo '{}' > "$report/sim_benchmark.json" ;;
esac
"""


def _run(tmp_path, *arguments, **environment):
    stub = tmp_path / "dexdrake"
    stub.write_text(STUB)
    stub.chmod(0o755)
    log = tmp_path / "calls.log"
    env = {**os.environ, "DEXDRAKE": str(stub), "PYTHON": sys.executable, "STUB_LOG": str(log),
           "RETRAIN_DATASETS": str(tmp_path / "datasets"), "RETRAIN_MODEL": str(tmp_path / "model"),
           **environment}
    result = subprocess.run(["bash", str(SCRIPT), *arguments], env=env, capture_output=True, text=True, timeout=120)
    calls = log.read_text().splitlines() if log.exists() else []
    log.unlink(missing_ok=True)
    return result, calls


def _value(call: str, flag: str) -> str | None:
    words = call.split()
    return words[words.index(flag) + 1] if flag in words else None


def test_every_step_runs_once_in_order_and_a_second_run_resumes_or_skips(tmp_path):
    datasets, model = tmp_path / "datasets", tmp_path / "model"
    result, calls = _run(tmp_path, "30")
    assert result.returncode == 0, result.stderr
    # FFHNet trains in the background from the generator step on, and is finished before `train all`.
    ffhnet = [call for call in calls if f"{model}/runs/ffhnet" in call]
    assert len(ffhnet) == 2 and ffhnet[0].startswith("train vae") and "--config_name ffhnet" in ffhnet[0]
    assert _value(ffhnet[0], "--data") == f"{datasets}/sim_train_v3" and "--resume" not in ffhnet[0]
    assert calls.index(ffhnet[0]) > calls.index(next(c for c in calls if c.startswith("datagen") and "--render-views" in c))
    assert calls.index(ffhnet[1]) < calls.index(next(c for c in calls if c.startswith("train all")))
    calls = [call for call in calls if call not in ffhnet]
    # The evaluator trains beside the test objects' proposals (started before them, in the background);
    # the model step waits for it and runs `train all` again, which finds it finished.
    evaluator = [k for k, call in enumerate(calls) if call.startswith("train all")]
    assert len(evaluator) == 2 and evaluator[1] == len(calls) - 2 and calls[-1].startswith("evaluate"), calls
    first_test = next(k for k, call in enumerate(calls) if f"{datasets}/proposals_test_v3" in call)
    last_train = max(k for k, call in enumerate(calls) if f"{datasets}/proposals_parts_train_v3" in call)
    assert evaluator[0] > last_train and calls[evaluator[0]] == calls[evaluator[1]]
    assert first_test < evaluator[1] and calls.index(f"finished {model}") < evaluator[1]
    calls.remove(f"finished {model}")
    del calls[evaluator[0]]
    kinds = [f"{call.split()[0]} {_value(call, '--out')}" for call in calls]
    assert kinds == [
        f"datagen {datasets}/sim_train_v3", f"datagen {datasets}/sim_train_v3",
        f"train {model}/runs/generator",
        f"datagen {datasets}/proposals_train_v3", f"datagen {datasets}/proposals_parts_train_v3",
        f"datagen {datasets}/proposals_test_v3", f"datagen {datasets}/proposals_parts_test_v3",
        f"train {model}", f"evaluate None"], calls
    assert _value(calls[8], "--model") == str(model) and _value(calls[8], "--data") == f"{datasets}/sim_test_v3"
    assert _value(calls[8], "--report") == f"{model}/results" and _value(calls[8], "--stop-after") in ("24", "25")
    first = calls[0].split()
    assert first[first.index("--stop-after") + 1] in ("29", "30") and "--compact" in first
    assert "--render-views" in calls[1]
    assert "--resume" not in calls[2] and "--force" not in calls[2] and "--config_name generator" in calls[2]
    assert _value(calls[2], "--stop-after") in ("29", "30")
    assert "--proposals " + f"{model}/runs/generator" in calls[3] and "--part-aimed-per-scene 8" in calls[4]
    # Proposals and benchmark execute alike: the guarded approach may go on 2 cm past the grasp.
    assert all(_value(calls[k], "--approach-overshoot") == "0.02" for k in (3, 4, 5, 6, 8)), calls
    assert calls[7].startswith("train all") and f"--out {model} --resume" in calls[7]
    recipes = (model / "recipes.yaml").read_text()
    assert f"proposals: {datasets}/proposals_train_v3,{datasets}/proposals_parts_train_v3" in recipes
    # The benchmark samples the set generator with fill_slots, set in the folder `train all` wrote.
    assert "fill_slots: true" in (model / "generator" / "config.yaml").read_text()

    # Again: complete datagen runs are skipped, the generator and FFHNet resume from their checkpoints.
    result, calls = _run(tmp_path, "30", "data", "generator", "proposals")
    assert result.returncode == 0, result.stderr
    trained = sorted(call.split()[1] for call in calls if call.startswith("train"))
    assert trained == ["gan", "vae"] and len(calls) == 3, calls
    assert all("--resume" in call for call in calls if call.startswith("train"))


def test_a_step_left_unfinished_stops_the_script_before_the_next(tmp_path):
    result, calls = _run(tmp_path, "30", STUB_INCOMPLETE="sim_train_v3")
    assert result.returncode == 1
    assert "step data is not finished; run the script again" in result.stderr
    assert len(calls) == 1 and calls[0].startswith("datagen")
    # A generator run that died before its first checkpoint starts over instead of failing to resume.
    (tmp_path / "model" / "runs" / "generator").mkdir(parents=True)
    (tmp_path / "model" / "runs" / "generator" / "metrics.csv").write_text("epoch\n")
    result, calls = _run(tmp_path, "30", "generator")
    generator = next(call for call in calls if call.startswith("train gan"))
    assert result.returncode == 0 and "--force" in generator and "--resume" not in generator
    result, _ = _run(tmp_path, "nine")
    assert result.returncode == 2 and "usage: scripts/retrain.sh MINUTES" in result.stderr
    # The first proposal run left unfinished: the step stops there (the parts run waits for it).
    (tmp_path / "model" / "runs" / "generator" / "training_state.pt").write_text("")
    result, calls = _run(tmp_path, "30", "proposals", STUB_INCOMPLETE="proposals_train_v3")
    assert result.returncode == 1 and len(calls) == 1 and "proposals_train_v3" in calls[0]
    # The benchmark stopped early keeps its journal and is not finished; started again it goes on, and
    # once complete it is skipped.
    result, calls = _run(tmp_path, "30", "benchmark", STUB_INCOMPLETE="results")
    assert result.returncode == 1 and len(calls) == 1 and "step benchmark is not finished" in result.stderr
    assert (tmp_path / "model" / "results" / "evaluate_journal.jsonl").exists()
    result, calls = _run(tmp_path, "8", "benchmark")
    assert result.returncode == 1 and calls == [] and "no time left for the benchmark" in result.stderr
    result, calls = _run(tmp_path, "30", "benchmark")
    assert result.returncode == 0 and len(calls) == 1
    result, calls = _run(tmp_path, "30", "benchmark")
    assert result.returncode == 0 and calls == [] and "the benchmark is complete" in result.stderr


def test_a_long_datagen_run_goes_in_slices_each_a_fresh_process(tmp_path):
    # 3 slices of at most 2 minutes (RETRAIN_DATAGEN_CHUNK) complete the training split: each datagen
    # process (a fresh Dask cluster, whose workers have not grown by the bindings' leak) adds shards.
    result, calls = _run(tmp_path, "30", "data", STUB_SLICES="3", RETRAIN_DATAGEN_CHUNK="2")
    runs = [call for call in calls if call.startswith("datagen")]
    assert result.returncode == 0, result.stderr
    assert len(runs) == 3 and all(call.endswith("--stop-after 2") for call in runs), runs
    # A slice that adds nothing is a failure, not a slice: one call (the stub writes no shard then).
    (tmp_path / "again").mkdir()
    result, calls = _run(tmp_path / "again", "30", "data", STUB_INCOMPLETE="sim_train_v3")
    assert result.returncode == 1 and len(calls) == 1


def test_the_proposal_steps_refuse_without_the_generator_run(tmp_path):
    # A fresh machine: no runs/model_v3 generator. Nothing starts (not the evaluator's `train all` in the
    # background either), and the message says what to do instead.
    for step in ("proposals", "test_proposals"):
        result, calls = _run(tmp_path, "30", step)
        assert result.returncode == 1 and calls == [], (step, calls)
        assert "has no generator run: run the generator step first" in result.stderr
        assert "dexdrake datagen --proposals pretrained" in result.stderr
        assert f"step {step} is not finished" in result.stderr
