"""The contacts as evidence (issue 24): their errors, their misfit to the reconstruction, features
fitted to them, edges kept off, and the reconstruction's bias in U when fitted to the surface."""

import numpy as np
import pytest

from metrology.config import FeatureSection, MeasureSection
from metrology.measure import (
    ContactErrors,
    IndependentErrors,
    PointSet,
    ResidualField,
    along_the_fit,
    feature_result,
    measure,
)
from metrology.run import MeasuredSurface, contact_evidence, reconstruction_warnings
from tests.samples import bore_data, explore

RULES = MeasureSection()
DIAMETER = FeatureSection(
    name="bore",
    type="diameter",
    geometry="cylinder",
    nominal_mm=46.0,
    tol_plus_mm=0.1,
    tol_minus_mm=0.1,
    region={"z_min_mm": -16.0, "z_max_mm": -11.0},
)


def _wall(rng, n, radius=23.0, z=(-20.0, -10.0), noise=0.0):
    """Points on a bore wall with their normals toward the material (outward)."""
    th, zz = rng.uniform(0, 2 * np.pi, n), rng.uniform(*z, n)
    normals = np.c_[np.cos(th), np.sin(th), 0 * zz]
    return np.c_[radius * np.cos(th), radius * np.sin(th), zz] + noise * rng.normal(size=(n, 1)) * (
        normals
    ), normals


