"""gpytorch ExactGP configured to compute the same exact posterior as `ExactGP`, refitted per
update.

It is the benchmark's reference and the tests' cross-check, so its settings are deliberate:
fixed hyperparameters, float64, Cholesky at any size (gpytorch otherwise switches to CG/Lanczos
above `max_cholesky_size`, 800 by default, which gives wrong variances at GPIS noise levels) and
exact predictive variances (no LOVE / `fast_pred_var`, which are not: docs/decisions.md).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

EXACT_SIZE = 10**6


def _model_class():
    import gpytorch

    class _Model(gpytorch.models.ExactGP):
        def __init__(self, X, y, likelihood, kernel, prior_mean):
            super().__init__(X, y, likelihood)
            self.mean_module = gpytorch.means.ConstantMean()
            self.mean_module.constant.data.fill_(prior_mean)
            self.covar_module = kernel

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(
                self.mean_module(x), self.covar_module(x)
            )

    return _Model


def gpytorch_kernel(name: str, length_scale_mm: float, variance: float):
    """The gpytorch kernel equal to ours (squared exponential or Matérn 5/2)."""
    import gpytorch

    base = {
        "se": lambda: gpytorch.kernels.RBFKernel(),
        "matern52": lambda: gpytorch.kernels.MaternKernel(nu=2.5),
    }[name]()
    # gpytorch's setters turn a Python float into a float32 tensor first, rounding 1.7 to
    # 1.70000005.
    kernel = gpytorch.kernels.ScaleKernel(base).double()
    base.lengthscale = torch.tensor(length_scale_mm, dtype=torch.float64)
    kernel.outputscale = torch.tensor(variance, dtype=torch.float64)
    return kernel


class GPyTorchReference:
    """Refit-per-update exact GP in gpytorch; `exact=False` leaves gpytorch's defaults on."""

    def __init__(
        self,
        kernel: str,
        length_scale_mm: float,
        noise_std: float,
        prior_mean: float,
        variance: float = 1.0,
        exact: bool = True,
    ):
        import gpytorch

        self._gpytorch = gpytorch
        self.kernel = gpytorch_kernel(kernel, length_scale_mm, variance)
        self.noise_var = noise_std**2
        self.prior_mean = prior_mean
        self.exact = exact
        self.X = np.empty((0, 3))
        self.y = np.empty(0)
        self.model: Any = None  # built by the first add

    def add(self, points, values) -> None:
        """Append points (m, 3) with targets (m,) and refit from scratch (the baseline's cost)."""
        self.X = np.r_[self.X, np.asarray(points, float).reshape(-1, 3)]
        self.y = np.r_[self.y, np.asarray(values, float).reshape(-1)]
        gpytorch = self._gpytorch
        likelihood = gpytorch.likelihoods.GaussianLikelihood(
            noise_constraint=gpytorch.constraints.GreaterThan(1e-10)
        ).double()
        likelihood.noise = torch.tensor(self.noise_var, dtype=torch.float64)
        self.model = _model_class()(
            torch.as_tensor(self.X),
            torch.as_tensor(self.y),
            likelihood,
            self.kernel,
            self.prior_mean,
        ).double()
        self.model.eval()
        likelihood.eval()

    def predict(self, points) -> dict[str, np.ndarray]:
        """Posterior mean and variance (q,) of the latent function at points (q, 3)."""
        gpytorch = self._gpytorch
        x = torch.as_tensor(np.asarray(points, float).reshape(-1, 3))
        size = EXACT_SIZE if self.exact else gpytorch.settings.max_cholesky_size.value()
        with (
            torch.no_grad(),
            gpytorch.settings.max_cholesky_size(size),
            gpytorch.settings.fast_pred_var(not self.exact),
        ):
            f = self.model(x)  # the latent f, as ExactGP.predict returns
            return {"mean": f.mean.numpy(), "var": f.variance.numpy()}
