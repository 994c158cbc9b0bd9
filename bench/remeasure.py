"""Recompute a run's reconstruction metrics from its surface.ply and reference mesh (current rules).

Usage: python bench/remeasure.py [--band MM] RUNDIR [RUNDIR ...]
--band overrides the run's [surface] section_band_mm (its job.toml holds every setting it ran with).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from metrology.job import Job
from metrology.measure import reconstruction_metrics, reference_samples
from metrology.report import _read_ply
from metrology.runner import nominal_section, reference_mesh


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--band", type=float, default=None, help="section half height (mm) instead of the run's")
    ap.add_argument("runs", nargs="+", type=Path)
    args = ap.parse_args()
    for run in args.runs:
        job = Job.model_validate(tomllib.loads((run / "job.toml").read_text()))
        band = args.band if args.band is not None else job.surface.section_band_mm
        mesh = reference_mesh(job)
        points, normals = _read_ply(run / "surface.ply", normals=True)
        radius = float(tomllib.loads((run / "probe.toml").read_text())["tip_radius_mm"])
        ref = reference_samples(mesh, job.part.workspace_min_mm, job.part.workspace_max_mm, radius,
                                rng=np.random.default_rng(job.seed), start_mm=job.part.start_mm)
        z, nominal = nominal_section(job, mesh)
        m = reconstruction_metrics(points, mesh, ref, z, nominal, band, normals)
        print(f"{run}: CD {m.chamfer_mm2:.3f} mm², RMSD {m.rmsd_mm:.3f} mm, diameter error "
              f"{m.diameter_error_mm if m.diameter_error_mm is None else round(m.diameter_error_mm, 3)} mm, "
              f"coverage {m.coverage:.0%}")


if __name__ == "__main__":
    main()
