"""measure.features: values, Monte-Carlo uncertainty, one-sided biases, the ISO 14253-1 verdict."""

import numpy as np
import pytest

from metrology.config import FeatureSection
from metrology.measure import (
    decide,
    feature_result,
    measure,
    select,
)


def _bore_patch(n, rng, sigma=0.02):
    th, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(-18, -2, n)
    normals = np.c_[np.cos(th), np.sin(th), 0 * z]
    pts = np.c_[30 * np.cos(th), 30 * np.sin(th), z] + rng.normal(0, sigma, n)[:, None] * normals
    return pts, normals


DIAMETER = FeatureSection(
    name="bore",
    type="diameter",
    geometry="cylinder",
    nominal_mm=60.0,
    tol_plus_mm=0.1,
    tol_minus_mm=0.1,
)


def test_uncertainty_shrinks_as_points_are_added():
    rng = np.random.default_rng(4)
    few = measure(DIAMETER, *_bore_patch(100, rng), 0.02, rng)
    many = measure(DIAMETER, *_bore_patch(1600, rng), 0.02, rng)
    assert many.u < few.u / 2


def test_expanded_uncertainty_covers_about_95_percent():
    rng = np.random.default_rng(5)
    feature = FeatureSection(
        name="ring",
        type="diameter",
        geometry="circle",
        nominal_mm=60.0,
        tol_plus_mm=0.1,
        tol_minus_mm=0.1,
    )
    hits, trials = 0, 150
    for _ in range(trials):
        pts, normals = _bore_patch(60, rng, sigma=0.05)
        m = measure(feature, pts, normals, 0.0, rng, draws=40)  # the bootstrap carries the noise
        hits += abs(m.value - 60.0) <= m.U
    assert 0.88 <= hits / trials <= 0.995


def test_decision_rule_of_iso_14253_1():
    assert decide(60.00, 0.02, 60.0, 0.1, 0.1) == "pass"
    assert decide(60.09, 0.02, 60.0, 0.1, 0.1) == "indeterminate"
    assert decide(60.13, 0.02, 60.0, 0.1, 0.1) == "fail"
    assert decide(59.85, 0.02, 60.0, 0.1, 0.1) == "fail"
    assert decide(0.03, 0.01, 0.0, 0.05, None) == "pass"  # a form tolerance has only an upper limit
    # an interval reaching further below (form's noise floor): [0.136 - 0.12, 0.136 + 0.03] against
    # ≤ 0.1
    assert decide(0.136, 0.03, 0.0, 0.1, None) == "fail"
    assert decide(0.136, 0.03, 0.0, 0.1, None, U_lower=0.12) == "indeterminate"
    assert decide(0.25, 0.03, 0.0, 0.1, None, U_lower=0.12) == "fail"
    assert (
        decide(0.06, 0.03, 0.0, 0.1, None, U_lower=0.12) == "pass"
    )  # the upper side decides a pass


ROUNDNESS = FeatureSection(  # the raw profile: the noise floor's own logic, without the filter
    name="ring",
    type="roundness",
    tol_plus_mm=0.1,
    region={"z_min_mm": -11, "z_max_mm": -9},
    filter_upr=0,
)


def test_form_noise_floor_is_the_form_of_a_perfect_feature_through_the_errors():
    rng = np.random.default_rng(7)
    perfect, normals = _bore_patch(3000, rng, sigma=0.0)
    m = measure(ROUNDNESS, perfect, normals, 0.01, rng)
    assert m.value < 1e-9  # a perfect ring measures perfect ...
    assert 0.04 < m.bias < 0.08  # ... but ±0.01 mm of error on ~370 points would show 0.06 mm
    assert m.U_lower == pytest.approx(m.U + m.bias) and m.U_upper == m.U
    assert (
        measure(DIAMETER, perfect, normals, 0.01, rng).bias == 0.0
    )  # a least-squares size is not one-sided


def test_extreme_point_diameters_reach_their_bias_on_the_side_the_truth_lies():
    rng = np.random.default_rng(8)
    pts, normals = _bore_patch(3000, rng, sigma=0.0)
    ring = {"z_min_mm": -11, "z_max_mm": -9}
    outer = FeatureSection(
        name="d",
        type="diameter",
        geometry="circle",
        method="min_circumscribed",
        nominal_mm=60.0,
        tol_plus_mm=0.05,
        tol_minus_mm=0.05,
        region=ring,
    )
    inner = outer.model_copy(update={"method": "max_inscribed"})
    noisy = pts + rng.normal(0, 0.01, len(pts))[:, None] * normals
    big, small = (feature_result(f, noisy, normals, 0.01, rng) for f in (outer, inner))
    assert (
        big.measured > 60.04 and small.measured < 59.96
    )  # the extreme points of ±0.01 mm noise, both sides
    assert (
        big.uncertainty_lower > big.uncertainty + 0.03 and "bias +0.0" in big.note
    )  # truth below: reach down
    assert (
        small.uncertainty > small.uncertainty_lower + 0.03 and "bias -0.0" in small.note
    )  # truth above: reach up
    assert (
        big.verdict == small.verdict == "indeterminate"
    )  # a perfect 60.000 bore is not failed on its noise
    assert big.measured - big.uncertainty_lower <= 60.0 <= small.measured + small.uncertainty


