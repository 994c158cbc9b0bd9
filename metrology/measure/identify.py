"""Which part is this? (seeds 001 and 002): the explored part against a library of nominal meshes.

The evidence is the run's contacts as the F/T sensor located them on the part (`TipSensing`:
the surface point under the tip, the friction where it slid), grouped into strokes: runs of
contacts each within STROKE_GAP_MM of the one before, cut every STROKE_MAX_MM of path.

Each candidate is posed on the points by ICP (seed 001: point-to-plane Gauss–Newton on the
mesh's nearest faces, Geman–McClure weights of scale ROBUST_MM so that points on what the
candidate lacks do not drag it, a degree of freedom the points do not fix — a bore's turn about
its axis — held where it starts), from the best few placements of a coarse search (the points'
centre anywhere on the candidate's plan, turned in SEARCH_TURN_DEG steps, scored on its distance
lattice); later updates go on from the pose found, and search again each time the points have
doubled. A part stands upright on the
cell's table (`[identify] upright`, the default): its pose turns about the vertical only — a
few strokes on a wall fit a tilted cut through a larger pocket nearly as well as the right
part, upright.

Per stroke (seed 002) the features are: its fitting error e (the RMS distance of its points from
the posed candidate, each clipped at CLIP_MM), its mean friction m and the friction's spread
along it s (the roughness proxy). The classifier is sequential Bayesian: uniform prior, and per
stroke a likelihood that multiplies in as the stroke arrives,

    p(e | c) = (1 − ε) HN(e; σ_e) + ε / CLIP_MM   (the right part fits to the noise, a half-normal,
                                             but for a share ε = OUTLIER_STROKES of strokes —
                                             a rim, a corner — that fit it no better than chance)
    p(m | c) = N(m; μ_c, σ_m²)             (a candidate whose friction is known)
    p(s | c) = N(s; s_c, σ_s²)             (when every candidate gives its spread)

(a stroke whose mean friction lies more than FRICTION_OUTLIER from the strokes' median is left
out of the friction features, for every hypothesis alike), and for a candidate whose friction is
not known the strokes' means jointly under a broad prior
on it, μ_c ~ N(UNKNOWN_FRICTION, UNKNOWN_FRICTION_SD²): N(m; μ0 1, σ_m² I + τ² 1 1ᵀ). One more
hypothesis is that the part is none of them: a stroke's fitting error uniform on [0, CLIP_MM],
its friction unknown; it wins where no candidate fits (a part not in the library, or a pose not
yet found), and the run then identifies nothing. The posterior is recomputed from all strokes
at every update with the poses as refined then (a pose that improves changes the fitting errors
of the strokes before it); strokes are taken as independent, which they are not quite (one pose
for all), so the posterior is sharper than the evidence: the report says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy import ndimage
from scipy.spatial.transform import Rotation

from metrology.config import IdentifySection, Job, LibraryPart, load_library
from metrology.config.schema import MESH_SUFFIXES
from metrology.errors import JobError, MetrologyError, NotMeasurable
from metrology.geometry import ClosestPoints
from metrology.measure.bestfit import BestFit, Registration
from metrology.measure.reference import checked_mesh_file
from metrology.parts import PARTS

DOF = ("x", "y", "z", "rx", "ry", "rz")
STROKE_GAP_MM = 3.0  # consecutive contacts farther apart than this start a new stroke
STROKE_MAX_MM = 10.0  # and a stroke ends after this much path
STROKE_MIN_POINTS = 5  # a stroke with fewer located contacts is left out
STROKE_MIN_SLIDING = 5  # a stroke's friction features need this many sliding contacts
POINTS_PER_STROKE = 12  # a stroke's fitting error from at most this many of its points, evenly
POSE_POINTS = 600  # the pose is fitted to at most this many points, evenly over all
SEARCH_POINTS, SEARCH_ITERATIONS = 200, 12  # each start tried on this few, the best refined
SEARCH_TURN_DEG = 15.0  # the coarse search's turns about z
SEARCH_STEP_MM = 4.0  # and its moves over the candidate's plan
SEARCH_KEEP = 4  # its best placements refined by ICP
COARSE_POINTS = 100  # the points it scores
GRID_MM = 2.0  # the distance lattice the coarse search interpolates
ICP_ITERATIONS = 30
ICP_CONVERGED = 1e-6  # a step below this (mm, rad) ends the iterations
ROBUST_MM = 1.0  # the Geman–McClure scale of the ICP's weights
DAMPING = 1e-3  # of the Gauss–Newton matrix's mean diagonal
WEAK = 1e-3  # a degree of freedom whose diagonal is below this times the mean is held
CLIP_MM = 3.0  # a point's distance counts at most this much in its stroke's fitting error
OUTLIER_STROKES = 0.1  # the share of strokes on the right part that may not fit it
FRICTION_OUTLIER = 0.25  # a stroke's mean friction this far from the strokes' median is left out
FRICTION_OUTLIER_SDS = 5.0  # or this many of [identify] friction_sd, where that is more
DECIDED = 0.5  # a candidate is identified only with more of the posterior than this
UNKNOWN_FRICTION, UNKNOWN_FRICTION_SD = 0.35, 0.25  # the prior on a candidate's unknown friction
SPREAD_SD = 0.02  # a stroke's friction spread about its candidate's
COMPARISON_POINTS = 4000  # the identified nominal's best fit uses at most this many, evenly
COMPARISON_WEAK = 0.05  # a freedom the surface fixes this weakly (`Registration.weakest`) is held
COMPARISON_LOCKS = 3  # at most this many held so, one per failed fit
LIBRARY_INDEX = "library.toml"
BENCHMARK_PARTS = tuple(f"obj{i}" for i in range(1, 9))  # the paper's eight (Table I)


@dataclass(frozen=True)
class Candidate:
    """One part the explored one may be: its nominal mesh (mm, its own frame) and what is known
    of its surface."""

    name: str
    mesh: trimesh.Trimesh
    friction: float | None = None
    friction_sd: float | None = None
    source: str = ""  # where it came from: a file, or a generator with its scale


@dataclass(frozen=True)
class Strokes:
    """The located contacts grouped into strokes, in the order made."""

    points: list[np.ndarray]  # per stroke (n_s, 3) mm: the located contacts on the part
    friction: list[np.ndarray]  # per stroke: its sliding contacts' friction (finite values)

    def __len__(self) -> int:
        return len(self.points)


def stroke_rows(
    points, located, gap_mm: float = STROKE_GAP_MM, length_mm: float = STROKE_MAX_MM
) -> list[np.ndarray]:
    """The located contacts (points (n, 3) mm, located (n,)) as strokes, each its row indices:
    runs of contacts each within gap_mm of the one before, cut every length_mm of path (the
    explorer slides on without lifting: a stroke is a stretch of its path), of at least
    STROKE_MIN_POINTS contacts."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    rows = np.flatnonzero(np.asarray(located, dtype=bool) & np.isfinite(p).all(axis=1))
    if not len(rows):
        return []
    step = np.linalg.norm(np.diff(p[rows], axis=0), axis=1)
    out = []
    for run in np.split(np.arange(len(rows)), np.flatnonzero(step > gap_mm) + 1):
        along = np.r_[0.0, np.cumsum(step[run[:-1]])]
        piece = np.floor(along / length_mm).astype(int)
        out += [rows[run[piece == k]] for k in np.unique(piece)]
    return [r for r in out if len(r) >= STROKE_MIN_POINTS]


