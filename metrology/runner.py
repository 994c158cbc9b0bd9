"""The job runner: from a job file to a measured part in a run directory.

Orchestration only: it opens the cell, runs the Explorer update by update (checkpointing each),
reconstructs and measures through the library, and writes the run directory and the database row.
"""

from __future__ import annotations

import resource
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from metrology import __version__
from metrology.errors import MetrologyError, SafetyStop
from metrology.job import Job, job_to_toml
from metrology.results import RunResults, fmt_uncertainty, fmt_value, part_verdict
from metrology.store import ResultsDatabase, RunDirectory, atomic_write_bytes, utc_now

TARE_CYCLES = 200
RESUME_BACKOFF_MM = 4.0
SIGMA_SAMPLE = 4000  # surface points the reported median σ is taken over (a sample: on exterior runs there are 31,000)
# Stages of a run that do not exist yet; each is named in results.json and on the terminal.
MISSING_STAGES: list[str] = []


@dataclass(frozen=True)
class RunOutcome:
    run_dir: RunDirectory
    results: RunResults


class RunFailed(MetrologyError):
    """A run stopped before a result; what it measured is kept in the run directory."""

    def __init__(self, message: str, run_dir: RunDirectory, exit_code: int = 1):
        super().__init__(message)
        self.run_dir = run_dir
        self.exit_code = exit_code


def reference_mesh(job: Job):
    """The part's reference mesh: the generator's, or the file's (mm)."""
    if job.part.generator is not None:
        from metrology.parts import PARTS

        return PARTS[job.part.generator].mesh(job.part.params)
    import trimesh

    mesh = trimesh.load(job.part.mesh, force="mesh")
    if not mesh.is_watertight:
        raise MetrologyError(f"{job.part.mesh}: the part mesh is not watertight (the simulator needs a closed surface)")
    return mesh


def open_cell(job: Job, start: np.ndarray, rng: np.random.Generator, tare: bool = True, mesh=None,
              compensator=None, arm_model=None, tool_gravity: bool = False):
    """The simulated cell at `start` and its MotionController.

    The contact force is compensated with `compensator` (an F/T calibration) when given, else
    with a tare in free space (`tare=True`; with `tool_gravity`, the probe file's mass and centre
    of mass model the tool's weight, for routines that turn the tool), else not at all (for F/T
    calibration itself). `arm_model` is the kinematic model a jointed arm is commanded with (an
    arm calibration record's); default its nominal one.
    """
    from metrology.cell.sim import SimCell
    from metrology.motion import MotionController, WrenchCompensator

    cell = SimCell(mesh if mesh is not None else reference_mesh(job), job.probe_spec, job.cell,
                   job.motion.control_period_s, start, rng, arm_model=arm_model)
    if compensator is None:
        if tare:
            samples = []
            for _ in range(TARE_CYCLES):
                cell.command(start)
                samples.append(cell.read_wrench())
            probe = job.probe_spec
            compensator = WrenchCompensator.from_tare(samples, probe.mass_kg, probe.com_mm, cell.tool_rotation) \
                if tool_gravity else WrenchCompensator.from_tare(samples)
        else:
            compensator = WrenchCompensator(np.zeros(3), np.zeros(3))
    mc = MotionController(cell, job.motion, job.part.workspace_min_mm, job.part.workspace_max_mm, compensator,
                          start_mm=start)
    return cell, mc


@dataclass
class CalibrationInUse:
    """The calibration records a run uses, and what it says about them."""

    tip_radius_mm: float
    compensator: object | None = None
    summary: dict | None = None
    arm_model: object | None = None  # a jointed arm's calibrated kinematics (None: nominal)


