"""The simulated cell: a compliant spherical tip on an F/T sensor, carried by an arm, touching a mesh.

Contact: the commanded tip centre is projected onto the free space {x : dist(x, part) >= r}
(alternating projections, so a sphere in a corner is pushed off each face); the deflection from
the commanded centre to the projection, times the probe stiffness, is the normal force. Coulomb
friction mu*F_n opposes the tip's tangential velocity. Tangential compliance (stick) is not
modelled. The sensor adds tool gravity, bias and Gaussian noise; the arm reports its setpoint plus
AR(1) repeatability noise, while the true tip sits at the setpoint plus an unknown TCP offset.
"""

from __future__ import annotations

import math
import zlib

import numpy as np

from metrology.cell import Cell, Wrench
from metrology.errors import CellError, SensorFault, SetpointRejected

GRAVITY_MM_S2 = 9.80665
DOWN = np.array([0.0, 0.0, -1.0])
# Tool z axis points from the sensor to the tip; the default tool looks straight down.
TOOL_DOWN = np.diag([1.0, -1.0, -1.0])
NOISE_BLOCK = 4096
REPEATABILITY_TAU_S = 0.2  # correlation time of the arm's position noise
MAX_PROJECTIONS = 8
# A second contact shallower than this may go unseen for a cycle (<= k * 2 µm = 2 mN at 1 N/mm,
# a tenth of the sensor noise); it is what lets most cycles skip the second query.
SECOND_CONTACT_TOL_MM = 0.002


def cross3(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~50 µs a call in the control loop)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def norm3(v) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


