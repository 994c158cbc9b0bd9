"""ER-GPIS (paper §III-A): E-GPIS for exploration uncertainty, R-GPIS for the surface, and the
single-GPIS baseline of Driess et al. used for both. Points are probe-centre positions (mm).

E-GPIS: contacts -> 0, void points -> 1, prior mean 1; its variance σ²_E guides exploration.
R-GPIS: contacts -> 1, auxiliary points drawn uniformly from the explored void volume -> 0, prior
mean 0 (the volume: balls of radius AUX_RADIUS_FRACTION × void spacing round the void points, less a
shell of the same thickness round the contacts, so R-GPIS sees the void in between E-GPIS's samples);
S_recon = {x : μ_min <= μ_R(x) <= μ_max} with the 5th/95th percentiles of μ_R over the contacts
(eq. 6), normals ∇μ_R / |∇μ_R| (toward the material).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import torch

from metrology.geometry import check_points
from metrology.gpis.gp import ExactGP
from metrology.gpis.kernels import make_kernel

NEWTON_STEPS = 4
DEDUP_FRACTION = 0.25  # contacts closer than this times the void spacing to a kept one are duplicates
AUX_RADIUS_FRACTION = 1.0  # auxiliary points lie within this times the void spacing of a void point
NORMAL_TOLERANCE_DEG = 45.0  # S_recon normals farther than this from the nearby contacts' force normals are artefacts
FILTER_NORMAL_DEG = 30.0  # the point filter keeps a contact whose force normal disagrees with the model by more
NORMAL_NEIGHBOURS = 8  # contacts whose force normals are averaged for that check
REACH_FRACTION = 0.6  # S_recon points farther than this times the length scale from every contact are extrapolation
SPREAD_REFINE = 1.5  # S_recon is sampled finer where the compensation spreads neighbours this much more than typical
SPREAD_MAX = 4  # ... up to this many times finer


@dataclass(frozen=True)
class ProbeQuery:
    """What the planner needs at one probe position."""

    exploration_var: float  # σ²_E(x)
    exploration_var_grad: np.ndarray  # ∇σ²_E (3,)
    occupancy: float  # μ_R(x) (or the single GPIS mean)
    occupancy_grad: np.ndarray  # ∇μ_R (3,)
    toward_surface: np.ndarray  # unit direction of increasing occupancy: the recontact direction (eq. 13)


@dataclass(frozen=True)
class SurfacePoints:
    """Points of S_recon (probe-centre surface) with unit normals pointing toward the material."""

    points: np.ndarray  # (n, 3)
    normals: np.ndarray  # (n, 3)
    band: tuple[float, float]  # (μ_min, μ_max)


@dataclass(frozen=True)
class SurfaceMesh:
    """A triangle mesh of S_recon's median level (probe-centre surface, mm): vertices with unit normals
    toward the material, faces wound so that their normals point away from it."""

    vertices: np.ndarray  # (v, 3)
    normals: np.ndarray  # (v, 3)
    faces: np.ndarray  # (f, 3) vertex indices
    band: tuple[float, float]  # (μ_min, μ_max)


class VoxelSet:
    """Keeps one point per voxel: the training sets stay bounded by the explored volume."""

    def __init__(self, voxel_mm: float):
        self.voxel_mm = voxel_mm
        self._keys: set[tuple[int, int, int]] = set()

    def novel(self, points: np.ndarray) -> np.ndarray:
        """Mask of the points whose voxel is new (first come wins, also within the batch)."""
        keys = np.floor(points / self.voxel_mm).astype(np.int64)
        keep = np.zeros(len(points), dtype=bool)
        for i, key in enumerate(map(tuple, keys)):
            if key not in self._keys:
                self._keys.add(key)
                keep[i] = True
        return keep


class PosteriorErrors:
    """The surface's position error at given points, drawn from the surface GP's joint posterior.

    A draw of the latent function's error f - μ at the points, divided by |∇μ| there, is a displacement
    along the normal (mm): σ = σ_μ / |∇μ| per point, as `surface_sigma_mm`, and correlated from point
    to point over about a length scale, as the reconstruction's errors are (on the demo's bore: 0.9 at
    2 mm apart, 0.1 at 10 mm). Independent errors would average out where a fit uses many points and
    overstate peak-to-valley where it takes the extremes.

    inflation multiplies every draw: the GP's noise model is independent from contact to contact, and
    where the contacts' errors are correlated along the probe's path (a robot arm's position noise
    is) the posterior is too sure by that factor (see ERGPIS.contact_scatter)."""

    def __init__(self, gp: ExactGP, points: np.ndarray, inflation: float = 1.0):
        self.gp, self.points, self.inflation = gp, points, float(inflation)

    def draws(self, indices: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, len(indices)) displacements along the normals (mm), one joint sample per row."""
        x = self.points[np.asarray(indices, dtype=np.int64)]
        if not len(x):
            return np.zeros((n, 0))
        grad = self.gp.predict(x, variance=False, gradients=True)["mean_grad"]
        scale = 1.0 / np.maximum(np.linalg.norm(grad, axis=1), 1e-12)
        cov = torch.as_tensor(self.gp.covariance(x) * np.outer(scale, scale))
        # Points far closer than a length scale make the covariance all but singular: a jitter of at
        # most 1e-6 of the mean variance (1e-3 of σ) lets it factorise.
        mean_var = float(cov.diagonal().mean())
        for exponent in range(-12, -5):
            L, info = torch.linalg.cholesky_ex(cov + (10.0**exponent * mean_var) * torch.eye(len(x), dtype=cov.dtype))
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
        """sqrt of the variance inflation factor: how much more a local mean of these errors varies than
        one of independent errors of the same sd, (σc² (1 + ρ)/(1 - ρ) + σw²) / (σc² + σw²) (the
        large-sample limit for AR(1))."""
        var = self.correlated_sd_mm**2 + self.white_sd_mm**2
        if var == 0:
            return 1.0
        rho = min(max(self.autocorrelation, 0.0), 0.9)
        return float(np.sqrt((self.correlated_sd_mm**2 * (1 + rho) / (1 - rho) + self.white_sd_mm**2) / var))