def calibration_in_use(job: Job, log) -> CalibrationInUse:
    """Pick the newest probe and F/T records; warn, or refuse when the job requires them."""
    from metrology.calibration import age_days, newest_record
    from metrology.errors import CalibrationError

    cal, probe = job.calibration, job.probe_spec
    use = CalibrationInUse(probe.tip_radius_mm, summary={})
    found = newest_record(cal.directory, "probe", probe.name)
    problem = None
    if found is None:
        problem = f"no probe qualification record for {probe.name!r} in {cal.directory or '(no calibration.directory)'}"
    else:
        record, path = found
        age = age_days(record)
        use.tip_radius_mm = record.effective_radius_mm
        use.summary["probe"] = {"file": str(path), "date_utc": record.date_utc, "age_days": round(age, 2),
                                "effective_radius_mm": record.effective_radius_mm, "sigma_mm": record.sigma_mm,
                                "p_form_mm": record.p_form_mm}
        if age > cal.max_age_days:
            problem = f"probe record {path.name} is {age:.1f} days old (max_age_days {cal.max_age_days:g})"
    if problem is not None:
        if cal.require:
            raise CalibrationError(f"{job.source}: {problem}; run `metrology calibrate probe` first")
        log.warning("%s: using %s", problem, "it" if found else f"the nominal tip radius {probe.tip_radius_mm} mm")
        use.summary["warning"] = problem
    ft = newest_record(cal.directory, "ft", probe.name)
    if ft is not None:
        record, path = ft
        use.compensator = record.compensator()
        use.summary["ft"] = {"file": str(path), "date_utc": record.date_utc, "mass_kg": record.mass_kg}
    arm = newest_record(cal.directory, "arm", probe.name) if job.cell.arm.model != "none" else None
    if arm is not None:
        from metrology.calibration import arm_model_from_record

        record, path = arm
        if tuple(record.base_mm) != tuple(job.cell.arm.base_mm):
            log.warning("arm record %s was made with the base at %s mm, the job has %s: not used", path.name,
                        list(record.base_mm), list(job.cell.arm.base_mm))
        else:
            use.arm_model = arm_model_from_record(record)
            use.summary["arm"] = {"file": str(path), "date_utc": record.date_utc,
                                  "volumetric_after_mm": (record.volumetric_after_mm or [record.verify_after_rms_mm])[0]}
    return use


def nominal_section(job: Job, mesh) -> tuple[float | None, float | None]:
    """(section height, nominal circumscribed diameter there) of the reference."""
    from metrology.measure import section_diameter_mm

    if job.part.generator is not None:
        from metrology.parts import PARTS

        spec = PARTS[job.part.generator]
        p = spec.params(job.part.params)
        z = job.part.section_z_mm if job.part.section_z_mm is not None else spec.section_z(p)
        return z, spec.nominal_diameter_mm(p, z)
    if job.part.section_z_mm is None:
        return None, None
    section = mesh.section(plane_origin=[0, 0, job.part.section_z_mm], plane_normal=[0, 0, 1])
    if section is None:
        return job.part.section_z_mm, None
    return job.part.section_z_mm, section_diameter_mm(section.vertices, job.part.section_z_mm, 1e-6)


@dataclass(frozen=True)
class MeasuredSurface:
    """S_recon compensated by the tip radius, outliers removed."""

    points: np.ndarray  # (n, 3) surface points (mm)
    normals: np.ndarray  # (n, 3) unit normals toward the material
    centres: np.ndarray  # (n, 3) the probe-centre points they came from
    band: tuple[float, float]  # (μ_min, μ_max) of eq. 6
    extracted: int  # points in the band before outlier removal


def measured_surface(model, job: Job, radius: float) -> MeasuredSurface:
    """The run's measured surface from its model: S_recon extracted for an offset of the tip radius,
    compensated, statistical outliers removed (the runner's path; bench/remeasure.py --rebuild too)."""
    from metrology.surface import compensate, remove_outliers

    s = model.surface(job.part.workspace_min_mm, job.part.workspace_max_mm, offset_mm=radius)
    points = compensate(s.points, s.normals, radius)
    keep = remove_outliers(points, job.surface.outlier_neighbors, job.surface.outlier_std_ratio)
    return MeasuredSurface(points[keep], s.normals[keep], s.points[keep], s.band, len(points))


def surface_metrics(job: Job, mesh, surface: MeasuredSurface, radius: float, band_mm: float | None = None):
    """Reconstruction metrics of a measured surface against the reference (the section band from the
    job unless given), and the section height they used."""
    from metrology.measure import reconstruction_metrics, reference_samples

    z, nominal = nominal_section(job, mesh)
    reference = reference_samples(mesh, job.part.workspace_min_mm, job.part.workspace_max_mm, radius,
                                  rng=np.random.default_rng(job.seed), start_mm=job.part.start_mm)
    m = reconstruction_metrics(surface.points, mesh, reference, z, nominal,
                               job.surface.section_band_mm if band_mm is None else band_mm, surface.normals)
    return m, z


