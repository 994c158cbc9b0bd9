"""The job runner: from a job file to a run directory (exploration lands with its own issue)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from metrology import __version__
from metrology.errors import MetrologyError
from metrology.job import Job, job_to_toml
from metrology.results import RunResults
from metrology.store import RunDirectory, utc_now

# Stages of a run that do not exist yet; each is named in results.json and on the terminal.
MISSING_STAGES = [
    "exploration (planner + ER-GPIS; the exploration issue)",
    "measurement (the measurement issue)",
    "report (the report issue)",
]


@dataclass(frozen=True)
class RunOutcome:
    run_dir: RunDirectory
    results: RunResults


class IncompleteRun(MetrologyError):
    """The run could not produce a measured result; what it wrote is kept in the run directory."""

    def __init__(self, message: str, run_dir: RunDirectory):
        super().__init__(message)
        self.run_dir = run_dir


def run_job(job: Job, out: str | Path | None = None, runs_root: str | Path = "runs") -> RunOutcome:
    """Create the run directory, record the resolved job, and carry out every stage that exists."""
    run_dir = RunDirectory.create(job.name, out, runs_root)
    log = run_dir.open_log()
    log.info("metrology %s: job %s from %s", __version__, job.name, job.source)
    run_dir.write_text("job.toml", job_to_toml(job))
    run_dir.write_text("probe.toml", Path(job.probe.file).read_text(encoding="utf-8"))
    results = RunResults(
        run_id=run_dir.run_id, job_name=job.name, part_name=job.part.name or job.part.generator or "",
        part_serial=job.part_serial, operator=job.operator, seed=job.seed,
        started_utc=utc_now().isoformat(), software_version=__version__,
        status="incomplete", missing=list(MISSING_STAGES),
        message="nothing was inspected: the exploration runner is not implemented yet",
    )
    run_dir.write_results(results)
    for stage in MISSING_STAGES:
        log.warning("not yet produced: %s", stage)
    raise IncompleteRun(
        f"{run_dir.path}: {results.message}; wrote job.toml, probe.toml, run.log, results.json "
        f"(status 'incomplete')",
        run_dir,
    )
