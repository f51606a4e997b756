"""`dexdrake bench hand`: measure in simulation what the Robotiq 3F's datasheet states.

Four experiments on the simulated hand, each set up like the measurement behind the datasheet figure
(dexdrake.hand.DATASHEET_*):

* fingertip force: the hand, welded, closes at force byte 0 and 255 on a fixed block that only the
  distal pads can reach (4 cm thick, from 13.5 cm to 20 cm along the approach); the force is the net
  contact force each finger exerts on the block once the fingers have stopped, the mean of the three;
* closing speed: a free close from OPEN at speed byte 0 and 255; the speed is the fingertips' mean
  speed over the middle 80 % of their path;
* payload: the largest mass (bisection over lift trials, `run_lift_trial`, the dataset's trial) held
  in a fingertip grip (a top-down pinch of a 4 cm wide box with the distal pads) and in an
  encompassing grip (a top-down power grasp around the 4 cm handle of a dumbbell, palm on it);
* pad friction: a free block pinched at force byte 0 (gravity off) is pulled along the finger joints'
  axes by a slowly growing force, which no joint can resist; the friction is the largest ratio of
  tangential to normal contact force before it slides.

Frames: G the grasp frame ``palm_link_robotiq`` (+x approach, +z from the thumb toward the scissor
fingers), welded to the world in the welded-hand experiments. Units: N, m/s (printed mm/s), kg.
"""

from __future__ import annotations

import dataclasses as dc
import time

import numpy as np
from pydrake.geometry import AddContactMaterial, Box, ProximityProperties
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    ExternallyAppliedSpatialForce,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dexdrake import hand
from dexdrake.datagen.lift_trial import run_lift_trial
from dexdrake.errors import DexdrakeError
from dexdrake.objects.families import centered, part, with_mass
from dexdrake.objects.shapes import box, cylinder
from dexdrake.systems.adaptive_hand_controller import AdaptiveHandController, AdaptiveHandControllerConfig

# The instrumented block of the force and friction experiments, in G: x from 13.5 cm to 20 cm (only
# the distal pads reach it), 12 cm along y (all three fingers), 4 cm along the closing direction z,
# centred on the finger opening.
BLOCK_X_RANGE = (0.135, 0.20)
BLOCK_SIZE_Y = 0.12
BLOCK_WIDTH = 0.04
# Friction of the block's surface: the objects' default (dexdrake.objects.model).
BLOCK_FRICTION = (0.9, 0.8)


@dc.dataclass
class HandCalibrationConfig:
    """Settings of the four experiments (s, N/s, kg)."""

    time_step: float = 2e-3
    # Simulated seconds a squeeze runs before the forces are read (the slowest close takes ~2 s).
    squeeze_duration: float = 2.5
    # Pull-force growth (N/s) and the pad slip speed (m/s) that counts as sliding, for the friction test.
    pull_rate: float = 40.0
    slide_speed: float = 0.005
    # Payload bisection: mass bracket (kg) and the number of halvings (of the log-mass interval).
    payload_bracket: tuple[float, float] = (1.0, 40.0)
    payload_steps: int = 7


