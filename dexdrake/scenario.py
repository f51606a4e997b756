"""The scenario: one dataclass that says everything a run needs, loaded from YAML in layers.

A scenario file holds either one scenario (its top-level keys are `Scenario` fields) or several named
ones (Drake hardware_sim style: each top-level key is a scenario name). `LoadScenario` reads, in order,
the defaults of this module, the file's scenario (``scenario_name``, or the file's first), and then
``scenario_text`` (YAML overrides, e.g. ``"{random_seed: 3}"``). Unknown keys, bad ``!Tags``,
missing model files and object names outside the library are a `DexdrakeError` with one line that
names the key, tag, file or object.

Poses are Drake ``schema.Transform`` values (metres, ``!Rpy {deg: [...]}`` rotations) and may be
random (``!UniformVector``); they are sampled with ``random_seed``.
"""


import dataclasses as dc
import difflib
import re
import types
import typing
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.schema import Rotation, Transform
from pydrake.common.yaml import yaml_load_typed
from pydrake.lcm import DrakeLcmParams
from pydrake.manipulation import IiwaDriver, ParseIiwaControlMode
from pydrake.multibody.parsing import (
    AddDirectives,
    AddModel,
    AddWeld,
    ModelDirective,
)
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource
from pydrake.systems.sensors import CameraConfig
from pydrake.visualization import VisualizationConfig

from dexdrake.affordance.config import AffordanceConfig  # grasping.affordance: task + backends (its module documents them)
from dexdrake.datagen.lift_trial import LiftTrialConfig
from dexdrake.errors import DexdrakeError
from dexdrake.objects import get_object
from dexdrake.perception import PerceptionConfig
from dexdrake.planning import PlannerOptions
from dexdrake.scene_check import SceneCheckConfig
from dexdrake.paths import PACKAGE_NAME, resolve_package_uri, scenarios_dir
from dexdrake.systems.robotiq_3f_driver import Robotiq3FDriver

# The scenario `dexdrake run` uses with no argument.
DEFAULT_SCENARIO_FILE = "default.yaml"
DEFAULT_SCENARIO_NAME = "Default"

# Model instance names of the standard models (kept equal to dexdrake.arm / dexdrake.hand).
IIWA_MODEL_NAME = "iiwa14"
HAND_MODEL_NAME = "robotiq_3f"
TABLE_MODEL_NAME = "table"
# The frame object poses are given in by default: the table's top surface, z up.
TABLE_TOP_FRAME = "table::table_top"


# ----------------------------------------------------------------------------------------------------
# The grasp pipeline settings.


@dc.dataclass
class DexGan:
    """The DexGANGrasp generator (a trained cGAN generator checkpoint)."""

    # Checkpoint folder (config.yaml + weights.pt): a path, package://dexdrake/... or pretrained://NAME
    # (the shipped model, dexdrake/learning/pretrained/NAME; the default).
    checkpoint: str = "pretrained://generator"


@dc.dataclass
class FFHNet:
    """The FFHNet baseline (a trained cVAE checkpoint; the decoder samples grasps)."""

    # Checkpoint folder (config.yaml + weights.pt): a path, package://dexdrake/... or pretrained://NAME
    # (the shipped FFHNet decoder by default).
    checkpoint: str = "pretrained://ffhnet"


@dc.dataclass
class Heuristic:
    """The heuristic surface-normal sampler on the observed cloud (no learned model)."""


@dc.dataclass
class RankerConfig:
    """How the GraspRanker scores candidates: the learned evaluator (a DexEvaluator checkpoint; its
    architecture is `dexdrake.learning.networks.EvaluatorConfig`, stored beside the weights) or, without
    one, a geometric score."""

    # Checkpoint folder of the DexEvaluator (a path, package://dexdrake/... or pretrained://evaluator
    # for the shipped one); null ranks by a geometric score instead (systems/grasp_ranker.py), with that
    # score's own threshold (`threshold` below is then not used).
    checkpoint: typing.Optional[str] = None
    # With a checkpoint: candidates scoring below this success probability (0-1) are dropped.
    threshold: float = 0.5



