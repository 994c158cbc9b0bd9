"""gpis.model: ER-GPIS queries, σ, training-set bookkeeping, auxiliary points, the point filter."""

import numpy as np
import pytest

from metrology.config import GpisSection
from metrology.gpis.model import ParkedGP
from tests.samples import bore_data, explore


def test_query_gives_planner_quantities():
    contacts, void = bore_data(300, np.random.default_rng(11))
    er = explore(contacts, void)
    q = er.query([15.0, 0.0, -10.0])
    assert q.exploration_var >= 0 and q.exploration_var_grad.shape == (3,)
    assert q.toward_surface[0] > 0.8  # from inside the bore, the wall is outward


def test_surface_sigma_is_the_posterior_sd_along_the_normal_with_one_solve(monkeypatch):
    contacts, void = bore_data(300, np.random.default_rng(8))
    er = explore(contacts, void)
    x = er.surface([-25, -25, -16], [25, 25, -4]).points[:200]
    p = er.rgpis.predict(x, gradients=True)
    expected = np.sqrt(p["var"]) / np.linalg.norm(p["mean_grad"], axis=1)
    backward = []
    solve = er.rgpis._solve_Lt
    monkeypatch.setattr(er.rgpis, "_solve_Lt", lambda b: backward.append(b.shape) or solve(b))
    np.testing.assert_allclose(er.surface_sigma_mm(x), expected, rtol=1e-10)
    assert backward == []  # no solve for the variance's gradient, which σ does not need


def test_single_gpis_baseline_finds_the_bore_too():
    contacts, void = bore_data(600, np.random.default_rng(12))
    er = explore(contacts, void, cfg=GpisSection(device="cpu", model="single"))
    assert er.rgpis is None
    s = er.surface([-25, -25, -16], [25, 25, -4])
    assert np.median(np.abs(np.linalg.norm(s.points[:, :2], axis=1) - 20.0)) < 0.5


def test_voxel_dedup_and_point_filter_bound_the_training_set():
    contacts, void = bore_data(600, np.random.default_rng(13))
    free = explore(contacts, void)
    bounded = explore(
        contacts, void, cfg=GpisSection(device="cpu", max_points=500, point_filter=True)
    )
    assert bounded.egpis.n <= 500 and bounded.rgpis.n <= 500 < free.egpis.n
    again = free.update(contacts[:50], void[:50])  # the same points again add nothing
    assert again == (0, 0)


def test_rgpis_auxiliary_points_fill_the_explored_void_not_the_void_samples():
    """R-GPIS's zeros are its own uniform draws from the explored void, so μ_R ≠ 1 − μ_E."""
    contacts, void = bore_data(600, np.random.default_rng(14))
    er = explore(
        contacts, void, batch=600
    )  # one update: every contact is known when the points are drawn
    aux = er.rgpis.X[er.rgpis.y == 0]
    assert len(aux) == pytest.approx(0.25 * len(er.contacts), abs=20)
    from scipy.spatial import cKDTree

    rho = er.cfg.void_spacing_mm
    assert cKDTree(er.void).query(aux)[0].max() <= rho  # inside the explored void volume ...
    assert cKDTree(er.contacts).query(aux)[0].min() >= rho  # ... clear of the contacts
    assert not np.any(np.all(np.isin(aux, er.void), axis=1))  # and none is a void sample itself
    q = np.random.default_rng(1).uniform(-15, 15, (200, 3))
    mu_e = er.egpis.predict(q, variance=False)["mean"]
    mu_r = er.rgpis.predict(q, variance=False)["mean"]
    assert np.abs(mu_r - (1 - mu_e)).max() > 0.05


def test_point_filter_keeps_a_known_place_whose_normal_disagrees():
    """A contact where the model is sure is dropped, unless the force there says the surface
    turned."""
    contacts, void = bore_data(900, np.random.default_rng(15))
    radial = np.c_[contacts[:, :2], np.zeros(len(contacts))] / 20.0
    er = explore(contacts, void, -radial)
    er.cfg = GpisSection(device="cpu", point_filter=True)
    again, agree = contacts[:30] + 0.3, -radial[:30]
    turned = np.tile([0.0, 0.0, -1.0], (30, 1))  # as if the probe pressed on a floor here
    assert not np.any(er._informative(again, agree))
    assert np.all(er._informative(again, turned))


def test_growing_index_counts_like_brute_force_as_the_set_grows():
    from metrology.gpis import GrowingIndex

    rng = np.random.default_rng(12)
    index, points = GrowingIndex(), np.empty((0, 3))
    for size in (300, 40, 40, 500, 10):  # appends below and above the rebuild threshold
        points = np.r_[points, rng.uniform(-10, 10, (size, 3))]
        x = rng.uniform(-10, 10, (50, 3))
        brute = (np.linalg.norm(x[:, None] - points[None], axis=-1) <= 2.0).sum(1)
        np.testing.assert_array_equal(index.count_within(points, x, 2.0), brute)


def test_a_parked_e_gpis_keeps_its_training_set_and_comes_back_the_same():
    """After the exploration the E-GPIS's posterior is dropped (memory); its training set stays
    for the checkpoint and the stats, and a later query rebuilds it to the same answers."""
    contacts, void = bore_data(300, np.random.default_rng(8))
    for solver in ("exact", "inducing"):
        er = explore(contacts, void, cfg=GpisSection(device="cpu", solver=solver))
        x = contacts[:20] + 1.0
        before, n, X = er.exploration_variance(x), er.egpis.n, er.egpis.X.copy()
        er.park_exploration()
        assert isinstance(er.egpis, ParkedGP) and er.egpis.n == n
        np.testing.assert_array_equal(er.state()["e_X"], X)
        # built at once against step by step: the same to rounding (1e-10 of the prior variance)
        prior = er.cfg.signal_variance
        np.testing.assert_allclose(er.exploration_variance(x), before, rtol=0, atol=1e-8 * prior)
        assert not isinstance(er.egpis, ParkedGP)  # rebuilt by the query


def test_a_parked_model_keeps_its_surface_errors_and_frees_its_factors():
    """Once the part is measured both GPs are parked (the run's files come from its results); a
    PosteriorErrors made before holds no GP of its own, so it neither keeps the factors alive nor
    draws differently afterwards: the surface GP is rebuilt to the same posterior."""
    import weakref

    contacts, void = bore_data(300, np.random.default_rng(8))
    for solver in ("exact", "inducing"):
        er = explore(contacts, void, cfg=GpisSection(device="cpu", solver=solver))
        points = contacts[:30] + 0.01
        errors = er.surface_errors(points)
        before = errors.draws(np.arange(30), 4, np.random.default_rng(2))
        surface = weakref.ref(er.rgpis)
        er.park()
        assert isinstance(er.egpis, ParkedGP) and isinstance(er.rgpis, ParkedGP)
        assert surface() is None  # nothing holds the old posterior
        after = errors.draws(np.arange(30), 4, np.random.default_rng(2))
        # rebuilt at once against grown step by step: the same to a nanometre (draws ~0.1 mm)
        np.testing.assert_allclose(after, before, rtol=0, atol=1e-6)
        assert not isinstance(er.rgpis, ParkedGP)  # rebuilt by the draw
