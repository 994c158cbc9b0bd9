"""gpis.kernels: values and gradients against gpytorch and finite differences."""

import numpy as np
import pytest
import torch

from metrology.gpis import ExactGP, make_kernel
from metrology.gpis.reference import gpytorch_kernel

RNG = np.random.default_rng(0)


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


@pytest.mark.parametrize("name, length", [("se", 10.0), ("matern52", 10.0), ("thin_plate", 400.0)])
def test_against_is_the_kernel_to_rounding(name, length):
    """`Kernel.against(a)` (the inducing-point GP's sums over the data) is k(a, b) to rounding,
    down to the kernel's 1e-14 tail and at coordinates far from the origin."""
    kernel = make_kernel(name, length, 1.7)
    a = torch.as_tensor(RNG.uniform(-150, 150, (60, 3)))
    rows = kernel.against(a)
    for b in (torch.as_tensor(RNG.uniform(-150, 150, (50, 3))), a[:7] + 1e-3):
        ref = kernel(a, b)
        torch.testing.assert_close(rows(b), ref, atol=1e-15 * 1.7, rtol=1e-12)
