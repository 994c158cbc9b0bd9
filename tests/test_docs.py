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
    jobmod.MeasureSection,
    jobmod.ReportSection,
    jobmod.CalibrationSection,
    jobmod.CalibrateSection,
    jobmod.Artefact,
    jobmod.Probe,
    jobmod.ArmSection,
    jobmod.XArmSection,
    jobmod.NetFTSection,
    jobmod.FrictionRegion,
    jobmod.AlignmentSection,
    jobmod.StepSection,
    jobmod.IdentifySection,
    jobmod.TextureSection,
    jobmod.LibraryPart,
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
            "measure",
            "calibrate",
            "arm",
            "xarm",
            "netft",
        ):
            assert f"| `{name}` |" in README, f"README job reference lacks {model.__name__}.{name}"


def test_the_range_column_is_the_schema_s():
    """Issue 25, item 11: every number's physical range is in the README's table, as the schema
    enforces it (a range changed in one place and not the other fails here)."""
    import re

    from metrology.config.messages import field_range

    headings = {
        "**top level**": jobmod.Job,
        "**`[part]`**": jobmod.PartSection,
        "**`[cell]`**": jobmod.CellSection,
        "**`[cell.arm]`**": jobmod.ArmSection,
        "**`[cell.xarm]`**": jobmod.XArmSection,
        "**`[cell.netft]`**": jobmod.NetFTSection,
        "**`[cell.faults]`**": jobmod.FaultSection,
        "**`[[cell.friction_regions]]`**": jobmod.FrictionRegion,
        "**`[cell.texture]`**": jobmod.TextureSection,
        "**`[motion]`**": jobmod.MotionSection,
        "**`[exploration]`**": jobmod.ExplorationSection,
        "**`[gpis]`**": jobmod.GpisSection,
        "**`[surface]`**": jobmod.SurfaceSection,
        "**`[measure]`**": jobmod.MeasureSection,
        "**`[[features]]`**": jobmod.FeatureSection,
        "**`[[alignments]]`**": jobmod.AlignmentSection,
        "**`[[steps]]`**": jobmod.StepSection,
        "**`[features.region]": jobmod.RegionSection,
        "**`[calibration]`**": jobmod.CalibrationSection,
        "**`[calibrate]`**": jobmod.CalibrateSection,
        "**`[identify]`**": jobmod.IdentifySection,
        "**identification library index": jobmod.LibraryPart,
        "**reference-sphere artefact file": jobmod.Artefact,
        "**probe file": jobmod.Probe,
    }
    model, checked = None, 0
    for line in README.split("\n"):
        model = next((m for h, m in headings.items() if line.startswith(h)), model)
        if line.startswith("## The run directory"):
            break
        row = re.match(r"^\| `([a-z_0-9]+)` \| [^|]* \| ([^|]*) \|", line)
        if model is not None and row and row.group(1) in model.model_fields:
            key, documented = row.groups()
            if (model, key) == (jobmod.PartSection, "params"):
                continue  # the generators' own ranges: parts.SIZE_RANGE_MM, ANGLE_RANGE_DEG
            assert documented.strip() == field_range(model, key), f"{model.__name__}.{key}"
            checked += 1
    assert checked > 100
