import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import trimesh

from metrology.cell import open_cell
from metrology.cli import main
from metrology.config import load_job
from metrology.control import POLICY_CODES, Explorer, open_motion
from metrology.measure import reference_mesh
from metrology.outputs import ResultsDatabase
from metrology.run import run_job

SHORT = {"max_updates": 8, "steps_per_update": 10, "global_trigger_mm": 30.0}


def short_job(project, name="demo.toml", **exploration):
    """A job from jobs/ with a short exploration (and any [exploration] keys overridden)."""
    path = project / "jobs" / name
    text = path.read_text()
    keys = {**SHORT, **exploration}
    block = "\n".join(
        f"{k} = {str(v).lower() if isinstance(v, bool) else v}" for k, v in keys.items()
    )
    if "[exploration]" in text:
        head, tail = text.split("[exploration]", 1)
        tail = "\n".join(line for line in tail.split("\n") if not line.startswith("max_updates"))
        text = f"{head}[exploration]\n{block}\n{tail}"
    else:
        text += f"\n[exploration]\n{block}\n"
    path.write_text(text)
    return load_job(path)


def open_job_motion(job, start, rng):
    """The job's simulated cell at `start`, tared, and its MotionController."""
    cell = open_cell(job, start, rng, reference_mesh(job.part))
    return open_motion(job, cell, start)


def policies(run_dir):
    trace = pq.read_table(run_dir / "trace.parquet").to_pydict()
    names = {v: k for k, v in POLICY_CODES.items()}
    return {names[c] for c in set(trace["policy"])}, trace


def test_bore_exploration_uses_every_policy(project, tmp_path):
    outcome = run_job(
        short_job(project), out=tmp_path / "run", db=tmp_path / "db.sqlite", progress=False
    )
    seen, trace = policies(tmp_path / "run")
    assert {"approach", "slide", "global"} <= seen
    assert any(trace["contact"])
    r = outcome.results
    assert r.status == "complete" and r.stats["updates"] == 8 and r.metrics["chamfer_mm2"] > 0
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
    # the features' errors: the sim's arm noise is correlated along the strokes, so they are
    # inflated
    assert (
        r.metrics["contact_error_autocorrelation"] > 0.2
        and r.metrics["uncertainty_inflation"] > 1.2
    )
    roundness = next(f for f in r.features if f.type == "roundness")
    assert roundness.uncertainty_lower > roundness.uncertainty and "noise floor" in roundness.note


def test_dome_exploration_reaches_contact_slides_goes_global_and_recontacts(project, tmp_path):
    job = short_job(
        project, "obj7-smooth-dome.toml", max_updates=10, alpha=2.0
    )  # fast: loses contact
    run_job(job, out=tmp_path / "run", progress=False)
    seen, trace = policies(tmp_path / "run")
    assert {"approach", "slide", "global", "recontact"} <= seen


def test_switching_the_global_policy_off_removes_global_moves(project, tmp_path):
    run_job(short_job(project, global_policy=False), out=tmp_path / "run", progress=False)
    seen, _ = policies(tmp_path / "run")
    assert "global" not in seen and "slide" in seen


def test_switching_recontact_off_removes_recontact_moves(project, tmp_path):
    run_job(
        short_job(
            project, "obj7-smooth-dome.toml", max_updates=10, alpha=2.0, recontact_policy=False
        ),
        out=tmp_path / "run",
        progress=False,
    )
    seen, _ = policies(tmp_path / "run")
    assert "recontact" not in seen


def test_single_gpis_baseline_runs(project, tmp_path):
    job = short_job(project)
    job = job.model_copy(update={"gpis": job.gpis.model_copy(update={"model": "single"})})
    job = job.bound(job.source, load_job(project / "jobs" / "demo.toml").probe_spec)
    outcome = run_job(job, out=tmp_path / "run", progress=False)
    assert outcome.results.status == "complete"


def test_a_killed_run_resumes_with_every_contact_kept(project, tmp_path, monkeypatch):
    job = short_job(project)
    real = Explorer.iteration
    calls = {"n": 0}

    def dies_at_the_fourth(self):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(Explorer, "iteration", dies_at_the_fourth)
    with pytest.raises(KeyboardInterrupt):
        run_job(job, out=tmp_path / "run", progress=False)
    run = tmp_path / "run"
    killed = pq.read_table(run / "trace").to_pydict()  # the parts written before the kill
    killed_contacts = {
        round(t, 6) for t, c in zip(killed["t_s"], killed["contact"], strict=True) if c
    }
    assert json.loads((run / "results.json").read_text())["status"] == "incomplete"
    assert int(np.load(run / "checkpoint.npz")["updates"]) == 3

    # Make the recorded force point into the wall: backing off "along" it starts in contact, so
    # resume must find a free start farther away (or straight up).
    state = dict(np.load(run / "checkpoint.npz"))
    state["last_normal"] = -state["last_normal"]
    np.savez(run / "checkpoint.npz", **state)
    monkeypatch.setattr(Explorer, "iteration", real)
    outcome = run_job(job, resume=run, progress=False)
    assert outcome.results.status == "complete" and outcome.results.stats["updates"] == 8
    final = pq.read_table(run / "trace.parquet").to_pydict()
    final_contacts = {round(t, 6) for t, c in zip(final["t_s"], final["contact"], strict=True) if c}
    assert killed_contacts <= final_contacts
    assert np.all(np.diff(final["t_s"]) > 0)  # the resumed arm clock continues


