"""The `metrology` command line: argument parsing over the library, and the exit codes.

`run`, `report` and `calibrate` import their packages inside the command: those bring torch,
Open3D, matplotlib and WeasyPrint (seconds), which `validate`, `schema` and `parts` do not need.
"""

from __future__ import annotations

import contextlib
import json
import logging
import signal
import sys
import tempfile
import traceback
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from metrology import __version__
from metrology.config import Job, load_job
from metrology.errors import (
    EXIT_INTERRUPTED,
    EXIT_PART_FAIL,
    EXIT_PART_UNPROVEN,
    EXIT_UNEXPECTED,
    EXIT_USAGE,
    JobError,
    MetrologyError,
)
from metrology.files import atomic_write_bytes
from metrology.parts import PARTS
from metrology.results import digits_of, fmt_interval, fmt_value

app = typer.Typer(
    name="metrology",
    help="CAD-free tactile CMM: explore a part by touch, reconstruct it with ER-GPIS, measure it.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)
parts_app = typer.Typer(
    help="The built-in parts: the paper's eight (OBJ.1-OBJ.8), the reference sphere and other "
    "shapes, for `[part] generator`.",
    no_args_is_help=True,
)
calibrate_app = typer.Typer(
    help="Probe qualification, F/T and arm calibration.", no_args_is_help=True
)
app.add_typer(parts_app, name="parts")
app.add_typer(calibrate_app, name="calibrate")
emulate_app = typer.Typer(
    help="Serve a real cell's protocols on the loopback interface, with the simulator's physics "
    "behind them (to test a real backend without the hardware).",
    no_args_is_help=True,
)
app.add_typer(emulate_app, name="emulate")
serve_app = typer.Typer(
    help="Serve the cell to other software: CMM programs over I++ DME.", no_args_is_help=True
)
app.add_typer(serve_app, name="serve")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"metrology {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool | None,
        typer.Option(
            "--version", "-V", callback=_version, is_eager=True, help="Print the version."
        ),
    ] = None,
) -> None:
    pass


JobPath = Annotated[Path, typer.Argument(help="Job file (TOML).", show_default=False)]


@app.command()
def validate(job: JobPath) -> None:
    """Check a job file, its probe and its part (the mesh, the start position): print `ok`, or
    one line per problem and exit 1."""
    loaded = load_job(job)
    _warn(job, loaded)
    typer.echo("ok")


def _warn(path: Path, job: Job) -> None:
    """The part checked against the job (JobError when it cannot run), and what a valid job will
    not get, as warnings before any arm time is spent."""
    from metrology.measure import checked_candidates, checked_reference, job_warnings

    mesh = checked_reference(job)
    checked_candidates(job)  # a library that cannot be read is refused before the run too
    for line in job_warnings(job, mesh):
        typer.echo(f"warning: {_printable(path)}: {line}", err=True)


def _say_calibration(job: Job) -> None:
    """The calibration records the run will use, or the warning that it has none, before any arm
    time is spent (a required record that is missing: the run refuses it, and records why)."""
    import logging

    from metrology.calibration import calibration_in_use
    from metrology.errors import CalibrationError

    quiet = logging.getLogger("metrology.cli.calibration")  # the run logs it to run.log itself
    quiet.addHandler(logging.NullHandler())
    quiet.propagate = False
    try:
        summary = calibration_in_use(job, quiet).summary
    except CalibrationError:
        return
    if "probe" in summary:
        p = summary["probe"]
        ft = f"; F/T record {Path(summary['ft']['file']).name}" if "ft" in summary else ""
        typer.echo(
            f"calibration: probe record {Path(p['file']).name} ({p['date_utc'][:10]}): tip r "
            f"{p['effective_radius_mm']:.4f} mm{ft}",
            err=True,
        )
    if "warning" in summary:
        used = (
            "it"
            if "probe" in summary
            else f"the nominal tip radius {summary['tip_radius_applied_mm']} mm"
        )
        typer.echo(f"warning: {summary['warning']}: using {used}", err=True)


