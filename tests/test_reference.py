"""gpis.reference: the gpytorch baseline configured exact, and the defaults it avoids."""

import numpy as np

from metrology.gpis import ExactGP, make_kernel
from metrology.gpis.reference import GPyTorchReference
from tests.samples import labelled


def test_matches_gpytorch_configured_exact():
    X, y = labelled(np.random.default_rng(4), n=500)  # N = 1500, above gpytorch's 800
    ours = ExactGP(make_kernel("se", 10.0), 0.05, 1.0, "cpu")
    ours.add(X, y)
    ref = GPyTorchReference("se", 10.0, 0.05, 1.0)
    ref.add(X, y)
    q = np.random.default_rng(5).uniform(-20, 20, (300, 3))
    a, b = ours.predict(q), ref.predict(q)
    np.testing.assert_allclose(a["mean"], b["mean"], atol=1e-6)
    np.testing.assert_allclose(a["var"], b["var"], atol=1e-6)


def test_gpytorch_defaults_are_the_known_trap():
    """Above max_cholesky_size gpytorch switches to CG and LOVE: measured wrong by > 1e-2 here."""
    X, y = labelled(np.random.default_rng(4), n=500)
    exact, default = (
        GPyTorchReference("se", 10.0, 0.05, 1.0),
        GPyTorchReference("se", 10.0, 0.05, 1.0, exact=False),
    )
    exact.add(X, y)
    default.add(X, y)
    q = np.random.default_rng(5).uniform(-20, 20, (300, 3))
    assert np.abs(exact.predict(q)["var"] - default.predict(q)["var"]).max() > 1e-2


def test_a_mesh_part_s_nominal_section_is_the_touchable_surface_not_the_block(tmp_path):
    """Issue 24, item 7: for a part given as a mesh, the nominal circumscribed diameter was the
    block's outer outline (184.391 mm for a Ø60 bore), so diameter_error_mm read 124 mm."""
    from metrology.config import PartSection
    from metrology.measure import nominal_section, reference_mesh
    from metrology.parts import PARTS

    path = tmp_path / "bore.stl"
    PARTS["obj1"].mesh().export(path)
    part = PartSection(
        type="cavity",
        mesh=str(path),
        workspace_min_mm=(-35.0, -35.0, -18.0),
        workspace_max_mm=(35.0, 35.0, -2.0),
        start_mm=(0.0, 0.0, -10.0),
        section_z_mm=-15.0,
    )
    mesh = reference_mesh(part)
    z, nominal = nominal_section(part, mesh, tip_radius_mm=10.0)
    assert z == -15.0 and abs(nominal - 60.0) < 0.01
    assert nominal_section(part, mesh)[1] > 150.0  # without the tip: every outline of the plane
