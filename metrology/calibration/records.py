"""Calibration records: what probe qualification, F/T and arm calibration concluded, as TOML files.

Records live in the job's `[calibration] directory`, one per calibration, named with their UTC
time and never overwritten; runs use the newest valid record for their probe.
"""

from __future__ import annotations

import tomllib
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

import numpy as np
import tomli_w
from pydantic import Field

from metrology.cell import ArmModel, base_pose
from metrology.config import NonNegative, Positive, Section, Vec3
from metrology.control import WrenchCompensator
from metrology.files import atomic_write_text, utc_stamp


class Record(Section):
    """What every calibration record starts with: whose it is and when it was made."""

    kind: str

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
    effective_radius_mm: Positive = Field(
        description="r_eff = R_fit - R_ref: the radius runs compensate with."
    )
    tip_centre_offset_mm: Vec3 = Field(
        description="Fitted sphere centre minus the artefact's stated centre."
    )
    sigma_mm: NonNegative = Field(description="Standard deviation of the radial residuals.")
    p_form_mm: NonNegative = Field(
        description="P_Form.Sph.1x25: range of the LSQ sphere's radial residuals."
    )
    p_size_mm: float = Field(
        description="P_Size.Sph.1x25: diameter with the nominal tip radius minus certified."
    )
    trigger_force_n: Positive = Field(description="Contact detection threshold (N).")
    probing_force_n: Positive = Field(description="Force held while each point is recorded (N).")
    points_mm: list[Vec3] = Field(description="The recorded tip-centre positions.")
    mpe_p_form_mm: Positive | None = Field(None, description="The MPE P_Form was judged against.")
    mpe_p_size_mm: Positive | None = Field(None, description="The MPE |P_Size| was judged against.")
    accepted: bool | None = Field(
        None, description="P_Form and |P_Size| within their MPEs; none: no MPE was given."
    )

    def acceptance(self) -> list[str]:
        """The acceptance test in words, one line per MPE (ISO 10360-5: each value against its
        MPE; this record's values, without a test uncertainty)."""
        out = []
        for label, value, mpe in (
            ("P_Form.Sph.1x25", self.p_form_mm, self.mpe_p_form_mm),
            ("|P_Size.Sph.1x25|", abs(self.p_size_mm), self.mpe_p_size_mm),
        ):
            if mpe is not None:
                verdict = "pass" if value <= mpe else "FAIL"
                out.append(
                    f"{label} {value * 1000:.1f} µm against MPE {mpe * 1000:.1f} µm: {verdict}"
                )
        return out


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
    condition_number: float = Field(
        description="Of the torque identification; large means poorly excited."
    )

    def compensator(self) -> WrenchCompensator:
        """The WrenchCompensator that subtracts this record's bias and tool gravity."""
        return WrenchCompensator(
            np.asarray(self.force_bias_n),
            np.asarray(self.torque_bias_nmm),
            self.mass_kg,
            np.asarray(self.com_mm),
        )


class ArmRecord(Record):
    """The result of an arm kinematic calibration: the corrected model runs command the arm with."""

    kind: Literal["arm"] = "arm"
    model: Literal["xarm6"] = "xarm6"
    base_mm: Vec3 = Field(
        description="Arm base position in the cell frame the model refers to (mm)."
    )
    parameters: list[float] = Field(
        description="The 27 corrected parameters: per joint α, a, d, θ-offset (modified DH, mm "
        "and rad), then the tool vector (mm)."
    )
    identified: list[str] = Field(
        description="Parameters identified; the others keep their nominal values."
    )
    unobservable: list[str] = Field(
        description="Parameters the touches cannot tell apart from others."
    )
    condition_number: float = Field(description="Of the column-scaled identification Jacobian.")
    touches: int
    placements: int
    residual_rms_mm: NonNegative = Field(
        description="Sphere-distance residual after identification (RMS)."
    )
    verify_touches: int
    verify_before_rms_mm: NonNegative = Field(
        description="Fresh touches, nominal model: sphere residual RMS."
    )
    verify_after_rms_mm: NonNegative = Field(
        description="Fresh touches, corrected model: sphere residual RMS."
    )
    absolute_before_mm: list[float] | None = Field(
        None,
        description="Simulator only: RMS and max tip error of the nominal model on fresh poses "
        "(mm).",
    )
    volumetric_before_mm: list[float] | None = Field(
        None,
        description="Simulator only: the same after the best rigid alignment (what a length "
        "measurement sees: the base pose is unobservable and harmless), nominal model (mm).",
    )
    volumetric_after_mm: list[float] | None = Field(
        None, description="Simulator only: RMS and max after rigid alignment, corrected model (mm)."
    )


RECORDS: dict[str, type[Record]] = {"probe": ProbeRecord, "ft": FtRecord, "arm": ArmRecord}


def arm_model_from_record(record: ArmRecord) -> ArmModel:
    """The corrected kinematic model a record describes."""
    return ArmModel.from_parameters(record.parameters, base_pose(record.base_mm))


def write_record(directory: str | Path, record: Record) -> Path:
    """Write a record as TOML into the calibration folder; an existing file is never replaced."""
    directory = Path(directory)
    base = directory / f"{record.kind}-{record.probe}-{utc_stamp()}"
    path, k = base.with_suffix(".toml"), 1
    while path.exists():
        path, k = base.with_name(f"{base.name}-{k}").with_suffix(".toml"), k + 1
    header = f"# metrology {record.kind} calibration record ({record.date_utc})\n"
    atomic_write_text(path, header + tomli_w.dumps(record.model_dump(mode="json")))
    return path


def newest_record(
    directory: str | Path | None, kind: str, probe: str
) -> tuple[Record, Path] | None:
    """The newest valid record of a kind for a probe, or None."""
    if directory is None or not Path(directory).is_dir():
        return None
    found: list[tuple[str, Record, Path]] = []
    for path in Path(directory).glob(f"{kind}-{probe}-*.toml"):
        try:
            record: Record = RECORDS[kind].model_validate(
                tomllib.loads(path.read_text(encoding="utf-8"))
            )
        except (ValueError, OSError):
            continue  # not a record of ours, or damaged: the next newest one is used
        if record.probe == probe:
            found.append((record.date_utc, record, path))
    if not found:
        return None
    _, record, path = max(found, key=lambda item: item[0])
    return record, path


def age_days(record: Record) -> float:
    """How old a record is (days)."""
    return (datetime.now(UTC) - datetime.fromisoformat(record.date_utc)).total_seconds() / 86400
