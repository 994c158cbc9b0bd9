"""Calibration routines and records: probe qualification (ISO 10360-5) and F/T bias + tool gravity.

Records are TOML files in the job's `[calibration] directory`, one per calibration, named with
their UTC time and never overwritten; runs use the newest record for their probe.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from metrology import __version__
from metrology.errors import CalibrationError, JobError
from metrology.job import Job, NonNegative, Positive, Section, Vec3, load_artefact
from metrology.store import atomic_write_text, utc_now, utc_stamp

GRAVITY_MM_S2 = 9.80665
SETTLE_S = 0.3


class ProbeRecord(Section):
    """The result of a probe qualification."""

    kind: Literal["probe"] = "probe"
    probe: str = Field(description="Probe name (from its probe file).")
    date_utc: str
    operator: str = ""
    software_version: str = ""
    artefact: str = Field(description="Artefact name and serial.")
    certified_diameter_mm: Positive
    nominal_radius_mm: Positive
    effective_radius_mm: Positive = Field(description="r_eff = R_fit - R_ref: the radius runs compensate with.")
    tip_centre_offset_mm: Vec3 = Field(description="Fitted sphere centre minus the artefact's stated centre.")
    sigma_mm: NonNegative = Field(description="Standard deviation of the radial residuals.")
    p_form_mm: NonNegative = Field(description="P_Form.Sph.1x25: range of the LSQ sphere's radial residuals.")
    p_size_mm: float = Field(description="P_Size.Sph.1x25: diameter with the nominal tip radius minus certified.")
    trigger_force_n: Positive = Field(description="Contact detection threshold (N).")
    probing_force_n: Positive = Field(description="Force held while each point is recorded (N).")
    points_mm: list[Vec3] = Field(description="The recorded tip-centre positions.")


class FtRecord(Section):
    """The result of an F/T calibration."""

    kind: Literal["ft"] = "ft"
    probe: str
    date_utc: str
    operator: str = ""
    software_version: str = ""
    force_bias_n: Vec3
    torque_bias_nmm: Vec3
    mass_kg: NonNegative
    com_mm: Vec3 = Field(description="Tool centre of mass in the sensor frame.")
    residual_force_n: NonNegative = Field(description="RMS force residual of the fit.")
    residual_torque_nmm: NonNegative = Field(description="RMS torque residual of the fit.")
    orientations: int
    condition_number: float = Field(description="Of the torque identification; large means poorly excited.")


RECORDS = {"probe": ProbeRecord, "ft": FtRecord}


# --- the ISO 10360-5 pattern ---------------------------------------------------------------


def iso10360_5_directions() -> np.ndarray:
    """25 unit directions: the pole, then rings of 4, 8, 4, 8 at 22.5°, 45°, 67.5°, 90° from it,
    each ring rotated a further 22.5° about the pole."""
    out = [np.array([0.0, 0.0, 1.0])]
    for k, (polar_deg, count) in enumerate([(22.5, 4), (45.0, 8), (67.5, 4), (90.0, 8)]):
        polar = np.radians(polar_deg)
        for i in range(count):
            azimuth = np.radians(360.0 * i / count + 22.5 * k)
            out.append(np.array([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)]))
    return np.array(out)


# --- probe qualification -----------------------------------------------------------------


def qualify_probe(job: Job, progress: Callable[[int, int], None] | None = None) -> ProbeRecord:
    """Touch the reference sphere in the ISO 10360-5 pattern and fit a least-squares sphere."""
    from metrology.fit import fit_sphere
    from metrology.runner import open_cell

    if job.calibrate.artefact is None:
        raise JobError(f"{job.source}: calibrate.artefact: required for probe qualification")
    artefact = load_artefact(job.calibrate.artefact)
    probe = job.probe_spec
    centre = np.asarray(artefact.centre_mm, dtype=np.float64)
    big_r, r = artefact.certified_diameter_mm / 2, probe.tip_radius_mm
    cfg = job.calibrate
    threshold = job.exploration.contact_threshold_n
    force = job.exploration.f_target_n
    rng = np.random.default_rng(job.seed)
    cell, mc = open_cell(job, np.asarray(job.part.start_mm, float), rng)
    safe_z = centre[2] + big_r + r + cfg.standoff_mm + 5.0
    directions = iso10360_5_directions()
    points = []
    for i, u in enumerate(directions):
        standoff = centre + (big_r + r + cfg.standoff_mm) * u
        mc.move_to([*mc.setpoint[:2], safe_z])
        mc.move_to([standoff[0], standoff[1], safe_z])
        mc.move_to(standoff)
        chunk = mc.move_to(centre + (big_r + r - 2.0) * u, until=lambda f: np.linalg.norm(f) > threshold)
        if np.linalg.norm(chunk.last_force_n) <= threshold:
            raise CalibrationError(f"no contact touching the artefact along {u.round(3).tolist()}: "
                                   f"check calibrate.artefact's centre_mm ({centre.tolist()})")
        # Press to the probing force before dwelling: at the trigger force itself, keeping only the
        # samples above the threshold would keep the positive force noise and bias the points outward.
        press = (force - np.linalg.norm(chunk.last_force_n)) / probe.stiffness_n_mm
        mc.move_to(mc.setpoint - press * u)
        hold = mc.run_cycles(cfg.dwell_s)
        if np.linalg.norm(hold.force_n, axis=1).min() <= threshold:
            raise CalibrationError(f"contact lost while dwelling at point {i + 1}")
        tips = (hold.reported_mm + hold.force_n / probe.stiffness_n_mm)[hold.fresh]
        points.append(tips.mean(axis=0))
        mc.move_to(standoff)
        if progress is not None:
            progress(i + 1, len(directions))
    points = np.array(points)
    fit = fit_sphere(points)
    residuals = fit.residuals
    r_eff = fit.radius - big_r
    return ProbeRecord(
        probe=probe.name, date_utc=utc_now().isoformat(), operator=job.operator, software_version=__version__,
        artefact=f"{artefact.name} ({artefact.serial})", certified_diameter_mm=artefact.certified_diameter_mm,
        nominal_radius_mm=r, effective_radius_mm=r_eff, tip_centre_offset_mm=tuple(fit.centre - centre),
        sigma_mm=float(np.std(residuals, ddof=4)), p_form_mm=float(np.ptp(residuals)),
        p_size_mm=float(2 * (fit.radius - r) - artefact.certified_diameter_mm), trigger_force_n=threshold,
        probing_force_n=force,
        points_mm=[tuple(p) for p in points],
    )


# --- F/T bias and tool gravity -------------------------------------------------------------


def ft_orientations(count: int, tilt_deg: float) -> list[np.ndarray]:
    """Tool orientations: straight down, then tilts up to tilt_deg at spread azimuths and spins."""
    from scipy.spatial.transform import Rotation

    from metrology.cell.sim import TOOL_DOWN

    out = [TOOL_DOWN.copy()]
    golden = np.pi * (3 - np.sqrt(5))
    for i in range(1, count):
        tilt = np.radians(tilt_deg) * np.sqrt(i / (count - 1))
        turn = Rotation.from_euler("zyz", [i * golden, tilt, 0.0]).as_matrix()
        spin = Rotation.from_euler("z", i * 2.4).as_matrix()  # about the tool axis
        out.append(turn @ TOOL_DOWN @ spin)
    return out


def calibrate_ft(job: Job, progress: Callable[[int, int], None] | None = None) -> FtRecord:
    """Hold the tool still in free space in several orientations; least-squares bias, mass, com.

    Force: f = b_f + m Rᵀg. Torque: t = b_t + c x (m Rᵀg), linear in (b_t, c) once m is known.
    """
    from metrology.runner import open_cell

    cfg = job.calibrate
    rng = np.random.default_rng(job.seed)
    start = np.asarray(job.part.start_mm, float)
    cell, _ = open_cell(job, start, rng, tare=False)
    gravity = np.array([0.0, 0.0, -GRAVITY_MM_S2])
    forces, torques, gravities = [], [], []
    rotations = ft_orientations(cfg.orientations, cfg.tilt_deg)
    for i, rotation in enumerate(rotations):
        cell.orient(rotation)
        samples = []
        for k in range(int((SETTLE_S + cfg.ft_dwell_s) / cell.control_period_s)):
            cell.command(start)
            w = cell.read_wrench()
            if k * cell.control_period_s >= SETTLE_S and w.fresh:
                samples.append(np.concatenate((w.force_n, w.torque_nmm)))
        mean = np.mean(samples, axis=0)
        forces.append(mean[:3])
        torques.append(mean[3:])
        gravities.append(rotation.T @ gravity)
        if progress is not None:
            progress(i + 1, len(rotations))
    forces, torques, gravities = np.array(forces), np.array(torques), np.array(gravities)
    n = len(rotations)
    # force rows: [I3 | g_s] [b_f; m] = f
    A = np.zeros((3 * n, 4))
    for i in range(n):
        A[3 * i:3 * i + 3, :3] = np.eye(3)
        A[3 * i:3 * i + 3, 3] = gravities[i]
    x, *_ = np.linalg.lstsq(A, forces.reshape(-1), rcond=None)
    bias_f, mass = x[:3], float(x[3])
    weights = mass * gravities
    # torque rows: [I3 | -[w]x] [b_t; c] = t, since c x w = -[w]x c
    B = np.zeros((3 * n, 6))
    for i, w in enumerate(weights):
        B[3 * i:3 * i + 3, :3] = np.eye(3)
        B[3 * i:3 * i + 3, 3:] = -_skew(w)
    y, *_ = np.linalg.lstsq(B, torques.reshape(-1), rcond=None)
    res_f = forces.reshape(-1) - A @ x
    res_t = torques.reshape(-1) - B @ y
    return FtRecord(
        probe=job.probe_spec.name, date_utc=utc_now().isoformat(), operator=job.operator,
        software_version=__version__, force_bias_n=tuple(bias_f), torque_bias_nmm=tuple(y[:3]), mass_kg=max(mass, 0.0),
        com_mm=tuple(y[3:]), residual_force_n=float(np.sqrt(np.mean(res_f**2))),
        residual_torque_nmm=float(np.sqrt(np.mean(res_t**2))), orientations=n,
        condition_number=float(np.linalg.cond(B)),
    )


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


# --- records ----------------------------------------------------------------------------


def write_record(directory: str | Path, record: ProbeRecord | FtRecord) -> Path:
    """Write a record as TOML into the calibration folder; an existing file is never replaced."""
    import tomli_w

    directory = Path(directory)
    base = directory / f"{record.kind}-{record.probe}-{utc_stamp()}"
    path, k = base.with_suffix(".toml"), 1
    while path.exists():
        path, k = base.with_name(f"{base.name}-{k}").with_suffix(".toml"), k + 1
    header = f"# metrology {record.kind} calibration record ({record.date_utc})\n"
    atomic_write_text(path, header + tomli_w.dumps(record.model_dump(mode="json")))
    return path


def newest_record(directory: str | Path | None, kind: str, probe: str) -> tuple[ProbeRecord | FtRecord, Path] | None:
    """The newest valid record of a kind for a probe, or None."""
    if directory is None or not Path(directory).is_dir():
        return None
    found = []
    for path in Path(directory).glob(f"{kind}-{probe}-*.toml"):
        try:
            record = RECORDS[kind].model_validate(tomllib.loads(path.read_text(encoding="utf-8")))
        except (ValueError, OSError):
            continue  # not a record of ours, or damaged: the next newest one is used
        if record.probe == probe:
            found.append((record.date_utc, record, path))
    if not found:
        return None
    _, record, path = max(found, key=lambda item: item[0])
    return record, path


def age_days(record: ProbeRecord | FtRecord) -> float:
    return (datetime.now(UTC) - datetime.fromisoformat(record.date_utc)).total_seconds() / 86400
