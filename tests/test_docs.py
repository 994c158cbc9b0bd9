"""The README's job-file reference must name every key the loader accepts."""

from pathlib import Path

import pytest

from metrology import config as jobmod

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()
MODELS = [
    jobmod.Job,
    jobmod.PartSection,
    jobmod.ProbeSection,
    jobmod.CellSection,
    jobmod.FaultSection,
    jobmod.MotionSection,
    jobmod.ExplorationSection,
    jobmod.GpisSection,
    jobmod.FeatureSection,
    jobmod.RegionSection,
    jobmod.SurfaceSection,
    jobmod.ReportSection,
    jobmod.CalibrationSection,
    jobmod.CalibrateSection,
    jobmod.Artefact,
    jobmod.Probe,
    jobmod.ArmSection,
]


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.__name__)
def test_every_key_is_documented(model):
    for name in model.model_fields:
        if name not in (
            "part",
            "probe",
            "cell",
            "motion",
            "exploration",
            "gpis",
            "features",
            "report",
            "calibration",
            "faults",
            "region",
            "region_to",
            "surface",
            "calibrate",
            "arm",
        ):
            assert f"| `{name}` |" in README, f"README job reference lacks {model.__name__}.{name}"