def contact_strokes(
    points, located, friction, gap_mm: float = STROKE_GAP_MM, length_mm: float = STROKE_MAX_MM
) -> Strokes:
    """The located contacts' strokes (`stroke_rows`), each its points and its sliding contacts'
    friction (friction (n,) NaN where not sliding)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    mu = np.asarray(friction, dtype=np.float64)
    groups = stroke_rows(p, located, gap_mm, length_mm)
    return Strokes([p[g] for g in groups], [mu[g][np.isfinite(mu[g])] for g in groups])


@dataclass(frozen=True)
class CandidateFit:
    """One candidate after an update: its posterior, its evidence and its pose."""

    name: str
    posterior: float
    log_likelihood: float
    fit_rms_mm: float  # the RMS distance of the points used from the posed candidate (clipped)
    to_nominal: np.ndarray  # (4, 4) cell → candidate's frame
    friction: float | None
    unfixed: tuple[str, ...] = ()  # the pose's degrees of freedom the points do not fix

    @property
    def pose_mm_deg(self) -> list[float]:
        """Where the candidate stands in the cell: [x, y, z, rx, ry, rz] (mm, deg; turned about
        the fixed x, y, z in that order, then moved), as `[part] pose_mm_deg` gives it."""
        placed = np.linalg.inv(self.to_nominal)
        angles = Rotation.from_matrix(placed[:3, :3]).as_euler("xyz", degrees=True)
        return [*np.round(placed[:3, 3], 3).tolist(), *np.round(angles, 3).tolist()]


@dataclass(frozen=True)
class Identification:
    """The classifier's state after an update: every candidate, most probable first, and the
    posterior that the part is none of them."""

    updates: int
    strokes: int
    candidates: list[CandidateFit]
    features: list[str]  # which per-stroke features the likelihood used
    none_posterior: float = 0.0

    @property
    def best(self) -> CandidateFit:
        return self.candidates[0]

    @property
    def identified(self) -> CandidateFit | None:
        """The most probable candidate where it holds more than half the posterior (and more than
        "none of them"); None otherwise: none of them, or undecided."""
        best = self.best
        return best if best.posterior > max(self.none_posterior, DECIDED) else None

    @property
    def runner_up(self) -> CandidateFit | None:
        return self.candidates[1] if len(self.candidates) > 1 else None

    def to_dict(self, history: list[dict[str, Any]] | None = None) -> dict[str, Any]:
        """results.json's `identification`."""
        best, second = self.best, self.runner_up
        return {
            "identified": best.name if self.identified is not None else None,
            "best": best.name,
            "posterior": round(best.posterior, 6),
            "none_of_them_posterior": round(self.none_posterior, 6),
            "runner_up": second.name if second else None,
            "runner_up_posterior": round(second.posterior, 6) if second else None,
            "pose_mm_deg": best.pose_mm_deg,
            "pose_unfixed": list(best.unfixed),
            "fit_rms_mm": round(best.fit_rms_mm, 4),
            "updates": self.updates,
            "strokes": self.strokes,
            "features": list(self.features),
            "candidates": [
                {
                    "name": c.name,
                    "posterior": round(c.posterior, 6),
                    "log_likelihood": round(c.log_likelihood, 3),
                    "fit_rms_mm": round(c.fit_rms_mm, 4),
                    "friction": c.friction,
                    "pose_mm_deg": c.pose_mm_deg,
                    "pose_unfixed": list(c.unfixed),
                }
                for c in self.candidates
            ],
            "history": list(history or []),
        }


