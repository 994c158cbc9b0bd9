"""Calibration routines and records: probe qualification (ISO 10360-5), F/T bias + tool gravity, and
the arm's kinematic parameters.

Records are TOML files in the job's `[calibration] directory`, one per calibration, named with
their UTC time and never overwritten; runs use the newest record for their probe.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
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


class Record(Section):
    """What every calibration record starts with: whose it is and when it was made."""

    probe: str = Field(description="Probe name (from its probe file).")
    date_utc: str
    operator: str = ""
    software_version: str = ""


class ProbeRecord(Record):
    """The result of a probe qualification."""

    kind: Literal["probe"] = "probe"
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


class FtRecord(Record):
    """The result of an F/T calibration."""

    kind: Literal["ft"] = "ft"
    force_bias_n: Vec3
    torque_bias_nmm: Vec3
    mass_kg: NonNegative
    com_mm: Vec3 = Field(description="Tool centre of mass in the sensor frame.")
    residual_force_n: NonNegative = Field(description="RMS force residual of the fit.")
    residual_torque_nmm: NonNegative = Field(description="RMS torque residual of the fit.")
    orientations: int
    condition_number: float = Field(description="Of the torque identification; large means poorly excited.")

    def compensator(self):
        """The WrenchCompensator that subtracts this record's bias and tool gravity."""
        from metrology.motion import WrenchCompensator

        return WrenchCompensator(np.asarray(self.force_bias_n), np.asarray(self.torque_bias_nmm), self.mass_kg,
                                 np.asarray(self.com_mm))


class ArmRecord(Record):
    """The result of an arm kinematic calibration: the corrected model runs command the arm with."""

    kind: Literal["arm"] = "arm"
    model: Literal["xarm6"] = "xarm6"
    base_mm: Vec3 = Field(description="Arm base position in the cell frame the model refers to (mm).")
    parameters: list[float] = Field(description="The 27 corrected parameters: per joint α, a, d, θ-offset "
                                    "(modified DH, mm and rad), then the tool vector (mm).")
    identified: list[str] = Field(description="Parameters identified; the others keep their nominal values.")
    unobservable: list[str] = Field(description="Parameters the touches cannot tell apart from others.")
    condition_number: float = Field(description="Of the column-scaled identification Jacobian.")
    touches: int
    placements: int
    residual_rms_mm: NonNegative = Field(description="Sphere-distance residual after identification (RMS).")
    verify_touches: int
    verify_before_rms_mm: NonNegative = Field(description="Fresh touches, nominal model: sphere residual RMS.")
    verify_after_rms_mm: NonNegative = Field(description="Fresh touches, corrected model: sphere residual RMS.")
    absolute_before_mm: list[float] | None = Field(
        None, description="Simulator only: RMS and max tip error of the nominal model on fresh poses (mm).")
    volumetric_before_mm: list[float] | None = Field(
        None, description="Simulator only: the same after the best rigid alignment (what a length measurement "
        "sees: the base pose is unobservable and harmless), nominal model (mm).")
    volumetric_after_mm: list[float] | None = Field(
        None, description="Simulator only: RMS and max after rigid alignment, corrected model (mm).")


RECORDS = {"probe": ProbeRecord, "ft": FtRecord, "arm": ArmRecord}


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
    directions = iso10360_5_directions()
    points = []
    for i, u in enumerate(directions):
        tip, _, standoff = _touch(mc, centre, u, big_r, r, cfg, threshold, force, probe.stiffness_n_mm, cfg.dwell_s)
        points.append(tip)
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


# --- arm kinematics ----------------------------------------------------------------------

ARM_DIRECTIONS_DEG = ((0.0, 0.0), (45.0, 0.0), (45.0, 90.0), (45.0, 180.0), (45.0, 270.0),
                      (80.0, 45.0), (80.0, 135.0), (80.0, 225.0), (80.0, 315.0))  # (polar, azimuth)
IDENTIFIABLE_TOL = 1e-3  # relative pivot below which a parameter is not observable (xArm 6: a gap from 9e-3 to 3e-5)
VOLUMETRIC_POSES = 200


@dataclass
class ArmTouches:
    """Touches on the reference sphere: joint angles, mean probe deflection, measured tip centre."""

    q: list = field(default_factory=list)  # (6,) rad each
    deflection: list = field(default_factory=list)  # (3,) mm, world frame
    measured: list = field(default_factory=list)  # (3,) mm: reported tip centre + deflection
    placement: list = field(default_factory=list)  # index into the placements

    def arrays(self):
        return (np.array(self.q), np.array(self.deflection), np.array(self.measured),
                np.array(self.placement, dtype=int))


