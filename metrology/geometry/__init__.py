"""Pure geometry: shape checks, enclosing circles, section carrying, closest points on a mesh."""

from metrology.geometry.closest import ClosestPoints
from metrology.geometry.primitives import (
    carry_to_z,
    check_points,
    cross3,
    mesh_area_mm2,
    min_enclosing_circle,
    norm3,
)

__all__ = [
    "ClosestPoints",
    "carry_to_z",
    "check_points",
    "cross3",
    "mesh_area_mm2",
    "min_enclosing_circle",
    "norm3",
]
