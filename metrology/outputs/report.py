"""Inspection reports (HTML and PDF) from a run directory.

`build_context` reads the run directory (results.json, job.toml, trace.parquet, surface.ply and
the reference mesh) and draws the figures; the Jinja2 templates in report_templates/ only
format. The HTML is self-contained (figures embedded as data URIs); the PDF is rendered from
the same HTML by WeasyPrint with the print stylesheet's page headers, footers and numbers.
"""

from __future__ import annotations

import base64
import io
import json
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from markupsafe import Markup

from metrology import __version__
from metrology.calibration import ProbeRecord
from metrology.config import PROFILES, FeatureSection, PartSection
from metrology.control import POLICY_CODES, POLICY_COLOURS
from metrology.errors import MetrologyError
from metrology.files import atomic_write_bytes, atomic_write_text
from metrology.geometry import ClosestPoints
from metrology.measure import (
    fit_circle,
    fit_sphere,
    fitted_deviations,
    nominal_mesh,
    reference_mesh,
)
from metrology.outputs.ply import read_points
from metrology.outputs.rundir import RunDirectory
from metrology.results import NON_NEGATIVE, digits_of, fmt_interval, fmt_value

TEMPLATES = Path(__file__).resolve().parents[2] / "report_templates"
VERDICT_MARK = {
    "pass": "✓ PASS",
    "fail": "✗ FAIL",
    "indeterminate": "INDETERMINATE",
    "not_measured": "NOT MEASURED",
}


def write_reports(
    run_dir: str | Path,
    formats=("html", "pdf"),
    mesh: trimesh.Trimesh = None,
    results: dict[str, Any] | None = None,
) -> list[Path]:
    """Render the run's reports into its directory; returns the files written. mesh: the reference
    mesh when the caller already holds it (the runner), else it is rebuilt from the run's job;
    results: the record to report when results.json does not hold it yet (the runner writes it
    last)."""
    run = RunDirectory(run_dir)
    html = render_html(build_context(run, mesh, results))
    return _write(html, run.file("report.html"), formats)


def _write(html: str, html_path: Path, formats) -> list[Path]:
    """An HTML report and its PDF (html_path with .pdf), as formats ask: the files written."""
    written = []
    if "html" in formats:
        written.append(atomic_write_text(html_path, html))
    if "pdf" in formats:
        from weasyprint import HTML

        pdf = HTML(string=html, base_url=str(html_path.parent)).write_pdf()
        written.append(atomic_write_bytes(html_path.with_suffix(".pdf"), pdf))
    return written


def _render(template: str, **context) -> str:
    """A report template rendered with the reports' stylesheet."""
    css = (TEMPLATES / "report.css").read_text(encoding="utf-8")
    return _environment().get_template(template).render(css=css, **context)


def _environment():
    """The templates' Jinja2 environment with the filters every report uses."""
    from jinja2 import Environment, FileSystemLoader, select_autoescape

    env = Environment(
        loader=FileSystemLoader(TEMPLATES), autoescape=select_autoescape(["html", "j2"])
    )
    env.filters["num"] = fmt_value
    env.filters["css_string"] = _css_string
    return env


def write_qualification_report(
    record: ProbeRecord,
    record_path: str | Path,
    job_file: str,
    simulated: bool,
    commit: str = "",
    formats=("html", "pdf"),
) -> list[Path]:
    """The probe qualification's report beside its record (<record>.html, .pdf): the values, the
    acceptance test against the MPEs, the residual of each touch; commit: the source's."""
    record_path = Path(record_path)
    tips = np.asarray(record.points_mm, dtype=float)
    residuals = fit_sphere(tips).residuals
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.0, 2.2))
    ax.bar(np.arange(1, len(residuals) + 1), residuals * 1000, color="#1f5fa8")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("touch")
    ax.set_ylabel("radial residual (µm)")
    verdict = {True: "pass", False: "fail", None: "not_measured"}[record.accepted]
    u_um = 2 * record.sigma_mm / max(len(tips), 1) ** 0.5 * 1000
    html = _render(
        "qualification.html.j2",
        title=f"Probe qualification — {record.probe}",
        running_header=f"{record.probe} · qualification · {record.date_utc[:10]}",
        simulated=simulated,
        r=record,
        record_file=record_path.name,
        job_file=job_file,
        commit=commit,
        verdict=verdict,
        verdict_text={"pass": "✓ PASS", "fail": "✗ FAIL", "not_measured": "NOT JUDGED"}[verdict],
        acceptance=record.acceptance(),
        u_radius_um=fmt_value(u_um, 1),
        offset=", ".join(fmt_value(float(x)) for x in record.tip_centre_offset_mm),
        residual_plot=_uri(fig, "svg"),
    )
    return _write(html, record_path.with_suffix(".html"), formats)


SESSION_TOUCHES_SHOWN = 200  # a session report's touch table; the rest are in points.csv