def run_job(job: Job, out: str | Path | None = None, runs_root: str | Path = "runs", db: str | Path | None = None,
            resume: str | Path | None = None, progress: bool = True, viewer: bool = False) -> RunOutcome:
    """Run an inspection job end to end (or resume one) into its run directory."""
    run_dir = RunDirectory(resume) if resume is not None else RunDirectory.create(job.name, out, runs_root)
    log = run_dir.open_log()
    started = time.perf_counter()
    log.info("metrology %s: job %s from %s%s", __version__, job.name, job.source, " (resumed)" if resume else "")
    if resume is None:
        run_dir.write_text("job.toml", job_to_toml(job))
        run_dir.write_text("probe.toml", Path(job.probe.file).read_text(encoding="utf-8"))
    results = RunResults(
        run_id=run_dir.run_id, job_name=job.name, part_name=job.part.name or job.part.generator or "",
        part_serial=job.part_serial, operator=job.operator, seed=job.seed, started_utc=utc_now().isoformat(),
        software_version=__version__, status="incomplete",
    )
    session = _Session(job, run_dir, log, progress)
    try:
        session.explore(resume is not None)
    except SafetyStop as exc:
        log.error("safety stop: %s", exc)
        _finish(session, results, "safety_stop", str(exc), started, db)
        raise RunFailed(f"{exc}; the data so far is in {run_dir.path}", run_dir, exc.exit_code) from None
    except KeyboardInterrupt:
        log.warning("interrupted after %d updates; resume with --resume %s", session.updates, run_dir.path)
        results.message = f"interrupted after {session.updates} updates; resume with --resume {run_dir.path}"
        results.stats = session.stats(started)
        run_dir.write_results(results)
        raise
    except Exception as exc:
        log.exception("run failed")
        exc.run_dir = run_dir
        raise
    session.reconstruct()
    results.features = session.measure_features()
    results.verdict = part_verdict(results.features)
    _finish(session, results, "complete", "", started, db)
    session.drop_trace_parts()
    if viewer:
        session.spawn_viewer()
    return RunOutcome(run_dir, results)


def _finish(session, results: RunResults, status: str, message: str, started: float, db) -> None:
    results.status = status
    results.finished_utc = utc_now().isoformat()
    results.metrics = session.metrics
    results.stats = session.stats(started)
    results.missing = list(MISSING_STAGES)
    results.calibration = session.calibration.summary
    results.message = message or (f"{session.updates} ER-GPIS updates, {len(session.model.contacts)} contacts, "
                                  f"{len(results.features)} features: part {results.verdict}")
    session.write_trace()
    session.write_recording()
    session.run_dir.write_results(results)
    session.write_reports()
    if db is not None:
        with ResultsDatabase(db) as database:
            database.add_run(results, session.run_dir.path)
    for stage in MISSING_STAGES:
        session.log.warning("not yet produced: %s", stage)