def test_a_safety_stop_exits_4_with_the_data_saved(project, tmp_path, capsys):
    path = project / "jobs" / "demo.toml"
    short_job(project)
    path.write_text(path.read_text().replace("force_limit_n = 10.0", "force_limit_n = 1.05"))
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


def test_a_recontact_that_finds_nothing_hands_over_to_the_global_policy(project):
    """Past the dome's rim the workspace floor keeps the probe from the part: recontact finds
    nothing
    within reach, and the global policy takes the probe back to S_recon (it used to recontact in the
    air for the rest of the budget)."""
    from metrology.control import RECONTACT, SLIDE
    from metrology.gpis import ERGPIS

    job = load_job(project / "jobs" / "obj7-smooth-dome.toml")
    rng = np.random.default_rng(0)
    xy = rng.uniform(-25, 25, (150, 2))
    height = 25 * np.exp(-(xy**2).sum(1) / (2 * 25**2))
    normal = np.c_[xy * height[:, None] / 625, np.ones(150)]  # (-∂f/∂x, -∂f/∂y, 1) of the dome
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    centres = np.c_[xy, height] + 10 * normal  # probe centres touching it, r = 10 tip
    model = ERGPIS(job.gpis, rng)
    model.update(centres, centres + 4 * normal, normal)
    mc = open_job_motion(
        job, np.array([70.0, 70.0, 40.0]), rng
    )  # over the bare floor, 10 mm below reach
    explorer = Explorer(job, mc, model, rng)
    explorer.planner.policy = RECONTACT
    steps = explorer.step().policy_steps
    assert steps.get("recontact", 0) > 0 and steps.get("global", 0) > 0
    assert explorer.in_contact(explorer.force) and explorer.planner.policy == SLIDE
    assert np.hypot(*explorer.centre()[:2]) < 60  # back on the dome


def test_the_planners_first_query_after_an_update_is_answered_by_the_updates_solve(
    project, monkeypatch
):
    from metrology.gpis import ERGPIS, ExactGP

    job = load_job(project / "jobs" / "obj1-cylindrical-hole.toml")
    rng = np.random.default_rng(0)
    mc = open_job_motion(job, np.asarray(job.part.start_mm, dtype=float), rng)
    model = ERGPIS(job.gpis, rng)
    explorer = Explorer(job, mc, model, rng)
    explorer.approach()
    for _ in range(2):
        explorer.iteration()
    solves = []
    plain = ExactGP._solve_L
    monkeypatch.setattr(ExactGP, "_solve_L", lambda gp, b: solves.append(gp) or plain(gp, b))
    explorer.step()  # the query at the probe, where the update left it
    assert not solves
    explorer.step()  # the probe has moved: a solve of its own
    assert solves


def test_a_cell_fault_mid_run_exits_5_and_the_run_is_recorded_as_failed(project, tmp_path, capsys):
    """A stalled arm (a CellError) ends the run the way a safety stop does: results.json, the
    database row and a report that regenerates; exit 5, CellError's own code."""
    path = project / "jobs" / "demo.toml"
    short_job(project)
    path.write_text(path.read_text() + "\n[cell.faults]\nstall_after_s = 8.0\n")
    run, db = tmp_path / "run", tmp_path / "db.sqlite"
    argv = ["run", str(path), "--out", str(run), "--db", str(db), "--quiet"]
    assert main(argv) == 5
    err = capsys.readouterr().err
    assert "stopped following" in err and str(run) in err
    results = json.loads((run / "results.json").read_text())
    assert results["status"] == "failed" and "stopped following" in results["message"]
    assert pq.read_table(run / "trace.parquet").num_rows > 0  # what the probe did is kept
    with ResultsDatabase(db) as database:
        assert database.query("SELECT status FROM runs") == [("failed",)]
    assert main(["report", str(run), "--html-only"]) == 0
    assert (run / "report.html").is_file()
