"""What a run leaves: its directory, the results database, PLY files, reports, the recording,
and its exports (QIF, DFQ, CSV)."""

from metrology.outputs.database import DB_SCHEMA_VERSION, DEFAULT_DB, ResultsDatabase
from metrology.outputs.exports import FORMATS as EXPORT_FORMATS
from metrology.outputs.exports import export_run, export_runs, write_exports
from metrology.outputs.ply import read_points, write_mesh, write_points
from metrology.outputs.recording import LiveView, viewer_unavailable, write_recording
from metrology.outputs.report import (
    build_context,
    render_html,
    write_qualification_report,
    write_reports,
    write_session_report,
)
from metrology.outputs.rundir import DEFAULT_RUNS_ROOT, RunDirectory

__all__ = [
    "LiveView",
    "DB_SCHEMA_VERSION",
    "DEFAULT_DB",
    "DEFAULT_RUNS_ROOT",
    "EXPORT_FORMATS",
    "ResultsDatabase",
    "RunDirectory",
    "build_context",
    "export_run",
    "export_runs",
    "read_points",
    "render_html",
    "viewer_unavailable",
    "write_exports",
    "write_mesh",
    "write_points",
    "write_qualification_report",
    "write_session_report",
    "write_recording",
    "write_reports",
]