@dc.dataclass
class GraspingConfig:
    """The perception -> generation -> ranking -> planning -> execution pipeline."""

    # The grasp generator: !DexGan {checkpoint}, !FFHNet {checkpoint} or !Heuristic {}.
    generator: typing.Union[Heuristic, DexGan, FFHNet] = dc.field(default_factory=Heuristic)
    # Number of grasp candidates generated per object cloud.
    num_samples: int = 400
    # The evaluator that scores and thresholds the candidates.
    evaluator: RankerConfig = dc.field(default_factory=RankerConfig)
    # Task-oriented filtering of the candidates.
    affordance: AffordanceConfig = dc.field(default_factory=AffordanceConfig)
    # The approach planner: inverse kinematics for the pre-grasp, grasp and lift poses, and the
    # trajectory (dexdrake.planning.PlannerOptions; every field is commented there).
    ik: PlannerOptions = dc.field(default_factory=PlannerOptions)
    # The name of the camera (a key of Scenario.cameras) the perception reads.
    camera: str = "camera0"
    # Segmentation of the target's cloud from that camera's depth image (workspace box, table RANSAC, ...).
    perception: PerceptionConfig = dc.field(default_factory=PerceptionConfig)
    # The scene-consistency check before ranking: drop candidates whose hand meets the table, the
    # observed cloud or occluded space along the approach (dexdrake.scene_check; enabled: false = off).
    scene_check: SceneCheckConfig = dc.field(default_factory=SceneCheckConfig)
    # Torch device for the networks ("cpu", "cuda", "cuda:1", ...).
    device: str = "cpu"
    # Success: the target rose at least this high (m) above its resting pose and stayed in the hand
    # (default: the lift trial's rule, dexdrake.datagen.lift_trial.LiftTrialConfig.min_rise).
    lift_success_height: float = LiftTrialConfig.min_rise


# ----------------------------------------------------------------------------------------------------
# Hardware (MakeStation(..., hardware=True), `dexdrake run --hardware`, `dexdrake sim-hardware`).

# Drake's default LCM URL, written out: ttl=0 keeps every message on this machine.
DEFAULT_LCM_URL = "udpm://239.255.76.67:7667?ttl=0"


def _default_lcm_buses() -> dict[str, DrakeLcmParams]:
    return {"default": DrakeLcmParams(lcm_url=DEFAULT_LCM_URL)}


@dc.dataclass
class HardwareConfig:
    """How the hardware interface talks to the robot; ignored in simulation."""

    # Seconds to wait for the first IIWA_STATUS, camera images and hand status before giving up.
    connect_timeout: float = 10.0
    # A run stops when no new IIWA_STATUS came for more than this many status periods (the
    # IiwaDriver's lcm_status_period, 5 ms on the robot).
    iiwa_status_timeout_periods: float = 3.0
    # Cameras fed from a recorded replay directory (dexdrake.hardware.camera_replay) instead of LCM:
    # camera name -> directory (relative to the scenario file). The others subscribe to
    # DRAKE_RGBD_CAMERA_IMAGES_<name> (lcmt_image_array) on their CameraConfig.lcm_bus.
    camera_replay: dict[str, str] = dc.field(default_factory=dict)
    # Wall-clock seconds a hardware run may take after planning before it stops anyway.
    max_execution_time: float = 60.0


# ----------------------------------------------------------------------------------------------------
# Objects.


def _table_top_pose() -> Transform:
    return Transform(base_frame=TABLE_TOP_FRAME)


@dc.dataclass
class SceneObject:
    """One object on the table: from the library or a file, at a pose."""

    # Library name (see `dexdrake objects`) or a mesh / URDF / SDF file (relative to the scenario file).
    name: str = "tomato_soup_can"
    # Model instance name in the plant; null uses the object's name (made unique with a suffix).
    model_name: typing.Optional[str] = None
    # Pose X_BO of the object frame O in `pose.base_frame` (default the table top, z up), metres.
    pose: Transform = dc.field(default_factory=_table_top_pose)
    # Index into the object's stable_poses() it rests in, placed under `pose` (then pose should only
    # shift x, y and turn about z); null uses `pose` as the full X_BO.
    resting_pose: typing.Optional[int] = 0
    # True for the object the grasp pipeline picks; with one object it is the target by default.
    target: bool = False


