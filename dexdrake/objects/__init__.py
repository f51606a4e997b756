"""Object library: procedural objects with named parts, and loaders for user mesh/URDF/SDF files.

`get_object(name_or_path)` returns an `ObjectModel` (library name, or an OBJ/STL/URDF/SDF file);
`list_objects(split)` lists the library ("train" or "test").
"""

from dexdrake.objects.library import get_object, list_objects, object_names
from dexdrake.objects.model import ObjectModel, ObjectSizeWarning, Part, hand_span

__all__ = ["ObjectModel", "ObjectSizeWarning", "Part", "get_object", "hand_span", "list_objects", "object_names"]