def _viewer_can_open() -> bool:
    """Whether --viewer can show the run live here; where it cannot, say why and what to do."""
    from metrology.outputs import viewer_unavailable

    why = viewer_unavailable()
    if why is None:
        typer.echo("viewer: the run is shown live in the rerun viewer", err=True)
        return True
    typer.echo(
        f"warning: --viewer: {why}, so no viewer opens; the run writes recording.rrd to its "
        "directory: open it where there is a display with `rerun recording.rrd`",
        err=True,
    )
    return False


@app.command()
def schema() -> None:
    """Print the JSON Schema of job files (for editor completion)."""
    typer.echo(json.dumps(Job.model_json_schema(), indent=2))


DbOption = Annotated[
    str,
    typer.Option(
        "--db",
        "-d",
        help="Results database: an SQLite file, or a PostgreSQL server's URL "
        "(postgresql://user@host/db).",
    ),
]
HostOption = Annotated[
    str | None,
    typer.Option("--host", help="The xArm controller's address (instead of [cell.xarm] host)."),
]


def _with_host(job: Job, host: str | None) -> Job:
    """The job with the xArm's address from the command line (its job.toml records it)."""
    if host is None:
        return job
    if job.cell.backend != "xarm":
        raise MetrologyError(
            f'--host: the job\'s cell is [cell] backend = "{job.cell.backend}", not "xarm"'
        )
    xarm = job.cell.xarm.model_copy(update={"host": host})
    cell = job.cell.model_copy(update={"xarm": xarm})
    return job.model_copy(update={"cell": cell}).bound(job.source, job.probe_spec)


@app.command()
def run(
    job: JobPath,
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Run directory (default runs/<job>/<UTC time>/)."),
    ] = None,
    db: DbOption = "runs/results.sqlite",
    resume: Annotated[
        Path | None,
        typer.Option(
            "--resume", "-r", help="Continue the run in this directory from its checkpoint."
        ),
    ] = None,
    viewer: Annotated[
        bool,
        typer.Option(
            "--viewer",
            help="Show the run live in the rerun viewer (the venv's; needs a display).",
        ),
    ] = False,
    quiet: Annotated[
        bool, typer.Option("--quiet", "-q", help="Print the part verdict line only (no progress).")
    ] = False,
    no_progress: Annotated[
        bool, typer.Option("--no-progress", help="The whole summary, without the progress bar.")
    ] = False,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print results.json on stdout (no progress).")
    ] = False,
    fail_exit_code: Annotated[
        bool,
        typer.Option(
            "--fail-exit-code",
            help="Exit 6 when the part fails, 7 when it is indeterminate or not measured (for "
            "scripts; without it a run that ends exits 0 whatever its verdict).",
        ),
    ] = False,
    part_serial: Annotated[
        str | None,
        typer.Option(
            "--part-serial",
            "--serial",
            "-s",
            help="The part's serial (instead of the job's part_serial).",
        ),
    ] = None,
    operator: Annotated[
        str | None,
        typer.Option("--operator", "-u", help="Who runs it (instead of the job's operator)."),
    ] = None,
    host: HostOption = None,
) -> None:
    """Run an inspection job: explore, reconstruct, measure; write the run directory."""
    from metrology.run import RunInterrupted, run_job

    loaded = _with_host(load_job(job), host)
    overrides = {
        key: value
        for key, value in (("part_serial", part_serial), ("operator", operator))
        if value is not None
    }
    if overrides:  # the next part needs no job edit; the run's job.toml records the values
        loaded = loaded.model_copy(update=overrides).bound(loaded.source, loaded.probe_spec)
    _say_calibration(loaded)
    _warn(job, loaded)  # results.json keeps the warnings too
    if resume is not None and not (resume / "checkpoint.npz").is_file():
        raise MetrologyError(f"{resume}: no checkpoint.npz to resume from")
    if viewer:
        viewer = _viewer_can_open()
    try:
        outcome = run_job(
            loaded,
            out=out,
            db=db,
            resume=resume,
            progress=not (quiet or no_progress or as_json),
            viewer=viewer,
        )
    except RunInterrupted as exc:
        typer.echo(f"interrupted: {exc}", err=True)
        raise typer.Exit(EXIT_INTERRUPTED) from None
    r = outcome.results
    if as_json:
        typer.echo(outcome.run_dir.file("results.json").read_text(encoding="utf-8"), nl=False)
    elif quiet:
        typer.echo(f"part verdict: {r.verdict}")
    else:
        _print_summary(outcome, db)
    for warning in r.warnings:
        typer.echo(f"warning: {warning}", err=True)
    for stage in r.missing:
        typer.echo(f"not produced: {stage}", err=True)
    if fail_exit_code and r.verdict != "pass":
        raise typer.Exit(EXIT_PART_FAIL if r.verdict == "fail" else EXIT_PART_UNPROVEN)