# ----------------------------------------------------------------------------------------------------
# The scenario.


def _default_directives() -> list[ModelDirective]:
    """The iiwa with the hand on its flange, and the table in front of it (top at world z = 0)."""
    return [
        ModelDirective(add_directives=AddDirectives(file=f"package://{PACKAGE_NAME}/iiwa14_robotiq.dmd.yaml")),
        ModelDirective(add_model=AddModel(name=TABLE_MODEL_NAME, file=f"package://{PACKAGE_NAME}/table.sdf")),
        ModelDirective(
            add_weld=AddWeld(
                parent="world",
                child=TABLE_TOP_FRAME,
                X_PC=Transform(translation=[0.55, 0.0, 0.0]),
            )
        ),
    ]


# The arm's start (rad): the hand 0.53 m above the table top, 0.33 m in front of the base, pointing
# mostly down, clear of the table, the objects and the default camera's view of the table centre.
READY_POSITIONS = (0.0, -0.3, 0.0, -2.0, 0.0, 1.0, 0.0)


def _default_initial_positions() -> dict[str, dict[str, list[float]]]:
    return {IIWA_MODEL_NAME: {f"iiwa_joint_{i + 1}": [value] for i, value in enumerate(READY_POSITIONS)}}


def _default_objects() -> list[SceneObject]:
    # A soup can resting upright 0.5 m in front of the arm (table-top x = -0.05 m).
    return [SceneObject(name="tomato_soup_can", pose=Transform(base_frame=TABLE_TOP_FRAME, translation=[-0.05, 0.0, 0.0]), target=True)]


def _default_plant_config() -> MultibodyPlantConfig:
    # SAP with point contact: stable with the Robotiq 3F's many small contacts and the fastest
    # combination measured for the lift trials (docs/trials.md).
    return MultibodyPlantConfig(time_step=0.002, discrete_contact_approximation="sap", contact_model="point")


def _default_simulator_config() -> SimulatorConfig:
    return SimulatorConfig()


def _default_drivers() -> dict:
    return {
        IIWA_MODEL_NAME: IiwaDriver(hand_model_name=HAND_MODEL_NAME, control_mode="position_only"),
        HAND_MODEL_NAME: Robotiq3FDriver(),
    }


def _default_cameras() -> dict[str, CameraConfig]:
    # Looks at the table centre from the far side, 0.6 m up (camera C: +z forward, +y down).
    return {
        "camera0": CameraConfig(
            name="camera0",
            width=640,
            height=480,
            focal=CameraConfig.FovDegrees(y=45.0),
            depth=True,
            label=True,
            z_near=0.1,
            z_far=3.0,
            X_PB=Transform(translation=[1.45, 0.0, 0.65], rotation=_rpy_deg([-125.0, 0.0, 90.0])),
        )
    }


def _rpy_deg(deg):
    return Rotation(value=Rotation.Rpy(deg=np.asarray(deg, dtype=float)))


