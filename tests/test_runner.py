"""run.runner: a job end to end, resume, and every way a run can stop."""

import io
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import trimesh

from metrology.cli import main
from metrology.config import load_job
from metrology.control import POLICY_CODES, Explorer
from metrology.outputs import ResultsDatabase
from metrology.run import run_job
from tests.jobs import SHORT, interrupt_at, short_job, write_job


def policies(run_dir):
    trace = pq.read_table(run_dir / "trace.parquet").to_pydict()
    names = {v: k for k, v in POLICY_CODES.items()}
    return {names[c] for c in set(trace["policy"])}, trace


# An 8-update exploration covers a patch of the bore: fitted to it as it is (the surface, no edge
# rule) its features have values, where the default rules rightly say `not_measured`.
AS_IS = {"measure": {"points": "surface", "edge_margin_mm": 0.0}}


def test_bore_exploration_uses_every_policy(project, tmp_path):
    outcome = run_job(
        short_job(project, tables=AS_IS),
        out=tmp_path / "run",
        db=tmp_path / "db.sqlite",
        progress=False,
    )
    seen, trace = policies(tmp_path / "run")
    assert {"approach", "slide", "global"} <= seen
    assert any(trace["contact"])
    r = outcome.results
    assert r.status == "complete" and r.stats["updates"] == 8 and r.metrics["chamfer_mm2"] > 0
    sensing = r.stats["contact_sensing"]  # the demo cell's friction is 0.3
    assert sensing["located"] > 0.9 * sensing["contacts"] > 0
    assert sensing["friction"]["median"] == pytest.approx(0.3, abs=0.03)
    assert not any("F/T sensor's force and torque" in w for w in r.warnings)
    for name in (
        "job.toml",
        "run.log",
        "results.json",
        "surface.ply",
        "surface_mesh.ply",
        "recording.rrd",
        "trace.parquet",
    ):
        assert (tmp_path / "run" / name).is_file(), name
    with ResultsDatabase(tmp_path / "db.sqlite") as db:
        assert db.query("SELECT status FROM runs") == [("complete",)]
    mesh = trimesh.load(
        tmp_path / "run" / "surface_mesh.ply", process=False
    )  # the Ø60 bore, tip-compensated
    radial = np.linalg.norm(mesh.triangles_center[:, :2], axis=1)
    points = trimesh.load(
        tmp_path / "run" / "surface.ply"
    ).vertices  # the measured surface: as close after 8 updates
    assert len(mesh.faces) > 500
    assert np.median(np.abs(radial - 30.0)) < 1.2 * np.median(
        np.abs(np.linalg.norm(points[:, :2], axis=1) - 30.0)
    )
    toward_axis = (
        -np.einsum("ij,ij->i", mesh.face_normals[:, :2], mesh.triangles_center[:, :2]) / radial
    )
    assert np.mean(toward_axis > 0.5) > 0.95  # wound away from the material
    assert r.metrics["mesh_area_mm2"] == pytest.approx(mesh.area)
    # 8 updates explore a patch: round its rim the kernel puts a little surface where the tip had
    # been; dropped, and a warning once over 1 %
    dropped, extracted = (
        r.metrics[k] for k in ("surface_points_in_free_space", "surface_points_extracted")
    )
    assert (
        dropped < 0.05 * extracted
        and 0 <= r.metrics["contacts_in_free_space"] < 0.1 * r.stats["contacts"]
    )
    warned = any("where the tip had been" in w for w in r.warnings)
    assert warned == (dropped > 0.01 * extracted)
    # the features' errors: the sim's arm noise is correlated along the strokes, so they are
    # inflated
    assert (
        r.metrics["contact_error_autocorrelation"] > 0.2
        and r.metrics["uncertainty_inflation"] > 1.2
    )
    roundness = next(f for f in r.features if f.type == "roundness")
    assert roundness.uncertainty_lower > roundness.uncertainty and "noise floor" in roundness.note


