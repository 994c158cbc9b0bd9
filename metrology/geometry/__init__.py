"""Pure geometry: shape checks, enclosing circles, section carrying, closest points on a mesh,
where a contact is on a spherical tip."""

from metrology.geometry.closest import ClosestPoints
from metrology.geometry.intrinsic import TipContact, locate_on_sphere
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
    "TipContact",
    "carry_to_z",
    "check_points",
    "locate_on_sphere",
    "cross3",
    "mesh_area_mm2",
    "min_enclosing_circle",
    "norm3",
]