@dc.dataclass
class Scenario:
    """Everything one run needs: models, objects, cameras, drivers, grasp pipeline, visualization."""

    # Seed for every random choice (random poses, grasp sampling, latent z). Same seed, same run.
    random_seed: int = 0
    # Simulated seconds of the whole run; ignored on hardware.
    simulation_duration: float = 10.0
    # Drake's simulator settings (integrator, target real-time rate).
    simulator_config: SimulatorConfig = dc.field(default_factory=_default_simulator_config)
    # Drake's plant settings (time step, contact model, discrete contact approximation).
    plant_config: MultibodyPlantConfig = dc.field(default_factory=_default_plant_config)
    # Model directives: the iiwa, the hand on its flange, the table (and any fixed scenery).
    directives: list[ModelDirective] = dc.field(default_factory=_default_directives)
    # Free objects on the table (procedural library objects or files), each with a pose.
    objects: list[SceneObject] = dc.field(default_factory=_default_objects)
    # Initial joint positions, model instance -> joint -> values (rad); overrides the models' defaults.
    initial_positions: dict[str, dict[str, list[float]]] = dc.field(default_factory=_default_initial_positions)
    # Cameras by name (RgbdSensor from Drake's CameraConfig; depth and label images as configured).
    cameras: dict[str, CameraConfig] = dc.field(default_factory=_default_cameras)
    # Drivers by model instance name: !IiwaDriver (position control) or !Robotiq3FDriver.
    model_drivers: dict[str, typing.Union[Robotiq3FDriver, IiwaDriver]] = dc.field(
        default_factory=_default_drivers
    )
    # The grasp pipeline: generator, sample count, evaluator, affordance, IK options.
    grasping: GraspingConfig = dc.field(default_factory=GraspingConfig)
    # Meshcat visualization settings (used only when a Meshcat is given).
    visualization: VisualizationConfig = dc.field(default_factory=VisualizationConfig)
    # LCM buses by name (Drake's DrakeLcmParams): what IiwaDriver.lcm_bus and CameraConfig.lcm_bus name;
    # hardware and sim-hardware only. Every URL should keep ttl=0 unless the robot is on another machine.
    lcm_buses: dict[str, DrakeLcmParams] = dc.field(default_factory=_default_lcm_buses)
    # The hardware interface's settings (timeouts, replayed cameras); hardware only.
    hardware: HardwareConfig = dc.field(default_factory=HardwareConfig)

    def target_index(self) -> int:
        """The index in `objects` of the object to pick."""
        targets = [i for i, item in enumerate(self.objects) if item.target]
        if len(targets) == 1:
            return targets[0]
        if not targets and len(self.objects) == 1:
            return 0
        if not targets:
            raise DexdrakeError(
                f"scenario: {len(self.objects)} objects and none has 'target: true'; mark the one to pick"
            )
        raise DexdrakeError(f"scenario: objects {targets} all have 'target: true'; mark exactly one")


# ----------------------------------------------------------------------------------------------------
# Loading.


def default_scenario_file() -> Path:
    """The shipped default scenario file (scenarios/default.yaml)."""
    return scenarios_dir() / DEFAULT_SCENARIO_FILE


def scenario_names(filename) -> list[str]:
    """The scenario names in a file of named scenarios; [] when the file is one scenario."""
    data = _read_yaml(Path(filename))
    if not isinstance(data, dict) or _is_single_scenario(data):
        return []
    return list(data)


def LoadScenario(
    *, filename=None, scenario_name: str | None = None, scenario_text: str | None = None
) -> Scenario:
    """Loads a `Scenario` from defaults, a file (one named scenario of it), and YAML overrides.

    Args:
        filename: a scenario YAML file; None means no file (defaults + ``scenario_text`` only).
        scenario_name: which named scenario of the file; None takes the file itself when its top-level
            keys are Scenario fields, else its first scenario.
        scenario_text: YAML overrides applied last (a mapping of Scenario fields).

    Raises:
        DexdrakeError: missing file, unknown scenario name, unknown key, bad tag, bad value, missing model
            file, unknown object, or an inconsistent target choice.
    """
    scenario = Scenario()
    base_dir = None
    if filename is not None:
        if not str(filename).strip():
            raise DexdrakeError("the scenario file name is empty; give an existing YAML file")
        path = Path(filename)
        if not path.is_file():
            raise DexdrakeError(f"scenario file not found: {path}; give an existing YAML file")
        base_dir = path.resolve().parent
        data = _read_yaml(path)
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise DexdrakeError(f"{path}: a scenario file must be a YAML mapping, got {type(data).__name__}")
        child_name = None
        if scenario_name is not None:
            if scenario_name not in data:
                names = ", ".join(map(str, data)) or "none"
                raise DexdrakeError(f"{path}: no scenario named '{scenario_name}' (the file has: {names})")
            child_name = scenario_name
        elif not _is_single_scenario(data):
            child_name = next(iter(data))
        where = f"{path}" + (f" scenario '{child_name}'" if child_name else "")
        body = data[child_name] if child_name else data
        _check_against_schema(body, Scenario, where)
        scenario = _load_typed(
            where, schema=Scenario, filename=str(path), child_name=child_name, defaults=scenario
        )
    if scenario_text:
        try:
            overrides = yaml.load(scenario_text, Loader=_TagLoader)
        except yaml.YAMLError as error:
            raise DexdrakeError(f"--scenario_text is not valid YAML: {_one_line(error)}") from None
        if overrides is not None:
            if not isinstance(overrides, dict):
                raise DexdrakeError("--scenario_text must be a YAML mapping of scenario fields, e.g. '{random_seed: 1}'")
            _check_against_schema(overrides, Scenario, "--scenario_text")
            scenario = _load_typed("--scenario_text", schema=Scenario, data=scenario_text, defaults=scenario)
    _resolve_object_files(scenario, base_dir)
    check_scenario(scenario)
    return scenario


