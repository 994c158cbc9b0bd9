import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from metrology.config import GpisSection
from metrology.gpis import ERGPIS, ContactScatter, ExactGP, GPError, make_kernel, resolve_device
from metrology.gpis.reference import GPyTorchReference, gpytorch_kernel

RNG = np.random.default_rng(0)


def bore_data(n, rng, noise=0.0, radius=20.0):
    """Probe-centre contacts on a cylinder (a Ø60 bore, r = 10 tip) and void points inside it."""
    th, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(-18, -2, n)
    contacts = np.c_[radius * np.cos(th), radius * np.sin(th), z] + rng.normal(0, noise, (n, 3)) * (
        noise > 0
    )
    rv, tv, zv = (
        (radius - 2) * np.sqrt(rng.uniform(0, 1, 2 * n)),
        rng.uniform(0, 2 * np.pi, 2 * n),
        rng.uniform(-18, -2, 2 * n),
    )
    return contacts, np.c_[rv * np.cos(tv), rv * np.sin(tv), zv]


@pytest.mark.parametrize("name", ["se", "matern52"])
def test_kernels_equal_gpytorch(name):
    a, b = (
        torch.as_tensor(RNG.uniform(-20, 20, (40, 3))),
        torch.as_tensor(RNG.uniform(-20, 20, (30, 3))),
    )
    ours = make_kernel(name, 7.0, 1.7)(a, b)
    ref = gpytorch_kernel(name, 7.0, 1.7)(a, b).to_dense().detach()
    torch.testing.assert_close(ours, ref, atol=1e-12, rtol=1e-10)


@pytest.mark.parametrize("name, length", [("se", 10.0), ("matern52", 10.0), ("thin_plate", 120.0)])
def test_gradients_match_finite_differences(name, length):
    gp = ExactGP(make_kernel(name, length), 0.1, 0.3, "cpu")
    gp.add(RNG.uniform(-20, 20, (80, 3)), RNG.uniform(0, 1, 80))
    q, e = RNG.uniform(-15, 15, (10, 3)), 1e-5
    p = gp.predict(q, gradients=True)
    for key, grad in (("mean", "mean_grad"), ("var", "var_grad")):
        fd = np.stack(
            [
                (gp.predict(q + e * d)[key] - gp.predict(q - e * d)[key]) / (2 * e)
                for d in np.eye(3)
            ],
            1,
        )
        np.testing.assert_allclose(p[grad], fd, atol=1e-7)


def _labelled(rng, n=300):
    contacts, void = bore_data(n, rng, noise=0.05)
    return np.r_[contacts, void], np.r_[np.zeros(len(contacts)), np.ones(len(void))]


def test_incremental_equals_batch():
    X, y = _labelled(np.random.default_rng(1))
    batch = ExactGP(make_kernel("se", 10.0), 0.05, 1.0, "cpu")
    batch.add(X, y)
    inc = ExactGP(
        make_kernel("se", 10.0), 0.05, 1.0, "cpu", tail_limit=100
    )  # folds the tail on the way
    for i in range(0, len(X), 20):
        inc.add(X[i : i + 20], y[i : i + 20])
    assert len(inc._L0) > 100  # folded, some of them into the spare buffer of an earlier fold
    q = np.random.default_rng(2).uniform(-25, 25, (200, 3))
    a, b = inc.predict(q, gradients=True), batch.predict(q, gradients=True)
    for key in a:
        np.testing.assert_allclose(a[key], b[key], atol=1e-8)
    for i in range(0, 20, 4):  # a few points at a time take the fused single-solve path
        few = inc.predict(q[i : i + 4], gradients=True)
        for key in few:
            np.testing.assert_allclose(few[key], b[key][i : i + 4], atol=1e-8)