class _Session:
    """The live objects of one run: cell, motion, model, explorer, and what they produced."""

    def __init__(self, job: Job, run_dir: RunDirectory, log, progress: bool):
        self.job, self.run_dir, self.log, self.show_progress = job, run_dir, log, progress
        self.mesh = reference_mesh(job)
        self.calibration = calibration_in_use(job, log)
        self.metrics: dict = {}
        self.policy_steps: dict[str, int] = {}
        self.variance_trace: list[float] = []
        self.surface_points = None
        self.surface_errors = None  # a SurfaceErrors over the surface points, for the features
        self.surface_mesh = None  # (vertices, faces) of surface_mesh.ply
        self.model = None
        self.explorer = None
        self.cell = None

    @property
    def updates(self) -> int:
        return self.explorer.updates if self.explorer is not None else 0

    # --- exploration ----------------------------------------------------------------

    def _open(self, start: np.ndarray, rng: np.random.Generator):
        self.cell, mc = open_cell(self.job, start, rng, mesh=self.mesh, compensator=self.calibration.compensator,
                                  arm_model=self.calibration.arm_model)
        how = "F/T calibration record" if self.calibration.compensator is not None else \
            f"a tare over {TARE_CYCLES} samples in free space (no F/T calibration record)"
        self.log.info("contact force: bias and tool gravity removed with %s", how)
        return mc

    def _open_free(self, setpoint: np.ndarray, normal: np.ndarray, rng: np.random.Generator):
        """Reopen the cell for a resume at the first free position: backed off along the last
        force, farther each try, then straight up to the top of the workspace, then the job's
        start; the recontact policy brings the probe back to the surface from there."""
        from metrology.errors import CellError

        lo, hi = np.asarray(self.job.part.workspace_min_mm), np.asarray(self.job.part.workspace_max_mm)
        tries = [setpoint + d * normal for d in (RESUME_BACKOFF_MM, 2 * RESUME_BACKOFF_MM, 4 * RESUME_BACKOFF_MM)]
        tries.append(np.array([setpoint[0], setpoint[1], hi[2]]))
        tries.append(np.asarray(self.job.part.start_mm, dtype=np.float64))  # free when the run began
        for start in tries:
            try:
                return self._open(np.clip(start, lo, hi), rng)
            except CellError:
                continue
        raise MetrologyError(f"cannot resume: every start near {np.round(setpoint, 3).tolist()} mm is in contact")

    def explore(self, resumed: bool) -> None:
        from metrology.explore import Explorer
        from metrology.gpis import ERGPIS
        from metrology.planner import RECONTACT

        job = self.job
        checkpoint = self.run_dir.file("checkpoint.npz")
        if resumed and checkpoint.exists():
            state = dict(np.load(checkpoint))
            updates = int(state["updates"])
            rng = np.random.default_rng([job.seed, updates])  # documented: the resumed stream differs
            self.model = ERGPIS.from_state(job.gpis, rng, state)
            mc = self._open_free(state["setpoint"], state["last_normal"], rng)
            self.explorer = Explorer(job, mc, self.model, rng)
            self.explorer.updates = updates
            self.explorer.last_normal = state["last_normal"]
            self.explorer.planner.policy = RECONTACT
            self.policy_steps = {k: int(v) for k, v in zip(state["policy_names"], state["policy_counts"], strict=True)}
            self.variance_trace = list(state["variance_trace"])
            self.arm_time_before = float(state["arm_time_s"])
            self.log.info("resumed at update %d with %d contacts", updates, len(self.model.contacts))
        else:
            rng = np.random.default_rng(job.seed)
            self.model = ERGPIS(job.gpis, rng)
            mc = self._open(np.asarray(job.part.start_mm, float), rng)
            self.explorer = Explorer(job, mc, self.model, rng)
            self.arm_time_before = 0.0
            self._record(self.explorer.approach())
        self.log.info("exploring: budget %d updates, GP device %s", job.update_budget, self.model.device)
        with _progress(self.show_progress, job.update_budget, self.updates) as bar:
            while self.updates < job.update_budget:
                rec = self.explorer.iteration()
                self._record(rec)
                self._checkpoint()
                bar(self)
        self.log.info("exploration done: %d updates, %d contacts", self.updates, len(self.model.contacts))

    def _record(self, rec) -> None:
        """Keep an iteration's trace (atomically, one part file per update) and its statistics."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        for policy, steps in rec.policy_steps.items():
            self.policy_steps[policy] = self.policy_steps.get(policy, 0) + steps
        self.variance_trace.extend(rec.probe_variance)
        t = rec.trace
        if not t:
            return
        contact = np.linalg.norm(t["force_n"], axis=1) > self.job.exploration.contact_threshold_n
        table = pa.table({
            "t_s": t["t_s"] + self.arm_time_before,
            **{f"commanded_{a}_mm": t["commanded_mm"][:, i] for i, a in enumerate("xyz")},
            **{f"reported_{a}_mm": t["reported_mm"][:, i] for i, a in enumerate("xyz")},
            **{f"f{a}_n": t["force_n"][:, i] for i, a in enumerate("xyz")},
            "fresh": t["fresh"], "contact": contact, "policy": t["policy"].astype(np.int8),
            "update": t["update"].astype(np.int32),
        })
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink)
        part = self.run_dir.file("trace") / f"part-{rec.update:05d}-{int(t['t_s'][0] * 1000):09d}.parquet"
        atomic_write_bytes(part, sink.getvalue().to_pybytes())

    def _checkpoint(self) -> None:
        import io

        state = self.model.state()
        state |= {"setpoint": self.explorer.mc.setpoint, "last_normal": self.explorer.last_normal,
                  "policy_names": np.array(list(self.policy_steps), dtype=str),
                  "policy_counts": np.array(list(self.policy_steps.values())),
                  "variance_trace": np.array(self.variance_trace),
                  "arm_time_s": np.array(self.arm_time_before + self.cell.time_s)}
        buf = io.BytesIO()
        np.savez(buf, **state)
        atomic_write_bytes(self.run_dir.file("checkpoint.npz"), buf.getvalue())

    # --- reconstruction and metrics ---------------------------------------------------

    def reconstruct(self) -> None:
        job = self.job
        t0 = time.perf_counter()
        radius = self.calibration.tip_radius_mm
        source = "probe qualification record" if "probe" in self.calibration.summary else "nominal: no record"
        self.log.info("tip radius %.4f mm (%s)", radius, source)
        surface = measured_surface(self.model, job, radius)
        self.surface_points, self.surface_normals = surface.points, surface.normals
        self.log.info("surface: %d points in the band, %d after outlier removal (%.1f s)", surface.extracted,
                      len(surface.points), time.perf_counter() - t0)
        t0 = time.perf_counter()
        # σ along the normals, for the metrics' median, at a sample of the points: the features draw
        # their own errors from the joint posterior over their regions (surface_errors).
        sample = np.random.default_rng([job.seed, 2]).permutation(len(surface.centres))[:SIGMA_SAMPLE]
        sigma = self.model.surface_sigma_mm(surface.centres[np.sort(sample)])
        sigma_median = float(np.median(sigma)) if len(sigma) else float("nan")
        scatter = self.model.contact_scatter()
        self.surface_errors = self.model.surface_errors(surface.centres, scatter)
        self.log.info("surface σ along the normals at %d of the points: median %.4f mm (%.1f s)", len(sigma),
                      sigma_median, time.perf_counter() - t0)
        self.log.info("contact errors along the strokes (%d runs): %.4f mm correlated (lag-1 %.2f) and %.4f mm white; "
                      "the features' errors are drawn %.2f times the posterior's", scatter.runs, scatter.correlated_sd_mm,
                      scatter.autocorrelation, scatter.white_sd_mm, scatter.inflation)
        _write_ply(self.run_dir.file("surface.ply"), self.surface_points, self.surface_normals)
        m, z = surface_metrics(job, self.mesh, surface, radius)
        self.metrics = m.as_dict() | {"section_z_mm": z, "band": list(surface.band),
                                      "surface_sigma_mm_median": sigma_median,
                                      "contact_error_correlated_mm": scatter.correlated_sd_mm,
                                      "contact_error_white_mm": scatter.white_sd_mm,
                                      "contact_error_autocorrelation": scatter.autocorrelation,
                                      "uncertainty_inflation": scatter.inflation}
        if job.surface.mesh:
            try:
                self.metrics["mesh_area_mm2"] = self.write_mesh(radius)
            except Exception:  # noqa: BLE001 - a mesh problem must not lose the measurement
                self.log.exception("could not write surface_mesh.ply")
        self.log.info("metrics: CD %.3f mm², RMSD %.3f mm, diameter error %s mm", m.chamfer_mm2, m.rmsd_mm,
                      f"{m.diameter_error_mm:.3f}" if m.diameter_error_mm is not None else "n/a")

    def write_mesh(self, radius: float) -> float:
        """surface_mesh.ply: the triangle mesh of the probe-centre level, tip-compensated; its area (mm²)."""
        from metrology.surface import compensate_mesh

        t0 = time.perf_counter()
        mesh = self.model.mesh(self.job.part.workspace_min_mm, self.job.part.workspace_max_mm)
        vertices, faces = compensate_mesh(mesh.vertices, mesh.normals, mesh.faces, radius)
        _write_mesh_ply(self.run_dir.file("surface_mesh.ply"), vertices, faces)
        self.surface_mesh = (vertices, faces)
        a, b, c = (vertices[faces[:, i]] for i in range(3))
        area = float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())
        self.log.info("surface mesh: %d vertices, %d faces, %.0f mm²; %d faces folded by the compensation dropped (%.1f s)",
                      len(vertices), len(faces), area, len(mesh.faces) - len(faces), time.perf_counter() - t0)
        return area

    def measure_features(self) -> list:
        from metrology.features import feature_result

        rng = np.random.default_rng([self.job.seed, 1])
        results = []
        for feature in self.job.features:
            r = feature_result(feature, self.surface_points, self.surface_normals, self.surface_errors, rng)
            self.log.info("feature %s: %s %s (U %s, k = 2) %s — %s", r.name, fmt_value(r.measured), r.unit, fmt_uncertainty(r.uncertainty, r.uncertainty_lower),
                          r.verdict, r.note)
            results.append(r)
        return results

    def stats(self, started: float) -> dict:
        arm = self.arm_time_before + (self.cell.time_s if self.cell is not None else 0.0)
        return {"updates": self.updates, "contacts": int(len(self.model.contacts)) if self.model else 0,
                "void_points": int(len(self.model.void)) if self.model else 0,
                "policy_steps": dict(self.policy_steps), "arm_time_s": round(arm, 3),
                "wall_time_s": round(time.perf_counter() - started, 3),
                "peak_memory_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                "gp_device": str(self.model.device) if self.model else "",
                "gp_points": {"e_gpis": self.model.egpis.n if self.model else 0,
                              "r_gpis": self.model.rgpis.n if self.model and self.model.rgpis is not None else 0},
                "probe_variance": [round(v, 6) for v in self.variance_trace]}

    # --- files ------------------------------------------------------------------------

    def write_trace(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        parts = sorted(self.run_dir.file("trace").glob("part-*.parquet"))
        if not parts:
            return
        table = pa.concat_tables([pq.read_table(p) for p in parts])
        sink = pa.BufferOutputStream()
        pq.write_table(table.sort_by("t_s"), sink)
        atomic_write_bytes(self.run_dir.file("trace.parquet"), sink.getvalue().to_pybytes())

    def write_reports(self) -> None:
        from metrology.report import write_reports

        try:
            for path in write_reports(self.run_dir.path, self.job.report.formats, self.mesh):
                self.log.info("wrote %s", path.name)
        except Exception:  # noqa: BLE001 - a report problem must not lose the measurement
            self.log.exception("could not write the report; regenerate it with: metrology report %s", self.run_dir.path)

    def drop_trace_parts(self) -> None:
        """After a complete run trace.parquet holds every row; the per-update parts go."""
        import shutil

        if self.run_dir.file("trace.parquet").exists():
            shutil.rmtree(self.run_dir.file("trace"), ignore_errors=True)

    def write_recording(self) -> None:
        from metrology.viz import write_recording

        try:
            write_recording(self.run_dir, self.mesh, self.model.contacts if self.model else None,
                            self.surface_points, self.variance_trace, self.surface_mesh)
        except Exception:  # noqa: BLE001 - a recording problem must not lose the measurement
            self.log.exception("could not write recording.rrd")

    def spawn_viewer(self) -> None:
        import shutil
        import subprocess

        exe = shutil.which("rerun")
        if exe is None:
            self.log.warning("--viewer: no rerun viewer installed; open recording.rrd elsewhere")
            return
        subprocess.Popen([exe, str(self.run_dir.file("recording.rrd"))])


def _write_mesh_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    header = ("ply\nformat binary_little_endian 1.0\n"
              "comment metrology surface mesh: tip-compensated, mm; faces wound away from the material\n"
              f"element vertex {len(vertices)}\nproperty double x\nproperty double y\nproperty double z\n"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    rows = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    rows["n"], rows["v"] = 3, faces
    atomic_write_bytes(path, header.encode() + np.asarray(vertices, dtype="<f8").tobytes() + rows.tobytes())


def _write_ply(path: Path, points: np.ndarray, normals: np.ndarray) -> None:
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"comment metrology surface: tip-compensated points, mm; normals toward the material\n"
              f"element vertex {len(points)}\nproperty double x\nproperty double y\nproperty double z\n"
              "property double nx\nproperty double ny\nproperty double nz\nend_header\n")
    body = np.hstack([points, normals]).astype("<f8").tobytes()
    atomic_write_bytes(path, header.encode() + body)


class _progress:
    """A rich progress bar of updates, contacts, policy, σ²_E at the probe, arm and wall time."""

    def __init__(self, enabled: bool, budget: int, done: int):
        self.enabled, self.budget, self.done = enabled, budget, done

    def __enter__(self):
        if not self.enabled:
            return lambda session: None
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self.progress = Progress(TextColumn("exploring"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                                 TimeElapsedColumn(), transient=False)
        self.progress.__enter__()
        self.task = self.progress.add_task("updates", total=self.budget, completed=self.done, info="")

        def update(session):
            ex = session.explorer
            var = session.variance_trace[-1] if session.variance_trace else float("nan")
            info = (f"contacts {len(session.model.contacts)}  policy {ex.planner.policy}  σ²_E {var:.2e}  "
                    f"arm {session.arm_time_before + session.cell.time_s:.0f} s")
            self.progress.update(self.task, completed=session.updates, info=info)

        return update

    def __exit__(self, *exc):
        if self.enabled:
            self.progress.__exit__(*exc)
        return False