def _stepped_surface(rng, n=6000, bend_mm=3.0):
    """A Ø46 bore's wall below z = -10 whose reconstruction rounds the step's edge: within bend_mm
    of the step the surface leans inward (toward the axis) and its normals tilt up, as a GP with
    a long length scale rounds the edge; above the step, the step's face (normals down)."""
    p, nrm = _wall(rng, n, z=(-20.0, -10.0))
    depth = np.clip(p[:, 2] + 10.0 + bend_mm, 0, None) / bend_mm  # 0 below the bend, 1 at the step
    radial = nrm.copy()
    p = p - (0.3 * depth**2)[:, None] * radial  # 0.3 mm inward at the edge
    tilt = np.radians(45.0) * depth
    nrm = np.c_[radial[:, 0] * np.cos(tilt), radial[:, 1] * np.cos(tilt), -np.sin(tilt)]
    th, r = rng.uniform(0, 2 * np.pi, n // 2), rng.uniform(23.0, 35.0, n // 2)
    face = np.c_[r * np.cos(th), r * np.sin(th), np.full(n // 2, -10.0)]
    return np.r_[p, face], np.r_[nrm, np.tile([0.0, 0.0, -1.0], (n // 2, 1))]


def test_contact_errors_are_ar1_along_a_stroke_and_restart_at_a_new_one():
    rng = np.random.default_rng(1)
    new = np.zeros(4000, dtype=bool)
    new[::400] = True
    e = ContactErrors(0.05, 0.7, 0.0, new).draws(np.arange(4000), 200, rng)
    assert e.std() == pytest.approx(0.05, rel=0.05)
    inside = ~new[1:]
    lag1 = np.mean(e[:, 1:][:, inside] * e[:, :-1][:, inside]) / e.var()
    across = np.mean(e[:, 1:][:, ~inside] * e[:, :-1][:, ~inside]) / e.var()
    assert lag1 == pytest.approx(0.7, abs=0.03) and abs(across) < 0.05
    white = ContactErrors(0.0, 0.0, 0.02, new).draws(np.arange(10), 500, rng)
    assert white.std() == pytest.approx(0.02, rel=0.1)


def test_the_misfit_finds_a_coherent_offset_and_not_noise():
    rng = np.random.default_rng(2)
    p, _ = _wall(rng, 3000)
    residual = rng.normal(0, 0.05, len(p)) + 0.08 * (p[:, 2] > -15.0)  # 0.08 mm above z = -15
    field = ResidualField(p, residual, 0.05)
    q = np.array([[23.0, 0.0, -12.0], [0.0, 23.0, -19.0], [0.0, 0.0, 50.0]])
    m = field.at(q)
    assert m.estimate[0] == pytest.approx(0.08, abs=0.03) and m.significant[0]
    assert abs(m.estimate[1]) < 0.03 and not m.significant[1]
    assert not m.supported[2] and m.largest_mm == pytest.approx(m.estimate[0])


def test_points_near_an_edge_are_left_out_and_the_bias_with_them():
    rng = np.random.default_rng(3)
    points, normals = _stepped_surface(rng)
    surface = (points, normals, IndependentErrors(0.0))
    as_is = measure(DIAMETER, *surface, rng)
    cleared = measure(DIAMETER, *surface, rng, rules=MeasureSection(points="surface"))
    assert as_is.value < 46.0 - 0.02  # the rounded edge pulls the fitted wall in
    assert cleared.edge_dropped > 0 and cleared.value == pytest.approx(46.0, abs=0.002)
    plain, nrm = _wall(rng, 3000)  # no edge near: nothing is dropped
    clean = measure(DIAMETER, plain, nrm, 0.0, rng, rules=MeasureSection(points="surface"))
    assert clean.edge_dropped == 0


def test_edge_margin_zero_keeps_every_point():
    rng = np.random.default_rng(3)
    points, normals = _stepped_surface(rng)
    rules = MeasureSection(points="surface", edge_margin_mm=0.0)
    m = measure(DIAMETER, points, normals, 0.0, rng, rules=rules)
    assert m.edge_dropped == 0 and m.value < 46.0 - 0.02


def test_a_feature_is_fitted_to_the_contacts_where_the_region_holds_enough():
    rng = np.random.default_rng(4)
    biased, bn = _wall(rng, 4000, radius=22.97)  # the reconstruction 0.03 mm in
    c, cn = _wall(rng, 400, noise=0.02)
    contacts = PointSet(c, cn, ContactErrors(0.0, 0.0, 0.02, np.ones(len(c), dtype=bool)))
    r = feature_result(DIAMETER, biased, bn, 0.0, rng, contacts=contacts, rules=RULES)
    assert r.fitted_to == "contacts" and "compensated contacts" in r.note
    assert r.measured - r.uncertainty <= 46.0 <= r.measured + r.uncertainty
    few = PointSet(c[:10], cn[:10], contacts.errors)
    r = feature_result(DIAMETER, biased, bn, 0.0, rng, contacts=few, rules=RULES)
    assert r.fitted_to.startswith("surface (only") and r.measured == pytest.approx(45.94, abs=1e-3)


def test_fitted_to_the_surface_the_contacts_misfit_goes_into_u_on_its_side():
    rng = np.random.default_rng(5)
    biased, bn = _wall(rng, 4000, radius=22.94)  # 0.06 mm in: the diameter reads 0.12 small
    c, cn = _wall(rng, 2000, noise=0.02)
    residuals = 0.06 + rng.normal(0, 0.02, len(c))  # the contacts lie 0.06 deeper in the material
    field = ResidualField(c, residuals, 0.02)
    rules = MeasureSection(points="surface")
    r = feature_result(DIAMETER, biased, bn, 0.001, rng, misfit=field, rules=rules)
    assert r.measured == pytest.approx(45.88, abs=1e-3)
    assert r.uncertainty == pytest.approx(0.12, abs=0.01)  # U above reaches the contacts
    assert r.uncertainty_lower < 0.01  # and only above
    assert r.model_bias_mm == pytest.approx(0.06, abs=0.01) and "misses the contacts" in r.note
    assert r.verdict == "indeterminate"  # no longer a confident fail of a good bore
    paper = feature_result(DIAMETER, biased, bn, 0.001, rng, misfit=field)
    assert paper.uncertainty < 0.01 and paper.verdict == "fail" and paper.fitted_to is None


def test_contact_evidence_of_a_model_compensates_along_the_surface_normals():
    rng = np.random.default_rng(6)
    contacts, void = bore_data(300, rng, noise=0.0)
    model = explore(contacts, void)
    scatter = model.contact_scatter()
    points, field, dropped = contact_evidence(model, 10.0, scatter)
    radii = np.linalg.norm(points.points[:, :2], axis=1)
    assert np.median(radii) == pytest.approx(30.0, abs=0.05)
    assert np.all(np.abs(points.normals[:, 2]) < 0.3)
    assert len(field.residuals) == len(points.points) and dropped == 0
    kept, _, dropped = contact_evidence(model, 10.0, scatter, margin_mm=0.2)
    assert dropped == len(points.points) - len(kept.points) < 0.02 * len(points.points)
    assert len(kept.errors.new_stroke) == len(kept.points)


def test_a_circumscribed_circle_with_a_gap_in_its_section_is_not_judged():
    rng = np.random.default_rng(7)
    feature = FeatureSection(
        name="section",
        type="diameter",
        geometry="circle",
        method="min_circumscribed",
        nominal_mm=46.0,
        tol_plus_mm=0.2,
        tol_minus_mm=0.2,
        region={"z_min_mm": -16.0, "z_max_mm": -11.0},
    )
    full, fn = _wall(rng, 3000)
    half = np.arctan2(full[:, 1], full[:, 0]) > 0  # the section probed on one side only
    c = PointSet(full[half], fn[half], ContactErrors(0.0, 0.0, 0.01, np.ones(half.sum(), bool)))
    r = feature_result(feature, full, fn, 0.001, rng, contacts=c, rules=RULES)
    assert r.fitted_to.startswith("surface (the contacts: the section's points leave a 18")
    assert r.measured == pytest.approx(46.0, abs=0.01)
    r = feature_result(feature, full[half], fn[half], 0.001, rng, contacts=c, rules=RULES)
    assert r.verdict == "not_measured" and "gap round its centre" in r.note


def test_a_reconstruction_its_contacts_contradict_is_a_warning_with_how_far():
    def surface(dropped, depth):
        return MeasuredSurface(
            np.empty((0, 3)), np.empty((0, 3)), np.empty((0, 3)), (0.9, 1.1), 10_000, dropped, depth
        )

    rng = np.random.default_rng(8)
    points = rng.normal(size=(2000, 3))
    noise = ResidualField(points, rng.normal(0, 0.054, 2000), 0.054)  # a surface that fits
    assert reconstruction_warnings(surface(0, 0.0), noise, 0.054, 10.0) == []
    assert reconstruction_warnings(surface(100, 0.4), None, 0.054, 10.0) == []  # 1 %: strays
    (warning,) = reconstruction_warnings(surface(1_510, 4.99), noise, 0.054, 10.0)
    assert "1510 of its 10000 surface points (15.1%) up to 4.99 mm inside where the tip" in warning
    assert "the kernel's 10 mm length scale" in warning
    residuals = np.r_[rng.normal(0, 0.054, 1700), rng.uniform(-0.9, -0.2, 300)]  # misfit at edges
    (warning,) = reconstruction_warnings(
        surface(0, 0.0), ResidualField(points, residuals, 0.054), 0.054, 10.0
    )
    assert "the contacts spread 0.7" in warning and "explains about 0.18 mm" in warning


def test_contacts_are_compensated_along_the_fitted_feature_not_the_tilted_model_normals():
    rng = np.random.default_rng(9)
    th, z = rng.uniform(0, 2 * np.pi, 600), rng.uniform(-16.0, -11.0, 600)
    radial = np.c_[np.cos(th), np.sin(th), 0 * z]
    centres = np.c_[13.0 * radial[:, :2], z]  # a Ø46 wall felt by a 10 mm tip
    tilt = np.radians(8.0) * (z + 16.0) / 5.0  # the kernel tilts the normals toward a rim above
    model_normals = radial * np.cos(tilt)[:, None] + np.c_[0 * z, 0 * z, np.sin(tilt)]
    compensated = centres + 10.0 * model_normals
    errors = ContactErrors(0.0, 0.0, 0.005, np.ones(600, dtype=bool))
    as_modelled = PointSet(compensated, model_normals, errors)
    along_fit = PointSet(compensated, model_normals, errors, centres, 10.0)
    tilted = measure(
        DIAMETER, compensated, model_normals, 0.005, rng, contacts=as_modelled, rules=RULES
    )
    fitted = measure(
        DIAMETER, compensated, model_normals, 0.005, rng, contacts=along_fit, rules=RULES
    )
    assert tilted.value < 45.97  # 2 × 10 × (1 − cos 8°) short at the top of the band
    assert fitted.value == pytest.approx(46.0, abs=1e-3) and fitted.fitted_to == "contacts"
    points, normals = along_the_fit(DIAMETER, centres, compensated, model_normals, 10.0)
    np.testing.assert_allclose(np.linalg.norm(points[:, :2], axis=1), 23.0, atol=1e-4)
    np.testing.assert_allclose(normals[:, 2], 0.0, atol=5e-3)  # the axis within 0.3°
    floor = FeatureSection(name="floor", type="flatness", tol_plus_mm=0.1, region={"z_max_mm": 1.0})
    xy = rng.uniform(-10, 10, (300, 2))
    above = np.c_[xy, np.full(300, 10.0)]  # the tip on a floor at z = 0
    n = np.c_[0.1 * xy / 10.0, -np.ones(300)]
    n /= np.linalg.norm(n, axis=1, keepdims=True)  # tilted toward the walls round it
    points, _ = along_the_fit(floor, above, above + 10.0 * n, n, 10.0)
    np.testing.assert_allclose(points[:, 2], 0.0, atol=1e-5)


def test_a_section_is_carried_along_the_wall_the_centres_show_not_the_model_slope():
    """A slot's Ø36 end felt 2-4 mm below its rim and measured at a section 3 mm below that: the
    kernel's normals lean 6° toward the rim, and carried along them the section read 35.7 (issue
    24). The wall's slope fitted to the probe centres carries it right, a vertical wall's and a
    45° flank's alike, and the slope's own uncertainty widens U."""
    rng = np.random.default_rng(3)
    th = rng.uniform(-np.pi / 2, np.pi / 2, 400)
    z = rng.uniform(-8.0, -5.0, 400)
    radial = np.c_[np.cos(th), np.sin(th), 0 * z]
    lean = np.radians(6.0)
    model_normals = radial * np.cos(lean) + np.c_[0 * z, 0 * z, np.full(400, -np.sin(lean))]
    errors = ContactErrors(0.0, 0.0, 0.01, np.ones(400, dtype=bool))
    section = dict(geometry="circle", section_z_mm=-10.0, region={"z_max_mm": 0.0})
    end = FeatureSection(
        name="end", type="diameter", nominal_mm=36.0, tol_plus_mm=0.1, tol_minus_mm=0.1, **section
    )
    for slope in (0.0, 1.0):  # d radius / d z: a bore's wall, a countersink's 45° flank
        noise = 0.01 * rng.normal(size=400)
        centres = np.c_[(8.0 + slope * (z + 10.0) + noise)[:, None] * radial[:, :2], z]
        compensated = centres + 10.0 * model_normals
        contacts = PointSet(compensated, model_normals, errors, centres, 10.0)
        m = measure(end, compensated, model_normals, 0.01, rng, contacts=contacts, rules=RULES)
        true_d = 2 * (8.0 + 10.0 * np.sqrt(1 + slope**2))  # the section through the flank
        assert m.fitted_to == "contacts"
        assert m.value == pytest.approx(true_d, abs=0.02), slope
        assert abs(m.value - true_d) <= m.U
    _, normals = along_the_fit(end, centres, compensated, model_normals, 10.0)
    np.testing.assert_allclose(normals[:, 2], -np.sqrt(0.5), atol=0.01)
