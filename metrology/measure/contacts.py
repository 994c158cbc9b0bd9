"""The contacts as measurement evidence: their errors as the probe made them, and their coherent
misfit to the reconstructed surface (where the reconstruction is biased).

A Gaussian-process surface with one length scale rounds what bends faster than that scale (edges,
steps, fillets near the tip radius, pocket corners); its posterior does not see that bias. The
tip-compensated contacts do: where the model is biased, their signed distances from the surface are
one-sided over a patch, where elsewhere they scatter round zero with the probe's noise. A kernel
average of those distances over MISFIT_RADIUS_MM estimates the bias point by point; where it is
larger than MISFIT_SIGNIFICANCE standard errors of such an average it is taken as real.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from metrology.geometry import check_points

MISFIT_RADIUS_MM = 2.0  # the kernel average's σ: shorter than the length scale, longer than a step
MISFIT_REACH = 2.5  # contacts farther than this many radii do not count
MISFIT_SIGNIFICANCE = 3.0  # a misfit is real beyond this many standard errors of its average
MISFIT_MIN_SUPPORT = 3.0  # effective contacts an average needs before it says anything
LOCAL_MIN_PAIRS = 20  # consecutive contacts of one stroke a region needs to estimate ρ itself
RHO_MAX = 0.95  # a region's AR(1) correlation is capped here


class ContactErrors:
    """Errors of compensated contacts along their normals as the probe made them: AR(1) along each
    stroke (sd σc, lag-1 correlation ρ from contact to contact) plus white noise σw (the
    `ContactScatter` a run estimates from its contacts)."""

    def __init__(
        self, correlated_sd_mm: float, autocorrelation: float, white_sd_mm: float, new_stroke
    ):
        self.sc, self.rho, self.sw = (
            float(correlated_sd_mm),
            float(autocorrelation),
            float(white_sd_mm),
        )
        self.new_stroke = np.asarray(new_stroke, dtype=bool)

    def local(self, indices: np.ndarray, residuals: np.ndarray) -> ContactErrors:
        """These errors as one region's contacts show them: an AR(1) of the sd of their residuals
        to the feature fitted to them, with the lag-1 correlation of consecutive contacts of one
        stroke among them (the run's own where too few pairs lie on one stroke), no white part.

        The run's scatter is estimated from every contact's distance to the reconstruction, and
        where the reconstruction is biased (edges, corners) that misfit reads as noise: 0.15-0.37
        mm on pockets whose cell noise is 0.05 mm (BENCHMARKS.md). A region's own residuals are its
        noise, and its form error, which a sparse probing's size uncertainty must carry too."""
        i = np.asarray(indices, dtype=np.int64)
        r = np.asarray(residuals, dtype=np.float64) - float(np.mean(residuals))
        pair = (np.diff(i) == 1) & ~self.new_stroke[i[1:]]
        rho = self.rho
        if pair.sum() >= LOCAL_MIN_PAIRS:
            a, b = r[:-1][pair], r[1:][pair]
            rho = float(np.clip(np.mean(a * b) / max(float(np.mean(r * r)), 1e-30), 0.0, RHO_MAX))
        return ContactErrors(float(np.std(r)), rho, 0.0, self.new_stroke)

    def draws(self, indices: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, len(indices)) displacements (mm) of the contacts with these indices."""
        m = len(self.new_stroke)
        x = rng.normal(size=(n, m)) * self.sc
        keep = np.sqrt(max(1.0 - self.rho**2, 0.0))
        for i in np.flatnonzero(~self.new_stroke):  # in order: each continues the one before
            x[:, i] = self.rho * x[:, i - 1] + keep * x[:, i]
        return (
            x[:, np.asarray(indices, dtype=np.int64)] + rng.normal(size=(n, len(indices))) * self.sw
        )


@dataclass(frozen=True)
class Misfit:
    """The kernel average of the contacts' misfit at some points: the estimate (mm, positive where
    the part lies deeper in the material than the reconstruction), its standard error, and the
    effective number of contacts behind it."""

    estimate: np.ndarray
    standard_error: np.ndarray
    support: np.ndarray

    @property
    def supported(self) -> np.ndarray:
        """Where enough contacts lie near for the average to say anything."""
        return self.support >= MISFIT_MIN_SUPPORT

    @property
    def significant(self) -> np.ndarray:
        """Where the misfit is real: enough contacts, and beyond MISFIT_SIGNIFICANCE errors."""
        return self.supported & (np.abs(self.estimate) > MISFIT_SIGNIFICANCE * self.standard_error)

    @property
    def largest_mm(self) -> float:
        """The largest real misfit's size (mm), 0 where none is."""
        sig = self.significant
        return float(np.abs(self.estimate[sig]).max()) if sig.any() else 0.0


class ResidualField:
    """The contacts' signed distances from the reconstructed surface, averaged over the surface.

    points (n, 3): the compensated contacts (mm); residuals (n,): their signed distances from the
    reconstruction along its normals (mm); noise_sd_mm: one contact's noise (σ, mm); inflation: how
    much more a local mean of that noise varies than one of independent errors (the contacts'
    correlation along the strokes: `ContactScatter.inflation`)."""

    def __init__(
        self,
        points,
        residuals,
        noise_sd_mm: float,
        inflation: float = 1.0,
        radius_mm: float = MISFIT_RADIUS_MM,
    ):
        self.points = check_points(points, name="contacts")
        self.residuals = np.asarray(residuals, dtype=np.float64)
        self.noise_sd_mm, self.inflation, self.radius_mm = noise_sd_mm, inflation, radius_mm
        self.tree = cKDTree(self.points) if len(self.points) else None

    def at(self, points) -> Misfit:
        """The misfit averaged round each of points (m, 3) mm."""
        q = check_points(points)
        est, se, support = np.zeros(len(q)), np.full(len(q), np.inf), np.zeros(len(q))
        if self.tree is None or not len(q):
            return Misfit(est, se, support)
        h = self.radius_mm
        pairs = cKDTree(q).sparse_distance_matrix(
            self.tree, MISFIT_REACH * h, output_type="coo_matrix"
        )
        w = np.exp(-(pairs.data**2) / (2 * h * h))
        sw = np.bincount(pairs.row, w, len(q))
        sw2 = np.bincount(pairs.row, w * w, len(q))
        swr = np.bincount(pairs.row, w * self.residuals[pairs.col], len(q))
        near = sw > 0
        est[near] = swr[near] / sw[near]
        support[near] = sw[near] ** 2 / sw2[near]
        se[near] = self.noise_sd_mm * self.inflation / np.sqrt(support[near])
        return Misfit(est, se, support)
