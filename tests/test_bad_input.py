"""Bad input through the command line: one line naming the problem, exit status 2, nothing lost.

Every case is one kind of bad input a user can give (a value argparse would accept but the library
cannot use, a file that lies about its contents, a scenario key Drake rejects deep inside, an output
location that cannot be written). Each must end with:

- exit status 2;
- exactly one line on stderr, ``dexdrake COMMAND: error: ...``, that names the input (the option, the
  file or the scenario key);
- no "Traceback" anywhere;
- stdout empty or valid JSON;
- no output file or directory created or changed.

All cases run in-process through ``dexdrake.cli.main.main`` (fast: imports are shared); the 23 cases in
``SUBPROCESS`` (every command, every class) also run as real ``python -m dexdrake`` processes in the
default suite, two at a time, and every other case runs as a subprocess with ``--runslow``.
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dexdrake.cli.main import main

# The cases that also run as subprocesses in the default suite: one or more per command and class.
SUBPROCESS = {
    "generate-n-huge", "generate-top-k-negative", "generate-threshold-nan", "generate-empty-npy",
    "generate-npy-header-lies", "generate-ply-header-claims-more", "generate-repeated-point", "generate-not-a-ply",
    "trial-seed-negative", "trial-millimetre-mesh", "trial-urdf-non-number", "evaluate-report-is-a-file",
    "train-out-has-a-run", "train-lr-nan", "bench-inference-repeats-zero", "metrics-n-zero", "run-top-level-typo",
    "run-plant-enum", "run-plant-negative-time-step", "run-camera-zero-width", "run-html-under-a-file",
    "datagen-workers-zero", "no-such-command",
}


def _box_obj(half: float) -> str:
    corners = [(x, y, z) for x in (-half, half) for y in (-half, half) for z in (-half, half)]
    faces = [(1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4)]
    return "".join(f"v {x} {y} {z}\n" for x, y, z in corners) + "".join(
        "f " + " ".join(map(str, face)) + "\n" for face in faces)


def _ply(claimed: int, points) -> str:
    header = (f"ply\nformat ascii 1.0\nelement vertex {claimed}\nproperty float x\nproperty float y\n"
              "property float z\nend_header\n")
    return header + "".join(f"{x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in points)


def _npy_claiming(shape) -> bytes:
    header = f"{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}"
    header = header + " " * (118 - len(header)) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode() + bytes(48)


DRAKE_STYLE_SDF = """<?xml version="1.0"?>
<sdf version="1.9">
  <model name="block">
    <link name="block">
      <inertial><mass>0.2</mass>
        <inertia><ixx>1e-4</ixx><iyy>1e-4</iyy><izz>1e-4</izz><ixy>0</ixy><ixz>0</ixz><iyz>0</iyz></inertia>
      </inertial>
      <collision name="body">
        <geometry><box><size>0.05 0.05 0.08</size></box></geometry>
        <drake:proximity_properties><drake:mu_static>0.9</drake:mu_static></drake:proximity_properties>
      </collision>
    </link>
  </model>