def test_a_perfect_feature_seen_through_noise_is_not_failed_on_its_noise():
    """A perfect ring measured with 0.02 mm noise shows ≈ 0.12 mm roundness: above a 0.1 tolerance,
    but the noise floor says a perfect ring would show as much, so the verdict cannot be fail."""
    rng = np.random.default_rng(9)
    verdicts = []
    for _ in range(5):
        pts, normals = _bore_patch(3000, rng, sigma=0.02)
        r = feature_result(ROUNDNESS, pts, normals, 0.02, rng)
        assert (
            r.measured > 0.1
            and r.uncertainty_lower > r.uncertainty + 0.08
            and "noise floor" in r.note
        )
        verdicts.append(r.verdict)
    assert set(verdicts) == {"indeterminate"}


def test_correlated_errors_give_a_size_the_uncertainty_independent_ones_average_away():
    class Shifted:
        """Every point moved together: an error correlated over the whole region."""

        def draws(self, indices, n, rng):
            return np.repeat(rng.normal(0, 0.01, (n, 1)), len(indices), axis=1)

    rng = np.random.default_rng(10)
    pts, normals = _bore_patch(1600, rng, sigma=0.0)
    independent = measure(DIAMETER, pts, normals, 0.01, rng)
    together = measure(DIAMETER, pts, normals, Shifted(), rng)
    assert together.u == pytest.approx(0.02, rel=0.35)  # the diameter moves by twice the shift
    assert independent.u < together.u / 10


def test_a_section_through_a_sloped_flank_is_taken_in_its_plane():
    """A frustum's flank (radius 30 mm at z = 10, 20° from vertical): a ±1 mm band's circumscribed
    circle is the band's widest ring; with section_z_mm the points are carried to z = 10 first."""
    rng = np.random.default_rng(11)
    th, z = rng.uniform(0, 2 * np.pi, 3000), rng.uniform(9, 11, 3000)
    slope = np.tan(np.radians(20))
    r = 30 - (z - 10) * slope
    pts = np.c_[r * np.cos(th), r * np.sin(th), z]
    normals = np.c_[np.cos(th), np.sin(th), np.full(3000, slope)] / np.hypot(
        1, slope
    )  # outward, up the flank
    band = {"z_min_mm": 9.0, "z_max_mm": 11.0}
    plain = FeatureSection(
        name="d",
        type="diameter",
        geometry="circle",
        method="min_circumscribed",
        nominal_mm=60.0,
        tol_plus_mm=0.1,
        tol_minus_mm=0.1,
        region=band,
    )
    section = plain.model_copy(update={"section_z_mm": 10.0})
    assert measure(plain, pts, normals, 0.0, rng).value == pytest.approx(
        60 + 2 * slope, abs=0.01
    )  # the ring at z = 9
    d = feature_result(section, pts, normals, 0.001, rng)
    assert d.measured == pytest.approx(60.0, abs=1e-6) and d.verdict == "pass"
    ring = FeatureSection(
        name="o", type="roundness", tol_plus_mm=0.05, region=band, section_z_mm=10.0
    )
    m = measure(ring, pts, normals, 0.001, rng)
    assert (
        m.value < 1e-6 and 0 < m.bias < 0.01
    )  # perfect in its plane; the ideal points carry onto the circle


def test_feature_results_with_regions():
    rng = np.random.default_rng(6)
    pts, normals = _bore_patch(2000, rng, sigma=0.005)
    band = FeatureSection(
        name="ring", type="roundness", tol_plus_mm=0.05, region={"z_min_mm": -11, "z_max_mm": -9}
    )
    assert select(pts, normals, band.region).sum() < 400
    r = feature_result(band, pts, normals, 0.005, rng)
    assert r.verdict == "pass" and r.measured < 0.05 and r.unit == "mm"
    d = feature_result(DIAMETER, pts, normals, 0.005, rng)
    assert d.measured == pytest.approx(60.0, abs=0.005) and d.verdict == "pass"
    empty = FeatureSection(
        name="none", type="roundness", tol_plus_mm=0.05, region={"z_min_mm": 10, "z_max_mm": 11}
    )
    r = feature_result(empty, pts, normals, 0.005, rng)
    assert r.verdict == "not_measured" and "only 0" in r.note