@app.command()
def report(
    run_dir: Annotated[
        Path, typer.Argument(help="A run directory, or a folder of runs (its latest).")
    ],
    html_only: Annotated[bool, typer.Option("--html-only", help="Write report.html only.")] = False,
) -> None:
    """(Re)generate the HTML and PDF reports of a run directory (or of the latest run in a folder
    of runs, e.g. runs/demo)."""
    from metrology.outputs import write_reports

    run_dir = _latest_run(run_dir)
    for path in write_reports(run_dir, ("html",) if html_only else ("html", "pdf")):
        typer.echo(f"wrote {path}")


@app.command()
def reevaluate(
    run_dir: Annotated[Path, typer.Argument(help="A finished run's directory.")],
    job: Annotated[
        Path,
        typer.Option(
            "--job",
            "-j",
            exists=True,
            dir_okay=False,
            help="The job whose \\[\\[features]], \\[\\[alignments]], \\[measure], \\[surface] and "
            "\\[report] to measure the run by; its \\[part] and probe must be the run's.",
        ),
    ],
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Run directory (default runs/<job>/<UTC time>/)."),
    ] = None,
    db: DbOption = "runs/results.sqlite",
    quiet: Annotated[
        bool, typer.Option("--quiet", "-q", help="Print the part verdict line only.")
    ] = False,
) -> None:
    """Measure a finished run again with new or changed features, without probing: from its
    checkpoint, with today's code; a new run directory that names its source run."""
    from metrology.run import reevaluate as reevaluate_run

    loaded = load_job(job)
    _warn(job, loaded)
    outcome = reevaluate_run(run_dir, loaded, out=out, db=db, progress=not quiet)
    if quiet:
        typer.echo(f"part verdict: {outcome.results.verdict}")
        return
    typer.echo(f"re-evaluated run {outcome.results.source_run_uuid} ({run_dir})")
    _print_summary(outcome, db)


@app.command()
def spc(
    part: Annotated[
        str, typer.Option("--part", "-p", help="The part's name, as its runs have it.")
    ],
    db: DbOption = "runs/results.sqlite",
    feature: Annotated[
        str | None, typer.Option("--feature", "-f", help="One feature (default: every one).")
    ] = None,
    subgroup: Annotated[
        str | None,
        typer.Option(
            "--subgroup",
            "-g",
            help="X̄–R charts of subgroups: N consecutive runs (2-10), or runs of one day, "
            "operator or job; default: individuals and moving range.",
        ),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Report folder (default runs/spc/<part>/<UTC time>/)."),
    ] = None,
    html_only: Annotated[bool, typer.Option("--html-only", help="Write spc.html only.")] = False,
) -> None:
    """Control charts, rule violations, Cp/Cpk and Pp/Ppk, and U/T per feature of a part over
    its runs in the results database: a table here, an HTML and PDF report in --out."""
    from metrology.outputs import ResultsDatabase
    from metrology.outputs.spc import GROUP_KEYS, default_out, spc_report, write_spc_report

    group: int | str | None = subgroup
    if subgroup is not None:
        if subgroup.isdigit() and 2 <= int(subgroup) <= 10:
            group = int(subgroup)
        elif subgroup not in GROUP_KEYS:
            raise MetrologyError(
                f"--subgroup: {subgroup!r} is neither a size (2 to 10 runs) nor a key "
                f"(expected one of: {', '.join(GROUP_KEYS)})"
            )
    if "://" not in db and not Path(db).is_file():
        raise MetrologyError(f"{db}: no results database there (--db)")
    with ResultsDatabase(db) as database:
        analyses = spc_report(database, part, feature, group)
    _print_spc(analyses)
    folder = out or default_out(part)
    for path in write_spc_report(
        analyses, part, str(db), folder, group, ("html",) if html_only else ("html", "pdf")
    ):
        typer.echo(f"wrote {path}")


