"""The simulated cell: a compliant spherical tip on an F/T sensor, carried by an arm, touching a
mesh.

Contact: the commanded tip centre is projected onto the free space {x : dist(x, part) >= r}
(alternating projections, so a sphere in a corner is pushed off each face); the deflection from the
commanded centre to the projection, times the probe stiffness, is the normal force. Coulomb friction
mu*F_n opposes the tip's tangential velocity (mu of the job's friction region that holds the contact
point, else its `friction`). Tangential compliance (stick) is not modelled. The
sensor adds tool gravity, bias and Gaussian noise; the arm reports its setpoint plus AR(1)
repeatability noise, while the true tip sits at the setpoint plus an unknown TCP offset. With
[cell.arm] model = "xarm6" the arm is a 6-DoF chain commanded through its nominal (or a calibrated)
model while the true parameters differ: the tip lands off the setpoint by a smooth, pose-dependent
error, the arm reports its encoders exactly and the repeatability noise moves the tip.
"""

from __future__ import annotations

import math
import zlib
from typing import Any

import numpy as np

from metrology.cell.base import DOWN, GRAVITY_M_S2, TOOL_DOWN, Cell, Wrench
from metrology.cell.kinematics import kinematic_arm
from metrology.errors import CellError, SensorFault, SetpointRejected, StartInContact
from metrology.geometry import ClosestPoints, cross3, norm3

NOISE_BLOCK = 4096
REPEATABILITY_TAU_S = 0.2  # correlation time of the arm's position noise
MAX_PROJECTIONS = 8
# A second contact shallower than this may go unseen for a cycle (<= k * 2 µm = 2 mN at 1 N/mm,
# a tenth of the sensor noise); it is what lets most cycles skip the second query.
SECOND_CONTACT_TOL_MM = 0.002


SAME_CONTACT_COS = math.cos(math.radians(10.0))


def _add_contact(contacts: list, point, normal, depth: float) -> None:
    """Neighbouring facets of one curved face are one contact; only distinct normals add one."""
    for i, (p, n, dep) in enumerate(contacts):
        if n[0] * normal[0] + n[1] * normal[1] + n[2] * normal[2] > SAME_CONTACT_COS:
            contacts[i] = (p, n, dep + depth)
            return
    contacts.append((point, normal, depth))