def write_session_report(directory: str | Path, formats=("html", "pdf")) -> list[Path]:
    """An I++ DME session's report (report.html, .pdf) from its record (session.json,
    points.csv, trace.parquet): what served it, what the client asked, the cell's servo and
    contact force, the coordinate systems it set, its errors, every point (a 3-D view), each
    touch against its nominal, each scan."""
    import csv

    directory = Path(directory)
    session = json.loads((directory / "session.json").read_text(encoding="utf-8"))
    path = directory / "points.csv"
    rows = list(csv.DictReader(path.open(encoding="ascii"))) if path.is_file() else []
    touches = [r for r in rows if r["method"] == "PtMeas"]
    scans: dict[str, dict] = {}
    for r in rows:
        if r["method"] != "PtMeas":
            scan = scans.setdefault(r["tag"], {"tag": r["tag"], "method": r["method"], "n": 0})
            at = [fmt_value(float(r[k])) for k in ("x_mm", "y_mm", "z_mm")]
            scan.setdefault("first", at)
            scan["last"], scan["n"] = at, scan["n"] + 1
    by_method: dict[str, int] = {}
    for r in rows:
        by_method[r["method"]] = by_method.get(r["method"], 0) + 1
    cell = session.get("cell") or ""
    trace_path = directory / "trace.parquet"
    trace = _read(trace_path, None) if trace_path.is_file() else None
    html = _render(
        "session.html.j2",
        title=f"I++ DME session — {session.get('job') or directory.name}",
        running_header=f"{session.get('job', '')} · I++ DME session · "
        f"{session['started_utc'][:10]}",
        simulated=_simulated(cell) if cell else False,
        s=session,
        calibration=[f"{k}: {_plain(v)}" for k, v in session.get("calibration", {}).items()],
        by_method=sorted(by_method.items()),
        touches=[
            {k: v if k in ("tag", "method") or v == "" else float(v) for k, v in r.items()}
            for r in touches[:SESSION_TOUCHES_SHOWN]
        ],
        touches_left=max(0, len(touches) - SESSION_TOUCHES_SHOWN),
        deviations=_touch_deviations(touches),
        scans=list(scans.values()),
        view=_session_view(rows),
        force=None if trace is None else _force(trace, session.get("f_target_n", 1.0)),
    )
    return _write(html, directory / "report.html", formats)


def _plain(value) -> str:
    """A calibration summary's value in words: a record's fields as key value, comma-separated."""
    if isinstance(value, dict):
        return ", ".join(f"{k} {_plain(v)}" for k, v in value.items())
    if isinstance(value, list):
        return "(" + ", ".join(_plain(v) for v in value) + ")"
    return fmt_value(value) if isinstance(value, float) else str(value)


def _touch_deviations(touches: list[dict]) -> str | None:
    dev = [float(r["deviation_mm"]) * 1000 for r in touches if r.get("deviation_mm")]
    if not dev:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.0, 2.2))
    ax.bar(np.arange(1, len(dev) + 1), dev, color="#1f5fa8")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("touch")
    ax.set_ylabel("deviation along IJK (µm)")
    return _uri(fig, "svg")


def _session_view(rows: list[dict]) -> str | None:
    if not rows:
        return None
    plt = _plt()
    fig = plt.figure(figsize=(6.0, 4.2))
    ax = fig.add_subplot(projection="3d")
    xyz = ("x_mm", "y_mm", "z_mm")
    touches = np.array([[float(r[c]) for c in xyz] for r in rows if r["method"] == "PtMeas"])
    if len(touches):
        ax.scatter(*touches.T, s=18, color="#b00000", depthshade=False, label="PtMeas")
    colours = plt.get_cmap("tab10")
    scans = sorted({r["tag"] for r in rows if r["method"] != "PtMeas"})
    for k, tag in enumerate(scans):
        mine = [r for r in rows if r["tag"] == tag]
        p = np.array([[float(r[c]) for c in xyz] for r in mine])
        label = f"{tag} {mine[0]['method']}" if k < 8 else None
        ax.scatter(*p.T, s=3, color=colours(k % 10), depthshade=False, label=label)
    every = np.array([[float(r[c]) for c in xyz] for r in rows])
    centre, half = (every.max(0) + every.min(0)) / 2, max(float(np.ptp(every, 0).max()) / 2, 1.0)
    ax.set_xlim(centre[0] - half, centre[0] + half)  # one scale on the three axes
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.legend(loc="upper left", fontsize=7)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    return _uri(fig, "png")


def _simulated(cell: str) -> bool:
    """A run on the simulator, or on the xArm backend against its emulator (the simulator behind
    the controller's protocol): either is marked SIMULATED."""
    return cell == "sim" or cell.startswith("xarm-emulated")


def render_html(context: dict) -> str:
    """The report.html text of a report context (see build_context)."""
    env = _environment()
    env.filters["interval"] = lambda f: fmt_interval(
        f["type"], f["measured"], f["uncertainty"], f.get("uncertainty_lower"), digits_of(f["unit"])
    )
    env.filters["q"] = lambda value, f: fmt_value(value, digits_of(f.get("unit")))
    env.filters["element"] = element_line
    env.filters["tolbar"] = tolerance_bar
    env.filters["exceeds"] = exceeds
    env.filters["tolerance"] = tolerance_text
    env.filters["deg"] = lambda f: " °" if f.get("unit") == "deg" else ""
    context = dict(context, css=(TEMPLATES / "report.css").read_text(encoding="utf-8"))
    return env.get_template("report.html.j2").render(**context)


