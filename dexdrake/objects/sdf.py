"""SDFormat text for an `ObjectModel`: one link whose collisions and visuals carry the part names.

The link is the body frame O. Its ``<inertial>`` holds the object's mass, its centre of mass (pose in O)
and its central inertia expressed in O. Each collision has Drake proximity properties (Coulomb friction;
point contact uses them as they are); each visual is named ``<collision name>_visual`` and coloured by
its part.
"""

from __future__ import annotations

from xml.sax.saxutils import escape

from typing import TYPE_CHECKING

from dexdrake.objects.names import VISUAL_SUFFIX

if TYPE_CHECKING:
    from dexdrake.objects.model import ObjectModel


def _collision(name: str, primitive, mu_static: float, mu_dynamic: float) -> str:
    return (f"      <collision name=\"{name}\">\n"
            f"        <pose>{primitive.sdf_pose()}</pose>\n"
            f"        {primitive.sdf_geometry()}\n"
            f"        <drake:proximity_properties>\n"
            f"          <drake:mu_static>{mu_static:.6g}</drake:mu_static>\n"
            f"          <drake:mu_dynamic>{mu_dynamic:.6g}</drake:mu_dynamic>\n"
            f"        </drake:proximity_properties>\n"
            f"      </collision>\n")


def _visual(name: str, pose_text: str, geometry_text: str, color) -> str:
    rgba = " ".join(f"{c:.4g}" for c in color)
    return (f"      <visual name=\"{name}\">\n"
            f"        <pose>{pose_text}</pose>\n"
            f"        {geometry_text}\n"
            f"        <material><diffuse>{rgba}</diffuse><ambient>{rgba}</ambient></material>\n"
            f"      </visual>\n")


def object_sdf(model: ObjectModel, model_name: str) -> str:
    """The SDFormat 1.9 text of ``model`` as a model named ``model_name``."""
    mass = model.mass_properties()
    inertia = mass.I_SScm_O
    com = " ".join(f"{v:.9g}" for v in mass.p_OScm)
    lines = [
        "<?xml version=\"1.0\"?>\n",
        "<sdf version=\"1.9\" xmlns:drake=\"http://drake.mit.edu\">\n",
        f"  <model name=\"{escape(model_name)}\">\n",
        f"    <link name=\"{escape(model.body_name)}\">\n",
        "      <inertial>\n",
        f"        <pose>{com} 0 0 0</pose>\n",
        f"        <mass>{mass.mass:.9g}</mass>\n",
        "        <inertia>\n",
        f"          <ixx>{inertia[0, 0]:.9g}</ixx><ixy>{inertia[0, 1]:.9g}</ixy>"
        f"<ixz>{inertia[0, 2]:.9g}</ixz>\n",
        f"          <iyy>{inertia[1, 1]:.9g}</iyy><iyz>{inertia[1, 2]:.9g}</iyz>"
        f"<izz>{inertia[2, 2]:.9g}</izz>\n",
        "        </inertia>\n",
        "      </inertial>\n",
    ]
    for part in model.parts:
        for geometry_name, primitive in zip(part.geometry_names(), part.primitives):
            lines.append(_collision(geometry_name, primitive, model.mu_static, model.mu_dynamic))
        if part.visual_file is not None:
            geometry_text = f"<geometry><mesh><uri>file://{part.visual_file}</uri></mesh></geometry>"
            lines.append(_visual(part.name + VISUAL_SUFFIX, "0 0 0 0 0 0", geometry_text, part.color))
            continue
        for geometry_name, primitive in zip(part.geometry_names(), part.primitives):
            lines.append(_visual(geometry_name + VISUAL_SUFFIX, primitive.sdf_pose(),
                                 primitive.sdf_geometry(), part.color))
    lines += ["    </link>\n", "  </model>\n", "</sdf>\n"]
    return "".join(lines)
