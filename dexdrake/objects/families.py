"""Procedural object families with named parts, and plain shapes, with seeded size variations.

Each family function takes a name, a split and a `numpy.random.Generator` and draws its dimensions
(metres) from the family's ranges; the same seed gives the same object. Objects are built in a
convenient frame and then re-centred so that O is at the centre of the bounding box, z up in the
object's natural resting pose (tools lie flat, containers stand). Densities (kg/m³) are effective
bulk densities (a mug counted as solid has the density that gives a real mug's mass).
`FAMILY_PARTS` lists the parts every object of a family has.
"""

from __future__ import annotations

import math

import numpy as np

from dexdrake.objects.model import ObjectModel, Part
from dexdrake.objects.shapes import box, capsule, cylinder, ellipsoid, pose, sphere

HALF_PI = math.pi / 2
ALONG_X = (0.0, HALF_PI, 0.0)  # rpy turning a cylinder/capsule axis (+z) onto +x
ALONG_Y = (HALF_PI, 0.0, 0.0)  # rpy turning a cylinder/capsule axis (+z) onto -y (symmetric: y)

FAMILY_PARTS: dict[str, tuple[str, ...]] = {
    "hammer": ("handle", "head"),
    "mug": ("body", "handle"),
    "pan": ("pan", "handle"),
    "spray_bottle": ("bottle", "trigger_head"),
    "brush": ("handle", "bristles"),
    "drill": ("handle", "body", "battery"),
    "bottle": ("body", "cap"),
    "knife": ("handle", "blade"),
    "spatula": ("handle", "blade"),
    "box": ("body",),
    "cylinder": ("body",),
    "sphere": ("body",),
    "capsule": ("body",),
    "ellipsoid": ("body",),
    "l_shape": ("base", "upright"),
    "t_shape": ("stem", "bar"),
    "dumbbell": ("bar", "weight_a", "weight_b"),
    "cross": ("beam", "crossbeam"),
    "can": ("body",),
    "ball": ("body",),
    "banana": ("body",),
    "marker": ("body", "cap"),
    "pitcher": ("body", "handle"),
}

PART_COLORS: dict[str, tuple[float, float, float, float]] = {
    "handle": (0.55, 0.35, 0.2, 1.0),
    "head": (0.45, 0.47, 0.5, 1.0),
    "body": (0.2, 0.45, 0.75, 1.0),
    "pan": (0.15, 0.15, 0.15, 1.0),
    "bottle": (0.3, 0.7, 0.9, 1.0),
    "trigger_head": (0.9, 0.9, 0.9, 1.0),
    "bristles": (0.95, 0.8, 0.2, 1.0),
    "battery": (0.1, 0.1, 0.1, 1.0),
    "cap": (0.85, 0.2, 0.2, 1.0),
    "blade": (0.8, 0.82, 0.85, 1.0),
}
_OTHER_COLORS = ((0.3, 0.7, 0.35, 1.0), (0.85, 0.5, 0.15, 1.0), (0.6, 0.3, 0.7, 1.0), (0.9, 0.35, 0.45, 1.0))


def part(name: str, primitives, density: float, color=None) -> Part:
    """A Part with the colour of its name (or a rotating palette colour)."""
    if color is None:
        color = PART_COLORS.get(name, _OTHER_COLORS[sum(map(ord, name)) % len(_OTHER_COLORS)])
    return Part(name=name, primitives=tuple(primitives), density=float(density), color=tuple(color))


def centered(name: str, split: str, family: str, parts, **options) -> ObjectModel:
    """An ObjectModel whose frame O is moved to the centre of the parts' bounding box."""
    vertices = np.vstack([p.mesh_O().vertices for item in parts for p in item.primitives])
    centre = 0.5 * (vertices.max(axis=0) + vertices.min(axis=0))
    X_NO = pose(-centre)
    moved = [Part(name=item.name, primitives=tuple(p.moved(X_NO) for p in item.primitives),
                  density=item.density, color=item.color) for item in parts]
    return ObjectModel(name=name, split=split, parts=tuple(moved), family=family, **options)


def with_mass(parts: list[Part], mass: float) -> list[Part]:
    """The parts with their densities scaled so that the total mass is ``mass`` (kg)."""
    scale = mass / sum(item.mass() for item in parts)
    return [Part(name=item.name, primitives=item.primitives, density=item.density * scale, color=item.color)
            for item in parts]


def _u(rng: np.random.Generator, low: float, high: float) -> float:
    return float(rng.uniform(low, high))


