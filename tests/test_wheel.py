"""The built wheel ships the models and scenarios, and works from a fresh environment.

Builds the wheel from a copy of the source tree (so the checkout gets no build/ folder), installs it
with ``--no-deps`` into a new virtual environment that sees the development environment's packages
(drake, numpy, ...) through a ``.pth`` file, then runs Python there from a folder outside the checkout.
Offline: no build isolation, no index.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import textwrap
import venv
from pathlib import Path

import dexdrake

REPO_ROOT = Path(dexdrake.__file__).resolve().parent.parent
# What setuptools needs to build the wheel (pyproject's package-dir and readme).
SOURCE_ENTRIES = ("pyproject.toml", "README.md", "LICENSE", "dexdrake", "models", "scenarios", "systems")

CHECK_SCRIPT = textwrap.dedent(
    """
    import json, sys
    from pathlib import Path
    import dexdrake
    from dexdrake import paths
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    paths.register_package(parser)
    (iiwa,) = parser.AddModels(url="package://dexdrake/iiwa14.sdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", iiwa))
    plant.Finalize()
    print(json.dumps({
        "prefix": sys.prefix,
        "dexdrake_file": dexdrake.__file__,
        "sdf_dir": str(paths.sdf_dir()),
        "scenarios_dir": str(paths.scenarios_dir()),
        "package_xml": (paths.sdf_dir() / "package.xml").is_file(),
        "model_files": sorted(str(p.relative_to(paths.models_dir())) for p in paths.models_dir().rglob("*")
                              if p.is_file() and "__pycache__" not in p.parts),
        "scenario_files": sorted(p.name for p in paths.scenarios_dir().glob("*.yaml")),
        "directives": (paths.sdf_dir() / "iiwa14_robotiq.dmd.yaml").is_file(),
        "scenarios_is_dir": paths.scenarios_dir().is_dir(),
        "pretrained_files": sorted(str(p.relative_to(paths.pretrained_dir())) for p in paths.pretrained_dir().rglob("*")
                                   if p.is_file()),
        "num_positions": plant.num_positions(iiwa),
        "num_actuators": plant.num_actuators(),
    }))
    """
)


def _copy_source(destination: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build", "dist")
    for name in SOURCE_ENTRIES:
        source = REPO_ROOT / name
        if source.is_dir():
            shutil.copytree(source, destination / name, ignore=ignore)
        elif source.is_file():
            shutil.copy2(source, destination / name)


def _run(command, cwd, env=None, timeout=240):
    result = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, f"{command} failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return result


def test_installed_wheel_ships_models_and_parses_the_arm(tmp_path):
    source = tmp_path / "source"
    source.mkdir()
    _copy_source(source)
    wheel_dir = tmp_path / "wheels"
    _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
         "--wheel-dir", str(wheel_dir), str(source)],
        cwd=tmp_path,
    )
    (wheel,) = wheel_dir.glob("dexdrake-*.whl")

    # A fresh environment; the development environment's site-packages are appended to its sys.path
    # by a .pth file (only its plain paths: the editable dexdrake finder there is not activated).
    env_dir = tmp_path / "env"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    env_python = env_dir / "bin" / "python"
    env_purelib = Path(
        _run([str(env_python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], cwd=tmp_path)
        .stdout.strip()
    )
    dev_purelib = Path(sysconfig.get_path("purelib"))
    (env_purelib / "dev_site_packages.pth").write_text(f"{dev_purelib}\n")

    clean_env = {key: value for key, value in os.environ.items() if key not in ("PYTHONPATH", "PYTHONHOME")}
    clean_env["PIP_NO_INDEX"] = "1"
    _run(
        [str(env_python), "-m", "pip", "install", "--no-deps", "--no-index", "--ignore-installed",
         "--disable-pip-version-check", str(wheel)],
        cwd=tmp_path,
        env=clean_env,
    )

    run_dir = tmp_path / "elsewhere"
    run_dir.mkdir()
    result = _run([str(env_python), "-c", CHECK_SCRIPT], cwd=run_dir, env=clean_env)
    report = json.loads(result.stdout.strip().splitlines()[-1])

    env_root = env_dir.resolve()
    for key in ("dexdrake_file", "sdf_dir", "scenarios_dir"):
        assert Path(report[key]).resolve().is_relative_to(env_root), (key, report[key])
    assert Path(report["prefix"]).resolve() == env_root
    assert report["package_xml"]
    shipped = set(report["model_files"])
    assert {"sdf/iiwa14.sdf", "sdf/table.sdf", "sdf/iiwa14_robotiq.dmd.yaml"} <= shipped, shipped
    # Every model file of the checkout is in the wheel (a file type missing from pyproject's
    # package-data would be silently left out).
    expected = {
        str(path.relative_to(REPO_ROOT / "models"))
        for path in (REPO_ROOT / "models").rglob("*")
        if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc"
    }
    assert expected <= shipped, f"not shipped: {sorted(expected - shipped)}"
    expected_scenarios = {path.name for path in (REPO_ROOT / "scenarios").glob("*.yaml")}
    assert expected_scenarios <= set(report["scenario_files"]), sorted(expected_scenarios)
    assert report["directives"]
    assert report["scenarios_is_dir"]
    # The shipped model travels with the package (default model loading needs no checkout).
    expected_pretrained = {str(path.relative_to(REPO_ROOT / "dexdrake/learning/pretrained"))
                           for path in (REPO_ROOT / "dexdrake/learning/pretrained").rglob("*") if path.is_file()}
    assert expected_pretrained <= set(report["pretrained_files"]), sorted(expected_pretrained - set(report["pretrained_files"]))
    assert report["num_positions"] == 7
    assert report["num_actuators"] == 7
