"""The cell a job names: the simulated one, or a UFACTORY xArm."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from metrology.cell.base import Cell
from metrology.cell.kinematics import ArmModel
from metrology.cell.sim import SimCell
from metrology.cell.xarm import XArmCell
from metrology.config import Job

if TYPE_CHECKING:
    import trimesh


def open_cell(
    job: Job,
    start_mm: np.ndarray,
    rng: np.random.Generator,
    mesh: trimesh.Trimesh,
    arm_model: ArmModel | None = None,
) -> Cell:
    """The job's cell with the probe centre at `start_mm`.

    Parameters
    ----------
    job : the loaded job ([cell] picks the backend and its physics).
    start_mm : (3,) probe-centre start position (mm), in free space.
    rng : the random stream of the simulated cell's noise and faults.
    mesh : the part the simulated probe touches (mm).
    arm_model : the kinematic model a jointed arm is commanded with (an arm calibration
        record's); None: its nominal one.
    """
    if job.cell.backend == "xarm":  # the arm moves to start_mm; rng and mesh are the sim's
        return XArmCell(job.cell, job.probe_spec, job.motion.control_period_s, start_mm, arm_model)
    return SimCell(
        mesh,
        job.probe_spec,
        job.cell,
        job.motion.control_period_s,
        start_mm,
        rng,
        arm_model=arm_model,
    )
