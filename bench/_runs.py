"""Shared by the table benchmarks: run one job in its own process and read its results."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import tomli_w

ROOT = Path(__file__).resolve().parents[1]
# This checkout's metrology, not whichever one the virtual environment installed (an editable
# install points at another checkout when a benchmark runs from a snapshot of it): first on this
# process's path and on its children's (the runs, the emulator, their servo processes).
sys.path.insert(0, str(ROOT))
os.environ["PYTHONPATH"] = os.pathsep.join(
    p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p
)


def run(job_path: Path, out_root: Path, overrides: str = "") -> dict:
    """Run `metrology run` on a job (optionally with TOML appended to a copy) in a fresh process."""
    job_path = Path(job_path)
    out = out_root / job_path.stem
    if overrides:
        job_path = with_overrides(job_path, overrides)
    cmd = [
        sys.executable,
        "-m",
        "metrology",
        "run",
        str(job_path),
        "--out",
        str(out),
        "--quiet",
        "--db",
        str(out_root / "results.sqlite"),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if overrides:
        job_path.unlink()
    if proc.returncode != 0:
        return {
            "error": proc.stderr.strip().splitlines()[-1]
            if proc.stderr.strip()
            else f"exit {proc.returncode}"
        }
    return json.loads((out / "results.json").read_text()) | {"run_dir": str(out)}


def fmt(value, digits=3) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def with_overrides(job_path: Path, overrides: str) -> Path:
    """A copy of the job with `overrides` ("table.key = value" or top-level "key = value" lines,
    TOML values; "cell.xarm.host" is the key host of [cell.xarm]) merged in; beside the original,
    so its relative paths (../probes, ../calibration) still resolve. The caller deletes it."""
    data = tomllib.loads(job_path.read_text())
    for line in overrides.strip().splitlines():
        key, value = (s.strip() for s in line.split("=", 1))
        *tables, name = key.split(".")
        table = data
        for t in tables:
            table = table.setdefault(t, {})
        table[name] = tomllib.loads(f"v = {value}")["v"]
    fd, copy = tempfile.mkstemp(dir=job_path.parent, prefix=".bench-", suffix=".toml")
    os.close(fd)
    Path(copy).write_text(tomli_w.dumps(data))
    return Path(copy)