def _print_spc(analyses) -> None:
    """The SPC summary on the terminal."""
    from rich.console import Console
    from rich.table import Table

    table = Table(
        "feature", "n", "mean", "LSL", "USL", "σ within", "Cp", "Cpk", "Pp", "Ppk", "U/T", "rules"
    )
    for a in analyses:
        s = a.series
        table.add_row(
            f"{s.name} ({s.unit})",
            str(a.n),
            fmt_value(a.mean),
            fmt_value(s.lsl),
            fmt_value(s.usl),
            fmt_value(a.sigma_within),
            fmt_value(a.cp, 2),
            fmt_value(a.cpk, 2),
            fmt_value(a.pp, 2),
            fmt_value(a.ppk, 2),
            fmt_value(a.u_over_t, 3),
            ", ".join(f"{v.rule}@{v.label}" for v in a.violations[:6])
            + (" …" if len(a.violations) > 6 else "")
            or (a.note or "none"),
        )
    console = Console()
    if not console.is_terminal:
        console = Console(width=140)
    console.print(table)


@app.command()
def register(
    run_dirs: Annotated[list[Path], typer.Argument(help="Run directories.")],
    db: DbOption = "runs/results.sqlite",
) -> None:
    """Add (or replace) finished runs' rows in a results database from their results.json: a
    run whose database was out of reach when it finished, or runs copied to a shared server."""
    from metrology.outputs import ResultsDatabase
    from metrology.outputs.exports import RunRecord
    from metrology.results import RunResults

    with ResultsDatabase(db) as database:
        for folder in run_dirs:
            record = RunRecord.read(folder)
            try:
                results = RunResults.from_dict(record.results)
            except TypeError as exc:
                raise MetrologyError(
                    f"{folder / 'results.json'}: not a results record ({exc})"
                ) from None
            database.add_run(results, folder.resolve())
            typer.echo(f"registered run {results.run_uuid} ({folder}) in {database.label}")


@app.command()
def export(
    run_dirs: Annotated[
        list[Path],
        typer.Argument(
            help="A run directory (or a folder of runs: its latest); several: one file of them "
            "all (dfq, csv)."
        ),
    ],
    fmt: Annotated[
        str,
        typer.Option(
            "--format",
            "-f",
            help="qif (QIF 3.0 results), dfq (Q-DAS AQDEF transfer file) or csv (the feature "
            "table).",
        ),
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="The file to write; default: results.qif, results.dfq or features.csv in the "
            "run directory (several runs: required).",
        ),
    ] = None,
) -> None:
    """Export finished runs' results for an SPC or quality system: QIF 3.0, Q-DAS DFQ or CSV
    (features not measured are marked, never given a value)."""
    from metrology.outputs import export_run, export_runs

    if len(run_dirs) == 1:
        typer.echo(f"wrote {export_run(_latest_run(run_dirs[0]), fmt.lower(), out)}")
        return
    if out is None:
        raise MetrologyError("--out: several runs export to one file: name it")
    typer.echo(f"wrote {export_runs(run_dirs, fmt.lower(), out)} ({len(run_dirs)} runs)")