def _welded_hand_scene(config: HandCalibrationConfig, force: float, speed: float, block: str | None):
    """The hand welded at G = W with gravity off, its adaptive controller commanded to close, and the
    instrumented block ("fixed", "free" or None). -> (diagram, plant, hand instance, block body or None)."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=config.time_step, discrete_contact_approximation="sap",
                                                      contact_model="point"), builder)
    instance = hand.add_hand(plant)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(hand.GRASP_FRAME, instance))
    plant.set_gravity_enabled(instance, False)
    block_body = None
    if block is not None:
        properties = ProximityProperties()
        AddContactMaterial(friction=CoulombFriction(*BLOCK_FRICTION), properties=properties)
        length = BLOCK_X_RANGE[1] - BLOCK_X_RANGE[0]
        shape = Box(length, BLOCK_SIZE_Y, BLOCK_WIDTH)
        X_GB = RigidTransform([0.5 * sum(BLOCK_X_RANGE), 0.0, float(hand.OPENING_CENTER[2])])
        if block == "fixed":
            plant.RegisterCollisionGeometry(plant.world_body(), X_GB, shape, "block", properties)
        else:
            block_instance = plant.AddModelInstance("block")
            block_body = plant.AddRigidBody("block", block_instance,
                                            SpatialInertia.SolidBoxWithMass(0.2, length, BLOCK_SIZE_Y, BLOCK_WIDTH))
            plant.RegisterCollisionGeometry(block_body, RigidTransform(), shape, "block", properties)
            plant.set_gravity_enabled(block_instance, False)
            plant.SetDefaultFloatingBaseBodyPose(block_body, X_GB)
    controller_config = AdaptiveHandControllerConfig(force=force, closing_speed=float(hand.closing_rate(255.0 * speed)))
    AdaptiveHandController.apply_gains(plant, instance, controller_config)
    plant.Finalize()
    controller = AdaptiveHandController.AddToBuilder(builder=builder, plant=plant, hand_instance=instance,
                                                     config=controller_config, initial_joints=hand.OPEN)
    command = builder.AddSystem(ConstantVectorSource(np.array([255.0, 255.0, 255.0, hand.SCISSOR_BASIC])))
    builder.Connect(command.get_output_port(), controller.GetInputPort("command"))
    return builder.Build(), plant, instance, block_body


def _start(diagram, plant, instance):
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    hand.set_joint_positions(plant, plant_context, instance, hand.OPEN)
    simulator = Simulator(diagram, context)
    simulator.Initialize()
    return simulator, plant_context


def _finger_of(plant, body_index) -> str | None:
    name = plant.get_body(body_index).name()
    for finger in hand.FINGERS:
        if name.startswith(f"{finger}_link"):
            return finger
    return None


def _finger_contacts(plant, plant_context):
    """[(finger, force on the finger (3,), unit normal pointing into the finger (3,), slip speed)] for
    every point contact between a finger link and something else (W frame, N, m/s)."""
    results = plant.get_contact_results_output_port().Eval(plant_context)
    contacts = []
    for i in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(i)
        # contact_force() acts on body B; nhat_BA_W points from B into A.
        normal_into_a = np.asarray(info.point_pair().nhat_BA_W)
        force_on_b = np.asarray(info.contact_force())
        finger_a, finger_b = _finger_of(plant, info.bodyA_index()), _finger_of(plant, info.bodyB_index())
        if finger_b is not None and finger_a is None:
            contacts.append((finger_b, force_on_b, -normal_into_a, info.slip_speed()))
        elif finger_a is not None and finger_b is None:
            contacts.append((finger_a, -force_on_b, normal_into_a, info.slip_speed()))
    return contacts


def fingertip_force(force_byte: float, config: HandCalibrationConfig | None = None) -> float:
    """Mean over the three fingers of each finger's net contact force (N) on the fixed block, after
    closing at ``force_byte`` (0..255) and full speed."""
    config = config or HandCalibrationConfig()
    diagram, plant, instance, _ = _welded_hand_scene(config, force=force_byte / 255.0, speed=1.0, block="fixed")
    simulator, plant_context = _start(diagram, plant, instance)
    simulator.AdvanceTo(config.squeeze_duration)
    per_finger = {finger: np.zeros(3) for finger in hand.FINGERS}
    for finger, force, _, _ in _finger_contacts(plant, plant_context):
        per_finger[finger] += force
    return float(np.mean([np.linalg.norm(force) for force in per_finger.values()]))


def closing_speed(speed_byte: float, config: HandCalibrationConfig | None = None) -> float:
    """Mean fingertip speed (m/s) over the middle 80 % of a free close from OPEN at ``speed_byte``."""
    config = config or HandCalibrationConfig()
    diagram, plant, instance, _ = _welded_hand_scene(config, force=1.0, speed=speed_byte / 255.0, block=None)
    simulator, plant_context = _start(diagram, plant, instance)
    tips = [plant.GetFrameByName(hand.FINGERTIP_FRAMES[finger], instance) for finger in hand.FINGERS]
    rate = float(hand.closing_rate(speed_byte))
    duration = 1.3 * hand.COMMAND_MAX / rate + 0.3
    samples, times = [], []
    period = 0.01
    for step in range(int(duration / period) + 1):
        simulator.AdvanceTo(step * period)
        times.append(step * period)
        samples.append([tip.CalcPoseInWorld(plant_context).translation() for tip in tips])
    positions = np.asarray(samples)  # (T, 3 fingers, 3)
    times = np.asarray(times)
    speeds = []
    for finger in range(len(tips)):
        path = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(positions[:, finger], axis=0), axis=1))])
        total = path[-1]
        t10, t90 = np.interp([0.1 * total, 0.9 * total], path, times)
        speeds.append(0.8 * total / (t90 - t10))
    return float(np.mean(speeds))


def pad_friction(config: HandCalibrationConfig | None = None) -> float:
    """Largest tangential / normal ratio of the finger contacts on a pinched free block pulled along
    G y (the finger joints' axes) until every pad slides on it (each contact's slip speed above
    ``slide_speed``): the pads' effective friction with the objects."""
    config = config or HandCalibrationConfig()
    diagram, plant, instance, block = _welded_hand_scene(config, force=0.0, speed=1.0, block="free")
    simulator, plant_context = _start(diagram, plant, instance)
    port = plant.get_applied_spatial_force_input_port()

    def pull(newtons: float) -> None:
        applied = ExternallyAppliedSpatialForce()
        applied.body_index = block.index()
        applied.p_BoBq_B = np.zeros(3)
        applied.F_Bq_W = SpatialForce(np.zeros(3), np.array([0.0, newtons, 0.0]))
        port.FixValue(plant_context, [applied])

    pull(0.0)
    simulator.AdvanceTo(config.squeeze_duration)
    start = simulator.get_context().get_time()
    best = 0.0
    period = 0.005
    limit = start + 400.0 / config.pull_rate
    while simulator.get_context().get_time() < limit:
        t = simulator.get_context().get_time()
        pull(config.pull_rate * (t - start))
        simulator.AdvanceTo(t + period)
        contacts = _finger_contacts(plant, plant_context)
        if not contacts or min(contact[3] for contact in contacts) > config.slide_speed:
            break
        normal, tangential = 0.0, 0.0
        for _, force, n, _ in contacts:
            f_n = float(force @ n)
            normal += abs(f_n)
            tangential += float(np.linalg.norm(force - f_n * n))
        if normal > 1.0:
            best = max(best, tangential / normal)
    return best


