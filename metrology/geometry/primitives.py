"""Small exact geometric primitives shared by the parts catalogue and the measurement code."""

from __future__ import annotations

import math

import numpy as np


def check_points(points, dim: int = 3, name: str = "points") -> np.ndarray:
    """Return ``points`` as an (n, dim) float64 array, or raise ValueError quoting the bad shape."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{name}: expected (n, {dim}), got {arr.shape}")
    return arr


def min_enclosing_circle(
    points, rng: np.random.Generator | None = None
) -> tuple[np.ndarray, float]:
    """Smallest circle containing all 2-D points (Welzl's algorithm, expected O(n)).

    points : (n, 2) float. Returns (centre (2,), radius).
    """
    pts = check_points(points, 2)
    if len(pts) == 0:
        raise ValueError("points: need at least one point")
    rng = rng or np.random.default_rng(0)
    # Hull vertices suffice and make the loop short; fall back to all points when degenerate.
    from scipy.spatial import ConvexHull, QhullError

    if len(pts) >= 3:
        try:
            pts = pts[ConvexHull(pts).vertices]
        except QhullError:  # collinear points: keep them all
            pass
    pts = pts[rng.permutation(len(pts))]
    centre, r2 = pts[0].copy(), 0.0
    tol = 1e-12
    for i in range(1, len(pts)):
        if _outside(pts[i], centre, r2, tol):
            centre, r2 = pts[i].copy(), 0.0
            for j in range(i):
                if _outside(pts[j], centre, r2, tol):
                    centre = (pts[i] + pts[j]) / 2
                    r2 = float(np.sum((pts[i] - centre) ** 2))
                    for k in range(j):
                        if _outside(pts[k], centre, r2, tol):
                            centre, r2 = _circumcircle(pts[i], pts[j], pts[k])
    return centre, float(np.sqrt(r2))


def _outside(p, centre, r2, tol) -> bool:
    return float(np.sum((p - centre) ** 2)) > r2 * (1 + tol) + tol


def _circumcircle(a, b, c) -> tuple[np.ndarray, float]:
    bx, by = b - a
    cx, cy = c - a
    d = 2 * (bx * cy - by * cx)
    if abs(d) < 1e-18:  # collinear: the circle on the farthest pair
        pairs = [(a, b), (a, c), (b, c)]
        p, q = max(pairs, key=lambda pq: float(np.sum((pq[0] - pq[1]) ** 2)))
        centre = (p + q) / 2
        return centre, float(np.sum((p - centre) ** 2))
    ux = (cy * (bx * bx + by * by) - by * (cx * cx + cy * cy)) / d
    uy = (bx * (cx * cx + cy * cy) - cx * (bx * bx + by * by)) / d
    centre = a + np.array([ux, uy])
    return centre, ux * ux + uy * uy


def carry_to_z(
    points: np.ndarray, normals: np.ndarray, z_mm: float
) -> tuple[np.ndarray, np.ndarray]:
    """Surface points carried to the plane z = z_mm along their tangent planes (up or down the
    surface's steepest slope), so a section taken through a band of a sloped flank is not widened by
    the band's height times the slope; and the mask of the points steep enough to carry (slope
    steeper than about 1:3: the section is ill-defined where the surface is level)."""
    p, n = check_points(points), check_points(normals, name="normals")
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    t = np.array([0.0, 0.0, 1.0]) - n[:, 2:3] * n  # ẑ projected on the tangent plane
    steep = t[:, 2] > 0.1  # 1 − n_z² > 0.1
    carried = p.copy()
    carried[steep] += ((z_mm - p[steep, 2]) / t[steep, 2])[:, None] * t[steep]
    return carried, steep


def cross3(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~50 µs a call in the control loop)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def norm3(v) -> float:
    """Length of a 3-vector on Python floats (the control loop's)."""
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def mesh_area_mm2(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Area (mm²) of a triangle mesh: vertices (v, 3) mm, faces (f, 3) vertex indices."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())
