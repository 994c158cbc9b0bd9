"""Arm kinematic identification from sphere touches: which parameters the touches can tell apart,
and their least-squares values."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import qr
from scipy.optimize import least_squares

from metrology.cell import PARAMETERS, ArmModel

IDENTIFIABLE_TOL = (
    1e-3  # relative pivot below which a parameter is not observable (docs/decisions.md)
)
JACOBIAN_STEP_RAD = 1e-6  # finite-difference steps of the identification Jacobian
JACOBIAN_STEP_MM = 1e-4


@dataclass(frozen=True)
class ArmIdentification:
    """What `identify_arm` found."""

    model: ArmModel  # the nominal model with the identified parameters corrected
    identified: list[str]  # parameter names identified
    unobservable: list[str]  # the others: they keep their nominal values
    condition_number: float  # of the column-scaled, centre-projected Jacobian
    residual_rms_mm: float  # sphere-distance residual after identification


@dataclass
class ArmTouches:
    """Touches on the reference sphere: joint angles, mean probe deflection, measured tip centre."""

    q: list = field(default_factory=list)  # (6,) rad each
    deflection: list = field(default_factory=list)  # (3,) mm, world frame
    measured: list = field(default_factory=list)  # (3,) mm: reported tip centre + deflection
    placement: list = field(default_factory=list)  # index into the placements

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(q (n, 6), deflection (n, 3), measured (n, 3), placement (n,) int)."""
        return (
            np.array(self.q),
            np.array(self.deflection),
            np.array(self.measured),
            np.array(self.placement, dtype=int),
        )


def sphere_residuals(
    model: ArmModel, q, deflection, placement, centres, radius: float
) -> np.ndarray:
    """Per touch: distance of the modelled tip (plus deflection) from its sphere's centre, minus
    the radius (mm)."""
    tips = np.array([model.tip(qi) for qi in q]) + deflection
    return np.linalg.norm(tips - centres[placement], axis=1) - radius


def fixed_radius_centres(points, placement, radius: float, count: int) -> np.ndarray:
    """Per placement, the centre of the sphere of the given radius best fitting its points."""
    out = []
    for k in range(count):
        p = points[placement == k]
        out.append(
            least_squares(lambda c, p=p: np.linalg.norm(p - c, axis=1) - radius, p.mean(axis=0)).x
        )
    return np.array(out)


def identify_arm(nominal: ArmModel, touches: ArmTouches, radius: float) -> ArmIdentification:
    """Least-squares kinematic errors from sphere touches (and the sphere centres).

    Residual per touch: |tip(q; θ + δ) + deflection − c_k| − (R + r). The placements' centres
    are unknown, so whatever moves every touch rigidly (the base pose, and parameters that act
    the same) is unobservable: rank-revealing QR of the column-scaled Jacobian (centres projected
    out) keeps the parameters whose pivot exceeds IDENTIFIABLE_TOL of the largest, and the
    rest stay nominal.
    """
    q, deflection, measured, placement = touches.arrays()
    count = int(placement.max()) + 1
    centres0 = fixed_radius_centres(measured, placement, radius, count)

    def residuals(delta_full, centres):
        return sphere_residuals(
            nominal.perturbed(delta_full), q, deflection, placement, centres, radius
        )

    base = residuals(np.zeros(len(PARAMETERS)), centres0)
    jac = np.empty((len(base), len(PARAMETERS)))
    angular = np.array([n.startswith(("alpha", "theta")) for n in PARAMETERS])
    scale = np.where(angular, JACOBIAN_STEP_RAD, JACOBIAN_STEP_MM)
    for j in range(len(PARAMETERS)):
        d = np.zeros(len(PARAMETERS))
        d[j] = scale[j]
        jac[:, j] = (residuals(d, centres0) - base) / scale[j]
    jc = np.zeros((len(base), 3 * count))  # centre columns: -unit vector from centre to tip
    for k in range(count):
        sel = placement == k
        v = measured[sel] - centres0[k]
        jc[np.flatnonzero(sel), 3 * k : 3 * k + 3] = -v / np.linalg.norm(v, axis=1, keepdims=True)
    qc, _ = np.linalg.qr(jc)
    projected = jac - qc @ (qc.T @ jac)  # what the sphere centres cannot absorb
    norms = np.linalg.norm(jac, axis=0)  # each parameter's own scale, before projection
    cols = np.flatnonzero(norms > 0)
    _, rr, piv = qr(projected[:, cols] / norms[cols], mode="economic", pivoting=True)
    diag = np.abs(np.diag(rr))
    rank = int(np.sum(diag > IDENTIFIABLE_TOL * diag[0]))
    keep = np.sort(cols[piv[:rank]])
    names = [PARAMETERS[j] for j in keep]
    dropped = [n for n in PARAMETERS if n not in names]
    cond = float(np.linalg.cond(projected[:, keep] / norms[keep]))

    def packed(x):
        delta = np.zeros(len(PARAMETERS))
        delta[keep] = x[: len(keep)]
        return residuals(delta, x[len(keep) :].reshape(count, 3))

    fit = least_squares(
        packed, np.r_[np.zeros(len(keep)), centres0.reshape(-1)], x_scale="jac", method="lm"
    )
    delta = np.zeros(len(PARAMETERS))
    delta[keep] = fit.x[: len(keep)]
    rms = float(np.sqrt(np.mean(fit.fun**2)))
    return ArmIdentification(nominal.perturbed(delta), names, dropped, cond, rms)
