"""The station: plant, scene graph, objects, cameras and drivers of a scenario, as one Diagram.

`MakeStation` exports ports named so that a hardware interface can export the same ones later:

=============================  ======  ===========================================================
port                           dir     meaning
=============================  ======  ===========================================================
``iiwa.position``              in      commanded joint positions (7,), rad
``iiwa.torque``                in      feed-forward torques (7,), N·m (only in torque control modes)
``iiwa.position_commanded``    out     the last commanded positions (7,), rad
``iiwa.position_measured``     out     joint positions (7,), rad
``iiwa.velocity_estimated``    out     joint velocities (7,), rad/s
``iiwa.state_estimated``       out     [position, velocity] (14,)
``iiwa.torque_commanded``      out     also ``torque_measured``, ``torque_external`` (7,), N·m
``hand.command``               in      Robotiq 3F command (13,): see ``dexdrake.systems.robotiq_3f_driver``
``hand.state``                 out     Robotiq 3F status (22,): positions, object detection, motion
``<camera>.rgb_image``         out     ImageRgba8U (when the camera has ``rgb``)
``<camera>.depth_image``       out     ImageDepth32F, metres (when ``depth``)
``<camera>.label_image``       out     ImageLabel16I, per-pixel body index (when ``label``)
``body_poses``                 out     the plant's body poses (sim only: controller-side ground truth)
``query_object``               out     the scene graph's QueryObject (for IK collision checks)
``plant_state``                out     the plant's full state [q, v] (sim only)
``faults``                     out     one line (str): "" while all is well, else what stopped the robot
=============================  ======  ===========================================================

``MakeStation(scenario, hardware=True)`` builds the hardware interface instead
(`dexdrake.hardware.interface`): the same ports, talking to the real robot; there ``body_poses``,
``plant_state`` and ``query_object`` come from the scenario's plant posed from the measured joints
(a model, not a simulation) and ``faults`` reports stale status, refused commands and hand faults.

The table's top carries a half-space (`_add_table_plane`, named ``table_top_plane``) besides its box:
penetration and contact queries see it, but Drake computes signed distances to a half-space only from
spheres, so ``ComputeSignedDistancePairwiseClosestPoints`` over the whole scene throws once a box or a
cylinder is within range of the table: query chosen pairs (``ComputeSignedDistancePairClosestPoints``)
without the half-space. The approach planner's IK checks its own scene (`dexdrake.planning.PlanningScene`,
the box top only), not this port.

With one iiwa driver and one hand driver the prefixes are ``iiwa`` and ``hand``; further drivers of the
same kind use their model instance name as the prefix. The label image's values are MultibodyPlant
body indices (``int(body.index())``), as Drake labels every body's perception geometry.
"""

import copy
import dataclasses as dc
import typing

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.common.value import AbstractValue
from pydrake.geometry import MakeRenderEngineGl, MakeRenderEngineVtk, RenderEngineGlParams, RenderEngineVtkParams
from pydrake.lcm import DrakeLcm
from pydrake.manipulation import ApplyNamedPositionsAsDefaults, IiwaDriver, SimIiwaDriver
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import ModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, SharedPointerSystem
from pydrake.systems.sensors import RgbdSensor
from pydrake.visualization import ApplyVisualizationConfig

from dexdrake import arm, hand
from dexdrake.errors import DexdrakeError
from dexdrake.objects import get_object
from dexdrake.paths import register_package
from dexdrake.scenario import TABLE_TOP_FRAME, Scenario, SceneObject
from dexdrake.systems.robotiq_3f_driver import AddRobotiq3FSimDriver, ApplyRobotiq3FGains, Robotiq3FDriver

if typing.TYPE_CHECKING:  # dexdrake.hardware.interface builds on this module (an import cycle otherwise)
    from dexdrake.hardware.interface import HardwareLinks


