"""The cell: the Cell interface every backend implements, the simulated cell, arm kinematics."""

from metrology.cell.base import DOWN, GRAVITY_M_S2, TOOL_DOWN, Cell, Wrench
from metrology.cell.factory import open_cell
from metrology.cell.kinematics import (
    HOME_DEG,
    PARAMETERS,
    ArmModel,
    KinematicArm,
    base_pose,
    kinematic_arm,
    rigid_residuals,
    true_minus_nominal,
)
from metrology.cell.sim import SimCell

__all__ = [
    "DOWN",
    "GRAVITY_M_S2",
    "HOME_DEG",
    "PARAMETERS",
    "TOOL_DOWN",
    "ArmModel",
    "Cell",
    "KinematicArm",
    "SimCell",
    "Wrench",
    "base_pose",
    "kinematic_arm",
    "open_cell",
    "rigid_residuals",
    "true_minus_nominal",
]