def build_context(
    run: RunDirectory, mesh: trimesh.Trimesh = None, results: dict[str, Any] | None = None
) -> dict:
    """Everything the templates show, computed from the run directory alone (and the reference mesh
    when given: it is the job's, rebuilt otherwise; and the results record when given)."""
    if results is None:
        if not run.file("results.json").is_file():
            raise MetrologyError(f"{run.path}: no results.json (is this a run directory?)")
        results = _read(run.file("results.json"), json.loads)
    job = _read(run.file("job.toml"), tomllib.loads) if run.file("job.toml").is_file() else {}
    probe = _read(run.file("probe.toml"), tomllib.loads) if run.file("probe.toml").is_file() else {}
    if not isinstance(results, dict) or not isinstance(results.get("features", []), list):
        raise MetrologyError(f"{run.file('results.json')}: not a results record")
    features = results.get("features", [])
    counts = {
        v: sum(f["verdict"] == v for f in features)
        for v in ("pass", "fail", "indeterminate", "not_measured")
    }
    stats, metrics = results.get("stats", {}), results.get("metrics", {})
    part_type = job.get("part", {}).get("type")
    figures: dict[str, Any] = {}
    deviations = None
    trace = _read(run.file("trace.parquet"), None) if run.file("trace.parquet").is_file() else None
    surface = _read(run.file("surface.ply"), None) if run.file("surface.ply").is_file() else None
    mesh = _reference_mesh(job) if mesh is None else mesh
    against = "reference"
    if surface is not None and len(surface):
        if mesh is not None:
            deviations = ClosestPoints(mesh).signed_distances(surface)
        else:  # no nominal: against each feature's fitted ideal geometry
            against = "fitted"
            deviations, owner = _fitted_deviations(run, job)
            figures["unmapped"] = int(np.sum(owner < 0))
            surface, deviations = surface[owner >= 0], deviations[owner >= 0]
    if surface is not None and deviations is not None and len(deviations):
        scale, basis = _deviation_scale(job)
        figures["deviation_map"] = _deviation_map(
            surface, deviations, job.get("part", {}).get("type") == "cavity", scale, against
        )
        figures["deviation_against"] = against
        figures["deviation_scale"] = {
            "limit_mm": scale if scale is not None else _p99(deviations),
            "basis": basis,
            "beyond": int(np.sum(np.abs(deviations) > scale)) if scale is not None else 0,
            "points": len(deviations),
        }
        figures["deviation_histogram"] = _histogram(deviations)
    figures["nominal"] = _nominal_comparison(run, job, results)
    figures["identified_nominal"] = _identified_comparison(run, job, results)
    if trace is not None:
        figures["trajectory"] = _trajectory(trace)
        figures["force"] = _force(trace, job.get("exploration", {}).get("f_target_n", 1.0))
    if stats.get("probe_variance"):
        figures["variance"] = _variance(stats["probe_variance"])
    if run.file("friction.csv").is_file() and metrics.get("friction"):
        table = np.genfromtxt(run.file("friction.csv"), delimiter=",", names=True, ndmin=1)
        if len(table):
            points = np.c_[table["x_mm"], table["y_mm"], table["z_mm"]]
            figures["friction_map"] = _friction_map(
                points, table["friction"], table["friction_sd"], part_type == "cavity"
            )
    figures["polar"] = [
        (f["name"], _polar(f))
        for f in features
        if f.get("profile") and f.get("measured") is not None and f["profile"]["angle_deg"]
    ]
    part = job.get("part", {})
    return {
        "title": job.get("report", {}).get("title")
        or f"Inspection report — {results.get('job_name', '')}",
        "results": results,
        "job": job,
        "part": part,
        "probe": probe,
        "cell": job.get("cell", {}),
        "gpis": job.get("gpis", {}),
        "features": features,
        "counts": counts,
        "metrics": metrics,
        "stats": stats,
        "verdict": results.get("verdict", "not_measured"),
        "verdict_mark": VERDICT_MARK,
        "figures": figures,
        "deviation_summary": _summary(deviations),
        "software_version": results.get("software_version") or __version__,
        "calibration": _calibration_line(results.get("calibration", {}), probe),
        "probe_line": _probe_line(results.get("calibration", {}), probe),
        "times": _times(results),
        "unit_head": "mm" if {f.get("unit") for f in features} <= {"mm"} else "mm; ° where marked",
        "simulated": _simulated(results.get("cell") or job.get("cell", {}).get("backend", "sim")),
        "policy_steps": stats.get("policy_steps", {}),
        "metrics_missing": next(
            (m for m in results.get("missing", []) if m.startswith("reconstruction metrics")), None
        ),
        "running_header": f"{results.get('job_name', '')} · "
        f"{results.get('part_serial') or 'no serial'} · "
        f"{(results.get('finished_utc') or results.get('started_utc') or '')[:10]}",
    }


# --- data ----------------------------------------------------------------------------------


def read_trace(path: Path) -> dict[str, np.ndarray]:
    """trace.parquet as numpy columns, straight from Arrow's buffers (through Python lists, the
    large dome's 250,000 rows took 0.15 GB for a moment)."""
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    return {name: table.column(name).to_numpy() for name in table.column_names}


