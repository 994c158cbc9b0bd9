"""gpis.gp: the incremental exact GP against fits from scratch, its memory and devices."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from metrology.gpis import ExactGP, GPError, make_kernel, resolve_device
from tests.samples import labelled

RNG = np.random.default_rng(0)


def test_incremental_equals_batch():
    X, y = labelled(np.random.default_rng(1))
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
    X, y = labelled(np.random.default_rng(1), n=100)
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
    X, y = labelled(np.random.default_rng(1), n=150)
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
    X, y = labelled(np.random.default_rng(3), n=100)
    gp = ExactGP(make_kernel("matern52", 10.0), 0.05, 1.0, "cpu")
    gp.add(X, y)
    gp.remove([0, 5, 17])
    ref = ExactGP(make_kernel("matern52", 10.0), 0.05, 1.0, "cpu")
    ref.add(np.delete(X, [0, 5, 17], axis=0), np.delete(y, [0, 5, 17]))
    q = RNG.uniform(-20, 20, (50, 3))
    np.testing.assert_allclose(gp.predict(q)["var"], ref.predict(q)["var"], atol=1e-10)


@pytest.mark.parametrize("name, length", [("se", 10.0), ("matern52", 10.0), ("thin_plate", 120.0)])
def test_refactorisation_is_the_plain_cholesky_to_the_bit_in_one_buffer(name, length):
    X, _ = labelled(np.random.default_rng(5), n=200)  # 600 points: three bands of K's columns
    gp = ExactGP(make_kernel(name, length), 0.05, 1.0, "cpu")
    gp.add(X, np.zeros(len(X)))
    kernel = make_kernel(name, length)
    K = kernel(gp._X, gp._X) + 0.05**2 * torch.eye(len(X), dtype=torch.float64)
    # the same factor: to the bit on the Intel VMs this was written on, where the trajectories of
    # earlier runs stayed the same; MKL on AMD EPYC factorises a column-major buffer along another
    # path, a few units in the last place apart
    assert torch.allclose(gp._L0, torch.linalg.cholesky(K), rtol=0, atol=1e-12)
    assert gp._L0.data_ptr() == gp._base.data_ptr() and gp._base.numel() == len(X) ** 2


def test_chunked_queries_equal_one_chunk(monkeypatch):
    X, y = labelled(np.random.default_rng(6), n=100)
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
    X, y = labelled(np.random.default_rng(7), n=200)
    q = RNG.uniform(-20, 20, (100, 3))
    out = []
    for device in ("cpu", "cuda"):
        gp = ExactGP(make_kernel("se", 10.0), 0.05, 1.0, device)
        gp.add(X, y)
        out.append(gp.predict(q, gradients=True))
    for key in out[0]:
        np.testing.assert_allclose(out[0][key], out[1][key], atol=1e-9)


def test_covariance_is_the_joint_posterior_of_a_fit_from_scratch():
    X, y = labelled(np.random.default_rng(21), 150)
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


def test_returning_freed_memory_is_safe_without_glibc(monkeypatch):
    """malloc_trim where glibc has it; elsewhere (no such library or function) nothing happens."""
    import ctypes

    from metrology.gpis.gp import return_freed_memory

    return_freed_memory()  # this machine's glibc

    def missing(name):
        raise OSError(f"{name}: cannot open shared object file")

    monkeypatch.setattr(ctypes, "CDLL", missing)
    return_freed_memory()