def arm_orientations(tilt_deg: float, verify: bool) -> list[np.ndarray]:
    """Tool orientations of the touches: straight down and tilted about ±x and ±y (identification),
    or tilted about the two diagonals (verification: poses not used to identify)."""
    from scipy.spatial.transform import Rotation

    from metrology.cell.sim import TOOL_DOWN

    axes = ([1.0, 1.0, 0], [-1.0, 1.0, 0]) if verify else ([1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0], [0, -1.0, 0])
    out = [] if verify else [TOOL_DOWN.copy()]
    for axis in axes:
        axis = np.asarray(axis) / np.linalg.norm(axis)
        out.append(Rotation.from_rotvec(np.radians(tilt_deg) * axis).as_matrix() @ TOOL_DOWN)
    return out


def _arm_touches(job: Job, placements: list[np.ndarray], orientations: list[np.ndarray], big_r: float,
                 progress: Callable[[int, int], None] | None, done: int, total: int) -> ArmTouches:
    from metrology.parts import PARTS
    from metrology.runner import open_cell

    probe, cfg = job.probe_spec, job.calibrate
    r, threshold, force = probe.tip_radius_mm, job.exploration.contact_threshold_n, job.exploration.f_target_n
    spec = PARTS["refsphere"]
    found = newest_record(job.calibration.directory, "ft", probe.name)
    # the F/T record's bias and tool gravity, else a tare plus the probe file's mass
    compensator = found[0].compensator() if found is not None else None
    out = ArmTouches()
    for k, centre in enumerate(placements):
        mesh = spec.mesh({"diameter_mm": 2 * big_r})
        mesh.apply_translation(centre - [0.0, 0.0, spec.defaults["centre_z_mm"]])
        safe_z = centre[2] + big_r + r + cfg.standoff_mm + 5.0
        cell, mc = open_cell(job, np.array([centre[0], centre[1], safe_z]), np.random.default_rng([job.seed, k]),
                             mesh=mesh, compensator=compensator, tool_gravity=True)
        for rotation in orientations:
            cell.orient(rotation)
            for polar, azimuth in ARM_DIRECTIONS_DEG:
                p, a = np.radians(polar), np.radians(azimuth)
                u = np.array([np.sin(p) * np.cos(a), np.sin(p) * np.sin(a), np.cos(p)])
                tip, hold, standoff = _touch(mc, centre, u, big_r, r, cfg, threshold, force, probe.stiffness_n_mm,
                                             cfg.arm_dwell_s)
                out.q.append(cell.read_joints())
                mc.move_to(standoff)
                out.deflection.append((hold.force_n[hold.fresh] / probe.stiffness_n_mm).mean(axis=0))
                out.measured.append(tip)
                out.placement.append(k)
                done += 1
                if progress is not None:
                    progress(done, total)
    return out


def _touch(mc, centre, u, big_r, r, cfg, threshold, force, stiffness, dwell_s):
    """One discrete touch along −u onto a sphere: approach from the standoff until the trigger
    force, press to the probing force, dwell; returns the mean tip centre, the dwell's cycles and
    the standoff point (the caller backs off there, after reading what it needs at the contact)."""
    safe_z = centre[2] + big_r + r + cfg.standoff_mm + 5.0
    standoff = centre + (big_r + r + cfg.standoff_mm) * u
    mc.move_to([*mc.setpoint[:2], safe_z])
    mc.move_to([standoff[0], standoff[1], safe_z])
    mc.move_to(standoff)
    chunk = mc.move_to(centre + (big_r + r - 2.0) * u, until=lambda f: np.linalg.norm(f) > threshold)
    if np.linalg.norm(chunk.last_force_n) <= threshold:
        raise CalibrationError(f"no contact touching the artefact at {np.round(centre, 2).tolist()} mm along "
                               f"{u.round(3).tolist()}: check its centre in the job")
    # Press to the probing force before dwelling: at the trigger force itself, keeping only the
    # samples above the threshold would keep the positive force noise and bias the points outward.
    mc.move_to(mc.setpoint - (force - np.linalg.norm(chunk.last_force_n)) / stiffness * u)
    hold = mc.run_cycles(dwell_s)
    if np.linalg.norm(hold.force_n, axis=1).min() <= threshold:
        raise CalibrationError(f"contact lost while dwelling on the artefact at {np.round(centre, 2).tolist()} mm")
    tip = (hold.reported_mm + hold.force_n / stiffness)[hold.fresh].mean(axis=0)
    return tip, hold, standoff