def _read(path: Path, parse: Callable[[str], Any] | None) -> Any:
    """A run file, parsed: text by `parse`, trace.parquet as columns, surface.ply as its points;
    a damaged one is a MetrologyError naming it (the report cannot be made without it)."""
    try:
        if path.suffix == ".parquet":
            return read_trace(path)
        if path.suffix == ".ply":
            return read_points(path)[0]
        assert parse is not None
        return parse(path.read_text(encoding="utf-8"))
    except MetrologyError:
        raise
    except Exception as exc:  # noqa: BLE001 - whatever the damage, name the file
        raise MetrologyError(
            f"{path}: damaged or unreadable ({type(exc).__name__}: {exc})"
        ) from None


def _fitted_deviations(run: RunDirectory, job: dict) -> tuple[np.ndarray, np.ndarray]:
    """surface.ply's deviations from the job's features' fitted ideal geometries, and each point's
    feature (−1: none; a feature the job file no longer validates is left out)."""
    points, normals = read_points(run.file("surface.ply"))
    features = []
    for table in job.get("features", []):
        try:
            features.append(FeatureSection.model_validate(table))
        except ValueError:
            continue
    return fitted_deviations(features, points, normals)


def _reference_mesh(job: dict):
    """The run's reference mesh, the way the runner built it (None when the file has gone)."""
    part = job.get("part", {})
    if "generator" not in part and not ("mesh" in part and Path(part["mesh"]).is_file()):
        return None
    return reference_mesh(PartSection.model_validate(part))


def _summary(dev: np.ndarray | None) -> dict | None:
    if dev is None or not len(dev):
        return None
    return {
        "n": len(dev),
        "mean": float(dev.mean()),
        "rms": float(np.sqrt(np.mean(dev**2))),
        "min": float(dev.min()),
        "max": float(dev.max()),
        "p95": float(np.percentile(np.abs(dev), 95)),
    }


# --- figures (matplotlib, Agg) -----------------------------------------------------------


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 8, "font.family": "DejaVu Sans", "svg.fonttype": "none"})
    return plt


def _uri(fig, fmt: str) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=150, bbox_inches="tight")
    _plt().close(fig)
    mime = "image/svg+xml" if fmt == "svg" else "image/png"
    return f"data:{mime};base64,{base64.b64encode(buf.getvalue()).decode()}"


def _p99(dev: np.ndarray) -> float:
    return max(float(np.percentile(np.abs(dev), 99)), 1e-3)


def _deviation_scale(job: dict) -> tuple[float | None, str]:
    """The deviation map's colour limit (mm) and what it is: `[report] deviation_scale_mm`, else
    the tightest tolerance of the job's length features, else none (the deviations' own 99 %)."""
    given = job.get("report", {}).get("deviation_scale_mm")
    if given is not None:
        return float(given), "[report] deviation_scale_mm"
    tolerances = [
        t
        for f in job.get("features", [])
        if f.get("type") != "cone_angle"
        for t in (f.get("tol_plus_mm"), f.get("tol_minus_mm"), f.get("tol_diameter_mm"))
        if t
    ]
    if tolerances:
        return float(min(tolerances)), "the tightest tolerance of the job's features"
    return None, "the deviations' own 99th percentile (no tolerance in the job)"


def _surface_view(ax, points: np.ndarray, cavity: bool) -> tuple[np.ndarray, np.ndarray]:
    """The plot coordinates of surface points on ax: a cavity unrolled (angle about z against
    height), an exterior part seen from above; the axes labelled."""
    if cavity:
        ax.set_xlabel("angle about the z axis (deg)")
        ax.set_ylabel("z (mm)")
        ax.set_xlim(-180, 180)
        return np.degrees(np.arctan2(points[:, 1], points[:, 0])), points[:, 2]
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_aspect("equal")
    return points[:, 0], points[:, 1]


def _deviation_map(
    points: np.ndarray,
    dev: np.ndarray,
    cavity: bool,
    scale: float | None = None,
    against: str = "reference",
) -> str:
    """Cavities unrolled (angle about z against height); exterior parts seen from above; the
    colours span ±scale (mm), points beyond it drawn as black-edged triangles."""
    plt = _plt()
    limit = scale if scale is not None else _p99(dev)
    fig, ax = plt.subplots(figsize=(6.4, 3.2 if cavity else 4.6))
    x, y = _surface_view(ax, points, cavity)
    order = np.argsort(np.abs(dev))  # the largest deviations on top
    sc = ax.scatter(
        x[order],
        y[order],
        c=dev[order],
        cmap="coolwarm",
        vmin=-limit,
        vmax=limit,
        s=4,
        linewidths=0,
    )
    beyond = np.abs(dev) > limit
    if beyond.any():
        ax.scatter(
            x[beyond],
            y[beyond],
            c=np.clip(dev[beyond], -limit, limit),
            cmap="coolwarm",
            vmin=-limit,
            vmax=limit,
            marker="^",
            s=14,
            edgecolors="k",
            linewidths=0.4,
            label=f"beyond ±{limit:g} mm",
        )
        ax.legend(loc="upper right", fontsize=7)
    cb = fig.colorbar(sc, ax=ax, pad=0.02, extend="both" if beyond.any() else "neither")
    what = {
        "reference": "deviation",
        "nominal": "deviation from the nominal",
    }.get(against, "deviation from the fitted feature")
    cb.set_label(f"{what} (mm), + = in free space")
    return _uri(fig, "png")