@dc.dataclass
class PlacedObject:
    """Where MakeStation put a scenario object (plant-side names and its initial pose)."""

    # The library / file name from the scenario.
    name: str
    # The model instance name in the plant.
    model_name: str
    # The object's body name (MultibodyPlant body in that instance).
    body_name: str
    # Initial pose X_WO of the object frame in the world (4x4).
    X_WO: np.ndarray
    # Whether this is the grasp target.
    target: bool


@dc.dataclass(frozen=True)
class Station:
    """What `MakeStation` returns: the station Diagram and what was built besides its ports, typed.

    Add ``diagram`` to a builder (``builder.AddNamedSystem("station", station.diagram)``) or simulate it
    alone; the other fields stay valid as long as the diagram lives. Everything the diagram's systems
    refer to without owning (the iiwa drivers' controller plants, the visualizer's in-process LCM, the
    hardware's LCM buses) is held inside the diagram by ``SharedPointerSystem``s, as Drake's
    hardware_sim does, so the diagram alone is enough to simulate.
    """

    # The station Diagram, named "station" (ports: the module docstring).
    diagram: "Diagram"
    # The MultibodyPlant: the simulated plant (the subsystem "plant"), or on hardware the model plant
    # the interface poses from the measured joints (same bodies, same indices).
    plant: "MultibodyPlant"
    # The placed scenario objects, in scenario order.
    objects: tuple[PlacedObject, ...]
    # On hardware, the interface's links and settings (dexdrake.hardware.interface.HardwareLinks); None
    # in simulation.
    hardware: "HardwareLinks | None" = None

    @property
    def target(self) -> PlacedObject | None:
        """The placed grasp target, or None when the scenario has no objects."""
        return next((item for item in self.objects if item.target), None)


def keep_alive(builder, name: str, value) -> None:
    """Makes the diagram ``builder`` builds hold ``value`` (a subsystem named ``name``): for objects its
    systems refer to without owning them."""

    if value is not None:
        builder.AddNamedSystem(name, SharedPointerSystem(value))


def MakeStation(scenario: Scenario, meshcat=None, hardware: bool = False) -> Station:
    """Builds the station of ``scenario``: its Diagram (ports: module docstring), named "station", and parts.

    Args:
        scenario: a loaded `Scenario`.
        meshcat: a pydrake ``Meshcat`` to visualize in (``scenario.visualization``); None adds no
            visualizer (and starts no server).
        hardware: True builds the hardware interface (iiwa over LCM, Robotiq 3F over Modbus TCP, cameras
            over LCM or a replay) with the same ports, from the scenario's ``model_drivers``,
            ``lcm_buses``, ``cameras`` and ``hardware``; nothing connects before the diagram is
            initialized.

    Returns:
        A `Station`: ``diagram`` (in simulation its subsystems "plant" and "scene_graph" are the
        MultibodyPlant and SceneGraph), ``plant``, the placed ``objects`` and, on hardware, ``hardware``.

    Raises:
        DexdrakeError: a model file or object that cannot be loaded, a driver for a model that is not in
            the plant, a camera on a frame that does not exist; on hardware also an unknown LCM bus or a
            bad camera replay.
    """
    if hardware:
        from dexdrake.hardware.interface import MakeHardwareInterface  # cycle: it imports this module

        return MakeHardwareInterface(scenario, meshcat=meshcat)

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    placed = build_station_plant(plant, scenario)
    for model_name, controller_plant in _add_drivers(builder, plant, scenario).items():
        keep_alive(builder, f"{model_name}.controller_plant", controller_plant)
    for name, camera in scenario.cameras.items():
        _add_camera(builder, plant, scene_graph, name, camera)

    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    builder.ExportOutput(plant.get_state_output_port(), "plant_state")
    _export_no_faults(builder)

    if meshcat is not None:
        # In-process LCM: the Meshcat visualizer needs no network; nothing listens to the messages.
        # The station must keep it alive (the LCM publisher systems only refer to it).
        visualization_lcm = DrakeLcm("memq://")
        keep_alive(builder, "visualization_lcm", visualization_lcm)
        ApplyVisualizationConfig(scenario.visualization, builder, meshcat=meshcat, lcm=visualization_lcm)

    station = builder.Build()
    station.set_name("station")
    return Station(diagram=station, plant=plant, objects=tuple(placed))


