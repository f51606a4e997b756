"""Drake LeafSystems of the grasp pipeline, one per module (installed as dexdrake.systems)."""