class MeshSurface:
    """Closest-point queries on a triangle mesh (Open3D RaycastingScene), refined in float64."""

    def __init__(self, mesh):
        import open3d as o3d

        self._o3d = o3d
        self.vertices = np.asarray(mesh.vertices, dtype=np.float64)
        self.faces = np.asarray(mesh.faces, dtype=np.int64)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(self.vertices.astype(np.float32)),
                                 o3d.core.Tensor(self.faces.astype(np.uint32)))
        tri = self.vertices[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.face_normals = n / np.linalg.norm(n, axis=1, keepdims=True)
        self.face_offsets = np.einsum("ij,ij->i", self.face_normals, tri[:, 0])
        # Query buffers shared with Open3D: building a tensor per call costs more than the query.
        self._buffers = {m: np.zeros((m, 3), dtype=np.float32) for m in (1, 2)}
        self._queries = {m: o3d.core.Tensor.from_numpy(b) for m, b in self._buffers.items()}

    def closest(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Unsigned distance from x (3,) to the surface and the unit direction surface -> x."""
        return self.closest_many(x)[0]

    def closest_many(self, *xs: np.ndarray) -> list[tuple[float, np.ndarray]]:
        """`closest` for one or two points in one Open3D call."""
        buf = self._buffers[len(xs)]
        for row, x in zip(buf, xs, strict=True):
            row[:] = x
        hit = self.scene.compute_closest_points(self._queries[len(xs)])
        uvs, faces, points = hit["primitive_uvs"].numpy(), hit["primitive_ids"].numpy(), hit["points"].numpy()
        out = []
        for x, (u, v), face, point in zip(xs, uvs.tolist(), faces.tolist(), points, strict=True):
            if u > 1e-4 and v > 1e-4 and u + v < 1 - 1e-4:
                # Interior of a face: the exact float64 plane distance (Open3D works in float32).
                n = self.face_normals[face]
                d = float(n @ x - self.face_offsets[face])
                out.append((abs(d), n if d >= 0 else -n))
                continue
            delta = x - point.astype(np.float64)
            d = norm3(delta)
            out.append((d, delta / d if d > 0 else self.face_normals[face]))
        return out

    def distances(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distances (n,) of many points (float32 precision)."""
        query = self._o3d.core.Tensor(np.asarray(points, dtype=np.float32))
        return self.scene.compute_distance(query).numpy().astype(np.float64)


SAME_CONTACT_COS = math.cos(math.radians(10.0))


def _add_contact(contacts: list, point: np.ndarray, normal: np.ndarray, depth: float) -> None:
    """Neighbouring facets of one curved face are one contact; only distinct normals add one."""
    for i, (p, n, dep) in enumerate(contacts):
        if float(n @ normal) > SAME_CONTACT_COS:
            contacts[i] = (p, n, dep + depth)
            return
    contacts.append((point, normal, depth))


class SimCell(Cell):
    """The embedded simulated cell; deterministic for a given rng seed."""

    def __init__(self, mesh, probe, cell_cfg, control_period_s: float, start_mm, rng: np.random.Generator,
                 rotation: np.ndarray | None = None):
        self.surface = MeshSurface(mesh)
        self.probe = probe
        self.cfg = cell_cfg
        self.faults = cell_cfg.faults
        self._dt = float(control_period_s)
        self._seed = int(rng.integers(2**63))
        self._gens: dict[str, np.random.Generator] = {}
        self._rotation = TOOL_DOWN.copy() if rotation is None else np.asarray(rotation, dtype=np.float64)
        self._tcp_offset = np.asarray(cell_cfg.tcp_offset_mm, dtype=np.float64)
        self._force_bias = np.asarray(cell_cfg.force_bias_n, dtype=np.float64)
        self._torque_bias = np.asarray(cell_cfg.torque_bias_nmm, dtype=np.float64)
        self._com = np.asarray(probe.com_mm, dtype=np.float64)
        self._stylus = np.array([0.0, 0.0, probe.stylus_length_mm])
        self._frame_key = None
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
        self._clear_at = None  # (position, clearance): no contact while within clearance of it
        self.tip_mm = self.true_position_mm.copy()
        self._last_centre = self.tip_mm.copy()
        self.contacts: list[tuple[np.ndarray, np.ndarray, float]] = []  # (point, normal, depth)
        self.contact_force_world_n = np.zeros(3)
        self._wrench = self._sample_wrench(np.zeros(3), np.zeros(3))
        self.update_contact(self.true_position_mm)
        if self.contacts:
            raise CellError(f"start position {self._setpoint.round(3).tolist()} mm is in contact with the part")

    # --- the Cell interface ---------------------------------------------------------

    @property
    def control_period_s(self) -> float:
        return self._dt

    @property
    def time_s(self) -> float:
        return self._t

    def read_pose(self) -> np.ndarray:
        pose = self._pose.copy()
        pose[:3, 3] = self._setpoint + self._noise
        return pose

    def read_wrench(self) -> Wrench:
        return self._wrench

    def command(self, position_mm) -> None:
        if self._stopped:
            raise CellError("the cell is stopped; no further setpoints are accepted")
        f = self.faults
        if f.setpoint_reject_prob and self._uniform("reject") < f.setpoint_reject_prob:
            raise SetpointRejected(f"setpoint {np.round(position_mm, 3).tolist()} mm rejected at t = {self._t:.3f} s")
        self._t += self._dt
        if f.stall_after_s is None or self._t < f.stall_after_s:
            self._setpoint = np.asarray(position_mm, dtype=np.float64).copy()
        if self.cfg.repeatability_mm:
            self._noise = self._noise_k * self._noise + self._noise_scale * self._normal("arm", 3)
        force = self.update_contact(self.true_position_mm)
        self._wrench = self._next_wrench(force)

    def stop(self) -> None:
        self._stopped = True

    def orient(self, rotation: np.ndarray) -> None:
        """The simulated arm turns the tool instantly (a real backend moves its joints)."""
        rotation = np.asarray(rotation, dtype=np.float64)
        if rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9):
            raise ValueError(f"rotation: expected a (3, 3) rotation matrix, got shape {rotation.shape}")
        self._rotation = rotation.copy()
        self._pose[:3, :3] = rotation

    # --- physics --------------------------------------------------------------------

    @property
    def true_position_mm(self) -> np.ndarray:
        """Where the arm really holds the tip centre (setpoint + the TCP offset it does not know)."""
        return self._setpoint + self._rotation @ self._tcp_offset

    def update_contact(self, centre: np.ndarray) -> np.ndarray:
        """Solve the contact for an arm-held tip centre; returns the contact force on the tip (world, N)."""
        r = self.probe.tip_radius_mm
        previous_tip = self.tip_mm
        if self._clear_at is not None:
            at, clearance = self._clear_at
            if norm3(centre - at) < clearance:  # distance is 1-Lipschitz
                self.tip_mm, self.contacts = centre.copy(), []
                self.contact_force_world_n = np.zeros(3)
                return self.contact_force_world_n
        # One call answers both "is there a contact" and, through the predicted projected position
        # (the centre plus the last deflection), "could there be a second one": distance is
        # 1-Lipschitz, so dist(x) >= dist(predicted) - |x - predicted|.
        predicted = centre + (self.tip_mm - self._last_centre) if self.contacts else centre
        (d, n), (d_pred, _) = self.surface.closest_many(centre, predicted)
        if d >= r - 1e-12:
            self._clear_at = (centre.copy(), d - r - 1e-9)
            self.tip_mm, self.contacts, self._last_centre = centre.copy(), [], centre.copy()
            self.contact_force_world_n = np.zeros(3)
            return self.contact_force_world_n
        depth = r - d
        x = centre + depth * n
        contacts = [(x - r * n, n, depth)]
        if d_pred - norm3(x - predicted) < r - SECOND_CONTACT_TOL_MM:
            for _ in range(MAX_PROJECTIONS - 1):  # alternating projections: corners, edges
                d, n = self.surface.closest(x)
                if d >= r - 1e-12:
                    break
                depth = r - d
                x = x + depth * n
                _add_contact(contacts, x - r * n, n, depth)
        self._last_centre = centre.copy()
        if contacts:
            self._clear_at = None
        self.tip_mm, self.contacts = x, contacts
        deflection = x - centre
        force = self.probe.stiffness_n_mm * deflection
        fn = norm3(force)
        if fn > 0 and self.cfg.friction:
            normal = force / fn
            v = (x - previous_tip) / self._dt
            vt = v - (v @ normal) * normal
            speed = norm3(vt)
            if speed > 1e-6:
                force = force - self.cfg.friction * fn * vt / speed
        self.contact_force_world_n = force
        return force

    def _next_wrench(self, force_world: np.ndarray) -> Wrench:
        f = self.faults
        if f.ft_dropout_prob and self._uniform("dropout") < f.ft_dropout_prob:
            return Wrench(self._wrench.force_n, self._wrench.torque_nmm, self._wrench.t_s, fresh=False)
        if f.ft_nan_prob and self._uniform("nan") < f.ft_nan_prob:
            raise SensorFault(f"F/T sample at t = {self._t:.3f} s is NaN")
        torque_world = np.zeros(3)
        if self.contacts:
            deepest = max(self.contacts, key=lambda c: c[2])
            # lever from the sensor origin to the contact point on the tip sphere
            lever = self._frame()[2] - self.probe.tip_radius_mm * deepest[1]
            torque_world = cross3(lever, force_world)
        w = self._sample_wrench(force_world, torque_world)
        if f.ft_spike_prob and self._uniform("spike") < f.ft_spike_prob:
            direction = self._normal("spike", 3)
            spike = f.ft_spike_n * direction / norm3(direction)
            w = Wrench(w.force_n + spike, w.torque_nmm, w.t_s)
        return w

    def _frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per tool orientation: the 6x6 world-to-sensor map, the constant wrench (bias + tool
        gravity) and the stylus vector (sensor origin to tip centre, world); recomputed when the
        orientation changes, so a sample costs one small product."""
        key = self._rotation.tobytes()
        if self._frame_key != key:
            rt = self._rotation.T
            rotate = np.zeros((6, 6))
            rotate[:3, :3] = rotate[3:, 3:] = rt
            constant = np.r_[self._force_bias, self._torque_bias]
            if self.cfg.gravity and self.probe.mass_kg:
                weight = rt @ (self.probe.mass_kg * GRAVITY_MM_S2 * DOWN)
                constant += np.r_[weight, cross3(self._com, weight)]
            self._frame_cache = (rotate, constant, self._rotation @ self._stylus)
            self._frame_key = key
        return self._frame_cache

    def _sample_wrench(self, force_world: np.ndarray, torque_world: np.ndarray) -> Wrench:
        rotate, constant, _ = self._frame()
        w = rotate @ np.concatenate((force_world, torque_world)) + constant  # np.r_ costs ~15 µs
        if self._noise6 is not None:
            w += self._noise6 * self._normal("ft", 6)
        return Wrench(w[:3], w[3:], self._t)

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
        return block[i:i + n]