# Coulomb friction (static, dynamic) of the table top's half-space: models/sdf/table.sdf's top.
TABLE_FRICTION = (0.9, 0.8)


def build_station_plant(plant, scenario: Scenario) -> list[PlacedObject]:
    """Adds the scenario's models and objects to ``plant`` (registered with its SceneGraph, not yet
    finalized), applies the drivers' gains and the initial positions, finalizes it and places the objects.
    The simulated station and the hardware interface both build their plant here, so body indices agree."""

    parser = Parser(plant)
    register_package(parser)
    try:
        ProcessModelDirectives(ModelDirectives(directives=scenario.directives), plant, parser)
    except RuntimeError as error:
        raise DexdrakeError(f"scenario directives: {' '.join(str(error).split())}") from None

    _add_table_plane(plant)
    object_instances = _add_objects(plant, scenario.objects)
    _set_initial_positions(plant, scenario)
    for model_name, driver in scenario.model_drivers.items():
        instance = _model_instance(plant, model_name, "model_drivers")
        if isinstance(driver, Robotiq3FDriver):
            ApplyRobotiq3FGains(plant, instance, driver)
    plant.Finalize()
    return _place_objects(plant, scenario, object_instances)


def _add_table_plane(plant) -> None:
    """Registers a half-space on the table's top surface, as anchored (world) geometry, when the
    scenario welds the "table" model to the world.

    Drake's point contact between two boxes is a single point pair, and an object resting on the
    table's box top sinks into it (a sugar box on its side 9 mm; docs/trials.md, section 5); on a
    half-space it rests within 0.1 mm, as in the lift trial. It must be anchored: registered on the
    table's own body, which SceneGraph moves every step although it is welded, its infinite bounding
    box corrupts the broad phase (an intermittent segmentation fault in AdvanceTo). The half-space
    extends beyond the box top; the arm's links stay above the table's height outside it."""
    from pydrake.geometry import AddContactMaterial, HalfSpace, ProximityProperties
    from pydrake.multibody.plant import CoulombFriction
    from pydrake.multibody.tree import WeldJoint

    if not plant.HasModelInstanceNamed(arm.TABLE_MODEL_NAME):
        return
    table = plant.GetModelInstanceByName(arm.TABLE_MODEL_NAME)
    if not plant.HasFrameNamed(arm.TABLE_TOP_FRAME, table):
        return
    top = plant.GetFrameByName(arm.TABLE_TOP_FRAME, table)
    welds = [plant.get_joint(index) for index in plant.GetJointIndices(table)]
    welds = [joint for joint in welds if isinstance(joint, WeldJoint) and joint.child_body().index() == top.body().index()
             and joint.parent_body().index() == plant.world_body().index()]
    if len(welds) != 1:
        return  # a table that is not welded to the world keeps its box top only
    weld = welds[0]
    X_WB = (weld.frame_on_parent().GetFixedPoseInBodyFrame() @ weld.X_FM()
            @ weld.frame_on_child().GetFixedPoseInBodyFrame().inverse())
    properties = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(*TABLE_FRICTION), properties=properties)
    plant.RegisterCollisionGeometry(plant.world_body(), X_WB @ top.GetFixedPoseInBodyFrame(), HalfSpace(),
                                    "table_top_plane", properties)


def _export_no_faults(builder) -> None:
    """The simulated station's ``faults`` port: always "" (the hardware interface reports real ones)."""

    source = builder.AddNamedSystem("no_faults", ConstantValueSource(AbstractValue.Make("")))
    builder.ExportOutput(source.get_output_port(), "faults")


