"""ER-GPIS (paper §III-A): E-GPIS for exploration uncertainty, R-GPIS for the surface, and the
single-GPIS baseline of Driess et al. used for both. Points are probe-centre positions (mm).

E-GPIS: contacts -> 0, void points -> 1, prior mean 1; its variance σ²_E guides exploration. R-GPIS:
contacts -> 1, auxiliary points drawn uniformly from the explored void volume -> 0, prior mean 0
(the volume: balls of radius AUX_RADIUS_FRACTION × void spacing round the void points, less a shell
of the same thickness round the contacts, so R-GPIS sees the void in between E-GPIS's samples);
S_recon = {x : μ_min <= μ_R(x) <= μ_max} with the 5th/95th percentiles of μ_R over the contacts (eq.
6), normals ∇μ_R / |∇μ_R| (toward the material).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from metrology.config import GpisSection
from metrology.geometry import check_points
from metrology.gpis import extraction
from metrology.gpis.extraction import SurfaceMesh, SurfacePoints
from metrology.gpis.gp import ExactGP, GaussianProcess, return_freed_memory
from metrology.gpis.inducing import InducingGP
from metrology.gpis.kernels import make_kernel
from metrology.gpis.uncertainty import RHO_CAP, ContactScatter, PosteriorErrors

HESSIAN_STEP_MM = 0.01  # central differences of the exact gradient give the surface's Hessian
DEDUP_FRACTION = (
    0.25  # contacts closer than this times the void spacing to a kept one are duplicates
)
AUX_RADIUS_FRACTION = 1.0  # auxiliary points lie within this times the void spacing of a void point
FILTER_NORMAL_DEG = (
    30.0  # the point filter keeps a contact whose force normal disagrees with the model by more
)


@dataclass(frozen=True)
class ProbeQuery:
    """What the planner needs at one probe position."""

    exploration_var: float  # σ²_E(x)
    exploration_var_grad: np.ndarray  # ∇σ²_E (3,)
    occupancy: float  # μ_R(x) (or the single GPIS mean)
    occupancy_grad: np.ndarray  # ∇μ_R (3,)
    toward_surface: (
        np.ndarray
    )  # unit direction of increasing occupancy: the recontact direction (eq. 13)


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
            counts = counts + (cdist(x, points[self._indexed :], "sqeuclidean") <= r * r).sum(1)
        return counts


def make_gp(cfg: GpisSection, prior_mean: float, spacing_mm: float) -> GaussianProcess:
    """The GP a [gpis] section asks for, with its kernel and noise: `solver` exact, inducing (its
    points spacing_mm apart), or auto (exact to begin with; see `ERGPIS.scale_up`)."""
    kernel = make_kernel(cfg.kernel, cfg.length_scale_mm, cfg.signal_variance)
    if cfg.solver == "inducing":
        return InducingGP(kernel, cfg.noise_std, prior_mean, cfg.device, spacing_mm)
    return ExactGP(kernel, cfg.noise_std, prior_mean=prior_mean, device=cfg.device)


class ParkedGP:
    """A GP's training set without its posterior: what the E-GPIS keeps once the exploration is
    over (`ERGPIS.park_exploration`), and both GPs once the part is measured (`ERGPIS.park`), for
    the checkpoint and the stats."""

    def __init__(self, gp: GaussianProcess):
        self.kernel, self.prior_mean, self.noise_var = gp.kernel, gp.prior_mean, gp.noise_var
        self.device = gp.device
        self.X, self.y = gp.X, gp.y
        self.n = len(self.X)
        self.m = gp.m if isinstance(gp, InducingGP) else 0  # its inducing points, 0 when exact


class ERGPIS:
    """The two GPs over one set of contacts and void points; model = 'er' or 'single'."""

    def __init__(self, cfg: GpisSection, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        er = cfg.model == "er"  # then E-GPIS only explores; else it is the surface GP as well
        self.egpis: GaussianProcess | ParkedGP = make_gp(
            cfg, 1.0, cfg.exploration_spacing_mm if er else cfg.inducing_spacing_mm
        )
        self.rgpis: GaussianProcess | ParkedGP | None = (
            make_gp(cfg, 0.0, cfg.inducing_spacing_mm) if er else None
        )
        self.contacts = np.empty((0, 3))
        self.normals = np.empty(
            (0, 3)
        )  # unit force directions at the contacts (away from the part); 0 = unknown
        self.touched = np.empty(0, dtype=bool)  # which contacts are discrete touches
        self.void = np.empty((0, 3))
        self._contact_voxels = VoxelSet(cfg.void_spacing_mm * DEDUP_FRACTION)
        self._void_voxels = VoxelSet(cfg.void_spacing_mm)
        self._void_index, self._contact_index = (
            GrowingIndex(),
            GrowingIndex(),
        )  # for the auxiliary draw
        self.updates = 0
        self.scaled_up: list[str] = []  # what scale_up did, for the run log

    @property
    def device(self):
        return self.egpis.device

    def park_exploration(self) -> None:
        """In the er model, once the exploration is over: the E-GPIS's posterior dropped (nothing
        after the exploration asks σ²_E, and its factors are a tenth to a third of a large part's
        memory), its training set kept; whatever asks it again rebuilds it first."""
        if self.rgpis is not None:
            self._park("egpis")

    def park(self) -> None:
        """Once the part is measured: both GPs' posteriors dropped (the run's files are written
        from its results, not from the GPs), their training sets kept for the checkpoint and the
        stats; whatever asks either again rebuilds it first."""
        self._park("egpis")
        if self.rgpis is not None:
            self._park("rgpis")

    def _park(self, name: str) -> None:
        gp = getattr(self, name)
        if not isinstance(gp, ParkedGP):
            setattr(self, name, ParkedGP(gp))
            del gp  # the last reference to the posterior, before its memory is trimmed
            return_freed_memory()

    def _active(self, name: str) -> GaussianProcess:
        """The GP 'egpis' or 'rgpis', rebuilt from its training set first if it was parked (on
        inducing points where it had been: the same ones, picked in the data's order)."""
        gp = getattr(self, name)
        if isinstance(gp, ParkedGP):
            parked = gp
            gp = (
                self._on_inducing(name)
                if parked.m
                else make_gp(self.cfg, parked.prior_mean, self._spacing(name))
            )
            gp.add(parked.X, parked.y)
            setattr(self, name, gp)
        return gp

    def _explorer(self) -> GaussianProcess:
        """The E-GPIS, rebuilt first if it was parked."""
        return self._active("egpis")

    # --- training ---------------------------------------------------------------------

    def update(
        self, contacts, void, normals=None, next_query=None, touched: bool = False
    ) -> tuple[int, int]:
        """One ER-GPIS update with new contact (m, 3) and void (k, 3) probe-centre points.

        normals (m, 3), optional: the unit force directions measured at the contacts; with them
        S_recon keeps only points whose normal agrees with what the probe felt there.
        touched: the contacts are discrete touches (a touch step's, each a dwell's mean, pressed
        straight on): all kept (no point filter), and their own force direction is their normal
        as evidence (`contact_residuals`), where the surface between sparse touches says little.
        next_query (3,), optional: the probe position the planner will `query` next; its solves
        ride on the update's, so that query costs almost nothing.
        Returns how many contacts and void points were kept after voxel de-duplication.
        """
        contacts = check_points(np.reshape(contacts, (-1, 3)), name="contacts")
        void = check_points(np.reshape(void, (-1, 3)), name="void")
        normals = (
            np.zeros_like(contacts)
            if normals is None
            else check_points(np.reshape(normals, (-1, 3)), name="normals")
        )
        if normals.shape != contacts.shape:
            raise ValueError(f"normals {normals.shape} and contacts {contacts.shape} differ")
        novel = self._contact_voxels.novel(contacts)
        contacts, normals = contacts[novel], normals[novel]
        void = void[self._void_voxels.novel(void)]
        if self.cfg.point_filter and len(contacts) and self.egpis.n and not touched:
            informative = self._informative(contacts, normals)
            contacts, normals = contacts[informative], normals[informative]
        ahead = (
            None if next_query is None else np.asarray(next_query, dtype=np.float64).reshape(1, 3)
        )
        self._explorer().add(
            np.r_[contacts, void], np.r_[np.zeros(len(contacts)), np.ones(len(void))], ahead
        )
        self.contacts = np.r_[self.contacts, contacts]
        self.normals = np.r_[self.normals, normals]
        self.touched = np.r_[self.touched, np.full(len(contacts), touched)]
        self.void = np.r_[self.void, void]
        if self.rgpis is not None and len(contacts):
            aux = self._auxiliary(int(round(self.cfg.aux_per_contact * len(contacts))))
            self._active("rgpis").add(
                np.r_[contacts, aux], np.r_[np.ones(len(contacts)), np.zeros(len(aux))], ahead
            )
        if self.cfg.max_points is not None:
            self._bound(self._explorer())
            if self.rgpis is not None:
                self._bound(self._active("rgpis"))
        self.scale_up()
        self.updates += 1
        return len(contacts), len(void)

    def scale_up(self) -> None:
        """With solver = 'auto': an exact GP whose training set has grown past
        `exact_max_points` is rebuilt on inducing points (once; the exact one is dropped). Below
        that the exact GP's query and update cost milliseconds and the run is the exact run."""
        if self.cfg.solver != "auto":
            return
        for name in ("egpis", "rgpis"):
            gp = getattr(self, name)
            if isinstance(gp, ExactGP) and gp.n > self.cfg.exact_max_points:
                started = time.perf_counter()
                scaled, n = self._on_inducing(name), gp.n
                scaled.add(gp.X, gp.y)
                setattr(self, name, scaled)
                del gp  # the exact factor: its memory goes back
                return_freed_memory()
                self.scaled_up.append(
                    f"{'E' if name == 'egpis' else 'R'}-GPIS past {self.cfg.exact_max_points:,} "
                    f"points ({n:,}): on {scaled.m:,} inducing points from here "
                    f"({time.perf_counter() - started:.1f} s)"
                )

    def _on_inducing(self, name: str) -> InducingGP:
        """An empty inducing-point GP for 'egpis' or 'rgpis', with that GP's kernel, noise and prior
        mean, at its spacing."""
        gp = getattr(self, name)
        return InducingGP(
            gp.kernel, gp.noise_var**0.5, gp.prior_mean, str(gp.device), self._spacing(name)
        )

    def _spacing(self, name: str) -> float:
        """The inducing-point spacing of 'egpis' (the exploration's, in the er model) or
        'rgpis'."""
        er = self.rgpis is not None
        return (
            self.cfg.exploration_spacing_mm
            if name == "egpis" and er
            else self.cfg.inducing_spacing_mm
        )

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
        """The GP point filter (Bimanual Compliant Tactile Exploration, shared/seeds/001): keep a
        contact the model is still unsure about, or one
        whose measured force normal disagrees with the surface the model predicts there by more
        than FILTER_NORMAL_DEG."""
        var = self._explorer().predict(contacts)["var"]
        keep = var > 0.01 * self.cfg.signal_variance
        known = np.linalg.norm(normals, axis=1) > 0
        if np.any(~keep & known):
            gp, sign = self._surface_gp()
            check = np.flatnonzero(~keep & known)
            g = gp.predict(contacts[check], variance=False, gradients=True)["mean_grad"]
            toward = sign * g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
            cos = -np.einsum(
                "ij,ij->i", toward, normals[check]
            )  # force normals point away from the part
            keep[check] = cos < np.cos(np.radians(FILTER_NORMAL_DEG))
        return keep

    def _bound(self, gp: GaussianProcess) -> None:
        """Over max_points: drop the points whose leave-one-out variance is smallest (most
        redundant)."""
        assert self.cfg.max_points is not None
        excess = gp.n - self.cfg.max_points
        if excess <= 0:
            return
        var = gp.predict(gp.X)["var"]
        gp.remove(np.argsort(var)[:excess])

    # --- checkpoint -------------------------------------------------------------------

    def state(self) -> dict[str, np.ndarray]:
        """Everything needed to rebuild the model exactly (training sets, not factors)."""
        out = {
            "contacts": self.contacts,
            "normals": self.normals,
            "touched": self.touched,
            "void": self.void,
            "e_X": self.egpis.X,
            "e_y": self.egpis.y,
            "updates": np.array(self.updates),
        }
        if self.rgpis is not None:
            out |= {"r_X": self.rgpis.X, "r_y": self.rgpis.y}
        return out

    @classmethod
    def from_state(
        cls, cfg: GpisSection, rng: np.random.Generator, state: dict[str, np.ndarray]
    ) -> ERGPIS:
        """The model a `state()` describes: the same training sets (refactorised), the same
        de-duplication voxels, the update count."""
        model = cls(cfg, rng)
        model.contacts, model.void = np.asarray(state["contacts"]), np.asarray(state["void"])
        model.normals = (
            np.asarray(state["normals"]) if "normals" in state else np.zeros_like(model.contacts)
        )
        model.touched = (
            np.asarray(state["touched"], dtype=bool)
            if "touched" in state
            else np.zeros(len(model.contacts), dtype=bool)
        )
        model._contact_voxels.novel(model.contacts)
        model._void_voxels.novel(model.void)
        for name, key in (("egpis", "e"), ("rgpis", "r")):
            if getattr(model, name) is None or f"{key}_X" not in state:
                continue
            X, y = np.asarray(state[f"{key}_X"]), np.asarray(state[f"{key}_y"])
            if cfg.solver == "auto" and len(X) > cfg.exact_max_points:
                # straight onto inducing points, as the run had scaled up: the same inducing
                # points (picked in the data's order), and no exact factor of every point first
                # (9.6 GB for the large dome's E-GPIS)
                setattr(model, name, model._on_inducing(name))
            getattr(model, name).add(X, y)
        model.scale_up()
        model.updates = int(state["updates"])
        return model

    # --- queries ----------------------------------------------------------------------

    def _surface_gp(self) -> tuple[GaussianProcess, float]:
        """The GP whose mean defines the surface, and the sign making its gradient point to the
        material."""
        return (self._active("rgpis"), 1.0) if self.rgpis is not None else (self._explorer(), -1.0)

    def query(self, x) -> ProbeQuery:
        """What the planner needs at the probe-centre position x (3,) mm (see ProbeQuery)."""
        x = np.asarray(x, dtype=np.float64).reshape(1, 3)
        e = self._explorer().predict(x, gradients=True)
        gp, sign = self._surface_gp()
        r = gp.predict(x, variance=False, gradients=True) if gp is not self.egpis else e
        grad = r["mean_grad"][0]
        norm = float(np.linalg.norm(grad))
        return ProbeQuery(
            float(e["var"][0]),
            e["var_grad"][0],
            float(r["mean"][0]),
            grad,
            sign * grad / norm if norm > 0 else np.zeros(3),
        )

    def surface_field(
        self, points, hessian: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The surface GP's mean (n,) at points (n, 3) mm, its gradient (n, 3) and, asked, its
        Hessian (n, 3, 3): central differences of the exact gradient, HESSIAN_STEP_MM either side
        (an error of (h/ℓ)² of the curvature: 1e-6 at ℓ = 10 mm). The geodesic flows' field
        (`geometry.geodesics`)."""
        gp, _ = self._surface_gp()
        x = check_points(points)
        if not hessian:
            p = gp.predict(x, variance=False, gradients=True)
            return p["mean"], p["mean_grad"], None
        h = HESSIAN_STEP_MM
        offsets = np.concatenate([np.zeros((1, 3)), h * np.eye(3), -h * np.eye(3)])  # (7, 3)
        p = gp.predict(
            (x[:, None, :] + offsets[None]).reshape(-1, 3), variance=False, gradients=True
        )
        g = p["mean_grad"].reshape(len(x), 7, 3)
        hess = (g[:, 1:4] - g[:, 4:7]) / (2 * h)  # row a: ∂∇f/∂x_a
        return p["mean"].reshape(len(x), 7)[:, 0], g[:, 0], 0.5 * (hess + hess.transpose(0, 2, 1))

    def surface_sigma_mm(self, points) -> np.ndarray:
        """Posterior standard deviation of the surface position along its normal: σ_μ / |∇μ| (mm).

        The variance and the mean's gradient are asked apart: together they would bring the
        variance's gradient too, a second solve of the factor for every point."""
        gp, _ = self._surface_gp()
        x = check_points(points)
        var = gp.predict(x)["var"]
        grad = gp.predict(x, variance=False, gradients=True)["mean_grad"]
        return np.sqrt(var) / np.maximum(np.linalg.norm(grad, axis=1), 1e-12)

    def surface_errors(self, points, scatter: ContactScatter | None = None) -> PosteriorErrors:
        """Samples of the surface's position error at points of S_recon, for the features'
        uncertainty: the joint posterior, inflated by the contacts' autocorrelation
        (`contact_scatter`, computed here unless given)."""
        scatter = scatter if scatter is not None else self.contact_scatter()
        return PosteriorErrors(
            lambda: self._surface_gp()[0], check_points(points), scatter.inflation
        )

    def contact_scatter(self) -> ContactScatter:
        """The contacts' errors along the strokes (runs of consecutive contacts each less than a
        void spacing from the last), from the semi-variogram of d = (μ - level)/|∇μ| at lags k = 1,
        2, 3: γ(k) = σw² + σc² (1 - ρᵏ) for white noise σw plus AR(1) noise σc, ρ, so ρ = (γ3 -
        γ2)/(γ2 - γ1). Differences of d leave out what varies slowly along a stroke (where the
        reconstruction itself is off), which a plain correlation of d would count as correlated
        noise.

        The GP takes the contacts' errors as independent; a robot arm's position noise is not (the
        simulated arm's is AR(1)). On the simulated cell this recovers the cell's own noise
        parameters (docs/decisions.md)."""
        c = self.contacts
        if len(c) < 4:
            return ContactScatter(0.0, 0.0, 0.0, 0)
        gp, _ = self._surface_gp()
        p = gp.predict(c, variance=False, gradients=True)
        d = (p["mean"] - float(np.median(p["mean"]))) / np.maximum(
            np.linalg.norm(p["mean_grad"], axis=1), 1e-12
        )
        step = np.linalg.norm(np.diff(c, axis=0), axis=1) < self.cfg.void_spacing_mm
        run = step[:-2] & step[1:-1] & step[2:]  # contacts i .. i+3 on one stroke
        n = int(run.sum())
        if n < 10:
            return ContactScatter(0.0, float(np.std(d)), 0.0, n)
        g1, g2, g3 = (
            float(np.mean((d[k : len(d) - 3 + k] - d[: len(d) - 3])[run] ** 2)) / 2
            for k in (1, 2, 3)
        )
        rise, then = g2 - g1, g3 - g2
        if rise <= 0 or then <= 0:  # no correlated part to be seen: all white
            return ContactScatter(0.0, float(np.sqrt(g1)), 0.0, n)
        rho = min(then / rise, RHO_CAP)
        correlated = rise / (rho * (1 - rho))
        white = max(g1 - correlated * (1 - rho), 0.0)
        return ContactScatter(float(np.sqrt(correlated)), float(np.sqrt(white)), rho, n)

    def contact_residuals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The contacts as evidence against the reconstruction, in acquisition order: the surface's
        unit normals toward the material at them (n, 3), their signed distances from S_recon's
        level along those normals (n,) mm — positive where a contact lies deeper in the material
        than the reconstructed surface — and where a new stroke starts (n,) bool (a contact a void
        spacing or more from the one before, as `contact_scatter` splits them)."""
        c = self.contacts
        if not len(c):
            return np.empty((0, 3)), np.empty(0), np.empty(0, dtype=bool)
        gp, sign = self._surface_gp()
        p = gp.predict(c, variance=False, gradients=True)
        norm = np.maximum(np.linalg.norm(p["mean_grad"], axis=1), 1e-12)
        normals = sign * p["mean_grad"] / norm[:, None]
        residuals = sign * (p["mean"] - float(np.median(p["mean"]))) / norm
        force = np.linalg.norm(self.normals, axis=1) > 0.5
        touched = self.touched & force  # a touch's own force direction, toward the material
        normals[touched] = -self.normals[touched] / np.linalg.norm(
            self.normals[touched], axis=1, keepdims=True
        )
        new_stroke = np.r_[
            True, np.linalg.norm(np.diff(c, axis=0), axis=1) >= self.cfg.void_spacing_mm
        ]
        return normals, residuals, new_stroke

    def distance_from_surface(self, points) -> np.ndarray:
        """The signed distance (n,) mm of probe-centre points (n, 3) from S_recon's median level
        along its normal, to first order ((μ - level) / |∇μ|; + deeper in the material): the
        contacts' `contact_residuals` at any points."""
        gp, sign = self._surface_gp()
        p = gp.predict(check_points(points), variance=False, gradients=True)
        level = float(np.median(self._contact_levels()))
        return (
            sign * (p["mean"] - level) / np.maximum(np.linalg.norm(p["mean_grad"], axis=1), 1e-12)
        )

    def exploration_variance(self, points) -> np.ndarray:
        """σ²_E (n,) at points (n, 3) mm: the global policy's utility before the penalty."""
        return self._explorer().predict(check_points(points))["var"]

    def _contact_levels(self) -> np.ndarray:
        """The surface GP's mean at every contact."""
        if not len(self.contacts):
            raise ValueError("no contacts yet: the surface band is undefined")
        gp, _ = self._surface_gp()
        return gp.predict(self.contacts, variance=False)["mean"]

    # --- extraction (gpis.extraction) ----------------------------------------------------

    def surface(
        self,
        box_min_mm,
        box_max_mm,
        resolution_mm: float | None = None,
        offset_mm: float = 0.0,
    ) -> SurfacePoints:
        """Points of S_recon inside a box, with normals (see `extraction.surface`)."""
        return extraction.surface(self, box_min_mm, box_max_mm, resolution_mm, offset_mm)

    def mesh(self, box_min_mm, box_max_mm, resolution_mm: float | None = None) -> SurfaceMesh:
        """A triangle mesh of S_recon's median level inside a box (see `extraction.mesh`)."""
        return extraction.mesh(self, box_min_mm, box_max_mm, resolution_mm)
