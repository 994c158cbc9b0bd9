"""Calibration routines on the cell: probe qualification (ISO 10360-5), F/T bias and tool gravity,
and the arm's kinematic parameters; each returns its record."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from metrology import __version__
from metrology.calibration.identification import (
    ArmTouches,
    fixed_radius_centres,
    identify_arm,
    sphere_residuals,
)
from metrology.calibration.records import ArmRecord, FtRecord, ProbeRecord, newest_record
from metrology.cell import (
    DOWN,
    GRAVITY_M_S2,
    TOOL_DOWN,
    ArmModel,
    KinematicArm,
    kinematic_arm,
    open_cell,
    rigid_residuals,
)
from metrology.config import Job, load_artefact
from metrology.control import ForceAbove, MotionController, WallClock, open_motion
from metrology.errors import CalibrationError, JobError
from metrology.files import utc_now
from metrology.measure import fit_sphere, reference_mesh
from metrology.parts import PARTS

SETTLE_S = 0.3  # an F/T pose is held this long before its samples count
SAFE_CLEARANCE_MM = 5.0  # moves between touches pass this far above the standoff sphere
SIM_TRUTH_STREAM = 99  # the random stream of the simulator-only truth check's poses


# --- the ISO 10360-5 pattern ---------------------------------------------------------------


def iso10360_5_directions() -> np.ndarray:
    """25 unit directions: the pole, then rings of 4, 8, 4, 8 at 22.5°, 45°, 67.5°, 90° from it,
    each ring rotated a further 22.5° about the pole."""
    out = [np.array([0.0, 0.0, 1.0])]
    for k, (polar_deg, count) in enumerate([(22.5, 4), (45.0, 8), (67.5, 4), (90.0, 8)]):
        polar = np.radians(polar_deg)
        for i in range(count):
            azimuth = np.radians(360.0 * i / count + 22.5 * k)
            out.append(
                np.array(
                    [
                        np.sin(polar) * np.cos(azimuth),
                        np.sin(polar) * np.sin(azimuth),
                        np.cos(polar),
                    ]
                )
            )
    return np.array(out)


# --- probe qualification -----------------------------------------------------------------


def qualify_probe(job: Job, progress: Callable[[int, int], None] | None = None) -> ProbeRecord:
    """Touch the reference sphere in the ISO 10360-5 pattern and fit a least-squares sphere."""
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
    start = np.asarray(job.part.start_mm, float)
    cell = open_cell(job, start, rng, reference_mesh(job.part))
    mc = open_motion(job, cell, start)
    directions = iso10360_5_directions()
    points = []
    for i, u in enumerate(directions):
        tip, _, standoff = _touch(
            mc, centre, u, big_r, r, cfg, threshold, force, probe.stiffness_n_mm, cfg.dwell_s
        )
        points.append(tip)
        mc.move_to(standoff)
        if progress is not None:
            progress(i + 1, len(directions))
    cell.close()
    tips = np.array(points)
    fit = fit_sphere(tips)
    residuals = fit.residuals
    r_eff = fit.radius - big_r
    p_form = float(np.ptp(residuals))
    p_size = float(2 * (fit.radius - r) - artefact.certified_diameter_mm)
    mpe_form = cfg.mpe_p_form_mm if cfg.mpe_p_form_mm is not None else probe.mpe_p_form_mm
    mpe_size = cfg.mpe_p_size_mm if cfg.mpe_p_size_mm is not None else probe.mpe_p_size_mm
    judged = [(v, m) for v, m in ((p_form, mpe_form), (abs(p_size), mpe_size)) if m is not None]
    return ProbeRecord(
        probe=probe.name,
        date_utc=utc_now().isoformat(),
        operator=job.operator,
        software_version=__version__,
        artefact=f"{artefact.name} ({artefact.serial})",
        certified_diameter_mm=artefact.certified_diameter_mm,
        nominal_radius_mm=r,
        effective_radius_mm=r_eff,
        tip_centre_offset_mm=tuple(fit.centre - centre),
        sigma_mm=float(np.std(residuals, ddof=4)),
        p_form_mm=p_form,
        p_size_mm=p_size,
        trigger_force_n=threshold,
        probing_force_n=force,
        points_mm=[tuple(p) for p in tips],
        mpe_p_form_mm=mpe_form,
        mpe_p_size_mm=mpe_size,
        accepted=all(v <= m for v, m in judged) if judged else None,
    )


# --- F/T bias and tool gravity -------------------------------------------------------------


def ft_orientations(count: int, tilt_deg: float) -> list[np.ndarray]:
    """Tool orientations: straight down, then tilts up to tilt_deg at spread azimuths and spins."""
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
    cfg = job.calibrate
    rng = np.random.default_rng(job.seed)
    start = np.asarray(job.part.start_mm, float)
    cell = open_cell(job, start, rng, reference_mesh(job.part))
    gravity = GRAVITY_M_S2 * DOWN
    forces, torques, gravities = [], [], []
    rotations = ft_orientations(cfg.orientations, cfg.tilt_deg)
    for i, rotation in enumerate(rotations):
        cell.orient(rotation)
        samples, wall = [], WallClock.of(cell)
        for k in range(int((SETTLE_S + cfg.ft_dwell_s) / cell.control_period_s)):
            if wall is not None:
                wall.wait()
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
    cell.close()
    f_s, t_s, g_s = np.array(forces), np.array(torques), np.array(gravities)
    n = len(rotations)
    # force rows: [I3 | g_s] [b_f; m] = f
    A = np.zeros((3 * n, 4))
    for i in range(n):
        A[3 * i : 3 * i + 3, :3] = np.eye(3)
        A[3 * i : 3 * i + 3, 3] = g_s[i]
    x, *_ = np.linalg.lstsq(A, f_s.reshape(-1), rcond=None)
    bias_f, mass = x[:3], float(x[3])
    weights = mass * g_s
    # torque rows: [I3 | -[w]x] [b_t; c] = t, since c x w = -[w]x c
    B = np.zeros((3 * n, 6))
    for i, w in enumerate(weights):
        B[3 * i : 3 * i + 3, :3] = np.eye(3)
        B[3 * i : 3 * i + 3, 3:] = -_skew(w)
    y, *_ = np.linalg.lstsq(B, t_s.reshape(-1), rcond=None)
    res_f = f_s.reshape(-1) - A @ x
    res_t = t_s.reshape(-1) - B @ y
    return FtRecord(
        probe=job.probe_spec.name,
        date_utc=utc_now().isoformat(),
        operator=job.operator,
        software_version=__version__,
        force_bias_n=tuple(bias_f),
        torque_bias_nmm=tuple(y[:3]),
        mass_kg=max(mass, 0.0),
        com_mm=tuple(y[3:]),
        residual_force_n=float(np.sqrt(np.mean(res_f**2))),
        residual_torque_nmm=float(np.sqrt(np.mean(res_t**2))),
        orientations=n,
        condition_number=float(np.linalg.cond(B)),
    )


# --- arm kinematics ----------------------------------------------------------------------

ARM_DIRECTIONS_DEG = (
    (0.0, 0.0),
    (45.0, 0.0),
    (45.0, 90.0),
    (45.0, 180.0),
    (45.0, 270.0),
    (80.0, 45.0),
    (80.0, 135.0),
    (80.0, 225.0),
    (80.0, 315.0),
)  # (polar, azimuth)
VOLUMETRIC_POSES = 200


def arm_orientations(tilt_deg: float, verify: bool) -> list[np.ndarray]:
    """Tool orientations of the touches: straight down and tilted about ±x and ±y (identification),
    or tilted about the two diagonals (verification: poses not used to identify)."""
    axes = (
        ([1.0, 1.0, 0], [-1.0, 1.0, 0])
        if verify
        else ([1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0], [0, -1.0, 0])
    )
    out = [] if verify else [TOOL_DOWN.copy()]
    for axis in axes:
        axis = np.asarray(axis) / np.linalg.norm(axis)
        out.append(Rotation.from_rotvec(np.radians(tilt_deg) * axis).as_matrix() @ TOOL_DOWN)
    return out


def _arm_touches(
    job: Job,
    placements: list[np.ndarray],
    orientations: list[np.ndarray],
    big_r: float,
    progress: Callable[[int, int], None] | None,
    done: int,
    total: int,
) -> ArmTouches:
    probe, cfg = job.probe_spec, job.calibrate
    r, threshold, force = (
        probe.tip_radius_mm,
        job.exploration.contact_threshold_n,
        job.exploration.f_target_n,
    )
    spec = PARTS["refsphere"]
    found = newest_record(job.calibration.directory, "ft", probe.name)
    # the F/T record's bias and tool gravity, else a tare plus the probe file's mass
    ft = found[0] if found is not None else None
    compensator = ft.compensator() if isinstance(ft, FtRecord) else None
    out = ArmTouches()
    for k, centre in enumerate(placements):
        mesh = spec.mesh({"diameter_mm": 2 * big_r})
        mesh.apply_translation(centre - [0.0, 0.0, spec.defaults["centre_z_mm"]])
        safe = np.array(
            [centre[0], centre[1], centre[2] + big_r + r + cfg.standoff_mm + SAFE_CLEARANCE_MM]
        )
        cell = open_cell(job, safe, np.random.default_rng([job.seed, k]), mesh)
        mc = open_motion(job, cell, safe, compensator=compensator, tool_gravity=True)
        for rotation in orientations:
            cell.orient(rotation)
            for polar, azimuth in ARM_DIRECTIONS_DEG:
                p, a = np.radians(polar), np.radians(azimuth)
                u = np.array([np.sin(p) * np.cos(a), np.sin(p) * np.sin(a), np.cos(p)])
                tip, hold, standoff = _touch(
                    mc,
                    centre,
                    u,
                    big_r,
                    r,
                    cfg,
                    threshold,
                    force,
                    probe.stiffness_n_mm,
                    cfg.arm_dwell_s,
                )
                out.q.append(cell.read_joints())
                mc.move_to(standoff)
                out.deflection.append(
                    (hold.force_n[hold.fresh] / probe.stiffness_n_mm).mean(axis=0)
                )
                out.measured.append(tip)
                out.placement.append(k)
                done += 1
                if progress is not None:
                    progress(done, total)
        cell.close()
    return out


def _touch(mc: MotionController, centre, u, big_r, r, cfg, threshold, force, stiffness, dwell_s):
    """One discrete touch along −u onto a sphere: approach from the standoff until the trigger
    force, press to the probing force, dwell; returns the mean tip centre, the dwell's cycles and
    the standoff point (the caller backs off there, after reading what it needs at the contact)."""
    safe_z = centre[2] + big_r + r + cfg.standoff_mm + SAFE_CLEARANCE_MM
    standoff = centre + (big_r + r + cfg.standoff_mm) * u
    mc.move_to([*mc.setpoint[:2], safe_z])
    mc.move_to([standoff[0], standoff[1], safe_z])
    mc.move_to(standoff)
    chunk = mc.move_to(centre + (big_r + r - 2.0) * u, until=ForceAbove(threshold))
    if np.linalg.norm(chunk.last_force_n) <= threshold:
        raise CalibrationError(
            f"no contact touching the artefact at {np.round(centre, 2).tolist()} mm along "
            f"{u.round(3).tolist()}: check its centre in the job"
        )
    # Press to the probing force before dwelling: at the trigger force itself, keeping only the
    # samples above the threshold would keep the positive force noise and bias the points outward.
    mc.move_to(mc.setpoint - (force - np.linalg.norm(chunk.last_force_n)) / stiffness * u)
    hold = mc.run_cycles(dwell_s)
    if np.linalg.norm(hold.force_n, axis=1).min() <= threshold:
        raise CalibrationError(
            f"contact lost while dwelling on the artefact at {np.round(centre, 2).tolist()} mm"
        )
    tip = (hold.reported_mm + hold.force_n / stiffness)[hold.fresh].mean(axis=0)
    return tip, hold, standoff


def calibrate_arm(job: Job, progress: Callable[[int, int], None] | None = None) -> ArmRecord:
    """Touch the reference sphere at its placements from several tool orientations, identify the
    kinematic errors, and verify on fresh orientations (and, in the simulator, against its
    truth)."""
    if job.cell.arm.model == "none":
        raise JobError(
            f"{job.source}: cell.arm.model: arm calibration needs a kinematic arm model "
            '(expected "xarm6", got "none")'
        )
    if job.calibrate.artefact is None:
        raise JobError(f"{job.source}: calibrate.artefact: required for arm calibration")
    positions = job.calibrate.sphere_positions_mm
    if job.cell.backend != "sim" and positions and len(positions) > 1:
        raise CalibrationError(
            f"{job.source}: calibrate.sphere_positions_mm: on a real arm the reference sphere "
            "stays where it is mounted; the routine cannot yet ask the operator to move it "
            "between placements — calibrate at one placement (one position), or on the simulator"
        )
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
    found = identify_arm(nominal, touches, radius)
    corrected = found.model

    q, deflection, measured, placement = fresh.arrays()
    before = sphere_residuals(
        nominal,
        q,
        deflection,
        placement,
        fixed_radius_centres(measured, placement, radius, len(placements)),
        radius,
    )
    tips_after = np.array([corrected.tip(qi) for qi in q]) + deflection
    after = sphere_residuals(
        corrected,
        q,
        deflection,
        placement,
        fixed_radius_centres(tips_after, placement, radius, len(placements)),
        radius,
    )
    truth = _simulator_truth(job, arm, corrected, placements, radius, verify_o)
    return ArmRecord(
        probe=job.probe_spec.name,
        date_utc=utc_now().isoformat(),
        operator=job.operator,
        software_version=__version__,
        base_mm=tuple(job.cell.arm.base_mm),
        parameters=[float(v) for v in corrected.parameters()],
        identified=found.identified,
        unobservable=found.unobservable,
        condition_number=found.condition_number,
        touches=len(touches.q),
        placements=len(placements),
        residual_rms_mm=found.residual_rms_mm,
        verify_touches=len(q),
        verify_before_rms_mm=float(np.sqrt(np.mean(before**2))),
        verify_after_rms_mm=float(np.sqrt(np.mean(after**2))),
        **truth,
    )


def _simulator_truth(
    job: Job,
    arm: KinematicArm,
    corrected: ArmModel,
    placements: list[np.ndarray],
    radius: float,
    orientations: list[np.ndarray],
) -> dict[str, list[float]]:
    """The simulator knows the truth: RMS and max tip errors over fresh poses spread through the
    calibrated volume (the placements' bounding box, grown by the touch radius), of the nominal
    model as it is and, after the best rigid alignment, of the nominal and corrected models."""
    rng = np.random.default_rng([job.seed, SIM_TRUTH_STREAM])
    lo, hi = np.min(placements, axis=0) - radius, np.max(placements, axis=0) + radius
    nominal = arm.controller
    true_tips, nominal_tips, corrected_tips = [], [], []
    for _ in range(VOLUMETRIC_POSES):
        rotation = orientations[int(rng.integers(len(orientations)))]
        qv = arm.joints(rng.uniform(lo, hi), rotation)
        true_tips.append(arm.true.tip(qv))
        nominal_tips.append(nominal.tip(qv))
        corrected_tips.append(corrected.tip(qv))
    true = np.array(true_tips)
    absolute = np.linalg.norm(np.array(nominal_tips) - true, axis=1)
    vol_before = rigid_residuals(np.array(nominal_tips), true)
    vol_after = rigid_residuals(np.array(corrected_tips), true)
    return {
        "absolute_before_mm": [float(np.sqrt(np.mean(absolute**2))), float(absolute.max())],
        "volumetric_before_mm": [float(np.sqrt(np.mean(vol_before**2))), float(vol_before.max())],
        "volumetric_after_mm": [float(np.sqrt(np.mean(vol_after**2))), float(vol_after.max())],
    }


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
