"""Which calibration records a run uses: the newest for its probe, refused or warned about when
missing or stale."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from metrology.calibration.records import (
    ArmRecord,
    FtRecord,
    ProbeRecord,
    age_days,
    arm_model_from_record,
    newest_record,
)
from metrology.cell import ArmModel
from metrology.config import Job
from metrology.control import WrenchCompensator
from metrology.errors import CalibrationError


@dataclass
class CalibrationInUse:
    """The calibration a run uses, and what results.json says about it."""

    tip_radius_mm: float  # the probe record's effective radius, else the nominal one
    compensator: WrenchCompensator | None = None  # the F/T record's; None: tare in free space
    summary: dict[str, Any] = field(default_factory=dict)  # the records used, or a warning
    arm_model: ArmModel | None = None  # a jointed arm's calibrated kinematics; None: nominal


def calibration_in_use(job: Job, log: logging.Logger) -> CalibrationInUse:
    """Pick the newest probe, F/T and arm records; warn, or refuse when the job requires them."""
    cal, probe = job.calibration, job.probe_spec
    use = CalibrationInUse(probe.tip_radius_mm)
    found = newest_record(cal.directory, "probe", probe.name)
    problem = None
    if found is None:
        where = cal.directory or "(no calibration.directory)"
        problem = f"no probe qualification record for {probe.name!r} in {where}"
    else:
        record, path = found
        assert isinstance(record, ProbeRecord)
        if record.accepted is False:  # qualified, and failed its acceptance: not applied
            problem = (
                f"probe record {path.name} failed its acceptance test "
                f"({'; '.join(record.acceptance())}): its r_eff is not applied"
            )
            found = None
        else:
            age = age_days(record)
            use.tip_radius_mm = record.effective_radius_mm
            use.summary["probe"] = {
                "file": str(path),
                "date_utc": record.date_utc,
                "age_days": round(age, 2),
                "effective_radius_mm": record.effective_radius_mm,
                "sigma_mm": record.sigma_mm,
                "p_form_mm": record.p_form_mm,
                "points": len(record.points_mm),
                # the fitted radius's standard uncertainty from its residuals (the artefact's
                # certificate not included)
                "radius_u_mm": record.sigma_mm / max(len(record.points_mm), 1) ** 0.5,
            }
            if age > cal.max_age_days:
                problem = (
                    f"probe record {path.name} is {age:.1f} days old (max_age_days "
                    f"{cal.max_age_days:g})"
                )
    if problem is not None:
        if cal.require:
            raise CalibrationError(
                f"{job.source}: {problem}; run `metrology calibrate probe` first"
            )
        used = "it" if found else f"the nominal tip radius {probe.tip_radius_mm} mm"
        log.warning("%s: using %s", problem, used)
        use.summary["warning"] = problem
    ft = newest_record(cal.directory, "ft", probe.name)
    if ft is not None:
        record, path = ft
        assert isinstance(record, FtRecord)
        use.compensator = record.compensator()
        use.summary["ft"] = {
            "file": str(path),
            "date_utc": record.date_utc,
            "mass_kg": record.mass_kg,
        }
    arm = newest_record(cal.directory, "arm", probe.name) if job.cell.arm.model != "none" else None
    if arm is not None:
        record, path = arm
        assert isinstance(record, ArmRecord)
        if tuple(record.base_mm) != tuple(job.cell.arm.base_mm):
            log.warning(
                "arm record %s was made with the base at %s mm, the job has %s: not used",
                path.name,
                list(record.base_mm),
                list(job.cell.arm.base_mm),
            )
        else:
            use.arm_model = arm_model_from_record(record)
            volumetric = (record.volumetric_after_mm or [record.verify_after_rms_mm])[0]
            use.summary["arm"] = {
                "file": str(path),
                "date_utc": record.date_utc,
                "volumetric_after_mm": volumetric,
            }
    use.summary["tip_radius_applied_mm"] = use.tip_radius_mm
    return use