# --- tools and household objects -------------------------------------------------------------------
def hammer(name, split, rng, *, mass=None) -> ObjectModel:
    """Handle along +x (cylinder), head a box across it (along y) at the +x end, lying flat."""
    handle_length, handle_radius = _u(rng, 0.24, 0.33), _u(rng, 0.012, 0.017)
    head_length, head_side = _u(rng, 0.09, 0.13), _u(rng, 0.022, 0.032)
    handle = part("handle", [cylinder(handle_radius, handle_length, (0.5 * handle_length, 0, 0), ALONG_X)], 700)
    head = part("head", [box((head_side, head_length, head_side),
                             (handle_length + 0.5 * head_side - 0.003, 0.015 * head_length / 0.1, 0))], 7800)
    parts = [handle, head]
    return centered(name, split, "hammer", with_mass(parts, mass) if mass else parts)


def mug(name, split, rng, *, radius=None, height=None, mass=None) -> ObjectModel:
    """A standing cylinder body with a C-shaped handle of three boxes on its +x side."""
    radius = radius or _u(rng, 0.033, 0.045)
    height = height or _u(rng, 0.08, 0.11)
    reach, bar, thickness = _u(rng, 0.025, 0.035), _u(rng, 0.008, 0.011), _u(rng, 0.012, 0.016)
    span = 0.65 * height
    arm_length = reach + 0.004  # 4 mm into the wall
    x_arm = radius + 0.5 * reach - 0.002
    body = part("body", [cylinder(radius, height, (0, 0, 0.5 * height))], 620)
    handle = part("handle", [
        box((arm_length, thickness, bar), (x_arm, 0, 0.5 * height + 0.5 * span - 0.5 * bar)),
        box((arm_length, thickness, bar), (x_arm, 0, 0.5 * height - 0.5 * span + 0.5 * bar)),
        box((bar, thickness, span - 2 * bar), (radius + reach - 0.5 * bar, 0, 0.5 * height)),
    ], 1900)
    parts = [body, handle]
    return centered(name, split, "mug", with_mass(parts, mass) if mass else parts)


def pan(name, split, rng) -> ObjectModel:
    """A shallow cylinder pan with a long handle along +x at rim height."""
    radius, depth = _u(rng, 0.075, 0.12), _u(rng, 0.03, 0.05)
    handle_length, handle_radius = _u(rng, 0.13, 0.2), _u(rng, 0.01, 0.014)
    pan_part = part("pan", [cylinder(radius, depth, (0, 0, 0.5 * depth))], 600)
    handle = part("handle", [cylinder(handle_radius, handle_length,
                                      (radius + 0.5 * handle_length - 0.005, 0, depth - handle_radius), ALONG_X)],
                  1200)
    return centered(name, split, "pan", [pan_part, handle])


def spray_bottle(name, split, rng) -> ObjectModel:
    """A standing bottle (cylinder) with a neck, a trigger head box with a nozzle and a trigger."""
    radius, height = _u(rng, 0.03, 0.042), _u(rng, 0.14, 0.19)
    neck_radius, neck_height = _u(rng, 0.012, 0.016), _u(rng, 0.02, 0.03)
    head_length, head_height, head_width = _u(rng, 0.06, 0.08), _u(rng, 0.03, 0.04), _u(rng, 0.025, 0.032)
    bottle = part("bottle", [cylinder(radius, height, (0, 0, 0.5 * height))], 950)
    z_head = height + neck_height + 0.5 * head_height
    trigger_head = part("trigger_head", [
        cylinder(neck_radius, neck_height + 0.004, (0, 0, height + 0.5 * neck_height)),
        box((head_length, head_width, head_height), (0.5 * head_length - 0.015, 0, z_head)),
        box((0.012, 0.016, 0.035), (head_length - 0.03, 0, z_head - 0.5 * head_height - 0.0175 + 0.002)),
    ], 500)
    return centered(name, split, "spray_bottle", [bottle, trigger_head])


def brush(name, split, rng) -> ObjectModel:
    """A scrub brush lying flat: a capsule handle along +x and a bristle block under its +x end."""
    handle_length, handle_radius = _u(rng, 0.1, 0.16), _u(rng, 0.011, 0.016)
    block = (_u(rng, 0.06, 0.09), _u(rng, 0.04, 0.06), _u(rng, 0.025, 0.035))
    bristles = part("bristles", [box(block, (0, 0, 0.5 * block[2]))], 450)
    handle = part("handle", [capsule(handle_radius, handle_length,
                                     (-0.5 * block[0] - 0.5 * handle_length + 0.01, 0, block[2] + handle_radius - 0.006),
                                     ALONG_X)], 750)
    return centered(name, split, "brush", [handle, bristles])