def _print_summary(outcome, db: str) -> None:
    """The run's summary on stdout: counts, reconstruction figures, the feature table, the
    files it wrote."""
    r = outcome.results
    m, st = r.metrics, r.stats
    typer.echo(
        f"{r.job_name}: {st['updates']} ER-GPIS updates, {st['contacts']} contacts, arm time "
        f"{st['arm_time_s']:.0f} s, wall time {st['wall_time_s']:.0f} s"
    )
    servo = st.get("servo", {})
    if servo.get("realtime") and servo.get("cycles"):
        typer.echo(
            f"servo: real time, {servo['period_ms']:g} ms period "
            f"({servo.get('scheduling', 'scheduling not recorded')}), jitter p99 "
            f"{servo['jitter_p99_ms']:.3f} ms (max {servo['jitter_max_ms']:.3f}), "
            f"{servo['late_cycles']} of {servo.get('slots', servo['cycles'])} cycles late, the "
            "arm waited "
            f"{servo['planner_wait_s']:.1f} s for the planner"
        )
    if "chamfer_mm2" in m:
        dia = (
            f"{m['diameter_error_mm']:.3f} mm" if m.get("diameter_error_mm") is not None else "n/a"
        )
        typer.echo(
            f"reconstruction: CD {m['chamfer_mm2']:.3f} mm², RMSD {m['rmsd_mm']:.3f} mm, diameter "
            f"error {dia}, coverage {m['coverage']:.0%}"
        )
    if r.features:
        from rich.console import Console
        from rich.table import Table

        table = Table(
            "feature",
            "type",
            "fit",
            "nominal",
            "measured",
            "deviation",
            "+tol",
            "−tol",
            "U (k=2)",
            "verdict",
        )

        for f in r.features:
            table.add_row(
                f.name,
                f.type,
                f"{f.geometry} {f.method}",
                fmt_value(f.nominal, digits_of(f.unit)),
                fmt_value(f.measured, digits_of(f.unit)),
                fmt_value(f.deviation, digits_of(f.unit)),
                fmt_value(f.tol_plus, digits_of(f.unit)),
                fmt_value(f.tol_minus, digits_of(f.unit)),
                fmt_interval(
                    f.type, f.measured, f.uncertainty, f.uncertainty_lower, digits_of(f.unit)
                ),
                f.verdict.upper() if f.verdict != "pass" else f.verdict,
            )
        console = Console()
        if not console.is_terminal:
            console = Console(width=140)  # a pipe or a log: do not squeeze the table to 80 columns
        console.print(table)
        typer.echo(f"part verdict: {r.verdict}")
    typer.echo(f"run directory: {outcome.run_dir.path}")
    for name in ("report.html", "report.pdf"):
        if outcome.run_dir.file(name).is_file():
            typer.echo(f"report: {outcome.run_dir.file(name)}")
    if outcome.run_dir.file("surface_mesh.ply").is_file():
        typer.echo(
            f"surface mesh: {outcome.run_dir.file('surface_mesh.ply')}  (tip-compensated, mm)"
        )
    typer.echo(f"recording: {outcome.run_dir.file('recording.rrd')}  (open with the rerun viewer)")
    typer.echo(f"database: {db}")


def _latest_run(path: Path) -> Path:
    """path itself when it is a run directory, else its newest run (by its results.json's time),
    said on stderr; path unchanged when it holds none (the report then says what is missing)."""
    if (path / "results.json").is_file() or not path.is_dir():
        return path
    runs = [p for p in path.iterdir() if (p / "results.json").is_file()]
    if not runs:
        return path
    latest = max(runs, key=lambda p: (p / "results.json").stat().st_mtime)
    typer.echo(f"latest run in {path}: {latest}", err=True)
    return latest


def _calibrate(job: Path, routine, label: str):
    """Load a calibration job, run its routine with a progress bar, write the record."""
    from metrology.calibration import write_record

    loaded = load_job(job)
    if loaded.calibration.directory is None:
        raise MetrologyError(f"{job}: calibration.directory: required, the record is written there")
    progress, update = _progress(label)
    with progress:
        record = routine(loaded, update)
    return record, write_record(loaded.calibration.directory, record)


def _progress(label: str):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    progress = Progress(TextColumn(label), BarColumn(), MofNCompleteColumn())
    task = progress.add_task(label, total=None)
    return progress, lambda done, total: progress.update(task, completed=done, total=total)


@calibrate_app.command("probe")
def calibrate_probe(job: JobPath) -> None:
    """Probe qualification: 25 touches on a reference sphere (ISO 10360-5 pattern), LSQ sphere."""
    from metrology.calibration import ProbeRecord, qualify_probe
    from metrology.outputs import write_qualification_report
    from metrology.run import source_commit

    record, path = _calibrate(job, qualify_probe, "probing")
    assert isinstance(record, ProbeRecord)
    typer.echo(
        f"probe {record.probe} on {record.artefact}: r_eff {record.effective_radius_mm:.4f} mm "
        f"(nominal {record.nominal_radius_mm:.4f}), σ {record.sigma_mm * 1000:.1f} µm, "
        f"P_Form.Sph.1x25 {record.p_form_mm * 1000:.1f} µm, P_Size.Sph.1x25 "
        f"{record.p_size_mm * 1000:+.1f} µm, centre offset "
        f"{np.round(record.tip_centre_offset_mm, 4).tolist()} mm"
    )
    for line in record.acceptance():
        typer.echo(f"acceptance (ISO 10360-5): {line}")
    if record.accepted is None:
        typer.echo(
            "acceptance: not judged (no MPE: set [calibrate] mpe_p_form_mm / mpe_p_size_mm, or the "
            "probe file's)"
        )
    typer.echo(f"record: {path}")
    loaded = load_job(job)
    for written in write_qualification_report(
        record, path, str(job), loaded.cell.backend == "sim", source_commit()
    ):
        typer.echo(f"report: {written}")
    if record.accepted is False:
        raise MetrologyError(
            f"{path.name}: the probe failed its acceptance test; the record is kept, and runs will "
            "not apply its r_eff"
        )


