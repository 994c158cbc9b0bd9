"""Reconstruction metrics against a reference mesh (paper §IV-C): Chamfer distance, RMSD, diameter
error.

The reference is the part's surface the probe could reach inside the job's workspace: points
sampled uniformly by area from the mesh, kept when the tip touching them there, centre at
p + r n (n the outward normal), (1) has its centre inside the workspace box, (2) does not
penetrate the part elsewhere (distance from that centre to the mesh >= r - REACH_TOLERANCE_MM),
and (3) lies in the free space connected, inside the box, to the job's start position (so a
block's outer wall that the box happens to include is not a target for a probe inside its
pocket). Concave corners and gaps narrower than the tip fail (2) and are excluded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from metrology.geometry import ClosestPoints, carry_to_z, check_points, min_enclosing_circle

REFERENCE_SAMPLES = 2000
REACH_TOLERANCE_MM = 0.05
REACH_VOXEL_MM = 1.0
REACH_QUERY_POINTS = 500_000  # voxel centres asked of the mesh at once


@dataclass(frozen=True)
class ReconstructionMetrics:
    """The paper's metrics of one measured surface against the part's reference."""

    chamfer_mm2: (
        float  # mean squared NN distance reconstructed -> reference + reference -> reconstructed
    )
    rmsd_mm: float  # RMS of one-sided point-to-mesh distances of the reconstructed points
    diameter_mm: float | None  # circumscribed diameter of the reconstructed section
    nominal_diameter_mm: float | None  # the reference's circumscribed diameter at that section
    diameter_error_mm: float | None  # |measured - nominal|
    coverage: float  # fraction of reference samples within 1 mm of a reconstructed point
    n_points: int
    n_reference: int

    def as_dict(self) -> dict[str, float | int | None]:
        """The metrics as results.json holds them."""
        return {
            "chamfer_mm2": self.chamfer_mm2,
            "rmsd_mm": self.rmsd_mm,
            "diameter_mm": self.diameter_mm,
            "nominal_diameter_mm": self.nominal_diameter_mm,
            "diameter_error_mm": self.diameter_error_mm,
            "coverage": self.coverage,
            "n_points": self.n_points,
            "n_reference": self.n_reference,
        }


def reference_samples(
    mesh: trimesh.Trimesh,
    workspace_min_mm,
    workspace_max_mm,
    tip_radius_mm: float,
    n: int = REFERENCE_SAMPLES,
    rng: np.random.Generator | None = None,
    start_mm=None,
) -> np.ndarray:
    """n reachable reference points (see the module docstring), uniform by area."""
    import trimesh

    rng = rng or np.random.default_rng(0)
    lo, hi = np.asarray(workspace_min_mm, float), np.asarray(workspace_max_mm, float)
    surface = ClosestPoints(mesh)
    connected = (
        _connected_free_space(surface, lo, hi, tip_radius_mm, start_mm)
        if start_mm is not None
        else None
    )
    kept: list[np.ndarray] = []
    total, batch = 0, 20 * n
    for _ in range(20):
        pts, faces = trimesh.sample.sample_surface(mesh, batch, seed=int(rng.integers(2**31)))
        centres = pts + tip_radius_mm * mesh.face_normals[faces]
        inside = np.all((centres >= lo - 1e-9) & (centres <= hi + 1e-9), axis=1)
        pts, centres = pts[inside], centres[inside]
        reach = surface.distances(centres) >= tip_radius_mm - REACH_TOLERANCE_MM
        if connected is not None:
            reach &= connected(centres)
        kept.append(pts[reach])
        total += int(reach.sum())
        if total >= n:
            break
    pts = np.concatenate(kept) if kept else np.empty((0, 3))
    if len(pts) < n:
        raise ValueError(f"only {len(pts)} reachable reference points in the workspace (need {n})")
    return pts[rng.choice(len(pts), n, replace=False)]


def _connected_free_space(surface, lo, hi, radius, start_mm):
    """A test 'is this probe centre in the free space connected to the start, inside the box?'.

    Voxels of REACH_VOXEL_MM whose centre keeps the tip off the part are labelled into
    6-connected components; the start's component, grown by one voxel (a touching centre lies on
    the boundary of the free space), is the reachable set.
    """
    from scipy import ndimage

    step = REACH_VOXEL_MM
    shape = np.maximum(np.ceil((hi - lo) / step).astype(int) + 1, 1)
    axes = [lo[i] + step * np.arange(shape[i]) for i in range(3)]
    free = np.empty(shape, dtype=bool)
    # a few x-slabs at a time: the whole grid at once took 0.4 GB on the large dome's workspace
    slabs = max(1, REACH_QUERY_POINTS // int(shape[1] * shape[2]))
    for i in range(0, shape[0], slabs):
        grid = np.stack(np.meshgrid(axes[0][i : i + slabs], *axes[1:], indexing="ij"), axis=-1)
        free[i : i + slabs] = (surface.distances(grid.reshape(-1, 3)) >= radius).reshape(
            grid.shape[:3]
        )
    labels, _ = ndimage.label(free)
    index = tuple(
        np.clip(np.round((np.asarray(start_mm, float) - lo) / step).astype(int), 0, shape - 1)
    )
    if labels[index] == 0:
        return lambda centres: np.ones(
            len(centres), dtype=bool
        )  # start not in free space: no filter
    reachable = ndimage.binary_dilation(labels == labels[index])

    def test(centres):
        ijk = np.clip(np.round((centres - lo) / step).astype(int), 0, shape - 1)
        return reachable[ijk[:, 0], ijk[:, 1], ijk[:, 2]]

    return test


def chamfer_mm2(a, b) -> float:
    """Mean squared nearest-neighbour distance a -> b plus b -> a (mm²)."""
    from scipy.spatial import cKDTree

    a, b = check_points(a, name="a"), check_points(b, name="b")
    return float(np.mean(cKDTree(b).query(a)[0] ** 2) + np.mean(cKDTree(a).query(b)[0] ** 2))


def rmsd_mm(points, mesh: trimesh.Trimesh) -> float:
    """RMS of the one-sided distances from points to the mesh surface (mm)."""
    d = ClosestPoints(mesh).distances(check_points(points))
    return float(np.sqrt(np.mean(d**2)))


def section_diameter_mm(points, z_mm: float, band_mm: float, normals=None) -> float | None:
    """Diameter of the minimum circumscribed circle of the surface's section at height z_mm.

    The points within band_mm of the plane are used. With normals, each is first carried to the
    plane along its tangent plane (up or down the surface's steepest slope), so a sloped flank
    does not widen the section by the band's height times the slope; points whose surface is
    flatter than 1:3 there are left out (the section is ill-defined where the surface is level).
    """
    p = check_points(points)
    near = np.abs(p[:, 2] - z_mm) <= band_mm
    sel = p[near]
    if normals is not None:
        carried, steep = carry_to_z(sel, check_points(normals, name="normals")[near], z_mm)
        sel = carried[steep]
    if len(sel) < 3:
        return None
    return 2 * min_enclosing_circle(sel[:, :2])[1]


def reconstruction_metrics(
    points,
    mesh: trimesh.Trimesh,
    reference,
    section_z_mm: float | None,
    nominal_diameter_mm: float | None,
    band_mm: float,
    normals=None,
) -> ReconstructionMetrics:
    """The paper's metrics of a measured surface against the part's reference.

    Parameters: points (n, 3) mm, the measured (tip-compensated) surface; mesh, the reference;
    reference (m, 3) mm, its reachable samples (`reference_samples`); section_z_mm and
    nominal_diameter_mm, the section of the diameter metric (None: no diameter); band_mm, its half
    height; normals (n, 3), optional, to carry the band's points to the plane.
    Returns: ReconstructionMetrics.
    """
    from scipy.spatial import cKDTree

    p, ref = check_points(points), check_points(reference, name="reference")
    diameter = (
        section_diameter_mm(p, section_z_mm, band_mm, normals) if section_z_mm is not None else None
    )
    error = (
        abs(diameter - nominal_diameter_mm)
        if diameter is not None and nominal_diameter_mm is not None
        else None
    )
    coverage = float(np.mean(cKDTree(p).query(ref)[0] <= 1.0))
    return ReconstructionMetrics(
        chamfer_mm2(p, ref),
        rmsd_mm(p, mesh),
        diameter,
        nominal_diameter_mm,
        error,
        coverage,
        len(p),
        len(ref),
    )