def check_scenario(scenario: Scenario) -> None:
    """Checks what can be checked before building: model files exist, objects exist, one target.

    Raises:
        DexdrakeError naming the missing file, the unknown object, or the target problem.
    """
    for directive in scenario.directives:
        for item in (directive.add_model, directive.add_directives):
            if item is not None:
                _check_model_file(item.file)
    names = set()
    for item in scenario.objects:
        get_object(item.name)  # raises DexdrakeError for an unknown name or a missing file
        if item.model_name is not None:
            if item.model_name in names:
                raise DexdrakeError(f"scenario: two objects have model_name '{item.model_name}'; make them unique")
            names.add(item.model_name)
    if scenario.objects:
        scenario.target_index()
    if scenario.grasping.camera not in scenario.cameras and scenario.cameras:
        raise DexdrakeError(
            f"scenario: grasping.camera '{scenario.grasping.camera}' is not a camera "
            f"(cameras: {', '.join(scenario.cameras)})"
        )
    _check_values(scenario)


# Seeds are unsigned 32-bit integers (Drake's RandomGenerator, numpy and torch all take them).
MAX_SEED = 2**32 - 1
# The default of CameraConfig.name: a camera whose name was not set.
_DEFAULT_CAMERA_NAME = CameraConfig().name


def _check_values(scenario: Scenario) -> None:
    """Values Drake would reject deep inside the build (or accept and misbehave on), named by their key."""
    if not 0 <= scenario.random_seed <= MAX_SEED:
        raise DexdrakeError(f"scenario: random_seed must be an integer in [0, {MAX_SEED}], got {scenario.random_seed}")
    if not (np.isfinite(scenario.simulation_duration) and scenario.simulation_duration >= 0):
        raise DexdrakeError(f"scenario: simulation_duration must be a finite number >= 0 s, got "
                            f"{scenario.simulation_duration}")
    plant = scenario.plant_config
    if not (np.isfinite(plant.time_step) and plant.time_step >= 0):
        raise DexdrakeError(f"scenario: plant_config.time_step must be >= 0 s (0: continuous), got {plant.time_step}")
    # Drake aborts on these (DRAKE_DEMAND) instead of throwing: check them here.
    for key, low, strict in (("penetration_allowance", 0.0, True), ("stiction_tolerance", 0.0, True),
                             ("sap_near_rigid_threshold", 0.0, False)):
        value = getattr(plant, key)
        if not (np.isfinite(value) and (value > low if strict else value >= low)):
            raise DexdrakeError(f"scenario: plant_config.{key} must be {'>' if strict else '>='} {low:g}, got {value}")
    _check_drake_config("plant_config", lambda: _try_plant_config(plant))
    simulator = scenario.simulator_config
    for key in ("max_step_size", "accuracy"):
        value = getattr(simulator, key)
        if not (np.isfinite(value) and value > 0):
            raise DexdrakeError(f"scenario: simulator_config.{key} must be a number > 0, got {value}")
    if not (np.isfinite(simulator.target_realtime_rate) and simulator.target_realtime_rate >= 0):
        raise DexdrakeError(f"scenario: simulator_config.target_realtime_rate must be >= 0 (0: as fast as possible), "
                            f"got {simulator.target_realtime_rate}")
    _check_drake_config("simulator_config", lambda: _try_simulator_config(simulator))
    for name, driver in scenario.model_drivers.items():
        if isinstance(driver, IiwaDriver):
            _check_drake_config(f"model_drivers.{name}.control_mode", lambda: ParseIiwaControlMode(driver.control_mode))
    for name, camera in scenario.cameras.items():
        # The dict key names the camera and its ports; a different explicit name would be ignored.
        if camera.name not in (name, _DEFAULT_CAMERA_NAME):
            raise DexdrakeError(f"scenario: cameras.{name}.name is '{camera.name}', but the key names the camera; "
                                f"drop 'name' or set it to '{name}'")
        _check_drake_config(f"cameras.{name}", camera.MakeCameras)
    grasping = scenario.grasping
    if grasping.num_samples < 1:
        raise DexdrakeError(f"scenario: grasping.num_samples must be >= 1, got {grasping.num_samples}")
    threshold = grasping.evaluator.threshold
    if not 0.0 <= threshold <= 1.0:
        raise DexdrakeError(f"scenario: grasping.evaluator.threshold must be a probability in [0, 1], got {threshold}")
    grasping.affordance.validate()
    grasping.ik.validate(prefix="scenario: grasping.ik.")
    if not re.match(r"^(cpu|cuda|mps|xpu)(:\d+)?$", grasping.device):
        raise DexdrakeError(f"scenario: grasping.device must be a torch device (cpu, cuda, cuda:N), got '{grasping.device}'")
    uses_a_network = not isinstance(grasping.generator, Heuristic) or grasping.evaluator.checkpoint is not None
    if grasping.device.startswith("cuda") and uses_a_network:
        import torch  # only for a CUDA device that a learned network will use

        if not torch.cuda.is_available():
            raise DexdrakeError(f"scenario: grasping.device is '{grasping.device}' but CUDA is not available here; "
                                "use cpu")
    period = scenario.visualization.publish_period
    if not (np.isfinite(period) and period > 0):
        raise DexdrakeError(f"scenario: visualization.publish_period must be > 0 s, got {period}")
    if not (np.isfinite(grasping.lift_success_height) and grasping.lift_success_height > 0):
        raise DexdrakeError(f"scenario: grasping.lift_success_height must be a number > 0 m, got "
                            f"{grasping.lift_success_height}")