@calibrate_app.command("ft")
def calibrate_ft(job: JobPath) -> None:
    """F/T calibration: bias, tool mass and centre of mass from still poses."""
    from metrology.calibration import calibrate_ft as run_ft

    record, path = _calibrate(job, run_ft, "orientations")
    typer.echo(
        f"F/T: force bias {np.round(record.force_bias_n, 4).tolist()} N, torque bias "
        f"{np.round(record.torque_bias_nmm, 3).tolist()} N·mm, mass {record.mass_kg * 1000:.2f} g, "
        f"centre of mass {np.round(record.com_mm, 2).tolist()} mm (residuals "
        f"{record.residual_force_n:.4f} N, {record.residual_torque_nmm:.3f} N·mm; condition "
        f"{record.condition_number:.1f})"
    )
    typer.echo(f"record: {path}")


@calibrate_app.command("arm")
def calibrate_arm(job: JobPath) -> None:
    """Arm kinematic calibration: touch a reference sphere at several placements from several tool
    orientations, identify the kinematic errors by least squares, verify on fresh poses."""
    from metrology.calibration import calibrate_arm as run_arm

    record, path = _calibrate(job, run_arm, "touches")
    typer.echo(
        f"arm {record.model}: {record.touches} touches on {record.placements} placements, "
        f"{len(record.identified)} parameters identified (condition "
        f"{record.condition_number:.0f}), unobservable: {', '.join(record.unobservable) or 'none'}"
    )
    typer.echo(
        f"residual {record.residual_rms_mm * 1000:.1f} µm RMS; fresh touches "
        f"({record.verify_touches}): sphere residual {record.verify_before_rms_mm * 1000:.1f} → "
        f"{record.verify_after_rms_mm * 1000:.1f} µm RMS"
    )
    if record.volumetric_before_mm is not None:
        (b_rms, b_max), (a_rms, a_max) = record.volumetric_before_mm, record.volumetric_after_mm
        typer.echo(
            f"tip error against the simulator's truth before: {record.absolute_before_mm[0]:.3f} "
            f"mm RMS ({record.absolute_before_mm[1]:.3f} max); volumetric (rigidly aligned) "
            f"{b_rms:.3f} mm RMS ({b_max:.3f} max) → {a_rms:.4f} mm RMS ({a_max:.4f} max)"
        )
    typer.echo(f"record: {path}")


