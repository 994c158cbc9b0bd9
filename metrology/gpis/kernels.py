"""Radial covariance functions for implicit surfaces, in torch, with their spatial derivative.

Every kernel here is k(x, x') = f(r), r = |x - x'|. Besides the kernel matrix each returns
g(r) = f'(r) / r, so that d k / d x = g(r) (x - x'): the gradients of the posterior mean and
variance then reduce to matrix products and never build a (q, n, 3) tensor.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch


class Kernel:
    """Base of the radial kernels; `variance` is the signal variance k(x, x)."""

    name = ""

    def __init__(self, length_scale_mm: float, variance: float = 1.0):
        if length_scale_mm <= 0 or variance <= 0:
            raise ValueError(
                f"{self.name}: length scale and variance must be > 0 (got {length_scale_mm}, "
                f"{variance})"
            )
        self.length_scale_mm = float(length_scale_mm)
        self.variance = float(variance)

    def profile(self, d2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(f(r), f'(r)/r) elementwise, from squared distances d2 = r²."""
        raise NotImplementedError

    def value(self, d2: torch.Tensor) -> torch.Tensor:
        """f(r) alone, from squared distances d2 = r²."""
        return self.profile(d2)[0]

    def reach_mm(self, below: float = 1e-14) -> float:
        """The distance beyond which f(r) < below × variance (the kernel is not worth evaluating
        there: its terms are below float64's rounding of the sums they would enter)."""
        lo, hi = 0.0, self.length_scale_mm
        while float(self.value(torch.tensor([hi * hi], dtype=torch.float64))[0]) >= (
            below * self.variance
        ):
            lo, hi = hi, 2 * hi
            if hi > 1e6:
                return math.inf
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if float(self.value(torch.tensor([mid * mid], dtype=torch.float64))[0]) >= (
                below * self.variance
            ):
                lo = mid
            else:
                hi = mid
        return hi

    def __call__(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return self.value(squared_distances(a, b))

    def against(self, a: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
        """b ↦ k(a, b), for many blocks b against the same rows a: what depends on a alone is done
        once (equal to `self(a, b)` to rounding, not to the bit)."""
        return lambda b: self(a, b)

    def with_gradient_factor(
        self, a: torch.Tensor, b: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """k(A, B) (a, b) and its gradient factor k'(r)/r, so that ∇k = factor · (a - b)."""
        return self.profile(squared_distances(a, b))

    def __repr__(self) -> str:
        name = type(self).__name__
        return f"{name}(length_scale_mm={self.length_scale_mm}, variance={self.variance})"


class SquaredExponentialKernel(Kernel):
    """f(r) = s² exp(-r² / (2 l²))."""

    name = "se"

    def profile(self, d2):
        """k and k'(r)/r as functions of the squared distance d2."""
        k = self.value(d2)
        return k, k * -(1.0 / self.length_scale_mm**2)

    def value(self, d2):
        """k alone (the kernel matrix, with no gradient factor to compute and drop)."""
        k = d2.mul(-0.5 * (1.0 / self.length_scale_mm**2)).exp_()
        if self.variance != 1.0:
            k.mul_(self.variance)
        return k

    def against(self, a):
        """b ↦ k(a, b) as exp(a·b/l² - |a|²/(2l²) - |b|²/(2l²)): one product and three passes over
        the block (two fewer than squared distances then the kernel), a's half computed once."""
        scale = 1.0 / self.length_scale_mm
        a_s = a * scale
        a_half = (a_s * a_s).sum(1, keepdim=True).mul_(-0.5)
        log_s2 = math.log(self.variance)

        def rows(b):
            b_s = b * scale
            e = torch.addmm((b_s * b_s).sum(1).mul_(-0.5).add_(log_s2).unsqueeze(0), a_s, b_s.T)
            return e.add_(a_half).clamp_max_(log_s2).exp_()

        return rows


class Matern52Kernel(Kernel):
    """f(r) = s² (1 + √5 r/l + 5 r²/(3 l²)) exp(-√5 r/l)."""

    name = "matern52"

    def profile(self, d2):
        """k and k'(r)/r as functions of the squared distance d2."""
        s = d2.sqrt().mul_(math.sqrt(5.0) / self.length_scale_mm)
        e = torch.exp(-s)
        k = self.variance * (1 + s + s * s / 3) * e
        g = -self.variance * (5.0 / (3 * self.length_scale_mm**2)) * (1 + s) * e
        return k, g


class ThinPlateKernel(Kernel):
    """The GPIS thin-plate kernel (Williams & Fitzgibbon): f(r) = s² (2r³ - 3R r² + R³) / R³.

    R is `length_scale_mm` and must exceed every distance the kernel sees; in 3-D with R equal
    to the largest pairwise distance the matrix is not positive definite at small noise, so the
    GP reports a failed factorisation rather than returning wrong variances.
    """

    name = "thin_plate"

    def profile(self, d2):
        """k and k'(r)/r as functions of the squared distance d2."""
        r = d2.sqrt()
        big_r = self.length_scale_mm
        scale = self.variance / big_r**3
        k = scale * (2 * r**3 - 3 * big_r * r * r + big_r**3)
        return k, scale * 6 * (r - big_r)


KERNELS = {cls.name: cls for cls in (SquaredExponentialKernel, Matern52Kernel, ThinPlateKernel)}


def make_kernel(name: str, length_scale_mm: float, variance: float = 1.0) -> Kernel:
    """The kernel a [gpis] section names, with its length scale (mm) and variance."""
    try:
        return KERNELS[name](length_scale_mm, variance)
    except KeyError:
        raise ValueError(
            f"unknown kernel {name!r} (expected one of {', '.join(KERNELS)})"
        ) from None


def squared_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """|a_i - b_j|² (n, m). The expanded form is one matrix product; it loses a few digits for
    nearby points (absolute error ~1e-12 mm² at 100 mm), harmless for kernels smooth at r = 0."""
    d2 = torch.addmm((b * b).sum(1).unsqueeze(0), a, b.T, alpha=-2.0)
    d2.add_((a * a).sum(1, keepdim=True))
    return d2.clamp_min_(0.0)