def test_refactorisation_comes_when_the_appended_points_outnumber_the_factorised_ones(monkeypatch):
    X, y = _labelled(np.random.default_rng(1), n=100)
    gp = ExactGP(make_kernel("se", 10.0), 0.05, 1.0, "cpu", refactor_every=50)
    sizes = []
    monkeypatch.setattr(gp, "refactor", lambda: sizes.append(gp.n) or ExactGP.refactor(gp))
    for i in range(0, len(X), 10):
        gp.add(X[i : i + 10], y[i : i + 10])
    assert sizes == [
        10,
        70,
        150,
    ]  # after 50 appended points while small, then each time the set doubles
    ref = ExactGP(make_kernel("se", 10.0), 0.05, 1.0, "cpu")
    ref.add(X, y)
    q = RNG.uniform(-20, 20, (50, 3))
    np.testing.assert_allclose(gp.predict(q)["var"], ref.predict(q)["var"], atol=1e-10)


def test_the_next_query_rides_on_the_update_and_equals_a_fresh_solve(monkeypatch):
    X, y = _labelled(np.random.default_rng(1), n=150)
    batch = ExactGP(make_kernel("se", 10.0), 0.05, 1.0, "cpu")
    batch.add(X, y)
    gp = ExactGP(make_kernel("se", 10.0), 0.05, 1.0, "cpu", tail_limit=60)
    gp.add(X[:100], y[:100])
    probe = np.array([[12.0, -3.0, -9.0]])
    for i in range(100, len(X), 25):
        gp.add(X[i : i + 25], y[i : i + 25], next_query=probe)
    solves = []
    monkeypatch.setattr(gp, "_solve_L", lambda b: solves.append(b) or ExactGP._solve_L(gp, b))
    ours, ref = gp.predict(probe, gradients=True), batch.predict(probe, gradients=True)
    assert not solves  # answered from the update's solve
    for key in ref:
        np.testing.assert_allclose(ours[key], ref[key], atol=1e-8)
    mean_only = gp.predict(probe, variance=False, gradients=True)  # R-GPIS's query
    np.testing.assert_allclose(mean_only["mean_grad"], ref["mean_grad"], atol=1e-8)
    gp.predict(probe + 1.0, gradients=True)  # another point: a solve of its own
    assert len(solves) == 1
    gp.remove([0])  # the model changed: the cached solve is gone
    solves.clear()
    gp.predict(probe, gradients=True)
    assert len(solves) == 1
    with pytest.raises(ValueError, match="at most"):
        gp.add(X[:2] + 0.5, y[:2], next_query=np.zeros((17, 3)))


def test_removal_equals_a_fit_without_the_points():
    X, y = _labelled(np.random.default_rng(3), n=100)
    gp = ExactGP(make_kernel("matern52", 10.0), 0.05, 1.0, "cpu")
    gp.add(X, y)
    gp.remove([0, 5, 17])
    ref = ExactGP(make_kernel("matern52", 10.0), 0.05, 1.0, "cpu")
    ref.add(np.delete(X, [0, 5, 17], axis=0), np.delete(y, [0, 5, 17]))
    q = RNG.uniform(-20, 20, (50, 3))
    np.testing.assert_allclose(gp.predict(q)["var"], ref.predict(q)["var"], atol=1e-10)


@pytest.mark.parametrize("name, length", [("se", 10.0), ("matern52", 10.0), ("thin_plate", 120.0)])
def test_refactorisation_is_the_plain_cholesky_to_the_bit_in_one_buffer(name, length):
    X, _ = _labelled(np.random.default_rng(5), n=200)  # 600 points: three bands of K's columns
    gp = ExactGP(make_kernel(name, length), 0.05, 1.0, "cpu")
    gp.add(X, np.zeros(len(X)))
    kernel = make_kernel(name, length)
    K = kernel(gp._X, gp._X) + 0.05**2 * torch.eye(len(X), dtype=torch.float64)
    assert torch.equal(
        gp._L0, torch.linalg.cholesky(K)
    )  # the trajectories of earlier runs stay the same
    assert gp._L0.data_ptr() == gp._base.data_ptr() and gp._base.numel() == len(X) ** 2