# ----------------------------------------------------------------------------------------------------
# Objects.


def _add_objects(plant, objects: list[SceneObject]):
    added = []
    used = set()
    for item in objects:
        model = get_object(item.name)
        base = item.model_name or model.name
        model_name = base
        suffix = 1
        while model_name in used or plant.HasModelInstanceNamed(model_name):
            if item.model_name is not None:
                raise DexdrakeError(f"scenario objects: model_name '{item.model_name}' is already used in the plant")
            model_name = f"{base}_{suffix}"
            suffix += 1
        used.add(model_name)
        instance = model.add_to_plant(plant, model_name=model_name)
        added.append((item, model, instance, model_name))
    return added


def _place_objects(plant, scenario: Scenario, object_instances) -> list[PlacedObject]:
    """Sets each object's default free-body pose from its scenario pose (sampled with the seed)."""

    generator = RandomGenerator(scenario.random_seed)
    context = plant.CreateDefaultContext()
    target = scenario.target_index() if scenario.objects else -1
    placed = []
    for index, (item, model, instance, model_name) in enumerate(object_instances):
        pose = copy.copy(item.pose)
        pose.base_frame = None  # resolved below
        X_BO = pose.Sample(generator)
        if item.resting_pose is not None:
            poses = model.stable_poses()
            if not poses:
                raise DexdrakeError(f"object '{item.name}' has no stable resting pose; set resting_pose: null")
            if not 0 <= item.resting_pose < len(poses):
                raise DexdrakeError(
                    f"object '{item.name}': resting_pose {item.resting_pose} out of range (it has {len(poses)})"
                )
            X_BO = X_BO @ RigidTransform(np.asarray(poses[item.resting_pose][0]))
        frame = _frame(plant, item.pose.base_frame or "world", f"objects[{index}].pose.base_frame")
        X_WB = frame.CalcPoseInWorld(context)
        X_WO = X_WB @ X_BO
        bodies = plant.GetBodyIndices(instance)
        body = plant.get_body(bodies[0])
        plant.SetDefaultFloatingBaseBodyPose(body, X_WO)
        placed.append(PlacedObject(name=item.name, model_name=model_name, body_name=body.name(),
                                   X_WO=X_WO.GetAsMatrix4(), target=index == target))
    return placed


# ----------------------------------------------------------------------------------------------------
# Models, frames, initial positions.


def _model_instance(plant, model_name: str, where: str):
    if not plant.HasModelInstanceNamed(model_name):
        names = _instance_names(plant)
        raise DexdrakeError(f"scenario {where}: no model named '{model_name}' in the plant (models: {', '.join(names)})")
    return plant.GetModelInstanceByName(model_name)


def _instance_names(plant) -> list[str]:
    return [plant.GetModelInstanceName(ModelInstanceIndex(i)) for i in range(2, plant.num_model_instances())]


def _frame(plant, scoped_name: str, where: str):
    """The plant frame of a scoped name ("world", "model::frame"), or a DexdrakeError naming it."""
    if scoped_name in ("world", "WorldBody", ""):
        return plant.world_frame()
    model_name, sep, frame_name = scoped_name.rpartition("::")
    try:
        if sep:
            instance = _model_instance(plant, model_name, where)
            return plant.GetFrameByName(frame_name, instance)
        return plant.GetFrameByName(frame_name)
    except RuntimeError:
        raise DexdrakeError(f"scenario {where}: no frame '{scoped_name}' in the plant") from None


