"""Intrinsic contact sensing on a spherical tip (seed 004; Bicchi's contact equilibrium): where on
the tip a contact is, from the wrench it produces.

A contact at q on the tip (q from the tip centre, |q| = r) pushing with force f and, at most, a
spin torque k about its normal q/r, produces the torque m = q × f + k q / r about the tip centre.
Given f and m (the F/T sensor's wrench moved to the tip centre), the four equations

    q × f + k q / r − m = 0,    (|q|² − r²) / (2 r) = 0

in the four unknowns (q, k) are solved by Levenberg–Marquardt, from the closed form without spin
torque: the force's line of action {q : q × f = m}, met where the force pushes into the tip. The
normal at the contact is then known whatever friction does to the force's direction (it tilts it
by atan(μ) from the normal: 17° at μ = 0.3), and the force splits into its normal and tangential
parts (their ratio is the friction the contact shows).

A force line that misses the sphere is an inconsistent wrench: noise, or an F/T calibration
(bias, tool mass) that is off; `miss_mm` says by how much.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LM_ITERATIONS = 8
LM_DAMPING = 1e-3  # of the Gauss–Newton matrix's diagonal
MIN_FORCE_N = 1e-9


@dataclass(frozen=True)
class TipContact:
    """Located contacts, one row each; vectors in the frame of the force and torque given."""

    point_mm: np.ndarray  # (n, 3) the contact on the tip, from the tip centre (|q| = r)
    normal: np.ndarray  # (n, 3) the surface's unit normal there, away from the part (−q / r)
    normal_force_n: np.ndarray  # (n,) the force's component along the normal, pressing (> 0)
    tangential_n: np.ndarray  # (n, 3) the force's tangential (friction) part
    spin_nmm: np.ndarray  # (n,) the spin torque k about the normal
    miss_mm: np.ndarray  # (n,) how far the force's line passes outside the tip (0: it meets it)
    residual_nmm: np.ndarray  # (n,) |q × f + k q / r − m| at the solution

    @property
    def friction_ratio(self) -> np.ndarray:
        """|tangential| / normal force (n,): the Coulomb coefficient where the tip slides."""
        return np.linalg.norm(self.tangential_n, axis=1) / np.maximum(self.normal_force_n, 1e-12)


def locate_on_sphere(force_n, torque_nmm, radius_mm: float, spin: bool = True) -> TipContact:
    """The contacts (n rows, or one) on a sphere of radius_mm whose forces on the tip (N) and
    torques about its centre (N·mm) are given; `spin=False` holds k at 0 (the closed form)."""
    f = np.atleast_2d(np.asarray(force_n, dtype=np.float64))
    m = np.atleast_2d(np.asarray(torque_nmm, dtype=np.float64))
    if f.shape != m.shape or f.shape[1:] != (3,):
        raise ValueError(
            f"force_n and torque_nmm: expected two (n, 3) arrays, got {f.shape} and {m.shape}"
        )
    if not radius_mm > 0:
        raise ValueError(f"radius_mm: expected a positive tip radius, got {radius_mm}")
    r = float(radius_mm)
    ff = np.maximum(np.einsum("ij,ij->i", f, f), MIN_FORCE_N**2)
    unit = f / np.sqrt(ff)[:, None]
    foot = np.cross(f, m) / ff[:, None]  # the line's point nearest the centre
    d = np.linalg.norm(foot, axis=1)
    miss = np.maximum(d - r, 0.0)
    # where the line meets the sphere on the side the force pushes in from (q · f < 0)
    q = foot - np.sqrt(np.maximum(r * r - d * d, 0.0))[:, None] * unit
    outside = d > r
    q[outside] = r * foot[outside] / d[outside, None]  # the sphere's point nearest the line
    k = np.zeros(len(f))
    if spin:
        q, k = _levenberg_marquardt(f, m, q, k, r)
    normal = -q / np.linalg.norm(q, axis=1, keepdims=True)
    fn = np.einsum("ij,ij->i", f, normal)  # the part pushes the tip away from itself
    tangential = f - fn[:, None] * normal
    residual = np.linalg.norm(np.cross(q, f) + (k / r)[:, None] * q - m, axis=1)
    return TipContact(q, normal, fn, tangential, k, miss, residual)


def _levenberg_marquardt(f, m, q, k, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Every row's (q, k) refined together: a few damped Gauss–Newton steps on the 4 × 4 system."""
    n = len(f)
    fx = np.zeros((n, 3, 3))  # [f]×, so that [f]× q = f × q
    fx[:, 0, 1], fx[:, 0, 2], fx[:, 1, 2] = -f[:, 2], f[:, 1], -f[:, 0]
    fx[:, 1, 0], fx[:, 2, 0], fx[:, 2, 1] = f[:, 2], -f[:, 1], f[:, 0]
    eye = np.eye(3)
    for _ in range(LM_ITERATIONS):
        g = np.empty((n, 4))
        g[:, :3] = np.cross(q, f) + (k / r)[:, None] * q - m
        g[:, 3] = (np.einsum("ij,ij->i", q, q) - r * r) / (2 * r)
        J = np.zeros((n, 4, 4))
        J[:, :3, :3] = -fx + (k / r)[:, None, None] * eye
        J[:, :3, 3] = q / r
        J[:, 3, :3] = q / r
        JT = np.transpose(J, (0, 2, 1))
        A = JT @ J
        A += LM_DAMPING * np.einsum("nii->ni", A)[:, :, None] * np.eye(4)
        step = np.linalg.solve(A, -(JT @ g[:, :, None]))[:, :, 0]
        q, k = q + step[:, :3], k + step[:, 3]
    q = r * q / np.linalg.norm(q, axis=1, keepdims=True)  # on the sphere to rounding
    return q, k
