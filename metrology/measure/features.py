"""The features of a job's [[features]] measured on the reconstructed surface, with uncertainty and
verdict.

Uncertainty (Monte Carlo): each draw moves the region's points along their normals by one sample of
the surface's error and resamples them with replacement (the sampling of the surface); the feature
is refitted per draw. The error samples come from a `SurfaceErrors`: in a run, the R-GPIS joint
posterior over the points (`ERGPIS.surface_errors`: errors correlated along the surface over about a
length scale, as the reconstruction's are, and inflated where the contacts' own errors are
correlated along the strokes, which the GP does not model: `ERGPIS.contact_scatter`); given a σ
(mm), independent N(0, σ²) per point. The standard uncertainty u is the standard deviation over the
draws, U = 2u (k = 2). It covers the reconstruction's random effects; tip-radius and arm-calibration
effects are not included.

Extreme-value features are biased by noise, on a known side: form (roundness, cylindricity,
flatness, sphericity) is a peak-to-valley, so noise on a perfect feature shows as form; a
minimum-circumscribed diameter grows with it and a maximum-inscribed one shrinks. The same draws
applied to the region's points moved onto the fitted ideal feature give that bias b (for form the
noise floor: the form a perfect feature shows through this reconstruction), and the interval
reaches |b| further on the side the truth can lie: [value - U - b, value + U] for b > 0 (ISO
15530-3 adds an uncorrected bias to U; here on that side only). At most JOINT_POINTS of a region's
points (a random subset) carry the draws; the value uses them all.
Verdict (ISO 14253-1): `pass` when the interval [value - U_lower, value + U_upper] lies inside the
tolerance zone, `fail` when it lies wholly outside, otherwise `indeterminate`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Protocol, runtime_checkable

import numpy as np

from metrology.config import FeatureSection, RegionSection
from metrology.errors import NotMeasurable
from metrology.geometry import carry_to_z, check_points
from metrology.measure.fit import fit_circle, fit_cone, fit_cylinder, fit_plane, fit_sphere
from metrology.results import FeatureResult

DRAWS = 30
COVERAGE_K = 2.0
FORM_TYPES = ("roundness", "cylindricity", "flatness", "sphericity")
EXTREME_SIZES = ("min_circumscribed", "max_inscribed")  # diameter fits on a region's extreme points
MIN_POINTS = 8
# a region's points that carry the Monte-Carlo draws, at most (a joint posterior over n costs n²)
JOINT_POINTS = 2000


@runtime_checkable
class SurfaceErrors(Protocol):
    """Samples of the reconstructed surface's error at its points, along their normals."""

    def draws(self, indices: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, len(indices)) displacements (mm) of the points with these indices, one row a draw."""
        ...


class IndependentErrors:
    """Errors independent from point to point, N(0, σ²) with σ (mm) one value or one per point."""

    def __init__(self, sigma_mm):
        self.sigma_mm = np.asarray(sigma_mm, dtype=np.float64)

    def draws(self, indices: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, len(indices)) independent N(0, σ²) displacements (mm)."""
        sigma = self.sigma_mm if self.sigma_mm.ndim == 0 else self.sigma_mm[indices]
        return rng.normal(size=(n, len(indices))) * sigma


@dataclass(frozen=True)
class Measurement:
    """A feature's value, its standard uncertainty and the bias of extreme-value features."""

    value: float  # in the feature's unit (mm, or deg for cone angles)
    u: float  # standard uncertainty
    n_points: int
    bias: float = 0.0  # extreme-value features: how the same errors move a perfect feature's value

    @property
    def U(self) -> float:  # noqa: N802 - the metrology symbol
        return COVERAGE_K * self.u

    @property
    def U_upper(self) -> float:  # noqa: N802
        """How far the interval reaches above the value: U, and a negative bias's size."""
        return self.U + max(-self.bias, 0.0)

    @property
    def U_lower(self) -> float:  # noqa: N802
        """How far the interval reaches below the value: U, and a positive bias (form's noise
        floor)."""
        return self.U + max(self.bias, 0.0)


def biased(feature: FeatureSection) -> bool:
    """Whether noise moves the feature's value one way: form, and diameters on extreme points."""
    return feature.type in FORM_TYPES or (
        feature.type == "diameter" and feature.method in EXTREME_SIZES
    )


