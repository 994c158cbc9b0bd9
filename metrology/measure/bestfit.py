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
"""

from __future__ import annotations

from dataclasses import dataclass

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

    @property
    def frame(self) -> Frame:
        """The nominal's coordinate system in the cell (the part's pose as found)."""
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
        )


def _pose_matrix(params: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(params[3:]).as_matrix()
    out[:3, 3] = params[:3]
    return out


class Registration:
    """Point-to-plane fits of point sets to one nominal mesh (its face search built once)."""

    def __init__(self, nominal: trimesh.Trimesh):
        self.surface = ClosestPoints(nominal)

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
            if len(samples) < 3:
                raise NotMeasurable(
                    f"best fit: {failed} of {BOOTSTRAP} bootstrap resamples did not settle: a "
                    "degree of freedom rests on a handful of points"
                )
            spread = np.std(np.array(samples), axis=0, ddof=1)
            spread[3:] = np.degrees(spread[3:])
            u = tuple(float(v) if i in free else 0.0 for i, v in enumerate(spread))
        return BestFit(transform, rms, kept, len(p), u, iterations, tuple(locked), failed)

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