def fit_pose(
    surface: ClosestPoints,
    points: np.ndarray,
    start: np.ndarray,
    upright: bool = True,
    iterations: int = ICP_ITERATIONS,
) -> tuple[np.ndarray, float, tuple[str, ...]]:
    """The robust point-to-plane ICP of points (n, 3) to a mesh from the transform `start`
    (cell → mesh): the transform, its mean Geman–McClure cost (mm², ≤ ROBUST_MM²) and the degrees
    of freedom the points do not fix (x, y, z, rx, ry, rz; held where they started). upright:
    turns about the vertical only (the start's tilt held). A degree of freedom the points hold
    WEAK times less than the mean is not moved (a bore's points along its axis)."""
    free = [0, 1, 2, 5] if upright else list(range(6))
    transform = start.copy()
    c2 = ROBUST_MM**2
    cost = np.inf
    held = free
    for _ in range(iterations):
        q = points @ transform[:3, :3].T + transform[:3, 3]
        normals, offsets, _ = surface.nearest_planes(q)
        r = np.einsum("ij,ij->i", normals, q) - offsets
        cost = float(np.mean(c2 * r**2 / (c2 + r**2)))
        w = (c2 / (c2 + r**2)) ** 2
        centre = q.mean(axis=0)
        jac = np.c_[normals, np.cross(q - centre, normals)]
        diagonal = np.einsum("ij,i,ij->j", jac, w, jac)
        held = [i for i in free if diagonal[i] > WEAK * diagonal[free].mean()]
        jac = jac[:, held]
        a = jac.T @ (w[:, None] * jac)
        a += DAMPING * np.trace(a) / len(held) * np.eye(len(held))
        step = np.zeros(6)
        step[held] = np.linalg.solve(a, -jac.T @ (w * r))
        move = np.eye(4)
        move[:3, :3] = Rotation.from_rotvec(step[3:]).as_matrix()
        move[:3, 3] = centre + step[:3] - move[:3, :3] @ centre
        transform = move @ transform
        if float(np.abs(step).max()) < ICP_CONVERGED:
            break
    return transform, cost, tuple(DOF[i] for i in free if i not in held)