class GrowingIndex:
    """Neighbour counts in an append-only point set: a KD-tree over the points it has indexed,
    rebuilt once the points appended since outnumber a quarter of those (and 256); the few appended
    since are counted by brute force. A fresh tree at every update cost more than the queries."""

    def __init__(self):
        self._tree = None
        self._indexed = 0

    def count_within(self, points: np.ndarray, x: np.ndarray, r: float) -> np.ndarray:
        """How many of `points` (the set so far: what was indexed, then what came since) lie
        within r of each x."""
        from scipy.spatial import cKDTree
        from scipy.spatial.distance import cdist

        fresh = len(points) - self._indexed
        if self._tree is None or fresh < 0 or fresh > max(256, self._indexed // 4):
            self._tree = cKDTree(points, leafsize=64, balanced_tree=False, compact_nodes=False)
            self._indexed, fresh = len(points), 0
        counts = np.asarray(self._tree.query_ball_point(x, r, return_length=True))
        if fresh:
            counts = counts + (cdist(x, points[self._indexed:], "sqeuclidean") <= r * r).sum(1)
        return counts


class ERGPIS:
    """The two GPs over one set of contacts and void points; model = 'er' or 'single'."""

    def __init__(self, cfg, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        kernel = make_kernel(cfg.kernel, cfg.length_scale_mm, cfg.signal_variance)
        self.egpis = ExactGP(kernel, cfg.noise_std, prior_mean=1.0, device=cfg.device)
        self.rgpis = ExactGP(kernel, cfg.noise_std, prior_mean=0.0, device=cfg.device) if cfg.model == "er" else None
        self.contacts = np.empty((0, 3))
        self.normals = np.empty((0, 3))  # unit force directions at the contacts (away from the part); 0 = unknown
        self.void = np.empty((0, 3))
        self._contact_voxels = VoxelSet(cfg.void_spacing_mm * DEDUP_FRACTION)
        self._void_voxels = VoxelSet(cfg.void_spacing_mm)
        self._void_index, self._contact_index = GrowingIndex(), GrowingIndex()  # for the auxiliary draw
        self.updates = 0

    @property
    def device(self):
        return self.egpis.device

    # --- training ---------------------------------------------------------------------

    def update(self, contacts, void, normals=None, next_query=None) -> tuple[int, int]:
        """One ER-GPIS update with new contact (m, 3) and void (k, 3) probe-centre points.

        normals (m, 3), optional: the unit force directions measured at the contacts; with them
        S_recon keeps only points whose normal agrees with what the probe felt there.
        next_query (3,), optional: the probe position the planner will `query` next; its solves
        ride on the update's, so that query costs almost nothing.
        Returns how many contacts and void points were kept after voxel de-duplication.
        """
        contacts = check_points(np.reshape(contacts, (-1, 3)), name="contacts")
        void = check_points(np.reshape(void, (-1, 3)), name="void")
        normals = np.zeros_like(contacts) if normals is None else check_points(np.reshape(normals, (-1, 3)), name="normals")
        if normals.shape != contacts.shape:
            raise ValueError(f"normals {normals.shape} and contacts {contacts.shape} differ")
        novel = self._contact_voxels.novel(contacts)
        contacts, normals = contacts[novel], normals[novel]
        void = void[self._void_voxels.novel(void)]
        if self.cfg.point_filter and len(contacts) and self.egpis.n:
            informative = self._informative(contacts, normals)
            contacts, normals = contacts[informative], normals[informative]
        ahead = None if next_query is None else np.asarray(next_query, dtype=np.float64).reshape(1, 3)
        self.egpis.add(np.r_[contacts, void], np.r_[np.zeros(len(contacts)), np.ones(len(void))], ahead)
        self.contacts = np.r_[self.contacts, contacts]
        self.normals = np.r_[self.normals, normals]
        self.void = np.r_[self.void, void]
        if self.rgpis is not None and len(contacts):
            aux = self._auxiliary(int(round(self.cfg.aux_per_contact * len(contacts))))
            self.rgpis.add(np.r_[contacts, aux], np.r_[np.ones(len(contacts)), np.zeros(len(aux))], ahead)
        if self.cfg.max_points is not None:
            self._bound(self.egpis)
            if self.rgpis is not None:
                self._bound(self.rgpis)
        self.updates += 1
        return len(contacts), len(void)

    def _auxiliary(self, n: int) -> np.ndarray:
        """n R-GPIS auxiliary points drawn uniformly from the explored void volume.

        The volume is the union of balls of radius ρ round the void points, less everything within
        ρ of a contact (ρ = AUX_RADIUS_FRACTION × void spacing). A ball is picked at random and a
        point drawn uniformly in it; accepting it with probability 1/(balls that hold it) makes the
        draw uniform over the union, however much the balls overlap.
        """
        if n <= 0 or not len(self.void):
            return np.empty((0, 3))
        rho = AUX_RADIUS_FRACTION * self.cfg.void_spacing_mm
        out: list[np.ndarray] = []
        have = 0
        for _ in range(20):  # rejection rounds; each proposes 4n points
            m = 4 * n
            u = self.rng.normal(size=(m, 3))
            u *= (rho * self.rng.random(m) ** (1 / 3) / np.linalg.norm(u, axis=1))[:, None]
            x = self.void[self.rng.integers(len(self.void), size=m)] + u
            holders = self._void_index.count_within(self.void, x, rho)
            ok = self.rng.random(m) * holders < 1.0
            ok &= self._contact_index.count_within(self.contacts, x, rho) == 0
            out.append(x[ok])
            have += int(ok.sum())
            if have >= n:
                break
        return np.concatenate(out)[:n]

    def _informative(self, contacts: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """The GP point filter (seed 001): keep a contact the model is still unsure about, or one
        whose measured force normal disagrees with the surface the model predicts there by more
        than FILTER_NORMAL_DEG."""
        var = self.egpis.predict(contacts)["var"]
        keep = var > 0.01 * self.cfg.signal_variance
        known = np.linalg.norm(normals, axis=1) > 0
        if np.any(~keep & known):
            gp, sign = self._surface_gp()
            check = np.flatnonzero(~keep & known)
            g = gp.predict(contacts[check], variance=False, gradients=True)["mean_grad"]
            toward = sign * g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
            cos = -np.einsum("ij,ij->i", toward, normals[check])  # force normals point away from the part
            keep[check] = cos < np.cos(np.radians(FILTER_NORMAL_DEG))
        return keep

    def _bound(self, gp: ExactGP) -> None:
        """Over max_points: drop the points whose leave-one-out variance is smallest (most redundant)."""
        excess = gp.n - self.cfg.max_points
        if excess <= 0:
            return
        var = gp.predict(gp.X)["var"]
        gp.remove(np.argsort(var)[:excess])

    # --- checkpoint -------------------------------------------------------------------

    def state(self) -> dict[str, np.ndarray]:
        """Everything needed to rebuild the model exactly (training sets, not factors)."""
        out = {"contacts": self.contacts, "normals": self.normals, "void": self.void, "e_X": self.egpis.X, "e_y": self.egpis.y,
               "updates": np.array(self.updates)}
        if self.rgpis is not None:
            out |= {"r_X": self.rgpis.X, "r_y": self.rgpis.y}
        return out

    @classmethod
    def from_state(cls, cfg, rng: np.random.Generator, state: dict[str, np.ndarray]) -> ERGPIS:
        model = cls(cfg, rng)
        model.contacts, model.void = np.asarray(state["contacts"]), np.asarray(state["void"])
        model.normals = np.asarray(state["normals"]) if "normals" in state else np.zeros_like(model.contacts)
        model._contact_voxels.novel(model.contacts)
        model._void_voxels.novel(model.void)
        model.egpis.add(state["e_X"], state["e_y"])
        if model.rgpis is not None and "r_X" in state:
            model.rgpis.add(state["r_X"], state["r_y"])
        model.updates = int(state["updates"])
        return model

    # --- queries ----------------------------------------------------------------------

    def _surface_gp(self) -> tuple[ExactGP, float]:
        """The GP whose mean defines the surface, and the sign making its gradient point to the material."""
        return (self.rgpis, 1.0) if self.rgpis is not None else (self.egpis, -1.0)

    def query(self, x) -> ProbeQuery:
        x = np.asarray(x, dtype=np.float64).reshape(1, 3)
        e = self.egpis.predict(x, gradients=True)
        gp, sign = self._surface_gp()
        r = gp.predict(x, variance=False, gradients=True) if gp is not self.egpis else e
        grad = r["mean_grad"][0]
        norm = float(np.linalg.norm(grad))
        return ProbeQuery(float(e["var"][0]), e["var_grad"][0], float(r["mean"][0]), grad,
                          sign * grad / norm if norm > 0 else np.zeros(3))

    def surface_sigma_mm(self, points) -> np.ndarray:
        """Posterior standard deviation of the surface position along its normal: σ_μ / |∇μ| (mm).

        The variance and the mean's gradient are asked apart: together they would bring the
        variance's gradient too, a second solve of the factor for every point (on an exterior run's
        31,000 surface points at N = 12,500, minutes)."""
        gp, _ = self._surface_gp()
        x = check_points(points)
        var = gp.predict(x)["var"]
        grad = gp.predict(x, variance=False, gradients=True)["mean_grad"]
        return np.sqrt(var) / np.maximum(np.linalg.norm(grad, axis=1), 1e-12)

    def surface_errors(self, points, scatter: ContactScatter | None = None) -> PosteriorErrors:
        """Samples of the surface's position error at points of S_recon, for the features' uncertainty:
        the joint posterior, inflated by the contacts' autocorrelation (`contact_scatter`, computed
        here unless given)."""
        gp, _ = self._surface_gp()
        scatter = scatter if scatter is not None else self.contact_scatter()
        return PosteriorErrors(gp, check_points(points), scatter.inflation)

    def contact_scatter(self) -> ContactScatter:
        """The contacts' errors along the strokes (runs of consecutive contacts each less than a void
        spacing from the last), from the semi-variogram of d = (μ - level)/|∇μ| at lags k = 1, 2, 3:
        γ(k) = σw² + σc² (1 - ρᵏ) for white noise σw plus AR(1) noise σc, ρ, so ρ = (γ3 - γ2)/(γ2 - γ1).
        Differences of d leave out what varies slowly along a stroke (where the reconstruction itself is
        off), which a plain correlation of d would count as correlated noise.

        The GP takes the contacts' errors as independent. On the simulated cell the arm's position noise
        is AR(1) over 0.2 s (0.05 mm) and the F/T noise through the probe's compliance white (0.02 mm):
        over six demo seeds this finds σc 0.049-0.055, σw 0.022-0.025 mm, ρ 0.62-0.72, so an inflation of
        1.9-2.3, where the diameter's error had been 1.9 times the posterior's σ; with the arm's noise
        made white it finds ρ = 0 and the posterior alone was right."""
        c = self.contacts
        if len(c) < 4:
            return ContactScatter(0.0, 0.0, 0.0, 0)
        gp, _ = self._surface_gp()
        p = gp.predict(c, variance=False, gradients=True)
        d = (p["mean"] - float(np.median(p["mean"]))) / np.maximum(np.linalg.norm(p["mean_grad"], axis=1), 1e-12)
        step = np.linalg.norm(np.diff(c, axis=0), axis=1) < self.cfg.void_spacing_mm
        run = step[:-2] & step[1:-1] & step[2:]  # contacts i .. i+3 on one stroke
        n = int(run.sum())
        if n < 10:
            return ContactScatter(0.0, float(np.std(d)), 0.0, n)
        g1, g2, g3 = (float(np.mean((d[k:len(d) - 3 + k] - d[:len(d) - 3])[run] ** 2)) / 2 for k in (1, 2, 3))
        rise, then = g2 - g1, g3 - g2
        if rise <= 0 or then <= 0:  # no correlated part to be seen: all white
            return ContactScatter(0.0, float(np.sqrt(g1)), 0.0, n)
        rho = min(then / rise, 0.9)
        correlated = rise / (rho * (1 - rho))
        white = max(g1 - correlated * (1 - rho), 0.0)
        return ContactScatter(float(np.sqrt(correlated)), float(np.sqrt(white)), rho, n)

    def exploration_variance(self, points) -> np.ndarray:
        return self.egpis.predict(check_points(points))["var"]

    def band(self) -> tuple[float, float]:
        """(μ_min, μ_max): the 5th and 95th percentiles of the surface mean over the contacts (eq. 6)."""
        lo, hi = np.percentile(self._contact_levels(), [5, 95])
        return float(lo), float(hi)

    def _contact_levels(self) -> np.ndarray:
        """The surface GP's mean at every contact."""
        if not len(self.contacts):
            raise ValueError("no contacts yet: the surface band is undefined")
        gp, _ = self._surface_gp()
        return gp.predict(self.contacts, variance=False)["mean"]

    def surface(self, box_min_mm, box_max_mm, resolution_mm: float | None = None,
                offset_mm: float = 0.0) -> SurfacePoints:
        """Points of S_recon inside a box, with normals.

        A grid at twice the resolution finds where the mean crosses the band; the grid points
        around those are refined at the resolution and projected by Newton steps onto the
        median contact level (inside the band). Dropped: points outside the band after projection,
        points farther than REACH_FRACTION × length scale from every contact (extrapolation), and
        points whose normal is more than NORMAL_TOLERANCE_DEG from the mean force normal of their
        nearest contacts (a level crossing the probe never felt: the mean wraps round past the data's
        edge). The tolerance covers the friction cone (atan 0.3 = 17°) and the kernel's rounding of edges.

        offset_mm > 0 asks for the measured surface: the distance the caller will move the points along
        their normals (the tip radius, for compensation). The candidates then lie on a body-centred
        lattice (a wall gets rings half a step apart, not a step), and where the offset spreads
        neighbours apart more than it does the typical point — a wall curving round the probe, whose
        centre surface is tighter than the wall itself (a pocket's lobe: 6 times at a 12 mm radius with
        a 10 mm tip, against 1.5 on a Ø60 bore) — finer candidates fill the gaps the moved points would
        leave (statistical outlier removal would drop such sparse patches). The planner's quick
        extraction (offset 0) does neither.
        """
        res = resolution_mm or self.cfg.grid_resolution_mm
        seeds, level, (lo_b, hi_b), gp, sign, tree, near = self._crossings(box_min_mm, box_max_mm, res)
        if not len(seeds):
            return SurfacePoints(np.empty((0, 3)), np.empty((0, 3)), (lo_b, hi_b))
        offsets = _grid(-np.full(3, res), np.full(3, res), res)
        if offset_mm:  # the measured surface: a body-centred lattice, so no grid levels a whole step apart
            offsets = np.r_[offsets, offsets[np.all(offsets < res / 2, axis=1)] + res / 2]
        x = np.unique(np.round((seeds[:, None, :] + offsets[None]).reshape(-1, 3) / res * 2) * res / 2, axis=0)
        lo_box, hi_box = np.asarray(box_min_mm, dtype=np.float64), np.asarray(box_max_mm, dtype=np.float64)

        def project(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """Newton steps onto the level; the points that land in the box and the band, near a contact,
            with their unit normals toward the material."""
            for _ in range(NEWTON_STEPS):
                p = gp.predict(x, variance=False, gradients=True)
                g = p["mean_grad"]
                g2 = np.einsum("ij,ij->i", g, g)
                ok = g2 > 1e-12
                x, g, g2, m = x[ok], g[ok], g2[ok], p["mean"][ok]
                x = x - ((m - level) / g2)[:, None] * g
            p = gp.predict(x, variance=False, gradients=True)
            g = p["mean_grad"]
            inside = np.all((x >= lo_box) & (x <= hi_box), axis=1)
            keep = inside & (p["mean"] >= lo_b) & (p["mean"] <= hi_b) & (tree.query(x)[0] <= near)
            keep &= np.einsum("ij,ij->i", g, g) > 0
            return x[keep], sign * g[keep] / np.linalg.norm(g[keep], axis=1, keepdims=True)

        x, normals = project(x)
        _, idx = _dedup(x, res / 2)
        x, normals = x[idx], normals[idx]
        if offset_mm and len(x) > 1:
            x, normals = self._fill_spread(x, normals, offset_mm, res, project)
        agree = self._felt(x, normals, tree)
        return SurfacePoints(x[agree], normals[agree], (lo_b, hi_b))

    def _crossings(self, box_min_mm, box_max_mm, res: float):
        """Where both extractions start: the nodes of a grid at twice the resolution near the median
        contact level and within reach of a contact; with that level, the band (μ_min, μ_max), the
        surface GP and its sign, a KD-tree of the contacts and the reach (mm)."""
        from scipy.spatial import cKDTree

        levels = self._contact_levels()
        band = tuple(float(v) for v in np.percentile(levels, [5, 95]))
        gp, sign = self._surface_gp()
        level = float(np.median(levels))
        tree = cKDTree(self.contacts)
        near = REACH_FRACTION * self.cfg.length_scale_mm
        coarse = _grid(box_min_mm, box_max_mm, 2 * res)
        coarse = coarse[tree.query(coarse, distance_upper_bound=near + 2 * res)[0] < np.inf]
        if len(coarse):
            mu = gp.predict(coarse, variance=False)["mean"]
            slack = max(band[1] - band[0], 0.5 * abs(level - gp.prior_mean))
            coarse = coarse[np.abs(mu - level) < slack]
        return coarse, level, band, gp, sign, tree, near

    def mesh(self, box_min_mm, box_max_mm, resolution_mm: float | None = None) -> SurfaceMesh:
        """A triangle mesh of S_recon's median level inside a box, where the probe felt it.

        Marching cubes (Lewiner's, scikit-image) on the surface GP's mean over a grid at the
        resolution, evaluated only in the cells round the coarse crossings `surface` starts from (a
        narrow band, not the whole box). The vertices are then put on the level by Newton steps in
        float64 (marching cubes interpolates linearly, in float32), and a face is kept where its
        three vertices pass surface's tests: in the box and the band, near a contact, the normal
        agreeing with what the probe felt. Faces are wound with their normals away from the material.
        """
        from skimage.measure import marching_cubes

        res = resolution_mm or self.cfg.grid_resolution_mm
        seeds, level, band, gp, sign, tree, near = self._crossings(box_min_mm, box_max_mm, res)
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
            cells &= known[dx:shape[0] - 1 + dx, dy:shape[1] - 1 + dy, dz:shape[2] - 1 + dz]
        mask = np.zeros(shape, dtype=bool)
        mask[1:, 1:, 1:] = cells  # scikit-image masks a cell by its upper corner
        if not cells.any():
            return empty
        try:
            verts, faces, _, _ = marching_cubes(volume, level, spacing=(res, res, res), mask=mask, allow_degenerate=False)
        except RuntimeError:  # no crossing of the level in the masked cells
            return empty
        x = lo + verts.astype(np.float64)
        for _ in range(NEWTON_STEPS):
            p = gp.predict(x, variance=False, gradients=True)
            g = p["mean_grad"]
            g2 = np.einsum("ij,ij->i", g, g)
            x = x - (np.where(g2 > 1e-12, (p["mean"] - level) / np.maximum(g2, 1e-12), 0.0))[:, None] * g
        p = gp.predict(x, variance=False, gradients=True)
        g = p["mean_grad"]
        length = np.linalg.norm(g, axis=1)
        normals = sign * g / np.maximum(length, 1e-12)[:, None]
        keep = np.all((x >= lo) & (x <= hi), axis=1) & (p["mean"] >= band[0]) & (p["mean"] <= band[1])
        keep &= (length > 1e-6) & (tree.query(x)[0] <= near)
        keep[keep] = self._felt(x[keep], normals[keep], tree)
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

    @staticmethod
    def _fill_spread(x: np.ndarray, normals: np.ndarray, offset_mm: float, res: float, project):
        """Add points where moving by offset_mm spreads the surface more than at the typical point:
        candidates on a finer tangent lattice there, projected, kept where their moved position is
        farther than the typical moved spacing from every moved point (and from each other)."""
        from scipy.spatial import cKDTree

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

    def _felt(self, points: np.ndarray, normals: np.ndarray, tree) -> np.ndarray:
        """Mask of the surface points whose normal (toward the material) agrees with the force
        normals (away from it) measured at their nearest contacts; True where those are unknown."""
        if not len(points):
            return np.zeros(0, dtype=bool)
        k = min(NORMAL_NEIGHBOURS, len(self.contacts))
        idx = tree.query(points, k=k)[1].reshape(len(points), k)
        felt = self.normals[idx].sum(axis=1)
        length = np.linalg.norm(felt, axis=1)
        known = length > 0.5 * k  # most neighbours carry a measured normal and they roughly agree
        cos = -np.einsum("ij,ij->i", normals, felt) / np.maximum(length, 1e-12)
        return ~known | (cos >= np.cos(np.radians(NORMAL_TOLERANCE_DEG)))


def _grid(lo, hi, step: float) -> np.ndarray:
    axes = [np.arange(a, b + step / 2, step) for a, b in zip(np.asarray(lo, float), np.asarray(hi, float), strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _spread(x: np.ndarray, normals: np.ndarray, offset_mm: float, res: float) -> tuple[np.ndarray, np.ndarray]:
    """How much moving the points by offset_mm along their normals stretches the distances to their
    neighbours (within 1.5 res): the largest and the smallest ratio per point (their product is
    about the stretch of the area), 1 where it has none."""
    from scipy.spatial import cKDTree

    k = min(7, len(x))
    d, j = cKDTree(x).query(x, k=k, distance_upper_bound=1.5 * res)
    w = x + offset_mm * normals
    most, least = np.full(len(x), -np.inf), np.full(len(x), np.inf)
    for col in range(1, k):
        ok = np.isfinite(d[:, col])
        jj = np.where(ok, j[:, col], 0)
        r = np.linalg.norm(w - w[jj], axis=1) / np.where(ok, d[:, col], 1.0)
        most, least = np.where(ok, np.maximum(most, r), most), np.where(ok, np.minimum(least, r), least)
    alone = ~np.isfinite(most)
    most[alone], least[alone] = 1.0, 1.0
    return most, least


def _tangent_lattice(x: np.ndarray, normals: np.ndarray, stretch: np.ndarray, res: float) -> np.ndarray:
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
        out.append((x[sel, None, :] + a[None, :, None] * t1[:, None, :] + b[None, :, None] * t2[:, None, :]).reshape(-1, 3))
    return np.concatenate(out) if out else np.empty((0, 3))


def _dedup(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    _, idx = np.unique(np.floor(points / voxel).astype(np.int64), axis=0, return_index=True)
    idx = np.sort(idx)
    return points[idx], idx
