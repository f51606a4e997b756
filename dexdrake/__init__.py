"""dexdrake: learned dexterous grasping (DexGANGrasp) for a Kuka iiwa + Robotiq 3F hand in Drake."""

__version__ = "0.1.0"