</sdf>
"""


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    """Every bad (and a few good) input files, written once."""
    from dexdrake.learning import dataset, toy

    d = tmp_path_factory.mktemp("bad_input")
    rng = np.random.default_rng(0)
    cloud = rng.normal(scale=0.03, size=(2000, 3))
    np.save(d / "good.npy", cloud)
    (d / "empty.npy").write_bytes(b"")
    np.save(d / "strings.npy", np.array([["a", "b", "c"]] * 100))
    np.save(d / "vector.npy", np.zeros(30))
    with_nan = cloud.copy()
    with_nan[5] = np.nan
    np.save(d / "nan.npy", with_nan)
    np.save(d / "one.npy", np.zeros((1, 3)))
    np.save(d / "repeated.npy", np.tile([[0.01, 0.02, 0.03]], (2000, 1)))
    np.save(d / "millimetres.npy", cloud * 1000)
    np.save(d / "pickled.npy", np.array([{"a": 1}] * 10, dtype=object), allow_pickle=True)
    (d / "header_lies.npy").write_bytes(_npy_claiming((100_000_000_000, 3)))
    (d / "short.ply").write_text(_ply(3000, cloud))
    (d / "huge.ply").write_text(_ply(10**11, cloud[:10]))
    (d / "not_a.ply").write_text("this is not a ply file\n")
    (d / "not_a.pcd").write_text("not a pcd\n")
    (d / "cloud.txt").write_text("1 2 3\n")
    (d / "folder.npy").mkdir()
    (d / "box.obj").write_text(_box_obj(0.03))
    (d / "millimetres.obj").write_text(_box_obj(30.0))
    (d / "empty.obj").write_text("")
    (d / "broken.sdf").write_text("<sdf><model name='x'><link name='l'>")
    (d / "drake_style.sdf").write_text(DRAKE_STYLE_SDF)
    (d / "non_number.urdf").write_text('<robot name="r"><link name="l"><collision><geometry>'
                                       '<mesh filename="box.obj" scale="a b c"/></geometry></collision></link></robot>')
    (d / "a_file").write_text("not a directory\n")
    scenarios = {
        "top_level_typo.yaml": "random_sed: 3\n",
        "seed_abc.yaml": "random_seed: abc\n",
        "objects_5.yaml": "objects: 5\n",
        "not_yaml.yaml": "a: [1, 2\n",
        "plant_enum.yaml": "plant_config:\n  discrete_contact_approximation: foo\n",
        "plant_negative_dt.yaml": "plant_config:\n  time_step: -0.001\n",
        "simulator_enum.yaml": "simulator_config:\n  integration_scheme: foo\n",
        "named_typo.yaml": "Default:\n  random_sed: 1\n",
        "duration_nan.yaml": "simulation_duration: .nan\n",
        "camera_zero_width.yaml": "cameras:\n  camera0:\n    width: 0\n",
        "camera_renamed.yaml": "cameras:\n  camera0:\n    name: front\n",
        "python_tag.yaml": "random_seed: !!python/object/apply:os.system ['echo PWNED']\n",
        "threshold.yaml": "grasping:\n  evaluator:\n    threshold: 2.0\n",
    }
    for name, text in scenarios.items():
        (d / name).write_text(text)
    # A tiny dataset (train and test splits) and an earlier training run's output folder.
    config = toy.ToyConfig(bps_dim=64, grasp_faces=("+z",), grasps_per_face=4)
    objects = toy.make_toy_objects(2, num_views=2, seed=1, config=config)
    objects += toy.make_toy_objects(1, num_views=2, seed=2, config=config, split="test", prefix="test_box")
    dataset.DatasetWriter(d / "data", generator_version="toy").write_shard("all", objects)
    (d / "earlier_run").mkdir()
    (d / "earlier_run" / "metrics.csv").write_text("epoch,loss\n1,0.5\n")
    return d


# (id, argv with {d} for the files folder, what the error line must name, output path that must stay as it is)
CASES = [
    # generate: option values
    ("generate-n-zero", ["generate", "--cloud", "{d}/good.npy", "--n", "0"], "--n", None),
    ("generate-n-not-a-number", ["generate", "--cloud", "{d}/good.npy", "--n", "abc"], "--n", None),
    ("generate-n-huge", ["generate", "--cloud", "{d}/good.npy", "--n", "10000000", "--json"], "--n", None),
    ("generate-top-k-negative", ["generate", "--cloud", "{d}/good.npy", "--top-k", "-1", "--json"], "--top-k", None),
    ("generate-threshold-nan", ["generate", "--cloud", "{d}/good.npy", "--threshold", "nan", "--json"], "--threshold", None),
    ("generate-threshold-above-one", ["generate", "--cloud", "{d}/good.npy", "--threshold", "2"], "--threshold", None),
    ("generate-seed-negative", ["generate", "--cloud", "{d}/good.npy", "--seed", "-1"], "--seed", None),
    ("generate-seed-above-32-bits", ["generate", "--cloud", "{d}/good.npy", "--seed", str(2**32)], "--seed", None),
    ("generate-precision-unknown", ["generate", "--cloud", "{d}/good.npy", "--precision", "int8"], "--precision", None),
    ("generate-cloud-missing-argument", ["generate"], "--cloud", None),
    # generate: cloud files
    ("generate-empty-file-name", ["generate", "--cloud", ""], "file name is empty", None),
    ("generate-missing-file", ["generate", "--cloud", "{d}/missing.npy"], "missing.npy", None),
    ("generate-empty-npy", ["generate", "--cloud", "{d}/empty.npy"], "empty.npy", None),
    ("generate-npy-of-strings", ["generate", "--cloud", "{d}/strings.npy"], "strings.npy", None),
    ("generate-npy-vector", ["generate", "--cloud", "{d}/vector.npy"], "vector.npy", None),
    ("generate-npy-pickled-objects", ["generate", "--cloud", "{d}/pickled.npy"], "pickled.npy", None),
    ("generate-npy-header-lies", ["generate", "--cloud", "{d}/header_lies.npy"], "header_lies.npy", None),
    ("generate-nan-point", ["generate", "--cloud", "{d}/nan.npy"], "NaN", None),
    ("generate-one-point", ["generate", "--cloud", "{d}/one.npy"], "only 1 points", None),
    ("generate-repeated-point", ["generate", "--cloud", "{d}/repeated.npy", "--json"], "1 distinct", None),
    ("generate-cloud-in-millimetres", ["generate", "--cloud", "{d}/millimetres.npy"], "metres", None),
    ("generate-ply-header-claims-more", ["generate", "--cloud", "{d}/short.ply", "--json"], "short.ply", None),
    ("generate-ply-count-1e11", ["generate", "--cloud", "{d}/huge.ply", "--json"], "huge.ply", None),
    ("generate-not-a-ply", ["generate", "--cloud", "{d}/not_a.ply", "--json"], "not_a.ply", None),
    ("generate-not-a-pcd", ["generate", "--cloud", "{d}/not_a.pcd", "--json"], "not_a.pcd", None),
    ("generate-unsupported-suffix", ["generate", "--cloud", "{d}/cloud.txt"], "cloud.txt", None),
    ("generate-cloud-is-a-folder", ["generate", "--cloud", "{d}/folder.npy"], "folder.npy", None),
    ("generate-model-missing", ["generate", "--cloud", "{d}/good.npy", "--model", "{d}/no_model"], "no_model", None),
    ("generate-model-is-a-file", ["generate", "--cloud", "{d}/good.npy", "--model", "{d}/a_file"], "a_file", None),
    # trial and objects
    ("trial-unknown-object", ["trial", "--object", "no_such_thing"], "no_such_thing", None),
    ("trial-missing-file", ["trial", "--object", "{d}/missing.obj"], "missing.obj", None),
    ("trial-n-zero", ["trial", "--object", "mug_00", "--n", "0"], "--n", None),
    ("trial-seed-negative", ["trial", "--object", "mug_00", "--n", "1", "--seed", "-1", "--json"], "--seed", None),
    ("trial-time-step-nan", ["trial", "--object", "mug_00", "--time-step", "nan"], "--time-step", None),
    ("trial-time-step-negative", ["trial", "--object", "mug_00", "--time-step", "-0.001"], "--time-step", None),
    ("trial-scale-zero", ["trial", "--object", "{d}/box.obj", "--scale", "0"], "--scale", None),
    ("trial-scale-on-a-library-object", ["trial", "--object", "mug_00", "--scale", "0.5"], "scale", None),
    ("trial-empty-mesh", ["trial", "--object", "{d}/empty.obj"], "empty.obj", None),
    ("trial-millimetre-mesh", ["trial", "--object", "{d}/millimetres.obj", "--json"], "--scale 0.001", None),
    ("trial-broken-sdf", ["trial", "--object", "{d}/broken.sdf"], "broken.sdf", None),
    ("trial-urdf-non-number", ["trial", "--object", "{d}/non_number.urdf"], "non_number.urdf", None),
    ("objects-unknown-split", ["objects", "--split", "val"], "--split", None),
    ("objects-unknown-object", ["objects", "--object", "nope"], "nope", None),
    ("objects-scale-without-a-file", ["objects", "--scale", "0.001"], "--scale", None),
    # evaluate: checked before any trial runs
    ("evaluate-report-is-a-file", ["evaluate", "--objects", "mug_00", "--methods", "heuristic", "--trials", "1",
                                   "--report", "{d}/a_file"], "--report", "{d}/a_file"),
    ("evaluate-report-under-a-file", ["evaluate", "--objects", "mug_00", "--methods", "heuristic", "--trials", "1",
                                      "--report", "{d}/a_file/report"], "--report", "{d}/a_file"),
    ("evaluate-metrics-split-unknown", ["evaluate", "--objects", "mug_00", "--methods", "heuristic", "--trials", "1",
                                        "--metrics", "--data", "{d}/data", "--metrics-split", "nosuch", "--report",
                                        "{d}/metrics_report"], "nosuch", "{d}/metrics_report"),
    ("evaluate-trials-zero", ["evaluate", "--objects", "mug_00", "--methods", "heuristic", "--trials", "0"], "--trials", None),
    ("evaluate-unknown-task", ["evaluate", "--tasks", "juggle"], "juggle", None),
    ("evaluate-tasks-by-ffhnet", ["evaluate", "--tasks", "--methods", "ffhnet"], "ffhnet", None),
    ("evaluate-tasks-with-a-protocol-option", ["evaluate", "--tasks", "--press-depth", "0.01", "--batch", "50"],
     "--batch, --press-depth", None),
    ("evaluate-stop-after-without-report", ["evaluate", "--methods", "heuristic", "--stop-after", "5"], "--report", None),
    ("evaluate-fresh-without-report", ["evaluate", "--methods", "heuristic", "--fresh"], "--fresh", None),
    ("evaluate-batch-zero", ["evaluate", "--methods", "heuristic", "--batch", "0"], "--batch", None),
    ("evaluate-seeds-negative", ["evaluate", "--methods", "heuristic", "--seeds", "0", "-1", "--json"], "--seeds", None),
    ("evaluate-workers-zero", ["evaluate", "--methods", "heuristic", "--workers", "0"], "--workers", None),
    ("evaluate-approach-distance-nan", ["evaluate", "--methods", "heuristic", "--approach-distance", "nan"],
     "--approach-distance", None),
    ("evaluate-unknown-method", ["evaluate", "--objects", "mug_00", "--methods", "magic"], "magic", None),
    ("evaluate-unknown-object", ["evaluate", "--objects", "nope", "--methods", "heuristic"], "nope", None),
    ("evaluate-unknown-device", ["evaluate", "--methods", "heuristic", "--device", "gpu"], "--device", None),
    # train: the output is checked before training, an earlier run is not overwritten
    ("train-out-has-a-run", ["train", "evaluator", "--data", "{d}/data", "--out", "{d}/earlier_run", "--epochs", "1",
                             "--no-progress"], "--out", "{d}/earlier_run"),
    ("train-out-is-a-file", ["train", "evaluator", "--data", "{d}/data", "--out", "{d}/a_file", "--no-progress"],
     "--out", "{d}/a_file"),
    ("train-resume-and-force", ["train", "evaluator", "--data", "{d}/data", "--out", "{d}/earlier_run", "--resume",
                                "--force"], "--force", "{d}/earlier_run"),
    ("train-data-missing", ["train", "evaluator", "--data", "{d}/no_data", "--out", "{d}/new_run"], "no_data", "{d}/new_run"),
    ("train-unknown-split", ["train", "evaluator", "--data", "{d}/data", "--out", "{d}/new_run", "--split", "nosuch"],
     "nosuch", "{d}/new_run"),
    ("train-epochs-zero", ["train", "evaluator", "--data", "{d}/data", "--out", "{d}/new_run", "--epochs", "0"],
     "--epochs", "{d}/new_run"),
    ("train-lr-nan", ["train", "gan", "--data", "{d}/data", "--out", "{d}/new_run", "--lr", "nan"], "--lr", "{d}/new_run"),
    ("train-lr-negative", ["train", "gan", "--data", "{d}/data", "--out", "{d}/new_run", "--lr", "-1"], "--lr", "{d}/new_run"),
    ("train-batch-size-one", ["train", "vae", "--data", "{d}/data", "--out", "{d}/new_run", "--batch-size", "1"],
     "--batch-size", "{d}/new_run"),
    ("train-seed-negative", ["train", "gan", "--data", "{d}/data", "--out", "{d}/new_run", "--seed", "-1"], "--seed",
     "{d}/new_run"),
    ("train-approach-negatives-above-one", ["train", "evaluator", "--data", "{d}/data", "--out", "{d}/new_run",
                                            "--approach-negatives", "1.5"], "--approach-negatives", "{d}/new_run"),
    # bench and metrics
    ("bench-inference-n-zero", ["bench", "inference", "--n", "0"], "--n", None),
    ("bench-inference-repeats-zero", ["bench", "inference", "--repeats", "0"], "--repeats", None),
    ("bench-trials-n-zero", ["bench", "trials", "--n", "0"], "--n", None),
    ("bench-agreement-workers-zero", ["bench", "agreement", "--workers", "0"], "--workers", None),
    ("bench-pipeline-repeats-zero", ["bench", "pipeline", "--repeats", "0"], "--repeats", None),
    ("metrics-data-missing", ["metrics", "--data", "{d}/no_data", "--model", "{p}"], "no_data", None),
    ("metrics-model-missing", ["metrics", "--data", "{d}/data", "--model", "{d}/no_model"], "no_model", None),
    ("metrics-n-zero", ["metrics", "--data", "{d}/data", "--model", "{d}/no_model", "--n", "0"], "--n", None),
    ("metrics-items-zero", ["metrics", "--data", "{d}/data", "--model", "{d}/no_model", "--items", "0"], "--items", None),
    ("metrics-cuda-missing", ["metrics", "--data", "{d}/data", "--model", "{d}/no_model", "--device", "cuda:7"],
     "--device", None),
    # run: scenario files and overrides (checked before the station is built)
    ("run-empty-file-name", ["run", ""], "file name is empty", None),
    ("run-missing-file", ["run", "{d}/missing.yaml"], "missing.yaml", None),
    ("run-top-level-typo", ["run", "{d}/top_level_typo.yaml"], "random_sed", None),
    ("run-named-scenario-typo", ["run", "{d}/named_typo.yaml"], "random_sed", None),
    ("run-seed-not-a-number", ["run", "{d}/seed_abc.yaml"], "random_seed", None),
    ("run-objects-not-a-list", ["run", "{d}/objects_5.yaml"], "objects", None),
    ("run-not-yaml", ["run", "{d}/not_yaml.yaml"], "not_yaml.yaml", None),
    ("run-plant-enum", ["run", "{d}/plant_enum.yaml"], "plant_config", None),
    ("run-plant-negative-time-step", ["run", "{d}/plant_negative_dt.yaml"], "plant_config.time_step", None),
    ("run-simulator-enum", ["run", "{d}/simulator_enum.yaml"], "simulator_config", None),
    ("run-duration-nan", ["run", "{d}/duration_nan.yaml"], "simulation_duration", None),
    ("run-camera-zero-width", ["run", "{d}/camera_zero_width.yaml"], "cameras.camera0", None),
    ("run-camera-name-differs-from-key", ["run", "{d}/camera_renamed.yaml"], "cameras.camera0.name", None),
    ("run-python-tag-not-executed", ["run", "{d}/python_tag.yaml"], "python_tag.yaml", None),
    ("run-threshold-above-one", ["run", "{d}/threshold.yaml"], "grasping.evaluator.threshold", None),
    ("run-seed-negative", ["run", "--scenario_text", "{random_seed: -1}"], "random_seed", None),
    ("run-override-not-yaml", ["run", "--scenario_text", "{random_seed: [}"], "--scenario_text", None),
    ("run-override-wrong-type", ["run", "--scenario_text", "{grasping: {num_samples: 1.5}}"], "grasping.num_samples", None),
    ("run-unknown-scenario-name", ["run", "--scenario_name", "Nope"], "Nope", None),
    ("run-device-unknown", ["run", "--scenario_text", "{grasping: {device: banana}}"], "grasping.device", None),
    ("run-publish-period-negative", ["run", "--scenario_text", "{visualization: {publish_period: -1}}"],
     "visualization.publish_period", None),
    ("run-plant-stiction-negative", ["run", "--scenario_text", "{plant_config: {stiction_tolerance: -1}}"],
     "plant_config.stiction_tolerance", None),
    ("run-plant-near-rigid-negative", ["run", "--scenario_text", "{plant_config: {sap_near_rigid_threshold: -1}}"],
     "plant_config.sap_near_rigid_threshold", None),
    ("run-simulator-realtime-negative", ["run", "--scenario_text", "{simulator_config: {target_realtime_rate: -1}}"],
     "simulator_config.target_realtime_rate", None),
    ("run-translation-of-two-numbers", ["run", "--scenario_text", "{objects: [{name: mug_00, pose: {translation: [1, 2]}}]}"],
     "objects[0].pose.translation", None),
    ("run-rpy-of-one-number", ["run", "--scenario_text", "{cameras: {camera0: {X_PB: {rotation: !Rpy {deg: [1]}}}}}"],
     "cameras.camera0.X_PB.rotation.deg", None),
    ("run-object-name-not-a-string", ["run", "--scenario_text", "{objects: [{name: 3}]}"], "objects[0].name", None),
    ("run-optional-string-not-a-string", ["run", "--scenario_text", "{objects: [{name: mug_00, model_name: [1]}]}"],
     "objects[0].model_name", None),
    ("run-iiwa-control-mode", ["run", "--scenario_text", "{model_drivers: {iiwa14: !IiwaDriver {control_mode: fly}}}"],
     "model_drivers.iiwa14.control_mode", None),
    ("run-millimetre-object", ["run", "--scenario_text", "{objects: [{name: '{d}/millimetres.obj'}]}"], "--scale", None),
    ("run-html-is-a-directory", ["run", "--html", "{d}/folder.npy"], "--html", "{d}/folder.npy"),
    ("run-html-under-a-file", ["run", "--html", "{d}/a_file/run.html"], "--html", "{d}/a_file"),
    # datagen: checked before plan.json (or anything else) is written
    ("datagen-seed-negative", ["datagen", "--out", "{d}/datagen_run", "--objects", "mug_00", "--seed", "-1"], "--seed",
     "{d}/datagen_run"),
    ("datagen-seed-above-32-bits", ["datagen", "--out", "{d}/datagen_run", "--objects", "mug_00", "--seed",
                                    str(2**32)], "--seed", "{d}/datagen_run"),
    ("datagen-workers-zero", ["datagen", "--out", "{d}/datagen_run", "--objects", "mug_00", "--workers", "0", "--json"],
     "--workers", "{d}/datagen_run"),
    ("datagen-image-size-zero", ["datagen", "--out", "{d}/datagen_run", "--objects", "mug_00", "--image-size", "0", "0"],
     "--image-size", "{d}/datagen_run"),
    ("datagen-grasps-per-object-zero", ["datagen", "--out", "{d}/datagen_run", "--grasps-per-object", "0"],
     "--grasps-per-object", "{d}/datagen_run"),
    ("datagen-views-per-object-zero", ["datagen", "--out", "{d}/datagen_run", "--views-per-object", "0"],
     "--views-per-object", "{d}/datagen_run"),
    ("datagen-poses-per-object-zero", ["datagen", "--out", "{d}/datagen_run", "--poses-per-object", "0"],
     "--poses-per-object", "{d}/datagen_run"),
    ("datagen-grasps-per-shard-negative", ["datagen", "--out", "{d}/datagen_run", "--grasps-per-shard", "-5"],
     "--grasps-per-shard", "{d}/datagen_run"),
    ("datagen-out-is-a-file", ["datagen", "--out", "{d}/a_file", "--objects", "mug_00"], "--out", "{d}/a_file"),
    ("no-such-command", ["frobnicate"], "frobnicate", None),
]


def _argv(case, d: Path) -> list[str]:
    from dexdrake.paths import pretrained_dir

    return [part.replace("{d}", str(d)).replace("{p}", str(pretrained_dir())) for part in case[1]]


def _snapshot(path: Path | None):
    if path is None or not path.exists():
        return None
    if path.is_file():
        return ("file", path.read_bytes())
    return ("dir", sorted((str(p.relative_to(path)), p.stat().st_size, p.stat().st_mtime_ns) for p in path.rglob("*")))


def _check(case, d: Path, code: int, out: str, err: str) -> None:
    name, _, names, _ = case
    assert "Traceback" not in err + out, f"{name}: a traceback\n{err}"
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, f"{name}: exit status {code}\nstderr: {err}\nstdout: {out[:500]}"
    assert len(lines) == 1, f"{name}: expected one line on stderr, got {len(lines)}:\n{err}"
    assert lines[0].startswith("dexdrake") and "error:" in lines[0], lines[0]
    assert names.replace("{d}", str(d)) in lines[0], f"{name}: the error does not name {names!r}: {lines[0]}"
    if out.strip():
        json.loads(out)


@pytest.mark.parametrize("case", CASES, ids=[case[0] for case in CASES])
def test_bad_input_in_process(case, files, capfd):
    output = None if case[3] is None else Path(case[3].replace("{d}", str(files)))
    before = _snapshot(output)
    try:
        code = main(_argv(case, files))
    except SystemExit as exit_:  # argparse
        code = exit_.code
    captured = capfd.readouterr()
    _check(case, files, code, captured.out, captured.err)
    assert _snapshot(output) == before, f"{case[0]}: {output} was changed"


def _run_subprocess(argv: list[str]) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "dexdrake", *argv], capture_output=True, text=True, timeout=300, env=env)


def _run_as_subprocesses(cases, files) -> None:
    outputs = {case[0]: None if case[3] is None else Path(case[3].replace("{d}", str(files))) for case in cases}
    before = {name: _snapshot(path) for name, path in outputs.items()}
    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        completed = list(pool.map(lambda case: _run_subprocess(_argv(case, files)), cases))
    failures = []
    for case, result in zip(cases, completed):
        try:
            _check(case, files, result.returncode, result.stdout, result.stderr)
            assert _snapshot(outputs[case[0]]) == before[case[0]], f"{case[0]}: {outputs[case[0]]} was changed"
        except (AssertionError, json.JSONDecodeError) as error:
            failures.append(str(error))
    assert not failures, "\n\n".join(failures)


def test_bad_input_as_subprocesses(files):
    """The SUBPROCESS cases as real processes (two at a time): exit status, stderr and stdout as a user sees them."""
    cases = [case for case in CASES if case[0] in SUBPROCESS]
    assert len(cases) == len(SUBPROCESS) >= 20
    _run_as_subprocesses(cases, files)


@pytest.mark.slow
def test_every_bad_input_as_a_subprocess(files):
    _run_as_subprocesses([case for case in CASES if case[0] not in SUBPROCESS], files)


def test_there_are_enough_kinds():
    assert len(CASES) >= 80 and len({case[0] for case in CASES}) == len(CASES)


# --- what bad input must not break: good inputs next to the bad ones ----------------------------------


def test_drake_style_sdf_without_the_namespace_declaration_loads(files, capsys):
    assert main(["objects", "--object", str(files / "drake_style.sdf"), "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["objects"]
    assert row["size"] == pytest.approx([0.05, 0.05, 0.08]) and row["mass"] == pytest.approx(0.2)


def test_drake_style_urdf_without_the_namespace_declaration_loads(tmp_path):
    from dexdrake.objects import get_object

    path = tmp_path / "block.urdf"
    path.write_text('<?xml version="1.0"?>\n<robot name="block"><link name="block">'
                    '<collision name="body"><geometry><box size="0.04 0.05 0.06"/></geometry>'
                    '<drake:proximity_properties><drake:mu_static value="0.9"/></drake:proximity_properties>'
                    '</collision></link></robot>\n')
    assert get_object(str(path)).size == pytest.approx([0.04, 0.05, 0.06])


def test_scale_makes_a_millimetre_mesh_usable(files, capsys):
    assert main(["objects", "--object", str(files / "millimetres.obj"), "--scale", "0.001", "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["objects"]
    assert row["size"] == pytest.approx([0.06, 0.06, 0.06])


def test_cloud_files_read_what_they_hold(tmp_path):
    """PLY (ascii / binary) and PCD (ascii / binary / compressed) give the same points as the .npy."""
    import open3d as o3d

    from dexdrake.cloud_io import load_cloud, save_ply

    points = np.random.default_rng(3).normal(scale=0.03, size=(500, 3))
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(points)
    for name, options in (("ascii.ply", {"write_ascii": True}), ("binary.ply", {}), ("ascii.pcd", {"write_ascii": True}),
                          ("binary.pcd", {}), ("compressed.pcd", {"compressed": True})):
        assert o3d.io.write_point_cloud(str(tmp_path / name), cloud, **options)
        assert np.allclose(load_cloud(tmp_path / name), points, atol=1e-6), name
    assert np.allclose(load_cloud(save_ply(tmp_path / "ours.ply", points)), points, atol=1e-6)
    np.save(tmp_path / "xyzrgb.npy", np.hstack([points, np.ones((500, 3))]))
    assert np.array_equal(load_cloud(tmp_path / "xyzrgb.npy"), points)


def test_a_truncated_binary_ply_is_refused(tmp_path):
    from dexdrake.cloud_io import load_cloud, save_ply
    from dexdrake.errors import DexdrakeError

    path = save_ply(tmp_path / "cloud.ply", np.zeros((100, 3)))
    path.write_bytes(path.read_bytes()[:-12 * 40])
    with pytest.raises(DexdrakeError, match="claims 100 vertices but the file holds 60"):
        load_cloud(path)


def test_pcd_files_that_hold_fewer_points_than_their_header_are_refused(tmp_path):
    from dexdrake.cloud_io import load_cloud
    from dexdrake.errors import DexdrakeError

    header = "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 100\nHEIGHT 1\nPOINTS 100\n"
    (tmp_path / "ascii.pcd").write_text(header + "DATA ascii\n" + "0.01 0.02 0.03\n" * 40)
    (tmp_path / "binary.pcd").write_bytes((header + "DATA binary\n").encode() + np.zeros((40, 3), "<f4").tobytes())
    for name in ("ascii.pcd", "binary.pcd"):
        with pytest.raises(DexdrakeError, match="claims 100 points but the file holds 40"):
            load_cloud(tmp_path / name)


def test_generate_json_stays_valid_with_a_warning(files, capfd):
    """A sparse cloud warns (one line on stderr) and still gives valid JSON on stdout."""
    sparse = files / "sparse.npy"
    np.save(sparse, np.load(files / "good.npy")[:100])
    assert main(["generate", "--cloud", str(sparse), "--n", "5", "--json"]) == 0
    captured = capfd.readouterr()
    assert len(json.loads(captured.out)["grasps"]) == 5
    warnings = [line for line in captured.err.splitlines() if line.strip()]
    assert warnings and all(line.startswith("dexdrake generate: warning:") for line in warnings)


def test_train_force_overwrites_an_earlier_run(files, capsys):
    out = files / "forced_run"
    out.mkdir()
    (out / "metrics.csv").write_text("old\n")
    code = main(["train", "evaluator", "--data", str(files / "data"), "--out", str(out), "--epochs", "1",
                 "--batch-size", "4", "--hidden-width", "8", "--block-width", "16", "--no-progress", "--force", "--json"])
    assert code == 0 and json.loads(capsys.readouterr().out)["epochs_completed"] == 1
    assert (out / "evaluator" / "weights.pt").is_file() and (out / "metrics.csv").read_text() != "old\n"


def test_a_checkpoint_with_nan_weights_is_refused(tmp_path):
    import torch

    from dexdrake.errors import DexdrakeError
    from dexdrake.learning import checkpoints
    from dexdrake.learning.networks import DexEvaluator, EvaluatorConfig

    network = DexEvaluator(EvaluatorConfig(bps_dim=16, hidden_width=8, block_width=16))
    with torch.no_grad():
        next(network.parameters()).fill_(float("nan"))
    checkpoints.save(tmp_path / "evaluator", network)
    with pytest.raises(DexdrakeError, match="NaN or inf"):
        checkpoints.load(tmp_path / "evaluator", "evaluator")


def test_datagen_removes_the_temporary_files_of_an_interrupted_run(tmp_path, capfd):
    """A dead process's ``.<name>.<pid>.tmp`` files go at the start of a run; a running process's stay."""
    from dexdrake.learning.dataset import VIEW_CACHE_DIR

    (tmp_path / VIEW_CACHE_DIR).mkdir()
    dead = 2**22 + 17  # above Linux's pid_max: no process has it
    stale = [tmp_path / f".plan.json.{dead}.tmp", tmp_path / f".mug_00_p0_b0.h5.{dead}.tmp",
             tmp_path / VIEW_CACHE_DIR / f".mug_00_p0_b0.npz.{dead}.tmp"]
    live = tmp_path / f".summary.json.{os.getpid()}.tmp"
    kept = [live, tmp_path / "notes.tmp", tmp_path / ".notes.tmp"]
    for path in stale + kept:
        path.write_text("x")
    assert main(["datagen", "--out", str(tmp_path), "--render-views", "--json"]) == 0
    captured = capfd.readouterr()
    assert json.loads(captured.out)["rendered_shards"] == 0
    assert "removed 3 temporary files" in captured.err
    assert not any(path.exists() for path in stale) and all(path.exists() for path in kept)


def test_every_command_module_is_registered():
    """A command whose module is missing is an import error, not a command that vanishes from --help."""
    from dexdrake.cli.main import COMMAND_MODULES, build_parser

    parser = build_parser()
    subcommands = next(action for action in parser._actions if action.dest == "command")
    assert len(subcommands.choices) == len(COMMAND_MODULES)  # one command per module, none skipped


def test_json_stdout_holds_only_the_json_when_a_c_library_prints():
    """With --json, what C/C++ code prints to file descriptor 1 (Open3D's warnings) goes to stderr."""
    script = (
        "import ctypes, sys\n"
        "from dexdrake.cli import main, objects\n"
        "original = objects.run\n"
        "def run(args):\n"
        "    ctypes.CDLL(None).printf(b'noise from C\\n')\n"
        "    return original(args)\n"
        "objects.run = run\n"
        "sys.exit(main.main(['objects', '--split', 'test', '--json']))\n"
    )
    completed = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert completed.returncode == 0, completed.stderr
    assert len(json.loads(completed.stdout)["objects"]) > 0
    assert "noise from C" in completed.stderr


@pytest.mark.parametrize("signal_name", ["SIGTERM", "SIGINT"])
def test_sigterm_and_sigint_stop_a_command_through_its_cleanup(signal_name, monkeypatch, capsys):
    """Both signals end a command as an interrupt where it is, so its `finally` blocks run; SIGINT even where
    the process inherited it ignored (`nohup ... &` from a script), and the previous handlers come back."""
    import signal
    import time

    from dexdrake.cli import objects

    number = getattr(signal, signal_name)
    cleaned_up = []

    def run(args):
        try:
            os.kill(os.getpid(), number)
            time.sleep(30)  # the handler raises long before this ends
            return 0
        finally:
            cleaned_up.append(True)

    monkeypatch.setattr(objects, "run", run)
    previous = signal.signal(number, signal.SIG_IGN)
    try:
        assert main(["objects"]) == 128 + number
        assert signal.getsignal(number) == signal.SIG_IGN
    finally:
        signal.signal(number, previous)
    assert cleaned_up
    expected = "terminated (SIGTERM)" if signal_name == "SIGTERM" else "interrupted"
    assert capsys.readouterr().err.strip() == f"dexdrake objects: {expected}"