# Payload grips. Fingertip: a 4 x 12 x 6 cm box standing on its 4 x 12 cm face, pinched top-down
# across its 4 cm by the distal pads, its top face FINGERTIP_BOX_TOP (m) along the approach (the
# fingertips retract as they close, so the pads meet it about 1 cm above their reach at OPEN).
# Encompassing: a 4 cm handle held above the table by two 20 cm wheels (a dumbbell: the fingers can
# wrap under it), grasped top-down with the palm 5 mm above the handle.
FINGERTIP_BOX_SIZE = (BLOCK_WIDTH, 0.12, 0.06)
FINGERTIP_BOX_TOP = 0.115
HANDLE_RADIUS = 0.02
HANDLE_LENGTH = 0.2
WHEEL_RADIUS = 0.1
WHEEL_THICKNESS = 0.02
PALM_GAP = 0.005


def _payload_object(grip: str, mass: float):
    if grip == "fingertip":
        return centered("payload_box", "user", "box", with_mass([part("body", [box(FINGERTIP_BOX_SIZE)], 500.0)], mass))
    if grip == "encompassing":
        across_x = (0.0, np.pi / 2.0, 0.0)
        offset = 0.5 * (HANDLE_LENGTH - WHEEL_THICKNESS)
        parts = [part("handle", [cylinder(HANDLE_RADIUS, HANDLE_LENGTH, rpy=across_x)], 500.0),
                 part("wheels", [cylinder(WHEEL_RADIUS, WHEEL_THICKNESS, xyz=(sign * offset, 0.0, 0.0), rpy=across_x)
                                 for sign in (-1.0, 1.0)], 500.0)]
        return centered("payload_dumbbell", "user", "dumbbell", with_mass(parts, mass))

    raise DexdrakeError(f"payload grip must be 'fingertip' or 'encompassing', got {grip!r}")


