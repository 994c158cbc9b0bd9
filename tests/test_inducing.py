"""gpis.inducing: the projected-process GP against the exact GP on the same points.

The bounds are the ones BENCHMARKS.md "Scale" states for the default spacing (a quarter of the
length scale): surface position (the mean's error over its gradient's norm) within 2 µm, the
variance within 5 % (+1e-6), the mean's gradient within 0.5°, the variance's gradient within
10 % of its size (+1e-5)."""

import numpy as np
import pytest
import torch

from metrology.config import GpisSection
from metrology.gpis import ERGPIS, ExactGP, GPError, InducingGP, make_kernel
from metrology.gpis.inducing import UPDATE_BLOCK, LowerTriangular
from tests.samples import bore_data, explore, labelled

SPACING = 2.5


def dome(rng, n=1500):
    """E-GPIS data on a dome z = 25 exp(-ρ²/2·25²) (OBJ.7's shape, probe centres 10 mm above it):
    contacts labelled 0, void points above labelled 1."""
    xy = rng.uniform(-40, 40, (n, 2))
    z = 25 * np.exp(-(xy**2).sum(1) / (2 * 25**2)) + 10 + rng.normal(0, 0.02, n)
    void_xy = rng.uniform(-40, 40, (n, 2))
    void_z = 25 * np.exp(-(void_xy**2).sum(1) / (2 * 25**2)) + 10 + rng.uniform(2, 12, n)
    X = np.r_[np.c_[xy, z], np.c_[void_xy, void_z]]
    return X, np.r_[np.zeros(n), np.ones(n)], np.c_[xy, z]


def both(X, y, prior=1.0, spacing=SPACING, batch=None):
    kernel = make_kernel("se", 10.0)
    exact, ind = (
        ExactGP(kernel, 0.05, prior, "cpu"),
        InducingGP(kernel, 0.05, prior, "cpu", spacing),
    )
    exact.add(X, y)
    for i in range(0, len(X), batch or len(X)):
        ind.add(X[i : i + (batch or len(X))], y[i : i + (batch or len(X))])
    return exact, ind


