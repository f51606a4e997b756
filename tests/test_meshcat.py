"""Meshcat: the grasp markers are drawn, and headless Chromium shows the scene (not a blank page)."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from dexdrake import hand
from dexdrake.learning.grasps import GraspCandidates

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if shutil.os.path.exists("/usr/bin/chromium") else None)


@pytest.fixture(scope="module")
def meshcat():
    from pydrake.geometry import StartMeshcat

    return StartMeshcat()


def _grasps(count: int) -> GraspCandidates:
    R_WG = np.column_stack([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    translations = np.array([[0.5 + 0.01 * i, 0.0, 0.25] for i in range(count)])
    return GraspCandidates(np.repeat(R_WG[None], count, axis=0), translations, np.repeat(hand.OPEN[None], count, 0),
                           np.linspace(0.9, 0.5, count), "world")


def test_score_colour_runs_red_to_green():
    from dexdrake.visualization import score_colour

    low, high = score_colour(0.2, 0.2, 0.9), score_colour(0.9, 0.2, 0.9)
    assert (low.r(), low.g()) == (1.0, 0.0) and (high.r(), high.g()) == (0.0, 1.0)
    middle = score_colour(0.55, 0.2, 0.9)
    assert middle.r() == pytest.approx(1.0) and middle.g() == pytest.approx(1.0)


def test_candidates_chosen_and_path_are_drawn(meshcat):
    from dexdrake import arm, planning
    from dexdrake.visualization import draw_candidates, draw_chosen, draw_path

    assert draw_candidates(meshcat, _grasps(30), num_candidates=10) == 10
    assert meshcat.HasPath("/dexdrake/candidates/9/approach") and not meshcat.HasPath("/dexdrake/candidates/10")
    # Fewer grasps than asked: all of them, and the old markers are gone.
    assert draw_candidates(meshcat, _grasps(3), num_candidates=10) == 3
    assert not meshcat.HasPath("/dexdrake/candidates/5")
    draw_chosen(meshcat, _grasps(1).poses[0])
    assert meshcat.HasPath("/dexdrake/chosen/triad/x") and meshcat.HasPath("/dexdrake/chosen/approach")
    scene = planning.PlanningScene.build()
    trajectory = planning.make_approach_trajectory(arm.HOME, arm.HOME + 0.2, arm.HOME + 0.3, arm.HOME + 0.1)
    points = draw_path(meshcat, scene, trajectory)
    assert points.shape[0] == 3 and meshcat.HasPath("/dexdrake/path")
    # The path starts at the grasp frame of the start configuration and moves.
    np.testing.assert_allclose(points[:, 0], scene.grasp_frame_pose(scene.CreateDefaultContext(), arm.HOME)
                               .translation(), atol=1e-9)
    assert np.linalg.norm(points[:, -1] - points[:, 0]) > 0.05


def _screenshot(url: str, path, tmp_path) -> np.ndarray:
    from PIL import Image

    profile = tmp_path / f"profile_{path.stem}"
    command = [CHROMIUM, "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
               "--disable-background-networking", "--disable-component-update", "--no-first-run", "--disable-sync",
               f"--user-data-dir={profile}", "--window-size=800,600", "--virtual-time-budget=15000",
               f"--screenshot={path}", url]
    completed = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert path.is_file(), completed.stderr[-2000:]
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.int32)


def _distinct_colours(image: np.ndarray) -> int:
    return len(np.unique(image.reshape(-1, 3), axis=0))


@pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is not installed (scripts/setup.sh installs it)")
def test_chromium_screenshot_shows_the_scene(tmp_path):
    """The pipeline's Meshcat (station + candidates + chosen grasp + path), live and as a static HTML
    recording, screenshot in headless Chromium: far more colours than a blank Meshcat page, and different."""
    from pydrake.geometry import Meshcat, MeshcatParams
    from pydrake.systems.analysis import Simulator

    from dexdrake import pipeline as pipeline_module
    from dexdrake import visualization
    from dexdrake.scenario import LoadScenario, default_scenario_file

    blank = Meshcat(MeshcatParams())
    scene_meshcat = Meshcat(MeshcatParams())
    scenario = LoadScenario(filename=default_scenario_file(), scenario_name="Default",
                            scenario_text="{grasping: {num_samples: 40}}")
    built = pipeline_module.BuildPipeline(scenario, meshcat=scene_meshcat)
    simulator = Simulator(built.diagram)
    scene_meshcat.StartRecording()
    simulator.AdvanceTo(0.05)  # the planner's first event plans
    context = simulator.get_context()
    plan = built.planner.GetOutputPort("plan").Eval(built.planner.GetMyContextFromRoot(context))
    ranked = built.ranker.GetOutputPort("ranked_grasps").Eval(built.ranker.GetMyContextFromRoot(context))
    cloud = built.object_cloud.GetOutputPort("object_cloud").Eval(built.object_cloud.GetMyContextFromRoot(context))
    assert plan is not None and len(ranked) > 0
    visualization.draw_grasp_result(scene_meshcat, built.scene, ranked, plan, cloud=cloud)
    built.diagram.ForcedPublish(context)
    scene_meshcat.StopRecording()
    scene_meshcat.PublishRecording()
    html = tmp_path / "recording.html"
    html.write_text(scene_meshcat.StaticHtml())

    blank_image = _screenshot(blank.web_url(), tmp_path / "blank.png", tmp_path)
    live_image = _screenshot(scene_meshcat.web_url(), tmp_path / "live.png", tmp_path)
    static_image = _screenshot(html.as_uri(), tmp_path / "static.png", tmp_path)
    blank_colours = _distinct_colours(blank_image)
    for image in (live_image, static_image):
        assert image.shape == blank_image.shape
        colours = _distinct_colours(image)
        changed = np.mean(np.any(np.abs(image - blank_image) > 30, axis=2))
        assert colours > 2 * blank_colours + 200, (colours, blank_colours)
        assert changed > 0.02, changed  # a visible part of the view differs from the blank page
        assert image.std() > 10.0


# A quick scenario for the CLI tests: the target out of reach, few candidates (no execution).
QUICK = ["--scenario_text", "{grasping: {num_samples: 30, ik: {max_candidates: 5}}}"]


def _out_of_reach() -> str:
    from dexdrake.paths import scenarios_dir

    return str(scenarios_dir() / "out_of_reach.yaml")


def test_cli_html_saves_a_static_recording(tmp_path):
    import sys

    html = tmp_path / "run.html"
    completed = subprocess.run([sys.executable, "-m", "dexdrake", "run", _out_of_reach(), "--html", str(html), *QUICK],
                               capture_output=True, text=True, timeout=300)
    assert "Traceback" not in completed.stderr, completed.stderr[-2000:]
    assert "saved the Meshcat recording" in completed.stderr
    text = html.read_text()
    assert text.lstrip().lower().startswith("<!doctype html") or "<html" in text[:2000].lower()
    assert len(text) > 100_000  # the viewer's code and the scene are inside: it works offline


def test_cli_meshcat_serves_the_page_and_stays_up_until_ctrl_c():
    import re
    import signal
    import sys
    import urllib.request

    process = subprocess.Popen([sys.executable, "-m", "dexdrake", "run", _out_of_reach(), "--meshcat", *QUICK],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url, lines = None, []
        for line in process.stderr:
            lines.append(line)
            match = re.search(r"Meshcat at (http://\S+)", line)
            url = url or (match.group(1) if match else None)
            if "stays up" in line:
                break
        assert url is not None and process.poll() is None, "".join(lines)
        with urllib.request.urlopen(url, timeout=10) as response:  # still served after the run
            assert response.status == 200 and b"<html" in response.read(2000).lower()
        process.send_signal(signal.SIGINT)
        process.wait(timeout=30)
        assert process.returncode == 1  # nothing lifted; Ctrl-C ends it cleanly (no traceback)
        assert "Traceback" not in process.stderr.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