def test_chunked_queries_equal_one_chunk(monkeypatch):
    X, y = _labelled(np.random.default_rng(6), n=100)
    gp = ExactGP(make_kernel("se", 10.0), 0.05, 1.0, "cpu")
    gp.add(X, y)
    q = np.random.default_rng(7).uniform(-25, 25, (333, 3))
    whole = gp.predict(q, gradients=True)
    monkeypatch.setattr(
        "metrology.gpis.gp.QUERY_CHUNK_ELEMENTS", 40 * gp.n
    )  # 9 chunks, the last one short
    monkeypatch.setattr("metrology.gpis.gp.MEAN_CHUNK_ELEMENTS", 40 * gp.n)
    for variance, gradients in ((True, True), (False, True), (True, False), (False, False)):
        parts = gp.predict(q, variance=variance, gradients=gradients)
        assert set(parts) == {
            k for k in whole if (variance or "var" not in k) and (gradients or "grad" not in k)
        }
        for key, value in parts.items():
            np.testing.assert_allclose(value, whole[key], rtol=1e-12, atol=1e-12)


MEMORY_PROBE = """
import numpy as np
from metrology.gpis import ExactGP, make_kernel
def kib(key):
    return next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith(key))
def reset_peak():
    open("/proc/self/clear_refs", "w").write("5")
n = 3000
rng = np.random.default_rng(0)
gp = ExactGP(make_kernel("se", 10.0), 0.05, 1.0, "cpu")
gp.add(rng.uniform(-40, 40, (n, 3)), np.zeros(n))
reset_peak(); start = kib("VmRSS")
gp.refactor()
refactor = (kib("VmHWM") - start) * 1024 / (n * n * 8)
start = kib("VmRSS")
gp.predict(rng.uniform(-40, 40, (40000, 3)), variance=False, gradients=True)
print(refactor, (kib("VmRSS") - start) / 1024)
"""


@pytest.mark.skipif(
    not os.path.exists("/proc/self/clear_refs"), reason="needs Linux's peak-RSS reset"
)
def test_refactorisation_and_chunked_queries_keep_memory_bounded():
    """A refactorisation peaks at the factor plus a band (it was three factors), and a long chunked
    query leaves nothing behind (it left 2.5 GB at this size: glibc's heap, split by the
    answers)."""
    out = subprocess.run(
        [sys.executable, "-c", MEMORY_PROBE],
        capture_output=True,
        text=True,
        check=True,
        env=os.environ | {"OMP_NUM_THREADS": "1"},
    )
    factors, left_mib = map(float, out.stdout.split())
    assert factors < 1.6
    assert left_mib < 200


def test_variance_is_small_at_data_and_the_prior_far_away():
    gp = ExactGP(make_kernel("se", 10.0, 1.0), 0.01, 1.0, "cpu")
    X = RNG.uniform(-10, 10, (200, 3))
    gp.add(X, np.zeros(200))
    assert gp.predict(X[:20])["var"].max() < 1e-3
    far = gp.predict([[500.0, 0, 0]])
    assert far["var"][0] == pytest.approx(1.0) and far["mean"][0] == pytest.approx(1.0)


def test_float64_throughout():
    gp = ExactGP(make_kernel("se", 10.0), 0.05, 0.0, "cpu")
    gp.add(RNG.uniform(-5, 5, (10, 3)), np.ones(10))
    assert gp._L0.dtype == torch.float64 and gp.alpha.dtype == torch.float64
    assert gp.predict([[0.0, 0, 0]])["mean"].dtype == np.float64


