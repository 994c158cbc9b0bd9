"""The exploration planner of the paper (§III-B): local sliding, global exploration, contact
recovery.

Pure functions implement the equations; `Planner` is the state machine choosing the policy.
Points are probe-centre positions (mm); forces are contact forces on the probe, world frame (N).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SLIDE, GLOBAL, RECONTACT, APPROACH = "slide", "global", "recontact", "approach"
TOUCH, MOVE = "touch", "move"  # a touch step's cycles; moves between steps
POLICY_CODES = {APPROACH: 0, SLIDE: 1, GLOBAL: 2, RECONTACT: 3, TOUCH: 4, MOVE: 5}
POLICY_COLOURS = {
    SLIDE: (0, 0, 0),
    GLOBAL: (220, 30, 30),
    RECONTACT: (30, 80, 230),
    APPROACH: (120, 120, 120),
    TOUCH: (0, 150, 60),
    MOVE: (190, 150, 0),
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
