"""S_recon from the surface GP: points with normals (for the planner's global targets and the
measured surface) and a triangle mesh, both started from the same coarse level crossings and put
on the level by the same Newton steps."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from metrology.gpis.gp import GaussianProcess

if TYPE_CHECKING:
    from metrology.gpis.model import ERGPIS

NEWTON_STEPS = 4
NORMAL_TOLERANCE_DEG = (
    45.0  # S_recon normals farther than this from the felt force normals are artefacts
)
NORMAL_NEIGHBOURS = 8  # contacts whose force normals are averaged for that check
REACH_FRACTION = (
    0.6  # points farther than this times the length scale from every contact: extrapolation
)
SPREAD_REFINE = (
    1.5  # sampled finer where the compensation spreads neighbours this much more than typical
)
SPREAD_MAX = 4  # ... up to this many times finer
FLAT_GRADIENT = 1e-12  # |∇μ|² below this: no Newton step can be taken
MESH_MIN_GRADIENT = 1e-6  # a mesh vertex needs a normal to wind its faces by


@dataclass(frozen=True)
class SurfacePoints:
    """Points of S_recon (probe-centre surface) with unit normals pointing toward the material."""

    points: np.ndarray  # (n, 3)
    normals: np.ndarray  # (n, 3)
    band: tuple[float, float]  # (μ_min, μ_max)


@dataclass(frozen=True)
class SurfaceMesh:
    """A triangle mesh of S_recon's median level (probe-centre surface, mm): vertices with unit
    normals toward the material, faces wound so that their normals point away from it."""

    vertices: np.ndarray  # (v, 3)
    normals: np.ndarray  # (v, 3)
    faces: np.ndarray  # (f, 3) vertex indices
    band: tuple[float, float]  # (μ_min, μ_max)


@dataclass(frozen=True)
class Crossings:
    """Where both extractions start, and what they test their points against."""

    seeds: np.ndarray  # (s, 3) coarse grid nodes near the median contact level, within reach
    level: float  # the median contact level: the points are put on it
    band: tuple[float, float]  # (μ_min, μ_max) of eq. 6: a point's mean must stay inside it
    gp: GaussianProcess  # the surface GP
    sign: float  # makes its gradient point toward the material
    tree: cKDTree  # the contacts
    reach_mm: float  # a point farther than this from every contact is extrapolation


def to_level(gp: GaussianProcess, x: np.ndarray, level: float, keep_flat: bool) -> np.ndarray:
    """NEWTON_STEPS Newton steps of the points x (n, 3) onto the level of the GP's mean.

    Where the gradient all but vanishes no step can be taken: keep_flat leaves such a point where
    it is (a mesh's vertices must keep their faces), else it is dropped."""
    for _ in range(NEWTON_STEPS):
        p = gp.predict(x, variance=False, gradients=True)
        g = p["mean_grad"]
        g2 = np.einsum("ij,ij->i", g, g)
        if keep_flat:
            step = np.where(
                g2 > FLAT_GRADIENT, (p["mean"] - level) / np.maximum(g2, FLAT_GRADIENT), 0.0
            )
            x = x - step[:, None] * g
        else:
            ok = g2 > FLAT_GRADIENT
            x, g, g2, m = x[ok], g[ok], g2[ok], p["mean"][ok]
            x = x - ((m - level) / g2)[:, None] * g
    return x


def surface(
    model: ERGPIS,
    box_min_mm,
    box_max_mm,
    resolution_mm: float | None = None,
    offset_mm: float = 0.0,
) -> SurfacePoints:
    """Points of S_recon inside a box, with normals.

    A grid at twice the resolution finds where the mean crosses the band; the grid points around
    those are refined at the resolution and projected by Newton steps onto the median contact level
    (inside the band). Dropped: points outside the band after projection, points farther than
    REACH_FRACTION × length scale from every contact (extrapolation), and points whose normal is
    more than NORMAL_TOLERANCE_DEG from the mean force normal of their nearest contacts (a level
    crossing the probe never felt: the mean wraps round past the data's edge). The tolerance covers
    the friction cone (atan 0.3 = 17°) and the kernel's rounding of edges.

    offset_mm > 0 asks for the measured surface: the distance the caller will move the points along
    their normals (the tip radius, for compensation). The candidates then lie on a body-centred
    lattice (a wall gets rings half a step apart, not a step), and where the offset spreads
    neighbours apart more than it does the typical point — a wall curving round the probe, whose
    centre surface is tighter than the wall itself (a pocket's lobe: 6 times at a 12 mm radius with
    a 10 mm tip, against 1.5 on a Ø60 bore) — finer candidates fill the gaps the moved points would
    leave (statistical outlier removal would drop such sparse patches). The planner's quick
    extraction (offset 0) does neither.
    """
    res = resolution_mm or model.cfg.grid_resolution_mm
    c = _crossings(model, box_min_mm, box_max_mm, res)
    (lo_b, hi_b), gp, tree = c.band, c.gp, c.tree
    if not len(c.seeds):
        return SurfacePoints(np.empty((0, 3)), np.empty((0, 3)), (lo_b, hi_b))
    offsets = _grid(-np.full(3, res), np.full(3, res), res)
    if (
        offset_mm
    ):  # the measured surface: a body-centred lattice, so no grid levels a whole step apart
        offsets = np.r_[offsets, offsets[np.all(offsets < res / 2, axis=1)] + res / 2]
    x = np.unique(
        np.round((c.seeds[:, None, :] + offsets[None]).reshape(-1, 3) / res * 2) * res / 2, axis=0
    )
    lo_box, hi_box = (
        np.asarray(box_min_mm, dtype=np.float64),
        np.asarray(box_max_mm, dtype=np.float64),
    )

    def project(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Newton steps onto the level; the points that land in the box and the band, near a
        contact, with their unit normals toward the material."""
        x = to_level(gp, x, c.level, keep_flat=False)
        p = gp.predict(x, variance=False, gradients=True)
        g = p["mean_grad"]
        inside = np.all((x >= lo_box) & (x <= hi_box), axis=1)
        keep = inside & (p["mean"] >= lo_b) & (p["mean"] <= hi_b) & (tree.query(x)[0] <= c.reach_mm)
        keep &= np.einsum("ij,ij->i", g, g) > 0
        return x[keep], c.sign * g[keep] / np.linalg.norm(g[keep], axis=1, keepdims=True)

    x, normals = project(x)
    _, idx = _dedup(x, res / 2)
    x, normals = x[idx], normals[idx]
    if offset_mm and len(x) > 1:
        x, normals = _fill_spread(x, normals, offset_mm, res, project)
    agree = _felt(model, x, normals, tree)
    return SurfacePoints(x[agree], normals[agree], (lo_b, hi_b))


def _crossings(model: ERGPIS, box_min_mm, box_max_mm, res: float) -> Crossings:
    """Where both extractions start: the nodes of a grid at twice the resolution near the median
    contact level and within reach of a contact."""
    levels = model._contact_levels()
    lo_b, hi_b = (float(v) for v in np.percentile(levels, [5, 95]))
    band = (lo_b, hi_b)
    gp, sign = model._surface_gp()
    level = float(np.median(levels))
    tree = cKDTree(model.contacts)
    near = REACH_FRACTION * model.cfg.length_scale_mm
    coarse = _grid(box_min_mm, box_max_mm, 2 * res)
    coarse = coarse[tree.query(coarse, distance_upper_bound=near + 2 * res)[0] < np.inf]
    if len(coarse):
        mu = gp.predict(coarse, variance=False)["mean"]
        slack = max(band[1] - band[0], 0.5 * abs(level - gp.prior_mean))
        coarse = coarse[np.abs(mu - level) < slack]
    return Crossings(coarse, level, band, gp, sign, tree, near)


def mesh(model: ERGPIS, box_min_mm, box_max_mm, resolution_mm: float | None = None) -> SurfaceMesh:
    """A triangle mesh of S_recon's median level inside a box, where the probe felt it.

    Marching cubes (Lewiner's, scikit-image) on the surface GP's mean over a grid at the
    resolution, evaluated only in the cells round the coarse crossings `surface` starts from (a
    narrow band, not the whole box). The vertices are then put on the level by Newton steps in
    float64 (marching cubes interpolates linearly, in float32), and a face is kept where its
    three vertices pass surface's tests: in the box and the band, near a contact, the normal
    agreeing with what the probe felt. Faces are wound with their normals away from the material.
    """
    from skimage.measure import marching_cubes

    res = resolution_mm or model.cfg.grid_resolution_mm
    c = _crossings(model, box_min_mm, box_max_mm, res)
    seeds, level, band, gp, tree = c.seeds, c.level, c.band, c.gp, c.tree
    empty = SurfaceMesh(np.empty((0, 3)), np.empty((0, 3)), np.empty((0, 3), dtype=np.int64), band)
    lo, hi = np.asarray(box_min_mm, dtype=np.float64), np.asarray(box_max_mm, dtype=np.float64)
    shape = np.floor((hi - lo) / res + 0.5).astype(np.int64) + 1  # the nodes of _grid(lo, hi, res)
    if not len(seeds) or np.any(shape < 2):
        return empty
    # the fine nodes within two steps of a seed (a seed's coarse cells and their neighbours)
    around = np.stack(np.meshgrid(*[np.arange(-2, 3)] * 3, indexing="ij"), -1).reshape(-1, 3)
    nodes = np.round((seeds - lo) / res).astype(np.int64)[:, None, :] + around[None]
    nodes = np.clip(nodes.reshape(-1, 3), 0, shape - 1)
    flat = np.unique(np.ravel_multi_index(nodes.T, shape))
    nodes = np.stack(np.unravel_index(flat, shape), -1)
    volume = np.full(shape, np.nan)
    volume.reshape(-1)[flat] = gp.predict(lo + nodes * res, variance=False)["mean"]
    known = ~np.isnan(volume)
    cells = np.ones(shape - 1, dtype=bool)  # cells whose eight corners all have a value
    for dx, dy, dz in itertools.product((0, 1), repeat=3):
        cells &= known[dx : shape[0] - 1 + dx, dy : shape[1] - 1 + dy, dz : shape[2] - 1 + dz]
    mask = np.zeros(shape, dtype=bool)
    mask[1:, 1:, 1:] = cells  # scikit-image masks a cell by its upper corner
    if not cells.any():
        return empty
    try:
        verts, faces, _, _ = marching_cubes(
            volume, level, spacing=(res, res, res), mask=mask, allow_degenerate=False
        )
    except RuntimeError:  # no crossing of the level in the masked cells
        return empty
    x = to_level(gp, lo + verts.astype(np.float64), level, keep_flat=True)
    p = gp.predict(x, variance=False, gradients=True)
    g = p["mean_grad"]
    length = np.linalg.norm(g, axis=1)
    normals = c.sign * g / np.maximum(length, 1e-12)[:, None]
    keep = np.all((x >= lo) & (x <= hi), axis=1) & (p["mean"] >= band[0]) & (p["mean"] <= band[1])
    keep &= (length > MESH_MIN_GRADIENT) & (tree.query(x)[0] <= c.reach_mm)
    keep[keep] = _felt(model, x[keep], normals[keep], tree)
    faces = faces[keep[faces].all(axis=1)]
    if not len(faces):
        return empty
    used, faces = np.unique(faces, return_inverse=True)
    faces = faces.reshape(-1, 3)
    x, normals = x[used], normals[used]
    a, b, c = x[faces[:, 0]], x[faces[:, 1]], x[faces[:, 2]]
    toward = np.einsum("ij,ij->i", np.cross(b - a, c - a), normals[faces].sum(axis=1)) > 0
    faces[toward] = faces[toward][:, ::-1]  # wound away from the material
    return SurfaceMesh(x, normals, faces.astype(np.int64), band)


def _fill_spread(x: np.ndarray, normals: np.ndarray, offset_mm: float, res: float, project):
    """Add points where moving by offset_mm spreads the surface more than at the typical point:
    candidates on a finer tangent lattice there, projected, kept where their moved position is
    farther than the typical moved spacing from every moved point (and from each other)."""
    most, least = _spread(x, normals, offset_mm, res)
    fine = _tangent_lattice(x, normals, most / float(np.median(most)), res)
    if not len(fine):
        return x, normals
    xf, nf = project(fine)
    spacing = res / 2 * float(np.sqrt(np.median(most * least)))  # the typical moved point's spacing
    wf = xf + offset_mm * nf
    gap = cKDTree(x + offset_mm * normals).query(wf)[0] > 0.75 * spacing
    _, idx = _dedup(wf[gap], spacing)
    return np.r_[x, xf[gap][idx]], np.r_[normals, nf[gap][idx]]


def _felt(model: ERGPIS, points: np.ndarray, normals: np.ndarray, tree) -> np.ndarray:
    """Mask of the surface points whose normal (toward the material) agrees with the force
    normals (away from it) measured at their nearest contacts; True where those are unknown."""
    if not len(points):
        return np.zeros(0, dtype=bool)
    k = min(NORMAL_NEIGHBOURS, len(model.contacts))
    idx = tree.query(points, k=k)[1].reshape(len(points), k)
    felt = model.normals[idx].sum(axis=1)
    length = np.linalg.norm(felt, axis=1)
    known = length > 0.5 * k  # most neighbours carry a measured normal and they roughly agree
    cos = -np.einsum("ij,ij->i", normals, felt) / np.maximum(length, 1e-12)
    return ~known | (cos >= np.cos(np.radians(NORMAL_TOLERANCE_DEG)))


def _grid(lo, hi, step: float) -> np.ndarray:
    axes = [
        np.arange(a, b + step / 2, step)
        for a, b in zip(np.asarray(lo, float), np.asarray(hi, float), strict=True)
    ]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _spread(
    x: np.ndarray, normals: np.ndarray, offset_mm: float, res: float
) -> tuple[np.ndarray, np.ndarray]:
    """How much moving the points by offset_mm along their normals stretches the distances to their
    neighbours (within 1.5 res): the largest and the smallest ratio per point (their product is
    about the stretch of the area), 1 where it has none."""
    k = min(7, len(x))
    d, j = cKDTree(x).query(x, k=k, distance_upper_bound=1.5 * res)
    w = x + offset_mm * normals
    most, least = np.full(len(x), -np.inf), np.full(len(x), np.inf)
    for col in range(1, k):
        ok = np.isfinite(d[:, col])
        jj = np.where(ok, j[:, col], 0)
        r = np.linalg.norm(w - w[jj], axis=1) / np.where(ok, d[:, col], 1.0)
        most, least = (
            np.where(ok, np.maximum(most, r), most),
            np.where(ok, np.minimum(least, r), least),
        )
    alone = ~np.isfinite(most)
    most[alone], least[alone] = 1.0, 1.0
    return most, least


def _tangent_lattice(
    x: np.ndarray, normals: np.ndarray, stretch: np.ndarray, res: float
) -> np.ndarray:
    """Candidate points in the tangent planes of the points stretched more than SPREAD_REFINE times
    the typical point: a lattice over the point's own cell (±res/4) with a step res / (2 s), s the
    stretch rounded up, at most SPREAD_MAX."""
    out = []
    level = np.minimum(np.ceil(stretch), SPREAD_MAX)
    for s in range(2, SPREAD_MAX + 1):
        sel = (stretch > SPREAD_REFINE) & (level == s)
        if not np.any(sel):
            continue
        h = res / (2 * s)
        steps = np.arange(-res / 4, res / 4 + h / 2, h)
        a, b = (v.ravel() for v in np.meshgrid(steps, steps, indexing="ij"))
        n = normals[sel]
        t1 = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
        t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
        t2 = np.cross(n, t1)
        out.append(
            (
                x[sel, None, :]
                + a[None, :, None] * t1[:, None, :]
                + b[None, :, None] * t2[:, None, :]
            ).reshape(-1, 3)
        )
    return np.concatenate(out) if out else np.empty((0, 3))


def _dedup(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    _, idx = np.unique(np.floor(points / voxel).astype(np.int64), axis=0, return_index=True)
    idx = np.sort(idx)
    return points[idx], idx
