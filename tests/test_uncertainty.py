"""gpis.uncertainty: joint posterior draws and the contacts' correlated scatter."""

import numpy as np
import pytest

from metrology.config import GpisSection
from metrology.gpis import ERGPIS, ContactScatter
from tests.samples import bore_data, explore


def test_surface_errors_are_joint_posterior_draws_along_the_normal():
    contacts, void = bore_data(300, np.random.default_rng(8))
    er = explore(contacts, void)
    x = er.surface([-25, -25, -16], [25, 25, -4]).points
    th = np.arctan2(x[:, 1], x[:, 0])
    near = np.flatnonzero(np.abs(x[:, 2] + 10) < 1)
    pick = near[np.argsort(th[near])][:: max(1, len(near) // 40)]  # a ring of points round the bore
    draws = er.surface_errors(x, ContactScatter(0.0, 0.0, 0.0, 0)).draws(
        pick, 4000, np.random.default_rng(1)
    )
    assert draws.shape == (4000, len(pick))
    sigma = er.surface_sigma_mm(x[pick])
    np.testing.assert_allclose(draws.std(axis=0), sigma, rtol=0.08)  # 4000 draws: ±2.2 % (1σ)
    corr = np.corrcoef(draws.T)
    gap = (
        np.abs(np.angle(np.exp(1j * (th[pick][:, None] - th[pick][None])))) * 20
    )  # mm along the ring
    assert corr[(gap > 0) & (gap < 2)].mean() > 0.7  # neighbours move together ...
    assert abs(corr[gap > 40].mean()) < 0.2  # ... far-apart points do not
    twice = er.surface_errors(x, ContactScatter(0.05, 0.0, 0.6, 100)).draws(
        pick, 4000, np.random.default_rng(1)
    )
    np.testing.assert_allclose(twice, 2.0 * draws)  # all AR(1), ρ = 0.6: sqrt(1.6 / 0.4) = 2


def test_contact_scatter_separates_correlated_and_white_errors_along_the_strokes():
    """Contacts along 72 horizontal strokes round a bore, 0.6 mm apart, with radial errors: white
    0.02 mm, plus (the second time) AR(1) 0.04 mm with ρ = 0.6 between consecutive contacts. The
    estimator is a ratio of variogram differences: on 2,500 contacts it scatters by about ±20 %
    (seen on raw sequences)."""
    rng = np.random.default_rng(5)
    strokes = [
        (z, th0)
        for z in np.linspace(-17, -3, 12)
        for th0 in np.linspace(0, 2 * np.pi, 6, endpoint=False) + rng.uniform(0, 1)
    ]
    th = np.concatenate([th0 + np.arange(40) * 0.6 / 20 for _, th0 in strokes])
    z = np.concatenate([np.full(40, z0) for z0, _ in strokes])
    found = {}
    for name, sd_c in (("white", 0.0), ("ar1", 0.04)):
        e = np.zeros(len(th))
        innovation = rng.normal(0, sd_c, len(th))
        for i in range(len(th)):
            e[i] = 0.6 * e[i - 1] + 0.8 * innovation[i] if i % 40 else innovation[i]
        e += rng.normal(0, 0.02, len(th))
        contacts = np.c_[(20 + e) * np.cos(th), (20 + e) * np.sin(th), z]
        void = bore_data(1500, np.random.default_rng(6))[1]
        er = ERGPIS(GpisSection(device="cpu"), np.random.default_rng(0))
        for k in range(len(strokes)):  # a stroke an update, in the order the probe went
            er.update(contacts[40 * k : 40 * k + 40], void[20 * k : 20 * k + 20])
        found[name] = er.contact_scatter()
    white, ar1 = found["white"], found["ar1"]
    assert (
        white.runs > 2000
        and white.inflation == 1.0
        and white.white_sd_mm == pytest.approx(0.02, rel=0.1)
    )
    assert ar1.autocorrelation == pytest.approx(0.6, abs=0.15)  # measured 0.58
    assert ar1.correlated_sd_mm == pytest.approx(
        0.04, rel=0.2
    ) and ar1.white_sd_mm == pytest.approx(0.02, rel=0.2)
    expected = np.sqrt((0.04**2 * 1.6 / 0.4 + 0.02**2) / (0.04**2 + 0.02**2))  # 1.84
    assert ar1.inflation == pytest.approx(expected, rel=0.2)  # measured 1.77
    assert (
        ContactScatter(0.05, 0.0, -0.3, 10).inflation == 1.0
        and ContactScatter(0.0, 0.0, 0.0, 0).inflation == 1.0
    )
