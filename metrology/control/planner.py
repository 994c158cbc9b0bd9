"""The exploration planner of the paper (§III-B): local sliding, global exploration, contact
recovery.

Pure functions implement the equations; `Planner` is the state machine choosing the policy.
Points are probe-centre positions (mm); forces are contact forces on the probe, world frame (N).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from metrology.geometry import geodesics, tangent_fan
from metrology.geometry.geodesic import Field

STROKE_STEP_MM = 0.5  # arc length of a geodesic stroke's integration step (and between its points)
STROKE_GAIN_EVERY_MM = 2.0  # a stroke's gain is its utility's mean at points this far apart

SLIDE, GLOBAL, RECONTACT, APPROACH = "slide", "global", "recontact", "approach"
TOUCH, MOVE = "touch", "move"  # a touch step's cycles; moves between steps
GEODESIC = "geodesic"  # the local policy's sliding along geodesic flows (seed 000)
POLICY_CODES = {APPROACH: 0, SLIDE: 1, GLOBAL: 2, RECONTACT: 3, TOUCH: 4, MOVE: 5, GEODESIC: 6}
POLICY_COLOURS = {
    SLIDE: (0, 0, 0),
    GLOBAL: (220, 30, 30),
    RECONTACT: (30, 80, 230),
    APPROACH: (120, 120, 120),
    TOUCH: (0, 150, 60),
    MOVE: (190, 150, 0),
    GEODESIC: (140, 40, 170),
}


def workspace_penalty(
    z, z_min: float, z_max: float, weight: float
) -> tuple[np.ndarray, np.ndarray]:
    """ψ_z (eq. 9) and dψ/dz: quadratic outside [z_min, z_max], zero inside."""
    z = np.asarray(z, dtype=np.float64)
    above, below = z > z_max, z < z_min
    psi = np.where(
        above, weight * (z - z_max) ** 2, np.where(below, weight * (z_min - z) ** 2, 0.0)
    )
    dpsi = np.where(
        above, 2 * weight * (z - z_max), np.where(below, -2 * weight * (z_min - z), 0.0)
    )
    return psi, dpsi


def utility(var, z, z_min: float, z_max: float, weight: float) -> np.ndarray:
    """a(x) = σ²_E(x) - ψ_z(x_z) (eq. 8)."""
    return np.asarray(var) - workspace_penalty(z, z_min, z_max, weight)[0]


def utility_gradient(
    var_grad: np.ndarray, z: float, z_min: float, z_max: float, weight: float
) -> np.ndarray:
    """∇a = ∇σ²_E - ψ_z'(x_z) e_z."""
    grad = np.array(var_grad, dtype=np.float64)
    grad[2] -= float(workspace_penalty(z, z_min, z_max, weight)[1])
    return grad


def local_direction(
    force_n: np.ndarray,
    grad_a: np.ndarray,
    alpha: float,
    gamma: float,
    f_target_n: float,
    fallback_tangent: np.ndarray,
) -> np.ndarray:
    """d_local = α P∇a/|P∇a| + γ (f_c - f_target) n_f with n_f = f/|f|, P = I - n_f n_fᵀ (eq. 7-10).

    Where P∇a vanishes (an untrained model) the tangential term follows `fallback_tangent`.
    """
    f = np.asarray(force_n, dtype=np.float64)
    fc = float(np.linalg.norm(f))
    n = f / fc
    tangent = grad_a - (grad_a @ n) * n
    norm = float(np.linalg.norm(tangent))
    if norm < 1e-12:
        tangent = fallback_tangent - (fallback_tangent @ n) * n
        norm = float(np.linalg.norm(tangent))
    return alpha * tangent / max(norm, 1e-12) + gamma * (fc - f_target_n) * n


def global_target(
    points: np.ndarray, var: np.ndarray, z_min: float, z_max: float, weight: float
) -> np.ndarray:
    """x_global = argmax over S_recon of a(x) (eq. 11)."""
    return points[int(np.argmax(utility(var, points[:, 2], z_min, z_max, weight)))]


def geodesic_stroke(
    field: Field,
    variance: Callable[[np.ndarray], np.ndarray],
    x: np.ndarray,
    length_mm: float,
    directions: int,
    lo: np.ndarray,
    hi: np.ndarray,
    weight: float,
) -> np.ndarray | None:
    """The next stroke of the geodesic local policy (seed 000): of the geodesic flows of
    `length_mm` from x (3,) mm on the surface's level set through it, along `directions` tangents
    evenly round it, the one whose utility a = σ²_E − ψ_z (eq. 8) is highest on average at points
    STROKE_GAIN_EVERY_MM apart along it (what exploring it would gain; points past the workspace
    box's sides gain no variance, and a flow that stops short of the length, where the surface
    has no normal, gains in proportion to the length it has). Its points (m, 3) mm,
    STROKE_STEP_MM apart; None where the surface has no normal at x (an untrained model)."""
    x = np.asarray(x, dtype=np.float64)
    _, g, _ = field(x[None], False)
    if float(np.linalg.norm(g[0])) < 1e-9:
        return None
    flows = geodesics(field, x, tangent_fan(g[0], directions), length_mm, STROKE_STEP_MM)
    every = max(1, int(round(STROKE_GAIN_EVERY_MM / STROKE_STEP_MM)))
    samples = flows.points[:, every::every]  # (k, s, 3)
    if samples.shape[1] == 0:
        samples = flows.points[:, -1:]
    k, s = samples.shape[:2]
    var = np.asarray(variance(samples.reshape(-1, 3))).reshape(k, s)
    inside = np.all((samples[..., :2] >= lo[:2]) & (samples[..., :2] <= hi[:2]), axis=2)
    a = np.where(inside, var, 0.0) - workspace_penalty(samples[..., 2], lo[2], hi[2], weight)[0]
    gain = a.mean(axis=1) * flows.lengths / max(length_mm, 1e-12)
    best = int(np.argmax(gain))
    if flows.lengths[best] <= 0:
        return None
    went = int(round(flows.lengths[best] / (length_mm / (flows.points.shape[1] - 1))))
    return flows.points[best, : went + 1]


def unit(v: np.ndarray) -> np.ndarray:
    """v/|v| (eq. 12, 13); the zero vector stays zero."""
    n = float(np.linalg.norm(v))
    return np.asarray(v, dtype=np.float64) / n if n > 0 else np.zeros(3)


@dataclass
class Planner:
    """The state machine over the three policies, with the iteration bookkeeping of eq. 11's
    trigger."""

    global_policy: bool
    recontact_policy: bool
    global_trigger_mm: float
    policy: str = APPROACH
    iteration_start: np.ndarray | None = None
    max_displacement_mm: float = 0.0

    def begin_iteration(self, x: np.ndarray) -> None:
        """A new iteration starts with the probe at x (3,) mm."""
        self.iteration_start = np.array(x, dtype=np.float64)
        self.max_displacement_mm = 0.0

    def observe(self, x: np.ndarray) -> None:
        """The probe is at x (3,) mm: keep the iteration's largest displacement."""
        if self.iteration_start is not None:
            d = float(np.linalg.norm(np.asarray(x) - self.iteration_start))
            self.max_displacement_mm = max(self.max_displacement_mm, d)

    def wants_global(self) -> bool:
        """Trapped in a local optimum: the iteration never moved farther than δ from its start."""
        return self.global_policy and self.max_displacement_mm < self.global_trigger_mm

    def on_contact_lost(self) -> str:
        """Recover contact along ∇μ_R when enabled; otherwise keep sliding on the last force
        direction."""
        self.policy = RECONTACT if self.recontact_policy else SLIDE
        return self.policy
