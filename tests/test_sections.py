"""Non-circular sections (issue 19): the least-squares ellipse and slot, their length and width
as features, and their probe centres compensated along the fitted shape, against known answers."""

import numpy as np
import pytest

from metrology.config import FeatureSection
from metrology.measure import feature_result
from metrology.measure.features import along_the_fit
from metrology.measure.fit import fit_ellipse, fit_slot


def _turn(points, angle, centre):
    c, s = np.cos(angle), np.sin(angle)
    return points @ np.array([[c, s], [-s, c]]) + centre


def _ellipse(a, b, angle, centre, n=600, rng=None):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False) if rng is None else rng.uniform(0, 6.3, n)
    p = _turn(np.c_[a * np.cos(t), b * np.sin(t)], angle, centre)
    out = _turn(np.c_[b * np.cos(t), a * np.sin(t)], angle, (0, 0))
    return p, out / np.linalg.norm(out, axis=1, keepdims=True)


def _slot(half, r, angle, centre, n=800):
    per = 4 * half + 2 * np.pi * r
    q, nn = [], []
    for x in np.linspace(0, per, n, endpoint=False):
        if x < 2 * half:
            q.append((-half + x, -r)), nn.append((0, -1))
        elif x < 2 * half + np.pi * r:
            th = (x - 2 * half) / r - np.pi / 2
            q.append((half + r * np.cos(th), r * np.sin(th))), nn.append((np.cos(th), np.sin(th)))
        elif x < 4 * half + np.pi * r:
            q.append((half - (x - 2 * half - np.pi * r), r)), nn.append((0, 1))
        else:
            th = (x - 4 * half - np.pi * r) / r + np.pi / 2
            q.append((-half + r * np.cos(th), r * np.sin(th))), nn.append((np.cos(th), np.sin(th)))
    return _turn(np.array(q), angle, centre), _turn(np.array(nn, dtype=float), angle, (0, 0))


@pytest.mark.parametrize("angle", [0.0, 0.4, -1.2, 1.5707963])
def test_the_ellipse_and_the_slot_come_back_exactly(angle):
    p, _ = _ellipse(35.0, 25.0, angle, (4.0, -2.0))
    e = fit_ellipse(p)
    assert (e.length, e.width) == (pytest.approx(70.0, abs=1e-9), pytest.approx(50.0, abs=1e-9))
    assert np.allclose(e.centre, (4.0, -2.0), atol=1e-9)
    assert abs(np.sin(e.angle_rad - angle)) < 1e-9  # the major axis, either way
    q, _ = _slot(10.0, 25.0, angle, (1.0, 3.0))
    s = fit_slot(q)
    assert (s.length, s.width) == (pytest.approx(70.0, abs=1e-9), pytest.approx(50.0, abs=1e-9))
    assert np.allclose(s.centre, (1.0, 3.0), atol=1e-9) and abs(np.sin(s.angle_rad - angle)) < 1e-9


@pytest.mark.parametrize("geometry", ["ellipse", "slot"])
def test_probe_centres_compensate_along_the_fitted_shape_to_the_surface(geometry):
    """A pocket's wall probed with a Ø20 tip: the centres lie 10 mm inside it; compensated along
    the shape fitted to them (a slot's offset is a slot; an ellipse's is not, refitted), the
    surface comes back to 1 µm."""
    p2, out = (
        _ellipse(35.0, 25.0, 0.3, (0, 0)) if geometry == "ellipse" else _slot(10, 25, 0.3, (0, 0))
    )
    p = np.c_[p2, np.full(len(p2), -10.0)]
    normals = np.c_[out, np.zeros(len(out))]  # toward the material: out of the pocket
    centres = p - 10.0 * normals
    feature = FeatureSection(
        name="l",
        type="length",
        geometry=geometry,
        nominal_mm=70.0,
        tol_plus_mm=0.1,
        tol_minus_mm=0.1,
    )
    pts, _ = along_the_fit(feature, centres, p, normals, 10.0)
    assert np.abs(pts - p).max() < 1e-3


