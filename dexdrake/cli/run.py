"""`dexdrake run [SCENARIO]`: simulate a scenario end to end and print the result.

With no SCENARIO, the shipped default (scenarios/default.yaml, scenario "Default"). The run itself is
`dexdrake.pipeline.run`, which returns a `dexdrake.pipeline.RunResult`; this module loads the scenario,
checks the output locations first, and prints the result (``--json``: `RunResult.to_json`).
"""

from __future__ import annotations

import json
import sys
import time


def register(subparsers) -> None:
    from dexdrake.cli.arguments import add_scenario_arguments

    parser = subparsers.add_parser(
        "run",
        help="simulate a scenario end to end (default: the shipped default scenario)",
        description="Builds the station of a scenario (iiwa + Robotiq 3F, table, objects, cameras), runs the "
        "grasp pipeline on the target object and reports whether it was lifted.",
    )
    add_scenario_arguments(parser)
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
    from dexdrake.cli.arguments import check_output_file
    from dexdrake.errors import DexdrakeError

    if args.html is not None:
        # Checked before the scenario is simulated, so a bad path does not cost the run.
        check_output_file(args.html, what="--html")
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
    from dexdrake.pipeline import run

    result = run(scenario, meshcat=meshcat, hardware=getattr(args, "hardware", False))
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
        print(json.dumps(result.to_json(), indent=2))
    else:
        print(format_result(result))
    if args.meshcat:
        # Ctrl-C or SIGTERM ends it (dexdrake.cli.main raises both as KeyboardInterrupt).
        try:
            print("dexdrake run: Meshcat stays up; press Ctrl-C to quit", file=sys.stderr, flush=True)
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    return 0 if result.success else 1


def format_result(result) -> str:
    """One human-readable paragraph of a `dexdrake.pipeline.RunResult`."""
    lines = [f"object: {result.object}", f"success: {result.success}", result.message]
    grasp = result.grasp
    if grasp is not None:
        p_WG = ", ".join(f"{value:.3f}" for value in grasp.X_WG[:3, 3])
        lines.insert(2, f"grasp: candidate {grasp.index} of {result.candidates}, score {grasp.score:.3f}, "
                        f"p_WG [{p_WG}] m")
    affordance = result.affordance
    if affordance:
        lines.append(f"affordance: task '{affordance['task']}' -> part '{affordance['part']}' of "
                     f"'{affordance['object']}' ({affordance['why']['reasoning']}); kept {affordance['kept']} of "
                     f"{affordance['candidates_in']} grasps")
    timings = ", ".join(f"{k} {v:.0f} ms" for k, v in result.timings_ms.items())
    lines.append(f"timings: {timings}")
    return "\n".join(lines)