FRICTION_MAP_SD = 0.05  # points the friction map knows to better than this are coloured
FRICTION_MAP_SPAN = 0.2  # the colour scale spans at least this much μ


def _friction_map(points: np.ndarray, mu: np.ndarray, sd: np.ndarray, cavity: bool) -> str:
    """The friction map at the measured surface's points, unrolled for cavities and seen from above
    for exterior parts (as the deviation map); where its own sd is FRICTION_MAP_SD or more (no
    contact slid near) the points are grey."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.2 if cavity else 4.6))
    x, y = _surface_view(ax, points, cavity)
    known = sd < FRICTION_MAP_SD
    ax.scatter(x[~known], y[~known], c="0.85", s=3, linewidths=0)
    lo, hi = np.percentile(mu[known], [1, 99]) if known.any() else (0.0, 1.0)
    middle, half = (lo + hi) / 2, max((hi - lo) / 2, FRICTION_MAP_SPAN / 2)  # noise is not a map
    lo, hi = max(middle - half, 0.0), middle + half
    sc = ax.scatter(
        x[known], y[known], c=mu[known], cmap="viridis", vmin=lo, vmax=hi, s=4, linewidths=0
    )
    cb = fig.colorbar(sc, ax=ax, pad=0.02)
    cb.set_label("friction μ = |F_t| / F_n")
    return _uri(fig, "png")


POLAR_GAP_DEG = 20.0  # a polar plot's profile line is not drawn across a wider unprobed arc


def _polar(feature: dict) -> str:
    """A roundness's or cylindricity's polar plot: the radial deviations from the least-squares
    circle (cylinder) against angle, magnified about a unit reference circle, the filtered profile
    and its minimum-zone circles (ISO 12181-1's reference for the zone), the grid rings in µm."""
    plt = _plt()
    prof = feature["profile"]
    theta = np.radians(np.asarray(prof["angle_deg"], dtype=float))
    raw = np.asarray(prof["deviation_mm"], dtype=float)
    filtered = np.asarray(prof["filtered_mm"], dtype=float) if "filtered_mm" in prof else None
    shown = filtered if filtered is not None else raw
    span = max(float(np.ptp(raw)), 1e-6)
    gain = 0.6 / span  # the raw profile's range fills 0.6 of the reference radius

    def at(dev):
        return 1.0 + gain * np.asarray(dev)

    fig, ax = plt.subplots(figsize=(3.4, 3.4), subplot_kw={"projection": "polar"})
    ax.scatter(theta, at(raw), s=2, color="#999", linewidths=0, label="measured points")
    if filtered is not None and feature["type"] == "roundness":
        # a line through the probed arcs only: broken across their gaps
        t, f = np.r_[theta, theta[:1] + 2 * np.pi], np.r_[filtered, filtered[:1]]
        cut = np.flatnonzero(np.diff(t) > np.radians(POLAR_GAP_DEG))
        t, f = np.insert(t, cut + 1, np.nan), np.insert(f, cut + 1, np.nan)
        ax.plot(
            t, at(f), color="#1f5fa8", lw=0.9, label=f"filtered, Gaussian {prof['filter_upr']} UPR"
        )
    elif filtered is not None:  # a cylinder's points lie at many heights: no one line
        ax.scatter(
            theta, at(filtered), s=2, color="#1f5fa8", linewidths=0, label="filtered surface"
        )
    ring = np.linspace(0, 2 * np.pi, 361)
    ax.plot(ring, np.ones_like(ring), color="k", lw=0.7, ls="--", label="least-squares circle")
    if feature["type"] == "roundness" and len(shown) >= 4:  # its zone, about its own centre
        radius = float(prof["radius_mm"])
        xy = (radius + shown)[:, None] * np.c_[np.cos(theta), np.sin(theta)]
        zone = fit_circle(xy, "min_zone")
        u = np.c_[np.cos(ring), np.sin(ring)]
        d = zone.centre
        for rho in (zone.radius + zone.form / 2, zone.radius - zone.form / 2):
            along = u @ d
            t = along + np.sqrt(np.maximum(along**2 - d @ d + rho**2, 0.0))
            ax.plot(
                ring,
                at(t - radius),
                color="#b00",
                lw=0.7,
                label="minimum-zone circles" if rho > zone.radius else None,
            )
    step = _nice(span / 2)
    ticks = [k * step for k in range(int(np.floor(raw.min() / step)), int(raw.max() / step) + 1)]
    ax.set_rticks([float(at(t)) for t in ticks])
    ax.set_yticklabels([f"{t * 1000:+.0f}".replace("-", "\u2212") for t in ticks], fontsize=6)
    ax.set_rlim(0, float(at(raw.max())) * 1.08)
    ax.set_rlabel_position(90)
    ax.set_title(
        f"{feature['name']}: deviation (µm) from the least-squares "
        f"{'circle' if feature['type'] == 'roundness' else 'cylinder'}",
        fontsize=7,
    )
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.06), fontsize=6, ncol=2, frameon=False)
    return _uri(fig, "svg")


