"""`dexdrake run [SCENARIO]`: simulate a scenario end to end and print the result.

With no SCENARIO, the shipped default (scenarios/default.yaml, scenario "Default"). The grasp pipeline
(perception, generation, ranking, IK planning, execution, lift check) is a module ``dexdrake.pipeline``
with ``run(scenario, *, meshcat=None) -> dict`` (the `RESULT_KEYS` dict); until it exists, `run_scenario`
builds the station, holds the arm at its start with the hand open for the scenario's duration, and says
so in the result. Plugging the pipeline in is that one module: nothing here changes.
"""

from __future__ import annotations

import json
import signal
import sys
import time

# The keys of the result dict (`--json` prints it).
RESULT_KEYS = ("success", "object", "grasp", "candidates", "reachable", "timings_ms", "message", "affordance")
TIMING_KEYS = ("perception", "generation", "ranking", "planning", "execution")


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "run",
        help="simulate a scenario end to end (default: the shipped default scenario)",
        description="Builds the station of a scenario (iiwa + Robotiq 3F, table, objects, cameras), runs the "
        "grasp pipeline on the target object and reports whether it was lifted.",
    )
    parser.add_argument("scenario", nargs="?", default=None,
                        help="scenario YAML file (default: the shipped scenarios/default.yaml)")
    parser.add_argument("--scenario_name", default=None,
                        help="which named scenario of the file (default: 'Default' for the shipped file, else the first)")
    parser.add_argument("--scenario_text", default=None,
                        help="YAML overrides applied last, e.g. '{random_seed: 3, simulation_duration: 5}'")
    parser.add_argument("--meshcat", action="store_true",
                        help="serve Meshcat (the URL goes to stderr) and keep it up after the run until Ctrl-C")
    parser.add_argument("--html", metavar="FILE", default=None, help="save a static Meshcat recording of the run")
    parser.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    parser.add_argument("--task", default=None, metavar="TASK",
                        help="task-oriented grasping (DexAfford-Prompt): grasp the part that suits TASK, e.g. "
                        "'hand over', 'use', 'grab', 'pour', 'open' (overrides grasping.affordance.task)")
    parser.add_argument("--hardware", action="store_true",
                        help="drive the real robot (iiwa over LCM, Robotiq 3F over Modbus TCP, cameras over LCM "
                        "or a replay) as the scenario's model_drivers, lcm_buses and hardware say, instead of "
                        "simulating; `dexdrake sim-hardware` stands in for the robot")
    parser.set_defaults(handler=handle)


def load_scenario_arguments(args):
    """The scenario of the SCENARIO / --scenario_name / --scenario_text arguments (run and sim-hardware)."""
    from dexdrake.scenario import DEFAULT_SCENARIO_NAME, LoadScenario, default_scenario_file

    filename = args.scenario
    scenario_name = args.scenario_name
    if filename is None:
        filename = default_scenario_file()
        scenario_name = scenario_name or DEFAULT_SCENARIO_NAME
    return LoadScenario(filename=filename, scenario_name=scenario_name, scenario_text=args.scenario_text)


def handle(args) -> int:
    from dexdrake.errors import DexdrakeError

    scenario = load_scenario_arguments(args)
    if getattr(args, "task", None) is not None:
        if not args.task.strip():
            raise DexdrakeError("--task must name a task, e.g. 'hand over'")
        scenario.grasping.affordance.task = args.task.strip()

    meshcat = None
    if args.meshcat or args.html:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
        print(f"dexdrake run: Meshcat at {meshcat.web_url()}", file=sys.stderr)
        # Recorded either way: the live page can replay the run (its Animation controls).
        meshcat.StartRecording()
    result = run_scenario(scenario, meshcat=meshcat, hardware=getattr(args, "hardware", False))
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
    if args.html:
        try:
            with open(args.html, "w") as stream:
                stream.write(meshcat.StaticHtml())
        except OSError as error:
            raise DexdrakeError(f"cannot write --html {args.html}: {error.strerror}") from None
        print(f"dexdrake run: saved the Meshcat recording to {args.html}", file=sys.stderr)

    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(format_result(result))
    if args.meshcat:
        # A process started in the background by a non-interactive shell inherits SIGINT as ignored, and
        # Python then never raises KeyboardInterrupt: restore the default so Ctrl-C (SIGINT) always quits.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            print("dexdrake run: Meshcat stays up; press Ctrl-C to quit", file=sys.stderr, flush=True)
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    return 0 if result["success"] or result["message"].startswith("no grasp pipeline") else 1