def _payload_scene(grip: str, mass: float):
    """(object, X_OG, stable pose index) of the payload experiment ``grip`` with an object of ``mass``
    kg: a top-down grasp (G x = -z of the table frame T) whose finger opening is centred over the
    object, closing across the box's 4 cm or across the handle."""
    obj = _payload_object(grip, mass)
    poses = obj.stable_poses()
    # Fingertip: the pose with O z up; encompassing: on the wheels (the handle, O x, horizontal).
    if grip == "fingertip":
        index = int(np.argmax([X_TO[2, 2] for X_TO, _ in poses]))
        along = 1  # the box's 12 cm side (O y) runs along G y
        top = 0.5 * FINGERTIP_BOX_SIZE[2]
        palm_height = top + FINGERTIP_BOX_TOP
    else:
        index = int(np.argmin([abs(X_TO[2, 0]) - 1e-3 * X_TO[2, 3] for X_TO, _ in poses]))
        along = 0  # the handle (O x) runs along G y
        palm_height = HANDLE_RADIUS + PALM_GAP + hand.PALM_FRONT_X
    X_TO = poses[index][0]
    x_G = np.array([0.0, 0.0, -1.0])
    y_G = X_TO[:3, along] - (X_TO[:3, along] @ x_G) * x_G
    y_G /= np.linalg.norm(y_G)
    z_G = np.cross(x_G, y_G)
    X_TG = np.eye(4)
    X_TG[:3, :3] = np.column_stack([x_G, y_G, z_G])
    X_TG[:3, 3] = X_TO[:3, 3] + np.array([0.0, 0.0, palm_height]) - float(hand.OPENING_CENTER[2]) * z_G
    return obj, np.linalg.inv(X_TO) @ X_TG, index


def holds(grip: str, mass: float) -> bool:
    """Whether the payload grip ``grip`` lifts an object of ``mass`` kg (outcome ``lifted``)."""
    obj, X_OG, index = _payload_scene(grip, mass)
    return run_lift_trial(obj, X_OG, hand.OPEN, stable_pose_index=index).outcome == "lifted"


def payload(grip: str, config: HandCalibrationConfig | None = None) -> float:
    """Largest mass (kg) the grip holds, by bisection of the log mass over the configured bracket
    (the bracket's low end when even that drops, its high end when even that holds)."""
    config = config or HandCalibrationConfig()
    low, high = config.payload_bracket
    if not holds(grip, low):
        return low
    if holds(grip, high):
        return high
    for _ in range(config.payload_steps):
        middle = float(np.sqrt(low * high))
        if holds(grip, middle):
            low = middle
        else:
            high = middle
    return float(low)


def hand_benchmark(config: HandCalibrationConfig | None = None) -> dict:
    """All four measurements beside the datasheet's figures, as a JSON-ready dict."""
    config = config or HandCalibrationConfig()
    start = time.perf_counter()
    return {
        "fingertip_force_n": {"min": round(fingertip_force(0.0, config), 2),
                              "max": round(fingertip_force(255.0, config), 2)},
        "closing_speed_mm_s": {"min": round(1000.0 * closing_speed(0.0, config), 1),
                               "max": round(1000.0 * closing_speed(255.0, config), 1)},
        "payload_kg": {"fingertip": round(payload("fingertip", config), 2),
                       "encompassing": round(payload("encompassing", config), 2)},
        "pad_friction": round(pad_friction(config), 3),
        "datasheet": {"fingertip_force_n": list(hand.DATASHEET_FINGERTIP_FORCE),
                      "closing_speed_mm_s": [1000.0 * v for v in hand.DATASHEET_CLOSING_SPEED],
                      "payload_kg": dict(hand.DATASHEET_PAYLOAD), "pad_friction": hand.DATASHEET_PAD_FRICTION},
        "seconds": round(time.perf_counter() - start, 1),
    }