def assert_within_bounds(exact, ind, q):
    e, a = exact.predict(q, gradients=True), ind.predict(q, gradients=True)
    g = np.linalg.norm(e["mean_grad"], axis=1)
    position = np.abs(a["mean"] - e["mean"]) / g
    assert position.max() < 0.002, f"surface position off by up to {position.max() * 1e3:.2f} µm"
    assert np.all(np.abs(a["var"] - e["var"]) <= 0.05 * e["var"] + 1e-6)
    cos = np.einsum("ij,ij->i", a["mean_grad"], e["mean_grad"]) / g
    cos /= np.linalg.norm(a["mean_grad"], axis=1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.5
    err = np.linalg.norm(a["var_grad"] - e["var_grad"], axis=1)
    assert np.all(err <= 0.1 * np.linalg.norm(e["var_grad"], axis=1) + 1e-5)


@pytest.mark.parametrize("shape", ["bore", "dome"])
def test_mean_variance_and_gradients_within_the_stated_bounds_of_the_exact_gp(shape):
    rng = np.random.default_rng(1)
    if shape == "bore":
        X, y = labelled(rng, n=1200)
        on = X[y == 0][:300]
    else:
        X, y, on = dome(rng)
        on = on[:300]
    exact, ind = both(X, y, batch=60)
    assert ind.m < 0.5 * ind.n  # fewer inducing points than data (and far fewer at scale)
    assert_within_bounds(exact, ind, on)


def test_adding_in_batches_equals_adding_at_once():
    X, y, on = dome(np.random.default_rng(2), n=800)
    _, once = both(X, y)
    _, batched = both(X, y, batch=37)
    assert np.array_equal(once.Z, batched.Z)  # the inducing points depend on the data's order only
    a, b = once.predict(on[:100], gradients=True), batched.predict(on[:100], gradients=True)
    for key in a:  # the growth's rounding (up to 1.3e-6 seen, on one thread): 1e-6 of μ is a
        np.testing.assert_allclose(a[key], b[key], atol=3e-6)  # nanometre of surface here


def test_the_fused_few_point_query_equals_the_general_one(monkeypatch):
    X, y, on = dome(np.random.default_rng(3), n=600)
    _, ind = both(X, y, batch=50)
    general = ind.predict(on[:40], gradients=True)  # 40 points: past the fused path
    for i in range(0, 40, 8):
        few = ind.predict(on[i : i + 8], gradients=True)
        for key in few:
            np.testing.assert_allclose(few[key], general[key][i : i + 8], atol=1e-10)
    monkeypatch.setattr("metrology.gpis.inducing.QUERY_CHUNK_ELEMENTS", 7 * ind.m)  # 7 a chunk
    chunked = ind.predict(on[:40], gradients=True)
    for key in chunked:
        np.testing.assert_allclose(chunked[key], general[key], atol=1e-12)


def test_covariance_is_the_joint_posterior_and_matches_the_exact_one():
    X, y = labelled(np.random.default_rng(4), n=900)
    exact, ind = both(X, y, batch=100)
    q = X[y == 0][:60]
    C, E = ind.covariance(q), exact.covariance(q)
    np.testing.assert_allclose(np.diag(C), ind.predict(q)["var"], rtol=1e-9, atol=1e-14)
    assert np.abs(C - E).max() <= 0.05 * np.abs(np.diag(E)).max()
    assert np.linalg.eigvalsh(0.5 * (C + C.T)).min() > -1e-10


def test_no_data_is_the_prior_and_remove_rebuilds():
    ind = InducingGP(make_kernel("se", 10.0), 0.05, 1.0, "cpu", SPACING)
    p = ind.predict(np.zeros((3, 3)), gradients=True)
    assert np.all(p["mean"] == 1.0) and np.all(p["var"] == 1.0) and not p["var_grad"].any()
    X, y = labelled(np.random.default_rng(5), n=300)
    ind.add(X, y)
    ind.remove(np.arange(0, len(X), 2))
    fresh = InducingGP(make_kernel("se", 10.0), 0.05, 1.0, "cpu", SPACING)
    fresh.add(X[1::2], y[1::2])
    np.testing.assert_array_equal(ind.X, fresh.X)
    np.testing.assert_allclose(ind.predict(X[:50])["mean"], fresh.predict(X[:50])["mean"])


def test_bad_spacing_is_refused():
    with pytest.raises(ValueError, match="spacing"):
        InducingGP(make_kernel("se", 10.0), 0.05, 1.0, "cpu", 0.0)
    with pytest.raises(ValueError, match="inducing_spacing_mm"):
        GpisSection(solver="inducing", inducing_spacing_mm=0.1)


def test_an_unfactorisable_matrix_names_the_way_out(monkeypatch):
    """A factorisation that fails (in place through SciPy on the CPU, or torch's) is a GPError that
    says what to change, not LAPACK's message."""
    import scipy.linalg

    X, y = labelled(np.random.default_rng(6), n=100)

    def fails(*args, **kwargs):
        raise scipy.linalg.LinAlgError("2-th leading minor of the array is not positive definite")

    monkeypatch.setattr(scipy.linalg, "cholesky", fails)
    ind = InducingGP(make_kernel("se", 10.0), 0.05, 1.0, "cpu", SPACING)
    with pytest.raises(GPError, match="solver = 'exact'"):
        ind.add(X, y)
    monkeypatch.setattr(
        torch.linalg, "cholesky_ex", lambda A, **kw: (A, torch.tensor(1, dtype=torch.int32))
    )
    with pytest.raises(GPError, match="raise gpis.inducing_spacing_mm"):
        ind._cholesky(torch.eye(3, dtype=torch.float64), "testing")


def test_er_gpis_on_inducing_points_finds_the_same_bore_surface_and_uncertainty():
    """The whole model, both solvers on the same explored bore: S_recon within 0.01 mm of the
    exact model's, σ along the normal within 5 %; the checkpoint rebuilds the same model."""
    contacts, void = bore_data(900, np.random.default_rng(7), noise=0.02)
    exact = explore(contacts, void)
    cfg = GpisSection(device="cpu", solver="inducing")
    ind = explore(contacts, void, cfg=cfg)
    assert isinstance(ind.rgpis, InducingGP) and isinstance(ind.egpis, InducingGP)
    box = ([-25, -25, -16], [25, 25, -4])
    s = ind.surface(*box)
    p = exact.rgpis.predict(s.points, gradients=True)
    level = np.median(exact._contact_levels())
    off = np.abs(p["mean"] - level) / np.linalg.norm(p["mean_grad"], axis=1)
    assert np.percentile(off, 99) < 0.01
    sig_e, sig_i = exact.surface_sigma_mm(s.points[:300]), ind.surface_sigma_mm(s.points[:300])
    np.testing.assert_allclose(sig_i, sig_e, rtol=0.05)
    again = ERGPIS.from_state(cfg, np.random.default_rng(0), ind.state())
    assert np.array_equal(again.rgpis.Z, ind.rgpis.Z)
    np.testing.assert_allclose(
        again.rgpis.predict(s.points[:100])["mean"],
        ind.rgpis.predict(s.points[:100])["mean"],
        atol=1e-7,
    )
    q_e, q_i = exact.query([15.0, 0.0, -10.0]), ind.query([15.0, 0.0, -10.0])
    assert q_i.exploration_var == pytest.approx(q_e.exploration_var, rel=0.05, abs=1e-6)
    assert np.dot(q_i.toward_surface, q_e.toward_surface) > np.cos(np.radians(0.5))


def test_auto_stays_exact_while_small_then_scales_up_and_a_checkpoint_does_the_same(monkeypatch):
    contacts, void = bore_data(900, np.random.default_rng(8), noise=0.02)
    small = explore(contacts[:200], void[:400], cfg=GpisSection(device="cpu", solver="auto"))
    assert isinstance(small.egpis, ExactGP) and isinstance(small.rgpis, ExactGP)
    assert small.scaled_up == []
    cfg = GpisSection(device="cpu", solver="auto", exact_max_points=700)
    er = explore(contacts, void, cfg=cfg)
    assert isinstance(er.egpis, InducingGP) and isinstance(er.rgpis, InducingGP)
    assert er.egpis.spacing_mm == cfg.exploration_spacing_mm
    assert er.rgpis.spacing_mm == cfg.inducing_spacing_mm
    assert any(line.startswith("E-GPIS past 700 points") for line in er.scaled_up)
    exact = explore(contacts, void)  # the default: exact
    x = er.surface([-25, -25, -16], [25, 25, -4]).points[:200]
    p = exact.rgpis.predict(x, gradients=True)
    off = np.abs(er.rgpis.predict(x)["mean"] - p["mean"]) / np.linalg.norm(p["mean_grad"], axis=1)
    assert off.max() < 0.002
    exact_adds, add = [], ExactGP.add
    monkeypatch.setattr(
        ExactGP, "add", lambda gp, X, *a, **k: exact_adds.append(len(X)) or add(gp, X, *a, **k)
    )
    again = ERGPIS.from_state(cfg, np.random.default_rng(0), er.state())
    assert isinstance(again.egpis, InducingGP) and isinstance(again.rgpis, InducingGP)
    assert exact_adds == []  # straight onto inducing points: no exact factor of every point first
    assert again.egpis.m == er.egpis.m and again.rgpis.m == er.rgpis.m
    np.testing.assert_allclose(
        again.rgpis.predict(x)["mean"], er.rgpis.predict(x)["mean"], atol=1e-6
    )


def test_a_panelled_triangle_grows_solves_multiplies_and_updates_as_the_square_does():
    """Grown in steps across panels (a few rows, a panel's edge, several panels), the panelled
    factor holds its rows; its solves, products and rank-k update equal the dense square's."""
    rng = np.random.default_rng(4)
    L = LowerTriangular(torch.device("cpu"), rows=UPDATE_BLOCK)
    ref = np.zeros((0, 0))
    for m in (1, 3, UPDATE_BLOCK, UPDATE_BLOCK + 5, 3 * UPDATE_BLOCK + 11):
        k = len(ref)
        rows = np.tril(rng.normal(size=(m - k, m)), k)  # rows k..m, lower triangular
        rows[:, k:] += np.eye(m - k) * 3 * np.sqrt(m)  # well conditioned
        L.grow(m)
        L.set_rows(k, torch.as_tensor(rows))
        grown = np.zeros((m, m))
        grown[:k, :k], grown[k:] = ref, rows
        ref = grown
        np.testing.assert_array_equal(L.dense().numpy(), ref)
    m, rows = len(ref), UPDATE_BLOCK
    # half the square, a half panel's strip along the diagonal and the last panel's unused rows
    held = sum(p.numel() for p in L.offs + L.diags)
    assert held <= m * m / 2 + m * rows / 2 + rows * (m + rows)
    b, X = rng.normal(size=(len(ref), 3)), rng.normal(size=(2, len(ref)))
    t = torch.as_tensor
    np.testing.assert_allclose(L.solve(t(b)).numpy(), np.linalg.solve(ref, b), rtol=1e-10)
    np.testing.assert_allclose(L.solve_t(t(b)).numpy(), np.linalg.solve(ref.T, b), rtol=1e-10)
    np.testing.assert_allclose(L.left(t(X)).numpy(), X @ ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(L.left_t(t(X)).numpy(), X @ ref.T, rtol=1e-12, atol=1e-12)
    V = rng.normal(size=(len(ref), 7))
    L.update(t(V))
    expected = np.linalg.cholesky(ref @ ref.T + V @ V.T)
    np.testing.assert_allclose(L.dense().numpy(), expected, rtol=1e-9, atol=1e-9)
    L.identity(5)
    np.testing.assert_array_equal(L.dense().numpy(), np.eye(5))


def test_the_panelled_triangle_borders_and_squares_as_the_dense_one():
    """LowerTriangular.border writes new rows where they go; gram() is L Lᵀ block by block; the
    in-place factorisation gives torch's factor and leaves zeros above the diagonal."""
    rng = np.random.default_rng(3)
    L = LowerTriangular(torch.device("cpu"), rows=64)
    dense = np.zeros((0, 0))
    for k in (50, 1, 90, 64):  # across panel boundaries
        m = len(dense)
        left, corner = rng.normal(size=(k, m)), np.tril(rng.normal(size=(k, k)))
        L.border(torch.from_numpy(left), torch.from_numpy(corner))
        dense = np.block([[dense, np.zeros((m, k))], [left, corner]])
        np.testing.assert_array_equal(L.dense().numpy(), dense)
    np.testing.assert_allclose(L.gram().numpy(), dense @ dense.T, rtol=0, atol=1e-12)
    ind = InducingGP(make_kernel("se", 10.0), 0.05, 0.0, "cpu", SPACING)
    A = torch.from_numpy(dense @ dense.T + np.eye(len(dense)))
    expected = torch.linalg.cholesky(A)
    got = ind._cholesky(A.clone(), "testing", overwrite=True)
    np.testing.assert_allclose(got.numpy(), expected.numpy(), rtol=0, atol=1e-10)
    assert np.all(np.triu(got.numpy(), 1) == 0)