def run_scenario(scenario, *, meshcat=None, hardware: bool = False) -> dict:
    """Runs ``scenario`` end to end and returns the result dict (`RESULT_KEYS`).

    Uses the grasp pipeline (``dexdrake.pipeline.run``) when it is installed, else simulates the station
    alone (`simulate_station`). ``hardware`` runs the pipeline against the hardware interface.
    """
    import importlib
    import importlib.util

    if hardware:
        from dexdrake.pipeline import run

        return run(scenario, meshcat=meshcat, hardware=True)
    if importlib.util.find_spec("dexdrake.pipeline") is not None:
        pipeline = importlib.import_module("dexdrake.pipeline")
        return pipeline.run(scenario, meshcat=meshcat)
    return simulate_station(scenario, meshcat=meshcat)


def simulate_station(scenario, *, meshcat=None) -> dict:
    """Builds the station and simulates ``scenario.simulation_duration`` s with the arm holding its start
    position and the hand open; reports the target's motion (no grasp is attempted)."""
    import numpy as np
    from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

    from dexdrake.station import MakeStation, station_objects
    from dexdrake.systems.robotiq_3f_driver import COMMAND_SIZE, make_command

    start = time.perf_counter()
    station = MakeStation(scenario, meshcat=meshcat)
    context = station.CreateDefaultContext()
    for i in range(station.num_input_ports()):
        port = station.get_input_port(i)
        name = port.get_name()
        if name.endswith(".position"):
            prefix = name[: -len(".position")]
            port.FixValue(context, station.GetOutputPort(f"{prefix}.position_measured").Eval(context))
        elif name.endswith(".torque"):
            port.FixValue(context, np.zeros(port.size()))
        elif name.endswith(".command") and port.size() == COMMAND_SIZE:
            port.FixValue(context, make_command(0, speed=128, force=128))
    simulator = Simulator(station, context)
    ApplySimulatorConfig(scenario.simulator_config, simulator)
    simulator.Initialize()
    simulator.AdvanceTo(scenario.simulation_duration)
    execution_ms = 1000.0 * (time.perf_counter() - start)

    objects = station_objects(station)
    target = next((item for item in objects if item.target), None)
    moved = None
    if target is not None:
        plant = station.GetSubsystemByName("plant")
        plant_context = plant.GetMyContextFromRoot(context)
        body = plant.GetBodyByName(target.body_name, plant.GetModelInstanceByName(target.model_name))
        p_WO = body.EvalPoseInWorld(plant_context).translation()
        moved = float(np.linalg.norm(p_WO - target.X_WO[:3, 3]))
    message = (
        "no grasp pipeline installed yet (dexdrake.pipeline): simulated the station only "
        f"for {scenario.simulation_duration:g} s"
    )
    if moved is not None:
        message += f"; the target moved {100.0 * moved:.1f} cm"
    return {
        "success": False,
        "object": target.name if target else None,
        "grasp": None,
        "candidates": 0,
        "reachable": None,
        "timings_ms": {key: (round(execution_ms, 1) if key == "execution" else 0.0) for key in TIMING_KEYS},
        "message": message,
        "affordance": None,
    }


def format_result(result: dict) -> str:
    """One human-readable paragraph of a result dict."""
    lines = [f"object: {result['object']}", f"success: {result['success']}", result["message"]]
    grasp = result.get("grasp")
    if grasp:
        p_WG = ", ".join(f"{value:.3f}" for value in (row[3] for row in grasp["X_WG"][:3]))
        lines.insert(2, f"grasp: candidate {grasp['index']} of {result['candidates']}, score {grasp['score']:.3f}, "
                        f"p_WG [{p_WG}] m")
    affordance = result.get("affordance")
    if affordance:
        lines.append(f"affordance: task '{affordance['task']}' -> part '{affordance['part']}' of "
                     f"'{affordance['object']}' ({affordance['why']['reasoning']}); kept {affordance['kept']} of "
                     f"{affordance['candidates_in']} grasps")
    timings = ", ".join(f"{k} {v:.0f} ms" for k, v in result["timings_ms"].items())
    lines.append(f"timings: {timings}")
    return "\n".join(lines)

