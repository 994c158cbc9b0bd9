"""Run directories (atomic writes, checkpoints) and the SQLite results database."""

from __future__ import annotations

import json
import logging
import os
import sqlite3
import tempfile
from datetime import UTC, datetime
from pathlib import Path

from metrology.errors import MetrologyError
from metrology.results import RunResults

DB_SCHEMA_VERSION = 3
DEFAULT_RUNS_ROOT = Path("runs")
DEFAULT_DB = DEFAULT_RUNS_ROOT / "results.sqlite"
_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` so a reader sees the old file or the new one, never a mix."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; results are for everyone who may read the folder
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, obj) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def utc_now() -> datetime:
    return datetime.now(UTC)


def utc_stamp(moment: datetime | None = None) -> str:
    """A UTC timestamp usable as a folder name: 20261213T203000Z."""
    return (moment or utc_now()).strftime("%Y%m%dT%H%M%SZ")


class RunDirectory:
    """The folder of one run: job.toml, run.log, results.json, trace, surface, reports."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    @classmethod
    def create(cls, job_name: str, out: str | Path | None = None, root: str | Path = DEFAULT_RUNS_ROOT) -> RunDirectory:
        if out is None:
            base = Path(root) / job_name / utc_stamp()
            out, k = base, 1
            while out.exists():  # two runs in the same second
                out, k = base.with_name(f"{base.name}-{k}"), k + 1
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        return cls(out)

    def file(self, name: str) -> Path:
        return self.path / name

    @property
    def run_id(self) -> str:
        return f"{self.path.parent.name}/{self.path.name}"

    def write_text(self, name: str, text: str) -> Path:
        return atomic_write_text(self.file(name), text)

    def write_results(self, results: RunResults) -> Path:
        return atomic_write_json(self.file("results.json"), results.to_dict())

    def read_results(self) -> RunResults:
        return RunResults.from_dict(json.loads(self.file("results.json").read_text()))

    def open_log(self) -> logging.Logger:
        """A logger writing to run.log in this folder (appending, so a resumed run keeps history)."""
        logger = logging.getLogger(f"metrology.run.{self.path.resolve()}")
        logger.setLevel(logging.DEBUG)
        logger.propagate = False
        if not logger.handlers:
            handler = logging.FileHandler(self.file("run.log"), encoding="utf-8")
            handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
            logger.addHandler(handler)
        return logger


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
                raise MetrologyError(f"{self.path}: results database schema {row[0]} is newer than this "
                                     f"metrology ({DB_SCHEMA_VERSION}); use a newer metrology or another --db")

    def _migrate(self, version: int) -> None:
        """Upgrade an older database in place (inside the open transaction)."""
        columns = {r[1] for r in self._conn.execute("PRAGMA table_info(features)")}
        if version < 2 and "note" not in columns:  # v2: features.note
            self._conn.execute("ALTER TABLE features ADD COLUMN note TEXT")
        if version < 3 and "uncertainty_lower" not in columns:  # v3: features.uncertainty_lower (form's noise floor)
            self._conn.execute("ALTER TABLE features ADD COLUMN uncertainty_lower REAL")
        self._conn.execute("UPDATE schema_version SET version = ?", (DB_SCHEMA_VERSION,))

    def add_run(self, results: RunResults, run_dir: str | Path | None = None) -> None:
        """Insert (or replace, for a resumed run) a run and its feature rows in one transaction."""
        with self._conn:
            self._conn.execute("DELETE FROM runs WHERE run_id = ?", (results.run_id,))
            self._conn.execute(
                "INSERT INTO runs VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                (results.run_id, results.job_name, results.part_name, results.part_serial, results.operator,
                 results.seed, results.started_utc, results.finished_utc, results.status, results.verdict,
                 str(run_dir) if run_dir else None, json.dumps(results.metrics)),
            )
            self._conn.executemany(
                "INSERT INTO features VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                [(results.run_id, i, f.name, f.type, f.geometry, f.method, f.unit, f.nominal, f.measured,
                  f.deviation, f.tol_plus, f.tol_minus, f.uncertainty, f.verdict, f.note, f.uncertainty_lower)
                 for i, f in enumerate(results.features)],
            )

    def query(self, sql: str, params: tuple = ()) -> list[tuple]:
        return self._conn.execute(sql, params).fetchall()

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> ResultsDatabase:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
