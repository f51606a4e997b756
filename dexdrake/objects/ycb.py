"""Stand-ins for YCB objects (the paper's test objects and others) built to their real dimensions.

Dimensions (m) and masses (kg) follow the YCB object set's published table; shapes are simplified to
primitives and densities are chosen per object so that density · volume is the real mass. Plus a few
held-out variants of the procedural families, so every family the affordance tasks use is in the test
split. All of these are the library's "test" split; none shares a name with a training object.
"""

from __future__ import annotations

import numpy as np

from dexdrake.objects import families as fam
from dexdrake.objects.families import ALONG_X, centered, part, with_mass
from dexdrake.objects.shapes import box, capsule, cylinder, ellipsoid, sphere

SPLIT = "test"


def _single(name, family, primitive, mass, color=None):
    return centered(name, SPLIT, family, with_mass([fam.part("body", [primitive], 1000.0, color)], mass))


def cracker_box(name="cracker_box"):
    return _single(name, "box", box((0.06, 0.158, 0.21)), 0.411, (0.85, 0.2, 0.15, 1.0))


def sugar_box(name="sugar_box"):
    return _single(name, "box", box((0.038, 0.089, 0.175)), 0.514, (0.95, 0.9, 0.4, 1.0))


def pudding_box(name="pudding_box"):
    return _single(name, "box", box((0.035, 0.11, 0.089)), 0.187, (0.55, 0.35, 0.2, 1.0))


def gelatin_box(name="gelatin_box"):
    return _single(name, "box", box((0.028, 0.085, 0.073)), 0.097, (0.8, 0.15, 0.2, 1.0))


def potted_meat_can(name="potted_meat_can"):
    return _single(name, "box", box((0.05, 0.097, 0.082)), 0.370, (0.2, 0.3, 0.7, 1.0))


def tomato_soup_can(name="tomato_soup_can"):
    return _single(name, "can", cylinder(0.033, 0.101), 0.349, (0.8, 0.1, 0.1, 1.0))


def tuna_fish_can(name="tuna_fish_can"):
    return _single(name, "can", cylinder(0.0425, 0.033), 0.171, (0.3, 0.4, 0.8, 1.0))


def mini_soccer_ball(name="mini_soccer_ball"):
    """Diameter 0.14 m: at the limit of the hand's span."""
    return _single(name, "ball", sphere(0.07), 0.123, (0.95, 0.95, 0.95, 1.0))


def tennis_ball(name="tennis_ball"):
    return _single(name, "ball", sphere(0.0327), 0.058, (0.8, 0.9, 0.2, 1.0))


def baseball(name="baseball"):
    return _single(name, "ball", sphere(0.0375), 0.148, (0.95, 0.93, 0.88, 1.0))


def rubiks_cube(name="rubiks_cube"):
    return _single(name, "box", box((0.057, 0.057, 0.057)), 0.252, (0.2, 0.6, 0.3, 1.0))


def foam_brick(name="foam_brick"):
    return _single(name, "box", box((0.075, 0.05, 0.05)), 0.028, (0.85, 0.2, 0.2, 1.0))


def wood_block(name="wood_block"):
    return _single(name, "box", box((0.085, 0.085, 0.2)), 0.729, (0.8, 0.65, 0.45, 1.0))


def mustard_bottle(name="mustard_bottle"):
    """0.085 x 0.05 x 0.175: a flat box body, a rounded shoulder, and a cap."""
    body = part("body", [box((0.085, 0.05, 0.13), (0, 0, 0.065)),
                         ellipsoid(0.0425, 0.025, 0.02, (0, 0, 0.13))], 1000, (0.95, 0.8, 0.1, 1.0))
    cap = part("cap", [cylinder(0.012, 0.027, (0.015, 0, 0.1615))], 1000, (0.9, 0.7, 0.1, 1.0))
    return centered(name, SPLIT, "bottle", with_mass([body, cap], 0.603))


def bleach_cleanser(name="bleach_cleanser"):
    """0.098 x 0.065 x 0.25: a box body with a rounded top and an offset cap."""
    body = part("body", [box((0.098, 0.065, 0.19), (0, 0, 0.095)),
                         ellipsoid(0.049, 0.0325, 0.025, (0, 0, 0.19))], 1000, (0.95, 0.95, 0.9, 1.0))
    cap = part("cap", [cylinder(0.016, 0.04, (0.02, 0, 0.23))], 1000, (0.2, 0.4, 0.85, 1.0))
    return centered(name, SPLIT, "bottle", with_mass([body, cap], 1.131))


