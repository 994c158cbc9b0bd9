"""Re-evaluation (issue 18): a finished run's part measured again — new or changed [[features]],
[[alignments]], [measure] rules — from its checkpoint, with today's code, without probing again,
as CMM software recalculates a program on stored points. The result is a run directory of its
own, which names the run it came from."""

from __future__ import annotations

import json
import shutil
import time
import tomllib
import uuid
from pathlib import Path

import numpy as np

from metrology import __version__
from metrology.calibration import CalibrationInUse
from metrology.config import Job, job_to_toml, load_job
from metrology.errors import MetrologyError
from metrology.gpis import ERGPIS
from metrology.measure import checked_reference, job_warnings
from metrology.outputs import ResultsDatabase, RunDirectory
from metrology.results import RunResults
from metrology.run.progress import stage
from metrology.run.recorder import sensing_of
from metrology.run.runner import Run, RunOutcome, _flat, provenance

# what a re-evaluation takes from the new job; everything else (the part, the probe, the cell, the
# exploration that made the points, the GP that holds them) is the source run's
FROM_THE_JOB = ("name", "features", "alignments", "measure", "surface", "report")
COPIED = ("checkpoint.npz", "trace.parquet")  # the source's probing, kept with its re-evaluation


def reevaluate(
    source: str | Path,
    job: Job,
    out: str | Path | None = None,
    runs_root: str | Path = "runs",
    db: str | Path | None = None,
    progress: bool = True,
) -> RunOutcome:
    """Measure `job`'s features on the run in `source` again, into a new run directory (`out`,
    or runs/<job name>/<UTC time>/): refused, naming what differs, when the job's part or probe
    is not the run's; the run's tip radius and calibration as it applied them."""
    source_dir = RunDirectory(source)
    saved, saved_results = _source_run(source_dir)
    _check_same_part_and_probe(job, saved, source_dir)
    drawing = {
        k: getattr(job, k) for k in ("drawing_number", "drawing_revision") if getattr(job, k)
    }
    effective = saved.model_copy(update={k: getattr(job, k) for k in FROM_THE_JOB} | drawing).bound(
        job.source, saved.probe_spec
    )
    mesh = checked_reference(effective)
    if db is not None:
        with ResultsDatabase(db) as database:
            database.check_writable()
    run_dir = RunDirectory.create(effective.name, out, runs_root)
    run_dir.check_writable()
    for name in COPIED:
        if source_dir.file(name).is_file():
            shutil.copy2(source_dir.file(name), run_dir.file(name))
    run_dir.write_text("job.toml", job_to_toml(effective))
    run_dir.write_text("probe.toml", source_dir.file("probe.toml").read_text(encoding="utf-8"))
    log = run_dir.open_log()
    source_uuid = saved_results.get("run_uuid", "")
    log.info(
        "metrology %s: re-evaluation of run %s (%s) by job %s from %s",
        __version__,
        source_uuid,
        source_dir.path,
        job.name,
        job.source,
    )
    started = time.perf_counter()
    results = RunResults(
        run_id=run_dir.run_id,
        job_name=effective.name,
        part_name=saved_results.get("part_name", ""),
        part_serial=saved_results.get("part_serial", ""),
        operator=saved_results.get("operator", ""),
        seed=effective.seed,
        **provenance(job),
        drawing_number=effective.drawing_number,
        drawing_revision=effective.drawing_revision,
        temperature_c=saved_results.get("temperature_c"),
        cell=saved_results.get("cell", ""),
        status="incomplete",
        run_uuid=uuid.uuid4().hex,
        source_run_uuid=source_uuid,
        source_run_dir=str(source_dir.path.resolve()),
    )
    run = Run(effective, run_dir, log, progress, started, None)
    run.mesh, run.job_warnings = mesh, job_warnings(effective, mesh)
    run.calibration = _applied(saved_results, saved)  # not today's records: the run's own
    stats = saved_results.get("stats", {})
    run.arm_time_before_s = float(stats.get("arm_time_s", 0.0))
    run.ft_before = (int(stats.get("ft_samples", 0)), int(stats.get("ft_rejected", 0)))
    run.policy_steps = dict(stats.get("policy_steps", {}))
    run.strokes = dict(stats.get("geodesic_strokes", {}))
    run.variance_trace = list(stats.get("probe_variance", []))
    run.cell_description = saved_results.get("cell", "")
    state = dict(np.load(source_dir.file("checkpoint.npz"), allow_pickle=True))
    run.model = ERGPIS.from_state(effective.gpis, np.random.default_rng(effective.seed), state)
    run.sensing = sensing_of(state)
    stage(progress, "reconstructing the surface from the run's checkpoint")
    rec = run.reconstruct()
    stage(progress, f"measuring {len(effective.features)} feature(s)")
    run.measure(rec, results)
    stage(progress, "writing the run's files, reports and database row")
    message = (
        f"re-evaluated from run {source_uuid} ({source_dir.path}): {len(results.features)} "
        f"features: part {results.verdict}"
    )
    run.finish(results, "complete", message, db)
    return RunOutcome(run_dir, results)


def _source_run(source: RunDirectory) -> tuple[Job, dict]:
    """The source run's job (as it resolved it) and results; refused with the reason where it
    is no run that can be re-evaluated."""
    for name in ("job.toml", "probe.toml", "results.json", "checkpoint.npz"):
        if not source.file(name).is_file():
            raise MetrologyError(
                f"{source.path}: no {name} (a re-evaluation needs a run directory with its "
                "checkpoint)"
            )
    try:
        results = json.loads(source.file("results.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise MetrologyError(f"{source.file('results.json')}: unreadable ({exc})") from None
    if results.get("status") != "complete":
        raise MetrologyError(
            f"{source.path}: the run is {results.get('status', 'of unknown status')}, not "
            f"complete ({results.get('message', '')}); finish it with --resume first"
        )
    return load_job(source.file("job.toml")), results


def _check_same_part_and_probe(job: Job, saved: Job, source: RunDirectory) -> None:
    """Refuse a job whose [part] or probe is not the run's, naming the keys that differ."""
    mine = tomllib.loads(job_to_toml(job))
    theirs = tomllib.loads(job_to_toml(saved))
    part = sorted(
        {k for k, _ in _flat(mine.get("part", {}), "part.") ^ _flat(theirs["part"], "part.")}
    )
    probe_mine = job.probe_spec.model_dump(mode="json")
    probe_theirs = saved.probe_spec.model_dump(mode="json")
    probe = sorted(
        f"probe {k}"
        for k in probe_mine.keys() | probe_theirs.keys()
        if probe_mine.get(k) != probe_theirs.get(k)
    )
    if part or probe:
        differ = ", ".join([*part, *probe][:6])
        raise MetrologyError(
            f"{job.source}: not the part or probe of run {source.path} (it differs in {differ}); "
            "a re-evaluation measures the same part with the same probe"
        )


def _applied(results: dict, saved: Job) -> CalibrationInUse:
    """The calibration as the source run applied it: its tip radius (the points were compensated
    with it) and its records' summary."""
    summary = dict(results.get("calibration") or {})
    radius = (summary.get("probe") or {}).get("effective_radius_mm") or summary.get(
        "tip_radius_applied_mm", saved.probe_spec.tip_radius_mm
    )
    return CalibrationInUse(float(radius), summary=summary)
