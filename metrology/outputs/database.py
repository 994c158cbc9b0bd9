"""The SQLite results database: one row per finished run, one per measured feature."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

from metrology.errors import MetrologyError
from metrology.outputs.rundir import DEFAULT_RUNS_ROOT
from metrology.results import RunResults

DB_SCHEMA_VERSION = 3
DEFAULT_DB = DEFAULT_RUNS_ROOT / "results.sqlite"


_SCHEMA = """
CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    run_id TEXT PRIMARY KEY,
    job_name TEXT NOT NULL,
    part_name TEXT,
    part_serial TEXT,
    operator TEXT,
    seed INTEGER,
    started_utc TEXT,
    finished_utc TEXT,
    status TEXT NOT NULL,
    verdict TEXT NOT NULL,
    run_dir TEXT,
    metrics_json TEXT
);
CREATE TABLE IF NOT EXISTS features (
    run_id TEXT NOT NULL REFERENCES runs(run_id) ON DELETE CASCADE,
    idx INTEGER NOT NULL,
    name TEXT NOT NULL,
    type TEXT NOT NULL,
    geometry TEXT,
    method TEXT,
    unit TEXT,
    nominal REAL,
    measured REAL,
    deviation REAL,
    tol_plus REAL,
    tol_minus REAL,
    uncertainty REAL,
    verdict TEXT NOT NULL,
    note TEXT,
    uncertainty_lower REAL,
    PRIMARY KEY (run_id, idx)
);
CREATE INDEX IF NOT EXISTS runs_by_serial ON runs(part_serial);
"""


class ResultsDatabase:
    """SQLite database with one row per finished run and one per measured feature."""

    def __init__(self, path: str | Path = DEFAULT_DB):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._conn = sqlite3.connect(self.path)
        self._conn.execute("PRAGMA journal_mode=WAL")
        self._conn.execute("PRAGMA foreign_keys=ON")
        with self._conn:
            self._conn.executescript(_SCHEMA)
            row = self._conn.execute("SELECT version FROM schema_version").fetchone()
            if row is None:
                self._conn.execute("INSERT INTO schema_version VALUES (?)", (DB_SCHEMA_VERSION,))
            elif row[0] < DB_SCHEMA_VERSION:
                self._migrate(row[0])
            elif row[0] > DB_SCHEMA_VERSION:
                raise MetrologyError(
                    f"{self.path}: results database schema {row[0]} is newer than this metrology "
                    f"({DB_SCHEMA_VERSION}); use a newer metrology or another --db"
                )

    def _migrate(self, version: int) -> None:
        """Upgrade an older database in place (inside the open transaction)."""
        columns = {r[1] for r in self._conn.execute("PRAGMA table_info(features)")}
        if version < 2 and "note" not in columns:  # v2: features.note
            self._conn.execute("ALTER TABLE features ADD COLUMN note TEXT")
        if (
            version < 3 and "uncertainty_lower" not in columns
        ):  # v3: features.uncertainty_lower (form's noise floor)
            self._conn.execute("ALTER TABLE features ADD COLUMN uncertainty_lower REAL")
        self._conn.execute("UPDATE schema_version SET version = ?", (DB_SCHEMA_VERSION,))

    def add_run(self, results: RunResults, run_dir: str | Path | None = None) -> None:
        """Insert (or replace, for a resumed run) a run and its feature rows in one transaction."""
        with self._conn:
            self._conn.execute("DELETE FROM runs WHERE run_id = ?", (results.run_id,))
            self._conn.execute(
                "INSERT INTO runs VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                (
                    results.run_id,
                    results.job_name,
                    results.part_name,
                    results.part_serial,
                    results.operator,
                    results.seed,
                    results.started_utc,
                    results.finished_utc,
                    results.status,
                    results.verdict,
                    str(run_dir) if run_dir else None,
                    json.dumps(results.metrics),
                ),
            )
            self._conn.executemany(
                "INSERT INTO features VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                [
                    (
                        results.run_id,
                        i,
                        f.name,
                        f.type,
                        f.geometry,
                        f.method,
                        f.unit,
                        f.nominal,
                        f.measured,
                        f.deviation,
                        f.tol_plus,
                        f.tol_minus,
                        f.uncertainty,
                        f.verdict,
                        f.note,
                        f.uncertainty_lower,
                    )
                    for i, f in enumerate(results.features)
                ],
            )

    def query(self, sql: str, params: tuple = ()) -> list[tuple]:
        """Rows of a read-only SQL query (for reports and tests)."""
        return self._conn.execute(sql, params).fetchall()

    def close(self) -> None:
        """Close the connection."""
        self._conn.close()

    def __enter__(self) -> ResultsDatabase:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
