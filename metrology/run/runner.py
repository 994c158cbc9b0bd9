"""The job runner: from a job file to a measured part in a run directory.

Orchestration only: it opens the cell, runs the Explorer update by update (checkpointing each),
reconstructs and measures through the library, and writes the run directory and the database row.
Every way a run can end (complete, safety stop, a cell fault or another metrology error, an
unexpected error) leaves results.json, the database row and a report that can be regenerated.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import resource
import subprocess
import time
import tomllib
import uuid
import warnings
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, TypedDict

import numpy as np
import trimesh

from metrology import __version__
from metrology.calibration import CalibrationInUse, calibration_in_use
from metrology.cell import Cell
from metrology.config import PROFILES, Job, StepSection, job_to_toml
from metrology.control import (
    TARE_CYCLES,
    Explorer,
    IterationRecord,
    MotionController,
    TipSensing,
    open_controlled_cell,
)
from metrology.errors import (
    CalibrationError,
    MetrologyError,
    NotMeasurable,
    SafetyStop,
    StartInContact,
)
from metrology.files import atomic_write_bytes, atomic_write_text, utc_now
from metrology.geometry import ClosestPoints, mesh_area_mm2
from metrology.gpis import ERGPIS
from metrology.measure import (
    Candidate,
    Frame,
    Identification,
    Identifier,
    NominalComparison,
    checked_candidates,
    checked_reference,
    compare_with_nominal,
    compensate_mesh,
    contact_strokes,
    job_warnings,
    nominal_mesh,
)
from metrology.outputs import (
    LiveView,
    ResultsDatabase,
    RunDirectory,
    write_exports,
    write_mesh,
    write_points,
    write_recording,
    write_reports,
)
from metrology.results import FeatureResult, RunResults, part_verdict
from metrology.run.progress import ExplorationProgress, stage
from metrology.run.reconstruction import (
    Reconstruction,
    alignment_records,
    contact_evidence,
    friction_survey,
    measure_alignments,
    measure_features,
    measured_surface,
    reconstruction_warnings,
    surface_metrics,
    texture_survey,
)
from metrology.run.recorder import Checkpoint, Recorder


def _alignment_line(record: dict[str, Any]) -> str:
    """An alignment's record in a line of the run log."""
    head = f"{record['name']} ({'|'.join(record['datums']) or 'best fit to the nominal'})"
    if "not_measured" in record:
        return f"{head}: not built — {record['not_measured']}"
    x, y, z, rx, ry, rz = record["pose_mm_deg"]
    free = f"; free: {', '.join(record['free'])}" if record["free"] else ""
    rms = ", ".join(f"{k} {v * 1000:.1f} µm" for k, v in record["residuals_mm"].items())
    if "points_kept" in record:
        kept, given = record["points_kept"]
        rms += f" ({kept} of {given} points)"
        if record["equivalent_placements"] > 1:
            rms += (
                f"; {record['equivalent_placements']} placements fit as well (the nominal is "
                "symmetric where the part was probed): the one nearest the nominal's own taken"
            )
    if "u_pose" in record:
        u = record["u_pose"]
        rms += (
            f"; u(x, y, z) {u[0]:.4f}, {u[1]:.4f}, {u[2]:.4f} mm, "
            f"u(rx, ry, rz) {u[3]:.4f}, {u[4]:.4f}, {u[5]:.4f}°"
        )
    return (
        f"{head}: origin ({x:.4f}, {y:.4f}, {z:.4f}) mm, rotation ({rx:.4f}, {ry:.4f}, {rz:.4f})° "
        f"about the cell's x, y, z; residuals rms {rms}{free}"
    )


RESUME_BACKOFF_MM = 4.0  # a resume reopens the cell this far off the surface, and farther
SIGMA_SAMPLE = (
    4000  # surface points the reported median σ is taken over (exterior runs have 31,000)
)
CONFIDENT = 0.95  # results' identification.confident_at: the first update one candidate reached it
SPIKE_WARN_RATE = 1e-4  # rejected F/T samples above this fraction of all are a warning
DB_ATTEMPTS, DB_RETRY_S = 3, 1.0  # a run's database row: tries, and the wait before the next (×n)
# Random streams of a run besides the exploration's (seeded [job.seed, stream]).
SIGMA_STREAM = 2  # the sample of surface points the median σ is taken over
COMPARISON_STREAM = 4  # the identified nominal's bootstrap (reconstruction's are 1-3)
IDENTIFIED_NOMINAL = "identified_nominal.stl"  # the identified candidate's mesh, its own frame


