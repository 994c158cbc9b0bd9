"""The part's nominal: its reference mesh (a benchmark generator's, or a file's) and the nominal
circumscribed diameter of its section."""

from __future__ import annotations

import trimesh

from metrology.config import PartSection
from metrology.errors import MetrologyError
from metrology.measure.metrics import section_diameter_mm
from metrology.parts import PARTS

SECTION_BAND_MM = 1e-6  # a mesh's own section lies in its plane: no band to carry across


def reference_mesh(part: PartSection) -> trimesh.Trimesh:
    """The part's reference mesh (mm): the generator's, or the file's (which must be closed)."""
    if part.generator is not None:
        return PARTS[part.generator].mesh(part.params)
    mesh = trimesh.load(part.mesh, force="mesh")
    if not mesh.is_watertight:
        raise MetrologyError(
            f"{part.mesh}: the part mesh is not watertight (the simulator needs a closed surface)"
        )
    return mesh


def nominal_section(part: PartSection, mesh: trimesh.Trimesh) -> tuple[float | None, float | None]:
    """The section height of the diameter metric and the reference's circumscribed diameter there
    (mm); a part from a file without `section_z_mm` has neither."""
    if part.generator is not None:
        spec = PARTS[part.generator]
        p = spec.params(part.params)
        z = part.section_z_mm if part.section_z_mm is not None else spec.section_z(p)
        return z, spec.nominal_diameter_mm(p, z)
    if part.section_z_mm is None:
        return None, None
    section = mesh.section(plane_origin=[0, 0, part.section_z_mm], plane_normal=[0, 0, 1])
    if section is None:
        return part.section_z_mm, None
    return part.section_z_mm, section_diameter_mm(
        section.vertices, part.section_z_mm, SECTION_BAND_MM
    )
