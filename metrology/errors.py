"""The exception types every part of metrology raises, and the exit code each maps to."""

from __future__ import annotations


class MetrologyError(Exception):
    """Root of every error metrology raises on purpose; its message is meant for the user."""

    exit_code = 1


class JobError(MetrologyError):
    """A job, probe or calibration file is unreadable or invalid.

    ``problems`` holds one line per problem, each already prefixed with the file name, in the
    form ``jobs/x.toml: features[2].tol_plus_mm: must be > 0 (got -0.01)``.
    """

    exit_code = 1

    def __init__(self, problems: list[str] | str):
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__("\n".join(self.problems))


class CalibrationError(MetrologyError):
    """A calibration routine could not produce a trustworthy record, or a required one is
    missing."""

    exit_code = 1


class CellError(MetrologyError):
    """The cell (simulated or real) reported a fault: sensor dropout, rejected setpoint, stall."""

    exit_code = 5


class SafetyStop(MetrologyError):
    """Motion was stopped by the safety layer (force limit, workspace, velocity)."""

    exit_code = 4


class StaleSensor(SafetyStop):
    """No fresh F/T sample came for longer than `[motion] ft_stale_s`: the arm was stopped, since
    it cannot feel a contact without one."""


class DeadlineMissed(SafetyStop):
    """The servo loop of a real-time run missed its period too many cycles in a row: the arm
    would no longer get a setpoint each period, so it was stopped."""


EXIT_USAGE = 2
EXIT_UNEXPECTED = 3
EXIT_PART_FAIL = 6  # `run --fail-exit-code`: the part failed (4, 5: safety stop, cell fault)
EXIT_PART_UNPROVEN = 7  # ... or is indeterminate or not measured: not shown to conform
EXIT_INTERRUPTED = 130


class NotMeasurable(MetrologyError):
    """A feature cannot be measured on the surface there is: too few points in its region, or its
    fit failed. The run records it as `not_measured` with this message; it does not stop a run."""


class SensorFault(CellError):
    """The F/T sensor delivered an unusable sample (NaN or infinite values)."""


class SetpointRejected(CellError):
    """The arm controller refused a setpoint."""


class ArmStalled(CellError):
    """The arm stopped following its setpoints (tracking error beyond tolerance)."""


class ControllerFault(CellError):
    """The arm's controller reported an error (its code and what the maker says it means): it
    stopped the arm itself."""


class ConnectionLost(CellError):
    """The connection to the arm's controller or to the F/T sensor broke mid-run."""


class StartInContact(CellError):
    """The cell could not open at its start position: the probe is (or came) in contact there."""
