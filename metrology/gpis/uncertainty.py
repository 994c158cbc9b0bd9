"""The surface's uncertainty for the features: joint posterior draws of its position error, and the
contacts' own correlated errors along the strokes that inflate them."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from metrology.gpis.gp import GaussianProcess

RHO_CAP = 0.9  # the AR(1) correlation is capped here: near 1 the inflation would diverge on noise


class PosteriorErrors:
    """The surface's position error at given points, drawn from the surface GP's joint posterior.

    A draw of the latent function's error f - μ at the points, divided by |∇μ| there, is a
    displacement along the normal (mm): σ = σ_μ / |∇μ| per point, as `surface_sigma_mm`, and
    correlated from point to point over about a length scale, as the reconstruction's errors are
    (docs/decisions.md). Independent errors would average out where a
    fit uses many points and overstate peak-to-valley where it takes the extremes.

    inflation multiplies every draw: the GP's noise model is independent from contact to contact,
    and where the contacts' errors are correlated along the probe's path (a robot arm's position
    noise is) the posterior is too sure by that factor (see ERGPIS.contact_scatter).

    surface gives the surface GP, asked at each draw: holding the GP itself would keep its
    factors in memory after the model has parked it (`ERGPIS.park`)."""

    def __init__(
        self, surface: Callable[[], GaussianProcess], points: np.ndarray, inflation: float = 1.0
    ):
        self.surface, self.points, self.inflation = surface, points, float(inflation)

    def draws(self, indices: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, len(indices)) displacements along the normals (mm), one joint sample per row."""
        x = self.points[np.asarray(indices, dtype=np.int64)]
        if not len(x):
            return np.zeros((n, 0))
        gp = self.surface()
        grad = gp.predict(x, variance=False, gradients=True)["mean_grad"]
        scale = 1.0 / np.maximum(np.linalg.norm(grad, axis=1), 1e-12)
        cov = torch.as_tensor(gp.covariance(x) * np.outer(scale, scale))
        # Points far closer than a length scale make the covariance all but singular: a jitter of at
        # most 1e-6 of the mean variance (1e-3 of σ) lets it factorise.
        mean_var = float(cov.diagonal().mean())
        for exponent in range(-12, -5):
            L, info = torch.linalg.cholesky_ex(
                cov + (10.0**exponent * mean_var) * torch.eye(len(x), dtype=cov.dtype)
            )
            if int(info) == 0:
                break
        else:
            w, U = torch.linalg.eigh(cov)
            L = U * w.clamp_min(0.0).sqrt()
        return self.inflation * (L.numpy() @ rng.normal(size=(len(x), n))).T


@dataclass(frozen=True)
class ContactScatter:
    """The contacts' errors along the surface normal, as the probe made them: a part correlated from
    contact to contact along a stroke (AR(1), lag-1 correlation ρ) and a white part."""

    correlated_sd_mm: float
    white_sd_mm: float
    autocorrelation: float  # ρ of the correlated part between consecutive contacts on one stroke
    runs: int  # runs of four consecutive contacts on one stroke it was estimated from

    @property
    def inflation(self) -> float:
        """sqrt of the variance inflation factor: how much more a local mean of these errors varies
        than one of independent errors of the same sd, (σc² (1 + ρ)/(1 - ρ) + σw²) / (σc² + σw²)
        (the large-sample limit for AR(1))."""
        var = self.correlated_sd_mm**2 + self.white_sd_mm**2
        if var == 0:
            return 1.0
        rho = min(max(self.autocorrelation, 0.0), RHO_CAP)
        return float(
            np.sqrt((self.correlated_sd_mm**2 * (1 + rho) / (1 - rho) + self.white_sd_mm**2) / var)
        )
