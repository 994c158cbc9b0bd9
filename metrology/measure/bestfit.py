"""Best fit of measured points to a nominal mesh: the part's pose in the cell, and the signed
deviations from the nominal that a profile tolerance judges (ISO 1101).

The registration is point-to-plane ICP: each measured point is paired with the plane of the
nominal face nearest it (after the current pose), and one Gauss-Newton step of the six pose
parameters (a small rotation vector and a translation) minimises the sum of squared point-to-plane
distances; degrees of freedom the job locks are held at the start (their columns left out). Points
farther from the nominal surface than TRIM_SIGMAS robust standard deviations (and TRIM_FLOOR_MM;
the threshold set over the first iterations, then held so that the kept set settles) are left
out: a burr, a chip, a surface the nominal does not have. A fit that keeps fewer than MIN_KEPT of
the points found something else and says so. Open3D finds the nearest faces; its own ICP cannot
hold a degree of freedom, hence this small loop. The pose's uncertainty is the spread of refits
to bootstrap resamples of the points.

A part set down anywhere needs a start the loop can converge from: an earlier datum frame placed
where the nominal has it (`start_from`), or a global registration (`Registration.fit_global`):
FPFH features of the measured points and of the nominal's surface, matched by RANSAC (Open3D),
then refined by the loop. A nominal that is symmetric where the part was probed fits equally at
several placements; those are found by refits from the nominal's own symmetric placements (half
turns about its principal axes, quarter turns where two of its moments are equal), and the one
nearest the nominal's placement in the cell is taken — the points cannot tell them apart, and the
fit says how many there were.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from metrology.errors import NotMeasurable
from metrology.geometry import ClosestPoints
from metrology.measure.datums import Frame

DOF = ("x", "y", "z", "rx", "ry", "rz")
MAX_ITERATIONS = 60
CONVERGED = 1e-10  # a step smaller than this (mm, rad) ends the iterations
# after this many, a step below CYCLE does too: a point near a nominal edge can swap between two
# faces from one iteration to the next (a limit cycle of a few nanometres)
SETTLED_AFTER, CYCLE = 20, 1e-5
TRIM_SIGMAS = 4.0
TRIM_FLOOR_MM = 0.2
START_TRIM_MM = 5.0  # the first steps keep points this close (a start a few mm off)
TRIM_FROM, TRIM_UNTIL = 3, 8  # the iterations that set the trim from the residuals' spread
BOOTSTRAP = 20
MIN_KEPT = 0.5  # a fit keeping fewer of the points has found something else
NULL_RATIO = 1e-3  # a degree of freedom whose direction the points hold this weakly is not fixed
MIN_POINTS = 12
# The global registration: voxels of the nominal's diagonal over GLOBAL_VOXELS (FPFH radius
# FPFH_VOXELS of them, RANSAC's inlier distance RANSAC_VOXELS), its random stream seeded
GLOBAL_VOXELS, FPFH_VOXELS, RANSAC_VOXELS = 60.0, 5.0, 1.5
RANSAC_ITERATIONS, RANSAC_CONFIDENCE, RANSAC_SEED = 100_000, 0.999, 19
NOMINAL_SAMPLES = 40_000  # points sampled evenly on the nominal for its features
GLOBAL_TRIES = 4  # feature matches (RANSAC seeds) refined, until one fits FIT_SHARE
REGION_VOXELS = 2.0  # a probed region: a voxel this many of the registration's wide
FIT_SHARE = 0.98  # of the probed regions a placement must fit to be taken
# turns in SWEEP_DEG steps about the axis a placement's points fix least, from the SWEEP_FROM best
# placements turned LEADER_DEG or more from each other; of all those starts, the SWEEP_REFINE
# with the most regions near the nominal are refined
SWEEP_DEG, SWEEP_FROM, LEADER_DEG, SWEEP_REFINE = 5.0, 6, 10.0, 4
# Placements fit equally when they fit the best's share of regions (less EQUAL_SHARE) and their rms
# is within EQUAL_RMS × the best's + EQUAL_RMS_MM; distinct when they differ by DISTINCT_DEG or
# DISTINCT_MM.
EQUAL_SHARE, EQUAL_RMS, EQUAL_RMS_MM = 0.005, 1.2, 0.002
DISTINCT_DEG, DISTINCT_MM = 1.0, 0.1
EQUAL_MOMENTS = 0.02  # two principal moments this close (relative): quarter turns are symmetric too


@dataclass(frozen=True)
class BestFit:
    """A best fit: the transform taking cell coordinates to the nominal's (4 × 4), the rms
    point-to-plane residual of the points kept (mm), how many were kept of how many, the pose's
    standard uncertainties (mm for x, y, z; deg for rx, ry, rz; 0 for locked ones) and the
    iterations taken."""

    to_nominal: np.ndarray
    rms_mm: float
    kept: int
    points: int
    u_pose: tuple[float, ...]
    iterations: int
    locked: tuple[str, ...] = ()
    unsettled: int = 0  # bootstrap resamples that did not settle (their u left out)
    refits: tuple[np.ndarray, ...] = ()  # the bootstrap refits' transforms, which u is from
    equivalent: int = 1  # placements that fit as well (a global registration's; 1: unique)

    @property
    def frame(self) -> Frame:
        """The nominal's coordinate system in the cell (the part's pose as found), carrying the
        bootstrap refits' as its draws."""
        rotation, translation = self.to_nominal[:3, :3], self.to_nominal[:3, 3]
        origin = -rotation.T @ translation  # the nominal's origin in the cell
        return Frame(
            origin,
            rotation.copy(),
            (),
            (),
            {"best fit": self.rms_mm},
            self.u_pose,
            (self.kept, self.points),
            self.locked,
            self.unsettled,
            self.equivalent,
            self.refits,
        )


