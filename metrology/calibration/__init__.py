"""Calibration: the records, the routines that make them, arm identification, and which records a
run uses."""

from metrology.calibration.identification import ArmIdentification, ArmTouches, identify_arm
from metrology.calibration.in_use import CalibrationInUse, calibration_in_use
from metrology.calibration.records import (
    RECORDS,
    ArmRecord,
    FtRecord,
    ProbeRecord,
    Record,
    age_days,
    arm_model_from_record,
    newest_record,
    write_record,
)
from metrology.calibration.routines import (
    ARM_DIRECTIONS_DEG,
    arm_orientations,
    calibrate_arm,
    calibrate_ft,
    ft_orientations,
    iso10360_5_directions,
    qualify_probe,
)

__all__ = [
    "ARM_DIRECTIONS_DEG",
    "RECORDS",
    "ArmIdentification",
    "ArmRecord",
    "ArmTouches",
    "CalibrationInUse",
    "FtRecord",
    "ProbeRecord",
    "Record",
    "age_days",
    "arm_model_from_record",
    "arm_orientations",
    "calibrate_arm",
    "calibrate_ft",
    "calibration_in_use",
    "ft_orientations",
    "identify_arm",
    "iso10360_5_directions",
    "newest_record",
    "qualify_probe",
    "write_record",
]