def _set_initial_positions(plant, scenario: Scenario) -> None:
    """The hand starts open (hand.OPEN), unless the scenario's initial_positions say otherwise."""

    for model_name, driver in scenario.model_drivers.items():
        if isinstance(driver, Robotiq3FDriver) and plant.HasModelInstanceNamed(model_name):
            instance = plant.GetModelInstanceByName(model_name)
            for name, value in zip(hand.JOINT_NAMES, hand.OPEN):
                if plant.HasJointNamed(name, instance):
                    joint = plant.GetJointByName(name, instance)
                    if joint.num_positions() == 1:
                        joint.set_default_positions([float(value)])
    for model_name in scenario.initial_positions:
        _model_instance(plant, model_name, "initial_positions")
    try:
        ApplyNamedPositionsAsDefaults(
            {m: {j: np.asarray(v, dtype=float) for j, v in joints.items()} for m, joints in scenario.initial_positions.items()},
            plant,
        )
    except RuntimeError as error:
        raise DexdrakeError(f"scenario initial_positions: {' '.join(str(error).split())}") from None


# ----------------------------------------------------------------------------------------------------
# Drivers.


def _port_prefixes(scenario: Scenario) -> dict[str, str]:
    """Model name -> port prefix: "iiwa" / "hand" for the only driver of its kind, else the model name."""

    kinds = {"iiwa": IiwaDriver, "hand": Robotiq3FDriver}
    prefixes = {}
    for prefix, kind in kinds.items():
        names = [n for n, d in scenario.model_drivers.items() if isinstance(d, kind)]
        for name in names:
            prefixes[name] = prefix if len(names) == 1 else name
    return prefixes


def _add_drivers(builder, plant, scenario: Scenario) -> dict:
    """Adds every driver; returns the iiwa controller plants by model name (the caller keeps them alive)."""

    prefixes = _port_prefixes(scenario)
    controller_plants = {}
    for model_name, driver in scenario.model_drivers.items():
        instance = plant.GetModelInstanceByName(model_name)
        prefix = prefixes[model_name]
        if isinstance(driver, IiwaDriver):
            controller_plants[model_name] = _add_iiwa_driver(builder, plant, instance, driver, prefix)
        elif isinstance(driver, Robotiq3FDriver):
            _add_hand_driver(builder, plant, instance, driver, prefix)
        else:  # the Scenario's union only admits the two kinds
            raise DexdrakeError(f"scenario model_drivers: unsupported driver {type(driver).__name__} for '{model_name}'")
    return controller_plants


def _export_unconnected(builder, system, prefix: str) -> None:
    for i in range(system.num_input_ports()):
        port = system.get_input_port(i)
        if not builder.IsConnectedOrExported(port):
            builder.ExportInput(port, f"{prefix}.{port.get_name()}")
    for i in range(system.num_output_ports()):
        port = system.get_output_port(i)
        if port.get_name() != "actuation":
            builder.ExportOutput(port, f"{prefix}.{port.get_name()}")


def _add_iiwa_driver(builder, plant, iiwa_instance, driver, prefix: str):
    controller_plant = _make_iiwa_controller_plant(plant, iiwa_instance, driver.hand_model_name)
    system = SimIiwaDriver.AddToBuilder(
        builder=builder, plant=plant, iiwa_instance=iiwa_instance, driver_config=driver,
        controller_plant=controller_plant,
    )
    system.set_name(f"{prefix}.driver")
    _export_unconnected(builder, system, prefix)
    return controller_plant


