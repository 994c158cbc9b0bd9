"""Geodesic flows on an implicit surface (seed 000, §III-B): the straightest curves on the level
set f(x) = c through a point, from a tangent there.

A curve x(s) at unit speed on f = c stays on it when its acceleration is normal to the surface
and cancels the surface's bending along the velocity v:

    x'' = −(vᵀ H v / |∇f|²) ∇f        (H the Hessian of f)

which is seed 000's eq. 10 (its six first-order equations) written in vectors: with |v| = 1 and
v ⊥ ∇f its numerator is −f_x (vᵀHv) and its D is |v × ∇f|² = |∇f|².

The six equations are integrated by the classical Runge–Kutta method at a fixed arc-length
step; after each step the point goes back onto the level set by one Newton step along ∇f and
the velocity onto the tangent plane at unit length (the integration drifts off both at O(h⁵)
a step; the projections keep it from accumulating). A path stops where the field gives no
normal (|∇f| below `MIN_GRADIENT`: outside what a model knows); its remaining points repeat the
last one, and `lengths` says how far each path went.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# value (n,), gradient (n, 3) and, when asked, Hessian (n, 3, 3) of f at points (n, 3)
Field = Callable[[np.ndarray, bool], tuple[np.ndarray, np.ndarray, np.ndarray | None]]

MIN_GRADIENT = 1e-9


@dataclass(frozen=True)
class Geodesics:
    """Paths from one start point, one per starting tangent."""

    points: np.ndarray  # (k, m + 1, 3) mm: the start, then a point every step along each path
    lengths: np.ndarray  # (k,) mm: how far each path went before it stopped (≤ the length asked)


def tangent_fan(normal: np.ndarray, count: int, reference: np.ndarray | None = None) -> np.ndarray:
    """`count` unit tangents (count, 3) evenly round the plane normal to `normal`, the first along
    `reference` projected onto that plane (the world's x, or y where the normal is along x)."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    ref = np.asarray(reference if reference is not None else [1.0, 0, 0], dtype=np.float64)
    e1 = ref - (ref @ n) * n
    if np.linalg.norm(e1) < 1e-6:
        ref = np.array([0.0, 1.0, 0]) if abs(n[0]) < 0.9 else np.array([0.0, 0, 1.0])
        e1 = ref - (ref @ n) * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    angles = 2 * np.pi * np.arange(count) / count
    return np.cos(angles)[:, None] * e1 + np.sin(angles)[:, None] * e2


def geodesics(
    field: Field, start: np.ndarray, tangents: np.ndarray, length_mm: float, step_mm: float = 0.5
) -> Geodesics:
    """The geodesic flows of length `length_mm` on the level set of `field` through `start` (3,)
    mm, one from each tangent (k, 3) (projected onto the tangent plane at `start` and made unit),
    integrated together at `step_mm` of arc length a step."""
    x0 = np.asarray(start, dtype=np.float64).reshape(1, 3)
    t = np.atleast_2d(np.asarray(tangents, dtype=np.float64))
    k = len(t)
    level, g0, _ = field(x0, False)
    c = float(level[0])
    g0 = g0[0]
    if np.linalg.norm(g0) < MIN_GRADIENT:
        return Geodesics(np.repeat(x0[None], k, axis=0), np.zeros(k))
    n0 = g0 / np.linalg.norm(g0)
    v = t - (t @ n0)[:, None] * n0
    norm = np.linalg.norm(v, axis=1)
    alive = norm > 1e-12
    v[alive] /= norm[alive, None]
    x = np.repeat(x0, k, axis=0)
    steps = max(1, int(np.ceil(length_mm / step_mm)))
    h = length_mm / steps
    points = np.empty((k, steps + 1, 3))
    points[:, 0] = x
    lengths = np.zeros(k)

    def acceleration(p: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, g, hess = field(p, True)
        assert hess is not None
        g2 = np.einsum("ij,ij->i", g, g)
        ok = g2 > MIN_GRADIENT**2
        bend = np.einsum("ia,iab,ib->i", u, hess, u)
        return np.where(ok[:, None], -(bend / np.where(ok, g2, 1.0))[:, None] * g, 0.0), ok

    for i in range(1, steps + 1):
        a1, ok1 = acceleration(x, v)
        a2, ok2 = acceleration(x + h / 2 * v, v + h / 2 * a1)
        a3, ok3 = acceleration(x + h / 2 * v + h * h / 4 * a1, v + h / 2 * a2)
        a4, ok4 = acceleration(x + h * v + h * h / 2 * a2, v + h * a3)
        x_new = x + h * v + h * h / 6 * (a1 + a2 + a3)
        v_new = v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        value, g, _ = field(x_new, False)
        g2 = np.einsum("ij,ij->i", g, g)
        ok = alive & ok1 & ok2 & ok3 & ok4 & (g2 > MIN_GRADIENT**2)
        g2 = np.where(ok, g2, 1.0)
        x_new = x_new - ((value - c) / g2)[:, None] * g  # back onto the level set
        n = g / np.sqrt(g2)[:, None]
        v_new = v_new - np.einsum("ij,ij->i", v_new, n)[:, None] * n
        v_new /= np.maximum(np.linalg.norm(v_new, axis=1), 1e-12)[:, None]
        x = np.where(ok[:, None], x_new, x)
        v = np.where(ok[:, None], v_new, v)
        lengths += np.where(ok, h, 0.0)
        alive = ok
        points[:, i] = x
    return Geodesics(points, lengths)