def _nice(x: float) -> float:
    """A round step (1, 2 or 5 × a power of ten) near x."""
    power = 10.0 ** np.floor(np.log10(max(x, 1e-9)))
    return float(min((m * power for m in (1, 2, 5, 10)), key=lambda v: abs(v - x)))


def _histogram(dev: np.ndarray, zones: list[tuple[str, float]] | None = None) -> str:
    """The deviations' histogram; with zones (a profile's name and width t), its ±t/2 drawn."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.2, 2.6))
    ax.hist(dev, bins=60, color="#4a6fa5")
    ax.axvline(0, color="k", lw=0.8)
    for i, (name, width) in enumerate(zones or []):
        style = dict(color="#b00020", lw=1.0, ls="--" if i else "-")
        ax.axvline(-width / 2, **style)
        ax.axvline(width / 2, label=f"{name}: ±{width / 2:g} mm", **style)
    if zones:
        ax.legend(fontsize=7, loc="upper right")
    ax.set_xlabel("deviation (mm)")
    ax.set_ylabel("points")
    return _uri(fig, "svg")


def _deviation_view(points: np.ndarray, dev: np.ndarray, limit: float) -> str:
    """The deviations on the surface in 3-D (a rendered view from above and aside), ±limit mm."""
    plt = _plt()
    fig = plt.figure(figsize=(6.2, 4.4))
    ax = fig.add_subplot(projection="3d")
    order = np.argsort(np.abs(dev))
    sc = ax.scatter(
        *points[order].T,
        c=dev[order],
        cmap="coolwarm",
        vmin=-limit,
        vmax=limit,
        s=3,
        linewidths=0,
        depthshade=False,
    )
    ax.view_init(elev=35, azim=-60)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    span = np.ptp(points, axis=0)
    ax.set_box_aspect(tuple(np.maximum(span, 0.2 * span.max())))
    ax.locator_params(axis="z", nbins=3)
    cb = fig.colorbar(sc, ax=ax, pad=0.1, shrink=0.7)
    cb.set_label("deviation from the nominal (mm), + = in free space")
    return _uri(fig, "png")


def _nominal_comparison(run: RunDirectory, job: dict, results: dict) -> dict | None:
    """With a best-fit alignment: surface.ply's signed deviations from the nominal it placed, as a
    3-D view, the unrolled map (a cavity's) and a histogram against the profiles judged in it."""
    fits = [
        a
        for a in results.get("alignments", [])
        if a.get("method") == "best_fit" and "origin_mm" in a
    ]
    if not fits:
        return None
    fit = fits[0]
    try:
        nominal = nominal_mesh(PartSection.model_validate(job.get("part", {})))
    except (ValueError, MetrologyError):
        return None  # the nominal has gone, or no longer validates
    zones = [
        (f["name"], float(f["tol_plus_mm"]))
        for f in job.get("features", [])
        if f.get("type") in PROFILES and f.get("alignment") == fit["name"] and "tol_plus_mm" in f
    ]
    out = _compared(run, job, nominal, fit, zones)
    return out | {"alignment": fit["name"]} if out else None


def _identified_comparison(run: RunDirectory, job: dict, results: dict) -> dict | None:
    """With a part identified: surface.ply's signed deviations from the identified candidate's
    nominal (identified_nominal.stl) where the run's best fit placed it, drawn as
    `_nominal_comparison` draws a best fit's."""
    record = (results.get("identification") or {}).get("nominal_comparison") or {}
    if "origin_mm" not in record or not run.file(record.get("file", "")).is_file():
        return None
    try:
        nominal = trimesh.load(run.file(record["file"]), force="mesh")
    except Exception:  # noqa: BLE001 - trimesh raises anything on a damaged file
        return None
    out = _compared(run, job, nominal, record, [])
    return out | {"candidate": record["candidate"]} if out else None


def _compared(
    run: RunDirectory, job: dict, nominal: trimesh.Trimesh, fit: dict, zones: list
) -> dict | None:
    """surface.ply against a nominal placed by a best fit (its results record: origin, axes):
    the deviations' 3-D view, unrolled map (a cavity's), histogram (zones: (name, width t)
    drawn at ±t/2) and summary, coloured ±half the tightest zone (else the 99th percentile)."""
    if not run.file("surface.ply").is_file():
        return None
    points, _ = read_points(run.file("surface.ply"))
    if not len(points):
        return None
    axes = np.array([fit["x_axis"], fit["y_axis"], fit["z_axis"]], dtype=float)
    local = (points - np.asarray(fit["origin_mm"], dtype=float)) @ axes.T
    dev = ClosestPoints(nominal).signed_distances(local)
    limit = min((t / 2 for _, t in zones), default=_p99(dev))
    cavity = job.get("part", {}).get("type") == "cavity"
    return {
        "view": _deviation_view(points, dev, limit),
        "map": _deviation_map(points, dev, cavity, limit, "nominal") if cavity else None,
        "histogram": _histogram(dev, zones),
        "limit_mm": limit,
        "basis": f"half the {zones[0][0]!r} zone" if zones else "the 99th percentile",
        "summary": _summary(dev),
        "zones": zones,
    }


def _trajectory(trace: dict) -> str:
    plt = _plt()
    fig = plt.figure(figsize=(6.2, 4.2))
    ax = fig.add_subplot(projection="3d")
    pos = np.c_[trace["reported_x_mm"], trace["reported_y_mm"], trace["reported_z_mm"]]
    names = {v: k for k, v in POLICY_CODES.items()}
    policy = trace["policy"]
    cuts = np.r_[0, np.flatnonzero(np.diff(policy)) + 1, len(policy)]
    labelled = set()
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        name = names[int(policy[a])]
        seg = pos[max(a - 1, 0) : b]
        label = None if name in labelled else name
        labelled.add(name)
        ax.plot(
            *seg.T,
            color=np.array(POLICY_COLOURS[name]) / 255,
            lw=0.6 if name == "slide" else 0.9,
            label=label,
        )
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_box_aspect(np.ptp(pos, axis=0) + 1e-9)
    ax.legend(loc="upper left", fontsize=7)
    return _uri(fig, "png")


def _variance(var: list[float]) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.2, 2.4))
    ax.plot(np.arange(len(var)), var, lw=0.7, color="#333")
    ax.set_yscale("log")
    ax.set_xlabel("planning step (sliding)")
    ax.set_ylabel("σ²_E at the probe")
    return _uri(fig, "svg")