def _check_drake_config(key: str, attempt) -> None:
    """Runs ``attempt`` (a cheap use of a Drake config) and turns Drake's complaint into one line naming ``key``."""
    try:
        attempt()
    except (RuntimeError, ValueError, TypeError) as error:
        raise DexdrakeError(f"scenario: {key}: {_one_line(error)}") from None


def _try_plant_config(config: MultibodyPlantConfig) -> None:
    AddMultibodyPlant(config, DiagramBuilder())


def _try_simulator_config(config: SimulatorConfig) -> None:
    ApplySimulatorConfig(config, Simulator(ConstantVectorSource([0.0])))


def _check_model_file(url: str) -> None:
    if url.startswith(f"package://{PACKAGE_NAME}/") or "://" not in url:
        path = resolve_package_uri(url)
        if not path.is_file():
            raise DexdrakeError(f"scenario: model file not found: {url} ({path}); fix the path")


def _resolve_object_files(scenario: Scenario, base_dir: Path | None) -> None:
    """Object entries and checkpoint folders that are relative paths are taken relative to the scenario
    file (when they exist there; else they stay relative to the working directory)."""
    if base_dir is None:
        return
    grasping = scenario.grasping
    for name, directory in scenario.hardware.camera_replay.items():
        if not Path(directory).is_absolute() and (base_dir / directory).exists():
            scenario.hardware.camera_replay[name] = str(base_dir / directory)
    for holder in (grasping.generator, grasping.evaluator):
        checkpoint = getattr(holder, "checkpoint", None)
        if checkpoint and "://" not in checkpoint and not Path(checkpoint).is_absolute() \
                and (base_dir / checkpoint).exists():
            holder.checkpoint = str(base_dir / checkpoint)
    for item in scenario.objects:
        if "://" in item.name or Path(item.name).suffix == "":
            continue  # a library name or a URI
        path = Path(item.name)
        if not path.is_absolute() and (base_dir / path).exists():
            item.name = str(base_dir / path)