def select(points, normals, region: RegionSection) -> np.ndarray:
    """Mask (n,) of the points (n, 3) mm in a region: a box, a z band, and/or normals (n, 3) near
    a direction."""
    p = check_points(points)
    keep = np.ones(len(p), dtype=bool)
    if region.box_min_mm is not None:
        keep &= np.all(
            (p >= np.asarray(region.box_min_mm)) & (p <= np.asarray(region.box_max_mm)), axis=1
        )
    if region.z_min_mm is not None:
        keep &= p[:, 2] >= region.z_min_mm
    if region.z_max_mm is not None:
        keep &= p[:, 2] <= region.z_max_mm
    if region.normal is not None:
        direction = np.asarray(region.normal, float) / np.linalg.norm(region.normal)
        keep &= check_points(normals, name="normals") @ direction >= np.cos(
            np.radians(region.max_angle_deg)
        )
    return keep


def value(
    feature: FeatureSection,
    points: np.ndarray,
    normals: np.ndarray,
    second: np.ndarray | None = None,
    second_normals: np.ndarray | None = None,
) -> float:
    """One evaluation of a feature on its region's points (and region_to's, for depth)."""
    kind, geometry, method = feature.type, feature.fit_geometry, feature.method
    if kind == "cone_angle":
        return fit_cone(points, normals).angle_deg
    if kind == "depth":
        a, b = fit_plane(points), fit_plane(second)
        return float(abs((b.point - a.point) @ a.normal))
    if kind == "flatness":
        return fit_plane(points, "min_zone" if method == "min_zone" else "lsq").form
    if feature.section_z_mm is not None:  # a circle in the section plane
        carried, steep = carry_to_z(points, normals, feature.section_z_mm)
        points, normals = carried[steep], normals[steep]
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