def _force(trace: dict, target: float) -> str:
    plt = _plt()
    f = np.linalg.norm(np.c_[trace["fx_n"], trace["fy_n"], trace["fz_n"]], axis=1)
    t = trace["t_s"]
    step = max(1, len(t) // 4000)
    fig, ax = plt.subplots(figsize=(6.2, 2.4))
    ax.plot(t[::step], f[::step], lw=0.4, color="#333")
    ax.axhspan(
        0.8 * target,
        1.2 * target,
        color="#7fbf7f",
        alpha=0.35,
        lw=0,
        label=f"target {target:g} N ± 20 %",
    )
    ax.set_xlabel("arm time (s)")
    ax.set_ylabel("contact force (N)")
    ax.legend(loc="upper right", fontsize=7)
    return _uri(fig, "svg")


def _probe_line(cal: dict, probe: dict) -> str:
    """The probe and the tip radius the run compensated with: the qualification record's r_eff
    (with its standard uncertainty) where one was used, else the nominal radius, said as such."""
    name = f"{probe.get('name') or '–'}, "
    sensor = f", {probe['sensor']}" if probe.get("sensor") else ""
    nominal = probe.get("tip_radius_mm")
    if "probe" in cal:
        p = cal["probe"]
        u = p.get("radius_u_mm")
        u_text = (
            f" ± {2 * u * 1000:.1f} µm (k = 2, from the qualification's residuals)" if u else ""
        )
        return (
            f"{name}tip r {p['effective_radius_mm']:.4f} mm applied{u_text} — r_eff of "
            f"{Path(p['file']).name}; nominal {_mm(nominal)}{sensor}"
        )
    if not cal:
        return f"{name}tip r {_mm(nominal)} nominal (the run recorded no calibration){sensor}"
    return f"{name}tip r {_mm(nominal)} applied, nominal (no qualification record){sensor}"


ONE_SIDED = NON_NEGATIVE  # zone [0, tol]: form, position and the tolerances to datums


def _zone(f: dict) -> tuple[float, float] | None:
    """A feature's tolerance zone [lower, upper] in its unit (form, position: from 0)."""
    if f.get("nominal") is None or f.get("tol_plus") is None:
        return None
    if f["type"] in ONE_SIDED or f.get("tol_minus") is None:
        return (0.0 if f["type"] in ONE_SIDED else -np.inf), f["nominal"] + f["tol_plus"]
    return f["nominal"] - f["tol_minus"], f["nominal"] + f["tol_plus"]


def tolerance_text(f: dict) -> str:
    """The tolerance as a drawing gives it: +a / −b about a nominal, ≤ t for form, ⌀ t for a
    position."""
    if f.get("tol_plus") is None:
        return "–"
    d = digits_of(f.get("unit"))
    plus = fmt_value(float(f["tol_plus"]), d)
    if f["type"] == "position" or f.get("diameter_zone"):
        return f"⌀ {plus}"
    if f["type"] in ONE_SIDED or f.get("tol_minus") is None:
        return f"≤ {plus}"
    return f"+{plus}\u00a0/ −{fmt_value(float(f['tol_minus']), d)}"


def exceeds(f: dict) -> str:
    """How far a failed feature's value lies outside its zone (blank for any other verdict)."""
    zone = _zone(f)
    if f.get("verdict") != "fail" or zone is None or f.get("measured") is None:
        return ""
    v = float(f["measured"])
    over = v - zone[1] if v > zone[1] else zone[0] - v
    return fmt_value(max(over, 0.0), digits_of(f.get("unit")))


def tolerance_bar(f: dict) -> Markup:
    """An inline SVG: the tolerance zone (grey), the measured value (a tick) and its interval (a
    line), red where they leave the zone; empty for a feature not measured."""
    zone = _zone(f)
    if zone is None or f.get("measured") is None or f.get("uncertainty") is None:
        return Markup("")
    v, up = float(f["measured"]), float(f["uncertainty"])
    down = float(f["uncertainty_lower"]) if f.get("uncertainty_lower") is not None else up
    lo_i, hi_i = v - down, v + up
    if f["type"] in ONE_SIDED:
        lo_i = max(lo_i, 0.0)
    lower = zone[0] if np.isfinite(zone[0]) else min(lo_i, zone[1] - (zone[1] - v) * 2)
    left, right = min(lower, lo_i), max(zone[1], hi_i)
    pad = 0.08 * max(right - left, 1e-9)
    left, right = left - pad, right + pad
    width, height = 56.0, 12.0

    def x(value: float) -> float:
        return round((value - left) / (right - left) * width, 2)

    inside = zone[0] <= lo_i and hi_i <= zone[1]
    colour = "#1b5e20" if inside else "#b00020"
    tick = "#111" if zone[0] <= v <= zone[1] else "#b00020"
    return Markup(
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:g}" height="{height:g}" '
        f'viewBox="0 0 {width:g} {height:g}" role="img" aria-label="tolerance bar">'
        f'<rect x="{x(lower)}" y="2" width="{x(zone[1]) - x(lower)}" height="8" fill="#d9dde3"/>'
        f'<line x1="{x(lo_i)}" y1="6" x2="{x(hi_i)}" y2="6" stroke="{colour}" stroke-width="2"/>'
        f'<line x1="{x(v)}" y1="0" x2="{x(v)}" y2="12" stroke="{tick}" stroke-width="1.5"/></svg>'
    )


