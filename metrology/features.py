"""The features of a job's [[features]] measured on the reconstructed surface, with uncertainty and verdict.

Uncertainty (Monte Carlo): each draw resamples the region's points with replacement (the sampling
of the surface) and moves every point along its normal by N(0, σ_i²), σ_i the R-GPIS posterior
standard deviation converted to a distance (σ_μ / |∇μ|); the feature is refitted per draw. The
standard uncertainty u is the standard deviation over the draws, U = 2u (k = 2). It covers the
reconstruction's random effects; tip-radius and arm-calibration effects are not included.
Verdict (ISO 14253-1): `pass` when measured ± U lies inside the tolerance zone, `fail` when it lies
wholly outside, otherwise `indeterminate`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from metrology.fit import fit_circle, fit_cone, fit_cylinder, fit_plane, fit_sphere
from metrology.geometry import check_points
from metrology.results import FeatureResult

DRAWS = 30
COVERAGE_K = 2.0
FORM_TYPES = ("roundness", "cylindricity", "flatness", "sphericity")
MIN_POINTS = 8


@dataclass(frozen=True)
class Measurement:
    value: float  # in the feature's unit (mm, or deg for cone angles)
    u: float  # standard uncertainty
    n_points: int

    @property
    def U(self) -> float:  # noqa: N802 - the metrology symbol
        return COVERAGE_K * self.u


def select(points, normals, region) -> np.ndarray:
    """Mask of the points in a region: a box, a z band, and/or normals near a direction."""
    p = check_points(points)
    keep = np.ones(len(p), dtype=bool)
    if region.box_min_mm is not None:
        keep &= np.all((p >= np.asarray(region.box_min_mm)) & (p <= np.asarray(region.box_max_mm)), axis=1)
    if region.z_min_mm is not None:
        keep &= p[:, 2] >= region.z_min_mm
    if region.z_max_mm is not None:
        keep &= p[:, 2] <= region.z_max_mm
    if region.normal is not None:
        direction = np.asarray(region.normal, float) / np.linalg.norm(region.normal)
        keep &= check_points(normals, name="normals") @ direction >= np.cos(np.radians(region.max_angle_deg))
    return keep


def value(feature, points: np.ndarray, normals: np.ndarray, second: np.ndarray | None = None,
          second_normals: np.ndarray | None = None) -> float:
    """One evaluation of a feature on its region's points (and region_to's, for depth)."""
    kind, geometry, method = feature.type, feature.fit_geometry, feature.method
    if kind == "cone_angle":
        return fit_cone(points, normals).angle_deg
    if kind == "depth":
        a, b = fit_plane(points), fit_plane(second)
        return float(abs((b.point - a.point) @ a.normal))
    if kind == "flatness":
        return fit_plane(points, "min_zone" if method == "min_zone" else "lsq").form
    fit = _fit(geometry, method, points, normals)
    if kind == "diameter":
        return fit.diameter
    if kind in FORM_TYPES:
        return fit.form
    if kind == "position":
        centre = _centre(geometry, fit, points)
        return float(np.linalg.norm(centre - np.asarray(feature.nominal_position_mm)))
    raise ValueError(f"unknown feature type {kind!r}")


def _fit(geometry, method, points, normals):
    if geometry == "circle":
        return fit_circle(points[:, :2], method)
    if geometry == "sphere":
        return fit_sphere(points, method)
    if geometry == "cylinder":
        return fit_cylinder(points, method, normals=normals)
    raise ValueError(f"geometry {geometry!r} has no size or form here")


def _centre(geometry, fit, points) -> np.ndarray:
    if geometry == "circle":
        return np.r_[fit.centre, points[:, 2].mean()]
    if geometry == "sphere":
        return fit.centre
    return fit.point


def measure(feature, points, normals, sigma_mm, rng: np.random.Generator, draws: int = DRAWS) -> Measurement | str:
    """Value and standard uncertainty of a feature; a string says why it could not be measured."""
    p, n = check_points(points), check_points(normals, name="normals")
    sigma = np.broadcast_to(np.asarray(sigma_mm, dtype=np.float64), (len(p),))
    mask = select(p, n, feature.region)
    sel = [(p[mask], n[mask], sigma[mask])]
    if feature.type == "depth":
        mask_to = select(p, n, feature.region_to)
        sel.append((p[mask_to], n[mask_to], sigma[mask_to]))
    for pts, _, _ in sel:
        if len(pts) < MIN_POINTS:
            return f"only {len(pts)} reconstructed points in the region (need {MIN_POINTS})"

    def evaluate(sets):
        args = [sets[0][0], sets[0][1]] + ([sets[1][0], sets[1][1]] if len(sets) > 1 else [])
        return value(feature, *args)

    try:
        measured = evaluate(sel)
        samples = []
        for _ in range(draws):
            drawn = []
            for pts, nrm, sig in sel:
                idx = rng.integers(0, len(pts), len(pts))
                drawn.append((pts[idx] + (rng.normal(size=len(idx)) * sig[idx])[:, None] * nrm[idx], nrm[idx], sig))
            samples.append(evaluate(drawn))
    except (ValueError, np.linalg.LinAlgError) as exc:
        return f"fit failed: {exc}"
    return Measurement(float(measured), float(np.std(samples, ddof=1)), int(mask.sum()))


def decide(measured: float, U: float, nominal: float, tol_plus: float, tol_minus: float | None) -> str:  # noqa: N803
    """ISO 14253-1 conformance: pass inside the zone shrunk by U, fail outside it grown by U."""
    upper = nominal + tol_plus
    lower = nominal - tol_minus if tol_minus is not None else -np.inf
    if lower + U <= measured <= upper - U:
        return "pass"
    if measured > upper + U or measured < lower - U:
        return "fail"
    return "indeterminate"


def feature_result(feature, points, normals, sigma_mm, rng: np.random.Generator, draws: int = DRAWS) -> FeatureResult:
    """Measure one job feature and judge it against its tolerance."""
    angular = feature.type == "cone_angle"
    unit = "deg" if angular else "mm"
    tol_plus = feature.tol_plus_deg if angular else feature.tol_plus_mm
    tol_minus = feature.tol_minus_deg if angular else feature.tol_minus_mm
    if feature.type in FORM_TYPES or feature.type == "position":
        nominal, tol_minus = 0.0, None
    else:
        nominal = feature.nominal_deg if angular else feature.nominal_mm
    m = measure(feature, points, normals, sigma_mm, rng, draws)
    if isinstance(m, str):
        return FeatureResult(feature.name, feature.type, feature.fit_geometry, feature.method, unit, nominal, None,
                             None, tol_plus, tol_minus, None, "not_measured", m)
    return FeatureResult(feature.name, feature.type, feature.fit_geometry, feature.method, unit, nominal, m.value,
                         m.value - nominal, tol_plus, tol_minus, m.U, decide(m.value, m.U, nominal, tol_plus, tol_minus),
                         f"{m.n_points} points")
