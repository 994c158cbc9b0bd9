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
        apex = {"obj6": 35.0, "obj7": 25.0, "refsphere": 72.5}.get(name, spec.height(spec.params()))
        assert mesh.bounds[1, 2] == pytest.approx(apex)


@pytest.mark.parametrize(
    "name, diameter",
    [
        ("obj1", 60.0),
        ("obj2", 60.0 / np.cos(np.radians(15))),
        ("obj5", 60.0),
        ("obj6", 2 * np.sqrt(35**2 - 10**2)),
        ("obj7", 2 * 25 * np.sqrt(2 * np.log(2.5))),
        ("obj8", 60.0),
    ],
)
def test_nominal_section_diameters(name, diameter):
    spec = PARTS[name]
    assert spec.nominal_diameter_mm(spec.params()) == pytest.approx(diameter, abs=1e-6)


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
