"""The surface's friction as a Gaussian process over the contacts (seed 000's implicit friction
function): μ(x) with its standard deviation wherever the probe slid nearby.

Each sliding contact measured the ratio of its tangential to its normal force against the motion
(`control.sense_contacts`); the contacts are averaged into FRICTION_VOXEL_MM voxels (a run holds
thousands; a voxel's mean is as informative and the exact GP stays small), and an exact GP with the
squared-exponential kernel over the voxel means, its prior the median of the samples, gives the
map. Its standard deviation is the map's own: the prior's far from any contact.

Past FRICTION_EXACT_MAX voxels (a part many times the length scale across: the large dome holds
some 7,000, whose one GP took 0.4 GB and most of a quarter of an hour to answer) the map is
answered tile by tile: the queries in a cube FRICTION_TILE_LENGTHS length scales across from an
exact GP over the voxels within FRICTION_MARGIN_LENGTHS length scales of it. At 5 mm the kernel
is 0.01 three length scales away and the data between screen what lies beyond, so the tiles' map
lies within FRICTION_TILE_TOLERANCE of the one GP's (tests/test_friction.py), a tenth of a
voxel's noise; memory and time then grow with the surface, not with its square.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from metrology.gpis.gp import ExactGP
from metrology.gpis.kernels import make_kernel

FRICTION_LENGTH_MM = 5.0  # how far one contact's friction informs the map
FRICTION_PRIOR_SD = 0.15  # of μ about the run's median, where no contact slid
FRICTION_VOXEL_MM = 2.0  # contacts averaged per voxel before the GP
FRICTION_NOISE_SD = 0.05  # a voxel mean's noise (the located friction's scatter: 0.02-0.06)
FRICTION_EXACT_MAX = 2_000  # voxels one GP holds (a 32 MB factor); past it, tiles
FRICTION_TILE_LENGTHS = 4.0  # a tile's side, in length scales
FRICTION_MARGIN_LENGTHS = 3.0  # a tile's GP holds the voxels this many length scales round it
FRICTION_TILE_TOLERANCE = 0.005  # the tiles' μ and sd against the one GP's (tested)


class FrictionMap:
    """μ(x) over the explored surface from sliding contacts' points (n, 3) mm and friction
    ratios (n,)."""

    def __init__(
        self,
        points,
        friction,
        length_scale_mm: float = FRICTION_LENGTH_MM,
        exact_max: int = FRICTION_EXACT_MAX,
    ):
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        mu = np.asarray(friction, dtype=np.float64).reshape(-1)
        keep = np.isfinite(mu) & np.isfinite(p).all(axis=1)
        p, mu = p[keep], mu[keep]
        if len(mu) == 0:
            raise ValueError("FrictionMap: no sliding contact to map the friction from")
        self.samples = len(mu)
        self.median = float(np.median(mu))
        self.length_scale_mm = float(length_scale_mm)
        keys = np.floor(p / FRICTION_VOXEL_MM).astype(np.int64)
        _, voxel, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        voxel = voxel.reshape(-1)
        centres = np.zeros((len(counts), 3))
        means = np.zeros(len(counts))
        np.add.at(centres, voxel, p)
        np.add.at(means, voxel, mu)
        self.points, self.values = centres / counts[:, None], means / counts
        # one GP over every voxel while that is small; past it, one a tile (see the module)
        self.tiled = len(self.points) > exact_max
        self._tree = cKDTree(self.points) if self.tiled else None
        self.gp = None if self.tiled else self._gp(np.arange(len(self.points)))

    def _gp(self, voxels: np.ndarray) -> ExactGP:
        """The exact GP over the given voxels' means."""
        gp = ExactGP(
            make_kernel("se", self.length_scale_mm, FRICTION_PRIOR_SD**2),
            FRICTION_NOISE_SD,
            prior_mean=self.median,
            device="cpu",
        )
        gp.add(self.points[voxels], self.values[voxels])
        return gp

    def predict(self, points) -> tuple[np.ndarray, np.ndarray]:
        """The map's μ (q,) and its standard deviation (q,) at points (q, 3) mm."""
        q = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.gp is not None:
            out = self.gp.predict(q)
            return out["mean"], np.sqrt(np.maximum(out["var"], 0.0))
        assert self._tree is not None
        mean, var = np.full(len(q), self.median), np.full(len(q), FRICTION_PRIOR_SD**2)
        side = FRICTION_TILE_LENGTHS * self.length_scale_mm
        reach = side * np.sqrt(3.0) / 2 + FRICTION_MARGIN_LENGTHS * self.length_scale_mm
        tiles, inverse = np.unique(np.floor(q / side), axis=0, return_inverse=True)
        order = np.argsort(inverse.reshape(-1), kind="stable")
        ends = np.cumsum(np.bincount(inverse.reshape(-1), minlength=len(tiles)))
        for t, tile in enumerate(tiles):
            rows = order[(ends[t - 1] if t else 0) : ends[t]]
            voxels = np.asarray(self._tree.query_ball_point((tile + 0.5) * side, reach), int)
            if len(voxels):  # else the prior, as far from any contact
                out = self._gp(np.sort(voxels)).predict(q[rows])
                mean[rows], var[rows] = out["mean"], out["var"]
        return mean, np.sqrt(np.maximum(var, 0.0))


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