class SimCell(Cell):
    """The embedded simulated cell; deterministic for a given rng seed."""

    def __init__(
        self,
        mesh,
        probe,
        cell_cfg,
        control_period_s: float,
        start_mm,
        rng: np.random.Generator,
        rotation: np.ndarray | None = None,
        arm_model=None,
    ):
        self.surface = ClosestPoints(mesh)
        # The faces' planes as Python floats, built now: the contact query reads them from the
        # first contact on, and building them there stalled a real-time loop (OBJ.6's 131,040
        # faces: 112 ms in the control thread, and 454 ms in the xArm emulator's physics thread,
        # 2 s into the run; BENCHMARKS.md, 2026-12-25).
        self.surface.prepare_scalar_queries()
        self.probe = probe
        self.cfg = cell_cfg
        self.faults = cell_cfg.faults
        self._dt = float(control_period_s)
        self._seed = int(rng.integers(2**63))
        self._gens: dict[str, np.random.Generator] = {}
        self._rotation = (
            TOOL_DOWN.copy() if rotation is None else np.asarray(rotation, dtype=np.float64)
        )
        self._tcp_offset = np.asarray(cell_cfg.tcp_offset_mm, dtype=np.float64)
        self._regions = [
            (tuple(g.min_mm), tuple(g.max_mm), g.friction) for g in cell_cfg.friction_regions
        ]
        lay = cell_cfg.texture
        u = np.asarray(lay.direction, dtype=np.float64)
        self._lay = (
            lay.amplitude_mm,
            (u / np.linalg.norm(u) * 2 * math.pi / lay.wavelength_mm).tolist(),
        )
        self.arm = kinematic_arm(cell_cfg.arm, probe, arm_model)
        self._force_bias = np.asarray(cell_cfg.force_bias_n, dtype=np.float64)
        self._torque_bias = np.asarray(cell_cfg.torque_bias_nmm, dtype=np.float64)
        self._com = np.asarray(probe.com_mm, dtype=np.float64)
        self._stylus = np.array([0.0, 0.0, probe.stylus_length_mm])
        self._frame_key: bytes | None = None
        self._w6 = np.zeros(6)
        noise = [cell_cfg.force_noise_n] * 3 + [cell_cfg.torque_noise_nmm] * 3
        self._noise6 = np.array(noise) if any(noise) else None
        self._setpoint = np.asarray(start_mm, dtype=np.float64).copy()
        self._pose = np.eye(4)
        self._pose[:3, :3] = self._rotation
        self._t = 0.0
        self._stopped = False
        self._noise = np.zeros(3)
        self._noise_k = math.exp(-self._dt / REPEATABILITY_TAU_S)
        self._noise_scale = cell_cfg.repeatability_mm * math.sqrt(1 - self._noise_k**2)
        self._blocks: dict[str, tuple[np.ndarray, int]] = {}
        self._clear_at: tuple[Any, float] | None = (
            None  # (position, clearance): no contact while within clearance of it
        )
        self._tip = self.true_position_mm.tolist()
        self._last_centre = list(self._tip)
        self.contacts: list[tuple[np.ndarray, np.ndarray, float]] = []  # (point, normal, depth)
        self.contact_force_world_n = np.zeros(3)
        self._wrench = self._sample_wrench(np.zeros(3), np.zeros(3))
        self.update_contact(self.true_position_mm)
        if self.contacts:
            raise StartInContact(
                f"start position {self._setpoint.round(3).tolist()} mm is in contact with the part"
            )

    # --- the Cell interface ---------------------------------------------------------

    @property
    def control_period_s(self) -> float:
        return self._dt

    @property
    def time_s(self) -> float:
        return self._t

    def read_pose(self) -> np.ndarray:
        """The arm's reported tool pose (4, 4), translation in mm: what the encoders say."""
        pose = self._pose.copy()
        # A Cartesian arm's repeatability shows in what it reports; a jointed arm reports its
        # encoders exactly (the setpoint) and the noise moves the tip instead (true_position_mm).
        pose[:3, 3] = self._setpoint if self.arm is not None else self._setpoint + self._noise
        return pose

    def read_wrench(self) -> Wrench:
        """The newest F/T sample (sensor frame), with the sensor's noise, bias and faults."""
        return self._wrench

    def command(self, position_mm) -> None:
        """One control cycle towards the setpoint (3,) mm: contact, friction, sensor, time."""
        if self._stopped:
            raise CellError("the cell is stopped; no further setpoints are accepted")
        f = self.faults
        if f.setpoint_reject_prob and self._uniform("reject") < f.setpoint_reject_prob:
            raise SetpointRejected(
                f"setpoint {np.round(position_mm, 3).tolist()} mm rejected at t = {self._t:.3f} s"
            )
        self._t += self._dt
        if f.stall_after_s is None or self._t < f.stall_after_s:
            self._setpoint = np.asarray(position_mm, dtype=np.float64).copy()
        if self.cfg.repeatability_mm:
            self._noise = self._arm_noise()
        force = self.update_contact(self.true_position_mm)
        self._wrench = self._next_wrench(force)

    def stop(self) -> None:
        """Stop the arm; later commands raise CellError."""
        self._stopped = True

    def orient(self, rotation: np.ndarray) -> None:
        """The simulated arm turns the tool instantly (a real backend moves its joints)."""
        rotation = np.asarray(rotation, dtype=np.float64)
        if rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9):
            raise ValueError(
                f"rotation: expected a (3, 3) rotation matrix, got shape {rotation.shape}"
            )
        self._rotation = rotation.copy()
        self._pose[:3, :3] = rotation

    # --- physics --------------------------------------------------------------------

    @property
    def true_position_mm(self) -> np.ndarray:
        """Where the arm really holds the tip centre (setpoint + the TCP offset it does not
        know)."""
        if self.arm is not None:
            return (
                self._setpoint
                + self.arm.error(self._setpoint, self._rotation)
                + self._noise
                + self._frame()[3]
            )
        return self._setpoint + self._frame()[3]

    def read_joints(self) -> np.ndarray:
        """The joint angles (6,) rad the controller holds for the current setpoint."""
        if self.arm is None:
            return super().read_joints()
        return self.arm.joints(self._setpoint, self._rotation).copy()

    def update_contact(self, centre: np.ndarray) -> np.ndarray:
        """Solve the contact for an arm-held tip centre; returns the contact force on the tip
        (world, N).

        Written on Python floats: at one call per control cycle, numpy's per-operation cost on
        3-vectors was most of the cycle.
        """
        r = self.probe.tip_radius_mm
        c = centre.tolist()
        if self._clear_at is not None:
            (a0, a1, a2), clearance = self._clear_at
            if (
                math.sqrt((c[0] - a0) ** 2 + (c[1] - a1) ** 2 + (c[2] - a2) ** 2) < clearance
            ):  # 1-Lipschitz
                return self._free(centre, c, keep_clear=True)
        # One call answers both "is there a contact" and, through the predicted projected position
        # (the centre plus the last deflection), "could there be a second one": distance is
        # 1-Lipschitz, so dist(x) >= dist(predicted) - |x - predicted|.
        if self.contacts:
            t, lc = self._tip, self._last_centre
            predicted = [c[0] + t[0] - lc[0], c[1] + t[1] - lc[1], c[2] + t[2] - lc[2]]
        else:
            predicted = c
        (d, n), (d_pred, _) = self.surface.closest_scalar(c, predicted)
        amplitude = self._lay[0]
        reach = r + amplitude  # no contact beyond the lay's highest crest
        if d >= reach - 1e-12:
            self._clear_at = (c, d - reach - 1e-9)
            return self._free(centre, c)
        depth = r + self._lay_height(c, d, n) - d
        if depth <= 1e-12:  # between crests of the lay, clear of the surface
            self._clear_at = None
            return self._free(centre, c)
        x = [c[0] + depth * n[0], c[1] + depth * n[1], c[2] + depth * n[2]]
        contacts = [(x, n, depth)]
        gap = math.sqrt(
            (x[0] - predicted[0]) ** 2 + (x[1] - predicted[1]) ** 2 + (x[2] - predicted[2]) ** 2
        )
        if d_pred - gap < reach - SECOND_CONTACT_TOL_MM:
            for _ in range(MAX_PROJECTIONS - 1):  # alternating projections: corners, edges
                ((d, n),) = self.surface.closest_scalar(x)
                depth = r + self._lay_height(x, d, n) - d
                if depth <= 1e-12:
                    break
                x = [x[0] + depth * n[0], x[1] + depth * n[1], x[2] + depth * n[2]]
                _add_contact(contacts, x, n, depth)
        self._clear_at = None
        previous, self._tip, self._last_centre = self._tip, x, c
        self.contacts = [
            (np.array([p[0] - r * m[0], p[1] - r * m[1], p[2] - r * m[2]]), np.array(m), dep)
            for p, m, dep in contacts
        ]
        deepest = max(contacts, key=lambda item: item[2])
        self._deepest_normal = deepest[1]
        k = self.probe.stiffness_n_mm
        f = [k * (x[0] - c[0]), k * (x[1] - c[1]), k * (x[2] - c[2])]
        fn = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        mu = self._friction_at(deepest[0], deepest[1], r) if self._regions else self.cfg.friction
        if fn > 0 and mu:
            nx, ny, nz = f[0] / fn, f[1] / fn, f[2] / fn
            v = [
                (x[0] - previous[0]) / self._dt,
                (x[1] - previous[1]) / self._dt,
                (x[2] - previous[2]) / self._dt,
            ]
            vn = v[0] * nx + v[1] * ny + v[2] * nz
            vt = [v[0] - vn * nx, v[1] - vn * ny, v[2] - vn * nz]
            speed = math.sqrt(vt[0] * vt[0] + vt[1] * vt[1] + vt[2] * vt[2])
            if speed > 1e-6:
                drag = mu * fn / speed
                f = [f[0] - drag * vt[0], f[1] - drag * vt[1], f[2] - drag * vt[2]]
        self.contact_force_world_n = np.array(f)
        return self.contact_force_world_n

    def _lay_height(self, c: list[float], d: float, n) -> float:
        """The lay's height (`[cell.texture]`) at the mesh point nearest c (d from it along n)."""
        amplitude, (ux, uy, uz) = self._lay
        if not amplitude:
            return 0.0
        q = (c[0] - d * n[0]) * ux + (c[1] - d * n[1]) * uy + (c[2] - d * n[2]) * uz
        return amplitude * math.sin(q)

    def _friction_at(self, tip: list[float], normal, r: float) -> float:
        """The friction coefficient where the tip (centre `tip`) touches along `normal`: the
        first of the job's friction regions that holds the contact point, else `friction`."""
        p = (tip[0] - r * normal[0], tip[1] - r * normal[1], tip[2] - r * normal[2])
        for lo, hi, mu in self._regions:
            if lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1] and lo[2] <= p[2] <= hi[2]:
                return mu
        return self.cfg.friction

    def _free(self, centre: np.ndarray, c: list[float], keep_clear: bool = False) -> np.ndarray:
        """No contact: the tip sits at the centre."""
        self._tip = c
        if not keep_clear:
            self._last_centre = c
        self.contacts = []
        self.contact_force_world_n = np.zeros(3)
        return self.contact_force_world_n

    def _next_wrench(self, force_world: np.ndarray) -> Wrench:
        f = self.faults
        silent = f.ft_silent_after_s is not None and self._t >= f.ft_silent_after_s
        if silent or (f.ft_dropout_prob and self._uniform("dropout") < f.ft_dropout_prob):
            return Wrench(
                self._wrench.force_n, self._wrench.torque_nmm, self._wrench.t_s, fresh=False
            )
        if f.ft_nan_prob and self._uniform("nan") < f.ft_nan_prob:
            raise SensorFault(f"F/T sample at t = {self._t:.3f} s is NaN")
        torque_world = (0.0, 0.0, 0.0)
        if self.contacts:
            n = self._deepest_normal
            # lever from the sensor origin to the contact point on the tip sphere (scalar: per
            # cycle)
            (sx, sy, sz), r = self._frame()[2], self.probe.tip_radius_mm
            lx, ly, lz = sx - r * n[0], sy - r * n[1], sz - r * n[2]
            fx, fy, fz = force_world.tolist()
            torque_world = (ly * fz - lz * fy, lz * fx - lx * fz, lx * fy - ly * fx)
        w = self._sample_wrench(force_world, torque_world)
        if f.ft_spike_prob and self._uniform("spike") < f.ft_spike_prob:
            direction = self._normal("spike", 3)
            spike = f.ft_spike_n * direction / norm3(direction)
            w = Wrench(w.force_n + spike, w.torque_nmm, w.t_s)
        return w

    def _frame(self) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float], np.ndarray]:
        """Per tool orientation: the 6x6 world-to-sensor map, the constant wrench (bias + tool
        gravity), the stylus vector (sensor origin to tip centre, world) and the TCP offset in the
        world; recomputed when the orientation changes, so a sample costs one small product."""
        key = self._rotation.tobytes()
        if self._frame_key != key:
            rt = self._rotation.T
            rotate = np.zeros((6, 6))
            rotate[:3, :3] = rotate[3:, 3:] = rt
            constant = np.r_[self._force_bias, self._torque_bias]
            if self.cfg.gravity and self.probe.mass_kg:
                weight = rt @ (self.probe.mass_kg * GRAVITY_M_S2 * DOWN)
                constant += np.r_[weight, cross3(self._com, weight)]
            self._frame_cache = (
                rotate,
                constant,
                tuple((self._rotation @ self._stylus).tolist()),
                self._rotation @ self._tcp_offset,
            )
            self._frame_key = key
        return self._frame_cache

    def _sample_wrench(self, force_world, torque_world) -> Wrench:
        rotate, constant, _, _ = self._frame()
        w6 = self._w6
        w6[:3], w6[3:] = force_world, torque_world  # np.r_ costs ~15 µs, np.concatenate ~1 µs
        w = rotate @ w6
        w += constant
        if self._noise6 is not None:
            w += self._noise6 * self._normal("ft", 6)
        return Wrench(w[:3], w[3:], self._t)

    def _arm_noise(self) -> np.ndarray:
        """The next AR(1) repeatability sample, n_k = a·n_(k-1) + s·e_k, filtered a block at a
        time."""
        block, i = self._blocks.get("arm", (None, NOISE_BLOCK))
        if block is None or i >= len(block):
            from scipy.signal import lfilter

            e = self._rng_for("arm").standard_normal(NOISE_BLOCK * 3).reshape(NOISE_BLOCK, 3)
            zi = (self._noise_k * self._noise)[None, :]
            block, _ = lfilter([self._noise_scale], [1.0, -self._noise_k], e, axis=0, zi=zi)
            i = 0
        self._blocks["arm"] = (block, i + 1)
        return block[i]

    # Random draws come from per-purpose blocks: faster than one call per cycle, and a fault
    # switched on does not shift the noise stream of the others.
    def _normal(self, key: str, n: int) -> np.ndarray:
        return self._draw(key, n, self._rng_for(key).standard_normal)

    def _uniform(self, key: str) -> float:
        return float(self._draw(key, 1, self._rng_for(key).random)[0])

    def _rng_for(self, key: str) -> np.random.Generator:
        if key not in self._gens:
            self._gens[key] = np.random.default_rng([self._seed, zlib.crc32(key.encode())])
        return self._gens[key]

    def _draw(self, key: str, n: int, sampler) -> np.ndarray:
        block, i = self._blocks.get(key, (None, NOISE_BLOCK))
        if block is None or i + n > len(block):
            block, i = sampler(NOISE_BLOCK * n), 0
        self._blocks[key] = (block, i + n)
        return block[i : i + n]