def ideal(feature: FeatureSection, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """A form or diameter feature's points moved onto its fitted ideal geometry (circle, cylinder,
    sphere or plane). A circle in a section plane is fitted to the carried points, and each point
    moves as its carried one must (points too flat to carry stay where they are)."""
    if feature.type == "flatness":
        fit = fit_plane(points, "min_zone" if feature.method == "min_zone" else "lsq")
        return points - np.outer(fit.residuals, fit.normal)
    geometry = feature.fit_geometry
    q, use = points, np.ones(len(points), dtype=bool)
    if feature.section_z_mm is not None:
        q, use = carry_to_z(points, normals, feature.section_z_mm)
    fit = _fit(geometry, feature.method, q[use], normals[use])
    if geometry == "circle":
        radial = np.c_[q[use, :2] - fit.centre, np.zeros(int(use.sum()))]
    elif geometry == "sphere":
        radial = q[use] - fit.centre
    else:
        d = q[use] - fit.point
        radial = d - np.outer(d @ fit.axis, fit.axis)
    radial /= np.maximum(np.linalg.norm(radial, axis=1), 1e-12)[:, None]
    out = points.copy()
    out[use] -= fit.residuals[:, None] * radial
    return out


def measure(
    feature: FeatureSection, points, normals, errors, rng: np.random.Generator, draws: int = DRAWS
) -> Measurement:
    """Value and standard uncertainty of a feature; NotMeasurable says why it could not be measured.

    errors: a SurfaceErrors, or σ (mm, one value or one per point) for independent errors."""
    p, n = check_points(points), check_points(normals, name="normals")
    if not isinstance(errors, SurfaceErrors):
        errors = IndependentErrors(errors)
    regions = [np.flatnonzero(select(p, n, feature.region))]
    if feature.type == "depth":
        assert feature.region_to is not None, "the job schema requires region_to for depth"
        regions.append(np.flatnonzero(select(p, n, feature.region_to)))
    for idx in regions:
        if len(idx) < MIN_POINTS:
            raise NotMeasurable(
                f"only {len(idx)} reconstructed points in the region (need {MIN_POINTS})"
            )

    def evaluate(sets):
        return value(feature, *[a for pts, nrm in sets for a in (pts, nrm)])

    try:
        measured = evaluate([(p[idx], n[idx]) for idx in regions])
        subsets = [
            idx
            if len(idx) <= JOINT_POINTS
            else np.sort(rng.choice(idx, JOINT_POINTS, replace=False))
            for idx in regions
        ]
        union, where = np.unique(
            np.concatenate(subsets), return_inverse=True
        )  # one joint draw over all regions
        shifts = errors.draws(union, draws, rng)
        columns = np.split(where, np.cumsum([len(s) for s in subsets])[:-1])
        samples = []
        for d in range(draws):
            drawn = []
            for s, col in zip(subsets, columns, strict=True):
                boot = rng.integers(0, len(s), len(s))
                drawn.append((p[s[boot]] + shifts[d, col[boot]][:, None] * n[s[boot]], n[s[boot]]))
            samples.append(evaluate(drawn))
        bias = 0.0
        if biased(
            feature
        ):  # the same errors on a perfect feature, every point of the subset (the value uses all)
            s, col = subsets[0], columns[0]
            on_ideal = ideal(feature, p[s], n[s])
            perfect = [
                evaluate([(on_ideal + shifts[d, col][:, None] * n[s], n[s])]) for d in range(draws)
            ]
            bias = float(np.mean(perfect)) - evaluate([(on_ideal, n[s])])
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise NotMeasurable(f"fit failed: {exc}") from None
    m = Measurement(
        float(measured), float(np.std(samples, ddof=1)), sum(len(idx) for idx in regions), bias
    )
    _check_determined(feature, m, [p[idx] for idx in regions])
    return m


def _check_determined(feature: FeatureSection, m: Measurement, regions: list[np.ndarray]) -> None:
    """NotMeasurable when the interval is wider than what it measures (U larger than the region
    itself, or than a right angle for a cone): no verdict can come from such a value (issue 24:
    U = 5,483.57 mm on a bore's diameter)."""
    reach = max(m.U_upper, m.U_lower)
    if not np.isfinite(reach):
        raise NotMeasurable(f"the uncertainty is not finite ({reach})")
    if feature.type == "cone_angle":
        if reach > 90.0:
            raise NotMeasurable(f"U = {reach:.1f} deg: the reconstruction does not fix the angle")
        return
    size = max(float(np.linalg.norm(np.ptp(r, axis=0))) for r in regions)
    if reach > size:
        raise NotMeasurable(
            f"U = {reach:.3f} mm is larger than the region itself ({size:.1f} mm across): the "
            "reconstruction there does not determine the feature"
        )


def decide(
    measured: float,
    U: float,
    nominal: float,
    tol_plus: float,
    tol_minus: float | None,  # noqa: N803
    U_lower: float | None = None,
) -> str:  # noqa: N803
    """ISO 14253-1 conformance of the interval [measured - U_lower, measured + U] (U_lower = U
    unless given): pass inside the tolerance zone, fail wholly outside it, otherwise
    indeterminate."""
    below = U if U_lower is None else U_lower
    upper = nominal + tol_plus
    lower = nominal - tol_minus if tol_minus is not None else -np.inf
    if lower + below <= measured <= upper - U:
        return "pass"
    if measured - below > upper or measured + U < lower:
        return "fail"
    return "indeterminate"


def feature_result(
    feature: FeatureSection, points, normals, errors, rng: np.random.Generator, draws: int = DRAWS
) -> FeatureResult:
    """Measure one job feature and judge it against its tolerance.

    Parameters: feature, the job's [[features]] entry; points, normals (n, 3): the measured
    surface (mm) and its unit normals toward the material; errors, a SurfaceErrors over those
    points, or σ (mm) for independent errors; rng, the Monte-Carlo stream; draws, their number.
    Returns: a FeatureResult in the feature's unit (mm, or deg for cone angles), `not_measured`
    with the reason when the region has too few points or the fit fails.
    """
    angular = feature.type == "cone_angle"
    unit = "deg" if angular else "mm"
    tol_plus = feature.tol_plus_deg if angular else feature.tol_plus_mm
    tol_minus = feature.tol_minus_deg if angular else feature.tol_minus_mm
    nominal: float | None = feature.nominal_deg if angular else feature.nominal_mm
    if feature.type in FORM_TYPES or feature.type == "position":
        nominal, tol_minus = 0.0, None
    assert nominal is not None and tol_plus is not None, "the job schema requires both"
    result = partial(
        FeatureResult,
        feature.name,
        feature.type,
        feature.fit_geometry,
        feature.method,
        unit,
        nominal,
        tol_plus=tol_plus,
        tol_minus=tol_minus,
    )
    try:
        m = measure(feature, points, normals, errors, rng, draws)
    except NotMeasurable as exc:
        return result(None, None, uncertainty=None, verdict="not_measured", note=str(exc))
    note = f"{m.n_points} points"
    if feature.type in FORM_TYPES:
        note += (
            f"; noise floor {m.bias:.4f} {unit} (the form a perfect feature shows through this "
            "reconstruction)"
        )
    elif biased(feature):
        note += (
            f"; bias {m.bias:+.4f} {unit} (how this reconstruction's noise moves a perfect "
            f"feature's {feature.method.replace('_', ' ')} diameter)"
        )
    return result(
        m.value,
        m.value - nominal,
        uncertainty=m.U_upper,
        verdict=decide(m.value, m.U_upper, nominal, tol_plus, tol_minus, m.U_lower),
        note=note,
        uncertainty_lower=m.U_lower if biased(feature) else None,
    )
