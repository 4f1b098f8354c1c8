"""Package data: the car URDF and the shipped model checkpoint (found with importlib.resources)."""
