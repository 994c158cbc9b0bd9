"""Regression of issue 24's coverage figure on three runs of bench/generalise.py kept as checkpoints
(tests/data/generalise: the runs' own job files with the project's probe and calibration): every
interval measured by today's code holds the characteristic's true value (its value on the reference
mesh, computed by the bench's `truth_of`), and no verdict contradicts the truth's. The cases are the
issue's Ø46 bore 1 mm below a step, a counterbore's Ø80 just below its rim (compensation along the
fitted feature), and a perfect pocket wall that the reconstruction's rounded corners once failed."""

from pathlib import Path

import pytest

from metrology.run import PAPER, measure_run

DATA = Path(__file__).parent / "data" / "generalise"
TRUTHS = {
    "stepped-s1": {
        "lower bore Ø, 1 below the step": 45.9988,
        "lower bore roundness": 0.0009,
        "lower bore position": 0.1000,  # 2 × the distance: the ⌀ zone
    },
    "counterbore-s3": {
        "counterbore Ø": 79.9980,
        "through bore Ø": 39.9990,
        "step face flatness": 0.0001,
    },
    "pocket_r15-s2": {
        "long wall flatness": 0.0000,
        "short wall flatness": 0.0000,
        "floor flatness": 0.0000,
    },
}


def _truth_verdict(truth: float, r) -> str:
    low = r.nominal - r.tol_minus if r.tol_minus is not None else float("-inf")
    return "pass" if low <= truth <= r.nominal + r.tol_plus else "fail"


@pytest.mark.parametrize("run", sorted(TRUTHS))
def test_every_interval_holds_the_truth_and_no_verdict_contradicts_it(run):
    results = {r.name: r for r in measure_run(DATA / run)}
    assert set(results) == set(TRUTHS[run])
    for name, truth in TRUTHS[run].items():
        r = results[name]
        assert r.measured is not None, f"{name}: {r.note}"
        below = r.uncertainty_lower if r.uncertainty_lower is not None else r.uncertainty
        assert r.measured - below - 1e-4 <= truth <= r.measured + r.uncertainty + 1e-4, (
            f"{name}: {r.measured:.4f} +{r.uncertainty:.4f} / −{below:.4f} misses {truth}"
        )
        if r.verdict in ("pass", "fail"):
            assert r.verdict == _truth_verdict(truth, r), name
        assert r.fitted_to.startswith("contacts") or r.fitted_to.startswith("surface"), name
    if run == "counterbore-s3":  # the rim above: contacts compensated into the open, counted
        assert "left out where the tip had been" in results["counterbore Ø"].note


def test_the_papers_way_on_the_same_run_is_the_issues_confident_miss():
    (bore, *_) = measure_run(DATA / "stepped-s1", PAPER)
    truth = TRUTHS["stepped-s1"]["lower bore Ø, 1 below the step"]
    assert abs(bore.measured - truth) > bore.uncertainty  # its interval misses: what issue 24 found
