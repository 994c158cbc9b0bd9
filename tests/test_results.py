"""results: the results.json record and the part verdict rule."""

import json

from metrology.outputs import RunDirectory
from metrology.results import RunResults, fmt_interval, part_verdict
from tests.samples import results


def test_results_round_trip(tmp_path):
    run = RunDirectory.create("demo", out=tmp_path / "run")
    run.write_results(results())
    assert RunResults.from_dict(json.loads(run.file("results.json").read_text())) == results()
    assert json.loads(run.file("results.json").read_text())["schema_version"] == 10


def test_part_verdict_rules():
    assert results().verdict == "fail"
    assert part_verdict([]) == "not_measured"


def test_a_form_or_position_interval_is_shown_stopping_at_zero():
    assert fmt_interval("roundness", 0.2893, 0.0672, 0.3645) == "+0.0672\u00a0/ −0.2893"
    assert fmt_interval("roundness", 0.4, 0.0672, 0.3645) == "+0.0672\u00a0/ −0.3645"
    assert fmt_interval("position", 0.0469, 0.0537) == "+0.0537\u00a0/ −0.0469"
    assert fmt_interval("position", 0.2, 0.0537) == "0.0537"
    assert fmt_interval("diameter", 0.01, 0.05) == "0.0500"  # a size may lie on either side
    assert fmt_interval("flatness", None, None) == "–"


def test_values_print_with_decimals_by_quantity_and_one_minus_sign():
    """Issue 23: lengths to 4 decimals (0.1 µm), angles to 3 (0.001°), and U+2212 for minus, the
    sign "+U / −U" uses, everywhere a value is printed for people."""
    from metrology.results import digits_of, fmt_value

    assert fmt_value(-0.0026) == "\u22120.0026" and "-" not in fmt_value(-1.5)
    assert fmt_value(90.05441, digits_of("deg")) == "90.054"
    assert fmt_interval("cone_angle", 90.0544, 0.10412, None, digits_of("deg")) == "0.104"
    assert fmt_value(59.99737, digits_of("mm")) == "59.9974"
