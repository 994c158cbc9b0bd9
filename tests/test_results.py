"""results: the results.json record and the part verdict rule."""

import json

from metrology.outputs import RunDirectory
from metrology.results import FeatureResult, RunResults, part_verdict


def _results(run_id="demo/1", verdict="fail"):
    features = [
        FeatureResult(
            "bore", "diameter", "cylinder", "lsq", "mm", 60.0, 60.05, 0.05, 0.2, 0.2, 0.03, "pass"
        ),
        FeatureResult(
            "round",
            "roundness",
            "circle",
            "lsq",
            "mm",
            0.0,
            0.2,
            0.2,
            0.1,
            None,
            0.02,
            "fail",
            "900 points; noise floor 0.0300 mm",
            0.05,
        ),
    ]
    return RunResults(
        run_id=run_id,
        job_name="demo",
        part_name="OBJ.1",
        part_serial="SN-1",
        operator="me",
        seed=7,
        started_utc="2026-12-13T20:00:00+00:00",
        status="complete",
        verdict=part_verdict(features),
        features=features,
        metrics={"cd_mm2": 1.5},
    )


def test_results_round_trip(tmp_path):
    run = RunDirectory.create("demo", out=tmp_path / "run")
    run.write_results(_results())
    assert RunResults.from_dict(json.loads(run.file("results.json").read_text())) == _results()
    assert json.loads(run.file("results.json").read_text())["schema_version"] == 3


def test_part_verdict_rules():
    assert _results().verdict == "fail"
    assert part_verdict([]) == "not_measured"
