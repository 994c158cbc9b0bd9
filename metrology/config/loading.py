"""Loading job, probe and artefact files: read, validate, resolve paths relative to the job."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import ValidationError

from metrology.config.messages import format_errors
from metrology.config.schema import MESH_SUFFIXES, Artefact, Job, Library, Probe, Section
from metrology.errors import JobError


def load_artefact(path: str | Path) -> Artefact:
    """Read and validate a reference-sphere artefact file; JobError with one line per problem."""
    path = Path(path)
    return _validate(Artefact, _read_toml(path), path)


def load_job(path: str | Path) -> Job:
    """Read, validate and resolve a job file; raises JobError with one line per problem."""
    path = Path(path)
    data = _read_toml(path)
    problems: list[str] = []
    try:
        job = _validate(Job, data, path)
    except JobError as exc:  # keep going: file references are worth reporting too
        job, problems = None, list(exc.problems)
    resolved = _resolve_references(data, path, problems)
    probe = None
    if "probe.file" in resolved:
        probe = _load_referenced(Probe, resolved["probe.file"], "probe.file", path, problems)
    if "calibrate.artefact" in resolved:  # validate checks what calibrate would read
        _load_referenced(
            Artefact, resolved["calibrate.artefact"], "calibrate.artefact", path, problems
        )
    if problems or job is None:
        raise JobError(problems)
    updates = {}
    for key, value in resolved.items():
        section, field = key.split(".")
        updates[section] = getattr(job, section).model_copy(update={field: str(value)})
    return job.model_copy(update=updates).bound(path, probe)


# (key, table, field, what it must be) of every path a job file refers to
_REFERENCES = [
    ("probe.file", "probe", "file", "file"),
    ("part.mesh", "part", "mesh", "file"),
    ("part.nominal", "part", "nominal", "file"),
    ("calibration.directory", "calibration", "directory", "dir"),
    ("calibrate.artefact", "calibrate", "artefact", "file"),
    ("identify.library", "identify", "library", "dir"),
]


def _resolve_references(data: dict[str, Any], path: Path, problems: list[str]) -> dict[str, Path]:
    """Resolve the job's paths relative to the job file; each missing one is a problem."""
    base = path.resolve().parent
    resolved = {}
    for key, table, field, want in _REFERENCES:
        section = data.get(table)
        value = section.get(field) if isinstance(section, dict) else None
        if not isinstance(value, str):
            continue  # absent, or already reported as the wrong type
        found = _resolve(base, value, key, path, problems, want)
        if found is None:
            continue
        if key in ("part.mesh", "part.nominal") and found.suffix.lower() not in MESH_SUFFIXES:
            problems.append(f"{path}: {key}: expected an STL, PLY or OBJ file (got {found.name!r})")
            continue
        resolved[key] = found
    return resolved


def _load_referenced(
    model: type[Section], file: Path, key: str, job_path: Path, problems: list[str]
):
    """A file the job refers to, validated; its problems added (one it cannot read at all is
    named with the job's key that points at it)."""
    try:
        data = _read_toml(file)
    except JobError as exc:
        problems.extend(f"{job_path}: {key}: {line}" for line in exc.problems)
        return None
    try:
        return _validate(model, data, file)
    except JobError as exc:
        problems.extend(exc.problems)
        return None


def load_library(path: str | Path) -> Library:
    """Read and validate an identification library's index (library.toml); JobError with one
    line per problem."""
    path = Path(path)
    return _validate(Library, _read_toml(path), path)


def load_probe(path: str | Path) -> Probe:
    """Read and validate a probe file; JobError with one line per problem."""
    path = Path(path)
    return _validate(Probe, _read_toml(path), path)


def job_to_toml(job: Job) -> str:
    """The resolved job, every default filled in, as TOML (for the run directory)."""
    return tomli_w.dumps(job.model_dump(mode="json", exclude_none=True))


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise JobError(f"{path}: file not found") from None
    except (OSError, ValueError) as exc:
        raise JobError(f"{path}: cannot read: {exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise JobError(
            f"{path}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise JobError(f"{path}: invalid TOML: {exc}") from None
    except RecursionError:
        raise JobError(f"{path}: invalid TOML: nested too deeply") from None


def _validate(model: type[Section], data: dict[str, Any], path: Path):
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise JobError([f"{path}: {line}" for line in format_errors(exc, model)]) from None
    except RecursionError:
        raise JobError(f"{path}: nested too deeply") from None


def _resolve(
    base: Path, value: str, key: str, job_path: Path, problems: list[str], want: str
) -> Path | None:
    try:
        resolved = (base / value).resolve()
        ok = resolved.is_file() if want == "file" else resolved.is_dir()
    except (OSError, ValueError, RuntimeError) as exc:  # RuntimeError: a symlink loop
        problems.append(f"{job_path}: {key}: unusable path {value!r} ({exc})")
        return None
    if not ok:
        kind = "file" if want == "file" else "directory"
        problems.append(f"{job_path}: {key}: {kind} not found: {resolved}")
        return None
    return resolved
