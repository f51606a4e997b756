"""Mass properties of a rigid object built from primitives, each with its own density.

The composite is the sum of the primitives' masses; its inertia is the sum of each primitive's
central inertia (rotated into O) shifted to the composite centre of mass by the parallel-axis theorem.
Overlapping primitives are counted twice; the procedural objects keep overlaps to a few millimetres.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.multibody.tree import RotationalInertia, SpatialInertia

from dexdrake.errors import DexdrakeError


@dc.dataclass(frozen=True, eq=False)
class MassProperties:
    """``mass`` (kg), centre of mass ``p_OScm`` (m, in O), ``I_SScm_O`` (kg·m², about Scm, in O)."""

    mass: float
    p_OScm: np.ndarray
    I_SScm_O: np.ndarray

    def is_valid(self) -> bool:
        """Positive finite mass, symmetric positive semi-definite inertia obeying the triangle inequality."""
        if not (np.isfinite(self.mass) and self.mass > 0.0):
            return False
        inertia = np.asarray(self.I_SScm_O)
        if inertia.shape != (3, 3) or not np.all(np.isfinite(inertia)):
            return False
        if not np.allclose(inertia, inertia.T, atol=1e-12 + 1e-9 * np.abs(inertia).max()):
            return False
        moments = np.linalg.eigvalsh(inertia)
        tolerance = 1e-9 * max(moments.max(), 1e-15)
        if moments.min() < -tolerance:
            return False
        a, b, c = moments
        return bool(a + b >= c - tolerance and a + c >= b - tolerance and b + c >= a - tolerance)

    def with_mass(self, mass: float) -> "MassProperties":
        """The same shape with another total mass (inertia scaled in proportion)."""
        return MassProperties(mass, self.p_OScm.copy(), self.I_SScm_O * (mass / self.mass))

    def spatial_inertia(self):
        """Drake SpatialInertia of the body about its frame origin (O), expressed in O."""
        inertia = self.I_SScm_O
        rotational = RotationalInertia(inertia[0, 0], inertia[1, 1], inertia[2, 2],
                                       inertia[0, 1], inertia[0, 2], inertia[1, 2])
        return SpatialInertia.MakeFromCentralInertia(self.mass, self.p_OScm, rotational)


def shift_to_point(mass: float, I_SScm: np.ndarray, p_ScmQ: np.ndarray) -> np.ndarray:
    """Parallel axis: inertia about a point Q at p_ScmQ from the centre of mass (same frame)."""
    p = np.asarray(p_ScmQ, dtype=float)
    return I_SScm + mass * (np.dot(p, p) * np.eye(3) - np.outer(p, p))


def composite(items) -> MassProperties:
    """Mass properties of primitives with densities: ``items`` is an iterable of (Primitive, kg/m³)."""
    masses, centres, inertias = [], [], []
    for primitive, density in items:
        if not (np.isfinite(density) and density > 0.0):
            raise DexdrakeError(f"density must be positive, got {density} kg/m³")
        masses.append(density * primitive.volume())
        centres.append(primitive.center_of_mass_O())
        inertias.append(primitive.central_inertia_O(density))
    if not masses:
        raise DexdrakeError("an object needs at least one collision primitive")
    masses = np.asarray(masses)
    total = float(masses.sum())
    if not total > 0.0:
        raise DexdrakeError("the object's collision geometry has zero volume")
    p_OScm = (masses[:, None] * np.asarray(centres)).sum(axis=0) / total
    I_SScm_O = np.zeros((3, 3))
    for mass, centre, inertia in zip(masses, centres, inertias):
        I_SScm_O += shift_to_point(mass, inertia, p_OScm - centre)
    return MassProperties(total, p_OScm, 0.5 * (I_SScm_O + I_SScm_O.T))
