"""`dexdrake sim-hardware [SCENARIO]`: the simulated station as the robot, speaking the robot's protocols.

Publishes IIWA_STATUS and the camera images on the scenario's LCM buses, subscribes IIWA_COMMAND,
and serves the Robotiq 3F register map on Modbus TCP (``--modbus-host``, default 127.0.0.1, and
``--modbus-port``, default the hand driver's ``port``), at real time, until ``--duration`` s or
Ctrl-C / SIGTERM. Then it prints the target's ground truth (its rise, m) on stdout (``--json``: as
JSON), which the controller side (`dexdrake run --hardware`) cannot see. See
`dexdrake.hardware.sim_robot`.
"""

from __future__ import annotations

import json
import signal
import sys


def register(subparsers) -> None:
    from dexdrake.cli.arguments import add_scenario_arguments, float_range, int_range

    parser = subparsers.add_parser(
        "sim-hardware",
        help="run the simulated station as the robot (iiwa over LCM, Robotiq 3F over Modbus TCP, cameras over LCM)",
        description="Simulates a scenario at real time and talks to it like the real robot, so that "
        "`dexdrake run --hardware` in another process can drive it.",
    )
    add_scenario_arguments(parser)
    parser.add_argument("--modbus-host", default="127.0.0.1",
                        help="address the Robotiq 3F emulator listens on (default 127.0.0.1: this machine only)")
    parser.add_argument("--modbus-port", type=int_range(0, 65535), default=None,
                        help="Modbus TCP port of the emulator (default: the hand driver's port; 0 picks a free one)")
    parser.add_argument("--duration", type=float_range(0.0, low_open=True), default=None,
                        help="simulated seconds to run (default: until Ctrl-C or SIGTERM)")
    parser.add_argument("--meshcat", action="store_true", help="serve Meshcat (the URL goes to stderr)")
    parser.add_argument("--json", action="store_true", help="print the final ground truth as JSON on stdout")
    parser.set_defaults(handler=handle)


def handle(args) -> int:
    from dexdrake.cli.run import load_scenario_arguments
    from dexdrake.hardware.sim_robot import MakeSimulatedRobot, run_simulated_robot

    scenario = load_scenario_arguments(args)
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
        print(f"dexdrake sim-hardware: Meshcat at {meshcat.web_url()}", file=sys.stderr)
    robot = MakeSimulatedRobot(scenario, modbus_host=args.modbus_host, modbus_port=args.modbus_port, meshcat=meshcat)
    stop = {"requested": False}

    def on_signal(signum, frame):
        stop["requested"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    def on_ready():
        urls = ", ".join(f"{name} {params.lcm_url or 'default URL'}" for name, params in scenario.lcm_buses.items())
        print(f"dexdrake sim-hardware: ready; LCM buses: {urls}; Robotiq 3F on Modbus TCP "
              f"{robot.server.host}:{robot.server.port}", file=sys.stderr, flush=True)

    report = run_simulated_robot(robot, scenario, duration=args.duration, on_ready=on_ready,
                                 should_stop=lambda: stop["requested"])
    if args.json:
        print(json.dumps(report), flush=True)
    else:
        print(f"target {report.get('object')}: rose {100.0 * report.get('rise', 0.0):.1f} cm "
              f"(t = {report.get('time', 0.0):.2f} s)", flush=True)
    return 0
