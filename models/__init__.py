"""Robot, hand, table and object models (SDF), resolved as package://dexdrake/... (see dexdrake.paths)."""
