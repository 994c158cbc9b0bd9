"""The arm's 6-DoF serial kinematics: the UFACTORY xArm 6 in modified Denavit-Hartenberg form.

Forward kinematics is ikpy's (a chain of modified-DH links); inverse kinematics is damped least
squares on that chain from a warm start, which is what a controller does between nearby poses,
with the Jacobian from the same pass of the forward kinematics (each joint's axis and origin).
Lengths are mm, angles rad. A model is its DH table (α, a, d, θ-offset per joint, Craig's
convention), the tool vector (flange to tip centre, flange frame) and the base pose in the cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from metrology.config import ArmSection, Probe
from metrology.errors import MetrologyError

# xArm 6, UFACTORY's published kinematic parameters: α_(i-1), a_(i-1), d_i, θ-offset_i.
_T2 = math.atan2(284.5, 53.5)
XARM6_MDH = np.array(
    [
        [0.0, 0.0, 267.0, 0.0],
        [-math.pi / 2, 0.0, 0.0, -_T2],
        [0.0, math.hypot(284.5, 53.5), 0.0, _T2],
        [-math.pi / 2, 77.5, 342.5, 0.0],
        [math.pi / 2, 0.0, 0.0, 0.0],
        [-math.pi / 2, 76.0, 97.0, 0.0],
    ]
)
COLUMNS = ("alpha", "a", "d", "theta")
PARAMETERS = tuple(f"{c}{j + 1}" for j in range(6) for c in COLUMNS) + (
    "tool_x",
    "tool_y",
    "tool_z",
)
IK_TOLERANCE_MM = 1e-7
IK_ITERATIONS = 50


@dataclass(frozen=True)
class ArmModel:
    """One parameter set of the arm; `perturbed` gives a model with errors added."""

    mdh: np.ndarray = field(default_factory=lambda: XARM6_MDH.copy())  # (6, 4)
    tool_mm: np.ndarray = field(
        default_factory=lambda: np.array([0.0, 0.0, 120.0])
    )  # flange -> tip centre
    base: np.ndarray = field(default_factory=lambda: np.eye(4))  # arm base in the cell frame

    @cached_property
    def chain(self):
        """The ikpy chain of this model (built once)."""
        from ikpy.chain import Chain
        from ikpy.link import DHLink, OriginLink

        links = [OriginLink()] + [
            DHLink(
                name=f"joint{j + 1}",
                alpha=alpha,
                a=a,
                d=d,
                theta=theta,
                convention="modified",
                use_symbolic_matrix=False,
            )
            for j, (alpha, a, d, theta) in enumerate(self.mdh)
        ]
        return Chain(links, active_links_mask=[False] + [True] * 6, name="xarm6")

    def parameters(self) -> np.ndarray:
        """The 27 kinematic parameters in the order of PARAMETERS."""
        return np.r_[self.mdh.reshape(-1), self.tool_mm]

    @classmethod
    def from_parameters(cls, parameters, base: np.ndarray) -> ArmModel:
        """A model from its 27 parameters (the order of PARAMETERS) and its base pose."""
        p = np.asarray(parameters, dtype=np.float64)
        return cls(p[:24].reshape(6, 4), p[24:], base)

    def perturbed(self, delta) -> ArmModel:
        """This model with `delta` (27,) added to its parameters."""
        return ArmModel.from_parameters(
            self.parameters() + np.asarray(delta, dtype=np.float64), self.base
        )

    def flange(self, q) -> np.ndarray:
        """Flange pose (4, 4) in the cell frame for joint angles q (6,) rad."""
        return self.base @ self.chain.forward_kinematics([0.0, *np.asarray(q, dtype=np.float64)])

    def tip(self, q) -> np.ndarray:
        """Tip-centre position (3,) mm in the cell frame."""
        f = self.flange(q)
        return f[:3, :3] @ self.tool_mm + f[:3, 3]

    def solve(self, position_mm, rotation, q0) -> np.ndarray:
        """Joint angles putting the tip centre at `position_mm` with the flange at `rotation`,
        by damped least squares from q0 (a nearby solution: the controller's warm start)."""
        target_p, target_r = (
            np.asarray(position_mm, dtype=np.float64),
            np.asarray(rotation, dtype=np.float64),
        )
        q = np.array(q0, dtype=np.float64)
        frames = self._frames(q)
        err = self._pose_error(frames, target_p, target_r)
        cost, lam = float(err @ err), 1e-3
        for _ in range(IK_ITERATIONS):
            if np.abs(err).max() < IK_TOLERANCE_MM:
                return q
            jac = self._jacobian(frames, target_r)  # the frames the error was found from
            jtj, jte = jac.T @ jac, jac.T @ err
            while True:  # Levenberg-Marquardt: damp harder until the step helps
                step = np.linalg.solve(jtj + lam * np.diag(np.diag(jtj) + 1e-9), jte)
                trial = q - step
                trial_frames = self._frames(trial)
                trial_err = self._pose_error(trial_frames, target_p, target_r)
                if float(trial_err @ trial_err) < cost or lam > 1e8:
                    break
                lam *= 10.0
            q, frames, err, cost, lam = (
                trial,
                trial_frames,
                trial_err,
                float(trial_err @ trial_err),
                max(lam / 10.0, 1e-9),
            )
        raise MetrologyError(
            f"no joint solution for the tip at {np.round(target_p, 3).tolist()} mm (outside the "
            "arm's reach, or too far from the last pose)"
        )

    def _frames(self, q) -> np.ndarray:
        """Every link's frame (7, 4, 4) in the cell frame for joints q, the base's first and the
        flange's last: one forward-kinematics pass, for the pose error and its Jacobian both."""
        return self.base @ np.array(
            self.chain.forward_kinematics([0.0, *np.asarray(q, dtype=np.float64)], True)
        )

    def _pose_error(self, frames, target_p, target_r) -> np.ndarray:
        """Position error (mm) and orientation error (rad, ×1000 so both weigh like mm at 1 m)."""
        f = frames[-1]
        p = f[:3, :3] @ self.tool_mm + f[:3, 3]
        r = f[:3, :3] @ target_r.T
        w = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
        return np.r_[p - target_p, 1000.0 * w]

    def _jacobian(self, frames, target_r) -> np.ndarray:
        """d(_pose_error)/dq (6, 6) at the joints of `frames`: joint j turns about its frame's z
        axis z_j through its origin o_j, so the tip moves z_j × (p − o_j) and the orientation
        error w = vee(R − Rᵀ)/2 of R = F·R_targetᵀ by ½(tr R·I − R)·z_j."""
        flange = frames[-1]
        tip = flange[:3, :3] @ self.tool_mm + flange[:3, 3]
        r = flange[:3, :3] @ target_r.T
        axes, origins = frames[1:, :3, 2], frames[1:, :3, 3]  # (6, 3) each
        jac = np.empty((6, 6))
        jac[:3] = np.cross(axes, tip - origins).T
        jac[3:] = 500.0 * (np.trace(r) * np.eye(3) - r) @ axes.T
        return jac


def base_pose(position_mm) -> np.ndarray:
    """A base frame at `position_mm` in the cell, axes parallel to the cell's."""
    base = np.eye(4)
    base[:3, 3] = position_mm
    return base


def rigid_residuals(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances |R a_i + t − b_i| after the best rigid alignment of a onto b (Kabsch): what is
    left once the part's placement, which no length measurement sees, is taken out."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    s = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    rot = vt.T @ s @ u.T
    return np.linalg.norm((a - ca) @ rot.T + cb - b, axis=1)


def true_minus_nominal(arm_cfg: ArmSection) -> np.ndarray:
    """The 27-parameter error vector a job's [cell.arm] section injects (mm, rad)."""
    delta = np.zeros((6, 4))
    delta[:, 0] = np.radians(arm_cfg.twist_errors_deg)
    delta[:, 1] = arm_cfg.link_length_errors_mm
    delta[:, 2] = arm_cfg.link_offset_errors_mm
    delta[:, 3] = np.radians(arm_cfg.joint_offset_errors_deg)
    return np.r_[delta.reshape(-1), arm_cfg.tool_error_mm]


HOME_DEG = (
    0.0,
    -30.0,
    -60.0,
    0.0,
    90.0,
    0.0,
)  # elbow up, wrist bent: the warm start of the first solve
REFRESH_MM = 5.0  # the error field is re-linearised when the tip has moved this far


class KinematicArm:
    """The simulated arm's joints: a Cartesian setpoint goes through the controller's model (IK);
    the tip goes where the true model puts those joints.

    The error e(x) = tip_true(q_ctrl(x)) − x is smooth (≈ 1 mm over the reach), so per control cycle
    it is e(x0) + J (x − x0), re-linearised exactly every REFRESH_MM or on a new orientation; the
    linearisation error is ~|∇²e|·REFRESH_MM² ≈ 10⁻⁴ mm (1.6·10⁻⁶ mm measured at 1 mm).
    """

    def __init__(self, true: ArmModel, controller: ArmModel):
        self.true, self.controller = true, controller
        self.q = np.radians(HOME_DEG)
        self._lin: tuple[Any, ...] | None = None  # (x0, rotation bytes, e0, J)

    def joints(self, position_mm, rotation) -> np.ndarray:
        """The controller's joint solution for a tip setpoint (warm-started from the last one)."""
        self.q = self.controller.solve(position_mm, rotation, self.q)
        return self.q

    def error(self, position_mm: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """Where the tip really is minus where it was sent (3,) mm."""
        lin, key = self._lin, rotation.tobytes()
        if lin is None or lin[1] != key or norm(position_mm - lin[0]) > REFRESH_MM:
            x0 = np.array(position_mm, dtype=np.float64)
            e0 = self._exact(x0, rotation)
            jac = np.empty((3, 3))
            for i in range(3):
                dx = x0.copy()
                dx[i] += 0.1
                jac[:, i] = (self._exact(dx, rotation) - e0) / 0.1
            self.joints(x0, rotation)
            self._lin = lin = (x0, key, e0, jac)
        return lin[2] + lin[3] @ (position_mm - lin[0])

    def _exact(self, x, rotation) -> np.ndarray:
        q = self.controller.solve(x, rotation, self.q)
        return self.true.tip(q) - x


def norm(v) -> float:
    return math.sqrt(float(v @ v))


def kinematic_arm(arm_cfg: ArmSection, probe: Probe, controller: ArmModel | None = None):
    """The [cell.arm] kinematics (None for a Cartesian arm). `controller` is the model the arm is
    commanded with: a calibration record's, else the nominal one."""
    if arm_cfg.model == "none":
        return None
    nominal = ArmModel(
        tool_mm=np.array([0.0, 0.0, probe.stylus_length_mm]), base=base_pose(arm_cfg.base_mm)
    )
    return KinematicArm(nominal.perturbed(true_minus_nominal(arm_cfg)), controller or nominal)
