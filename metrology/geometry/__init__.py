"""Pure geometry: shape checks, enclosing circles, section carrying, closest points on a mesh,
where a contact is on a spherical tip, geodesic flows on an implicit surface."""

from metrology.geometry.closest import ClosestPoints
from metrology.geometry.geodesic import Geodesics, geodesics, tangent_fan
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
    "Geodesics",
    "TipContact",
    "carry_to_z",
    "check_points",
    "geodesics",
    "locate_on_sphere",
    "cross3",
    "mesh_area_mm2",
    "min_enclosing_circle",
    "norm3",
    "tangent_fan",
]
