"""Adding an `ObjectModel` to a MultibodyPlant as one free rigid body.

The object is parsed from its own SDFormat text (`ObjectModel.sdf_text`), so the plant and any model
directive that loads the written SDF get the same body: collision geometries named after their parts
with Coulomb friction in their proximity properties, coloured illustration/perception visuals named
``<collision name>_visual``, and the geometry-derived spatial inertia.
"""

from __future__ import annotations

from dexdrake.errors import DexdrakeError
from dexdrake.objects.model import ObjectModel, sanitize_name


def add_object_to_plant(model: ObjectModel, plant, model_name: str | None = None):
    """Parse ``model`` into ``plant`` (not yet finalized) as ``model_name``; returns the ModelInstanceIndex."""
    from pydrake.multibody.parsing import Parser

    if plant.is_finalized():
        raise DexdrakeError("add the object before plant.Finalize()")
    name = sanitize_name(model_name) if model_name else model.name
    if plant.HasModelInstanceNamed(name):
        raise DexdrakeError(f"the plant already has a model named {name!r}; pass another model_name")
    parser = Parser(plant)
    instances = parser.AddModelsFromString(model.sdf_text(name), "sdf")
    if len(instances) != 1:
        raise DexdrakeError(f"object {model.name!r} produced {len(instances)} models, expected one")
    return instances[0]