class DistanceGrid:
    """A mesh's unsigned distance (clipped at CLIP_MM) on a GRID_MM lattice over its bounds, for
    the coarse search of a pose: every upright placement of the points' centre on a SEARCH_STEP_MM
    grid over the mesh's plan, turned in SEARCH_TURN_DEG steps, scored by the mean Geman–McClure
    cost of the points' interpolated distances; the SEARCH_KEEP best are the ICP's starts."""

    def __init__(self, mesh: trimesh.Trimesh, surface: ClosestPoints):
        lo, hi = mesh.bounds
        self.origin = lo - CLIP_MM
        axes = [
            np.arange(a, b + CLIP_MM + GRID_MM, GRID_MM)
            for a, b in zip(self.origin, hi, strict=True)
        ]
        lattice = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        self.values = np.minimum(surface.distances(lattice.reshape(-1, 3)), CLIP_MM).reshape(
            lattice.shape[:3]
        )
        self.plan = (lo[:2], hi[:2])

    def distances(self, points: np.ndarray) -> np.ndarray:
        """The clipped distances of points (..., 3), trilinear; CLIP_MM outside the lattice."""
        index = (points - self.origin) / GRID_MM
        flat = index.reshape(-1, 3).T
        d = ndimage.map_coordinates(self.values, flat, order=1, mode="constant", cval=CLIP_MM)
        return d.reshape(points.shape[:-1])

    def search(self, points: np.ndarray) -> list[np.ndarray]:
        """The SEARCH_KEEP best upright placements (cell → mesh transforms) of the points."""
        centre = points.mean(axis=0)
        p = points - centre
        xs, ys = (
            np.arange(a, b + SEARCH_STEP_MM, SEARCH_STEP_MM)
            for a, b in zip(*self.plan, strict=True)
        )
        moves = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
        moves = np.c_[moves, np.full(len(moves), centre[2])]
        c2 = ROBUST_MM**2
        scored = []
        for angle in np.arange(0.0, 360.0, SEARCH_TURN_DEG):
            turn = Rotation.from_euler("z", angle, degrees=True).as_matrix()
            q = (p @ turn.T)[None, :, :] + moves[:, None, :]  # (moves, points, 3)
            d = self.distances(q)
            cost = np.mean(c2 * d**2 / (c2 + d**2), axis=1)
            for i in np.argsort(cost)[:SEARCH_KEEP]:
                scored.append((float(cost[i]), turn, moves[i]))
        scored.sort(key=lambda t: t[0])
        out = []
        for _, turn, move in scored[:SEARCH_KEEP]:
            transform = np.eye(4)
            transform[:3, :3] = turn
            transform[:3, 3] = move - turn @ centre
            out.append(transform)
        return out


def _even(n: int, most: int) -> np.ndarray:
    """At most `most` indices spread evenly over range(n)."""
    return np.unique(np.linspace(0, n - 1, min(n, most)).round().astype(int)) if n else np.arange(0)