def test_single_gpis_baseline_runs(project, tmp_path):
    job = short_job(project)
    job = job.model_copy(update={"gpis": job.gpis.model_copy(update={"model": "single"})})
    job = job.bound(job.source, load_job(project / "jobs" / "demo.toml").probe_spec)
    outcome = run_job(job, out=tmp_path / "run", progress=False)
    assert outcome.results.status == "complete"


def test_a_killed_run_resumes_with_every_contact_kept(project, tmp_path, monkeypatch):
    job = short_job(project)
    real = interrupt_at(monkeypatch, Explorer, "iteration", 4)
    with pytest.raises(KeyboardInterrupt):
        run_job(job, out=tmp_path / "run", progress=False)
    run = tmp_path / "run"
    killed = pq.read_table(run / "trace").to_pydict()  # the parts written before the kill
    killed_contacts = {
        round(t, 6) for t, c in zip(killed["t_s"], killed["contact"], strict=True) if c
    }
    first = json.loads((run / "results.json").read_text())
    assert first["status"] == "incomplete" and len(first["run_uuid"]) == 32
    assert int(np.load(run / "checkpoint.npz")["updates"]) == 3

    # Make the recorded force point into the wall: backing off "along" it starts in contact, so
    # resume must find a free start farther away (or straight up).
    state = dict(np.load(run / "checkpoint.npz"))
    state["last_normal"] = -state["last_normal"]
    np.savez(run / "checkpoint.npz", **state)
    monkeypatch.setattr(Explorer, "iteration", real)
    outcome = run_job(job, resume=run, progress=False, db=tmp_path / "db.sqlite")
    assert outcome.results.status == "complete" and outcome.results.stats["updates"] == 8
    assert outcome.results.run_uuid == first["run_uuid"]  # the same run, resumed
    final = pq.read_table(run / "trace.parquet").to_pydict()
    final_contacts = {round(t, 6) for t, c in zip(final["t_s"], final["contact"], strict=True) if c}
    assert killed_contacts <= final_contacts
    assert np.all(np.diff(final["t_s"]) > 0)  # the resumed arm clock continues


def test_a_safety_stop_exits_4_with_the_data_saved(project, tmp_path, capsys):
    path = write_job(project, exploration=SHORT, motion={"force_limit_n": 1.05})
    assert (
        main(
            [
                "run",
                str(path),
                "--out",
                str(tmp_path / "run"),
                "--db",
                str(tmp_path / "db.sqlite"),
                "--quiet",
            ]
        )
        == 4
    )
    assert "exceeded the limit" in capsys.readouterr().err
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    assert results["status"] == "safety_stop"
    assert (tmp_path / "run" / "trace.parquet").is_file()


def test_a_cell_fault_mid_run_exits_5_and_the_run_is_recorded_as_failed(project, tmp_path, capsys):
    """A stalled arm (a CellError) ends the run the way a safety stop does: results.json, the
    database row and a report that regenerates; exit 5, CellError's own code."""
    path = write_job(project, exploration=SHORT, cell={"faults": {"stall_after_s": 8.0}})
    run, db = tmp_path / "run", tmp_path / "db.sqlite"
    argv = ["run", str(path), "--out", str(run), "--db", str(db), "--quiet"]
    assert main(argv) == 5
    err = capsys.readouterr().err
    assert "stopped following" in err and f"--resume {run}" in err
    results = json.loads((run / "results.json").read_text())
    assert results["status"] == "failed" and "stopped following" in results["message"]
    # the trace reaches the fault (issue 25, item 3: it ended with the last whole update)
    stalled_at = float(results["message"].rsplit("at t = ", 1)[1].split(" s")[0])
    t = pq.read_table(run / "trace.parquet").column("t_s").to_numpy()
    assert t.max() > stalled_at - 0.02 and np.all(np.diff(t) > 0)
    with ResultsDatabase(db) as database:
        assert database.query("SELECT status FROM runs") == [("failed",)]
    assert main(["report", str(run), "--html-only"]) == 0
    html = (run / "report.html").read_text()
    assert "The run stopped before its result (failed): arm stopped following" in html
    assert "before its 2 feature(s) were measured" in html