def drill(name, split, rng, *, mass=None) -> ObjectModel:
    """A pistol drill standing on its battery: body along +x on top, handle down to the battery."""
    body_length, body_height, body_width = _u(rng, 0.15, 0.2), _u(rng, 0.05, 0.065), _u(rng, 0.045, 0.06)
    handle_height, handle_depth, handle_width = _u(rng, 0.08, 0.11), _u(rng, 0.035, 0.045), _u(rng, 0.03, 0.04)
    battery = (_u(rng, 0.08, 0.1), _u(rng, 0.06, 0.075), _u(rng, 0.03, 0.045))
    x_handle = -0.25 * body_length
    battery_part = part("battery", [box(battery, (x_handle, 0, 0.5 * battery[2]))], 2200)
    handle = part("handle", [box((handle_depth, handle_width, handle_height + 0.006),
                                 (x_handle, 0, battery[2] + 0.5 * handle_height))], 1100)
    z_body = battery[2] + handle_height + 0.5 * body_height - 0.003
    body = part("body", [box((body_length, body_width, body_height), (0, 0, z_body)),
                         cylinder(0.008, 0.03, (0.5 * body_length + 0.012, 0, z_body), ALONG_X)], 1000)
    parts = [handle, body, battery_part]
    return centered(name, split, "drill", with_mass(parts, mass) if mass else parts)


def bottle(name, split, rng) -> ObjectModel:
    """A standing bottle: cylinder body, a tapered shoulder (ellipsoid), a neck, and a cap."""
    radius, height = _u(rng, 0.028, 0.045), _u(rng, 0.14, 0.22)
    neck_radius, neck_height = _u(rng, 0.011, 0.015), _u(rng, 0.015, 0.025)
    shoulder = 0.6 * radius
    body = part("body", [
        cylinder(radius, height, (0, 0, 0.5 * height)),
        ellipsoid(radius, radius, shoulder, (0, 0, height)),
        cylinder(neck_radius, neck_height + 0.004, (0, 0, height + shoulder + 0.5 * neck_height - 0.002)),
    ], 900)
    cap_height = _u(rng, 0.015, 0.022)
    cap = part("cap", [cylinder(neck_radius + 0.002, cap_height,
                                (0, 0, height + shoulder + neck_height + 0.5 * cap_height - 0.001))], 1000)
    return centered(name, split, "bottle", [body, cap])


def knife(name, split, rng) -> ObjectModel:
    """A knife lying flat: a box handle along -x, a thin box blade along +x, both on the table."""
    handle = (_u(rng, 0.09, 0.12), _u(rng, 0.018, 0.024), _u(rng, 0.015, 0.02))
    blade = (_u(rng, 0.1, 0.18), _u(rng, 0.02, 0.035), _u(rng, 0.002, 0.003))
    handle_part = part("handle", [box(handle, (-0.5 * handle[0], 0, 0.5 * handle[2]))], 900)
    blade_part = part("blade", [box((blade[0] + 0.005, blade[1], blade[2]),
                                    (0.5 * blade[0] - 0.0025, 0, 0.5 * blade[2]))], 7800)
    return centered(name, split, "knife", [handle_part, blade_part])


def spatula(name, split, rng, *, mass=None) -> ObjectModel:
    """A spatula lying flat: a capsule handle along -x, a wide thin blade along +x, both on the table."""
    handle_length, handle_radius = _u(rng, 0.16, 0.24), _u(rng, 0.008, 0.012)
    blade = (_u(rng, 0.07, 0.11), _u(rng, 0.055, 0.085), _u(rng, 0.002, 0.004))
    handle = part("handle", [capsule(handle_radius, handle_length,
                                     (-0.5 * handle_length - handle_radius + 0.004, 0, handle_radius), ALONG_X)],
                  800)
    blade_part = part("blade", [box(blade, (0.5 * blade[0], 0, 0.5 * blade[2]))], 1400)
    parts = [handle, blade_part]
    return centered(name, split, "spatula", with_mass(parts, mass) if mass else parts)


# --- plain and compound shapes ---------------------------------------------------------------------
def plain_box(name, split, rng) -> ObjectModel:
    """A box whose narrowest side is 2-12 cm, the others up to 20 cm."""
    narrow = _u(rng, 0.02, 0.12)
    sides = sorted([narrow, _u(rng, narrow, 0.16), _u(rng, narrow, 0.2)])
    size = (sides[1], sides[0], sides[2]) if rng.uniform() < 0.5 else (sides[2], sides[1], sides[0])
    return centered(name, split, "box", [part("body", [box(size)], _u(rng, 300, 900))])


def plain_cylinder(name, split, rng) -> ObjectModel:
    """A standing cylinder, diameter 2-13 cm, height 3-22 cm."""
    radius, length = _u(rng, 0.01, 0.065), _u(rng, 0.03, 0.22)
    return centered(name, split, "cylinder", [part("body", [cylinder(radius, length)], _u(rng, 300, 1000))])


