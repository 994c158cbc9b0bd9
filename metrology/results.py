"""The results record of one run (results.json) as typed dataclasses."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

SCHEMA_VERSION = 10  # v3: features' uncertainty_lower; v4: run_uuid; v5: warnings;
# v6: features' fitted_to, model_bias_mm, edge_points_dropped; v7: traceability (software_commit,
# job_file, job_sha256, drawing, temperature_c, cell, local times), features' n_points, element
# and profile; v8: alignments, features' datum and datums; v9: source_run_uuid, source_run_dir (a
# re-evaluation's source run); v10: identification
STATUSES = ("complete", "incomplete", "safety_stop", "failed")
VERDICTS = ("pass", "fail", "indeterminate", "not_measured")


MINUS = "\u2212"  # one minus sign wherever a value is printed for people (U+2212, as in "−U")


def fmt_value(value, digits: int = 4) -> str:
    """A value as the CLI, the run log and the report print it: floats to `digits` decimals (four:
    0.1 µm in mm) with the minus sign U+2212 (the one "+U / −U" uses), "–" for none."""
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}".replace("-", MINUS)
    return str(value)


UNIT_DIGITS = {"mm": 4, "deg": 3}  # decimals by quantity: 0.1 µm of a length, 0.001° of an angle


def digits_of(unit: str | None) -> int:
    """The decimals a value in this unit is printed with."""
    return UNIT_DIGITS.get(unit or "mm", 4)


def fmt_uncertainty(
    U: float | None,  # noqa: N803
    U_lower: float | None = None,  # noqa: N803
    digits: int = 4,
) -> str:
    """U as printed: one value, or "+U / −U_lower" where the interval reaches further below (a
    bias); a no-break space before the slash, so a narrow cell wraps it into "+U /" over
    "−U_lower" (Unicode's line breaking never breaks before a slash, even after a space)."""
    if U_lower is None or U is None:
        return fmt_value(U, digits)
    return f"+{fmt_value(U, digits)}\u00a0/ −{fmt_value(U_lower, digits)}"


NON_NEGATIVE = (
    "roundness",
    "cylindricity",
    "flatness",
    "sphericity",
    "position",
    "parallelism",
    "perpendicularity",
    "angularity",
    "coaxiality",
    "concentricity",
    "circular_runout",
    "total_runout",
)


def fmt_interval(
    kind: str,
    measured: float | None,
    U: float | None,  # noqa: N803
    U_lower: float | None = None,  # noqa: N803
    digits: int = 4,
) -> str:
    """A feature's U as the CLI and the report show it, to `digits` decimals: a form or a
    position cannot be negative, so the interval's reach below stops at zero ("0.2893 +0.0672 /
    −0.2893", not a reach to −0.0752); results.json keeps the reach as computed (it is what the
    verdict used; a form's zone has no lower limit, so the verdict is the same)."""
    if measured is None or U is None or kind not in NON_NEGATIVE:
        return fmt_uncertainty(U, U_lower, digits)
    below = U if U_lower is None else U_lower
    if below <= measured:
        return fmt_uncertainty(U, U_lower, digits)
    return fmt_uncertainty(U, max(measured, 0.0), digits)


@dataclass(frozen=True)
class FeatureResult:
    """One measured feature; values in `unit` (mm, or deg for cone angles)."""

    name: str
    type: str
    geometry: str
    method: str
    unit: str
    nominal: float | None
    measured: float | None
    deviation: float | None
    tol_plus: float | None
    tol_minus: float | None
    uncertainty: (
        float | None
    )  # expanded uncertainty U (k = 2); with uncertainty_lower, how far the interval reaches above
    verdict: str
    note: str = ""  # why a feature was not measured, or how it was
    uncertainty_lower: float | None = (
        # extreme-value features: the reach below (U + a positive bias, e.g. form's noise floor)
        None
    )
    fitted_to: str | None = None  # "contacts" or "surface": what the feature was fitted to
    model_bias_mm: float | None = None  # the largest real misfit of the contacts to S_recon there
    edge_points_dropped: int | None = None  # region points left out as too near an edge
    n_points: int | None = None  # the points the feature was fitted to
    # the fitted element (mm; unit vectors): centre_mm / axis (IJK) / radius_mm for circles,
    # cylinders and spheres, point_mm / normal for planes, apex_mm / axis / half_angle_deg for cones
    element: dict[str, Any] | None = None
    # roundness and cylindricity: angle_deg, deviation_mm (from the least-squares circle or
    # cylinder), filtered_mm (a filtered roundness), radius_mm, filter_upr: the polar plot's data
    profile: dict[str, Any] | None = None
    datum: str | None = None  # the datum label this feature is the datum feature of
    datums: list[str] | None = None  # the datums its tolerance refers to, primary first
    diameter_zone: bool = False  # its tolerance is the ⌀ of a cylindrical or circular zone


@dataclass
class RunResults:
    """Everything a run concluded; written as results.json and indexed in the results database."""

    run_id: str
    job_name: str
    part_name: str
    part_serial: str
    operator: str
    seed: int
    started_utc: str
    finished_utc: str | None = None
    status: str = "incomplete"
    verdict: str = "not_measured"
    software_version: str = ""
    software_commit: str = ""  # the source's git commit (+"-dirty"), "" where not a checkout
    job_file: str = ""  # the job file as given
    job_sha256: str = ""  # of its bytes: which version of it made the run
    drawing_number: str = ""
    drawing_revision: str = ""
    temperature_c: float | None = None  # the part's, None: not recorded
    cell: str = ""  # the backend: "sim", or the xArm's "xarm ADDRESS (serials, firmware, ...)"
    started_local: str = ""  # the start and end with the machine's UTC offset
    finished_local: str = ""
    run_uuid: str = ""  # unique to the run (run_id, its folder's name, need not be); kept on resume
    source_run_uuid: str = ""  # a re-evaluation's: the run whose points it measured again
    source_run_dir: str = ""
    features: list[FeatureResult] = field(default_factory=list)
    # the part coordinate systems: name, datums, origin_mm, x/y/z_axis, pose_mm_deg, free,
    # residuals_mm; or name, datums and not_measured (why it could not be built)
    alignments: list[dict[str, Any]] = field(default_factory=list)
    metrics: dict[str, float] = field(default_factory=dict)
    # [identify]: the part identified among the library's candidates, its posterior, the runner-up,
    # the pose, every candidate and the posterior's history (empty: not asked)
    identification: dict[str, Any] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)  # what the result should be read with
    calibration: dict[str, Any] = field(
        default_factory=dict
    )  # the records used (probe, ft) or a warning
    message: str = ""
    schema_version: int = SCHEMA_VERSION

    def to_dict(self) -> dict[str, Any]:
        """The record as results.json holds it."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunResults:
        """A record read back from results.json."""
        data = dict(data)
        data["features"] = [FeatureResult(**f) for f in data.get("features", [])]
        return cls(**data)


def part_verdict(features: list[FeatureResult]) -> str:
    """fail if any feature fails, else indeterminate if any is, else pass; not_measured if none."""
    verdicts = [f.verdict for f in features]
    if not verdicts:
        return "not_measured"
    for v in ("fail", "indeterminate", "not_measured"):
        if v in verdicts:
            return v
    return "pass"