def _sphere_residuals(model, q, deflection, placement, centres, radius) -> np.ndarray:
    tips = np.array([model.tip(qi) for qi in q]) + deflection
    return np.linalg.norm(tips - centres[placement], axis=1) - radius


def _fixed_radius_centres(points, placement, radius, count) -> np.ndarray:
    """Per placement, the centre of the sphere of the given radius best fitting its points."""
    from scipy.optimize import least_squares

    out = []
    for k in range(count):
        p = points[placement == k]
        out.append(least_squares(lambda c, p=p: np.linalg.norm(p - c, axis=1) - radius, p.mean(axis=0)).x)
    return np.array(out)


def identify_arm(nominal, touches: ArmTouches, radius: float):
    """Least-squares kinematic errors from sphere touches (and the sphere centres).

    Residual per touch: |tip(q; θ + δ) + deflection − c_k| − (R + r). The placements' centres
    are unknown, so whatever moves every touch rigidly (the base pose, and parameters that act
    the same) is unobservable: rank-revealing QR of the column-scaled Jacobian (centres projected
    out) keeps the parameters whose pivot exceeds IDENTIFIABLE_TOL of the largest, and the
    rest stay nominal. Returns (model, identified names, unobservable names, condition number,
    residual RMS).
    """
    from scipy.linalg import qr
    from scipy.optimize import least_squares

    from metrology.kinematics import PARAMETERS

    q, deflection, measured, placement = touches.arrays()
    count = int(placement.max()) + 1
    centres0 = _fixed_radius_centres(measured, placement, radius, count)

    def residuals(delta_full, centres):
        return _sphere_residuals(nominal.perturbed(delta_full), q, deflection, placement, centres, radius)

    base = residuals(np.zeros(len(PARAMETERS)), centres0)
    jac = np.empty((len(base), len(PARAMETERS)))
    scale = np.where(np.array([n.startswith(("alpha", "theta")) for n in PARAMETERS]), 1e-6, 1e-4)  # rad, mm
    for j in range(len(PARAMETERS)):
        d = np.zeros(len(PARAMETERS))
        d[j] = scale[j]
        jac[:, j] = (residuals(d, centres0) - base) / scale[j]
    jc = np.zeros((len(base), 3 * count))  # centre columns: -unit vector from centre to tip
    for k in range(count):
        sel = placement == k
        v = measured[sel] - centres0[k]
        jc[np.flatnonzero(sel), 3 * k:3 * k + 3] = -v / np.linalg.norm(v, axis=1, keepdims=True)
    qc, _ = np.linalg.qr(jc)
    projected = jac - qc @ (qc.T @ jac)  # what the sphere centres cannot absorb
    norms = np.linalg.norm(jac, axis=0)  # each parameter's own scale, before projection
    cols = np.flatnonzero(norms > 0)
    _, rr, piv = qr(projected[:, cols] / norms[cols], mode="economic", pivoting=True)
    diag = np.abs(np.diag(rr))
    rank = int(np.sum(diag > IDENTIFIABLE_TOL * diag[0]))
    keep = np.sort(cols[piv[:rank]])
    names = [PARAMETERS[j] for j in keep]
    dropped = [n for n in PARAMETERS if n not in names]
    cond = float(np.linalg.cond(projected[:, keep] / norms[keep]))

    def packed(x):
        delta = np.zeros(len(PARAMETERS))
        delta[keep] = x[:len(keep)]
        return residuals(delta, x[len(keep):].reshape(count, 3))

    fit = least_squares(packed, np.r_[np.zeros(len(keep)), centres0.reshape(-1)], x_scale="jac", method="lm")
    delta = np.zeros(len(PARAMETERS))
    delta[keep] = fit.x[:len(keep)]
    rms = float(np.sqrt(np.mean(fit.fun**2)))
    return nominal.perturbed(delta), names, dropped, cond, rms