class Identifier:
    """The sequential classifier over a library: `update` with the run's strokes so far."""

    def __init__(self, candidates: list[Candidate], cfg: IdentifySection):
        if len(candidates) < 2:
            raise MetrologyError(
                f"identify: {len(candidates)} candidate part(s): identification needs two or more "
                "(give [identify] library, or keep benchmark_parts = true)"
            )
        self.candidates = candidates
        self.cfg = cfg
        # candidates sharing one mesh object (one geometry, several frictions) share its pose
        self._surfaces: dict[int, ClosestPoints] = {}
        self._poses: dict[int, np.ndarray] = {}
        self._searched_at = 0  # how many pose points the last full search of the starts had
        self._grids: dict[int, DistanceGrid] = {}  # each geometry's, built at its first search
        for c in candidates:
            if id(c.mesh) not in self._surfaces:
                self._surfaces[id(c.mesh)] = ClosestPoints(c.mesh)

    def _pose(
        self, mesh: trimesh.Trimesh, points: np.ndarray, search: bool
    ) -> tuple[np.ndarray, tuple[str, ...]]:
        """The candidate's pose on the points: refined from the last, and with `search` from the
        best placements of the coarse search as well (the best of all kept)."""
        surface = self._surfaces[id(mesh)]
        known = self._poses.get(id(mesh))
        starts = [] if known is None else [known]
        if search or known is None:
            starts += self._grid(mesh).search(points[_even(len(points), COARSE_POINTS)])
        if len(starts) > 1:
            few = points[_even(len(points), SEARCH_POINTS)]
            tried = [
                fit_pose(surface, few, start, self.cfg.upright, SEARCH_ITERATIONS)
                for start in starts
            ]
            starts = [min(tried, key=lambda f: f[1])[0]]
        transform, _, unfixed = fit_pose(surface, points, starts[0], self.cfg.upright)
        self._poses[id(mesh)] = transform
        return transform, unfixed

    def _grid(self, mesh: trimesh.Trimesh) -> DistanceGrid:
        grid = self._grids.get(id(mesh))
        if grid is None:
            grid = self._grids[id(mesh)] = DistanceGrid(mesh, self._surfaces[id(mesh)])
        return grid

    def update(self, strokes: Strokes, updates: int) -> Identification | None:
        """The posterior over the candidates from all the strokes so far (None before there are
        any)."""
        if not len(strokes):
            return None
        pose_points = np.concatenate(strokes.points)
        # every start again while the points have doubled since the last search (the first
        # strokes may fit a wrong placement as well as the right one)
        search = len(pose_points) >= 2 * self._searched_at
        if search:
            self._searched_at = len(pose_points)
        pose_points = pose_points[_even(len(pose_points), POSE_POINTS)]
        picks = [s[_even(len(s), POINTS_PER_STROKE)] for s in strokes.points]
        sample = np.concatenate(picks)
        owner = np.repeat(np.arange(len(picks)), [len(p) for p in picks])
        counts = np.bincount(owner, minlength=len(picks))
        means = np.array(
            [f.mean() if len(f) >= STROKE_MIN_SLIDING else np.nan for f in strokes.friction]
        )
        spreads = np.array(
            [f.std(ddof=1) if len(f) >= STROKE_MIN_SLIDING else np.nan for f in strokes.friction]
        )
        slid = np.isfinite(means)
        # a stroke whose mean friction lies far from the run's own (a stroke over an edge or a
        # corner, where the tip meets two faces) says nothing of the part's friction: left out of
        # the friction features for every hypothesis alike (measured: one stroke at 0.93 on a μ 0.2
        # part outweighed eleven at 0.16-0.35 and read it as its μ 0.5 twin)
        if slid.any():
            wide = max(FRICTION_OUTLIER, FRICTION_OUTLIER_SDS * self.cfg.friction_sd)
            slid &= np.abs(means - np.nanmedian(means)) <= wide
        use_spread = all(c.friction_sd is not None for c in self.candidates) and slid.any()
        features = ["fitting error"] + (["mean friction"] if slid.any() else [])
        features += ["friction spread"] if use_spread else []
        fitted: dict[int, tuple[np.ndarray, float, float, tuple[str, ...]]] = {}
        for c in self.candidates:
            if id(c.mesh) in fitted:
                continue
            transform, unfixed = self._pose(c.mesh, pose_points, search)
            q = sample @ transform[:3, :3].T + transform[:3, 3]
            d = np.minimum(self._surfaces[id(c.mesh)].distances(q), CLIP_MM)
            e2 = np.bincount(owner, d**2, minlength=len(picks)) / counts  # per stroke, mm²
            sd = self.cfg.fit_sd_mm
            # a stroke on the right part fits to the noise, or, OUTLIER_STROKES of them, not at
            # all (a corner, a rim, where the tip touched two faces): a robust mixture
            fits = np.sqrt(2 / np.pi) / sd * np.exp(-e2 / (2 * sd**2))
            log_fit = float(
                np.sum(np.log((1 - OUTLIER_STROKES) * fits + OUTLIER_STROKES / CLIP_MM))
            )
            fitted[id(c.mesh)] = (transform, log_fit, float(np.sqrt(np.mean(d**2))), unfixed)
        logs = []
        for c in self.candidates:
            log = fitted[id(c.mesh)][1] + self._friction_log(c, means[slid])
            if use_spread:
                assert c.friction_sd is not None
                s = spreads[slid & np.isfinite(spreads)]
                log += float(np.sum(_normal_log(s, c.friction_sd, SPREAD_SD)))
            logs.append(log)
        # none of them: a stroke's fitting error uniform on [0, CLIP_MM], its friction unknown
        # (and its spread uniform on [0, 1]: a log density of 0)
        none_log = -len(picks) * np.log(CLIP_MM) + self._friction_log(None, means[slid])
        logs_a = np.array(logs)
        top = max(float(logs_a.max()), none_log)
        post = np.exp(logs_a - top)
        none = float(np.exp(none_log - top))
        total = post.sum() + none
        post, none = post / total, none / total
        rows = [
            CandidateFit(
                c.name,
                float(p),
                float(lg),
                fitted[id(c.mesh)][2],
                fitted[id(c.mesh)][0],
                c.friction,
                fitted[id(c.mesh)][3],
            )
            for c, p, lg in zip(self.candidates, post, logs_a, strict=True)
        ]
        rows.sort(key=lambda r: (-r.posterior, -r.log_likelihood))
        return Identification(updates, len(strokes), rows, features, none)

    def _friction_log(self, c: Candidate | None, means: np.ndarray) -> float:
        """log p(the strokes' mean frictions | c): independent about a known friction, jointly
        under the broad prior on an unknown one (c None: the part is none of the candidates)."""
        if not len(means):
            return 0.0
        sd = self.cfg.friction_sd
        if c is not None and c.friction is not None:
            return float(np.sum(_normal_log(means, c.friction, sd)))
        n, r = len(means), means - UNKNOWN_FRICTION
        tau2, s2 = UNKNOWN_FRICTION_SD**2, sd**2
        # N(r; 0, s² I + τ² 1 1ᵀ): Sherman–Morrison for the inverse, the determinant lemma
        quad = (float(r @ r) - tau2 * float(r.sum()) ** 2 / (s2 + n * tau2)) / s2
        logdet = (n - 1) * np.log(s2) + np.log(s2 + n * tau2)
        return float(-0.5 * (quad + logdet + n * np.log(2 * np.pi)))


