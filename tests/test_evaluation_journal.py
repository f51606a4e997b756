"""`dexdrake evaluate --report DIR` resumes: the journal of finished trials (dexdrake.evaluation_journal)."""

import itertools
import json

import pytest

from dexdrake import evaluation
from dexdrake.datagen.views import ViewConfig
from dexdrake.errors import DexdrakeError
from dexdrake.evaluation_journal import JOURNAL_FILE, EvaluationJournal, json_ready
from dexdrake.objects import get_object

SMALL_VIEW = ViewConfig(width=240, height=180, min_points=150)


def small_config(**changes) -> evaluation.EvaluationConfig:
    fields = dict(trials=2, batch=8, view=SMALL_VIEW)
    fields.update(changes)
    return evaluation.EvaluationConfig(**fields)


def strip(records):
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in json_ready(records)]


def journal_for(directory, config, methods=("heuristic",), fresh=False):
    return EvaluationJournal.open(directory, evaluation.journal_settings(list(methods), config), fresh=fresh)


def test_a_killed_run_resumes_to_the_records_of_one_uninterrupted_run(tmp_path):
    obj, config = get_object("tomato_soup_can"), small_config()
    whole = journal_for(tmp_path / "whole", config)
    results, records = evaluation.run_protocol([obj], ["heuristic"], config=config, progress=False, journal=whole)
    assert results["complete"] and results["trials_done"] == 2 and results["trials_resumed"] == 0
    lines = whole.path.read_bytes().split(b"\n")
    assert len(lines) == 4 and lines[-1] == b""  # header, two trials

    # The run killed while writing its second trial: the first is kept, the cut line dropped.
    killed = tmp_path / "killed"
    killed.mkdir()
    first = json.loads(lines[1])
    first["records"][0]["note"] = "kept from the journal"  # shows the trial is not run again
    (killed / JOURNAL_FILE).write_bytes(lines[0] + b"\n" + json.dumps(first).encode() + b"\n" + lines[2][:40])
    resumed = journal_for(killed, config)
    assert sorted(resumed.done) == [(0, obj.name, 0)]
    results, again = evaluation.run_protocol([obj], ["heuristic"], config=config, progress=False, journal=resumed)
    assert results["complete"] and results["trials_resumed"] == 1
    assert again[0]["note"] == "kept from the journal"
    again[0]["note"] = records[0]["note"]
    assert strip(again) == strip(records)
    assert json_ready(results["average_success"]) == json_ready(
        evaluation.summarize(records, [obj.name], ["heuristic"], [0])["average_success"])
    # The journal is whole again: a later resume finds both trials.
    assert sorted(journal_for(killed, config).done) == [(0, obj.name, 0), (0, obj.name, 1)]


def test_a_stopped_run_reports_itself_incomplete_and_runs_nothing_more(tmp_path):
    obj, config = get_object("mug"), small_config(trials=3)
    journal = journal_for(tmp_path, config)
    results, records = evaluation.run_protocol([obj], ["heuristic"], config=config, progress=False, journal=journal,
                                               stop_after_s=0.0)
    assert not results["complete"] and results["trials_done"] == 0 and results["trials_total"] == 3
    assert records == [] and journal.done == {}


def test_other_settings_are_refused_by_name_unless_fresh(tmp_path):
    config = small_config()
    journal = journal_for(tmp_path, config)
    journal.append(0, "mug", 0, [{"method": "heuristic", "success": True}])
    with pytest.raises(DexdrakeError, match=r"1 finished trials.*protocol\.batch = 8.*protocol\.batch = 16.*--fresh"):
        journal_for(tmp_path, small_config(batch=16))
    with pytest.raises(DexdrakeError, match=r"methods = \[\"heuristic\"\].*--fresh"):
        journal_for(tmp_path, config, methods=("heuristic", "heuristic+evaluator"))
    # The trial count and the seeds only choose trials: they may change between runs.
    assert sorted(journal_for(tmp_path, small_config(trials=5)).done) == [(0, "mug", 0)]
    assert journal_for(tmp_path, small_config(batch=16), fresh=True).done == {}
    assert journal_for(tmp_path, small_config(batch=16)).done == {}
    # A journal without a finished trial holds nothing to lose: other settings replace it.
    assert journal_for(tmp_path, small_config(batch=4)).settings["protocol"]["batch"] == 4


def test_a_damaged_journal_is_named_with_what_to_do(tmp_path):
    config = small_config()
    journal = journal_for(tmp_path, config)
    journal.append(0, "mug", 0, [])
    journal.append(0, "mug", 1, [])
    lines = journal.path.read_text().splitlines()
    journal.path.write_text("\n".join([lines[0], "{not json", lines[2]]) + "\n")
    with pytest.raises(DexdrakeError, match=rf"{JOURNAL_FILE} line 2 is not JSON.*--fresh"):
        journal_for(tmp_path, config)
    journal.path.write_text('{"something": "else"}\n')
    with pytest.raises(DexdrakeError, match="not a dexdrake evaluate journal"):
        journal_for(tmp_path, config)


def test_the_cli_stops_resumes_and_removes_its_journal(tmp_path, capsys, monkeypatch):
    from dexdrake.cli.main import main

    report = tmp_path / "report"
    command = ["evaluate", "--objects", "tomato_soup_can", "--trials", "1", "--methods", "heuristic",
               "--no-progress", "--report", str(report)]
    code = main(["evaluate", "--objects", "mug", "--trials", "1", "--methods", "heuristic", "--stop-after", "5"])
    assert code == 2 and "--stop-after needs --report DIR" in capsys.readouterr().err

    # A clock that moves 1000 s per reading: past the deadline at the first check, so no trial is begun.
    ticks = itertools.count(0.0, 1000.0)
    real = evaluation.time.perf_counter
    monkeypatch.setattr(evaluation.time, "perf_counter", lambda: next(ticks))
    assert main(command + ["--stop-after", "1"]) == 1
    assert "0 of 1 trials done" in capsys.readouterr().err
    assert (report / JOURNAL_FILE).is_file() and not (report / "sim_benchmark.json").exists()
    monkeypatch.setattr(evaluation.time, "perf_counter", real)

    assert main(command + ["--json"]) == 0
    captured = capsys.readouterr()
    document = json.loads(captured.out)
    assert document["complete"] and document["trials_done"] == 1
    assert not (report / JOURNAL_FILE).exists() and (report / "sim_benchmark.json").is_file()


@pytest.mark.slow
def test_workers_resume_from_the_journal_too(tmp_path):
    objects, config = [get_object("tomato_soup_can"), get_object("mug")], small_config()
    _, serial = evaluation.run_protocol(objects, ["heuristic"], config=config, progress=False)
    journal = journal_for(tmp_path, config)
    journal.append(0, "mug", 1, json_ready([r for r in serial if r["object"] == "mug" and r["trial"] == 1]))
    results, parallel = evaluation.run_protocol(objects, ["heuristic"], config=config, workers=2, progress=False,
                                                journal=journal)
    assert results["trials_resumed"] == 1 and len(journal.done) == 4
    assert strip(parallel) == strip(serial)