def test_a_silent_sensor_mid_run_is_a_safety_stop_with_the_data_kept(project, tmp_path, capsys):
    """Issue 17: an F/T stream that goes silent stops the arm within [motion] ft_stale_s (exit
    4, a safety stop), the trace up to it and the checkpoint kept for a resume."""
    path = write_job(project, exploration=SHORT, cell={"faults": {"ft_silent_after_s": 6.0}})
    run = tmp_path / "run"
    argv = ["run", str(path), "--out", str(run), "--db", str(tmp_path / "db"), "--quiet"]
    assert main(argv) == 4
    assert "no fresh F/T sample for 5" in capsys.readouterr().err
    results = json.loads((run / "results.json").read_text())
    assert results["status"] == "safety_stop" and "ft_stale_s = 0.05 s" in results["message"]
    t = pq.read_table(run / "trace.parquet").column("t_s").to_numpy()
    assert 5.9 < t.max() <= 6.06


def test_sigterm_ends_a_run_as_ctrl_c_does(project, tmp_path):
    """Issue 25, item 12: SIGTERM was not handled (no results.json, no message). Now it is
    Ctrl-C: the checkpoint kept, results.json `incomplete` with the resume command, exit 130."""
    import signal
    import subprocess
    import sys
    import time

    path = write_job(project, exploration={**SHORT, "max_updates": 60})
    run = tmp_path / "run"
    argv = [sys.executable, "-m", "metrology", "run", str(path), "--out", str(run), "--quiet"]
    proc = subprocess.Popen(argv, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (run / "checkpoint.npz").is_file() and time.monotonic() < deadline:
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted: interrupted after" in err and f"--resume {run}" in err
    results = json.loads((run / "results.json").read_text())
    assert results["status"] == "incomplete" and f"--resume {run}" in results["message"]


def test_a_kill_between_a_trace_part_and_its_checkpoint_does_not_duplicate_rows(
    project, tmp_path, monkeypatch
):
    """Issue 25, item 9: killed after an update's trace part was written but before its
    checkpoint, a resume redid the update and kept both parts (the same arm time twice)."""
    from metrology.run.runner import Run

    job = short_job(project)
    real = interrupt_at(monkeypatch, Run, "_checkpoint", 4)
    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        run_job(job, out=run, progress=False)
    assert int(np.load(run / "checkpoint.npz")["updates"]) == 3
    assert any(p.name.startswith("part-00003-") for p in (run / "trace").iterdir())
    monkeypatch.setattr(Run, "_checkpoint", real)
    outcome = run_job(job, resume=run, progress=False)
    assert outcome.results.status == "complete"
    assert "dropped 1 trace part(s) the checkpoint does not cover" in (run / "run.log").read_text()
    trace = pq.read_table(run / "trace.parquet").to_pydict()
    assert sorted(set(trace["update"])) == list(range(8))
    assert np.all(np.diff(trace["t_s"]) > 0)


def test_a_failing_metrics_stage_keeps_the_features(project, tmp_path, monkeypatch, capsys):
    """Issue 25, item 5: the reference metrics failing after the whole exploration (an inverted
    mesh: "only 0 reachable reference points") lost the features and results.json. The metrics
    are optional: the features are measured and the run says what was not produced."""
    import metrology.run.runner as runner

    def fails(*args, **kwargs):
        raise ValueError("only 0 reachable reference points")

    monkeypatch.setattr(runner, "surface_metrics", fails)
    path = write_job(project, exploration=SHORT, **AS_IS)
    run = tmp_path / "run"
    assert main(["run", str(path), "--out", str(run), "--quiet", "--db", str(tmp_path / "db")]) == 0
    assert "not produced: reconstruction metrics (ValueError: only 0 reachable" in (
        capsys.readouterr().err
    )
    results = json.loads((run / "results.json").read_text())
    assert results["status"] == "complete" and len(results["features"]) == 2
    assert any(f["measured"] is not None for f in results["features"])
    assert "chamfer_mm2" not in results["metrics"]
    assert (
        "No reconstruction metrics (ValueError: only 0 reachable"
        in (run / "report.html").read_text()
    )


def test_a_resume_continues_only_the_job_that_made_the_run(project, tmp_path, monkeypatch):
    """Issue 25, item 6: an OBJ.1 checkpoint continued as OBJ.3 gave OBJ.3's verdict on OBJ.1's
    contacts. A resume may extend the update budget; any other change is refused by name."""
    from metrology.errors import MetrologyError

    job = short_job(project, max_updates=3)
    real = interrupt_at(monkeypatch, Explorer, "iteration", 2)
    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        run_job(job, out=run, progress=False)
    monkeypatch.setattr(Explorer, "iteration", real)
    other = short_job(project, "obj3-irregular-pocket.toml", max_updates=3)
    with pytest.raises(MetrologyError, match=r"not the job of .*differs in .*part\.generator"):
        run_job(other, resume=run, progress=False)
    longer = short_job(project, max_updates=4)  # the same job, a larger budget: allowed
    assert run_job(longer, resume=run, progress=False).results.stats["updates"] == 4


class Killed(BaseException):
    """A SIGKILL at a chosen moment: nothing after it runs, no handler sees it."""


@pytest.mark.parametrize("window", ["report", "database"])
def test_a_run_killed_while_finishing_is_not_complete_and_resume_finishes_it(
    project, tmp_path, monkeypatch, window
):
    """Issue 25, item 10: killed while the report was written, results.json said `complete`
    with no database row and no PDF. `complete` is now written last; a resume of a run whose
    exploration is done finishes it without opening the cell again."""
    import metrology.run.runner as runner

    job = short_job(project, max_updates=3)
    run, db = tmp_path / "run", tmp_path / "db.sqlite"

    def killed(*args, **kwargs):
        raise Killed

    target = (runner, "write_reports") if window == "report" else (ResultsDatabase, "add_run")
    real = getattr(*target)
    monkeypatch.setattr(*target, killed)
    with pytest.raises(Killed):
        run_job(job, out=run, db=db, progress=False)
    left = json.loads((run / "results.json").read_text())
    assert left["status"] == "incomplete" and f"--resume {run}" in left["message"]
    with ResultsDatabase(db) as database:
        assert database.query("SELECT count(*) FROM runs") == [(0,)]

    monkeypatch.setattr(*target, real)
    monkeypatch.setattr(runner, "open_controlled_cell", killed)  # the exploration is done: no cell
    outcome = run_job(job, resume=run, db=db, progress=False)
    assert outcome.results.status == "complete" and outcome.results.stats["updates"] == 3
    assert (run / "report.pdf").is_file() and not (run / "trace").exists()
    assert json.loads((run / "results.json").read_text())["status"] == "complete"
    with ResultsDatabase(db) as database:
        assert database.query("SELECT status FROM runs") == [("complete",)]
    from metrology.errors import MetrologyError

    with pytest.raises(MetrologyError, match="the run is complete .*metrology report"):
        run_job(job, resume=run, db=db, progress=False)


def test_a_damaged_checkpoint_is_refused_by_name_and_the_run_kept(project, tmp_path, capsys):
    """Issue 25, item 14: --resume from a truncated checkpoint exited 3 (BadZipFile), one with
    a key missing likewise; now exit 1 naming the file, results.json untouched."""
    path = write_job(project, exploration={**SHORT, "max_updates": 2})
    run = tmp_path / "run"
    argv = ["run", str(path), "--out", str(run), "--quiet", "--db", str(tmp_path / "db")]
    assert main(argv) == 0
    results = (run / "results.json").read_text()
    data = (run / "checkpoint.npz").read_bytes()
    resume = ["run", str(path), "--resume", str(run), "--quiet", "--db", str(tmp_path / "db")]
    (run / "checkpoint.npz").write_bytes(data[: len(data) // 2])
    assert main(resume) == 1
    err = capsys.readouterr().err
    assert f"{run / 'checkpoint.npz'}: damaged checkpoint" in err and "Traceback" not in err
    state = dict(np.load(io.BytesIO(data)))
    del state["e_X"]
    np.savez(run / "checkpoint.npz", **state)
    assert main(resume) == 1
    assert "damaged checkpoint (no 'e_X' array)" in capsys.readouterr().err
    assert (run / "results.json").read_text() == results


def test_outputs_that_cannot_be_written_are_refused_before_the_run(project, tmp_path, capsys):
    """Issue 25, item 14: --db a directory failed after the whole run; --out under a file or a
    file failed with exit 3. Each is refused first, by path, and nothing is explored."""
    path = str(write_job(project, exploration=SHORT))
    (tmp_path / "afile").write_text("x")
    cases = {
        "--db": [str(tmp_path), "is a directory"],
        "--out": [str(tmp_path / "afile"), "--out is a file"],
        "under a file": [str(tmp_path / "afile" / "run"), "cannot create the run directory"],
    }
    for option, (value, message) in cases.items():
        out = ["--out", value] if option != "--db" else ["--out", str(tmp_path / "new")]
        db = ["--db", value] if option == "--db" else ["--db", str(tmp_path / "d.sqlite")]
        assert main(["run", path, *out, *db, "--quiet"]) == 1, option
        err = capsys.readouterr().err
        assert value in err and message in err, (option, err)
    assert not (tmp_path / "new").exists()


def test_a_full_disk_is_an_error_naming_the_file_not_a_crash(
    project, tmp_path, monkeypatch, capsys
):
    """Issue 25, item 14: a full disk (Errno 28) exited 3; at report time the run exited 0 with
    only run.log saying so. Now the file is named (exit 1), or the report is listed as not
    produced."""
    import errno

    import metrology.run.recorder as recorder
    import metrology.run.runner as runner

    def full(path):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    path = str(write_job(project, exploration={**SHORT, "max_updates": 2}))
    monkeypatch.setattr(recorder, "atomic_writer", full)
    run = tmp_path / "run"
    argv = ["run", path, "--out", str(run), "--quiet", "--db", str(tmp_path / "db")]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert f"error: {run / 'trace'}" in err and "No space left on device" in err
    assert f"the data so far is in {run}" in err and "Traceback" not in err
    monkeypatch.undo()

    def report_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(run / "report.pdf"))

    monkeypatch.setattr(runner, "write_reports", report_full)
    argv[3] = str(tmp_path / "run2")
    assert main(argv) == 0
    assert "not produced: report (OSError: [Errno 28] No space left" in capsys.readouterr().err
    assert json.loads((tmp_path / "run2" / "results.json").read_text())["missing"]


def test_f_t_spikes_below_the_force_limit_never_become_contacts(project, tmp_path, capsys):
    """Issue 25, item 8: 5 N spikes at 10⁻³ per cycle made a perfect Ø60 bore measure 34.662 mm,
    FAIL, exit 0. Spikes (here 10⁻² per cycle) are rejected and counted, the run warns, and every
    contact lies on the wall: the tip centre 20 mm from the axis."""
    faults = {"ft_spike_prob": 0.01, "ft_spike_n": 5.0}
    path = write_job(project, exploration={**SHORT, "max_updates": 4}, cell={"faults": faults})
    run = tmp_path / "run"
    assert main(["run", str(path), "--out", str(run), "--quiet", "--db", str(tmp_path / "db")]) == 0
    assert "F/T samples (0.9" in capsys.readouterr().err  # the warning, with the rate
    results = json.loads((run / "results.json").read_text())
    assert results["stats"]["ft_rejected"] > 0.005 * results["stats"]["ft_samples"]
    assert any("rejected as spikes" in w for w in results["warnings"])
    contacts = np.load(run / "checkpoint.npz")["contacts"]
    radius = np.hypot(contacts[:, 0], contacts[:, 1])
    assert len(contacts) > 20 and np.abs(radius - 20.0).max() < 0.3


def test_numpy_warnings_go_to_the_run_log_not_the_terminal(project, tmp_path, monkeypatch, capsys):
    """Issue 25, item 16: numpy RuntimeWarnings reached the terminal with their source lines."""
    import numpy as np

    import metrology.run.runner as runner

    real = runner.Run.measure_features

    def warns(self, rec, frames=None):
        np.log(np.zeros(1))  # RuntimeWarning: divide by zero encountered in log
        return real(self, rec, frames)

    monkeypatch.setattr(runner.Run, "measure_features", warns)
    path = write_job(project, exploration={**SHORT, "max_updates": 2})
    run = tmp_path / "run"
    assert main(["run", str(path), "--out", str(run), "--quiet", "--db", str(tmp_path / "db")]) == 0
    captured = capsys.readouterr()
    assert "RuntimeWarning" not in captured.err + captured.out
    assert "RuntimeWarning: divide by zero encountered in log" in (run / "run.log").read_text()


def test_a_region_out_of_reach_is_warned_before_and_recorded_after(project, tmp_path, capsys):
    """Issue 24, item 5: the warning comes before the run (no arm time spent unwarned) and stays
    in results.json beside the `not_measured` it foretold."""
    import tomllib

    features = tomllib.loads((project / "jobs" / "demo.toml").read_text())["features"]
    features[1]["region"] = {"z_min_mm": -31.0, "z_max_mm": -27.0}
    path = write_job(project, exploration={**SHORT, "max_updates": 2}, features=features)
    run = tmp_path / "run"
    assert main(["run", str(path), "--out", str(run), "--quiet", "--db", str(tmp_path / "db")]) == 0
    err = capsys.readouterr().err
    assert err.count("features[1].region: holds none of the surface the tip can touch") == 2
    results = json.loads((run / "results.json").read_text())
    assert any("features[1].region: holds none" in w for w in results["warnings"])
    assert results["features"][1]["verdict"] == "not_measured"


def test_a_run_records_where_it_came_from_and_says_so_on_the_report(project, tmp_path):
    """Issue 23, traceability: software commit, the job file's hash, drawing, serial and operator
    from the command line, times, temperature ("not recorded"), the SIMULATED cell on every page,
    and each feature's fitted element — in results.json, the database and the report."""
    import hashlib

    path = write_job(project, exploration=SHORT, **AS_IS)
    text = path.read_text().replace(
        'operator = "demo"',
        'drawing_number = "DRW-0042"\ndrawing_revision = "B"\noperator = "demo"',
    )
    path.write_text(text)
    run, db = tmp_path / "run", tmp_path / "db.sqlite"
    argv = ["run", str(path), "--out", str(run), "--quiet", "--db", str(db)]
    assert main([*argv, "--serial", "SN-42", "--operator", "A. Inspector"]) == 0
    r = json.loads((run / "results.json").read_text())
    assert r["part_serial"] == "SN-42" and r["operator"] == "A. Inspector"
    assert r["job_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert r["drawing_number"] == "DRW-0042" and r["drawing_revision"] == "B"
    assert r["cell"] == "sim" and r["temperature_c"] is None
    assert r["started_local"] and r["finished_local"]
    commit = r["software_commit"]  # "" only where the source is not a git checkout
    assert commit == "" or len(commit.removesuffix("-dirty")) == 40
    measured = [f for f in r["features"] if f["measured"] is not None]
    assert measured and all(f["n_points"] and "radius_mm" in f["element"] for f in measured)
    assert 'part_serial = "SN-42"' in (run / "job.toml").read_text()  # what the run was
    html = (run / "report.html").read_text()
    for shown in (
        "DRW-0042, rev. B",
        "SN-42",
        "A. Inspector",
        r["job_sha256"][:16],
        "not recorded",
        "SIMULATED CELL",
        "Fitted element (",
        " UTC (",
    ):
        assert shown in html, shown
    with ResultsDatabase(db) as database:
        assert database.query("SELECT part_serial, drawing_number, job_sha256 FROM runs") == [
            ("SN-42", "DRW-0042", r["job_sha256"])
        ]
