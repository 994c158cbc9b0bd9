"""The part coordinate system of an I++ DME session (SetCsyTransformation, SetCoordSystem).

A client aligns the part in its own software and tells the server where the part's coordinate
system lies in the machine's: `SetCsyTransformation(PartCsy, X0, Y0, Z0, Theta, Psi, Phi)`, then
`SetCoordSystem(PartCsy)`; from then on every coordinate it sends (GoTo, PtMeas, the scans) and
every one it gets back (Get, the measured points, their IJK) is in the part's system.

The standard's transformation from the machine's coordinates p to the part's p' is
p' = R (p − t), t = (X0, Y0, Z0) the part's origin in machine coordinates and R the product of
three rotations of the axes, Phi about z, Theta about x, Psi about z: R = Rz'(Phi) Rx'(Theta)
Rz'(Psi). A rotation of the axes by an angle is the rotation of the vectors by minus it, so the
part-to-machine rotation Rᵀ is, in the vectors' usual sense, Rz(Psi) Rx(Theta) Rz(Phi): the
intrinsic z-x-z Euler angles (Psi, Theta, Phi). Theta lies in [0, 180]° (outside: 1007); Psi and
Phi are taken modulo 360.

The cell itself (its box, the session's points.csv) stays in machine coordinates: the session's
record keeps the part system set, with the time, so every point can be read in either.

Named systems (SaveActiveCoordSystem, LoadCoordSystem, Save/GetNamedCsyTransformation, …) are
kept by the server in one JSON file beside its sessions, so they outlive a session and a restart,
as the standard asks.
"""

from __future__ import annotations

import json
import threading
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from metrology.files import atomic_write_text, utc_now

MACHINE, PART = "MachineCsy", "PartCsy"


@dataclass(frozen=True)
class CsyTransformation:
    """Where the part's coordinate system lies in the machine's (mm, degrees)."""

    x0: float = 0.0
    y0: float = 0.0
    z0: float = 0.0
    theta: float = 0.0
    psi: float = 0.0
    phi: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "psi", self.psi % 360.0)
        object.__setattr__(self, "phi", self.phi % 360.0)
        angles = [self.psi, self.theta, self.phi]  # once: every point of a scan goes through it
        rotation = Rotation.from_euler("ZXZ", angles, degrees=True).as_matrix()
        object.__setattr__(self, "_rotation", rotation)

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3): part directions to machine directions."""
        return self._rotation  # type: ignore[attr-defined]

    @property
    def origin(self) -> np.ndarray:
        return np.array([self.x0, self.y0, self.z0])

    def to_machine(self, point) -> np.ndarray:
        return self.rotation @ np.asarray(point, dtype=np.float64) + self.origin

    def to_part(self, point) -> np.ndarray:
        return self.rotation.T @ (np.asarray(point, dtype=np.float64) - self.origin)

    def direction_to_machine(self, vector) -> np.ndarray:
        return self.rotation @ np.asarray(vector, dtype=np.float64)

    def direction_to_part(self, vector) -> np.ndarray:
        return self.rotation.T @ np.asarray(vector, dtype=np.float64)

    def values(self) -> tuple[float, ...]:
        """X0, Y0, Z0, Theta, Psi, Phi: as GetCsyTransformation answers them."""
        return (self.x0, self.y0, self.z0, self.theta, self.psi, self.phi)


IDENTITY = CsyTransformation()


@dataclass
class ClientFrame:
    """The coordinate system the client works in: the machine's, or the part's as placed."""

    active: str = MACHINE
    part: CsyTransformation = IDENTITY

    @property
    def _placed(self) -> CsyTransformation:
        return self.part if self.active == PART else IDENTITY

    def point_in(self, point) -> np.ndarray:
        """A client's point in machine coordinates."""
        return self._placed.to_machine(point)

    def direction_in(self, vector) -> np.ndarray:
        return self._placed.direction_to_machine(vector)

    def point_out(self, point) -> np.ndarray:
        """A machine point in the client's coordinates."""
        return self._placed.to_part(point)

    def direction_out(self, vector) -> np.ndarray:
        return self._placed.direction_to_part(vector)


class CsyStore:
    """The server's named part coordinate systems, in a JSON file (None: for this process only):
    {name: {x0, y0, z0, theta, psi, phi, saved_utc}}."""

    def __init__(self, path: Path | None):
        self.path = path
        self._lock = threading.Lock()
        self._named: dict[str, dict] = {}
        if path is not None and path.is_file():
            self._named = json.loads(path.read_text(encoding="utf-8"))

    def names(self) -> list[str]:
        with self._lock:
            return sorted(self._named)

    def get(self, name: str) -> CsyTransformation | None:
        with self._lock:
            entry = self._named.get(name)
        if entry is None:
            return None
        return CsyTransformation(*(entry[k] for k in ("x0", "y0", "z0", "theta", "psi", "phi")))

    def save(self, name: str, csy: CsyTransformation) -> None:
        with self._lock:
            self._named[name] = asdict(csy) | {"saved_utc": utc_now().isoformat()}
            self._write()

    def delete(self, name: str) -> bool:
        with self._lock:
            if self._named.pop(name, None) is None:
                return False
            self._write()
            return True

    def _write(self) -> None:
        if self.path is not None:
            atomic_write_text(self.path, json.dumps(self._named, indent=2) + "\n")