def _pose_matrix(params: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(params[3:]).as_matrix()
    out[:3, 3] = params[:3]
    return out


class Registration:
    """Point-to-plane fits of point sets to one nominal mesh (its face search built once)."""

    def __init__(self, nominal: trimesh.Trimesh):
        self.nominal = nominal
        self.surface = ClosestPoints(nominal)
        # the nominal's downsampled cloud and its FPFH features, when first asked
        self._features: tuple[Any, Any] | None = None

    def signed(self, points: np.ndarray, to_nominal: np.ndarray) -> np.ndarray:
        """Signed distances (n,) of cell points from the nominal after the transform (mm, +
        outside the material: the mesh is wound outward)."""
        q = np.asarray(points, dtype=np.float64) @ to_nominal[:3, :3].T + to_nominal[:3, 3]
        return self.surface.signed_distances(q)

    def fit(
        self,
        points: np.ndarray,
        start: np.ndarray | None = None,
        locked: tuple[str, ...] = (),
        rng: np.random.Generator | None = None,
    ) -> BestFit:
        """The best fit of points (n, 3) mm from the transform `start` (cell → nominal; none:
        the identity), with the locked degrees of freedom held; and, given an rng, its bootstrap
        uncertainty. NotMeasurable with the reason when too few points lie near the nominal or
        the fit does not settle."""
        p = np.asarray(points, dtype=np.float64)
        if len(p) < MIN_POINTS:
            raise NotMeasurable(f"best fit: only {len(p)} points (need {MIN_POINTS})")
        start = np.eye(4) if start is None else np.asarray(start, dtype=np.float64)
        free = [i for i, name in enumerate(DOF) if name not in locked]
        transform, kept, rms, iterations = self._iterate(p, start, free)
        if kept < MIN_KEPT * len(p):
            raise NotMeasurable(
                f"best fit: only {kept} of {len(p)} points ended within the trim of the nominal "
                f"(rms {rms:.3f} mm): it did not find the part — a start too far off, or a "
                "nominal that is not this part"
            )
        u = tuple(0.0 for _ in DOF)
        failed = 0
        refits: list[np.ndarray] = []
        if rng is not None:
            samples = []
            for _ in range(BOOTSTRAP):
                pick = rng.integers(0, len(p), len(p))
                try:
                    t, _, _, _ = self._iterate(p[pick], transform, free)
                except NotMeasurable:  # a resample without the few points that fix a freedom
                    failed += 1
                    continue
                samples.append(_params_of(t @ np.linalg.inv(transform)))
                refits.append(t)
            if len(samples) < 3:
                raise NotMeasurable(
                    f"best fit: {failed} of {BOOTSTRAP} bootstrap resamples did not settle: a "
                    "degree of freedom rests on a handful of points"
                )
            spread = np.std(np.array(samples), axis=0, ddof=1)
            spread[3:] = np.degrees(spread[3:])
            u = tuple(float(v) if i in free else 0.0 for i, v in enumerate(spread))
        return BestFit(
            transform, rms, kept, len(p), u, iterations, tuple(locked), failed, tuple(refits)
        )

    def fit_global(
        self,
        points: np.ndarray,
        normals: np.ndarray,
        locked: tuple[str, ...] = (),
        rng: np.random.Generator | None = None,
    ) -> BestFit:
        """The best fit of points (n, 3) mm, their unit normals toward the material, wherever the
        part stands: from a global registration (FPFH features matched by RANSAC), refined as
        `fit` refines (the locked degrees of freedom held where the registration put them); among
        the placements that fit as well (the nominal's symmetry), the one nearest the nominal's
        placement, their number in `BestFit.equivalent`; with an rng, its bootstrap uncertainty.

        A placement is judged by the share of the probed regions it fits (`_share`),
        not by its rms: dense exploration outvotes sparse touches, and a placement turned about
        the bore leaves the few touches on the datum faces outside the trim at an rms as good.
        Up to GLOBAL_TRIES feature matches are refined; if none fits FIT_SHARE of the regions,
        their symmetric placements are, then the best few turned about the axis their points fix
        least, in SWEEP_DEG steps (the turns that bring most regions near refined); a placement
        that still leaves regions off is refused with the reason."""
        p = np.asarray(points, dtype=np.float64)
        n = np.asarray(normals, dtype=np.float64)
        if len(p) < MIN_POINTS:
            raise NotMeasurable(f"best fit: only {len(p)} points (need {MIN_POINTS})")
        cells = np.unique(
            np.floor(p / (REGION_VOXELS * self._voxel())), axis=0, return_inverse=True
        )
        regions = cells[1].ravel()
        refined: list[BestFit] = []
        reasons: list[str] = []
        distances: dict[int, np.ndarray] = {}

        def refine(starts: list[np.ndarray]) -> None:
            for start in starts:
                try:
                    fit = self.fit(p, start, locked)
                except NotMeasurable as exc:
                    reasons.append(str(exc).removeprefix("best fit: "))
                    continue
                refined.append(fit)
                distances[id(fit)] = np.abs(self.signed(p, fit.to_nominal))

        def scored() -> list[tuple[float, BestFit]]:
            """Each placement's share of the regions fitted, all judged by one trim: the
            noise's, as the best-fitting placement shows it (a placement far off settles with
            a trim as wide as its own misfit, and would pass its own)."""
            noise = min(f.rms_mm for f in refined)
            limit = max(TRIM_SIGMAS * noise, TRIM_FLOOR_MM)
            return [(_share(distances[id(f)] <= limit, regions), f) for f in refined]

        def best() -> tuple[float, BestFit] | None:
            if not refined:
                return None
            return max(scored(), key=lambda sf: (round(sf[0], 3), -sf[1].rms_mm))

        for seed in range(GLOBAL_TRIES):
            refine([self._ransac(p, n, RANSAC_SEED + seed)])
            top = best()
            if top is not None and top[0] >= FIT_SHARE:
                break
        top = best()
        if top is not None and top[0] < FIT_SHARE:  # each match's symmetric placements
            refine([turn @ f.to_nominal for f in list(refined) for turn in self._symmetries])
        top = best()
        if top is not None and top[0] < FIT_SHARE:  # the best few turned about their weakest axes
            leaders: list[BestFit] = []
            for _, f in sorted(scored(), key=lambda sf: -sf[0]):
                turns = [_turn_between(f.to_nominal, g.to_nominal) for g in leaders]
                if len(leaders) < SWEEP_FROM and all(t > LEADER_DEG for t in turns):
                    leaders.append(f)
            starts = [
                _turn(_weakest_turn(self, p, f.to_nominal), angle) @ f.to_nominal
                for f in leaders
                for angle in np.arange(SWEEP_DEG, 360.0, SWEEP_DEG)
            ]
            near = [_share(np.abs(self.signed(p, t)) <= START_TRIM_MM, regions) for t in starts]
            refine([starts[i] for i in np.argsort(near, kind="stable")[::-1][:SWEEP_REFINE]])
        top = best()
        if top is None:
            raise NotMeasurable(
                "global registration: no feature match refined to a fit "
                f"({reasons[-1] if reasons else 'no match'})"
            )
        share, first = top
        if share < FIT_SHARE:
            raise NotMeasurable(
                f"global registration: the best placement found fits only {share:.0%} of the "
                "probed regions (the rest lie off the nominal: sparse touches outvoted by a "
                "dense exploration, or a part the nominal is not); start from a datums "
                'alignment (start = "<its name>") or probe more of what fixes the turn'
            )
        refine([turn @ first.to_nominal for turn in self._symmetries])
        equal = [
            f
            for s, f in scored()
            if s >= share - EQUAL_SHARE and f.rms_mm <= EQUAL_RMS * first.rms_mm + EQUAL_RMS_MM
        ]
        distinct: list[BestFit] = []
        for f in sorted(equal, key=lambda f: _placement_distance(f.to_nominal)):
            if all(_differ(f.to_nominal, g.to_nominal) for g in distinct):
                distinct.append(f)
        chosen = distinct[0]  # the nearest the nominal's placement
        fit = self.fit(p, chosen.to_nominal, locked, rng) if rng is not None else chosen
        return replace(fit, equivalent=len(distinct))

    def _ransac(self, points: np.ndarray, normals: np.ndarray, seed: int) -> np.ndarray:
        """The cell → nominal transform (4 × 4) that RANSAC finds matching the points' FPFH
        features to the nominal's."""
        import open3d as o3d

        reg = o3d.pipelines.registration
        voxel = self._voxel()
        if self._features is None:
            samples, faces = trimesh.sample.sample_surface_even(
                self.nominal, NOMINAL_SAMPLES, seed=RANSAC_SEED
            )
            self._features = _cloud(samples, -self.nominal.face_normals[faces], voxel)
        target, target_features = self._features
        source, source_features = _cloud(points, normals, voxel)
        if len(source.points) < 3:
            raise NotMeasurable(
                f"global registration: the points fill only {len(source.points)} voxels of "
                f"{voxel:.1f} mm"
            )
        o3d.utility.random.seed(seed)
        found = reg.registration_ransac_based_on_feature_matching(
            source,
            target,
            source_features,
            target_features,
            False,  # no mutual filter: on sparse touches it leaves a handful of matches
            RANSAC_VOXELS * voxel,
            reg.TransformationEstimationPointToPoint(False),
            3,
            [
                reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                reg.CorrespondenceCheckerBasedOnDistance(RANSAC_VOXELS * voxel),
            ],
            reg.RANSACConvergenceCriteria(RANSAC_ITERATIONS, RANSAC_CONFIDENCE),
        )
        if found.fitness == 0.0:
            raise NotMeasurable(
                "global registration: no match of the points' surface features to the "
                "nominal's: is this the part's nominal?"
            )
        return np.asarray(found.transformation, dtype=np.float64).copy()

    def _voxel(self) -> float:
        return float(np.linalg.norm(np.ptp(self.nominal.bounds, axis=0))) / GLOBAL_VOXELS

    @cached_property
    def _symmetries(self) -> list[np.ndarray]:
        """The nominal's candidate symmetric placements (4 × 4, in its own coordinates): half
        turns about its surface's principal axes through its centroid, and quarter turns about
        an axis whose two other moments are equal (found once per nominal)."""
        samples, _ = trimesh.sample.sample_surface_even(
            self.nominal, NOMINAL_SAMPLES // 4, seed=RANSAC_SEED
        )
        centre = samples.mean(axis=0)
        moments, axes = np.linalg.eigh(np.cov((samples - centre).T))
        out = []
        for k in range(3):
            others = [moments[j] for j in range(3) if j != k]
            turns = [180.0]
            if abs(others[0] - others[1]) <= EQUAL_MOMENTS * max(others):
                turns += [90.0, -90.0]
            for angle in turns:
                t = np.eye(4)
                t[:3, :3] = Rotation.from_rotvec(np.radians(angle) * axes[:, k]).as_matrix()
                t[:3, 3] = centre - t[:3, :3] @ centre
                out.append(t)
        return out

    def weakest(
        self, points: np.ndarray, to_nominal: np.ndarray, locked: tuple[str, ...] = ()
    ) -> tuple[str, float]:
        """The degree of freedom the points (n, 3) fix least at the transform (of those not
        locked; rotations scaled by the points' spread), and how weakly: its singular value over
        the strongest's (below NULL_RATIO `fit` calls it not fixed at all)."""
        q = np.asarray(points, dtype=np.float64) @ to_nominal[:3, :3].T + to_nominal[:3, 3]
        normals, _, distance = self.surface.nearest_planes(q)
        use = distance <= START_TRIM_MM
        free = [i for i, name in enumerate(DOF) if name not in locked]
        if use.sum() < MIN_POINTS or not free:
            raise NotMeasurable(f"best fit: only {int(use.sum())} points near the nominal")
        return _weakness(np.c_[normals[use], np.cross(q[use], normals[use])][:, free], q[use], free)

    @staticmethod
    def _check_determined(jac: np.ndarray, q: np.ndarray, free: list[int]) -> None:
        dof = _null_dof(jac, q, free)
        if dof is not None:
            raise NotMeasurable(
                f"best fit: the measured points do not fix {dof} (the part is symmetric that way "
                f'where it was probed): lock it (locked = ["{dof}"]) or probe what fixes it'
            )

    def _iterate(
        self, p: np.ndarray, start: np.ndarray, free: list[int]
    ) -> tuple[np.ndarray, int, float, int]:
        transform = start.copy()
        keep_within = START_TRIM_MM
        for iteration in range(1, MAX_ITERATIONS + 1):
            q = p @ transform[:3, :3].T + transform[:3, 3]
            normals, offsets, distance = self.surface.nearest_planes(q)
            r = np.einsum("ij,ij->i", normals, q) - offsets
            use = distance <= keep_within
            if use.sum() < MIN_POINTS:
                raise NotMeasurable(
                    f"best fit: only {int(use.sum())} of {len(p)} points lie within "
                    f"{keep_within:.2f} mm of the nominal (need {MIN_POINTS}): is the part near "
                    "its nominal placement?"
                )
            jac = np.c_[normals[use], np.cross(q[use], normals[use])][:, free]
            if iteration == 1:
                self._check_determined(jac, q[use], free)
            step, *_ = np.linalg.lstsq(jac, -r[use], rcond=None)
            full = np.zeros(6)
            full[free] = step
            transform = _pose_matrix(full) @ transform
            sigma = 1.4826 * float(np.median(np.abs(r[use] - np.median(r[use]))))
            if TRIM_FROM <= iteration <= TRIM_UNTIL:  # then held, so the kept set settles
                keep_within = max(TRIM_SIGMAS * sigma, TRIM_FLOOR_MM)
            small = float(np.abs(step).max())
            if small < CONVERGED or (iteration > SETTLED_AFTER and small < CYCLE):
                break
        else:
            weakest = _weakness(jac, q[use], free)[0]
            raise NotMeasurable(
                f"best fit: did not settle in {MAX_ITERATIONS} iterations; the points fix "
                f"{weakest} least (the part is nearly symmetric that way where it was probed): "
                f'lock it (locked = ["{weakest}"]) or probe what fixes it'
            )
        q = p @ transform[:3, :3].T + transform[:3, 3]
        normals, offsets, distance = self.surface.nearest_planes(q)
        r = np.einsum("ij,ij->i", normals, q) - offsets
        use = distance <= keep_within
        return transform, int(use.sum()), float(np.sqrt(np.mean(r[use] ** 2))), iteration


def _weakness(jac: np.ndarray, q: np.ndarray, free: list[int]) -> tuple[str, float]:
    """The degree of freedom the points fix least (the one the Jacobian's weakest direction moves
    most, rotations scaled by the points' spread) and how weakly: its singular value over the
    strongest's."""
    scale = np.ones(len(free))
    spread = float(np.sqrt(np.mean(np.sum((q - q.mean(axis=0)) ** 2, axis=1))))
    scale[[i for i, k in enumerate(free) if k >= 3]] = max(spread, 1e-9)
    _, sv, vt = np.linalg.svd(jac / scale, full_matrices=False)
    return DOF[free[int(np.argmax(np.abs(vt[-1])))]], float(sv[-1] / sv[0])


def _null_dof(jac: np.ndarray, q: np.ndarray, free: list[int]) -> str | None:
    """The degree of freedom the points leave undetermined, or None."""
    dof, ratio = _weakness(jac, q, free)
    return dof if ratio <= NULL_RATIO else None


def _cloud(points: np.ndarray, normals: np.ndarray, voxel: float):
    """An Open3D cloud of the points downsampled to the voxel, and its FPFH features."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.normals = o3d.utility.Vector3dVector(normals)
    cloud = cloud.voxel_down_sample(voxel)
    cloud.normalize_normals()
    search = o3d.geometry.KDTreeSearchParamHybrid(radius=FPFH_VOXELS * voxel, max_nn=100)
    # (the stub makes `indices` required; it defaults to every point)
    return cloud, o3d.pipelines.registration.compute_fpfh_feature(cloud, search)  # type: ignore[call-arg]


def _share(near: np.ndarray, regions: np.ndarray) -> float:
    """The share of the probed regions (voxels of REGION_VOXELS × the registration's, so that a
    touch is one and a dense exploration many fewer than its points) whose points mostly are
    `near` (a boolean per point)."""
    return float(np.mean(np.bincount(regions, weights=near) / np.bincount(regions) >= 0.5))


def _weakest_turn(registration: Registration, points: np.ndarray, to_nominal: np.ndarray) -> int:
    """The nominal's axis (0, 1, 2: x, y, z) about which the points fix a placement's turn
    least."""
    q = points @ to_nominal[:3, :3].T + to_nominal[:3, 3]
    normals, _, distance = registration.surface.nearest_planes(q)
    near = distance <= START_TRIM_MM
    dof, _ = _weakness(np.cross(q[near], normals[near]), q[near], [3, 4, 5])
    return DOF.index(dof) - 3


def _turn(axis: int, angle_deg: float) -> np.ndarray:
    """A turn (4 × 4) about the nominal's axis 0, 1 or 2 through its origin."""
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(np.radians(angle_deg) * np.eye(3)[axis]).as_matrix()
    return out


def _placement_distance(to_nominal: np.ndarray) -> tuple[float, float]:
    """How far a placement is from the nominal's own in the cell: its turn (rad), then its
    shift (mm)."""
    turn = float(Rotation.from_matrix(to_nominal[:3, :3]).magnitude())
    return round(turn, 6), float(np.linalg.norm(to_nominal[:3, 3]))


def _turn_between(a: np.ndarray, b: np.ndarray) -> float:
    """The angle (deg) between two placements' turns."""
    return float(np.degrees(Rotation.from_matrix(a[:3, :3] @ b[:3, :3].T).magnitude()))


def _differ(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two placements differ by more than DISTINCT_DEG or DISTINCT_MM."""
    d = a @ np.linalg.inv(b)
    turn = np.degrees(Rotation.from_matrix(d[:3, :3]).magnitude())
    return bool(turn > DISTINCT_DEG or np.linalg.norm(d[:3, 3]) > DISTINCT_MM)


def start_from(frame: Frame, pose_in_nominal) -> np.ndarray:
    """The cell → nominal transform (4 × 4) that puts a measured frame (an alignment's) where the
    nominal has it: pose_in_nominal, [x, y, z, rx, ry, rz] (mm, deg; turned about the nominal's
    fixed x, y, z in that order), the frame's origin and axes in the nominal's coordinates."""
    placed = np.eye(4)
    placed[:3, :3] = Rotation.from_euler("xyz", pose_in_nominal[3:], degrees=True).as_matrix()
    placed[:3, 3] = pose_in_nominal[:3]
    to_frame = np.eye(4)
    to_frame[:3, :3] = frame.axes
    to_frame[:3, 3] = -frame.axes @ frame.origin
    return placed @ to_frame


def _params_of(transform: np.ndarray) -> np.ndarray:
    """[x, y, z, rotation vector] of a 4 × 4 transform."""
    return np.r_[transform[:3, 3], Rotation.from_matrix(transform[:3, :3]).as_rotvec()]
