"""Adding an `ObjectModel` to a MultibodyPlant as one free rigid body.

The object is parsed from its own SDFormat text (`ObjectModel.sdf_text`), so the plant and any model
directive that loads the written SDF get the same body: collision geometries named after their parts
with Coulomb friction in their proximity properties, coloured illustration/perception visuals named
``<collision name>_visual``, and the geometry-derived spatial inertia.
"""

from __future__ import annotations

from dexdrake.errors import DexdrakeError
from typing import TYPE_CHECKING

from pydrake.geometry import PerceptionProperties, RenderLabel, Role, RoleAssign
from pydrake.multibody.parsing import Parser

from dexdrake.objects.names import sanitize_name

if TYPE_CHECKING:
    from dexdrake.objects.model import ObjectModel


def add_object_to_plant(model: ObjectModel, plant, model_name: str | None = None):
    """Parse ``model`` into ``plant`` (not yet finalized) as ``model_name``; returns the ModelInstanceIndex."""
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


# Per-part render labels (`assign_part_render_labels`): object body b's part i renders with label
# PART_LABEL_BASE + PART_LABEL_STRIDE * b + i. Body labels (Drake's default: the body index) stay
# below PART_LABEL_BASE; every value stays below Drake's reserved labels (32763..32766).
PART_LABEL_BASE = 1000
PART_LABEL_STRIDE = 32


def part_render_label(body_index: int, part_index: int) -> int:
    """The render label of part ``part_index`` (in `ObjectModel.part_names`) of the body ``body_index``."""
    if not 0 <= int(part_index) < PART_LABEL_STRIDE:
        raise DexdrakeError(f"an object may have at most {PART_LABEL_STRIDE} parts with their own render label")
    label = PART_LABEL_BASE + PART_LABEL_STRIDE * int(body_index) + int(part_index)
    if label >= 32763:
        raise DexdrakeError(f"body index {body_index} is too large for a part render label")
    return label


def assign_part_render_labels(model: ObjectModel, plant, scene_graph, model_instance) -> dict[int, str]:
    """Gives each named part of ``model`` (added to ``plant`` as ``model_instance``) its own render label.

    MultibodyPlant labels every perception geometry of a body with the body index, so a camera's label
    image shows the object as one region. This replaces the ``("label", "id")`` perception property of
    each of the object's visual geometries by `part_render_label` of its part (the part of a geometry
    by its name, `ObjectModel.part_of_geometry`), in ``scene_graph``'s model: contexts created afterwards
    render the parts apart. The plant may be finalized (and its diagram built); the object model is not
    changed. Returns {label: part name}.
    """
    inspector = scene_graph.model_inspector()
    source_id = plant.get_source_id()
    (body_index,) = plant.GetBodyIndices(model_instance)
    body = plant.get_body(body_index)
    labels = {}
    for geometry_id in plant.GetVisualGeometriesForBody(body):
        properties = inspector.GetPerceptionProperties(geometry_id)
        if properties is None:
            continue
        part = model.part_of_geometry(inspector.GetName(geometry_id))
        label = part_render_label(int(body_index), model.part_names.index(part))
        relabelled = PerceptionProperties(properties)
        relabelled.UpdateProperty("label", "id", RenderLabel(label))
        # SceneGraph cannot replace perception properties in place: remove the role, assign it anew.
        scene_graph.RemoveRole(source_id, geometry_id, Role.kPerception)
        scene_graph.AssignRole(source_id, geometry_id, relabelled, RoleAssign.kNew)
        labels[label] = part
    return labels


def contacts_by_part(plant, plant_context, model: ObjectModel, object_body, toucher_geometries) -> dict[str, int]:
    """The contacts now between ``object_body`` (``model``'s body in ``plant``) and the geometries
    ``toucher_geometries`` (a set of GeometryIds, e.g. the hand's collision geometries), counted per part
    of ``model`` ({part: count}); point and hydroelastic contacts alike."""
    inspector = plant.get_geometry_query_input_port().Eval(plant_context).inspector()
    object_geometries = set(plant.GetCollisionGeometriesForBody(object_body))
    results = plant.get_contact_results_output_port().Eval(plant_context)
    pairs = []
    for i in range(results.num_point_pair_contacts()):
        pair = results.point_pair_contact_info(i).point_pair()
        pairs.append((pair.id_A, pair.id_B))
    for i in range(results.num_hydroelastic_contacts()):
        surface = results.hydroelastic_contact_info(i).contact_surface()
        pairs.append((surface.id_M(), surface.id_N()))
    counts: dict[str, int] = {}
    for id_a, id_b in pairs:
        for mine, other in ((id_a, id_b), (id_b, id_a)):
            if mine in object_geometries and other in toucher_geometries:
                part = model.part_of_geometry(inspector.GetName(mine))
                counts[part] = counts.get(part, 0) + 1
    return counts
