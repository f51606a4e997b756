"""Two processes on loopback: `dexdrake sim-hardware` is the robot, `dexdrake run --hardware` drives it.

Every socket is on 127.0.0.1 and every LCM URL has ttl=0; each test takes its own ports."""

import json
import os
import random
import re
import signal
import subprocess
import sys
import time

import pytest

from dexdrake.paths import scenarios_dir

SCENARIO = str(scenarios_dir() / "hardware.yaml")


def _overrides() -> str:
    base = random.Random(os.getpid() + time.time_ns()).randrange(20000, 30000, 3)
    return ("{lcm_buses: {default: {lcm_url: 'udpm://239.255.76.67:%d?ttl=0'}, "
            "camera: {lcm_url: 'udpm://239.255.76.67:%d?ttl=0&recv_buf_size=4194304'}}, "
            "model_drivers: {robotiq_3f: !Robotiq3FDriver {hostname: 127.0.0.1, port: %d}}}"
            % (base, base + 1, base + 2))


def _default_lcm_url(overrides: str) -> str:
    """The default LCM bus URL of an `_overrides()` text (the bus IIWA_STATUS / IIWA_COMMAND use)."""
    return re.search(r"default: \{lcm_url: '([^']+)'", overrides).group(1)


def _dexdrake(*args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "dexdrake", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


def _start_robot(overrides: str, duration: float):
    robot = _dexdrake("sim-hardware", SCENARIO, "--scenario_text", overrides, "--duration", str(duration), "--json")
    deadline = time.monotonic() + 60.0
    lines = []
    while time.monotonic() < deadline:
        line = robot.stderr.readline()
        lines.append(line)
        if "sim-hardware: ready" in line:
            return robot
        if not line and robot.poll() is not None:
            break
    robot.kill()
    pytest.fail("sim-hardware did not start: " + "".join(lines))


@pytest.mark.slow
def test_run_hardware_lifts_the_can_across_two_processes():
    overrides = _overrides()
    robot = _start_robot(overrides, duration=60.0)
    try:
        controller = _dexdrake("run", "--hardware", SCENARIO, "--scenario_text", overrides, "--json")
        out, err = controller.communicate(timeout=150)
        assert controller.returncode == 0, (out[-1500:], err[-1500:])
        result = json.loads(out)
        assert set(result) >= {"success", "object", "grasp", "candidates", "reachable", "timings_ms", "message"}
        assert result["success"] and result["object"] == "tomato_soup_can", result["message"]
        # The robot's ground truth agrees: the can really rose.
        robot.send_signal(signal.SIGTERM)
        truth = json.loads(robot.communicate(timeout=30)[0].strip().splitlines()[-1])
        assert truth["object"] == "tomato_soup_can" and truth["rise"] >= 0.15, truth
    finally:
        robot.kill()


def _wait_for_arm_motion(lcm_url: str, controller, timeout: float = 120.0) -> None:
    """Returns once the controller's IIWA_COMMAND positions have moved 0.05 rad from its first ones (the
    planned motion has begun), however long connecting, perception and planning took on this machine."""
    import numpy as np
    from drake import lcmt_iiwa_command
    from pydrake.lcm import DrakeLcm

    lcm, first, moved = DrakeLcm(lcm_url), [], []

    def handle(data):
        position = np.array(lcmt_iiwa_command.decode(data).joint_position)
        if not first:
            first.append(position)
        elif np.max(np.abs(position - first[0])) > 0.05:
            moved.append(True)

    lcm.Subscribe("IIWA_COMMAND", handle)
    deadline = time.monotonic() + timeout
    while not moved:
        assert controller.poll() is None, controller.communicate()[1][-2000:]
        assert time.monotonic() < deadline, "the controller never moved the arm"
        lcm.HandleSubscriptions(100)


def test_killed_sim_hardware_stops_the_controller_with_the_stale_status_message():
    overrides = _overrides()
    robot = _start_robot(overrides, duration=120.0)
    try:
        controller = _dexdrake("run", "--hardware", SCENARIO, "--scenario_text", overrides, "--json")
        _wait_for_arm_motion(_default_lcm_url(overrides), controller)
        robot.kill()
        out, err = controller.communicate(timeout=60)
        assert out.strip(), f"no JSON result (exit {controller.returncode}): {err[-2000:]}"
        result = json.loads(out)
        assert controller.returncode == 1 and not result["success"]
        assert result["message"].startswith("stopped: iiwa: no new IIWA_STATUS for"), result["message"]
        assert "holding the last measured position" in result["message"]
    finally:
        robot.kill()


def test_run_hardware_without_a_robot_names_what_is_missing():
    overrides = _overrides()[:-1] + ", hardware: {connect_timeout: 0.5}}"
    controller = _dexdrake("run", "--hardware", SCENARIO, "--scenario_text", overrides)
    out, err = controller.communicate(timeout=60)
    assert controller.returncode == 2
    lines = [line for line in err.splitlines() if line.startswith("dexdrake run: error:")]
    assert lines and "no IIWA_STATUS on udpm://239.255.76.67:" in lines[0] and "sim-hardware" in lines[0]
