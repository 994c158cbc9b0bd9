"""Running a job: the runner, what it records while exploring, and the measured surface."""

from metrology.run.reconstruction import (
    MeasuredSurface,
    Reconstruction,
    measured_surface,
    surface_metrics,
)
from metrology.run.recorder import TRACE_COLUMNS, Checkpoint, Recorder
from metrology.run.runner import RunFailed, RunInterrupted, RunOutcome, run_job

__all__ = [
    "TRACE_COLUMNS",
    "Checkpoint",
    "MeasuredSurface",
    "Reconstruction",
    "Recorder",
    "RunFailed",
    "RunInterrupted",
    "RunOutcome",
    "measured_surface",
    "run_job",
    "surface_metrics",
]