@emulate_app.command("xarm")
def emulate_xarm(
    job: JobPath,
    port: Annotated[
        int, typer.Option("--port", "-p", help="The controller's command port (UFACTORY: 502).")
    ] = 502,
    ft: Annotated[
        str,
        typer.Option("--ft", help='The F/T sensor: "xarm" (in the report) or "netft" (ATI RDT).'),
    ] = "xarm",
    rdt_port: Annotated[int, typer.Option("--rdt-port", help="Net F/T RDT port (UDP).")] = 49152,
    http_port: Annotated[
        int, typer.Option("--http-port", help="Net F/T configuration page port (TCP).")
    ] = 80,
    host: Annotated[
        str, typer.Option("--host", help="Loopback address to serve on (127.x.x.x).")
    ] = "127.0.0.1",
) -> None:
    """An xArm controller (UFACTORY's protocol, real-time report on port 30003) with the job's
    simulated part, probe, noise, faults and xArm 6 kinematics behind it; with --ft netft an ATI
    Net F/T beside it. Serves until Ctrl-C."""
    import gc
    import time

    from metrology.emulate import XArmEmulator

    if ft not in ("xarm", "netft"):
        raise MetrologyError(f'--ft: expected "xarm" or "netft", got {ft!r}')
    loaded = load_job(job)
    try:
        emulator = XArmEmulator(loaded, port, ft, rdt_port, http_port, host)
    except (OSError, ValueError) as exc:
        raise MetrologyError(f"emulate xarm: {exc}") from exc
    # A controller has no garbage collector: what the emulator holds once it is built (the
    # job's modules, the part, the simulator) is left out of every later collection, which then
    # walks only what serving makes, so that no collection of it stalls a client's setpoint.
    gc.collect()
    gc.freeze()
    with emulator:
        typer.echo(
            f"xArm controller on {host}:{emulator.control_port} (real-time report "
            f"{host}:30003), part {loaded.part.name or loaded.part.generator}"
        )
        if emulator.netft is not None:
            typer.echo(
                f"Net F/T on {host}: RDT udp/{emulator.netft.rdt_port}, configuration "
                f"http://{host}:{emulator.netft.http_port}/netftapi2.xml"
            )
        typer.echo(
            f'the job\'s cell: [cell] backend = "xarm", ft = "{ft}"; [cell.xarm] host = '
            f'"{host}", control_port = {emulator.control_port}'
            + (
                f'; [cell.netft] host = "{host}", rdt_port = {emulator.netft.rdt_port}, '
                f"http_port = {emulator.netft.http_port}"
                if emulator.netft is not None
                else ""
            )
        )
        try:  # from the line that says so, Ctrl-C stops it cleanly
            typer.echo("serving; Ctrl-C stops")
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            typer.echo(
                f"stopped after {emulator.servo_commands} servo setpoints; "
                + emulator.stall_figures()
            )


@serve_app.command("ippdme")
def serve_ippdme(
    job: JobPath,
    host: Annotated[
        str,
        typer.Option(
            "--host", help="Address to listen on (the loopback interface unless told otherwise)."
        ),
    ] = "127.0.0.1",
    port: Annotated[
        int, typer.Option("--port", "-p", help="TCP port (the standard's is 1294).")
    ] = 1294,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Where each session's record goes (default: runs/)."),
    ] = None,
    sessions: Annotated[
        int | None, typer.Option("--sessions", help="Stop after this many client sessions.")
    ] = None,
) -> None:
    """An I++ DME server (VDMA 8722, I++ DME 1.4's session layer) driving the job's cell: CMM
    software (PC-DMIS, CALYPSO, Metrolog …) connects as to a CMM, one client at a time. Each
    session's record (session.log, points.csv) goes to its own directory. Serves until Ctrl-C."""
    from metrology.serve import DME_VERSION, DmeServer

    loaded = load_job(job)
    root = out if out is not None else Path("runs")
    try:
        server = DmeServer(loaded, root, host, port)
    except OSError as exc:
        raise MetrologyError(f"serve ippdme: cannot listen on {host}:{port}: {exc}") from exc
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    typer.echo(
        f"I++ DME {DME_VERSION} server on {server.address[0]}:{server.address[1]}, tool "
        f"{loaded.probe_spec.name!r}, part {loaded.part.name or loaded.part.generator}; session "
        f"records under {root}; Ctrl-C stops"
    )
    try:
        server.serve(sessions)
    except KeyboardInterrupt:
        server.shutdown()
    typer.echo(f"stopped after {server.sessions} session(s)")


@parts_app.command("list")
def parts_list() -> None:
    """List the built-in parts with their nominal section diameters, and how many there are."""
    from rich.console import Console
    from rich.table import Table

    paper = sum(name.startswith("obj") for name in PARTS)
    table = Table(
        "name",
        "part",
        "type",
        "section z (mm)",
        "circumscribed Ø (mm)",
        caption=f"{len(PARTS)} built-in parts ({paper} of them the paper's benchmark, "
        f"OBJ.1-OBJ.{paper})",
    )
    for spec in PARTS.values():
        p = spec.params()
        table.add_row(
            spec.name,
            spec.title,
            spec.type,
            f"{spec.section_z(p):.2f}",
            f"{spec.nominal_diameter_mm(p):.3f}",
        )
    Console().print(table)