def test_matches_gpytorch_configured_exact():
    X, y = _labelled(np.random.default_rng(4), n=500)  # N = 1500, above gpytorch's 800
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
    X, y = _labelled(np.random.default_rng(4), n=500)
    exact, default = (
        GPyTorchReference("se", 10.0, 0.05, 1.0),
        GPyTorchReference("se", 10.0, 0.05, 1.0, exact=False),
    )
    exact.add(X, y)
    default.add(X, y)
    q = np.random.default_rng(5).uniform(-20, 20, (300, 3))
    assert np.abs(exact.predict(q)["var"] - default.predict(q)["var"]).max() > 1e-2


def test_thin_plate_with_r_the_largest_distance_is_not_positive_definite():
    X = np.random.default_rng(6).uniform(-20, 20, (400, 3))
    big_r = float(np.max(np.linalg.norm(X[:, None] - X[None], axis=-1)))
    with pytest.raises(GPError, match="not positive definite"):
        ExactGP(make_kernel("thin_plate", big_r), 1e-4, 0.0, "cpu").add(X, np.ones(400))
    ExactGP(make_kernel("thin_plate", big_r), 0.1, 0.0, "cpu").add(
        X, np.ones(400)
    )  # enough noise: fine


def test_cuda_requested_without_a_gpu_is_a_clear_error():
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    with pytest.raises(GPError, match="no CUDA device"):
        resolve_device("cuda")
    assert resolve_device("auto").type == "cpu"


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cpu_equals_cuda():
    X, y = _labelled(np.random.default_rng(7), n=200)
    q = RNG.uniform(-20, 20, (100, 3))
    out = []
    for device in ("cpu", "cuda"):
        gp = ExactGP(make_kernel("se", 10.0), 0.05, 1.0, device)
        gp.add(X, y)
        out.append(gp.predict(q, gradients=True))
    for key in out[0]:
        np.testing.assert_allclose(out[0][key], out[1][key], atol=1e-9)


# --- ER-GPIS on known shapes (noise-free contacts on the probe-centre surface) ---------


