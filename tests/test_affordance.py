"""DexAfford-Prompt: each backend alone, the per-part label image, the KNN filters, the stage in the diagram.

The OpenAI-compatible backends talk to a small HTTP server on 127.0.0.1 that answers like the chat
completions API (no internet, the real `openai` client); a closed port is the down endpoint.
"""

from __future__ import annotations

import http.server
import json
import socket
import threading
import time
import warnings

import numpy as np
import pytest

from dexdrake import hand
from dexdrake.affordance import parts as part_table
from dexdrake.affordance.backends import AffordanceWarning, OpenAINamer, OpenAIReasoner, read_mask_file
from dexdrake.affordance.config import (AffordanceConfig, ChatEndpointConfig, MaskSegmentation, OpenAINaming,
                                        OpenAIReasoning)
from dexdrake.affordance.knn import CLOSING_CENTER_G, filter_grasps
from dexdrake.affordance.segmentation import PartLabels, mask_points, merge_part_labels, pixels_of_points
from dexdrake.affordance.stage import AffordanceStage, TargetInfo
from dexdrake.errors import DexdrakeError
from dexdrake.learning.grasps import GraspCandidates
from dexdrake.objects.families import FAMILY_PARTS
from dexdrake.perception import CameraIntrinsics, SegmentedCloud
from dexdrake.scenario import LoadScenario

HAMMER_PARTS = ("handle", "head")


# --- part reasoning: the table ------------------------------------------------------------------


@pytest.mark.parametrize("task, name, parts, expected", [
    ("pour", "cup", ("body", "handle"), "handle"),
    ("hand over", "hammer", HAMMER_PARTS, "head"),
    ("use", "hammer", HAMMER_PARTS, "handle"),
    ("use", "drill", ("handle", "body", "battery"), "handle"),
    ("open", "bottle", ("body", "cap"), "cap"),
    ("pour", "pan", ("pan", "handle"), "handle"),
    ("use", "spray", ("bottle", "trigger_head"), "trigger_head"),
    ("grab", "green pan", ("pan", "handle"), "handle"),
    ("Grab", "red brush", ("handle", "bristles"), "handle"),
    ("handover", "hammer_03", HAMMER_PARTS, "head"),
    ("pick up", "tomato soup can", ("body",), "body"),
])
def test_the_table_answers_the_papers_examples(task, name, parts, expected):
    choice = part_table.table_part(task, name, parts)
    assert choice.part == expected and choice.backend == "table"


def test_every_family_with_named_parts_has_table_rows_naming_its_parts():
    for family, parts in FAMILY_PARTS.items():
        rows = {task: part for (task, fam), part in part_table.PART_TABLE.items() if fam == family}
        if len(parts) > 1:
            assert "grab" in rows and "hand over" in rows, family
        assert set(rows.values()) <= set(parts), family


@pytest.mark.parametrize("task, name, parts, words", [
    ("dance with", "hammer", HAMMER_PARTS, ["unknown task 'dance with'", "'hammer'", "handle, head"]),
    ("open", "hammer", HAMMER_PARTS, ["task 'open'", "'hammer'", "handle, head"]),
    ("open", "cup", ("body",), None),  # one part: every known task grasps it
])
def test_unknown_task_or_missing_part_is_one_line_naming_task_object_and_parts(task, name, parts, words):
    if words is None:
        assert part_table.table_part(task, name, parts).part == "body"
        return
    with pytest.raises(DexdrakeError) as error:
        part_table.table_part(task, name, parts)
    message = str(error.value)
    assert "\n" not in message and all(word in message for word in words), message


def test_part_names_match_loose_answers():
    assert part_table.match_part_name("The hammer head.", HAMMER_PARTS) == "head"
    assert part_table.match_part_name("spray handle (trigger)", ("bottle", "trigger_head")) == "trigger_head"
    assert part_table.match_part_name("the lid", ("body", "cap")) is None
    assert part_table.family_of_name("A frying pan") == "pan"


# --- the OpenAI-compatible backends against a local fake server ------------------------------------


