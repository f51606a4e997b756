"""The whole diagram: wiring, the default scenario lifts its object, out of reach is a clear result."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from dexdrake.paths import scenarios_dir
from dexdrake.pipeline import RunResult
from dexdrake.scenario import DEFAULT_SCENARIO_NAME, LoadScenario, default_scenario_file


# What `dexdrake run --json` prints: these keys, in this order (users parse them).
JSON_KEYS = ["success", "object", "grasp", "candidates", "reachable", "timings_ms", "message", "affordance"]
TIMING_KEYS = {"perception", "generation", "ranking", "planning", "execution"}


def _default(text: str | None = None):
    return LoadScenario(filename=default_scenario_file(), scenario_name=DEFAULT_SCENARIO_NAME, scenario_text=text)


def test_pipeline_wires_every_system_and_leaves_no_input_open():
    from dexdrake.pipeline import BuildPipeline

    built = BuildPipeline(_default())
    diagram = built.diagram
    assert diagram.num_input_ports() == 0  # the sequencer drives the station's iiwa.position and hand.command
    names = {diagram.GetSystems()[i].get_name() for i in range(len(diagram.GetSystems()))}
    assert {"station", "object_cloud", "grasp_generator", "affordance_filter", "grasp_ranker", "approach_planner",
            "grasp_sequencer", "lift_check"} <= names
    connections = {(src.get_name(), src.get_output_port(i).get_name(), dst.get_name(), dst.get_input_port(j).get_name())
                   for (dst, j), (src, i) in diagram.connection_map().items()}
    for edge in [("station", "camera0.depth_image", "object_cloud", "depth_image"),
                 ("station", "camera0.label_image", "object_cloud", "label_image"),
                 ("object_cloud", "object_cloud", "grasp_generator", "object_cloud"),
                 ("grasp_generator", "grasps", "affordance_filter", "grasps"),
                 ("affordance_filter", "grasps", "grasp_ranker", "grasps"),
                 ("grasp_ranker", "ranked_grasps", "approach_planner", "grasps"),
                 ("approach_planner", "plan", "grasp_sequencer", "plan"),
                 ("grasp_sequencer", "iiwa.position", "station", "iiwa.position"),
                 ("grasp_sequencer", "hand.command", "station", "hand.command"),
                 ("grasp_sequencer", "phase", "lift_check", "phase")]:
        assert edge in connections, edge
    assert built.target.name == "tomato_soup_can"


def test_pipeline_fields_hold_what_their_types_say():
    import dataclasses
    import typing

    from pydrake.systems.framework import Diagram

    from dexdrake import pipeline as module
    from dexdrake.planning import PlanningScene
    from dexdrake.station import PlacedObject, Station
    from dexdrake.systems.affordance_filter import AffordanceFilter
    from dexdrake.systems.approach_planner import ApproachPlanner
    from dexdrake.systems.grasp_generator import GraspGenerator
    from dexdrake.systems.grasp_ranker import GraspRanker
    from dexdrake.systems.grasp_sequencer import GraspSequencer
    from dexdrake.systems.lift_check import LiftCheck
    from dexdrake.systems.object_cloud import ObjectCloud

    built = module.BuildPipeline(_default())
    hints = typing.get_type_hints(module.Pipeline, localns=locals())
    assert set(hints) == {field.name for field in dataclasses.fields(module.Pipeline)}
    for name, kind in hints.items():
        assert isinstance(getattr(built, name), kind), (name, type(getattr(built, name)), kind)


def test_perception_settings_come_from_the_scenario():
    from dexdrake.errors import DexdrakeError

    scenario = _default("{grasping: {perception: {workspace_lower: [0.3, -0.2, -0.05]}}}")
    assert scenario.grasping.perception.workspace_lower == [0.3, -0.2, -0.05]
    assert scenario.grasping.perception.workspace_upper == [0.90, 0.40, 0.40]  # the default survives
    with pytest.raises(DexdrakeError, match="unknown key 'grasping.perception.voxel'"):
        _default("{grasping: {perception: {voxel: 0.01}}}")


def test_an_empty_view_is_a_clear_result_not_a_crash():
    from dexdrake.pipeline import run

    # The workspace box holds no part of the table or the object: perception finds nothing.
    result = run(_default("{grasping: {perception: {workspace_lower: [2.0, 2.0, 0.0], "
                          "workspace_upper: [2.5, 2.5, 0.5]}}}"))
    assert isinstance(result, RunResult) and list(result.to_json()) == JSON_KEYS
    assert result.success is False and result.reachable is False and result.grasp is None
    assert result.candidates == 0
    assert result.message.startswith("no reachable grasp: perception found no object cloud")


def test_default_scenario_lifts_the_object():
    """`dexdrake run` with no argument: the whole pipeline on the default scenario lifts the can."""
    from dexdrake.pipeline import run

    result = run(_default())
    assert set(result.timings_ms) == TIMING_KEYS
    assert result.success is True, result.message
    assert result.object == "tomato_soup_can" and result.reachable is True
    assert result.candidates == 400
    grasp = result.grasp
    X_WG = grasp.X_WG
    assert X_WG.shape == (4, 4) and np.allclose(X_WG[:3, :3].T @ X_WG[:3, :3], np.eye(3), atol=1e-5)
    assert grasp.joints.shape == (12,) and 0.0 <= grasp.score <= 1.0 and grasp.index >= 0
    assert np.linalg.norm(X_WG[:2, 3] - [0.5, 0.0]) < 0.15  # near the can (table-top x -0.05 -> world 0.5)
    assert all(value > 0.0 for value in result.timings_ms.values())
    assert result.message.startswith("lifted")
    printed = json.loads(json.dumps(result.to_json()))  # JSON-serialisable as `--json` prints it
    assert list(printed) == JSON_KEYS and np.allclose(printed["grasp"]["X_WG"], X_WG, atol=1e-6)
    assert printed["grasp"]["index"] == grasp.index and len(printed["grasp"]["joints"]) == 12
    assert 0.0 <= grasp.approach_advance <= 0.02 + 1e-9
    assert printed["grasp"]["approach_advance_mm"] == round(1e3 * grasp.approach_advance, 1)
    assert result.success is True and result.affordance is None


def test_the_learned_scenario_lifts_the_can_with_the_shipped_model():
    """scenarios/learned.yaml: the shipped DexGAN + evaluator. Its first grasp's fingers are half open with
    joint_2 a few mrad off 0; commanded as closed fingers (before session 20) two of them shut on the way
    to the pre-grasp and the can slipped out (docs/trials.md, section 7)."""
    from dexdrake import hand
    from dexdrake.pipeline import run

    result = run(LoadScenario(filename=scenarios_dir() / "learned.yaml", scenario_name="DexGan"))
    assert result.success is True and result.message.startswith("lifted"), result.message
    proximal = [hand.JOINT_NAMES.index(hand.FINGER_JOINTS[finger][0]) for finger in hand.FINGERS]
    assert np.all(result.grasp.joints[proximal] < 0.5 * hand.UPPER_LIMITS[proximal])  # a half-open preshape
    assert np.all(hand.joints_to_command(result.grasp.joints)[:3] < hand.COMMAND_JOINT_2_START)


def test_out_of_reach_ends_with_no_reachable_grasp():
    from dexdrake.pipeline import run

    scenario = LoadScenario(filename=scenarios_dir() / "out_of_reach.yaml", scenario_name="OutOfReach",
                            scenario_text="{grasping: {num_samples: 100}}")
    result = run(scenario)
    assert result.success is False and result.reachable is False and result.grasp is None
    assert result.candidates == 100  # seen and sampled: it is the planner that says no
    assert result.message.startswith("no reachable grasp: tried")
    assert result.timings_ms["execution"] < 1000.0  # nothing was executed


def test_cli_run_json_prints_the_result_dict():
    completed = subprocess.run(
        [sys.executable, "-m", "dexdrake", "run", str(scenarios_dir() / "out_of_reach.yaml"), "--json",
         "--scenario_text", "{grasping: {num_samples: 30, ik: {max_candidates: 5}}}"],
        capture_output=True, text=True, timeout=300,
    )
    assert "Traceback" not in completed.stderr
    assert completed.returncode == 1  # nothing lifted
    result = json.loads(completed.stdout)
    assert list(result) == JSON_KEYS
    assert result["message"].startswith("no reachable grasp")


def test_pipeline_benchmark_reports_every_stage():
    from dexdrake.benchmarks.pipeline import pipeline_benchmark

    figures = pipeline_benchmark(num_samples=20, repeats=1, seed=0)
    for key in ("perception", "generation", "ranking", "planning", "total"):
        assert figures[key] > 0.0, key
    assert figures["total"] == pytest.approx(sum(figures[k] for k in ("perception", "generation", "ranking",
                                                                      "planning")))
    assert figures["candidates"] == 20 and figures["tried"] >= 1
