"""Geometry: rotations, the pinhole + distortion camera model, the tunnel's shape."""

from fbtrack.geometry.camera import Camera, project_points
from fbtrack.geometry.rotation import look_at_rotation, rodrigues, rotation_from_tilt

__all__ = ["Camera", "look_at_rotation", "project_points", "rodrigues", "rotation_from_tilt"]
