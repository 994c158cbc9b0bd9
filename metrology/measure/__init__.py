"""Measurement: tip compensation, fits, features with uncertainty and verdicts, reconstruction
metrics, and the part's nominal."""

from metrology.measure.compensation import (
    compensate,
    compensate_mesh,
    remove_outliers,
    tip_intrusion,
)
from metrology.measure.contacts import ContactErrors, Misfit, ResidualField
from metrology.measure.features import (
    COVERAGE_K,
    IndependentErrors,
    Measurement,
    PointSet,
    SurfaceErrors,
    along_the_fit,
    decide,
    feature_result,
    measure,
    select,
)
from metrology.measure.fit import (
    CircleFit,
    ConeFit,
    CylinderFit,
    PlaneFit,
    SphereFit,
    fit_circle,
    fit_cone,
    fit_cylinder,
    fit_plane,
    fit_sphere,
)
from metrology.measure.metrics import (
    ReconstructionMetrics,
    chamfer_mm2,
    reconstruction_metrics,
    reference_samples,
    rmsd_mm,
    section_diameter_mm,
)
from metrology.measure.reference import (
    checked_reference,
    job_warnings,
    nominal_section,
    reference_mesh,
)

__all__ = [
    "COVERAGE_K",
    "CircleFit",
    "ContactErrors",
    "ConeFit",
    "CylinderFit",
    "IndependentErrors",
    "Measurement",
    "Misfit",
    "PointSet",
    "along_the_fit",
    "PlaneFit",
    "ReconstructionMetrics",
    "ResidualField",
    "SphereFit",
    "SurfaceErrors",
    "chamfer_mm2",
    "checked_reference",
    "compensate",
    "compensate_mesh",
    "tip_intrusion",
    "decide",
    "feature_result",
    "fit_circle",
    "fit_cone",
    "fit_cylinder",
    "fit_plane",
    "fit_sphere",
    "job_warnings",
    "measure",
    "nominal_section",
    "reconstruction_metrics",
    "reference_mesh",
    "reference_samples",
    "remove_outliers",
    "rmsd_mm",
    "section_diameter_mm",
    "select",
]
