"""A synthetic partial view for the benchmarks and the scene check (pure numpy: no torch, no pydrake)."""

from __future__ import annotations

import numpy as np


def synthetic_cloud(num_points: int = 2000, seed: int = 0) -> np.ndarray:
    """(num_points, 3) points on the three camera-facing faces of a 6 x 8 x 12 cm box, 0.6 m ahead of a camera (m)."""
    rng = np.random.default_rng(seed)
    half = np.array([0.03, 0.04, 0.06])
    points = rng.uniform(-half, half, size=(num_points, 3))
    face = rng.integers(0, 3, size=num_points)
    points[np.arange(num_points), face] = -half[face]  # the faces towards the camera (-x, -y, -z)
    points += rng.normal(scale=0.001, size=points.shape)
    return points + np.array([0.05, -0.02, 0.6])
