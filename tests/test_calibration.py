"""Calibration routines on the simulated cell, their records, and which records a run uses."""

import json
import tomllib

import numpy as np
import pytest

from metrology.calibration import (
    calibrate_ft,
    iso10360_5_directions,
    newest_record,
    qualify_probe,
    write_record,
)
from metrology.cli import main
from metrology.config import load_job
from tests.jobs import interrupt_at, short_job, write_job


def test_iso_10360_5_pattern():
    d = iso10360_5_directions()
    assert d.shape == (25, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    polar = np.round(np.degrees(np.arccos(d[:, 2])), 6)
    assert sorted(set(polar)) == [0.0, 22.5, 45.0, 67.5, 90.0]
    assert [int(np.sum(polar == a)) for a in (0.0, 22.5, 45.0, 67.5, 90.0)] == [1, 4, 8, 4, 8]


@pytest.fixture(scope="module")
def qualified(tmp_path_factory):
    """One qualification with a still arm (only F/T noise) and a 0.3 mm TCP offset, shared by the
    tests."""
    import shutil

    from tests.conftest import ROOT

    root = tmp_path_factory.mktemp("qualify")
    for name in ("jobs", "probes", "calibration"):
        shutil.copytree(ROOT / name, root / name)
    path = write_job(
        root,
        "calibrate-probe.toml",
        calibrate={"dwell_s": 1.0},
        cell={"repeatability_mm": 0.0, "tcp_offset_mm": [0.3, 0.0, 0.0]},
    )
    return qualify_probe(load_job(path))


def test_probe_qualification_finds_the_tip_radius(qualified):
    assert qualified.effective_radius_mm == pytest.approx(
        10.0, abs=0.002
    )  # facets: 0.2 µm; F/T noise: ~1 µm
    assert qualified.p_form_mm < 0.01 and len(qualified.points_mm) == 25


def test_a_tcp_offset_shows_in_the_centre_not_the_radius(qualified):
    # the arm believes the tip is 0.3 mm (tool x = world x looking down) from where it is
    assert qualified.tip_centre_offset_mm[0] == pytest.approx(-0.3, abs=0.005)
    assert (
        abs(qualified.tip_centre_offset_mm[1]) < 0.005
        and abs(qualified.tip_centre_offset_mm[2]) < 0.005
    )


def test_ft_calibration_meets_its_acceptance(project):
    job = load_job(project / "jobs" / "calibrate-ft.toml")
    rec = calibrate_ft(job)
    np.testing.assert_allclose(rec.force_bias_n, job.cell.force_bias_n, atol=0.01)
    np.testing.assert_allclose(rec.torque_bias_nmm, job.cell.torque_bias_nmm, atol=0.5)
    assert rec.mass_kg == pytest.approx(job.probe_spec.mass_kg, rel=0.01)
    assert np.linalg.norm(np.subtract(rec.com_mm, job.probe_spec.com_mm)) < 1.0


def test_records_are_never_overwritten_and_the_newest_wins(project, qualified):
    rec = qualified
    directory = project / "calibration"
    first = write_record(directory, rec)
    later = rec.model_copy(
        update={"date_utc": "2099-01-01T00:00:00+00:00", "effective_radius_mm": 9.9}
    )
    second = write_record(directory, later)
    assert first != second and first.is_file() and second.is_file()
    found, path = newest_record(directory, "probe", "ruby-r10")
    assert path == second and found.effective_radius_mm == 9.9


def test_runs_use_the_newest_records(project, qualified, tmp_path):
    from metrology.run import run_job

    directory = project / "calibration"
    write_record(directory, qualified)
    write_record(directory, calibrate_ft(load_job(project / "jobs" / "calibrate-ft.toml")))
    outcome = run_job(short_job(project, max_updates=4), out=tmp_path / "run", progress=False)
    cal = outcome.results.calibration
    assert cal["probe"]["effective_radius_mm"] == pytest.approx(10.0, abs=0.002) and "ft" in cal
    log = (tmp_path / "run" / "run.log").read_text()
    assert "probe qualification record" in log and "F/T calibration record" in log
    html = (tmp_path / "run" / "report.html").read_text()
    assert "r_eff" in html and f"tip r {cal['tip_radius_applied_mm']:.4f} mm applied ± " in html


def test_a_required_record_that_is_missing_refuses_the_run(project, capsys):
    path = write_job(project, calibration={"require": True})
    run = project / "run"
    assert main(["run", str(path), "--quiet", "--out", str(run), "--db", str(project / "db")]) == 1
    assert "no probe qualification record for 'ruby-r10'" in capsys.readouterr().err
    results = json.loads((run / "results.json").read_text())  # refused, but recorded
    assert results["status"] == "failed" and "metrology calibrate probe" in results["message"]


def test_an_old_record_is_warned_about(project, qualified, tmp_path):
    from metrology.run import run_job

    old = qualified.model_copy(update={"date_utc": "2020-01-01T00:00:00+00:00"})
    write_record(project / "calibration", old)
    outcome = run_job(short_job(project, max_updates=3), out=tmp_path / "run", progress=False)
    assert "days old" in outcome.results.calibration["warning"]


def test_calibration_jobs_report_bad_input_in_one_line(project, capsys):
    path = write_job(
        project,
        "calibrate-probe.toml",
        calibrate={"dwell_s": -1.0, "artefact": "../calibration/no-such-sphere.toml"},
    )
    assert main(["calibrate", "probe", str(path)]) == 1
    err = capsys.readouterr().err.splitlines()
    assert f"{path}: calibrate.dwell_s: must be >= 0.01 (got -1.0)" in err
    assert any(line.startswith(f"{path}: calibrate.artefact: file not found") for line in err)


def test_calibrate_cli_writes_a_record(project, capsys):
    assert main(["calibrate", "ft", str(project / "jobs" / "calibrate-ft.toml")]) == 0
    out = capsys.readouterr().out
    assert "mass 119." in out or "mass 120." in out
    records = list((project / "calibration").glob("ft-ruby-r10-*.toml"))
    assert len(records) == 1


def test_arm_calibration_needs_a_jointed_arm(project, capsys):
    path = project / "jobs" / "calibrate-probe.toml"
    assert main(["calibrate", "arm", str(path)]) == 1
    assert (
        f'{path}: cell.arm.model: arm calibration needs a kinematic arm model (expected "xarm6", '
        'got "none")' in capsys.readouterr().err
    )


def test_calibrate_arm_cli_end_to_end_and_runs_use_the_record(
    project, capsys, monkeypatch, tmp_path
):
    """A short calibration (fewer directions and placements, a still arm) through the CLI; a run
    on the jointed arm then commands it through the recorded model."""
    import metrology.calibration as calibration
    from metrology.run import run_job

    monkeypatch.setattr(
        calibration,
        "ARM_DIRECTIONS_DEG",
        (
            (0.0, 0.0),
            (45.0, 0.0),
            (45.0, 120.0),
            (45.0, 240.0),
            (80.0, 60.0),
            (80.0, 180.0),
            (80.0, 300.0),
        ),
    )
    placements = [[-60.0, -60.0, 50.0], [60.0, -60.0, 90.0], [60.0, 60.0, 50.0]]
    path = write_job(
        project,
        "calibrate-arm.toml",
        calibrate={"arm_dwell_s": 0.2, "sphere_positions_mm": placements},
        cell={"repeatability_mm": 0.0},
        motion={"approach_speed_mm_s": 20.0},
    )
    assert main(["calibrate", "arm", str(path)]) == 0
    out = capsys.readouterr().out
    assert "touches on 3 placements" in out and "unobservable: alpha1, a1, d1, theta1" in out
    record, _ = newest_record(project / "calibration", "arm", "ruby-r10")
    assert record.volumetric_after_mm[0] < 0.1 * record.volumetric_before_mm[0]
    assert record.verify_after_rms_mm < 0.2 * record.verify_before_rms_mm
    arm = tomllib.loads(path.read_text())["cell"]["arm"]  # the same arm runs the demo
    job = short_job(project, max_updates=2, tables={"cell": {"arm": arm}})
    outcome = run_job(job, out=tmp_path / "run", progress=False)
    assert "arm" in outcome.results.calibration


def test_a_stopped_run_s_report_says_only_what_is_true(project, qualified, tmp_path, monkeypatch):
    """Issue 23, items 4-5: the report of a run stopped by Ctrl-C names the probe record it used
    and the radius it applied, draws the trace it has, and counts no feature it never measured."""
    from metrology.control import Explorer
    from metrology.run import run_job

    write_record(project / "calibration", qualified)
    interrupt_at(monkeypatch, Explorer, "iteration", 4)
    with pytest.raises(KeyboardInterrupt):
        run_job(short_job(project), out=tmp_path / "run", progress=False)
    run = tmp_path / "run"
    results = json.loads((run / "results.json").read_text())
    assert results["status"] == "incomplete"
    applied = results["calibration"]["tip_radius_applied_mm"]
    assert applied == qualified.effective_radius_mm
    assert main(["report", str(run), "--html-only"]) == 0
    html = (run / "report.html").read_text()
    assert "no probe qualification record" not in html and "r_eff" in html
    assert f"tip r {applied:.4f} mm applied ± " in html  # the applied radius, not the nominal
    assert "No trace was recorded" not in html and 'alt="trajectory"' in html
    assert "The job lists no features" not in html and "before its 2 feature(s)" in html
    assert "0 not measured" not in html and "no feature measured of the job's 2" in html


def test_a_qualification_is_judged_against_its_mpes_and_a_failed_one_is_not_applied(
    project, qualified, tmp_path
):
    """Issue 23: P_Form and |P_Size| against the probe file's MPEs, pass/fail in the record and
    its report; a record that failed is kept, but a run warns and uses the nominal radius."""
    import logging

    from metrology.calibration import calibration_in_use
    from metrology.outputs import write_qualification_report

    assert qualified.accepted is True and qualified.mpe_p_form_mm == 0.05
    assert [line.endswith(": pass") for line in qualified.acceptance()] == [True, True]
    bad = qualified.model_copy(update={"mpe_p_form_mm": qualified.p_form_mm / 2, "accepted": False})
    write_record(project / "calibration", bad)
    use = calibration_in_use(short_job(project), logging.getLogger("test"))
    assert use.tip_radius_mm == 10.0 and "probe" not in use.summary
    assert "failed its acceptance test (P_Form.Sph.1x25" in use.summary["warning"]
    (html,) = write_qualification_report(
        bad, tmp_path / "q.toml", "job.toml", True, "abc", ("html",)
    )
    text = html.read_text()
    assert "✗ FAIL" in text and "SIMULATED" in text and ": FAIL" in text
    assert 'alt="radial residuals"' in text


def test_calibrate_probe_prints_its_acceptance_and_writes_a_qualification_report(project, capsys):
    path = write_job(
        project,
        "calibrate-probe.toml",
        calibrate={"dwell_s": 1.0, "mpe_p_form_mm": 0.0001},  # the job's MPE over the probe file's
        cell={"repeatability_mm": 0.0},
    )
    assert main(["calibrate", "probe", str(path)]) == 1  # failed its acceptance: exit 1
    captured = capsys.readouterr()
    assert "acceptance (ISO 10360-5): P_Form.Sph.1x25" in captured.out
    assert (
        "against MPE 0.1 µm: FAIL" in captured.out and "against MPE 20.0 µm: pass" in captured.out
    )
    assert "failed its acceptance test; the record is kept" in captured.err
    (record,) = (project / "calibration").glob("probe-ruby-r10-*.toml")
    assert record.with_suffix(".html").is_file() and record.with_suffix(".pdf").is_file()
    assert "accepted = false" in record.read_text()