class _ChatServer:
    """A chat-completions endpoint on 127.0.0.1: answers every POST with ``answer`` (or ``body``)."""

    def __init__(self, answer="hammer", body=None, delay=0.0):
        self.answer, self.body, self.delay, self.requests = answer, body, delay, []
        owner = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 (http.server's name)
                length = int(self.headers.get("Content-Length", 0))
                owner.requests.append({"path": self.path, "auth": self.headers.get("Authorization"),
                                       "json": json.loads(self.rfile.read(length))})
                time.sleep(owner.delay)
                body = owner.body if owner.body is not None else json.dumps({
                    "id": "chatcmpl-1", "object": "chat.completion", "created": 0, "model": "fake",
                    "choices": [{"index": 0, "finish_reason": "stop",
                                 "message": {"role": "assistant", "content": owner.answer}}],
                    "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2}})
                data = body.encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                try:
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass

            def log_message(self, *args):
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def chat_server():
    servers = []

    def make(**options):
        servers.append(_ChatServer(**options))
        return servers[-1]

    yield make
    for server in servers:
        server.close()


def _closed_port_url() -> str:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    return f"http://127.0.0.1:{port}/v1"


IMAGE = np.zeros((24, 32, 4), dtype=np.uint8)


def test_openai_naming_sends_the_image_and_the_papers_prompt(chat_server, monkeypatch):
    monkeypatch.setenv("DEXDRAKE_TEST_KEY", "sk-secret-123")
    server = chat_server(answer="A hammer.")
    namer = OpenAINamer(OpenAINaming(ChatEndpointConfig(base_url=server.url, model="llava",
                                                        api_key_env="DEXDRAKE_TEST_KEY", timeout=5)))
    answer = namer.name(IMAGE, truth="not used")
    assert part_table.family_of_name(answer.name) == "hammer" and answer.backend == "openai"
    (request,) = server.requests
    assert request["path"] == "/v1/chat/completions" and request["json"]["model"] == "llava"
    assert request["auth"] == "Bearer sk-secret-123"
    content = request["json"]["messages"][0]["content"]
    assert "Only answer the object's name" in content[0]["text"]
    assert content[1]["image_url"]["url"].startswith("data:image/png;base64,")
    assert "sk-secret" not in answer.reason
    namer.name(IMAGE, truth="not used")
    assert len(server.requests) == 1  # the same image is not asked twice


def test_openai_reasoning_is_constrained_to_the_parts_and_falls_back_on_garbage(chat_server):
    server = chat_server(answer="hammer head")
    reasoner = OpenAIReasoner(OpenAIReasoning(ChatEndpointConfig(base_url=server.url, model="gpt", timeout=5)))
    choice = reasoner.choose("hand over", "hammer", HAMMER_PARTS, "hammer")
    assert choice.part == "head" and choice.backend == "openai"
    prompt = json.dumps(server.requests[0]["json"]["messages"])
    assert "handle, head" in prompt and "pour" in prompt and "spray handle (trigger)" in prompt
    server.answer = "a banana split"
    with pytest.warns(AffordanceWarning, match="names none of the parts"):
        choice = reasoner.choose("use", "hammer", HAMMER_PARTS, "hammer")
    assert choice.part == "handle" and choice.backend == "table (fallback)"


def test_openai_endpoint_down_slow_or_garbage_is_one_clear_line(chat_server, monkeypatch):
    monkeypatch.setenv("DEXDRAKE_TEST_KEY", "sk-secret-123")
    cases = [(_closed_port_url(), "is not reachable"),
             (chat_server(answer="hammer", delay=2.0).url, "did not answer within 0.5 s"),
             (chat_server(body="this is not json").url, "not a chat completion"),
             (chat_server(body=json.dumps({"choices": []})).url, "no message text")]
    for url, expected in cases:
        namer = OpenAINamer(OpenAINaming(ChatEndpointConfig(base_url=url, api_key_env="DEXDRAKE_TEST_KEY", timeout=0.5)))
        with pytest.raises(DexdrakeError) as error:
            namer.name(IMAGE, truth="x")
        message = str(error.value)
        assert expected in message and url in message and "\n" not in message, message
        assert "sk-secret" not in message


def test_openai_backends_load_from_the_scenario():
    scenario = LoadScenario(filename="scenarios/tasks.yaml", scenario_name="HammerUse", scenario_text=(
        "{grasping: {affordance: {task: use, naming: !OpenAINaming {endpoint: {base_url: 'http://127.0.0.1:8000/v1', "
        "model: llava}}, reasoning: !OpenAIReasoning {endpoint: {timeout: 5}}, filter: palm}}}"))
    config = scenario.grasping.affordance
    # One endpoint schema for both backends; a key left out keeps that backend's default.
    assert isinstance(config.naming, OpenAINaming) and config.naming.endpoint == ChatEndpointConfig(
        base_url="http://127.0.0.1:8000/v1", model="llava")
    assert isinstance(config.reasoning, OpenAIReasoning) and config.reasoning.endpoint == ChatEndpointConfig(
        model="gpt-4", timeout=5.0)
    assert OpenAINaming().endpoint.model == "gpt-4o" and config.filter == "palm"
    assert OpenAINaming().endpoint is not OpenAINaming().endpoint  # default_factory, no shared instance
    for text, expected in [
            ("naming: !OpenAINaming {endpoint: {base_url: 'ftp://x'}}", "naming.endpoint.base_url must be an http"),
            ("reasoning: !OpenAIReasoning {endpoint: {timeout: 0}}", "reasoning.endpoint.timeout must be > 0"),
            # The endpoint keys live under endpoint: a flat one is named, with where it goes.
            ("naming: !OpenAINaming {model: llava}",
             r"unknown key 'grasping.affordance.naming.model' \(valid keys there: endpoint\)")]:
        with pytest.raises(DexdrakeError, match=expected) as error:
            LoadScenario(filename="scenarios/tasks.yaml", scenario_name="HammerUse",
                         scenario_text=f"{{grasping: {{affordance: {{{text}}}}}}}")
        assert "\n" not in str(error.value)
    with pytest.raises(DexdrakeError, match="filter must be one of"):
        LoadScenario(filename="scenarios/tasks.yaml", scenario_name="HammerUse",
                     scenario_text="{grasping: {affordance: {filter: fingertips}}}")


# --- part segmentation ------------------------------------------------------------------------------


def test_label_image_separates_the_parts_and_masks_project_onto_the_cloud():
    from dexdrake.affordance.truth import true_point_parts
    from dexdrake.objects import get_object
    from dexdrake.pipeline import BuildPipeline

    scenario = LoadScenario(filename="scenarios/tasks.yaml", scenario_name="HammerHandOver")
    built = BuildPipeline(scenario)
    context = built.diagram.CreateDefaultContext()
    station_context = built.station.GetMyContextFromRoot(context)
    labels = built.station.GetOutputPort("camera0.label_image").Eval(station_context).data[:, :, 0]
    stage = built.affordance.stage
    head, handle = stage.target.part_labels["head"], stage.target.part_labels["handle"]
    assert head != handle and np.count_nonzero(labels == head) > 200 and np.count_nonzero(labels == handle) > 200
    # The object cloud still finds the whole hammer (part labels merged back to the body's label).
    cloud = built.object_cloud.GetOutputPort("object_cloud").Eval(built.object_cloud.GetMyContextFromRoot(context))
    assert cloud.ok
    result = built.affordance.GetOutputPort("affordance").Eval(built.affordance.GetMyContextFromRoot(context))
    choice = result.choice
    assert choice.part == "head" and result.num_kept == 30
    truth = true_point_parts(get_object("hammer"), built.target.X_WO, cloud.points_W)
    on_head = truth == get_object("hammer").part_names.index("head")
    assert np.count_nonzero(choice.part_mask & on_head) / np.count_nonzero(choice.part_mask | on_head) > 0.95
    assert 0 < on_head.sum() < len(on_head)


def test_part_aimed_grasps_bring_the_kept_grasps_onto_the_part():
    """Spray use (the trigger head): with heuristic grasps aimed at the trigger head's points among the
    candidates, the 30 kept grasps' fingers land on it (by the kinematic closing) about twice as often as
    with the generator's alone (measured: 1.8 against 0.9 fingers a grasp)."""
    from dexdrake.affordance.closing import predict_contacts
    from dexdrake.pipeline import BuildPipeline

    landed = {}
    for part_samples in (0, 200):
        scenario = LoadScenario(filename="scenarios/tasks.yaml", scenario_name="SprayUse")
        scenario.grasping.num_samples = 100
        scenario.grasping.affordance.part_samples = part_samples
        built = BuildPipeline(scenario)
        context = built.diagram.CreateDefaultContext()
        affordance_context = built.affordance.GetMyContextFromRoot(context)
        kept = built.affordance.GetOutputPort("grasps").Eval(affordance_context)
        result = built.affordance.GetOutputPort("affordance").Eval(affordance_context)
        cloud = built.object_cloud.GetOutputPort("object_cloud").Eval(built.object_cloud.GetMyContextFromRoot(context))
        assert len(kept) == 30 and result.choice.part == "trigger_head"
        touches, shares = predict_contacts(kept, cloud.points_W, result.choice.part_mask)
        landed[part_samples] = float(np.mean((touches & (shares >= 0.5))[:, :3].sum(axis=1)))
    assert landed[200] > landed[0] + 0.5, landed


def test_merged_labels_and_pixel_projection():
    image = np.array([[5, 1032, 1033], [32766, 1032, 7]], dtype=np.int16)
    merged = merge_part_labels(image, PartLabels({1032: (1, "handle"), 1033: (1, "head")}))
    np.testing.assert_array_equal(merged, [[5, 1, 1], [32766, 1, 7]])
    intrinsics = CameraIntrinsics(4, 3, 2.0, 2.0, 1.0, 1.0)
    points_C = np.array([[0.0, 0.0, 1.0], [0.5, 0.5, 1.0], [0.0, 0.0, -1.0]])
    u, v = pixels_of_points(points_C, intrinsics)
    assert (u[:2].tolist(), v[:2].tolist()) == ([1, 2], [1, 2]) and (u[2], v[2]) == (-1, -1)
    mask = np.zeros((3, 4), bool)
    mask[2, 2] = True
    assert mask_points(mask, points_C, intrinsics).tolist() == [False, True, False]


def test_mask_segmentation_reads_a_mask_file(tmp_path):
    intrinsics = CameraIntrinsics(4, 3, 2.0, 2.0, 1.5, 1.0)
    mask = np.zeros((3, 4), np.uint8)
    mask[1, 2] = 255
    np.save(tmp_path / "mask.npy", mask)
    assert read_mask_file(tmp_path / "mask.npy", 4, 3).sum() == 1
    with pytest.raises(DexdrakeError, match="the camera is 5x3"):
        read_mask_file(tmp_path / "mask.npy", 5, 3)
    config = AffordanceConfig(task="use", segmentation=MaskSegmentation(file=str(tmp_path / "mask.npy")))
    stage = AffordanceStage(config, TargetInfo("hammer", "hammer", HAMMER_PARTS), intrinsics)
    points_C = np.array([[0.0, 0.0, 1.0], [0.5, 0.5, 1.0]])
    cloud = SegmentedCloud(points_C, points_C + 1.0, np.zeros((2, 3)), np.zeros((2, 3)), np.eye(4), np.eye(4), 0.0,
                           "ok", 2, 2)
    choice = stage.select(cloud)
    assert choice.part == "handle" and choice.part_mask.tolist() == [True, False]
    np.testing.assert_allclose(choice.part_points_W, [[1.0, 1.0, 2.0]])


# --- the KNN filters ---------------------------------------------------------------------------------


def _hammer_cloud():
    """A hammer-like cloud on the x axis: handle points x in [-0.15, 0.05], head points x in [0.05, 0.1]."""
    rng = np.random.default_rng(0)
    handle = np.c_[rng.uniform(-0.15, 0.05, 600), rng.uniform(-0.012, 0.012, 600), rng.uniform(0.0, 0.024, 600)]
    head = np.c_[rng.uniform(0.05, 0.08, 300), rng.uniform(-0.05, 0.05, 300), rng.uniform(0.0, 0.03, 300)]
    points = np.vstack([handle, head])
    return points, np.r_[np.zeros(600, bool), np.ones(300, bool)]


def _top_grasps_at(xs):
    """Top-down grasps (G's approach axis +x along -z of W, its z along +x of W), palm 0.1 m up at each x."""
    R_WG = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    count = len(xs)
    translations = np.c_[np.asarray(xs, float), np.zeros(count), np.full(count, 0.1)]
    return GraspCandidates.unscored(np.tile(R_WG, (count, 1, 1)), translations, np.tile(hand.OPEN, (count, 1)),
                                    frame="world")


def test_both_filters_keep_the_grasps_on_the_part():
    from dexdrake.affordance.knn import closing_region_fractions

    points, on_head = _hammer_cloud()
    grasps = _top_grasps_at(np.linspace(-0.2, 0.2, 41))
    # The paper's palm cost: the k palms nearest the head's centroid, nearest first.
    kept, costs = filter_grasps(grasps, points[on_head], method="palm", num_nearest=5, object_points_W=points,
                                part_mask=on_head, p_W_object=points.mean(axis=0))
    expected = np.sort(np.sum((grasps.translations - points[on_head].mean(0)) ** 2, axis=1))[:5]
    np.testing.assert_allclose(costs, expected)
    assert np.all((kept.translations[:, 0] >= 0.04 - 1e-9) & (kept.translations[:, 0] <= 0.08 + 1e-9))  # over the head
    # The contact cost: every kept grasp closes on object points, mostly the head's.
    kept, costs = filter_grasps(grasps, points[on_head], method="contact", num_nearest=5, object_points_W=points,
                                part_mask=on_head, p_W_object=points.mean(axis=0))
    counts, fractions = closing_region_fractions(kept, points, on_head)
    assert len(kept) == 5 and np.all(np.diff(costs) >= 0)
    assert np.all(counts > 0) and np.all(fractions >= 0.5), (kept.translations[:, 0], fractions)
    # Part points beyond the crop are ignored; none left: every grasp passes.
    kept, _ = filter_grasps(grasps, points[on_head] + 5.0, method="palm", p_W_object=points.mean(axis=0))
    assert len(kept) == len(grasps)


def test_contact_filter_prefers_grasps_closing_on_the_part_over_grasps_near_it():
    points, on_head = _hammer_cloud()
    # A grasp just past the head's far end (palm near the centroid, fingers on nothing) vs one on the head.
    grasps = _top_grasps_at([0.15, 0.065])
    kept, _ = filter_grasps(grasps, points[on_head], method="contact", num_nearest=1, object_points_W=points,
                            part_mask=on_head)
    assert kept.translations[0, 0] == pytest.approx(0.065)


def test_closing_finds_the_finger_that_reaches_a_point_cluster():
    """A 2 cm cluster where finger_1's fingertip ends when closed: only finger_1 touches it, and the part
    share of what it touches is the cluster's part flag."""
    from dexdrake.affordance.closing import SOURCES, predict_contacts
    from dexdrake.hand_boxes import hand_boxes

    centers, _, _ = hand_boxes().boxes(hand.CLOSED)
    tip = centers[hand_boxes().body_names.index("finger_1_link_3")]
    grid = np.stack(np.meshgrid(*[np.linspace(-0.01, 0.01, 5)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    grasp = GraspCandidates.unscored(np.eye(3)[None], np.zeros((1, 3)), hand.OPEN[None], frame="world")
    for on_part in (True, False):
        touches, shares = predict_contacts(grasp, tip + grid, np.full(len(grid), on_part))
        assert touches[0].tolist() == [name == "finger_1" for name in SOURCES], touches
        assert shares[0, SOURCES.index("finger_1")] == float(on_part)
    # Moved 10 cm to the side (away from the scissor fingers) the hand closes on nothing.
    touches, _ = predict_contacts(grasp, tip + grid + [0.0, -0.1, 0.0], np.ones(len(grid), bool))
    assert not touches.any()


def test_closing_filter_prefers_the_grasp_whose_fingers_land_on_the_part():
    """Two grasps with the same palm position over the hammer's head (the palm cost cannot tell them
    apart): the scissor fingers closing along the handle land on the head, the thumb on the handle;
    turned across, only the thumb lands on the head. The closing cost keeps the first."""
    from dexdrake.affordance.closing import SOURCES, predict_contacts

    points, on_head = _hammer_cloud()
    along = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    across = np.column_stack([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    grasps = GraspCandidates.unscored(np.stack([across, along]), np.tile([0.065, 0.0, 0.1], (2, 1)),
                                      np.tile(hand.OPEN, (2, 1)), frame="world")
    touches, shares = predict_contacts(grasps, points, on_head)
    on_part = (touches & (shares >= 0.5))[:, :3].sum(axis=1)
    assert on_part.tolist() == [1, 2], (touches, shares)
    assert shares[1, SOURCES.index("finger_middle")] == 0.0  # the thumb of `along` lands on the handle
    kept, costs = filter_grasps(grasps, points[on_head], method="closing", num_nearest=1, object_points_W=points,
                                part_mask=on_head)
    np.testing.assert_allclose(kept.rotations[0], along)
    kept, _ = filter_grasps(grasps, points[on_head], method="palm", num_nearest=2)
    np.testing.assert_allclose(kept.rotations[0], across)  # a tie on the palm cost: the input order


# --- in the diagram and on the command line ---------------------------------------------------------------


def test_run_task_errors_name_the_task_object_and_parts(capsys):
    from dexdrake.cli.main import main

    for task, words in (("dance", ["unknown task 'dance'", "hammer", "handle, head"]),
                        ("open", ["task 'open'", "hammer", "handle, head"])):
        status = main(["run", "scenarios/tasks.yaml", "--scenario_name", "HammerUse", "--task", task, "--json"])
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert status == 2 and len(lines) == 1 and all(w in lines[0] for w in words), captured.err
        assert captured.out == ""


def test_no_task_passes_every_grasp_and_reports_nothing():
    from dexdrake.pipeline import BuildPipeline
    from dexdrake.scenario import default_scenario_file

    built = BuildPipeline(LoadScenario(filename=default_scenario_file(), scenario_name="Default"))
    assert built.affordance.stage is None
    context = built.diagram.CreateDefaultContext()
    affordance_context = built.affordance.GetMyContextFromRoot(context)
    generated = built.generator.GetOutputPort("grasps").Eval(built.generator.GetMyContextFromRoot(context))
    assert len(built.affordance.GetOutputPort("grasps").Eval(affordance_context)) == len(generated)
    assert built.affordance.GetOutputPort("affordance").Eval(affordance_context).summary() is None


def test_a_floating_task_trial_lifts_the_drill_by_its_handle():
    """The floating protocol (dexdrake.affordance.floating): heuristic candidates plus grasps aimed at
    the handle, the closing filter, the shipped evaluator's pick, the lift trial's contacts per part."""
    from dexdrake.affordance.floating import run_floating_task_trial
    from dexdrake.objects import get_object

    record = run_floating_task_trial("drill use", 0, 0, "closing", "heuristic", None, part_samples=200)
    assert record["part"] == "handle" and record["part_correct"] and record["segmentation_iou"] is None
    assert set(record["hand_contacts"]) <= set(get_object("power_drill").part_names)
    assert record["lifted"] and record["on_part"] and record["task_success"], record["message"]
    assert 2 * record["hand_contacts"]["handle"] >= sum(record["hand_contacts"].values())


@pytest.mark.slow
def test_a_task_scenario_end_to_end_lifts_by_the_part():
    """Spray use from evaluation scenes that lifted the bottle by its trigger head in the measured runs
    (the default closing filter with part-aimed grasps): every run segments the trigger head, and at
    least one lifts the bottle with the hand's contacts on it."""
    from dexdrake.affordance.evaluate import trial_scenario
    from dexdrake.pipeline import run

    results = []
    for trial in (0, 2):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = run(trial_scenario("spray use", trial, 0))
        affordance = result.affordance
        assert affordance["part"] == "trigger_head" and affordance["kept"] == 30
        assert affordance["segmentation_iou"] > 0.95
        results.append(result)
        if result.success and affordance["contacts_on_part"]:
            return
    pytest.fail("no scene lifted the spray bottle by its trigger head: " + "; ".join(r.message[:80] for r in results))


@pytest.mark.slow
def test_the_diagram_raises_a_flat_hammer_by_its_handle_only_when_the_arm_approaches_until_contact():
    """Hammer use, scene 0 of the task table: the hammer lies flat; the evaluator's pick closes 1 cm
    above its handle when the arm stops at the planned grasp, and lifts it by the handle when the
    planned approach goes on until the hand meets it (grasping.ik.approach_overshoot)."""
    from dexdrake.affordance.evaluate import trial_scenario
    from dexdrake.pipeline import run

    outcomes = {}
    for overshoot in (0.02, 0.0):
        scenario = trial_scenario("hammer use", 0, 0)
        scenario.grasping.ik.approach_overshoot = overshoot
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            outcomes[overshoot] = run(scenario)
    onward, stopped = outcomes[0.02], outcomes[0.0]
    assert onward.grasp.index == stopped.grasp.index, "the same grasp in both runs"
    assert 0.005 < onward.grasp.approach_advance < 0.02 and "until contact" in onward.message
    assert onward.success and onward.affordance["contacts_on_part"], onward.message
    assert set(onward.affordance["hand_contacts"]) == {"handle"}
    assert stopped.grasp.approach_advance == 0.0
    assert not stopped.success and not stopped.affordance["hand_contacts"], stopped.message


def test_meshcat_shows_the_part_points_and_the_kept_grasps_by_score():
    from pydrake.geometry import StartMeshcat

    from dexdrake.affordance.display import PATH, draw_affordance
    from dexdrake.affordance.stage import AffordanceChoice
    from dexdrake.systems.affordance_filter import AffordanceResult

    meshcat = StartMeshcat()
    points, on_head = _hammer_cloud()
    choice = AffordanceChoice("hand over", "hammer", HAMMER_PARTS, "head", "n", "r", "s", points[on_head], on_head)
    grasps = _top_grasps_at([0.05, 0.06, 0.07]).with_scores([0.9, 0.7, 0.5])
    assert draw_affordance(meshcat, AffordanceResult(choice), grasps) == 3
    assert meshcat.HasPath(f"{PATH}/part_points") and meshcat.HasPath(f"{PATH}/kept/2/approach")


def _task_record(task, *, lifted, on_part, risen=None, height=10.0, oracle=None):
    record = {"task": task, "trial": 0, "part": "handle", "part_correct": True, "segmentation_iou": None,
              "lifted": lifted, "on_part": on_part, "task_success": lifted and on_part,
              "risen": lifted if risen is None else risen, "resting_height_cm": height}
    if oracle is not None:
        record["oracle"] = oracle
    return record


def test_the_task_summary_reports_the_oracle_ceiling_and_the_flat_poses():
    """summarize: the share of trials where any kept grasp did the task, the mean share of kept grasps
    that did, the trials whose object lay flat; a trial that stopped before its grasp counts as 0."""
    from dexdrake.affordance.evaluate import markdown_table, summarize

    oracle = lambda done, kept=30: {"kept": kept, "task_success": done, "task_success_rise": done,  # noqa: E731
                                    "lifted": done, "first_success_rank": 0 if done else None}
    records = [
        _task_record("hammer use", lifted=False, on_part=False, height=3.0, oracle=oracle(0)),
        _task_record("hammer use", lifted=True, on_part=True, height=12.0, oracle=oracle(15)),
        _task_record("hammer use", lifted=False, on_part=True, risen=True, height=12.0, oracle=oracle(3)),
        _task_record("hammer use", lifted=False, on_part=False, height=3.0, oracle=None),  # no candidate left
    ]
    records[3]["oracle"] = None
    row = summarize(records, ["hammer use"])["tasks"]["hammer use"]
    assert row["task_success"] == 0.25 and row["task_success_rise"] == 0.5
    assert row["oracle_task_success"] == 0.5
    assert row["kept_task_success"] == round((0 + 0.5 + 0.1 + 0) / 4, 4)
    assert row["lying_flat"] == 0.5
    table = markdown_table(summarize(records, ["hammer use"]), "cmd", "t")
    assert "any kept grasp does the task (oracle) | 50 %" in table

    # Without --oracle (and from the diagram, which records no resting height) the rows are absent.
    plain = [{k: v for k, v in r.items() if k not in ("oracle", "resting_height_cm")} for r in records]
    summary = summarize(plain, ["hammer use"])
    assert summary["tasks"]["hammer use"]["oracle_task_success"] is None
    assert summary["average"]["lying_flat"] is None
    assert "oracle" not in markdown_table(summary, "cmd", "t")
    # A task where some trial lacks the key gets a dash, the others their figure.
    mixed = summarize([*records, {**plain[0], "task": "pan grab"}], ["hammer use", "pan grab"])
    assert mixed["tasks"]["pan grab"]["oracle_task_success"] is None
    assert "| any kept grasp does the task (oracle) | 50 % | - |" in markdown_table(mixed, "cmd", "t")


def test_a_hammer_lying_flat_is_lifted_by_its_handle_only_when_the_approach_goes_on_until_contact():
    """The oracle of the floating protocol executes every kept grasp. On a hammer lying on its side
    (3 cm high), with the approach ending at each grasp, none of the 3 kept raises it (the fingertips
    rise over a flat object, docs/dataset.md); going on up to 2 cm past until the hand meets the hammer
    (the default since session 16, docs/trials.md section 6), the second does the task by the handle."""
    from dexdrake.affordance.floating import run_floating_task_trial

    arguments = ("hammer use", 1, 0, "closing", "heuristic", None)
    stopped = run_floating_task_trial(*arguments, part_samples=100, oracle=True, num_nearest=3, approach_overshoot=0.0)
    assert stopped["resting_height_cm"] < 4.0
    assert stopped["oracle"]["kept"] == 3
    assert stopped["oracle"]["lifted"] == 0 and stopped["oracle"]["first_success_rank"] is None
    moved_on = run_floating_task_trial(*arguments, part_samples=100, oracle=True, num_nearest=3)
    assert moved_on["oracle"]["task_success"] == 1 and moved_on["oracle"]["first_success_rank"] == 1
    assert not moved_on["task_success"]  # the evaluator's pick is not that one
    # Each executed grasp is recorded, in the evaluator's order, with the filter's cost: the offline
    # comparison of rankings reads these.
    grasps = moved_on["oracle"]["grasps"]
    scores = [grasp["score"] for grasp in grasps]
    assert len(grasps) == 3 and scores == sorted(scores, reverse=True)
    assert [grasp["lifted"] and grasp["on_part"] for grasp in grasps].index(True) == 1
    assert all(0.0 <= grasp["filter_cost"] < 400.0 for grasp in grasps)  # the closing cost's range
    inputs = moved_on["oracle_inputs"]  # the view and those grasps, for rescoring them offline
    assert inputs["bps"].shape == (4096,) and inputs["translations"].shape == (3, 3)
    assert inputs["rotations"].shape == (3, 3, 3) and inputs["joints"].shape == (3, 12)
    assert inputs["X_WCentroid"].shape == (4, 4) and grasps[1]["approach_advance_mm"] > 0.0


def test_the_oracle_needs_the_floating_protocol(capsys):
    from dexdrake.affordance.evaluate import main

    with pytest.raises(SystemExit):
        main(["--oracle", "--trials", "1"])
    assert "--oracle needs --protocol floating" in capsys.readouterr().err


def test_task_scenes_rest_in_a_pose_drawn_by_its_probability():
    """The diagram's task scenes draw the object's resting pose as the success protocol does (by the
    stable poses' probabilities), not always pose 0 (the hammer lying flat), deterministically per trial."""
    from dexdrake.affordance.evaluate import draw_resting_pose, trial_scenario

    class _Poses:
        def stable_poses(self):
            return [(np.eye(4), 0.6), (np.eye(4), 0.3), (np.eye(4), 0.1), (np.eye(4), 0.0)]

    rng = np.random.default_rng(0)
    counts = np.bincount([draw_resting_pose(_Poses(), rng) for _ in range(4000)], minlength=4)
    np.testing.assert_allclose(counts / 4000, [0.6, 0.3, 0.1, 0.0], atol=0.03)
    poses = [trial_scenario("hammer use", trial).objects[0].resting_pose for trial in range(10)]
    assert poses == [trial_scenario("hammer use", trial).objects[0].resting_pose for trial in range(10)]
    # The planner's budget does not depend on the machine's load in the table's trials.
    from dexdrake.affordance.evaluate import EVALUATION_PLANNING_TIME

    assert trial_scenario("hammer use", 0).grasping.ik.max_planning_time == EVALUATION_PLANNING_TIME
    from dexdrake.objects import get_object

    assert len(set(poses)) > 1 and set(poses) <= set(range(len(get_object("hammer").stable_poses())))