def _explore(shape_contacts, void, cfg=None, batch=40):
    er = ERGPIS(cfg or GpisSection(device="cpu"), np.random.default_rng(0))
    per = max(1, len(void) // max(1, len(shape_contacts) // batch))
    for i, k in zip(range(0, len(shape_contacts), batch), range(0, len(void), per), strict=False):
        er.update(shape_contacts[i : i + batch], void[k : k + per])
    return er


def _check_surface(surface, distance_fn, normal_fn, tol_mm=0.2, tol_deg=3.0):
    assert len(surface.points) > 100
    assert np.abs(distance_fn(surface.points)).max() <= tol_mm
    cos = np.einsum("ij,ij->i", surface.normals, normal_fn(surface.points))
    angles = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert np.percentile(angles, 95) <= tol_deg


def test_bore_surface_and_normals():
    contacts, void = bore_data(900, np.random.default_rng(8))
    er = _explore(contacts, void)
    s = er.surface([-25, -25, -16], [25, 25, -4])

    def radial(p):
        return np.c_[p[:, :2] / np.linalg.norm(p[:, :2], axis=1, keepdims=True), np.zeros(len(p))]

    _check_surface(
        s, lambda p: np.linalg.norm(p[:, :2], axis=1) - 20.0, radial
    )  # normals point outward


def _check_mesh(mesh, distance_fn, away_fn, area_mm2, tol_mm=0.2, tol_deg=3.0):
    """Vertices on the surface, vertex normals toward the material, every face wound away from it,
    the area of the region asked for (within 5 %)."""
    import trimesh

    assert len(mesh.faces) > 100 and mesh.faces.max() < len(mesh.vertices)
    assert np.abs(distance_fn(mesh.vertices)).max() <= tol_mm
    cos = -np.einsum("ij,ij->i", mesh.normals, away_fn(mesh.vertices))
    assert np.percentile(np.degrees(np.arccos(np.clip(cos, -1, 1))), 95) <= tol_deg
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    assert np.all(np.einsum("ij,ij->i", tm.face_normals, away_fn(tm.triangles_center)) > 0.8)
    assert tm.is_winding_consistent and tm.area == pytest.approx(area_mm2, rel=0.05)


def test_bore_mesh(monkeypatch):
    contacts, void = bore_data(900, np.random.default_rng(8))
    er = _explore(contacts, void)
    asked = []
    predict = er.rgpis.predict
    monkeypatch.setattr(
        er.rgpis, "predict", lambda x, **kw: asked.append(len(x)) or predict(x, **kw)
    )
    mesh = er.mesh([-25, -25, -16], [25, 25, -4])

    def toward_axis(p):
        return np.c_[-p[:, :2] / np.linalg.norm(p[:, :2], axis=1, keepdims=True), np.zeros(len(p))]

    _check_mesh(
        mesh, lambda p: np.linalg.norm(p[:, :2], axis=1) - 20.0, toward_axis, 2 * np.pi * 20 * 12
    )
    assert asked[1] < 0.2 * 51 * 51 * 13  # the grid's values near the band only, not the whole box


def test_sphere_mesh():
    rng = np.random.default_rng(9)
    u = rng.normal(size=(900, 3))
    u[:, 2] = np.abs(u[:, 2])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = rng.normal(size=(1800, 3))
    v[:, 2] = np.abs(v[:, 2])
    er = _explore(
        45.0 * u, v / np.linalg.norm(v, axis=1, keepdims=True) * rng.uniform(47, 60, (1800, 1))
    )
    mesh = er.mesh([-40, -40, 10], [40, 40, 44])
    xy = (
        np.linspace(-40, 40, 801)[:-1] + 0.05
    )  # the sphere's area in the box: ∫∫ R / z dx dy, 10 <= z <= 44
    z = np.sqrt(np.maximum(45.0**2 - xy[:, None] ** 2 - xy[None] ** 2, 1e-9))
    cap = float(np.sum(np.where((z >= 10) & (z <= 44), 45.0 / z, 0.0)) * 0.1**2)
    _check_mesh(
        mesh,
        lambda p: np.linalg.norm(p, axis=1) - 45.0,
        lambda p: p / np.linalg.norm(p, axis=1)[:, None],
        cap,
        tol_mm=0.25,
    )


def test_sphere_surface_and_normals():
    rng = np.random.default_rng(9)
    u = rng.normal(size=(900, 3))
    u[:, 2] = np.abs(u[:, 2])  # the upper half, as an exterior part shows it
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    contacts = 45.0 * u  # R35 bump + r10 tip
    v = rng.normal(size=(1800, 3))
    v[:, 2] = np.abs(v[:, 2])
    void = v / np.linalg.norm(v, axis=1, keepdims=True) * rng.uniform(47, 60, (1800, 1))
    er = _explore(contacts, void)
    s = er.surface([-40, -40, 10], [40, 40, 44])
    # 900 contacts on the hemisphere are ≈ 3.8 mm apart: 99 % of the points within 0.13 mm, all
    # within 0.25
    _check_surface(
        s,
        lambda p: np.linalg.norm(p, axis=1) - 45.0,
        lambda p: -p / np.linalg.norm(p, axis=1)[:, None],
        tol_mm=0.25,
    )


def test_plane_surface_and_normals():
    rng = np.random.default_rng(10)
    contacts = np.c_[rng.uniform(-30, 30, (800, 2)), np.full(800, 10.0)]
    void = np.c_[rng.uniform(-30, 30, (1600, 2)), rng.uniform(12, 25, 1600)]
    er = _explore(contacts, void)
    s = er.surface([-20, -20, 5], [20, 20, 15])
    _check_surface(s, lambda p: p[:, 2] - 10.0, lambda p: np.tile([0, 0, -1.0], (len(p), 1)))


def _lobed_wall(th):
    """OBJ.3's pocket wall r(θ) = 30 (1 + 0.15 sin 2θ + 0.10 cos 3θ + 0.05 sin 5θ) in plan, with
    outward normals."""
    r = 30 * (1 + 0.15 * np.sin(2 * th) + 0.10 * np.cos(3 * th) + 0.05 * np.sin(5 * th))
    dr = 30 * (0.30 * np.cos(2 * th) - 0.30 * np.sin(3 * th) + 0.25 * np.cos(5 * th))
    t = np.c_[dr * np.cos(th) - r * np.sin(th), dr * np.sin(th) + r * np.cos(th)]
    return np.c_[r * np.cos(th), r * np.sin(th)], np.c_[t[:, 1], -t[:, 0]] / np.linalg.norm(
        t, axis=1, keepdims=True
    )


def test_extraction_for_compensation_leaves_no_gaps_in_a_pockets_lobes():
    """In a lobe the wall curves round the probe: the centre surface is several times tighter than
    the wall, so evenly spaced centre points land far apart once compensated, unless extraction
    knows the offset and samples finer there."""
    rng = np.random.default_rng(12)
    p, n = _lobed_wall(rng.uniform(0, 2 * np.pi, 1200))
    contacts = np.c_[p - 10 * n, rng.uniform(-14, -4, 1200)]  # probe centres, r = 10 tip
    p, n = _lobed_wall(rng.uniform(0, 2 * np.pi, 1200))
    void = np.c_[(p - 10 * n) * rng.uniform(0.1, 0.85, (1200, 1)), rng.uniform(-14, -4, 1200)]
    er = _explore(contacts, void)
    p, _ = _lobed_wall(np.linspace(0, 2 * np.pi, 2000))
    wall = np.c_[np.repeat(p, 5, axis=0), np.tile(np.linspace(-11, -7, 5), 2000)]
    from scipy.spatial import cKDTree

    gaps, between_levels = {}, {}
    for offset in (0.0, 10.0):
        s = er.surface([-50, -50, -12], [50, 50, -6], offset_mm=offset)
        gaps[offset] = cKDTree(s.points + 10 * s.normals).query(wall)[0].max()
        between_levels[offset] = np.mean(np.abs(s.points[:, 2] - np.round(s.points[:, 2])) > 0.25)
    assert gaps[0.0] > 1.2 and gaps[10.0] < 0.8  # measured 1.37 and 0.69 mm
    # the measured surface comes from a body-centred lattice: on a wall, rings every half step, not
    # every step
    assert between_levels[0.0] < 0.05 and between_levels[10.0] > 0.3


def test_query_gives_planner_quantities():
    contacts, void = bore_data(300, np.random.default_rng(11))
    er = _explore(contacts, void)
    q = er.query([15.0, 0.0, -10.0])
    assert q.exploration_var >= 0 and q.exploration_var_grad.shape == (3,)
    assert q.toward_surface[0] > 0.8  # from inside the bore, the wall is outward


def test_surface_sigma_is_the_posterior_sd_along_the_normal_with_one_solve(monkeypatch):
    contacts, void = bore_data(300, np.random.default_rng(8))
    er = _explore(contacts, void)
    x = er.surface([-25, -25, -16], [25, 25, -4]).points[:200]
    p = er.rgpis.predict(x, gradients=True)
    expected = np.sqrt(p["var"]) / np.linalg.norm(p["mean_grad"], axis=1)
    backward = []
    solve = er.rgpis._solve_Lt
    monkeypatch.setattr(er.rgpis, "_solve_Lt", lambda b: backward.append(b.shape) or solve(b))
    np.testing.assert_allclose(er.surface_sigma_mm(x), expected, rtol=1e-10)
    assert backward == []  # no solve for the variance's gradient, which σ does not need


def test_covariance_is_the_joint_posterior_of_a_fit_from_scratch():
    X, y = _labelled(np.random.default_rng(21), 150)
    gp = ExactGP(make_kernel("se", 10.0), 0.05, prior_mean=1.0, device="cpu")
    for i in range(0, len(X), 40):  # appended, so the tail is in the solve
        gp.add(X[i : i + 40], y[i : i + 40])
    q = np.c_[np.random.default_rng(3).uniform(-20, 20, (30, 2)), np.full(30, -10.0)]
    k = make_kernel("se", 10.0)
    Xt, qt = torch.as_tensor(X), torch.as_tensor(q)
    K = k(Xt, Xt) + 0.05**2 * torch.eye(len(X), dtype=torch.float64)
    Ks = k(qt, Xt)
    expected = (k(qt, qt) - Ks @ torch.linalg.solve(K, Ks.T)).numpy()
    cov = gp.covariance(q)
    np.testing.assert_allclose(cov, expected, atol=1e-10)
    np.testing.assert_allclose(np.diag(cov), gp.predict(q)["var"], atol=1e-12)


def test_surface_errors_are_joint_posterior_draws_along_the_normal():
    contacts, void = bore_data(300, np.random.default_rng(8))
    er = _explore(contacts, void)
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


def test_single_gpis_baseline_finds_the_bore_too():
    contacts, void = bore_data(600, np.random.default_rng(12))
    er = _explore(contacts, void, GpisSection(device="cpu", model="single"))
    assert er.rgpis is None
    s = er.surface([-25, -25, -16], [25, 25, -4])
    assert np.median(np.abs(np.linalg.norm(s.points[:, :2], axis=1) - 20.0)) < 0.5


def test_voxel_dedup_and_point_filter_bound_the_training_set():
    contacts, void = bore_data(600, np.random.default_rng(13))
    free = _explore(contacts, void)
    bounded = _explore(contacts, void, GpisSection(device="cpu", max_points=500, point_filter=True))
    assert bounded.egpis.n <= 500 and bounded.rgpis.n <= 500 < free.egpis.n
    again = free.update(contacts[:50], void[:50])  # the same points again add nothing
    assert again == (0, 0)


def test_rgpis_auxiliary_points_fill_the_explored_void_not_the_void_samples():
    """R-GPIS's zeros are its own uniform draws from the explored void, so μ_R ≠ 1 − μ_E."""
    contacts, void = bore_data(600, np.random.default_rng(14))
    er = _explore(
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


def test_surface_keeps_only_what_the_probe_felt():
    """With force normals the surface is kept where they agree; flipped normals disown it all."""
    contacts, void = bore_data(900, np.random.default_rng(8))
    radial = np.c_[contacts[:, :2], np.zeros(len(contacts))] / 20.0
    felt = _explore_with_normals(
        contacts, void, -radial
    )  # the force pushes the probe toward the axis
    s = felt.surface([-25, -25, -16], [25, 25, -4])
    assert len(s.points) > 100
    wrong = _explore_with_normals(contacts, void, radial)
    assert len(wrong.surface([-25, -25, -16], [25, 25, -4]).points) == 0
    again = ERGPIS.from_state(felt.cfg, np.random.default_rng(0), felt.state())
    np.testing.assert_array_equal(again.normals, felt.normals)


def _explore_with_normals(contacts, void, normals, batch=40):
    er = ERGPIS(GpisSection(device="cpu"), np.random.default_rng(0))
    per = max(1, len(void) // max(1, len(contacts) // batch))
    for i, k in zip(range(0, len(contacts), batch), range(0, len(void), per), strict=False):
        er.update(contacts[i : i + batch], void[k : k + per], normals[i : i + batch])
    return er


def test_point_filter_keeps_a_known_place_whose_normal_disagrees():
    """A contact where the model is sure is dropped, unless the force there says the surface
    turned."""
    contacts, void = bore_data(900, np.random.default_rng(15))
    radial = np.c_[contacts[:, :2], np.zeros(len(contacts))] / 20.0
    er = _explore_with_normals(contacts, void, -radial)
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
