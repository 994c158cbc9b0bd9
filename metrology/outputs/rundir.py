"""The folder of one run: its files written atomically, its log."""

from __future__ import annotations

import itertools
import logging
import os
import tempfile
from pathlib import Path

from metrology.errors import MetrologyError
from metrology.files import atomic_write_json, atomic_write_text, utc_stamp
from metrology.results import RunResults

DEFAULT_RUNS_ROOT = Path("runs")


class RunDirectory:
    """The folder of one run: job.toml, run.log, results.json, trace, surface, reports."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    @classmethod
    def create(
        cls, job_name: str, out: str | Path | None = None, root: str | Path = DEFAULT_RUNS_ROOT
    ) -> RunDirectory:
        """A new run folder: `out` (which must not hold anything yet), or
        runs/<job>/<UTC stamp>, suffixed -1, -2 … when runs start in the same second. The folder
        is made atomically, so two runs starting together never share one."""
        if out is None:
            return cls(_new_stamped(Path(root) / job_name / utc_stamp()))
        out = Path(out)
        if out.exists() and not out.is_dir():
            raise MetrologyError(f"{out}: --out is a file, not a directory")
        if out.is_dir() and any(out.iterdir()):
            raise MetrologyError(
                f"{out}: --out is not empty: a run directory holds one run (continue a run with "
                f"--resume {out}, or choose an empty or new folder)"
            )
        _mkdir(out, parents=True)
        return cls(out)

    def check_writable(self) -> None:
        """Refuse, naming the folder, a run directory files cannot be written to (read-only, a
        full file system): before the run, not when its first checkpoint is due."""
        try:
            fd, probe = tempfile.mkstemp(dir=self.path, prefix=".write-check-")
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            raise MetrologyError(
                f"{self.path}: cannot write the run directory ({exc.strerror})"
            ) from None

    def file(self, name: str) -> Path:
        """The path of a file in the run folder."""
        return self.path / name

    @property
    def run_id(self) -> str:
        return f"{self.path.parent.name}/{self.path.name}"

    def write_text(self, name: str, text: str) -> Path:
        """Write a text file into the run folder atomically."""
        return atomic_write_text(self.file(name), text)

    def write_results(self, results: RunResults) -> Path:
        """Write results.json atomically."""
        return atomic_write_json(self.file("results.json"), results.to_dict())

    def open_log(self) -> logging.Logger:
        """A logger writing to run.log in this folder (appending, so a resumed run keeps
        history)."""
        logger = logging.getLogger(f"metrology.run.{self.path.resolve()}")
        logger.setLevel(logging.DEBUG)
        logger.propagate = False
        if not logger.handlers:
            handler = logging.FileHandler(self.file("run.log"), encoding="utf-8")
            handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
            logger.addHandler(handler)
        return logger


def _mkdir(path: Path, parents: bool) -> None:
    try:
        path.mkdir(parents=parents, exist_ok=True)
    except OSError as exc:
        raise MetrologyError(f"{path}: cannot create the run directory ({exc.strerror})") from None


def _new_stamped(base: Path) -> Path:
    """base, or base-1, base-2 …: the first that mkdir could make (atomic: never one taken)."""
    _mkdir(base.parent, parents=True)
    for k in itertools.count():
        path = base if k == 0 else base.with_name(f"{base.name}-{k}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise AssertionError("itertools.count() does not end")