@dataclass(frozen=True)
class RunOutcome:
    """What a completed run returns: its directory and its results."""

    run_dir: RunDirectory
    results: RunResults


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM during a run: results.json says `incomplete`; the message says how to go
    on."""


class RunFailed(MetrologyError):
    """A run stopped before a result; what it measured is kept in the run directory."""

    def __init__(self, message: str, run_dir: RunDirectory, exit_code: int = 1):
        super().__init__(message)
        self.run_dir = run_dir
        self.exit_code = exit_code


def run_job(
    job: Job,
    out: str | Path | None = None,
    runs_root: str | Path = "runs",
    db: str | Path | None = None,
    resume: str | Path | None = None,
    progress: bool = True,
    viewer: bool = False,
) -> RunOutcome:
    """Run an inspection job end to end (or resume one) into its run directory."""
    mesh = checked_reference(job)  # a part the probe cannot start on is refused before the run
    candidates = checked_candidates(job)  # so is a library that cannot be read
    if db is not None:  # a run that cannot record its row is refused before it starts
        with ResultsDatabase(db) as database:
            database.check_writable()
    saved = None
    if resume is not None:
        run_dir = RunDirectory(resume)
        _check_same_job(job, run_dir)
        run_dir.check_writable()
        saved = Recorder(run_dir, job.exploration.contact_threshold_n).load(job.gpis.model == "er")
        _check_not_complete(run_dir, saved, job)
    else:
        run_dir = RunDirectory.create(job.name, out, runs_root)
        run_dir.check_writable()
    log = run_dir.open_log()
    with warnings.catch_warnings():
        # numpy's RuntimeWarnings (a fit on degenerate points) go to run.log, not the terminal
        warnings.simplefilter("default")
        warnings.showwarning = _to_log(log)
        live = LiveView.open(mesh, log, run_id=run_dir.run_id) if viewer else None
        try:
            return _run(job, run_dir, log, saved, mesh, db, progress, live, candidates)
        finally:
            if live is not None:
                live.close()


def _to_log(log: logging.Logger):
    def show(message, category, filename, lineno, file=None, line=None) -> None:
        log.warning("%s: %s (%s:%d)", category.__name__, message, filename, lineno)

    return show


def _run(
    job: Job,
    run_dir: RunDirectory,
    log: logging.Logger,
    saved: Checkpoint | None,
    mesh: trimesh.Trimesh,
    db: str | Path | None,
    progress: bool,
    live: LiveView | None,
    candidates: list[Candidate] | None = None,
) -> RunOutcome:
    """run_job's run, once its inputs and outputs are checked (`saved`: the checkpoint a resume
    goes on from; `candidates`: the parts [identify] tells it from)."""
    started = time.perf_counter()
    log.info(
        "metrology %s: job %s from %s%s",
        __version__,
        job.name,
        job.source,
        f" (resumed at update {saved.updates})" if saved is not None else "",
    )
    if saved is None:
        run_dir.write_text("job.toml", job_to_toml(job))
        run_dir.write_text("probe.toml", Path(job.probe.file).read_text(encoding="utf-8"))
    results = RunResults(
        run_id=run_dir.run_id,
        job_name=job.name,
        part_name=job.part.name or job.part.generator or "",
        part_serial=job.part_serial,
        operator=job.operator,
        seed=job.seed,
        **provenance(job),
        drawing_number=job.drawing_number,
        drawing_revision=job.drawing_revision,
        temperature_c=job.temperature_c,
        cell=job.cell.backend,
        status="incomplete",
        run_uuid=_run_uuid(run_dir) if saved is not None else uuid.uuid4().hex,
    )
    run = Run(job, run_dir, log, progress, started, live)
    try:
        run.prepare(mesh, candidates)
        run.explore(saved)
        stage(
            progress, "reconstructing the surface (ER-GPIS extraction, tip compensation, metrics)"
        )
        rec = run.reconstruct()
        stage(progress, f"measuring {len(job.features)} feature(s)")
        run.measure(rec, results)
    except KeyboardInterrupt:
        results.message = f"interrupted after {run.updates} updates; {run.next_step()}"
        log.warning("%s", results.message)
        results.stats = run.stats()
        results.calibration = run.calibration.summary  # what a report of it may say, and no more
        try:  # the trace so far, for a report of the stopped run (its parts stay for a resume)
            run.recorder.merge_trace()
        except (OSError, ValueError) as exc:
            results.missing = [f"trace.parquet ({type(exc).__name__}: {exc})"]
        run_dir.write_results(results)
        raise RunInterrupted(f"{results.message} (the data so far is in {run_dir.path})") from None
    except MetrologyError as exc:
        safety = isinstance(exc, SafetyStop)
        log.error("%s: %s", "safety stop" if safety else type(exc).__name__, exc)
        run.finish(results, "safety_stop" if safety else "failed", str(exc), db)
        then = (
            f"; to continue after mending the cause: --resume {run_dir.path}"
            if run.recorder.checkpoint_path.is_file() and not isinstance(exc, CalibrationError)
            else ""
        )
        raise RunFailed(
            f"{exc}; the data so far is in {run_dir.path}{then}", run_dir, exc.exit_code
        ) from None
    except Exception as exc:
        log.exception("run failed")
        try:
            run.finish(results, "failed", f"unexpected error: {type(exc).__name__}: {exc}", db)
        except Exception:  # noqa: BLE001 - the original error is the one to report
            log.exception("could not record the failed run")
        exc.run_dir = run_dir  # type: ignore[attr-defined]  # the CLI's crash log goes there
        raise
    try:
        stage(progress, "writing the run's files, reports and database row")
        run.finish(results, "complete", "", db)
    except KeyboardInterrupt:
        raise RunInterrupted(
            f"interrupted while writing the run's files; {run.next_step()}"
        ) from None
    run.recorder.drop_trace_parts()
    return RunOutcome(run_dir, results)


class Provenance(TypedDict):
    started_utc: str
    started_local: str
    software_version: str
    software_commit: str
    job_file: str
    job_sha256: str


def provenance(job: Job) -> Provenance:
    """What every run's record says of its making: when it started (UTC and local), the
    software and its commit, the job file and the SHA-256 of its bytes."""
    return {  # a TypedDict: RunResults(**provenance(job)) type-checks field by field
        "started_utc": utc_now().isoformat(),
        "started_local": datetime.now().astimezone().isoformat(timespec="seconds"),
        "software_version": __version__,
        "software_commit": source_commit(),
        "job_file": str(job.source or ""),
        "job_sha256": _sha256(job.source),
    }


def source_commit() -> str:
    """The git commit of the source this package runs from, with "-dirty" when tracked files are
    changed; "" where it is not a git checkout (an installed wheel) or git is not there."""
    here = Path(__file__).resolve().parent
    try:

        def git(*args: str) -> str:
            return subprocess.run(
                ["git", "-C", str(here), *args],
                capture_output=True,
                text=True,
                timeout=5,
                check=True,
            ).stdout.strip()

        commit = git("rev-parse", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return ""
    return f"{commit}-dirty" if dirty else commit


def _sha256(path: Path | None) -> str:
    """The SHA-256 of a file's bytes, "" when there is no file to read."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest() if path else ""
    except OSError:
        return ""


RESUMABLE_CHANGES = {"exploration.max_updates"}  # a resume may extend the budget, nothing else


