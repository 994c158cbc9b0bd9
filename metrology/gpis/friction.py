"""The surface's friction as a Gaussian process over the contacts (seed 000's implicit friction
function): μ(x) with its standard deviation wherever the probe slid nearby.

Each sliding contact measured the ratio of its tangential to its normal force against the motion
(`control.sense_contacts`); the contacts are averaged into FRICTION_VOXEL_MM voxels (a run holds
thousands; a voxel's mean is as informative and the exact GP stays small), and an exact GP with the
squared-exponential kernel over the voxel means, its prior the median of the samples, gives the
map. Its standard deviation is the map's own: the prior's far from any contact.
"""

from __future__ import annotations

import numpy as np

from metrology.gpis.gp import ExactGP
from metrology.gpis.kernels import make_kernel

FRICTION_LENGTH_MM = 5.0  # how far one contact's friction informs the map
FRICTION_PRIOR_SD = 0.15  # of μ about the run's median, where no contact slid
FRICTION_VOXEL_MM = 2.0  # contacts averaged per voxel before the GP
FRICTION_NOISE_SD = 0.05  # a voxel mean's noise (the located friction's scatter: 0.02-0.06)


class FrictionMap:
    """μ(x) over the explored surface from sliding contacts' points (n, 3) mm and friction
    ratios (n,)."""

    def __init__(self, points, friction, length_scale_mm: float = FRICTION_LENGTH_MM):
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        mu = np.asarray(friction, dtype=np.float64).reshape(-1)
        keep = np.isfinite(mu) & np.isfinite(p).all(axis=1)
        p, mu = p[keep], mu[keep]
        if len(mu) == 0:
            raise ValueError("FrictionMap: no sliding contact to map the friction from")
        self.samples = len(mu)
        self.median = float(np.median(mu))
        keys = np.floor(p / FRICTION_VOXEL_MM).astype(np.int64)
        _, voxel, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        voxel = voxel.reshape(-1)
        centres = np.zeros((len(counts), 3))
        means = np.zeros(len(counts))
        np.add.at(centres, voxel, p)
        np.add.at(means, voxel, mu)
        self.points, self.values = centres / counts[:, None], means / counts
        self.gp = ExactGP(
            make_kernel("se", length_scale_mm, FRICTION_PRIOR_SD**2),
            FRICTION_NOISE_SD,
            prior_mean=self.median,
            device="cpu",
        )
        self.gp.add(self.points, self.values)

    def predict(self, points) -> tuple[np.ndarray, np.ndarray]:
        """The map's μ (q,) and its standard deviation (q,) at points (q, 3) mm."""
        out = self.gp.predict(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        return out["mean"], np.sqrt(np.maximum(out["var"], 0.0))


def strokes(points, friction, gap_mm: float = 3.0) -> list[np.ndarray]:
    """The sliding contacts (in the order made) grouped into strokes: runs of finite friction whose
    consecutive points lie within gap_mm of each other; each stroke as its row indices."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    mu = np.asarray(friction, dtype=np.float64).reshape(-1)
    out: list[np.ndarray] = []
    run: list[int] = []
    for i in range(len(mu)):
        joins = bool(run) and np.isfinite(mu[i]) and np.linalg.norm(p[i] - p[run[-1]]) <= gap_mm
        if run and not joins:
            out.append(np.array(run))
            run = []
        if np.isfinite(mu[i]):
            run.append(i)
    if run:
        out.append(np.array(run))
    return out