def mug(name="mug"):
    """YCB mug: 0.08 diameter, 0.082 tall, 0.118 kg, handle to 0.117 m overall width."""
    rng = np.random.default_rng(25)
    return fam.mug(name, SPLIT, rng, radius=0.04, height=0.082, mass=0.118)


def pitcher_base(name="pitcher_base"):
    """0.108 diameter, 0.235 tall, 0.178 kg (a thin plastic jug), with a handle."""
    radius, height = 0.054, 0.235
    body = part("body", [cylinder(radius, height, (0, 0, 0.5 * height))], 1000, (0.3, 0.5, 0.85, 1.0))
    handle = part("handle", [
        box((0.044, 0.02, 0.014), (radius + 0.02, 0, 0.2)),
        box((0.044, 0.02, 0.014), (radius + 0.02, 0, 0.07)),
        box((0.014, 0.02, 0.116), (radius + 0.035, 0, 0.135)),
    ], 1000)
    return centered(name, SPLIT, "pitcher", with_mass([body, handle], 0.178))


def power_drill(name="power_drill"):
    rng = np.random.default_rng(35)
    return fam.drill(name, SPLIT, rng, mass=0.895)


def hammer(name="hammer"):
    rng = np.random.default_rng(48)
    return fam.hammer(name, SPLIT, rng, mass=0.665)


def spatula(name="spatula"):
    rng = np.random.default_rng(33)
    return fam.spatula(name, SPLIT, rng, mass=0.0515)


def banana(name="banana"):
    """0.19 long, 0.036 thick: three capsules in an arc."""
    radius = 0.018
    pieces = [capsule(radius, 0.05, (-0.055, 0.0, 0.0), (0, 1.5708, 0.45)),
              capsule(radius, 0.05, (0.0, -0.014, 0.0), ALONG_X),
              capsule(radius, 0.05, (0.055, 0.0, 0.0), (0, 1.5708, -0.45))]
    return centered(name, SPLIT, "banana", with_mass([part("body", pieces, 1000, (0.95, 0.85, 0.2, 1.0))],
                                                     0.066))


def large_marker(name="large_marker"):
    """0.018 diameter, 0.121 long, lying along x."""
    body = part("body", [cylinder(0.009, 0.09, (0, 0, 0), ALONG_X)], 1000, (0.1, 0.1, 0.1, 1.0))
    cap = part("cap", [cylinder(0.0095, 0.031, (0.06, 0, 0), ALONG_X)], 1000, (0.1, 0.1, 0.8, 1.0))
    return centered(name, SPLIT, "marker", with_mass([body, cap], 0.0158))


def _held_out(builder, name, seed):
    return builder(name, SPLIT, np.random.default_rng(seed))


# Test split, in listing order: name -> builder (called without arguments).
TEST_OBJECTS = {
    "cracker_box": cracker_box,
    "mustard_bottle": mustard_bottle,
    "pudding_box": pudding_box,
    "mug": mug,
    "pitcher_base": pitcher_base,
    "bleach_cleanser": bleach_cleanser,
    "tomato_soup_can": tomato_soup_can,
    "mini_soccer_ball": mini_soccer_ball,
    "power_drill": power_drill,
    "hammer": hammer,
    "spatula": spatula,
    "sugar_box": sugar_box,
    "gelatin_box": gelatin_box,
    "potted_meat_can": potted_meat_can,
    "tuna_fish_can": tuna_fish_can,
    "tennis_ball": tennis_ball,
    "baseball": baseball,
    "rubiks_cube": rubiks_cube,
    "foam_brick": foam_brick,
    "wood_block": wood_block,
    "banana": banana,
    "large_marker": large_marker,
    "frying_pan": lambda: _held_out(fam.pan, "frying_pan", 9001),
    "spray_bottle": lambda: _held_out(fam.spray_bottle, "spray_bottle", 9002),
    "scrub_brush": lambda: _held_out(fam.brush, "scrub_brush", 9003),
    "water_bottle": lambda: _held_out(fam.bottle, "water_bottle", 9004),
    "kitchen_knife": lambda: _held_out(fam.knife, "kitchen_knife", 9005),
}