def _check_same_job(job: Job, run_dir: RunDirectory) -> None:
    """A resume continues the job its run directory was made by: refuse any other."""
    saved_path = run_dir.file("job.toml")
    try:
        saved = tomllib.loads(saved_path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise MetrologyError(f"{saved_path}: cannot read the run's job ({exc})") from None
    changed = sorted(set(_flat(saved)) ^ set(_flat(tomllib.loads(job_to_toml(job)))))
    order = [*Job.model_fields]  # the job's own order: name and part before the features
    keys = sorted(
        {key for key, _ in changed} - RESUMABLE_CHANGES,
        key=lambda k: (order.index(k.split(".")[0].split("[")[0]), k),
    )
    if keys:
        raise MetrologyError(
            f"{job.source}: not the job of {run_dir.path} (it differs in {', '.join(keys[:6])}"
            f"{' …' if len(keys) > 6 else ''}); resume a run with the job that made it"
        )


def _flat(table: dict[str, Any], prefix: str = "") -> set[tuple[str, str]]:
    """(dotted key, value) pairs of a TOML table, arrays of tables by index."""
    out: set[tuple[str, str]] = set()
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out |= _flat(value, f"{name}.")
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for i, item in enumerate(value):
                out |= _flat(item, f"{name}[{i}].")
        else:
            out.add((name, repr(value)))
    return out


def _check_not_complete(run_dir: RunDirectory, saved: Checkpoint, job: Job) -> None:
    """A complete run has nothing to resume unless the budget grew."""
    try:
        status = json.loads(run_dir.file("results.json").read_text(encoding="utf-8"))["status"]
    except (OSError, ValueError, KeyError, TypeError):
        return  # killed before its results were written: resume finishes it
    if status == "complete" and saved.updates >= job.total_updates:
        raise MetrologyError(
            f"{run_dir.path}: the run is complete ({saved.updates} updates); regenerate its "
            f"report with: metrology report {run_dir.path} (or raise exploration.max_updates to "
            "explore further)"
        )


def _run_uuid(run_dir: RunDirectory) -> str:
    """A resumed run keeps the uuid its results.json has (its database row is replaced, not
    doubled); a fresh one where it has none."""
    try:
        found = json.loads(run_dir.file("results.json").read_text(encoding="utf-8"))["run_uuid"]
    except (OSError, ValueError, KeyError, TypeError):
        return uuid.uuid4().hex
    return found if isinstance(found, str) and found else uuid.uuid4().hex


class Run:
    """The live objects of one run (cell, motion, model, explorer) and what they produced."""

    def __init__(
        self,
        job: Job,
        run_dir: RunDirectory,
        log: logging.Logger,
        progress: bool,
        started: float,
        live: LiveView | None = None,
    ):
        self.job, self.run_dir, self.log = job, run_dir, log
        self.live = live  # the rerun viewer the run is shown in as it goes (--viewer)
        self.show_progress = progress
        self.started = started
        self.recorder = Recorder(run_dir, job.exploration.contact_threshold_n)
        self.mesh: trimesh.Trimesh | None = None  # the reference the simulated probe touches
        self.calibration = CalibrationInUse(job.probe_spec.tip_radius_mm)
        self.model: ERGPIS | None = None
        self.explorer: Explorer | None = None
        self.cell: Cell | None = None
        self.cell_description = ""
        self.motion: MotionController | None = None
        self.ft_before = (0, 0)  # F/T samples read and rejected in the runs before a resume
        self.arm_time_before_s = 0.0  # arm time of the runs before a resume
        self.policy_steps: dict[str, int] = {}
        self.strokes: dict[str, int] = {}  # the geodesic policy's (IterationRecord.strokes)
        self.planner_wait_s: dict[str, float] = {}  # real time: the arm held for the planner
        self.variance_trace: list[float] = []
        self.sensing = TipSensing.empty()  # this session's contacts located on the tip
        self.reconstruction: Reconstruction | None = None  # once `reconstruct` has run
        self.missing: list[str] = []  # optional stages that produced nothing, and why
        self.job_warnings: list[str] = job.warnings()  # with the mesh's, once `prepare` has run
        self.identifier: Identifier | None = None  # with [identify], once `prepare` has run
        self.identification: Identification | None = None  # its latest posterior
        self.identification_history: list[dict[str, Any]] = []  # one row per posterior update
        self.identification_stopped: int | None = None  # the update stop_at_posterior stopped at
        self._held_by: str | None = None  # the candidate the last posterior held above the stop
        self.nominal_comparison: NominalComparison | None = None  # the identified part's, if any
        # the friction map at the measured surface's points (points, μ, sd), for the recording
        self.friction_layer: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def updates(self) -> int:
        return self.model.updates if self.model is not None else 0

    def next_step(self) -> str:
        """How to go on from a run that stopped here: its resume command, when it has a
        checkpoint."""
        if self.recorder.checkpoint_path.is_file():
            return f"resume with --resume {self.run_dir.path}"
        return "no checkpoint yet: run the job again"  # stopped before the first update

    @property
    def ft_counts(self) -> tuple[int, int]:
        """F/T samples read and rejected as spikes, over the whole run."""
        spikes = self.motion.spikes if self.motion is not None else None
        now = (spikes.samples, spikes.rejected) if spikes is not None else (0, 0)
        return self.ft_before[0] + now[0], self.ft_before[1] + now[1]

    def warnings(self) -> list[str]:
        """What the result must be read with: the job's own warnings (a region out of reach), a
        sensor delivering spikes, a reconstruction that put surface where the tip had been or that
        its contacts misfit."""
        out = list(self.job_warnings)
        samples, rejected = self.ft_counts
        if samples and rejected > SPIKE_WARN_RATE * samples:
            out.append(
                f"{rejected} of {samples} F/T samples ({rejected / samples:.2%}) were rejected as "
                "spikes (a jump no contact can make); none became a contact, but a sensor that "
                "spikes this often needs checking (cable, grounding, overload)"
            )
        sensing = self.sensing.warning()
        if sensing is not None:
            out.append(sensing)
        rec = self.reconstruction
        if rec is not None:
            out += reconstruction_warnings(
                rec.surface, rec.misfit, self.job.probing_sigma_mm, self.job.gpis.length_scale_mm
            )
        return out

    @property
    def arm_time_s(self) -> float:
        return self.arm_time_before_s + (self.cell.time_s if self.cell is not None else 0.0)

    def prepare(self, mesh: trimesh.Trimesh, candidates: list[Candidate] | None = None) -> None:
        """The part's (checked) reference mesh, the calibration records in use, and with
        [identify] the classifier over its (checked) candidates."""
        self.mesh = mesh
        self.job_warnings = job_warnings(self.job, mesh)
        self.calibration = calibration_in_use(self.job, self.log)
        if candidates is not None and self.job.identify is not None:
            self.identifier = Identifier(candidates, self.job.identify)
            self.log.info("identifying the part among %d candidates", len(candidates))

    # --- identification (seeds 001, 002) ----------------------------------------------

    def identify(self) -> bool:
        """The posterior over the candidates from the run's strokes so far, logged and kept in the
        history; whether [identify] stop_at_posterior says the exploration can stop."""
        cfg = self.job.identify
        if self.identifier is None or cfg is None:
            return False
        s = self.sensing
        try:
            found = self.identifier.update(
                contact_strokes(s.point_mm, s.located, s.friction), self.updates
            )
        except Exception as exc:  # noqa: BLE001 - identifying must not lose the measurement
            self.log.exception("identification failed at update %d", self.updates)
            self.missing.append(f"identification ({type(exc).__name__}: {exc})")
            self.identifier = None  # not tried again: the run measures on
            return False
        if found is None:
            return False
        self.identification = found
        best = found.best
        self.identification_history.append(
            {
                "updates": self.updates,
                "strokes": found.strokes,
                "best": best.name,
                "posterior": round(best.posterior, 6),
                "none_of_them": round(found.none_posterior, 6),
                "fit_rms_mm": round(best.fit_rms_mm, 4),
            }
        )
        self.log.info(
            "identification at update %d (%d strokes): %s %.4f (fit %.3f mm), none of them %.4f",
            self.updates,
            found.strokes,
            best.name,
            best.posterior,
            best.fit_rms_mm,
            found.none_posterior,
        )
        stop = cfg.stop_at_posterior
        held = (
            stop is not None
            and found.identified is not None
            and best.posterior >= stop
            and found.strokes >= cfg.min_strokes
        )
        # two updates of the posterior in a row must agree: a few strokes more can overturn a
        # confident one (OBJ.5 read as the 1.1-scaled hexagonal frustum at 0.97 from 13 strokes,
        # and as itself one update later; BENCHMARKS.md)
        confirmed = held and self._held_by == best.name
        self._held_by = best.name if held else None
        return confirmed

    def identification_record(self) -> dict[str, Any]:
        """results.json's `identification` (empty without [identify]): the latest posterior, its
        history, and the first update at which one candidate reached CONFIDENT."""
        if self.job.identify is None:
            return {}
        if self.identification is None or self.identification.updates != self.updates:
            self.identify()  # the last updates' strokes too
        if self.identification is None:
            why = (
                "no strokes to identify the part from"
                if self.identifier is not None
                else "the identification failed (run.log has why)"
            )
            return {"identified": None, "message": why}
        out = self.identification.to_dict(self.identification_history)
        first = next(
            (
                h
                for h in self.identification_history
                if h["posterior"] >= CONFIDENT and h["posterior"] > h["none_of_them"]
            ),
            None,
        )
        out["confident_at"] = {
            "posterior": CONFIDENT,
            "updates": first["updates"] if first else None,
            "best": first["best"] if first else None,
        }
        out["stopped_exploring"] = self.identification_stopped
        comparison = self.compare_identified()
        if comparison is not None:
            out["nominal_comparison"] = comparison
        return out

    def compare_identified(self) -> dict[str, Any] | None:
        """With a part identified and a surface measured, the identified candidate as the run's
        nominal (`compare_with_nominal`): its mesh written to identified_nominal.stl (in its own
        frame) for the report, and results.json's identification.nominal_comparison — the best
        fit's frame and the surface's deviations. One that does not settle says why there; one that
        fails is logged and listed in `missing`, the run's results kept."""
        found = self.identification.identified if self.identification is not None else None
        rec = self.reconstruction
        if found is None or self.identifier is None or rec is None or not len(rec.surface.points):
            return None
        candidate = next(c for c in self.identifier.candidates if c.name == found.name)
        head = {"candidate": candidate.name, "source": candidate.source}
        try:
            stage(self.show_progress, f"comparing the surface with {candidate.name}'s nominal")
            fitted = (
                rec.contacts
                if rec.contacts is not None and len(rec.contacts.points)
                else rec.surface
            )
            comparison = compare_with_nominal(
                candidate,
                found,
                fitted.points,
                rec.surface.points,
                self.job.identify.upright if self.job.identify is not None else True,
                np.random.default_rng([self.job.seed, COMPARISON_STREAM]),
            )
            atomic_write_bytes(
                self.run_dir.file(IDENTIFIED_NOMINAL), candidate.mesh.export(file_type="stl")
            )
        except NotMeasurable as exc:
            self.log.warning("no comparison with the identified nominal: %s", exc)
            return head | {"not_measured": str(exc)}
        except Exception as exc:  # noqa: BLE001 - the comparison must not lose the measurement
            self.log.exception("the comparison with the identified nominal failed")
            self.missing.append(f"comparison with the identified nominal ({exc})")
            return None
        self.nominal_comparison = comparison
        fit, dev = comparison.fit, comparison.deviations
        self.log.info(
            "the surface against %s's nominal: %d points, rms %.4f mm, %.4f to %.4f mm "
            "(best fit rms %.4f mm, %d of %d points kept)",
            candidate.name,
            len(dev),
            float(np.sqrt(np.mean(dev**2))),
            float(dev.min()),
            float(dev.max()),
            fit.rms_mm,
            fit.kept,
            fit.points,
        )
        return (
            head
            | {"file": IDENTIFIED_NOMINAL, "method": "best_fit"}
            | fit.frame.record()
            | {
                "deviation_mm": {
                    "points": len(dev),
                    "mean": round(float(dev.mean()), 6),
                    "rms": round(float(np.sqrt(np.mean(dev**2))), 6),
                    "min": round(float(dev.min()), 6),
                    "max": round(float(dev.max()), 6),
                    "p95_abs": round(float(np.percentile(np.abs(dev), 95)), 6),
                }
            }
        )

    # --- exploration ----------------------------------------------------------------

    def _open(self, start: np.ndarray, rng: np.random.Generator) -> MotionController:
        assert self.mesh is not None
        cal = self.calibration
        # in real time the cycles run in a servo process of their own, at the period
        mc = open_controlled_cell(self.job, start, rng, self.mesh, cal.arm_model, cal.compensator)
        self.cell = mc.cell
        self.cell_description = self.cell.describe()
        self.motion = mc
        how = (
            "F/T calibration record"
            if cal.compensator is not None
            else f"a tare over {TARE_CYCLES} samples in free space (no F/T calibration record)"
        )
        self.log.info("contact force: bias and tool gravity removed with %s", how)
        return mc

    def _open_free(
        self, setpoint: np.ndarray, normal: np.ndarray, rng: np.random.Generator
    ) -> MotionController:
        """Reopen the cell for a resume at the first free position: backed off along the last
        force, farther each try, then straight up to the top of the workspace, then the job's
        start; the recontact policy brings the probe back to the surface from there."""
        part = self.job.part
        lo, hi = self.job.reach_box()
        tries = [
            setpoint + d * normal
            for d in (RESUME_BACKOFF_MM, 2 * RESUME_BACKOFF_MM, 4 * RESUME_BACKOFF_MM)
        ]
        tries.append(np.array([setpoint[0], setpoint[1], hi[2]]))
        tries.append(np.asarray(part.start_mm, dtype=np.float64))  # free when the run began
        for start in tries:
            try:
                return self._open(np.clip(start, lo, hi), rng)
            except StartInContact:
                continue
        raise MetrologyError(
            f"cannot resume: every start near {np.round(setpoint, 3).tolist()} mm is in contact"
        )

    def explore(self, saved: Checkpoint | None) -> None:
        """Explore to the update budget (from the checkpoint `saved` when resumed), recording each
        update; a fault or a stop keeps the trace of the update it ended."""
        try:
            self._explore(saved)
        except MetrologyError:
            if self.explorer is not None and self.explorer.partial is not None:
                self._keep(self.explorer.partial)
            raise
        finally:
            if self.motion is not None:  # a control thread stops with the exploration
                self.motion.close()
            if self.cell is not None:  # a real arm is stopped and let go on every exit path
                self.cell.close()

    def _explore(self, saved: Checkpoint | None) -> None:
        job = self.job
        if saved is not None:
            rng = np.random.default_rng([job.seed, saved.updates])  # the resumed stream differs
            dropped = self.recorder.drop_parts_from(saved.updates)
            if dropped:
                self.log.info("dropped %d trace part(s) the checkpoint does not cover", dropped)
            self.model = ERGPIS.from_state(job.gpis, rng, saved.model)
            self.policy_steps = dict(saved.policy_steps)
            self.strokes = dict(saved.strokes)
            self.identification_history = list(saved.identification_history)
            self.variance_trace = list(saved.variance_trace)
            self.sensing = saved.sensing
            self.arm_time_before_s = saved.arm_time_s
            self.ft_before = (saved.ft_samples, saved.ft_rejected)
            if saved.updates >= job.total_updates:  # killed while finishing: the cell stays shut
                self.log.info(
                    "exploration was done (%d updates, %d contacts): finishing the run",
                    saved.updates,
                    len(self.model.contacts),
                )
                return
            mc = self._open_free(saved.explorer.setpoint_mm, saved.explorer.last_normal, rng)
            self.explorer = Explorer.from_state(job, mc, self.model, rng, saved.explorer)
            if self.live is not None:
                self.live.contacts(self.model.contacts, self.arm_time_before_s)
            self.log.info(
                "resumed at update %d with %d contacts", saved.updates, len(self.model.contacts)
            )
        else:
            rng = np.random.default_rng(job.seed)
            self.model = ERGPIS(job.gpis, rng)
            mc = self._open(np.asarray(job.part.start_mm, float), rng)
            self.explorer = Explorer(job, mc, self.model, rng)
        done = saved.updates if saved is not None else 0
        program, clearance = job.program, job.clearance_z()
        begins = 0  # the updates made before a step begins
        for index, step in enumerate(program):
            ends = begins + (job.explore_budget(step) if step.type == "explore" else 1)
            if done >= ends:  # done before the checkpoint
                begins = ends
                continue
            where = f"step {index + 1}/{len(program)} {step.name!r}" if job.steps else ""
            if step.type == "touch":
                touches = len(step.touches())
                stage(self.show_progress, f"{where}: {touches} touches")
                self.log.info("%s: %d touches", where, touches)
                self._keep(self.explorer.touch(step, clearance))
                self._checkpoint()
                self.log.info("%s: done, %d contacts in the model", where, len(self.model.contacts))
            else:
                self._explore_step(step, index, where, begins, ends, resumed=done > begins)
            begins = ends

    def _explore_step(
        self, step: StepSection, index: int, where: str, begins: int, ends: int, resumed: bool
    ) -> None:
        """The exploration to its budget: moved to the start through the clearance when other
        steps came first, the first contact, then update after update, each checkpointed."""
        job = self.job
        assert self.explorer is not None and self.model is not None and self.motion is not None
        lo, hi = (np.asarray(c, dtype=np.float64) for c in job.explore_box(step))
        start = np.asarray(job.explore_start(step), dtype=np.float64)
        if not resumed and (index > 0 or not np.allclose(start, job.part.start_mm)):
            self._keep(self.explorer.transfer(start, step.via_mm, job.clearance_z()))
        # this step's box: the planner's and the motion's clamp, until the next step sets its own
        self.explorer.lo, self.explorer.hi = lo, hi
        self.motion.lo, self.motion.hi = lo, hi
        if not resumed:
            self._keep(self.explorer.approach())
        budget = job.explore_budget(step)
        self.log.info(
            "%sexploring: budget %d updates in the box %s – %s mm, GP device %s",
            f"{where}: " if where else "",
            budget,
            lo.tolist(),
            hi.tolist(),
            self.model.device,
        )
        label = f"{where}: exploring" if where else "exploring"
        with ExplorationProgress(self.show_progress, budget, self.updates - begins, label) as bar:
            while self.updates < ends:
                self._keep(self.explorer.iteration())
                every = job.identify.every_updates if job.identify is not None else 0
                # the posterior before the checkpoint, so that a resume keeps its history
                stop = every and self.updates % every == 0 and self.identify()
                self._checkpoint()
                if stop and self.updates < ends:
                    assert self.identification is not None
                    best = self.identification.best
                    self.identification_stopped = self.updates
                    self.log.info(
                        "%s identified at posterior %.4f after %d updates: exploration stopped "
                        "([identify] stop_at_posterior)",
                        best.name,
                        best.posterior,
                        self.updates,
                    )
                    break
                while self.model.scaled_up:
                    self.log.info("%s", self.model.scaled_up.pop(0))
                var = self.variance_trace[-1] if self.variance_trace else float("nan")
                bar.update(
                    self.updates - begins,
                    len(self.model.contacts),
                    self.explorer.planner.policy,
                    var,
                    self.arm_time_s,
                )
        self.log.info(
            "exploration done: %d updates, %d contacts", self.updates, len(self.model.contacts)
        )

    def _keep(self, rec: IterationRecord) -> None:
        """An iteration's trace part and its statistics."""
        for policy, steps in rec.policy_steps.items():
            self.policy_steps[policy] = self.policy_steps.get(policy, 0) + steps
        for key, count in rec.strokes.items():
            self.strokes[key] = self.strokes.get(key, 0) + count
        for policy, waited in rec.planner_wait_s.items():
            self.planner_wait_s[policy] = self.planner_wait_s.get(policy, 0.0) + waited
        self.variance_trace.extend(rec.probe_variance)
        self.sensing = self.sensing + rec.sensing
        self.recorder.trace_part(rec, self.arm_time_before_s)
        if self.live is not None:
            self.live.iteration(rec, self.arm_time_before_s)

    def _checkpoint(self) -> None:
        assert self.model is not None and self.explorer is not None
        self.recorder.save(
            Checkpoint(
                self.model.state(),
                self.explorer.state(),
                self.policy_steps,
                self.variance_trace,
                self.arm_time_s,
                *self.ft_counts,
                self.sensing,
                self.strokes,
                self.identification_history,
            )
        )

    # --- reconstruction and metrics ---------------------------------------------------

    def reconstruct(self) -> Reconstruction:
        """The measured surface (written as surface.ply), its error model for the features, the
        reconstruction metrics and surface_mesh.ply."""
        assert self.model is not None and self.mesh is not None
        job, model = self.job, self.model
        model.park_exploration()  # the surface is the R-GPIS's: the E-GPIS's memory goes back
        t0 = time.perf_counter()
        radius = self.calibration.tip_radius_mm
        source = (
            "probe qualification record"
            if "probe" in self.calibration.summary
            else "nominal: no record"
        )
        self.log.info("tip radius %.4f mm (%s)", radius, source)
        surface = measured_surface(model, job, radius)
        self.log.info(
            "surface: %d points in the band, %d inside a contact's tip ball (up to %.3f mm) "
            "dropped, %d after outlier removal (%.1f s)",
            surface.extracted,
            surface.in_free_space,
            surface.free_space_depth_mm,
            len(surface.points),
            time.perf_counter() - t0,
        )
        t0 = time.perf_counter()
        # σ along the normals, for the metrics' median, at a sample of the points: the features draw
        # their own errors from the joint posterior over their regions (Reconstruction.errors).
        sample = np.random.default_rng([job.seed, SIGMA_STREAM]).permutation(len(surface.centres))[
            :SIGMA_SAMPLE
        ]
        sigma = model.surface_sigma_mm(surface.centres[np.sort(sample)])
        sigma_median = float(np.median(sigma)) if len(sigma) else None
        scatter = model.contact_scatter()
        errors = model.surface_errors(surface.centres, scatter)
        self.log.info(
            "surface σ along the normals at %d of the points: median %s mm (%.1f s)",
            len(sigma),
            "–" if sigma_median is None else f"{sigma_median:.4f}",
            time.perf_counter() - t0,
        )
        self.log.info(
            "contact errors along the strokes (%d runs): %.4f mm correlated (lag-1 %.2f) and %.4f "
            "mm white; the features' errors are drawn %.2f times the posterior's",
            scatter.runs,
            scatter.correlated_sd_mm,
            scatter.autocorrelation,
            scatter.white_sd_mm,
            scatter.inflation,
        )
        write_points(self.run_dir.file("surface.ply"), surface.points, surface.normals)
        try:
            if not len(surface.points):
                raise ValueError(
                    "the measured surface is empty: every extracted point was dropped (where the "
                    "tip had been, or as an outlier); too short an exploration?"
                )
            m, z = surface_metrics(job, self.mesh, surface, radius)
            reference = {
                k: v if not isinstance(v, float) or np.isfinite(v) else None
                for k, v in m.as_dict().items()
            } | {"section_z_mm": z}
        except Exception as exc:  # noqa: BLE001 - the metrics are optional, the features are not
            self.log.exception("reconstruction metrics not computed")
            self.missing.append(f"reconstruction metrics ({type(exc).__name__}: {exc})")
            reference = {}
        metrics: dict[str, Any] = reference | {
            "band": list(surface.band),
            "surface_sigma_mm_median": sigma_median,
            "contact_error_correlated_mm": scatter.correlated_sd_mm,
            "contact_error_white_mm": scatter.white_sd_mm,
            "contact_error_autocorrelation": scatter.autocorrelation,
            "uncertainty_inflation": scatter.inflation,
            "surface_points_extracted": surface.extracted,
            "surface_points_in_free_space": surface.in_free_space,
            "free_space_depth_mm": surface.free_space_depth_mm,
        }
        mesh = None
        if job.surface.mesh:
            try:
                mesh = self.write_mesh(radius)
                metrics["mesh_area_mm2"] = mesh_area_mm2(*mesh)
            except Exception:  # noqa: BLE001 - a mesh problem must not lose the measurement
                self.log.exception("could not write surface_mesh.ply")
        if reference:
            dia = f"{m.diameter_error_mm:.3f}" if m.diameter_error_mm is not None else "n/a"
            self.log.info(
                "metrics: CD %.3f mm², RMSD %.3f mm, diameter error %s mm",
                m.chamfer_mm2,
                m.rmsd_mm,
                dia,
            )
        try:
            friction = self.survey_friction(surface.points)
            if friction is not None:
                metrics["friction"] = friction
        except Exception:  # noqa: BLE001 - a friction map's problem must not lose the measurement
            self.log.exception("could not map the friction")
        texture = self.survey_texture(radius)
        if texture:
            metrics["texture"] = texture
        contacts, misfit, free = contact_evidence(
            model, radius, scatter, job.surface.free_space_margin_mm
        )
        metrics["contacts_in_free_space"] = free
        self.log.info(
            "contacts as evidence: %d compensated, %d left out inside another contact's tip ball",
            len(contacts.points),
            free,
        )
        self.reconstruction = Reconstruction(surface, errors, metrics, mesh, contacts, misfit)
        if self.live is not None:
            self.live.surface(surface.points, mesh)
        return self.reconstruction

    def survey_friction(self, points: np.ndarray) -> dict[str, Any] | None:
        """friction.csv (the friction map at the measured surface's points) and
        friction_strokes.csv (the strokes' mean friction and its sd) from the contacts located on
        the tip; the metrics for results.json, None with too few sliding contacts."""
        t0 = time.perf_counter()
        survey = friction_survey(self.sensing, points, self.job)
        if survey is not None:
            self.friction_layer = (points, survey.mean, survey.sd)
        if survey is None:
            self.log.info("friction: too few sliding contacts located on the tip to map it")
            return None
        lines = ["x_mm,y_mm,z_mm,friction,friction_sd"] + [
            f"{x:.4f},{y:.4f},{z:.4f},{m:.4f},{d:.4f}"
            for (x, y, z), m, d in zip(points.tolist(), survey.mean, survey.sd, strict=True)
        ]
        atomic_write_text(self.run_dir.file("friction.csv"), "\n".join(lines) + "\n")
        lines = ["stroke,samples,start_x_mm,start_y_mm,start_z_mm,friction_mean,friction_sd"] + [
            f"{i + 1},{r['samples']},{r['start_mm'][0]},{r['start_mm'][1]},{r['start_mm'][2]},"
            f"{r['mean']:.4f},{r['sd']:.4f}"
            for i, r in enumerate(survey.strokes)
        ]
        atomic_write_text(self.run_dir.file("friction_strokes.csv"), "\n".join(lines) + "\n")
        m = survey.metrics
        self.log.info(
            "friction: %d sliding contacts, median %.3f; %d strokes; the map covers %.0f %% of the "
            "surface (sd < 0.05)%s (%.1f s)",
            m["samples"],
            m["median"],
            m["strokes"],
            100 * m["covered"],
            f", against the simulator's: RMS {m['truth_rms_error']:.3f}"
            if "truth_rms_error" in m
            else "",
            time.perf_counter() - t0,
        )
        return m

    def survey_texture(self, radius_mm: float) -> dict[str, Any]:
        """texture_strokes.csv (each stroke's waviness and force ripple: `texture_survey`) and the
        metrics for results.json (empty with no stroke)."""
        assert self.model is not None
        rows, metrics = texture_survey(self.sensing, self.job, self.model, radius_mm)
        if not rows:
            return metrics
        truth = "truth_waviness_um" in rows[0]
        lines = [
            "stroke,samples,start_x_mm,start_y_mm,start_z_mm,length_mm,waviness_um,force_ripple_n"
            + (",truth_waviness_um" if truth else "")
        ] + [
            f"{i + 1},{r['samples']},{r['start_mm'][0]},{r['start_mm'][1]},{r['start_mm'][2]},"
            f"{r['length_mm']:.3f},{r['waviness_um']:.2f},{r['force_ripple_n']:.4f}"
            + (f",{r['truth_waviness_um']:.2f}" if truth else "")
            for i, r in enumerate(rows)
        ]
        atomic_write_text(self.run_dir.file("texture_strokes.csv"), "\n".join(lines) + "\n")
        self.log.info(
            "texture: %d strokes, waviness %.1f µm median (force ripple %s N)%s",
            metrics["strokes"],
            metrics["waviness_um_median"],
            metrics.get("force_ripple_n_median", "–"),
            f", the simulator's lay {metrics['truth_waviness_um_median']:.1f} µm" if truth else "",
        )
        return metrics

    def write_mesh(self, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """surface_mesh.ply: the triangle mesh of the probe-centre level, tip-compensated; its
        vertices (v, 3) mm and faces (f, 3)."""
        assert self.model is not None
        t0 = time.perf_counter()
        part = self.job.part
        mesh = self.model.mesh(part.workspace_min_mm, part.workspace_max_mm)
        vertices, faces = compensate_mesh(
            mesh.vertices,
            mesh.normals,
            mesh.faces,
            radius,
            self.model.contacts,
            self.job.surface.free_space_margin_mm,
        )
        write_mesh(self.run_dir.file("surface_mesh.ply"), vertices, faces)
        area = mesh_area_mm2(vertices, faces)
        self.log.info(
            "surface mesh: %d vertices, %d faces, %.0f mm²; %d faces dropped, folded by the "
            "compensation or where the tip had been (%.1f s)",
            len(vertices),
            len(faces),
            area,
            len(mesh.faces) - len(faces),
            time.perf_counter() - t0,
        )
        return vertices, faces

    def measure(self, rec: Reconstruction, results: RunResults) -> None:
        """The job's alignments (each in the log) and features into `results`, and the part's
        verdict."""
        frames = measure_alignments(self.job, rec)
        results.alignments = alignment_records(self.job, frames)
        for record in results.alignments:
            self.log.info("alignment %s", _alignment_line(record))
        results.features = self.measure_features(rec, frames)
        results.verdict = part_verdict(results.features)
        if self.model is not None:  # the run's files are written from the results: the GPs'
            self.model.park()  # memory goes back first (rebuilt if anything asks again)

    def measure_features(
        self, rec: Reconstruction, frames: dict[str, Frame | str] | None = None
    ) -> list[FeatureResult]:
        """The job's features on the measured surface, with their errors drawn from rec.errors,
        in their alignments' frames."""
        return measure_features(self.job, rec, self.log, frames=frames)

    # --- the end of a run, whichever it is -----------------------------------------------

    def stats(self) -> dict[str, Any]:
        """results.json's stats: counts, policy steps, times, memory, the GP's size and device."""
        model = self.model
        return {
            "updates": self.updates,
            "contacts": int(len(model.contacts)) if model else 0,
            "void_points": int(len(model.void)) if model else 0,
            "policy_steps": dict(self.policy_steps),
            "geodesic_strokes": {
                key: int(self.strokes.get(key, 0))
                for key in ("planned", "completed", "left", "broken")
            },
            "ft_samples": self.ft_counts[0],
            "ft_rejected": self.ft_counts[1],
            "ft_out_of_order": (
                self.motion.out_of_order + self.motion.cell.ft_out_of_order()
                if self.motion is not None
                else 0
            ),
            "arm_time_s": round(self.arm_time_s, 3),
            "wall_time_s": round(time.perf_counter() - self.started, 3),
            "peak_memory_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
            "gp_device": str(model.device) if model else "",
            "gp_points": {
                "e_gpis": model.egpis.n if model else 0,
                "r_gpis": model.rgpis.n if model and model.rgpis is not None else 0,
            },
            "gp_inducing": {  # 0: that GP was exact to the end
                "e_gpis": getattr(model.egpis, "m", 0) if model else 0,
                "r_gpis": getattr(model.rgpis, "m", 0) if model and model.rgpis else 0,
            },
            "probe_variance": [round(v, 6) for v in self.variance_trace],
            "servo": self.servo_stats(),
            "contact_sensing": self.sensing.summary(),
        }

    def servo_stats(self) -> dict[str, Any]:
        """The servo loop's figures (results.json stats.servo): on the arm clock, the period; in
        real time, its jitter, late cycles and the time the arm held for the planner, by policy
        (of this session: a resumed run's start again)."""
        if self.motion is None:
            return {"realtime": self.job.cell.realtime}
        out = self.motion.servo_stats()
        if out["realtime"]:
            out["planner_wait_by_policy_s"] = {
                k: round(v, 3) for k, v in sorted(self.planner_wait_s.items())
            }
        return out

    def finish(self, results: RunResults, status: str, message: str, db: str | Path | None) -> None:
        """Write what the run has, whatever it is: trace, recording, results.json, reports, the
        database row."""
        results.status = status
        if self.cell_description:  # which arm and controller, as the cell said when it opened
            results.cell = self.cell_description
        results.finished_utc = utc_now().isoformat()
        results.finished_local = datetime.now().astimezone().isoformat(timespec="seconds")
        results.metrics = self.reconstruction.metrics if self.reconstruction else {}
        results.identification = self.identification_record()
        results.stats = self.stats()
        results.calibration = self.calibration.summary
        results.missing = list(self.missing)
        results.warnings = self.warnings()
        for warning in results.warnings:
            self.log.warning("%s", warning)
        contacts = len(self.model.contacts) if self.model is not None else 0
        results.message = message or (
            f"{self.updates} ER-GPIS updates, {contacts} contacts, {len(results.features)} "
            f"features: part {results.verdict}"
        )
        self.recorder.merge_trace()
        self.write_recording(results)
        # "complete" (or the failure) is written last: killed while the report or the database
        # row is written, results.json says the run is unfinished and how to finish it.
        unfinished = dataclasses.replace(
            results,
            status="incomplete",
            message=f"killed while writing the run's files ({status}); {self.next_step()}",
        )
        self.run_dir.write_results(unfinished)
        self.write_reports(results)
        self.write_exports(results)
        if db is not None:
            self.add_row(results, db)
        results.missing = list(self.missing)
        self.run_dir.write_results(results)

    def add_row(self, results: RunResults, db: str | Path) -> None:
        """The run's database row, tried DB_ATTEMPTS times (a server restarting, a network
        blip); a database still out of reach loses nothing — the run's results.json holds the
        row, `metrology register` adds it later — and the log and `missing` say so."""
        for attempt in range(1, DB_ATTEMPTS + 1):
            try:
                with ResultsDatabase(db) as database:
                    database.add_run(results, self.run_dir.path)
                return
            except MetrologyError as exc:
                if attempt < DB_ATTEMPTS:
                    self.log.warning(
                        "results database, try %d of %d: %s", attempt, DB_ATTEMPTS, exc
                    )
                    time.sleep(DB_RETRY_S * attempt)
                    continue
                command = f"metrology register {self.run_dir.path} --db {db}"
                self.log.error(
                    "the run's database row is not recorded (%s); results.json holds it: %s",
                    exc,
                    command,
                )
                self.missing.append(f"database row ({exc}; add it with: {command})")

    def write_reports(self, results: RunResults) -> None:
        """report.html / report.pdf of these results; a report problem is logged and listed in
        `missing`, never fatal."""
        try:
            for path in write_reports(
                self.run_dir.path, self.job.report.formats, self.mesh, results.to_dict()
            ):
                self.log.info("wrote %s", path.name)
        except Exception as exc:  # noqa: BLE001 - a report problem must not lose the measurement
            self.log.exception(
                "could not write the report; regenerate it with: metrology report %s",
                self.run_dir.path,
            )
            self.missing.append(
                f"report ({type(exc).__name__}: {exc}; regenerate it with: metrology report "
                f"{self.run_dir.path})"
            )

    def write_exports(self, results: RunResults) -> None:
        """The exports [report] asks for; a problem is logged and listed in `missing`, never
        fatal (`metrology export` writes them again from the run directory)."""
        for fmt in self.job.report.exports:
            try:
                for path in write_exports(self.run_dir.path, [fmt], results.to_dict()):
                    self.log.info("wrote %s", path.name)
            except Exception as exc:  # noqa: BLE001 - an export problem must not lose the run
                self.log.exception(
                    "could not write the %s export; write it with: metrology export %s --format %s",
                    fmt,
                    self.run_dir.path,
                    fmt,
                )
                self.missing.append(
                    f"{fmt} export ({type(exc).__name__}: {exc}; write it with: metrology export "
                    f"{self.run_dir.path} --format {fmt})"
                )

    def write_recording(self, results: RunResults) -> None:
        """recording.rrd (with a best fit: the nominal where it placed it, and the surface's
        deviations from it); a recording problem is logged, never fatal."""
        if self.mesh is None:
            self.log.warning(
                "no recording.rrd: the run stopped before its reference mesh was built"
            )
            return
        rec = self.reconstruction
        try:
            write_recording(
                self.run_dir,
                self.mesh,
                self.model.contacts if self.model else None,
                rec.surface.points if rec else None,
                self.variance_trace,
                rec.mesh if rec else None,
                self._nominal_placed(results),
                self.friction_layer,
            )
        except Exception:  # noqa: BLE001 - a recording problem must not lose the measurement
            self.log.exception("could not write recording.rrd")

    def _nominal_placed(self, results: RunResults) -> tuple | None:
        """The nominal's vertices and faces where the run's (first) best fit placed it, the
        surface's signed deviations from it, and their colour scale (half the tightest profile
        zone judged in it, else the 99th percentile); without one, the identified part's nominal
        where the run compared the surface with it; None otherwise."""
        rec = self.reconstruction
        fits = [a for a in results.alignments if a.get("method") == "best_fit" and "origin_mm" in a]
        if rec is None or not len(rec.surface.points):
            return None
        if not fits:
            found = self.nominal_comparison
            if found is None:
                return None
            frame, dev = found.fit.frame, found.deviations
            vertices = np.asarray(found.candidate.mesh.vertices) @ frame.axes + frame.origin
            limit = max(float(np.percentile(np.abs(dev), 99)), 1e-3)
            return vertices, found.candidate.mesh.faces, dev, limit
        fit = fits[0]
        nominal = nominal_mesh(self.job.part)
        axes = np.array([fit["x_axis"], fit["y_axis"], fit["z_axis"]], dtype=float)
        origin = np.asarray(fit["origin_mm"], dtype=float)
        deviations = ClosestPoints(nominal).signed_distances((rec.surface.points - origin) @ axes.T)
        zones = [
            f.tol_plus_mm
            for f in self.job.features
            if f.type in PROFILES and f.alignment == fit["name"] and f.tol_plus_mm is not None
        ]
        limit = min(zones) / 2 if zones else float(np.percentile(np.abs(deviations), 99))
        return np.asarray(nominal.vertices) @ axes + origin, nominal.faces, deviations, limit
