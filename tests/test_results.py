"""results: the results.json record and the part verdict rule."""

import json

from metrology.outputs import RunDirectory
from metrology.results import RunResults, part_verdict
from tests.samples import results


def test_results_round_trip(tmp_path):
    run = RunDirectory.create("demo", out=tmp_path / "run")
    run.write_results(results())
    assert RunResults.from_dict(json.loads(run.file("results.json").read_text())) == results()
    assert json.loads(run.file("results.json").read_text())["schema_version"] == 6


def test_part_verdict_rules():
    assert results().verdict == "fail"
    assert part_verdict([]) == "not_measured"