def _make_iiwa_controller_plant(plant, iiwa_instance, hand_model_name: str):
    """A 7-DoF plant of the arm for the driver's inverse dynamics: the arm's bodies and joints, plus the
    hand (``hand_model_name``, at its default posture) as one rigid body welded to the last link."""

    model_name = plant.GetModelInstanceName(iiwa_instance)
    controller_plant = MultibodyPlant(time_step=plant.time_step())
    parser = Parser(controller_plant)
    register_package(parser)

    (arm_instance,) = parser.AddModels(url=arm.IIWA_MODEL_URI)
    context = plant.CreateDefaultContext()
    base_body = plant.GetBodyByName(arm.BASE_LINK, iiwa_instance)
    controller_plant.WeldFrames(
        controller_plant.world_frame(), controller_plant.GetFrameByName(arm.BASE_LINK, arm_instance),
        base_body.EvalPoseInWorld(context),
    )
    if hand_model_name:
        hand_instance = _model_instance(plant, hand_model_name, "model_drivers IiwaDriver.hand_model_name")
        link_7 = plant.GetBodyByName("iiwa_link_7", iiwa_instance)
        bodies = plant.GetBodyIndices(hand_instance)
        M_L7_L7o_L7 = plant.CalcSpatialInertia(context, link_7.body_frame(), bodies)
        hand_body = controller_plant.AddRigidBody("hand_lumped", arm_instance, M_L7_L7o_L7)
        controller_plant.WeldFrames(
            controller_plant.GetFrameByName("iiwa_link_7", arm_instance), hand_body.body_frame()
        )
    controller_plant.Finalize()
    if controller_plant.num_positions() != plant.num_positions(iiwa_instance):
        raise DexdrakeError(f"model '{model_name}' is not the dexdrake iiwa14 (7 joints); an !IiwaDriver needs it")
    return controller_plant


def _add_hand_driver(builder, plant, hand_instance, driver: Robotiq3FDriver, prefix: str) -> None:
    # The driver starts at the hand's default posture (so nothing moves until commanded).
    joints = np.array(hand.OPEN, dtype=float)
    for i, name in enumerate(hand.JOINT_NAMES):
        joint = plant.GetJointByName(name, hand_instance)
        if joint.num_positions() == 1:
            joints[i] = joint.default_positions()[0]
    interface = AddRobotiq3FSimDriver(builder=builder, plant=plant, hand_instance=hand_instance, config=driver,
                                      name=f"{prefix}.driver", initial_joints=joints)
    builder.ExportInput(interface.GetInputPort("command"), f"{prefix}.command")
    builder.ExportOutput(interface.GetOutputPort("status"), f"{prefix}.state")


# ----------------------------------------------------------------------------------------------------
# Cameras.


def _add_camera(builder, plant, scene_graph, name: str, config) -> None:
    if not (config.rgb or config.depth or config.label):
        return
    if not scene_graph.HasRenderer(config.renderer_name):
        renderer_class = config.renderer_class or "RenderEngineVtk"
        if renderer_class == "RenderEngineVtk":
            engine = MakeRenderEngineVtk(RenderEngineVtkParams(backend="EGL"))
        elif renderer_class == "RenderEngineGl":
            engine = MakeRenderEngineGl(RenderEngineGlParams())
        else:
            raise DexdrakeError(
                f"camera '{name}': renderer_class '{renderer_class}' is not RenderEngineVtk or RenderEngineGl"
            )
        scene_graph.AddRenderer(config.renderer_name, engine)
    color_camera, depth_camera = config.MakeCameras()
    frame = _frame(plant, config.X_PB.base_frame or "world", f"cameras.{name}.X_PB.base_frame")
    X_FB = config.X_PB.GetDeterministicValue() if config.X_PB.IsDeterministic() else config.X_PB.Mean()
    X_BodyF = frame.GetFixedPoseInBodyFrame()
    body = frame.body()
    sensor = builder.AddSystem(
        RgbdSensor(plant.GetBodyFrameIdOrThrow(body.index()), RigidTransform(X_BodyF) @ X_FB,
                   color_camera, depth_camera)
    )
    sensor.set_name(f"rgbd_sensor_{name}")
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    if config.rgb:
        builder.ExportOutput(sensor.color_image_output_port(), f"{name}.rgb_image")
    if config.depth:
        builder.ExportOutput(sensor.depth_image_32F_output_port(), f"{name}.depth_image")
    if config.label:
        builder.ExportOutput(sensor.label_image_output_port(), f"{name}.label_image")
    builder.ExportOutput(sensor.body_pose_in_world_output_port(), f"{name}.X_WC")
