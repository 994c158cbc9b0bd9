"""The soak campaign's bounded subset (bench/soak.py runs it whole): mutated job files through
validate, fault-injected runs, a kill and its resume."""

import pytest

from bench import soak


def test_mutated_job_files_are_answered_by_file_and_key():
    """A seeded sample of the >= 2,500 mutations: never exit 3, every rejection names its file
    and the mutated key, and no NaN, infinity, string or table is accepted where a number is."""
    outcomes, _ = soak.validate_campaign(150, seed=11)
    wrong = [(o.mutation.label, o.code, o.problems, o.err[:200]) for o in outcomes if o.problems]
    assert not wrong
    assert {o.code for o in outcomes} <= {0, 1}


def test_every_file_mutation_is_refused_by_name():
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        proj = soak.project(Path(tmp))
        for kind in soak.FILE_MUTATIONS:
            outcome = soak.validate_one(soak.Mutation("demo.toml", "", kind), proj)
            assert outcome.code == 1 and not outcome.problems, (kind, outcome.err)


def test_fault_runs_end_recorded_and_never_with_a_wrong_verdict():
    """Spikes are rejected and counted (the run completes); a NaN sample fails the run with its
    reason; both leave results.json and a database row."""
    faults = [{"ft_spike_prob": 1e-2, "ft_spike_n": 5.0}, {"ft_nan_prob": 1e-3}]
    rows = soak.fault_campaign(6, 300.0, faults, variants=("in_tolerance",))
    assert all(r["recorded"] for r in rows) and not any(r["wrong"] for r in rows), rows
    spikes = [r for r in rows if "ft_spike_prob" in r["fault"]]
    assert all(r["status"] == "complete" and r["rejected"] > 0 for r in spikes)
    nan = [r for r in rows if "ft_nan_prob" in r["fault"]]
    assert all(r["code"] == 5 and r["status"] == "failed" and "NaN" in r["reason"] for r in nan)


@pytest.mark.parametrize("seed", [5])
def test_a_killed_run_resumes_with_no_row_lost_or_doubled(seed):
    (row,) = soak.kill_campaign(1, updates=12, seed=seed, delays_s=(6.0, 9.0), most_kills=1)
    assert row["status"] == "complete" and row["updates"] == 12, row
    assert row["lost"] == 0 and row["duplicated"] == 0 and row["monotonic"], row
    assert row["db_rows"] == 1 and row["integrity"] == "ok", row