def element_line(feature: dict) -> str:
    """A feature's fitted element in a line, as a CMM's printout gives it (mm, IJK unit vectors)."""
    e = feature.get("element")
    if not e:
        return ""

    def xyz(v) -> str:
        return "(" + ", ".join(fmt_value(float(x)) for x in v) + ")"

    def ijk(v) -> str:
        return "(" + ", ".join(fmt_value(float(x), 5) for x in v) + ")"

    parts = []
    for key, label in (("centre_mm", "centre"), ("point_mm", "point"), ("apex_mm", "apex")):
        if key in e:
            parts.append(f"{label} {xyz(e[key])} mm")
    for key, label in (("axis", "axis"), ("normal", "normal")):
        if key in e:
            parts.append(f"{label} IJK {ijk(e[key])}")
    if "radius_mm" in e:
        parts.append(f"r {fmt_value(float(e['radius_mm']))} mm")
    if "half_angle_deg" in e:
        parts.append(f"half angle {fmt_value(float(e['half_angle_deg']), 3)}°")
    if "max_deviation_mm" in e:
        hi, lo = float(e["max_deviation_mm"]), float(e["min_deviation_mm"])
        parts.append(f"deviation from the nominal {fmt_value(hi)} to {fmt_value(lo)} mm")
    n = feature.get("n_points")
    fit = f"{feature.get('geometry') or ''} {feature.get('method') or ''}".strip()
    tail = f"{n} points, {fit}" if n else fit
    where = f"in alignment {e['frame']}" if e.get("frame") else "in the cell's frame"
    return f"Fitted element ({tail}), {where}: " + ", ".join(parts)


def _times(results: dict) -> str:
    """Start and end, UTC and the machine's local time (where the run recorded it)."""

    def stamp(utc, local) -> str:
        if not utc:
            return "–"
        text = utc[:19].replace("T", " ") + " UTC"
        return text + (f" ({local[:19].replace('T', ' ')} {local[19:]} local)" if local else "")

    start = stamp(results.get("started_utc"), results.get("started_local"))
    if not results.get("finished_utc"):
        return f"{start} – not finished"
    return f"{start} – {stamp(results.get('finished_utc'), results.get('finished_local'))}"


def _mm(value) -> str:
    return f"{value:.4f} mm" if isinstance(value, int | float) else "? mm"


def _calibration_line(cal: dict, probe: dict) -> str:
    if not cal:  # a run stopped before it looked its records up, or an older run
        return "not recorded: the run stopped before it looked up its calibration records."
    parts = []
    if "probe" in cal:
        p = cal["probe"]
        parts.append(
            f"probe record {Path(p['file']).name} ({p['date_utc'][:10]}): r_eff "
            f"{p['effective_radius_mm']:.4f} mm, σ {p['sigma_mm'] * 1000:.1f} µm, P_Form "
            f"{p['p_form_mm'] * 1000:.1f} µm"
        )
    else:  # the run's warning says which record is missing and where it was looked for
        parts.append(
            f"{cal.get('warning', 'no probe qualification record')}: nominal tip radius "
            f"{probe.get('tip_radius_mm', '?')} mm used"
        )
    parts.append(
        f"F/T record {Path(cal['ft']['file']).name}" if "ft" in cal else "F/T tared in free space"
    )
    if "arm" in cal:
        a = cal["arm"]
        parts.append(
            f"arm record {Path(a['file']).name} ({a['date_utc'][:10]}): volumetric error "
            f"{a['volumetric_after_mm'] * 1000:.0f} µm RMS after kinematic calibration"
        )
    if "warning" in cal and "probe" in cal:  # a record used though stale
        parts.append(f"warning: {cal['warning']}")
    return "; ".join(parts) + ". The uncertainty excludes calibration effects."


def _css_string(text: str):
    """A CSS string literal (for @page content), safe whatever the job's names contain."""
    escaped = "".join(c if c.isalnum() or c in " ·-_.:/" else f"\\{ord(c):x} " for c in str(text))
    return Markup(f'"{escaped}"')
