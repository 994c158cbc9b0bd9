"""From the trained model to the measured surface and its metrics: the runner's path, and
bench/remeasure.py's when it rebuilds a run's surface from its checkpoint."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh

from metrology.config import Job
from metrology.gpis import ERGPIS, PosteriorErrors
from metrology.measure import (
    ReconstructionMetrics,
    compensate,
    nominal_section,
    reconstruction_metrics,
    reference_samples,
    remove_outliers,
)


@dataclass(frozen=True)
class MeasuredSurface:
    """S_recon compensated by the tip radius, outliers removed."""

    points: np.ndarray  # (n, 3) surface points (mm)
    normals: np.ndarray  # (n, 3) unit normals toward the material
    centres: np.ndarray  # (n, 3) the probe-centre points they came from
    band: tuple[float, float]  # (μ_min, μ_max) of eq. 6
    extracted: int  # points in the band before outlier removal


@dataclass(frozen=True)
class Reconstruction:
    """What a run reconstructed: the measured surface, the error model the features draw from,
    the metrics of results.json and the triangle mesh of surface_mesh.ply (where one was made)."""

    surface: MeasuredSurface
    errors: PosteriorErrors  # joint posterior draws over surface.points (ERGPIS.surface_errors)
    metrics: dict[str, Any]
    mesh: tuple[np.ndarray, np.ndarray] | None  # vertices (v, 3) mm, faces (f, 3); None: not made


def measured_surface(model: ERGPIS, job: Job, radius_mm: float) -> MeasuredSurface:
    """The run's measured surface from its model: S_recon extracted for an offset of the tip
    radius, compensated, statistical outliers removed."""
    part = job.part
    s = model.surface(part.workspace_min_mm, part.workspace_max_mm, offset_mm=radius_mm)
    points = compensate(s.points, s.normals, radius_mm)
    keep = remove_outliers(points, job.surface.outlier_neighbors, job.surface.outlier_std_ratio)
    return MeasuredSurface(points[keep], s.normals[keep], s.points[keep], s.band, len(points))


def surface_metrics(
    job: Job,
    mesh: trimesh.Trimesh,
    surface: MeasuredSurface,
    radius_mm: float,
    band_mm: float | None = None,
) -> tuple[ReconstructionMetrics, float | None]:
    """Reconstruction metrics of a measured surface against the reference mesh (the section band
    from the job unless given), and the section height they used (mm)."""
    part = job.part
    z, nominal = nominal_section(part, mesh, radius_mm)
    reference = reference_samples(
        mesh,
        part.workspace_min_mm,
        part.workspace_max_mm,
        radius_mm,
        rng=np.random.default_rng(job.seed),
        start_mm=part.start_mm,
    )
    band = job.surface.section_band_mm if band_mm is None else band_mm
    metrics = reconstruction_metrics(
        surface.points, mesh, reference, z, nominal, band, surface.normals
    )
    return metrics, z
