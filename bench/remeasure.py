"""Recompute a run's reconstruction metrics from its surface.ply and reference mesh (current rules).

Usage: python bench/remeasure.py [--band MM] [--rebuild] RUNDIR [RUNDIR ...]
--band overrides the run's [surface] section_band_mm (its job.toml holds every setting it ran with).
--rebuild extracts the measured surface again from the run's last checkpoint by the runner's own
path (ERGPIS.from_state, then run.measured_surface) with today's code, instead of reading
surface.ply: for a change that touches only the final reconstruction, not the exploration.
--features DIR also measures the features of DIR/<run folder name>.toml (today's job files, e.g.
jobs/) on that surface: their values (with --rebuild, their uncertainty and verdict as the runner
gives them; from surface.ply, which holds no model, U is left out).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from metrology.config import Job, load_job
from metrology.gpis import ERGPIS
from metrology.measure import reference_mesh
from metrology.outputs import read_points
from metrology.run import MeasuredSurface, measured_surface, surface_metrics


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--band", type=float, default=None, help="section half height (mm) instead of the run's"
    )
    ap.add_argument(
        "--rebuild", action="store_true", help="extract the surface again from checkpoint.npz"
    )
    ap.add_argument(
        "--features",
        type=Path,
        default=None,
        help="measure the features of DIR/<run name>.toml too",
    )
    ap.add_argument("runs", nargs="+", type=Path)
    args = ap.parse_args()
    for run in args.runs:
        job = Job.model_validate(tomllib.loads((run / "job.toml").read_text()))
        band = args.band if args.band is not None else job.surface.section_band_mm
        mesh = reference_mesh(job.part)
        radius = float(tomllib.loads((run / "probe.toml").read_text())["tip_radius_mm"])
        if args.rebuild:
            state = dict(np.load(run / "checkpoint.npz"))
            model = ERGPIS.from_state(job.gpis, np.random.default_rng(job.seed), state)
            surface = measured_surface(model, job, radius)
        else:
            points, normals = read_points(run / "surface.ply")
            surface = MeasuredSurface(points, normals, points, (np.nan, np.nan), len(points))
        m, _ = surface_metrics(job, mesh, surface, radius, band)
        print(
            f"{run}: CD {m.chamfer_mm2:.3f} mm², RMSD {m.rmsd_mm:.3f} mm, diameter error "
            f"{None if m.diameter_error_mm is None else round(m.diameter_error_mm, 3)} mm, "
            f"coverage {m.coverage:.1%}, {m.n_points} points"
        )
        if args.features is not None:
            _features(
                load_job(args.features / f"{run.name}.toml"),
                surface,
                model if args.rebuild else None,
            )


def _features(job, surface: MeasuredSurface, model) -> None:
    from metrology.errors import NotMeasurable
    from metrology.measure import feature_result, measure
    from metrology.results import fmt_uncertainty

    rng = np.random.default_rng([job.seed, 1])
    errors = (
        model.surface_errors(surface.centres) if model is not None else None
    )  # the contacts' scatter once
    for f in job.features:
        if model is None:
            try:
                text = f"{measure(f, surface.points, surface.normals, 0.0, rng, draws=2).value:.4f}"
            except NotMeasurable as exc:
                text = str(exc)
        else:
            r = feature_result(f, surface.points, surface.normals, errors, rng)
            u = fmt_uncertainty(r.uncertainty, r.uncertainty_lower)
            text = f"{r.measured:.4f} (U {u}) {r.verdict}"
        nominal = f.nominal_deg if f.type == "cone_angle" else f.nominal_mm
        print(
            f"    feature {f.name}: {text}"
            + (f" against nominal {nominal}" if nominal is not None else "")
        )


if __name__ == "__main__":
    main()