def test_an_interval_wider_than_its_region_gives_no_verdict():
    """Issue 24, item 6 (one clause of it): U = 5,483.57 mm on a bore's diameter was judged.
    An uncertainty larger than the region itself is `not_measured`, with the reason."""
    rng = np.random.default_rng(8)
    pts, normals = _bore_patch(400, rng)
    ok = feature_result(DIAMETER, pts, normals, 0.02, rng)
    assert ok.verdict == "pass"
    wild = feature_result(DIAMETER, pts, normals, 500.0, rng)
    assert wild.verdict == "not_measured" and wild.measured is None
    assert "is larger than the region itself" in wild.note


def test_position_is_the_diameter_of_the_zone_its_centre_lies_on():
    """ISO 1101 / ASME Y14.5: a centre 0.05 mm from its nominal has a position of ⌀0.1, judged
    against the zone's diameter (issue 23, item 2: a radius zone checked a drawing's ⌀ twice as
    loosely)."""
    rng = np.random.default_rng(4)
    pts, normals = _bore_patch(4000, rng, sigma=0.002)
    pts = pts + [0.03, 0.04, 0.0]
    feature = FeatureSection(
        name="bore position",
        type="position",
        nominal_position_mm=[0.0, 0.0, -10.0],
        tol_diameter_mm=0.12,
        region={"z_min_mm": -12.0, "z_max_mm": -8.0},
    )
    r = feature_result(feature, pts, normals, 0.002, rng)
    assert r.measured == pytest.approx(0.1, abs=0.002) and r.tol_plus == 0.12
    assert r.verdict == "pass"
    tighter = feature.model_copy(update={"tol_diameter_mm": 0.09})
    assert feature_result(tighter, pts, normals, 0.002, rng).verdict == "fail"


def test_the_roundness_filter_passes_half_an_undulation_at_its_cut_off():
    """ISO 16610-21's Gaussian on a closed profile: exp(-π (α k / UPR)²) of an undulation of k
    per revolution passes, 50 % at the cut-off; uneven sampling changes nothing of that."""
    from metrology.measure.filters import gaussian_closed_profile

    rng = np.random.default_rng(2)
    theta = np.sort(rng.uniform(0, 2 * np.pi, 6000))
    alpha = np.sqrt(np.log(2) / np.pi)
    even = np.linspace(0, 2 * np.pi, 3600, endpoint=False)
    for k in (5, 15, 50, 150):  # uneven: a random sampling leaks ~0.1 of what it cannot resolve
        for angles, tol in ((theta, 0.02), (even, 0.005)):
            if k == 150 and angles is theta:
                continue
            out = gaussian_closed_profile(angles, np.cos(k * angles), 50)
            passed = np.sqrt(2 * np.mean(out**2))
            assert passed == pytest.approx(np.exp(-np.pi * (alpha * k / 50) ** 2), abs=tol), k
    assert np.array_equal(gaussian_closed_profile(theta, np.cos(theta), 0), np.cos(theta))


def test_a_filtered_roundness_reads_the_form_and_not_the_probe_noise():
    """A 0.05 mm three-lobed bore under 0.02 mm of white noise: the raw profile's peak-to-valley
    reads the noise too; filtered at 50 UPR it reads the lobes (and the note says so)."""
    rng = np.random.default_rng(6)
    th = rng.uniform(0, 2 * np.pi, 3000)
    r = 30 + 0.025 * np.cos(3 * th) + rng.normal(0, 0.02, 3000)
    normals = np.c_[np.cos(th), np.sin(th), 0 * th]
    pts = np.c_[r * np.cos(th), r * np.sin(th), np.full(3000, -15.0)]
    kw = dict(name="round", type="roundness", tol_plus_mm=0.1, region={"z_max_mm": 0.0})
    raw = feature_result(FeatureSection(**kw, filter_upr=0), pts, normals, 0.02, rng)
    filtered = feature_result(FeatureSection(**kw), pts, normals, 0.02, rng)
    assert raw.measured > 0.12 and "unfiltered" in raw.note
    assert filtered.measured == pytest.approx(0.05, abs=0.012)
    assert "Gaussian, 50 UPR (ISO 12181-2)" in filtered.note
    with pytest.raises(ValueError, match="filter_upr: applies to roundness only"):
        FeatureSection(name="d", type="flatness", tol_plus_mm=0.1, filter_upr=50)