def calibrate_arm(job: Job, progress: Callable[[int, int], None] | None = None) -> ArmRecord:
    """Touch the reference sphere at its placements from several tool orientations, identify the
    kinematic errors, and verify on fresh orientations (and, in the simulator, against its truth)."""
    from metrology.cell.sim import kinematic_arm
    from metrology.kinematics import rigid_residuals

    if job.cell.arm.model == "none":
        raise JobError(f"{job.source}: cell.arm.model: arm calibration needs a kinematic arm model "
                       '(expected "xarm6", got "none")')
    if job.calibrate.artefact is None:
        raise JobError(f"{job.source}: calibrate.artefact: required for arm calibration")
    artefact = load_artefact(job.calibrate.artefact)
    big_r = artefact.certified_diameter_mm / 2
    radius = big_r + job.probe_spec.tip_radius_mm
    positions = job.calibrate.sphere_positions_mm or [artefact.centre_mm]
    placements = [np.asarray(p, dtype=np.float64) for p in positions]
    identify_o = arm_orientations(job.calibrate.arm_tilt_deg, verify=False)
    verify_o = arm_orientations(job.calibrate.arm_tilt_deg, verify=True)
    total = len(placements) * len(ARM_DIRECTIONS_DEG) * (len(identify_o) + len(verify_o))
    touches = _arm_touches(job, placements, identify_o, big_r, progress, 0, total)
    fresh = _arm_touches(job, placements, verify_o, big_r, progress, len(touches.q), total)
    arm = kinematic_arm(job.cell.arm, job.probe_spec)
    nominal = arm.controller
    corrected, names, dropped, cond, rms = identify_arm(nominal, touches, radius)

    q, deflection, measured, placement = fresh.arrays()
    before = _sphere_residuals(nominal, q, deflection, placement,
                               _fixed_radius_centres(measured, placement, radius, len(placements)), radius)
    tips_after = np.array([corrected.tip(qi) for qi in q]) + deflection
    after = _sphere_residuals(corrected, q, deflection, placement,
                              _fixed_radius_centres(tips_after, placement, radius, len(placements)), radius)
    # The simulator knows the truth: tip errors over fresh poses spread through the calibrated
    # volume (the placements' bounding box, grown by the touch radius).
    rng = np.random.default_rng([job.seed, 99])
    lo, hi = np.min(placements, axis=0) - radius, np.max(placements, axis=0) + radius
    true_tips, nominal_tips, corrected_tips = [], [], []
    for _ in range(VOLUMETRIC_POSES):
        rotation = verify_o[int(rng.integers(len(verify_o)))]
        qv = arm.joints(rng.uniform(lo, hi), rotation)
        true_tips.append(arm.true.tip(qv))
        nominal_tips.append(nominal.tip(qv))
        corrected_tips.append(corrected.tip(qv))
    true_tips = np.array(true_tips)
    absolute = np.linalg.norm(np.array(nominal_tips) - true_tips, axis=1)
    vol_before = rigid_residuals(np.array(nominal_tips), true_tips)
    vol_after = rigid_residuals(np.array(corrected_tips), true_tips)
    return ArmRecord(
        probe=job.probe_spec.name, date_utc=utc_now().isoformat(), operator=job.operator,
        software_version=__version__, base_mm=tuple(job.cell.arm.base_mm),
        parameters=[float(v) for v in corrected.parameters()], identified=names, unobservable=dropped,
        condition_number=cond, touches=len(touches.q), placements=len(placements), residual_rms_mm=rms,
        verify_touches=len(q), verify_before_rms_mm=float(np.sqrt(np.mean(before**2))),
        verify_after_rms_mm=float(np.sqrt(np.mean(after**2))),
        absolute_before_mm=[float(np.sqrt(np.mean(absolute**2))), float(absolute.max())],
        volumetric_before_mm=[float(np.sqrt(np.mean(vol_before**2))), float(vol_before.max())],
        volumetric_after_mm=[float(np.sqrt(np.mean(vol_after**2))), float(vol_after.max())],
    )


def arm_model_from_record(record: ArmRecord):
    """The corrected kinematic model a record describes."""
    from metrology.kinematics import ArmModel, base_pose

    return ArmModel.from_parameters(record.parameters, base_pose(record.base_mm))


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


# --- records ----------------------------------------------------------------------------


def write_record(directory: str | Path, record: Record) -> Path:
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


def newest_record(directory: str | Path | None, kind: str, probe: str) -> tuple[Record, Path] | None:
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


def age_days(record: Record) -> float:
    return (datetime.now(UTC) - datetime.fromisoformat(record.date_utc)).total_seconds() / 86400