def _load_typed(where: str, **kwargs):
    try:
        return yaml_load_typed(**kwargs)
    except (RuntimeError, ValueError, TypeError, yaml.YAMLError) as error:
        message = _one_line(error)
        match = re.search(r"The fields \[(.*)\] were unknown", message)
        if match:
            raise DexdrakeError(f"{where}: unknown key {match.group(1)}; check its spelling") from None
        match = re.search(r"yaml type tag value '([^']*)' did not match .* for '([^']*)'", message)
        if match:
            raise DexdrakeError(f"{where}: unknown tag !{match.group(1)} for '{match.group(2)}'") from None
        raise DexdrakeError(f"{where}: {message}") from None


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split())


# A YAML loader that keeps tags as (tag, value) so the schema walk can check them.
class _Tagged(typing.NamedTuple):
    tag: str
    value: object


class _TagLoader(yaml.SafeLoader):
    pass


def _construct_tagged(loader, tag_suffix, node):
    if isinstance(node, yaml.MappingNode):
        value = loader.construct_mapping(node, deep=True)
    elif isinstance(node, yaml.SequenceNode):
        value = loader.construct_sequence(node, deep=True)
    else:
        value = loader.construct_scalar(node)
    return _Tagged(tag_suffix, value)


_TagLoader.add_multi_constructor("!", _construct_tagged)


def _read_yaml(path: Path):
    try:
        return yaml.load(path.read_text(), Loader=_TagLoader)
    except yaml.YAMLError as error:
        raise DexdrakeError(f"{path}: not valid YAML: {_one_line(error)}") from None
    except OSError as error:
        raise DexdrakeError(f"cannot read scenario file {path}: {error.strerror}") from None


def _field_types(schema) -> dict[str, object] | None:
    """Field name -> type of a dataclass or a pydrake config struct (``__fields__``); None otherwise."""
    if dc.is_dataclass(schema):
        hints = typing.get_type_hints(schema)
        return {field.name: hints[field.name] for field in dc.fields(schema)}
    fields = getattr(schema, "__fields__", None)
    if isinstance(fields, tuple) and all(hasattr(f, "name") for f in fields):
        return {f.name: f.type for f in fields}
    return None


def _is_single_scenario(data: dict) -> bool:
    """True when the file is one scenario, False when its top-level keys name scenarios.

    A file of named scenarios maps each name to a mapping; a file with any Scenario field at the top, or
    any top-level value that is not a mapping, is one scenario (so a typo'd key is reported as an unknown
    key, not taken as a scenario name).
    """
    fields = _field_types(Scenario)
    if any(key in fields for key in data):
        return True
    return not all(value is None or isinstance(value, dict) or
                   (isinstance(value, _Tagged) and isinstance(value.value, dict)) for value in data.values())


def _check_against_schema(data, schema, where: str) -> None:
    """Walks YAML data along the schema and raises on the first unknown key or bad tag, naming its path.

    Drake's loader rejects the same things, but without saying where; this walk only adds the path.
    Types it cannot see into (numpy arrays, scalars) are left to Drake's loader.
    """
    _check_value(data, schema, where, "")


def _join(path: str, key) -> str:
    return f"{path}.{key}" if path else str(key)


