"""The interface every cell backend (simulated, xArm, replay) implements and the runner drives."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import NamedTuple

import numpy as np

from metrology.errors import CellError

# Gravity in the cell frame: -z. In m/s², so that mass (kg) times it is a force in N.
GRAVITY_M_S2 = 9.80665
DOWN = np.array([0.0, 0.0, -1.0])
# Tool z axis points from the sensor to the tip; the default tool looks straight down.
TOOL_DOWN = np.diag([1.0, -1.0, -1.0])


class Wrench(NamedTuple):
    """One F/T sample in the sensor frame.

    force_n : (3,) N; torque_nmm : (3,) N·mm; t_s : sample time (arm clock);
    fresh : False when the sensor delivered no new sample this cycle (the last one is repeated).
    """

    force_n: np.ndarray
    torque_nmm: np.ndarray
    t_s: float
    fresh: bool = True


class Cell(ABC):
    """A position-controlled arm with a probe on a 6-axis F/T sensor.

    One `command` is one control cycle: the setpoint is taken, the arm moves, time advances by
    `control_period_s`, and a new wrench sample becomes readable. Faults raise the CellError
    subclasses of `metrology.errors`. A `realtime` cell (real hardware) keeps its own wall
    clock: the caller paces its commands at the period (`control.servo.ServoLoop`).
    """

    realtime = False

    @property
    @abstractmethod
    def control_period_s(self) -> float: ...

    @property
    @abstractmethod
    def time_s(self) -> float:
        """Arm time since the cell was opened (s)."""

    @abstractmethod
    def read_pose(self) -> np.ndarray:
        """Reported tool-centre pose, tcp2base (4, 4), translation in mm."""

    @abstractmethod
    def read_wrench(self) -> Wrench:
        """The newest F/T sample (sensor frame)."""

    @abstractmethod
    def command(self, position_mm: np.ndarray) -> None:
        """Stream the tool-centre setpoint (3,) mm for the next control cycle."""

    @abstractmethod
    def stop(self) -> None:
        """Stop all motion; later commands raise CellError."""

    def orient(self, rotation: np.ndarray) -> None:
        """Turn the tool to a new orientation (3, 3) at its current position (for F/T
        calibration)."""
        raise CellError(f"{type(self).__name__} cannot change the tool orientation")

    def read_joints(self) -> np.ndarray:
        """The arm's joint angles (6,) rad (for kinematic calibration)."""
        raise CellError(
            f"{type(self).__name__} does not report joint angles (set [cell.arm] model)"
        )

    def describe(self) -> str:
        """The backend as results.json's `cell` names it ("sim": the simulated cell)."""
        return "sim"

    def ft_out_of_order(self) -> int:
        """F/T samples the sensor's driver dropped for arriving after a newer one."""
        return 0

    def link_figures(self) -> dict:
        """A real-time backend's figures of its link for the run's servo stats (the round trip
        of a setpoint to the controller); none for a cell without one."""
        return {}

    def close(self) -> None:
        """Release the cell (default: stop)."""
        self.stop()

    @property
    def tool_rotation(self) -> np.ndarray:
        """Rotation of the tool frame in the base frame (3, 3)."""
        return self.read_pose()[:3, :3]