@dataclass(frozen=True)
class NominalComparison:
    """The identified candidate as the run's nominal: the best fit of the measured surface to it
    and every surface point's signed deviation from it (mm, + in free space)."""

    candidate: Candidate
    fit: BestFit
    deviations: np.ndarray


def compare_with_nominal(
    candidate: Candidate,
    found: CandidateFit,
    fitted,
    points,
    upright: bool = True,
    rng: np.random.Generator | None = None,
) -> NominalComparison:
    """The measured surface (points (n, 3) mm, tip-compensated) against the identified candidate,
    placed by a best fit (`Registration.fit`: its trim and, given an rng, its bootstrap
    uncertainty) of the `fitted` points (the compensated contacts, as a best-fit alignment's; at
    most COMPARISON_POINTS of them, evenly) started at the identification's pose, the freedoms
    the strokes left unfixed held there, and upright (as the identification assumed) its tilt
    too; every surface point's deviation from the nominal so placed. A fit that does not settle
    because the points barely fix a freedom (a faceted bore's turn about its axis:
    `Registration.weakest` below COMPARISON_WEAK) is fitted again with that freedom held, as a
    user would lock it; NotMeasurable (`Registration.fit`'s) where it still does not settle on
    the candidate."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    on = np.asarray(fitted, dtype=np.float64).reshape(-1, 3)
    sample = on[_even(len(on), COMPARISON_POINTS)]
    registration = Registration(candidate.mesh)
    locked = tuple(found.unfixed) + (("rx", "ry") if upright else ())
    for tries in range(COMPARISON_LOCKS + 1):
        try:
            fit = registration.fit(sample, start=found.to_nominal, locked=locked, rng=rng)
            break
        except NotMeasurable:
            dof, ratio = registration.weakest(sample, found.to_nominal, locked)
            if tries == COMPARISON_LOCKS or ratio >= COMPARISON_WEAK:
                raise
            locked += (dof,)
    return NominalComparison(candidate, fit, registration.signed(p, fit.to_nominal))


def _normal_log(x: np.ndarray, mean: float, sd: float) -> np.ndarray:
    return -0.5 * ((x - mean) / sd) ** 2 - np.log(sd * np.sqrt(2 * np.pi))


# --- the library ---------------------------------------------------------------------------


@dataclass
class _Found:
    candidates: list[Candidate] = field(default_factory=list)
    names: set[str] = field(default_factory=set)

    def add(self, candidate: Candidate, where: str) -> None:
        if candidate.name in self.names:
            raise JobError(f"{where}: a second candidate named {candidate.name!r}")
        self.names.add(candidate.name)
        self.candidates.append(candidate)


def checked_candidates(job: Job) -> list[Candidate] | None:
    """The job's identification candidates (None without [identify]), checked before any arm time
    is spent: JobError naming the job file, the key or the library file, and what was wrong."""
    if job.identify is None:
        return None
    where = f"{job.source}: " if job.source is not None else ""
    try:
        candidates = load_candidates(job.identify)
    except JobError as exc:
        raise JobError([f"{where}{line}" for line in exc.problems]) from None
    if len(candidates) < 2:
        raise JobError(
            f"{where}identify.library: {len(candidates)} candidate part(s): identification "
            "needs two or more (add meshes or a library.toml, or keep benchmark_parts = true)"
        )
    return candidates


def load_candidates(cfg: IdentifySection) -> list[Candidate]:
    """The candidates an [identify] section names: the benchmark parts (benchmark_parts), every
    mesh file in the library directory, and the parts its library.toml lists. JobError naming
    the file (and key) of one that cannot be read."""
    found = _Found()
    if cfg.benchmark_parts:
        for name in BENCHMARK_PARTS:
            found.add(
                Candidate(f"OBJ.{name[3:]}", PARTS[name].mesh(), source=f"generator {name}"),
                "identify.benchmark_parts",
            )
    if cfg.library is None:
        return found.candidates
    root = Path(cfg.library)
    for path in sorted(root.iterdir()):
        if path.suffix.lower() in MESH_SUFFIXES and path.is_file():
            try:
                mesh = checked_mesh_file(str(path))
            except MetrologyError as exc:
                raise JobError(f"identify.library: {exc}") from None
            found.add(Candidate(path.stem, mesh, source=str(path)), str(path))
    index = root / LIBRARY_INDEX
    if index.is_file():
        library = load_library(index)
        meshes: dict[tuple, trimesh.Trimesh] = {}  # one geometry, one mesh object (shared pose)
        for i, part in enumerate(library.parts):
            where = f"{index}: parts[{i}] ({part.name!r})"
            mesh = _library_mesh(part, index.parent, where, meshes)
            found.add(
                Candidate(part.name, mesh, part.friction, part.friction_sd, _source(part)), where
            )
    return found.candidates


def _source(part: LibraryPart) -> str:
    what = f"generator {part.generator}" if part.generator else str(part.mesh)
    return what + (f" × {part.scale:g}" if part.scale != 1 else "")


def _library_mesh(
    part: LibraryPart, base: Path, where: str, meshes: dict[tuple, trimesh.Trimesh]
) -> trimesh.Trimesh:
    key = (part.mesh, part.generator, tuple(sorted(part.params.items())), part.scale)
    if key in meshes:
        return meshes[key]
    if part.generator is not None:
        spec = PARTS[part.generator]
        problems = spec.problems(part.params)
        if problems:
            raise JobError(f"{where}: params: {problems[0]}")
        mesh = spec.mesh(part.params)
    else:
        assert part.mesh is not None
        path = (base / part.mesh).resolve()
        if not path.is_file():
            raise JobError(f"{where}: mesh: file not found: {path}")
        try:
            mesh = checked_mesh_file(str(path))
        except MetrologyError as exc:
            raise JobError(f"{where}: mesh: {exc}") from None
    if part.scale != 1:
        mesh = mesh.copy()
        mesh.apply_scale(part.scale)
    meshes[key] = mesh
    return mesh
