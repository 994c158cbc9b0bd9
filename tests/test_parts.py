"""parts: the benchmark parts are closed meshes with their nominal section diameters."""

import numpy as np
import pytest

from metrology.geometry import min_enclosing_circle
from metrology.parts import PARTS


@pytest.mark.parametrize("name", list(PARTS))
def test_parts_are_watertight_volumes_with_their_top_at_z0(name):
    spec = PARTS[name]
    mesh = spec.mesh()
    assert mesh.is_watertight and mesh.is_volume
    if spec.type == "cavity":
        assert mesh.bounds[1, 2] == pytest.approx(0.0)
    else:
        p = spec.params()
        top = spec.apex(p) if spec.apex is not None else spec.height(p)
        assert mesh.bounds[1, 2] == pytest.approx(top)
    assert {"obj6": 35.0, "obj7": 25.0, "refsphere": 72.5, "sphere_cap": 35.0}.get(
        name, mesh.bounds[1, 2]
    ) == pytest.approx(mesh.bounds[1, 2])


@pytest.mark.parametrize(
    "name, diameter",
    [
        ("obj1", 60.0),
        ("obj2", 60.0 / np.cos(np.radians(15))),
        ("obj5", 60.0),
        ("obj6", 2 * np.sqrt(35**2 - 10**2)),
        ("obj7", 2 * 25 * np.sqrt(2 * np.log(2.5))),
        ("obj8", 60.0),
        ("stepped_bore", 46.0),
        ("rounded_pocket", 2 * (np.hypot(35 - 15, 25 - 15) + 15)),
        ("elliptical_pocket", 70.0),
        ("countersink", 65.0),
        ("chamfered_boss", 50.0),
        ("filleted_boss", 50.0),
        ("sphere_cap", 2 * np.sqrt(30**2 - 15**2)),
    ],
)
def test_nominal_section_diameters(name, diameter):
    spec = PARTS[name]
    assert spec.nominal_diameter_mm(spec.params()) == pytest.approx(diameter, abs=1e-5)


def test_bore_section_of_the_mesh_matches_the_nominal():
    spec = PARTS["obj1"]
    section = spec.mesh().section(plane_origin=[0, 0, -15], plane_normal=[0, 0, 1])
    radii = np.linalg.norm(section.vertices[:, :2], axis=1)
    assert radii.min() == pytest.approx(30.0, abs=0.01)  # the pocket wall (the block rim is at 75)


def test_min_enclosing_circle_known_answers():
    rng = np.random.default_rng(0)
    theta = rng.uniform(0, 2 * np.pi, 500)
    pts = np.column_stack([3 + 7 * np.cos(theta), -2 + 7 * np.sin(theta)])
    centre, r = min_enclosing_circle(pts)
    assert r == pytest.approx(7.0, abs=1e-3) and np.allclose(centre, [3, -2], atol=1e-3)
    inside = rng.uniform(-1, 1, (200, 2))
    _, r2 = min_enclosing_circle(np.vstack([inside, [[5, 0], [-5, 0]]]))
    assert r2 == pytest.approx(5.0)


def _radius_at(spec, z, theta):
    xy = spec.outline(spec.params(), z, np.array([theta]))
    return float(np.hypot(*xy[0]))


def test_the_generalisation_shapes_have_their_drawn_dimensions():
    from metrology.parts import PARTS as P

    step = P["stepped_bore"]
    assert _radius_at(step, -5.0, 0.3) == pytest.approx(35.0)
    assert _radius_at(step, -20.0, 0.3) == pytest.approx(23.0)
    mesh = step.mesh()
    face = mesh.section(plane_origin=[0, 0, -10.00005], plane_normal=[0, 0, 1])
    assert face is None or np.linalg.norm(face.vertices[:, :2], axis=1).min() >= 23.0 - 1e-6
    pocket = P["rounded_pocket"]  # 70 x 50, corners R15
    assert _radius_at(pocket, -5.0, 0.0) == pytest.approx(35.0)
    assert _radius_at(pocket, -5.0, np.pi / 2) == pytest.approx(25.0)
    corner = _radius_at(pocket, -5.0, np.arctan2(10, 20))  # along the ray through the arc's centre
    assert corner == pytest.approx(np.hypot(20, 10) + 15)
    ellipse = P["elliptical_pocket"]
    assert _radius_at(ellipse, -5.0, np.pi / 2) == pytest.approx(25.0)
    sink = P["countersink"]
    assert _radius_at(sink, 0.0, 1.0) == pytest.approx(45.0)
    assert _radius_at(sink, -25.0, 1.0) == pytest.approx(20.0)
    boss = P["filleted_boss"]
    assert _radius_at(boss, 25.0, 0.0) == pytest.approx(25.0 - 8.0)
    assert _radius_at(boss, 17.0, 0.0) == pytest.approx(25.0)
    assert _radius_at(P["chamfered_boss"], 22.5, 0.0) == pytest.approx(22.5)


@pytest.mark.parametrize(
    "name, params, key",
    [
        ("stepped_bore", {"lower_diameter_mm": 80.0}, "lower_diameter_mm"),
        ("rounded_pocket", {"corner_radius_mm": 30.0}, "corner_radius_mm"),
        ("elliptical_pocket", {"minor_axis_mm": 90.0}, "minor_axis_mm"),
        ("sphere_cap", {"centre_z_mm": 40.0}, "centre_z_mm"),
        ("filleted_boss", {"fillet_mm": 30.0}, "fillet_mm"),
    ],
)
def test_impossible_shapes_are_refused_by_the_key(name, params, key):
    assert any(line.startswith(f"params.{key}") for line in PARTS[name].problems(params))
