"""Geometric fits for metrology: plane, circle, sphere, cylinder, cone, and a wall about a vertical
axis.

Least squares (`lsq`) minimises the sum of squared orthogonal distances
(`scipy.optimize.least_squares`, started from algebraic or normal-based estimates). For circle,
sphere and cylinder the ISO 12181 / ISO 4291 references are also available: minimum zone
(`min_zone`, Chebyshev: the thinnest shell), minimum circumscribed (`min_circumscribed`) and
maximum inscribed (`max_inscribed`), solved by sequential linear programming over the centre
(and axis) from the least-squares solution, with a shrinking trust region. Every fit returns a
frozen dataclass with its residuals (signed orthogonal distances, mm).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares, linprog

from metrology.geometry import check_points, min_enclosing_circle

METHODS = ("lsq", "min_zone", "min_circumscribed", "max_inscribed")
SLP_ITERATIONS = 60
SLP_TOLERANCE_MM = 1e-9


@dataclass(frozen=True)
class PlaneFit:
    """A plane: a point on it, its unit normal, signed residuals (mm)."""

    point: np.ndarray  # (3,) a point on the plane (the centroid)
    normal: np.ndarray  # (3,) unit normal
    residuals: np.ndarray  # (n,) signed distances

    @property
    def form(self) -> float:
        """Flatness: the range of the residuals (mm)."""
        return float(np.ptp(self.residuals))


@dataclass(frozen=True)
class _RadialFit:
    """What circles, spheres and cylinders share: a radius and radial residuals."""

    radius: float
    residuals: np.ndarray  # (n,) radial distance minus the radius
    method: str

    @property
    def diameter(self) -> float:
        return 2 * self.radius

    @property
    def form(self) -> float:
        """Roundness, sphericity or cylindricity: the range of the radial residuals (mm)."""
        return float(np.ptp(self.residuals))


@dataclass(frozen=True)
class CircleFit(_RadialFit):
    """A circle in 2-D: its centre (mm) besides the radius and radial residuals."""

    centre: np.ndarray = field(default_factory=lambda: np.zeros(2))  # (2,)


@dataclass(frozen=True)
class SphereFit(_RadialFit):
    """A sphere: its centre (mm) besides the radius and radial residuals."""

    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,)


@dataclass(frozen=True)
class CylinderFit(_RadialFit):
    """A cylinder: a point on its axis and the axis direction besides the radius and residuals."""

    point: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,) nearest the centroid
    axis: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,) unit direction


@dataclass(frozen=True)
class ConeFit:
    """A cone: apex (mm), unit axis into the cone, half angle (rad), residuals (mm)."""

    apex: np.ndarray  # (3,)
    axis: np.ndarray  # (3,) unit, from the apex into the cone
    half_angle_rad: float
    residuals: np.ndarray

    @property
    def angle_deg(self) -> float:
        """The full (included) cone angle in degrees."""
        return float(np.degrees(2 * self.half_angle_rad))

    @property
    def form(self) -> float:
        return float(np.ptp(self.residuals))


# --- plane -------------------------------------------------------------------------------


def fit_plane(points, method: str = "lsq") -> PlaneFit:
    """Least-squares plane (exact, by SVD), or the minimum-zone plane (`min_zone`).

    Parameters: points (n, 3) mm, n >= 3; method "lsq" or "min_zone".
    Returns: PlaneFit (point, unit normal, signed residuals (n,) mm).
    """
    p = _enough(check_points(points), 3, "plane")
    centroid = p.mean(axis=0)
    normal = np.linalg.svd(p - centroid, full_matrices=False)[2][-1]
    fit = PlaneFit(centroid, normal, (p - centroid) @ normal)
    if method == "lsq":
        return fit
    if method != "min_zone":
        raise ValueError(f"plane: method must be 'lsq' or 'min_zone' (got {method!r})")
    u, v = _perpendicular_basis(normal)

    def distances(theta):
        m = normal + theta[0] * u + theta[1] * v
        n = m / np.linalg.norm(m)
        d = (p - centroid) @ n
        dn = [(e - n * (n @ e)) / np.linalg.norm(m) for e in (u, v)]  # d n / d theta
        return d, np.stack([(p - centroid) @ dn[0], (p - centroid) @ dn[1]], axis=1)

    theta = _slp(distances, np.zeros(2), "min_zone", step=0.01)
    n = _unit(normal + theta[0] * u + theta[1] * v)
    d = (p - centroid) @ n
    mid = (d.max() + d.min()) / 2
    return PlaneFit(centroid + mid * n, n, d - mid)


# --- circle and sphere -------------------------------------------------------------------


def fit_circle(points, method: str = "lsq") -> CircleFit:
    """A circle in 2-D, e.g. through the x-y coordinates of a z section.

    Parameters: points (n, 2) mm, n >= 3; method "lsq", "min_zone", "min_circumscribed" or
    "max_inscribed".
    Returns: CircleFit (centre (2,), radius and radial residuals (n,), mm).
    """
    p = _enough(check_points(points, 2), 3, "circle")
    c0 = _algebraic_centre(p)
    res = least_squares(
        lambda x: np.linalg.norm(p - x[:2], axis=1) - x[2],
        np.r_[c0, np.linalg.norm(p - c0, axis=1).mean()],
        method="lm",
        xtol=1e-15,
        ftol=1e-15,
    )
    centre = res.x[:2]
    if method == "min_circumscribed":
        centre = min_enclosing_circle(p)[0]
    elif method != "lsq":
        centre = _slp(lambda c: _radial(p, c), centre, _check_method(method), step=_scale(p) * 0.05)
    r = np.linalg.norm(p - centre, axis=1)
    radius = _radius(r, method, res.x[2])
    return CircleFit(radius, r - radius, method, centre=centre)


def fit_sphere(points, method: str = "lsq") -> SphereFit:
    """A sphere.

    Parameters: points (n, 3) mm, n >= 4; method as for `fit_circle`.
    Returns: SphereFit (centre (3,), radius and radial residuals (n,), mm).
    """
    p = _enough(check_points(points), 4, "sphere")
    c0 = _algebraic_centre(p)
    res = least_squares(
        lambda x: np.linalg.norm(p - x[:3], axis=1) - x[3],
        np.r_[c0, np.linalg.norm(p - c0, axis=1).mean()],
        method="lm",
        xtol=1e-15,
        ftol=1e-15,
    )
    centre = res.x[:3]
    if method != "lsq":
        centre = _slp(lambda c: _radial(p, c), centre, _check_method(method), step=_scale(p) * 0.05)
    r = np.linalg.norm(p - centre, axis=1)
    radius = _radius(r, method, res.x[3])
    return SphereFit(radius, r - radius, method, centre=centre)


@dataclass(frozen=True)
class WallFit:
    """A wall about a vertical axis whose radius changes linearly with height (a bore's wall, a
    countersink's flank): radius(z) = radius + slope (z - z0); radial residuals (mm)."""

    centre: np.ndarray  # (2,) the axis's x, y
    radius: float  # at z0
    slope: float  # d radius / d z
    z0: float
    residuals: np.ndarray  # (n,)


def fit_wall(points, slope: float | None = None) -> WallFit:
    """A wall about a vertical axis by least squares on the radial distances, its slope fitted
    too, or held at slope (d radius / d z) where given.

    Parameters: points (n, 3) mm, n >= 4; slope, optional.
    Returns: WallFit (axis x, y, radius at the points' mean height, slope, residuals, mm).
    """
    p = _enough(check_points(points), 4, "wall")
    z0 = float(p[:, 2].mean())
    dz = p[:, 2] - z0
    start = fit_circle(p[:, :2])

    def residuals(x):
        b = x[3] if slope is None else slope
        return np.linalg.norm(p[:, :2] - x[:2], axis=1) - (x[2] + b * dz)

    x0 = np.r_[start.centre, start.radius, 0.0 if slope is None else slope]
    res = least_squares(
        residuals if slope is None else lambda x: residuals(np.r_[x, slope]),
        x0 if slope is None else x0[:3],
        method="lm",
        xtol=1e-15,
        ftol=1e-15,
    )
    x = res.x if slope is None else np.r_[res.x, slope]
    return WallFit(x[:2], float(x[2]), float(x[3]), z0, residuals(x))


# --- cylinder and cone -------------------------------------------------------------------


def fit_cylinder(points, method: str = "lsq", normals=None) -> CylinderFit:
    """A cylinder.

    Parameters: points (n, 3) mm, n >= 5; method as for `fit_circle`; normals (n, 3), optional:
    the surface normals, which make the start axis robust on short patches.
    Returns: CylinderFit (axis point (3,) and unit axis (3,), radius and radial residuals, mm).
    """
    p = _enough(check_points(points), 5, "cylinder")
    centroid = p.mean(axis=0)
    if normals is not None:  # the direction most perpendicular to the normals: robust on any patch
        starts = [_axis_from_normals(check_points(normals, name="normals"))]
    else:  # each principal direction; the best fit wins
        starts = list(np.linalg.svd(p - centroid, full_matrices=False)[2])
    best: CylinderFit | None = None
    for axis0 in starts:
        fit = _lsq_cylinder(p, centroid, axis0)
        if best is None or np.sum(fit.residuals**2) < np.sum(best.residuals**2):
            best = fit
    assert best is not None
    if method == "lsq":
        return best
    u, v = _perpendicular_basis(best.axis)
    a0, q0 = best.axis, best.point

    def radial(theta):
        axis = _unit(a0 + theta[2] * u + theta[3] * v)
        point = q0 + theta[0] * u + theta[1] * v
        d = p - point
        w = d - np.outer(d @ axis, axis)
        r = np.linalg.norm(w, axis=1)
        wn = w / np.maximum(r, 1e-12)[:, None]
        h = d @ axis
        # dr/d(point) = -wn·(u, v); dr/d(axis tilt) = -h wn·(u, v)
        grad = np.stack([-wn @ u, -wn @ v, -h * (wn @ u), -h * (wn @ v)], axis=1)
        return r, grad

    theta = _slp(
        radial,
        np.zeros(4),
        _check_method(method),
        step=_scale(p) * 0.02,
        angle_scale=1.0 / _scale(p),
    )
    axis = _unit(a0 + theta[2] * u + theta[3] * v)
    point = q0 + theta[0] * u + theta[1] * v
    point = point + ((centroid - point) @ axis) * axis
    r = radial(theta)[0]
    radius = _radius(r, method, best.radius)
    return CylinderFit(radius, r - radius, method, point=point, axis=axis)


def fit_cone(points, normals=None) -> ConeFit:
    """Least-squares cone (orthogonal distances to the surface).

    Parameters: points (n, 3) mm, n >= 6; normals (n, 3), optional, for the start axis.
    Returns: ConeFit (apex, unit axis, half angle; `angle_deg` the included angle).
    """
    p = _enough(check_points(points), 6, "cone")
    centroid = p.mean(axis=0)
    if normals is not None:
        # On a cone every normal makes the same angle with the axis: n·u = const.
        nrm = check_points(normals, name="normals")
        axis0 = _unit(np.linalg.svd(np.c_[nrm, -np.ones(len(nrm))], full_matrices=False)[2][-1][:3])
        starts = [axis0, -axis0]
    else:
        # The axis of the quadric through the points (a cone's matrix has one distinct
        # eigenvalue, along its axis), then the cloud's principal directions: a short, wide
        # cone's cloud is nearly isotropic, and its principal directions miss the axis.
        vt = np.linalg.svd(p - centroid, full_matrices=False)[2]
        starts = [s * d for d in (_quadric_axis(p - centroid), *vt) for s in (1, -1)]
    best = None
    for axis0 in starts:
        fit = _lsq_cone(p, centroid, axis0)
        if fit is not None and (
            best is None or np.sum(fit.residuals**2) < np.sum(best.residuals**2)
        ):
            best = fit
    if best is None:
        raise ValueError("cone: no fit converged (are the points on a cone?)")
    return best


# --- helpers -------------------------------------------------------------------------------


def _lsq_cylinder(p, centroid, axis0) -> CylinderFit:
    axis0 = _unit(axis0)
    u, v = _perpendicular_basis(axis0)
    local = np.stack([(p - centroid) @ u, (p - centroid) @ v], axis=1)
    c2 = _algebraic_centre(local)
    r0 = float(np.linalg.norm(local - c2, axis=1).mean())

    def residuals(x):
        axis = _unit(axis0 + x[2] * u + x[3] * v)
        point = centroid + x[0] * u + x[1] * v
        d = p - point
        return np.linalg.norm(d - np.outer(d @ axis, axis), axis=1) - x[4]

    res = least_squares(residuals, np.r_[c2, 0.0, 0.0, r0], method="lm", xtol=1e-15, ftol=1e-15)
    axis = _unit(axis0 + res.x[2] * u + res.x[3] * v)
    point = centroid + res.x[0] * u + res.x[1] * v
    point = point + ((centroid - point) @ axis) * axis
    return CylinderFit(float(res.x[4]), residuals(res.x), "lsq", point=point, axis=axis)


def _quadric_axis(d: np.ndarray) -> np.ndarray:
    """The symmetry axis of the least-squares quadric through points d (n, 3) (centred): the
    eigenvector of its quadratic form whose eigenvalue stands apart from the other two."""
    x, y, z = d.T
    design = np.c_[x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, x, y, z, np.ones(len(d))]
    q = np.linalg.svd(design / np.linalg.norm(d, axis=1).max() ** 2, full_matrices=False)[2][-1]
    a = np.array([[q[0], q[3], q[4]], [q[3], q[1], q[5]], [q[4], q[5], q[2]]])
    values, vectors = np.linalg.eigh(a)
    apart = np.argmax([abs(values[i] - np.mean(np.delete(values, i))) for i in range(3)])
    return vectors[:, apart]


def _lsq_cone(p, centroid, axis0) -> ConeFit | None:
    u, v = _perpendicular_basis(axis0)
    h = (p - centroid) @ axis0
    rho = np.linalg.norm((p - centroid) - np.outer(h, axis0), axis=1)
    slope, intercept = np.polyfit(h, rho, 1)  # rho = intercept + slope * h along the start axis
    if slope <= 1e-6:
        return None
    apex0 = centroid - (intercept / slope) * axis0

    def residuals(x):
        axis = _unit(axis0 + x[3] * u + x[4] * v)
        d = p - (apex0 + x[:3])
        hh = d @ axis
        rr = np.linalg.norm(d - np.outer(hh, axis), axis=1)
        return rr * np.cos(x[5]) - hh * np.sin(x[5])

    res = least_squares(
        residuals, np.r_[0, 0, 0, 0, 0, np.arctan(slope)], method="lm", xtol=1e-15, ftol=1e-15
    )
    if not 0 < res.x[5] < np.pi / 2:
        return None
    return ConeFit(
        apex0 + res.x[:3],
        _unit(axis0 + res.x[3] * u + res.x[4] * v),
        float(res.x[5]),
        residuals(res.x),
    )


def _slp(
    distances: Callable, x0: np.ndarray, method: str, step: float, angle_scale: float | None = None
) -> np.ndarray:
    """Sequential LP on radial distances r(x) with gradients: min zone, min circumscribed, max
    inscribed.

    Each step solves the linearised problem inside a box trust region; a step that does not
    improve the true objective halves the region. Returns the parameters.
    """
    x = np.asarray(x0, dtype=np.float64)
    scales = np.full(len(x), step)
    if angle_scale is not None:
        scales[len(x) // 2 :] = step * angle_scale

    def objective(r):
        return {"min_zone": np.ptp(r), "min_circumscribed": r.max(), "max_inscribed": -r.min()}[
            method
        ]

    r, grad = distances(x)
    best = objective(r)
    for _ in range(SLP_ITERATIONS):
        k = len(x)
        # variables: dx (k), t_out, t_in
        if method == "min_zone":
            c = np.r_[np.zeros(k), 1.0, -1.0]
        elif method == "min_circumscribed":
            c = np.r_[np.zeros(k), 1.0, 0.0]
        else:
            c = np.r_[np.zeros(k), 0.0, -1.0]
        rows, rhs = [], []
        if method in ("min_zone", "min_circumscribed"):  # r + g·dx <= t_out
            rows.append(np.c_[grad, -np.ones(len(r)), np.zeros(len(r))])
            rhs.append(-r)
        if method in ("min_zone", "max_inscribed"):  # r + g·dx >= t_in
            rows.append(np.c_[-grad, np.zeros(len(r)), np.ones(len(r))])
            rhs.append(r)
        bounds = [(-s, s) for s in scales] + [(None, None), (None, None)]
        lp = linprog(
            c, A_ub=np.vstack(rows), b_ub=np.concatenate(rhs), bounds=bounds, method="highs"
        )
        if lp.status != 0:
            break
        trial = x + lp.x[:k]
        r_new, grad_new = distances(trial)
        value = objective(r_new)
        if value < best - SLP_TOLERANCE_MM:
            x, r, grad, best = trial, r_new, grad_new, value
        else:
            scales /= 2
            if scales.max() < SLP_TOLERANCE_MM:
                break
    return x


def _radial(p, c):
    d = p - c
    r = np.linalg.norm(d, axis=1)
    return r, -d / np.maximum(r, 1e-12)[:, None]


def _radius(r: np.ndarray, method: str, lsq_radius: float) -> float:
    if method in ("lsq", "mean"):
        return float(lsq_radius)
    if method == "min_circumscribed":
        return float(r.max())
    if method == "max_inscribed":
        return float(r.min())
    return float((r.max() + r.min()) / 2)  # min zone: the mid radius


def _check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"fit method must be one of {', '.join(METHODS)} (got {method!r})")
    return method


def _algebraic_centre(p: np.ndarray) -> np.ndarray:
    """Kåsa's linear fit |x|² = 2 c·x + k: a robust start for circles and spheres."""
    A = np.c_[2 * p, np.ones(len(p))]
    sol = np.linalg.lstsq(A, (p * p).sum(1), rcond=None)[0]
    return sol[:-1]


@dataclass(frozen=True)
class EllipseFit:
    """An ellipse in 2-D: centre (mm), semi-axes a >= b (mm), the major axis's angle from +x (rad)
    and signed orthogonal residuals (n,) mm (+ outside)."""

    centre: np.ndarray
    semi_major: float
    semi_minor: float
    angle_rad: float
    residuals: np.ndarray

    @property
    def length(self) -> float:
        """The major axis (mm)."""
        return 2 * self.semi_major

    @property
    def width(self) -> float:
        """The minor axis (mm)."""
        return 2 * self.semi_minor

    @property
    def axis(self) -> np.ndarray:
        return np.array([np.cos(self.angle_rad), np.sin(self.angle_rad)])

    def normals_at(self, points) -> np.ndarray:
        """Outward unit normals (n, 2) of the ellipse at the points nearest these (n, 2)."""
        u, v = _in_frame(np.asarray(points, dtype=np.float64), self.centre, self.angle_rad)
        t = _ellipse_closest(u, v, self.semi_major, self.semi_minor)
        n = np.c_[self.semi_minor * np.cos(t), self.semi_major * np.sin(t)]
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        c, s_ = np.cos(self.angle_rad), np.sin(self.angle_rad)
        return np.c_[c * n[:, 0] - s_ * n[:, 1], s_ * n[:, 0] + c * n[:, 1]]


@dataclass(frozen=True)
class SlotFit:
    """A slot (a stadium) in 2-D: centre (mm), half the length of its straight sides (mm), the
    radius of its ends (mm), its axis's angle from +x (rad) and signed residuals (n,) mm."""

    centre: np.ndarray
    half_straight: float
    radius: float
    angle_rad: float
    residuals: np.ndarray

    @property
    def length(self) -> float:
        """End to end (mm)."""
        return 2 * (self.half_straight + self.radius)

    @property
    def width(self) -> float:
        """Across the straight sides (mm)."""
        return 2 * self.radius

    @property
    def axis(self) -> np.ndarray:
        return np.array([np.cos(self.angle_rad), np.sin(self.angle_rad)])

    def normals_at(self, points) -> np.ndarray:
        """Outward unit normals (n, 2) of the slot at the points nearest these (n, 2)."""
        d = _from_segment(
            np.asarray(points, dtype=np.float64), self.centre, self.angle_rad, self.half_straight
        )
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def _in_frame(p: np.ndarray, centre, angle: float) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(angle), np.sin(angle)
    d = p - centre
    return d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c


def _ellipse_closest(u: np.ndarray, v: np.ndarray, a: float, b: float) -> np.ndarray:
    """The parameter t of the point (a cos t, b sin t) nearest each (u, v): Newton's method on
    the distance's derivative from the point's own angle, in the quadrant where it lies."""
    t = np.arctan2(a * v, b * u)
    for _ in range(30):
        c, s = np.cos(t), np.sin(t)
        f = (b * b - a * a) * s * c + u * a * s - v * b * c
        df = (b * b - a * a) * (c * c - s * s) + u * a * c + v * b * s
        step = f / np.where(np.abs(df) > 1e-12, df, 1e-12)
        t = t - np.clip(step, -0.5, 0.5)
        if np.abs(step).max() < 1e-13:
            break
    return t


def _ellipse_residuals(p: np.ndarray, x: np.ndarray) -> np.ndarray:
    cx, cy, a, b, angle = x
    a, b = abs(a), abs(b)
    u, v = _in_frame(p, (cx, cy), angle)
    t = _ellipse_closest(u, v, a, b)
    d = np.hypot(u - a * np.cos(t), v - b * np.sin(t))
    outside = (u / a) ** 2 + (v / b) ** 2 >= 1.0
    return np.where(outside, d, -d)


def fit_ellipse(points) -> EllipseFit:
    """The least-squares ellipse (orthogonal distances) in 2-D, e.g. through the x-y coordinates
    of a z section of a pocket that is not round.

    Parameters: points (n, 2) mm, n >= 6, spread round it. Returns: EllipseFit.
    """
    p = _enough(check_points(points, 2), 6, "ellipse")
    centre = p.mean(axis=0)
    cov = np.cov((p - centre).T)
    w, vec = np.linalg.eigh(cov)
    angle = float(np.arctan2(vec[1, 1], vec[0, 1]))  # the largest spread: the major axis
    u, v = _in_frame(p, centre, angle)
    x0 = np.r_[centre, np.ptp(u) / 2, np.ptp(v) / 2, angle]
    res = least_squares(lambda x: _ellipse_residuals(p, x), x0, method="lm", xtol=1e-15, ftol=1e-15)
    cx, cy, a, b, angle = res.x
    a, b = abs(a), abs(b)
    if b > a:
        a, b, angle = b, a, angle + np.pi / 2
    angle = float((angle + np.pi / 2) % np.pi - np.pi / 2)  # an axis: either way, within ±90°
    x = np.r_[cx, cy, a, b, angle]
    return EllipseFit(np.r_[cx, cy], float(a), float(b), angle, _ellipse_residuals(p, x))


def _from_segment(p: np.ndarray, centre, angle: float, half: float) -> np.ndarray:
    """The vectors (n, 2) from a slot's axis segment (±half about centre, at angle) to points."""
    axis = np.array([np.cos(angle), np.sin(angle)])
    d = p - centre
    along = np.clip(d @ axis, -abs(half), abs(half))
    return d - np.outer(along, axis)


def fit_slot(points) -> SlotFit:
    """The least-squares slot (a stadium: two half-circles joined by straight sides) in 2-D,
    orthogonal distances.

    Parameters: points (n, 2) mm, n >= 6, round both ends. Returns: SlotFit.
    """
    p = _enough(check_points(points, 2), 6, "slot")
    centre = p.mean(axis=0)
    w, vec = np.linalg.eigh(np.cov((p - centre).T))
    angle = float(np.arctan2(vec[1, 1], vec[0, 1]))
    u, v = _in_frame(p, centre, angle)
    r0 = np.ptp(v) / 2
    x0 = np.r_[centre, angle, max(np.ptp(u) / 2 - r0, 0.0), r0]

    def residuals(x):
        return np.linalg.norm(_from_segment(p, x[:2], x[2], x[3]), axis=1) - x[4]

    res = least_squares(residuals, x0, method="lm", xtol=1e-15, ftol=1e-15)
    cx, cy, angle, half, r = res.x
    angle = float((angle + np.pi / 2) % np.pi - np.pi / 2)
    x = np.r_[cx, cy, angle, abs(half), r]
    return SlotFit(np.r_[cx, cy], float(abs(half)), float(r), angle, residuals(x))


def _axis_from_normals(normals: np.ndarray) -> np.ndarray:
    """The direction most perpendicular to all normals (a cylinder's axis)."""
    return np.linalg.svd(normals, full_matrices=False)[2][-1]


def _perpendicular_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = _unit(n)
    helper = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    u = _unit(np.cross(n, helper))
    return u, np.cross(n, u)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _scale(p: np.ndarray) -> float:
    return float(np.ptp(p, axis=0).max()) or 1.0


def _enough(p: np.ndarray, n: int, what: str) -> np.ndarray:
    if len(p) < n:
        raise ValueError(f"{what}: need at least {n} points (got {len(p)})")
    return p