@parts_app.command("export")
def parts_export(
    name: Annotated[str, typer.Argument(help="Part name, e.g. obj1.")],
    out: Annotated[Path, typer.Argument(help="Output mesh (.stl, .ply or .obj).")],
) -> None:
    """Write a benchmark part's mesh (mm) to a file."""
    if name not in PARTS:
        raise MetrologyError(f"unknown part {name!r} (expected one of {', '.join(PARTS)})")
    suffix = out.suffix.lower().lstrip(".")
    if suffix not in ("stl", "ply", "obj"):
        raise MetrologyError(f"{out}: expected a .stl, .ply or .obj file name")
    mesh = PARTS[name].mesh()
    data = mesh.export(file_type=suffix)
    atomic_write_bytes(out, data if isinstance(data, bytes) else data.encode())
    typer.echo(f"{out}: {name}, {len(mesh.faces)} triangles, watertight, mm")


def _crash_log(exc: BaseException) -> Path:
    """Where the traceback of an unexpected error goes: the run log when there is one."""
    run_dir = getattr(exc, "run_dir", None)
    path = (
        Path(run_dir.file("run.log"))
        if run_dir is not None
        else Path(tempfile.gettempdir()) / "metrology-crash.log"
    )
    with path.open("a", encoding="utf-8") as fh:
        fh.write("".join(traceback.format_exception(exc)))
    return path


@contextlib.contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM (a service manager stopping the run, `kill`) ends a command as Ctrl-C does: a run
    keeps its checkpoint, writes results.json and exits 130."""

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread: leave signals to its owner
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _os_error(exc: OSError) -> int:
    """An error of the file system, named by its path (the traceback goes to the log): exit 1,
    it is the machine's state, not a defect."""
    where = f"{_printable(exc.filename)}: " if exc.filename else ""
    try:
        log = f" (traceback in {_crash_log(exc)})"
    except OSError:  # the log cannot be written either (the same full disk)
        log = ""
    run_dir = getattr(exc, "run_dir", None)
    kept = f"; the data so far is in {run_dir.path}" if run_dir is not None else ""
    print(f"error: {where}{exc.strerror or exc}{kept}{log}", file=sys.stderr)
    return 1


def _printable(value: object) -> str:
    """A path as the terminal shows it: control characters (a newline in a name) escaped."""
    text = str(value)
    return text if text.isprintable() else repr(text)[1:-1]


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    with _terminate_as_interrupt(), warnings.catch_warnings():
        warnings.showwarning = _one_line_warning  # a run sends its own to run.log
        return _main(argv)


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A Python warning on the terminal as one line, without the source line under it."""
    print(f"warning: {category.__name__}: {_printable(message)}", file=sys.stderr)


def _main(argv: list[str] | None) -> int:
    try:
        command = typer.main.get_command(app)
        # Non-standalone, typer returns exit codes (130 for Ctrl-C) instead of raising them.
        code = command.main(args=argv, prog_name="metrology", standalone_mode=False)
    except JobError as exc:
        for line in exc.problems:
            print(_printable(line), file=sys.stderr)
        return exc.exit_code
    except MetrologyError as exc:
        print(f"error: {_printable(exc)}", file=sys.stderr)
        return exc.exit_code
    except typer.Exit as exc:
        return exc.exit_code
    except (KeyboardInterrupt, typer.Abort):
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:  # the file system refused: a full disk, a read-only folder, a lost mount
        return _os_error(exc)
    except typer.TyperException as exc:  # usage errors of typer's own click
        exc.show()  # type: ignore[attr-defined]  # click's ClickException, which typer re-exports
        return getattr(exc, "exit_code", EXIT_USAGE)
    except Exception as exc:  # noqa: BLE001 - the last line of defence: log, do not spray tracebacks
        log = _crash_log(exc)
        print(
            f"unexpected error: {type(exc).__name__}: {exc} (traceback in {log})", file=sys.stderr
        )
        return EXIT_UNEXPECTED
    if code == EXIT_INTERRUPTED:
        print("interrupted", file=sys.stderr)
    return code if isinstance(code, int) else 0


def console() -> None:
    """The `metrology` console script."""
    sys.exit(main())
