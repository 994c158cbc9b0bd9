"""Shared by the table benchmarks: run one job in its own process and read its results."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(job_path: Path, out_root: Path, overrides: str = "") -> dict:
    """Run `metrology run` on a job (optionally with TOML appended to a copy) in a fresh process."""
    job_path = Path(job_path)
    if overrides:
        # beside the original, so its relative paths (../probes, ../calibration) still resolve
        fd, copy = tempfile.mkstemp(dir=job_path.parent, prefix=".bench-", suffix=".toml")
        os.close(fd)
        text = job_path.read_text()
        for line in (
            overrides.strip().splitlines()
        ):  # "section.key = value" or top-level "key = value" lines
            key, value = (s.strip() for s in line.split("=", 1))
            if "." not in key:
                text, n = re.subn(
                    rf"(?m)^{re.escape(key)}\s*=.*$", f"{key} = {value}", text, count=1
                )
                if not n:
                    text = f"{key} = {value}\n{text}"
                continue
            section, name = key.split(".")
            if f"[{section}]" in text:
                text = text.replace(f"[{section}]", f"[{section}]\n{name} = {value}", 1)
            else:
                text += f"\n[{section}]\n{name} = {value}\n"
        out = out_root / job_path.stem
        job_path = Path(copy)
        job_path.write_text(text)
    else:
        out = out_root / job_path.stem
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
