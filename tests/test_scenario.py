"""Scenario loading: every shipped scenario builds and simulates; bad input gives one clear line."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dexdrake.errors import DexdrakeError
from dexdrake.paths import scenarios_dir
from dexdrake.scenario import (
    DexGan,
    Heuristic,
    LoadScenario,
    Scenario,
    default_scenario_file,
    scenario_names,
)


def _all_scenarios():
    cases = []
    for path in sorted(scenarios_dir().glob("*.yaml")):
        for name in scenario_names(path) or [None]:
            cases.append(pytest.param(path, name, id=f"{path.stem}-{name}"))
    return cases


ALL_SCENARIOS = _all_scenarios()


def test_the_shipped_scenarios_cover_the_issue():
    names = {str(case.values[1]) for case in ALL_SCENARIOS}
    assert {"Default", "OneOfEverything", "OutOfReach", "TwoObjects"} <= names
    assert len(names) >= 25


@pytest.mark.parametrize("path, name", ALL_SCENARIOS)
def test_every_scenario_builds_and_simulates(path, name):
    from pydrake.systems.analysis import Simulator

    from dexdrake.station import MakeStation

    scenario = LoadScenario(filename=path, scenario_name=name)
    made = MakeStation(scenario)
    station = made.diagram
    context = station.CreateDefaultContext()
    q0 = station.GetOutputPort("iiwa.position_measured").Eval(context).copy()
    station.GetInputPort("iiwa.position").FixValue(context, q0)
    if station.HasInputPort("iiwa.torque"):
        station.GetInputPort("iiwa.torque").FixValue(context, np.zeros(7))
    station.GetInputPort("hand.command").FixValue(context, np.zeros(13))
    simulator = Simulator(station, context)
    simulator.AdvanceTo(0.1)
    q = station.GetOutputPort("iiwa.position_measured").Eval(context)
    assert np.all(np.abs(q - q0) < 0.01)
    plant = station.GetSubsystemByName("plant")
    plant_context = plant.GetMyContextFromRoot(context)
    objects = made.objects
    assert len(objects) == len(scenario.objects) and sum(item.target for item in objects) == 1
    for item in objects:
        body = plant.GetBodyByName(item.body_name, plant.GetModelInstanceByName(item.model_name))
        p_WO = body.EvalPoseInWorld(plant_context).translation()
        assert np.linalg.norm(p_WO - item.X_WO[:3, 3]) < 0.05, item.name  # nothing thrown or sunk
        assert p_WO[2] > -0.01  # above the table top (world z = 0 by default)


def test_default_scenario_is_what_run_uses():
    scenario = LoadScenario(filename=default_scenario_file(), scenario_name="Default")
    assert [item.name for item in scenario.objects] == ["tomato_soup_can"]
    assert scenario.target_index() == 0
    assert isinstance(scenario.grasping.generator, Heuristic)
    assert set(scenario.model_drivers) == {"iiwa14", "robotiq_3f"}
    camera = scenario.cameras["camera0"]
    assert camera.depth and camera.label


def test_every_scenario_field_has_a_comment():
    import inspect

    from dexdrake import scenario as module
    from dexdrake.systems.robotiq_3f_driver import Robotiq3FDriver

    for cls in (module.Scenario, module.GraspingConfig, module.SceneObject, module.PlannerOptions,
                module.RankerConfig, module.AffordanceConfig, module.DexGan, module.FFHNet, Robotiq3FDriver):
        lines = inspect.getsource(cls).splitlines()
        for field in cls.__dataclass_fields__:
            index = next(i for i, line in enumerate(lines) if re.match(rf"\s+{field}:", line))
            assert lines[index - 1].strip().startswith("#"), f"{cls.__name__}.{field} has no comment"


def test_layers_file_then_name_then_text():
    path = scenarios_dir() / "poses.yaml"
    scenario = LoadScenario(filename=path, scenario_name="MugLeftTurned",
                            scenario_text="{random_seed: 5, grasping: {generator: !DexGan {checkpoint: x}}}")
    assert scenario.random_seed == 5
    assert isinstance(scenario.grasping.generator, DexGan) and scenario.grasping.generator.checkpoint == "x"
    assert scenario.objects[0].name == "mug"
    assert np.allclose(scenario.objects[0].pose.translation, [-0.05, 0.15, 0.0])
    # Defaults of fields the layers do not mention survive.
    assert scenario.grasping.num_samples == Scenario().grasping.num_samples


def test_a_single_scenario_file_and_a_relative_object_file(tmp_path):
    import trimesh

    trimesh.creation.box(extents=(0.05, 0.06, 0.08)).export(tmp_path / "block.obj")
    (tmp_path / "one.yaml").write_text(
        "random_seed: 2\nobjects:\n- {name: block.obj, target: true, pose: {base_frame: table::table_top}}\n"
    )
    scenario = LoadScenario(filename=tmp_path / "one.yaml")
    assert scenario.random_seed == 2
    assert Path(scenario.objects[0].name) == tmp_path / "block.obj"


@pytest.mark.parametrize(
    "text, expected",
    [
        ("{grasping: {generator: !DexGan {chekpoint: a}}}", "unknown key 'grasping.generator.chekpoint'"),
        ("{cameras: {camera0: {widht: 3}}}", "unknown key 'cameras.camera0.widht'"),
        ("{model_drivers: {iiwa14: !IiwaDriver {hand_model: x}}}", "unknown key 'model_drivers.iiwa14.hand_model'"),
        ("{randomseed: 1}", "unknown key 'randomseed'"),
        ("{grasping: {generator: !Foo {}}}", "unknown tag !Foo"),
        ("{model_drivers: {robotiq_3f: !Schunk {}}}", "unknown tag !Schunk"),
        ("{directives: [{add_model: {name: x, file: package://dexdrake/nope.sdf}}]}", "model file not found: package://dexdrake/nope.sdf"),
        ("{objects: [{name: mugg}]}", "mugg"),
        ("{objects: [{name: no_such_file.obj}]}", "no_such_file.obj"),
        ("{objects: [{name: mug, target: true}, {name: bottle_00, target: true}]}", "mark exactly one"),
        ("{objects: [{name: mug}, {name: bottle_00}]}", "none has 'target: true'"),
        ("{grasping: {camera: nope}}", "grasping.camera 'nope'"),
        ("{random_seed: [1", "not valid YAML"),
    ],
)
def test_bad_input_is_one_line_naming_it(text, expected):
    with pytest.raises(DexdrakeError) as info:
        LoadScenario(filename=default_scenario_file(), scenario_name="Default", scenario_text=text)
    message = str(info.value)
    assert expected in message and "\n" not in message


def test_bad_file_and_name():
    with pytest.raises(DexdrakeError, match="not found"):
        LoadScenario(filename="no/such/scenario.yaml")
    with pytest.raises(DexdrakeError, match="no scenario named 'Nope'.*MugCentre"):
        LoadScenario(filename=scenarios_dir() / "poses.yaml", scenario_name="Nope")


def test_unknown_key_in_a_file_names_the_file_and_key(tmp_path):
    (tmp_path / "bad.yaml").write_text("Mine:\n  objects:\n  - {name: mug, targte: true}\n")
    with pytest.raises(DexdrakeError, match=r"bad.yaml scenario 'Mine': unknown key 'objects\[0\].targte'"):
        LoadScenario(filename=tmp_path / "bad.yaml")


def test_cli_unknown_key_exits_nonzero_naming_it():
    completed = subprocess.run(
        [sys.executable, "-m", "dexdrake", "run", "--scenario_text", "{simulation_duraton: 1}"],
        capture_output=True, text=True, timeout=60,
    )
    assert completed.returncode != 0
    assert "unknown key 'simulation_duraton'" in completed.stderr
    assert "Traceback" not in completed.stderr
