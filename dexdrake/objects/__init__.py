"""Object library: procedural objects with named parts, and loaders for user mesh/URDF/SDF files."""