def _check_value(value, schema, where: str, path: str) -> None:
    origin = typing.get_origin(schema)
    args = typing.get_args(schema)
    if origin is typing.Union or origin is types.UnionType:
        options = [a for a in args if a is not type(None)]
        if value is None:
            return
        if isinstance(value, _Tagged):
            by_name = {getattr(a, "__name__", str(a)): a for a in options}
            if value.tag in by_name:
                _check_value(value.value, by_name[value.tag], where, path)
            elif all(_field_types(a) is not None for a in options):
                allowed = ", ".join(f"!{name}" for name in by_name)
                raise DexdrakeError(f"{where}: unknown tag !{value.tag} at '{path}' (allowed: {allowed})")
            return
        if len(options) == 1 and options[0] in (int, float, bool, str):  # typing.Optional of a scalar
            _check_scalar(value, options[0], where, path)
            return
        if isinstance(value, list) and np.ndarray in options:
            _check_vector(value, options, where, path)
            return
        if options and _field_types(options[0]) is not None:
            _check_value(value, options[0], where, path)  # an untagged value is the first option
        return
    if origin in (list, tuple) and args:
        if not isinstance(value, list):
            raise DexdrakeError(f"{where}: '{path}' must be a list (- item lines or [...]), got {_shown(value)}")
        for i, item in enumerate(value):
            _check_value(item, args[0], where, f"{path}[{i}]")
        return
    if origin is dict and len(args) == 2:
        if not isinstance(value, dict):
            raise DexdrakeError(f"{where}: '{path}' must be a mapping (key: value lines or {{...}}), got {_shown(value)}")
        for key, item in value.items():
            if key != "<<":
                _check_value(item, args[1], where, _join(path, key))
        return
    if schema in (int, float, bool, str):
        _check_scalar(value, schema, where, path)
        return
    fields = _field_types(schema)
    if fields is None:
        return
    if isinstance(value, _Tagged):
        value = value.value
    if not isinstance(value, dict):
        if value is not None and path and dc.is_dataclass(schema):
            raise DexdrakeError(f"{where}: '{path}' must be a mapping of {', '.join(fields)}; got {_shown(value)}")
        return
    for key, item in value.items():
        if key == "<<":
            continue
        if key not in fields:
            close = difflib.get_close_matches(str(key), list(fields), n=1)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise DexdrakeError(
                f"{where}: unknown key '{_join(path, key)}' ({hint}valid keys there: {', '.join(fields)})"
            )
        _check_value(item, fields[key], where, _join(path, key))


def _shown(value) -> str:
    if isinstance(value, _Tagged):
        return f"a !{value.tag} value"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _check_vector(value: list, options, where: str, path: str) -> None:
    """A list given for a Drake vector field (e.g. a translation or rpy ``deg``): its length and numbers."""
    sizes = {int(match.group(1)) for option in options
             if (match := re.search(r"DeterministicVector\D*(\d+)", getattr(option, "__name__", "")))}
    if sizes and len(value) not in sizes:
        raise DexdrakeError(f"{where}: '{path}' must be a list of {min(sizes)} numbers, got {_shown(value)}")
    for item in value:
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            raise DexdrakeError(f"{where}: '{path}' must be a list of numbers, got {_shown(value)}")


def _check_scalar(value, schema, where: str, path: str) -> None:
    """An int / float / bool field given a value of another kind: name the key (Drake's message does not)."""
    if isinstance(value, _Tagged):
        raise DexdrakeError(f"{where}: '{path}' must be a {schema.__name__}, got {_shown(value)}")
    if schema is str:
        if not isinstance(value, str):
            raise DexdrakeError(f"{where}: '{path}' must be a string, got {_shown(value)} (quote it)")
        return
    if schema is bool:
        if not isinstance(value, bool):
            raise DexdrakeError(f"{where}: '{path}' must be true or false, got {_shown(value)}")
        return
    if isinstance(value, bool) or isinstance(value, (list, dict)) or value is None:
        raise DexdrakeError(f"{where}: '{path}' must be {'an integer' if schema is int else 'a number'}, "
                            f"got {_shown(value)}")
    if isinstance(value, str):
        try:
            int(value) if schema is int else float(value)  # Drake's loader reads '1e-3' and '.nan' too
        except ValueError:
            if not (schema is float and value.strip().lower() in (".nan", ".inf", "-.inf", "+.inf")):
                raise DexdrakeError(f"{where}: '{path}' must be {'an integer' if schema is int else 'a number'}, "
                                    f"got {_shown(value)}") from None
        return
    if schema is int and isinstance(value, float):
        raise DexdrakeError(f"{where}: '{path}' must be an integer, got {_shown(value)}")