def test_length_and_width_are_features_with_their_uncertainty():
    rng = np.random.default_rng(3)
    p2, out = _ellipse(35.0, 25.0, 0.2, (2.0, 1.0), n=800, rng=rng)
    noise = rng.normal(0, 0.01, len(p2))
    p = np.c_[p2 + noise[:, None] * out, rng.uniform(-12, -8, len(p2))]
    normals = np.c_[out, np.zeros(len(out))]
    for kind, nominal in (("length", 70.0), ("width", 50.0)):
        feature = FeatureSection(
            name=kind,
            type=kind,
            geometry="ellipse",
            nominal_mm=nominal,
            tol_plus_mm=0.05,
            tol_minus_mm=0.05,
            region={"z_min_mm": -12.0, "z_max_mm": -8.0},
        )
        r = feature_result(feature, p, normals, 0.01, rng)
        assert r.verdict == "pass" and abs(r.measured - nominal) <= r.uncertainty, r
        assert r.element["length_mm"] == pytest.approx(70.0, abs=0.01)
        assert r.element["width_mm"] == pytest.approx(50.0, abs=0.01)


def _bore(diameter, centre, rng, n=900):
    t = rng.uniform(0, 2 * np.pi, n)
    z = np.r_[rng.uniform(-20, -5, n - 2), -20.0, -5.0]
    z = z - z.mean() - 12.5  # centred on -12.5
    radial = np.c_[np.cos(t), np.sin(t), np.zeros(n)]
    return np.c_[
        centre[0] + diameter / 2 * radial[:, 0], centre[1] + diameter / 2 * radial[:, 1], z
    ], radial


@pytest.mark.parametrize(
    "condition, diameter, verdict, zone",
    [
        ("none", 20.1, "fail", 0.1),  # ⌀0.16 off: outside ⌀0.1
        ("mmc", 20.1, "pass", 0.3),  # the bore 0.2 above its MMC size 19.9: ⌀0.3
        ("mmc", 19.9, "fail", 0.1),  # at its MMC size: no bonus
        ("lmc", 19.95, "pass", 0.25),  # 0.15 below its LMC size 20.1
    ],
)
def test_a_position_at_mmc_gains_the_bonus_its_size_earns(condition, diameter, verdict, zone):
    rng = np.random.default_rng(5)
    points, normals = _bore(diameter, (0.08, 0.0), rng)
    keys = {"material_condition": condition, "size_feature": "bore"} if condition != "none" else {}
    feature = FeatureSection(
        name="pos",
        type="position",
        geometry="cylinder",
        nominal_position_mm=(0.0, 0.0, -12.5),  # the axis's point nearest the points' centroid
        tol_diameter_mm=0.1,
        **keys,
    )
    sizes = (19.9, 20.1) if condition != "none" else None
    r = feature_result(feature, points, normals, 0.002, rng, sizes=sizes)
    assert r.measured == pytest.approx(0.16, abs=0.002)
    assert r.tol_plus == pytest.approx(zone, abs=0.002) and r.verdict == verdict, r.note


@pytest.mark.parametrize(
    "features, message",
    [
        (
            [
                {
                    "name": "pos",
                    "type": "position",
                    "geometry": "cylinder",
                    "tol_diameter_mm": 0.1,
                    "nominal_position_mm": [0.0, 0.0, -12.0],
                    "material_condition": "mmc",
                }
            ],
            "size_feature: a position at MMC or LMC names the diameter feature",
        ),
        (
            [
                {
                    "name": "pos",
                    "type": "position",
                    "geometry": "cylinder",
                    "tol_diameter_mm": 0.1,
                    "nominal_position_mm": [0.0, 0.0, -12.0],
                    "material_condition": "mmc",
                    "size_feature": "bore",
                }
            ],
            "features[0].size_feature: 'bore' is not a diameter feature with both tolerances",
        ),
        (
            [
                {
                    "name": "l",
                    "type": "length",
                    "geometry": "ellipse",
                    "method": "min_zone",
                    "nominal_mm": 70.0,
                    "tol_plus_mm": 0.1,
                    "tol_minus_mm": 0.1,
                }
            ],
            "method: an ellipse is fitted by least squares here",
        ),
    ],
)
def test_section_and_mmc_mistakes_are_refused_naming_the_key(project, capsys, features, message):
    from tests.jobs import assert_validate_says

    assert_validate_says(project, capsys, message, features=features)