def plain_sphere(name, split, rng) -> ObjectModel:
    """A ball, diameter 3-13 cm."""
    return centered(name, split, "sphere", [part("body", [sphere(_u(rng, 0.015, 0.065))], _u(rng, 150, 800))])


def plain_capsule(name, split, rng) -> ObjectModel:
    """A capsule lying along x, radius 1-4.5 cm, cylindrical length 4-16 cm."""
    radius, length = _u(rng, 0.01, 0.045), _u(rng, 0.04, 0.16)
    return centered(name, split, "capsule", [part("body", [capsule(radius, length, rpy=ALONG_X)],
                                                    _u(rng, 300, 900))])


def plain_ellipsoid(name, split, rng) -> ObjectModel:
    """An ellipsoid with semi-axes 1.5-9 cm (the shortest at most 6 cm)."""
    axes = sorted([_u(rng, 0.015, 0.06), _u(rng, 0.02, 0.07), _u(rng, 0.03, 0.09)], reverse=True)
    return centered(name, split, "ellipsoid", [part("body", [ellipsoid(*axes)], _u(rng, 300, 900))])


def l_shape(name, split, rng) -> ObjectModel:
    """Two boxes in an L: a flat base along x and an upright at its -x end."""
    thickness, width = _u(rng, 0.02, 0.04), _u(rng, 0.03, 0.06)
    base_length, upright_height = _u(rng, 0.08, 0.16), _u(rng, 0.06, 0.14)
    base = part("base", [box((base_length, width, thickness), (0.5 * base_length, 0, 0.5 * thickness))], 600)
    upright = part("upright", [box((thickness, width, upright_height),
                                   (0.5 * thickness, 0, thickness + 0.5 * upright_height - 0.002))], 600)
    return centered(name, split, "l_shape", [base, upright])


def t_shape(name, split, rng) -> ObjectModel:
    """A T lying flat: a stem along x and a bar across its +x end."""
    thickness, width = _u(rng, 0.02, 0.035), _u(rng, 0.025, 0.04)
    stem_length, bar_length = _u(rng, 0.08, 0.15), _u(rng, 0.08, 0.14)
    stem = part("stem", [box((stem_length, width, thickness), (0.5 * stem_length, 0, 0))], 650)
    bar = part("bar", [box((width, bar_length, thickness), (stem_length + 0.5 * width - 0.002, 0, 0))], 650)
    return centered(name, split, "t_shape", [stem, bar])


def dumbbell(name, split, rng) -> ObjectModel:
    """A cylinder bar along x with a ball at each end."""
    bar_radius, bar_length, ball_radius = _u(rng, 0.01, 0.018), _u(rng, 0.08, 0.14), _u(rng, 0.025, 0.04)
    bar = part("bar", [cylinder(bar_radius, bar_length, rpy=ALONG_X)], 800)
    offset = 0.5 * bar_length + ball_radius - 0.004
    weight_a = part("weight_a", [sphere(ball_radius, (offset, 0, 0))], 1500)
    weight_b = part("weight_b", [sphere(ball_radius, (-offset, 0, 0))], 1500)
    return centered(name, split, "dumbbell", [bar, weight_a, weight_b])


def cross(name, split, rng) -> ObjectModel:
    """Two crossing boxes lying flat (a plus sign); the crossbeam sits in the beam's middle."""
    thickness, width = _u(rng, 0.02, 0.035), _u(rng, 0.025, 0.04)
    length_a, length_b = _u(rng, 0.1, 0.16), _u(rng, 0.08, 0.14)
    beam = part("beam", [box((length_a, width, thickness))], 600)
    half = 0.5 * (length_b - width)
    crossbeam = part("crossbeam", [box((width, half, thickness), (0, 0.5 * (width + half) - 0.001, 0)),
                                   box((width, half, thickness), (0, -0.5 * (width + half) + 0.001, 0))], 600)
    return centered(name, split, "cross", [beam, crossbeam])


# Family name -> builder and how many training variants the library draws.
TRAINING_FAMILIES = (
    ("hammer", hammer, 5),
    ("mug", mug, 5),
    ("pan", pan, 4),
    ("spray_bottle", spray_bottle, 4),
    ("brush", brush, 4),
    ("drill", drill, 4),
    ("bottle", bottle, 5),
    ("knife", knife, 3),
    ("spatula", spatula, 3),
    ("box", plain_box, 8),
    ("cylinder", plain_cylinder, 6),
    ("sphere", plain_sphere, 4),
    ("capsule", plain_capsule, 4),
    ("ellipsoid", plain_ellipsoid, 4),
    ("l_shape", l_shape, 2),
    ("t_shape", t_shape, 2),
    ("dumbbell", dumbbell, 2),
    ("cross", cross, 2),
)
