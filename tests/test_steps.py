"""Inspection programs (issue 19): [[steps]] of touches and the exploration, moves through the
clearance, a checkpoint per step and --resume, and a program's mistakes refused before it runs."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from metrology.cli import main
from metrology.config import StepSection, load_job
from metrology.control import POLICY_CODES, Explorer
from metrology.run import run_job
from tests.jobs import SHORT, assert_validate_says, interrupt_at, write_job

TOP = {  # OBJ.1's top face, round the bore (Ø60) in its Ø150 block
    "name": "top face",
    "type": "touch",
    "points_mm": [[-45.0, 0.0, 0.0], [45.0, 0.0, 0.0], [0.0, 45.0, 0.0], [0.0, -45.0, 0.0]],
    "direction": [0.0, 0.0, -1.0],
}
OUTSIDE = {  # the block's outer wall, r 75, approached inward
    "name": "outer wall",
    "type": "touch",
    "pattern": "circle",
    "centre_mm": [0.0, 0.0, -20.0],
    "radius_mm": 75.0,
    "count": 6,
    "side": "outside",
}
EXPLORE = {"name": "bore", "type": "explore"}


def _program(project, steps, updates=3, **tables):
    return write_job(project, exploration={**SHORT, "max_updates": updates}, steps=steps, **tables)


def test_patterns_give_points_on_the_part_and_directions_into_it():
    grid = StepSection(
        name="g",
        type="touch",
        pattern="grid",
        centre_mm=(0.0, 0.0, 0.0),
        size_mm=(20.0, 10.0),
        grid=(3, 2),
        direction=(0.0, 0.0, -2.0),
    )
    touches = grid.touches()
    assert len(touches) == 6 and all(d == (0.0, 0.0, -1.0) for _, d in touches)
    xs = sorted({round(p[0], 9) for p, _ in touches})
    assert xs == [-10.0, 0.0, 10.0] and {round(p[2], 12) for p, _ in touches} == {0.0}
    circle = StepSection(**OUTSIDE)
    touches = circle.touches()
    assert len(touches) == 6
    for p, d in touches:  # on the r 75 circle, each approached toward the axis
        assert np.hypot(p[0], p[1]) == pytest.approx(75.0)
        assert np.dot(d, [p[0], p[1], 0.0]) == pytest.approx(-75.0)


PROFILE = {
    "name": "bore profile",
    "type": "profile_surface",
    "alignment": "BF",
    "tol_plus_mm": 0.5,
    "region": {"z_min_mm": -25.0, "z_max_mm": -4.0},
}


def test_a_program_touches_explores_and_keeps_each_step(project, tmp_path):
    path = _program(
        project,
        [TOP, OUTSIDE, EXPLORE],
        updates=8,
        alignments=[{"name": "BF", "method": "best_fit", "locked": ["rz"]}],  # OBJ.1 is round
        features=[PROFILE],
    )
    job = load_job(path)
    assert job.total_updates == 8 + 2
    outcome = run_job(job, out=tmp_path / "run", db=tmp_path / "db.sqlite", progress=False)
    r = outcome.results
    assert r.status == "complete" and r.stats["updates"] == 10
    state = np.load(tmp_path / "run" / "checkpoint.npz")
    touched = state["touched"]
    assert touched.sum() == 10 and not touched[10:].any()  # the touches came first, all kept
    contacts = state["contacts"]
    # tip centres one radius off the surface: above the top face, outside the r 75 wall
    assert np.allclose(contacts[:4, 2], 10.0, atol=0.3)
    assert np.allclose(np.hypot(contacts[4:10, 0], contacts[4:10, 1]), 85.0, atol=0.3)
    trace = pq.read_table(tmp_path / "run" / "trace.parquet").to_pydict()
    names = {v: k for k, v in POLICY_CODES.items()}
    assert {"touch", "move", "approach"} <= {names[c] for c in set(trace["policy"])}
    # every move between steps rose to the clearance: above the highest standoff (13 mm) + 10
    assert max(trace["commanded_z_mm"]) == pytest.approx(23.0, abs=0.01)
    log = (tmp_path / "run" / "run.log").read_text()
    assert "step 1/3 'top face': 4 touches" in log and "step 3/3 'bore': exploring" in log
    # the best fit puts the nominal where the part stands (the cell's origin: no pose given)
    fit = r.alignments[0]
    assert fit["method"] == "best_fit" and np.abs(fit["pose_mm_deg"][:3]).max() < 0.1
    report = (tmp_path / "run" / "report.html").read_text()
    assert "Comparison with the nominal (alignment BF)" in report
    from tests.test_recording import _entities

    entities = _entities(tmp_path / "run" / "recording.rrd")
    assert "/nominal" in entities and "/nominal/deviation" in entities


def test_a_program_killed_in_a_step_resumes_from_that_step(project, tmp_path, monkeypatch):
    path = _program(project, [TOP, EXPLORE, OUTSIDE])
    job = load_job(path)
    real = interrupt_at(monkeypatch, Explorer, "touch", 2)  # the outer wall, after the bore
    with pytest.raises(KeyboardInterrupt):
        run_job(job, out=tmp_path / "run", progress=False)
    run = tmp_path / "run"
    assert int(np.load(run / "checkpoint.npz")["updates"]) == 1 + 3
    monkeypatch.setattr(Explorer, "touch", real)
    outcome = run_job(job, resume=run, progress=False, db=tmp_path / "db.sqlite")
    assert outcome.results.status == "complete" and outcome.results.stats["updates"] == 5
    touched = np.load(run / "checkpoint.npz")["touched"]
    assert touched.sum() == 10 and touched[-6:].all()  # the wall's touches, once, last
    log = (run / "run.log").read_text()
    assert "step 3/3 'outer wall': 6 touches" in log


def test_a_program_explores_in_each_step_s_own_box(project, tmp_path):
    """Two explore steps, the bore's lower and upper bands, each its own box, start and budget:
    every update of each stays in its box, and the surface is extracted over both."""
    lower = {
        "name": "lower",
        "type": "explore",
        "workspace_min_mm": [-35.0, -35.0, -18.0],
        "workspace_max_mm": [35.0, 35.0, -11.0],
        "start_mm": [0.0, 0.0, -15.0],
        "max_updates": 3,
    }
    upper = {
        **lower,
        "name": "upper",
        "workspace_min_mm": [-35.0, -35.0, -9.0],
        "workspace_max_mm": [35.0, 35.0, -2.0],
        "start_mm": [0.0, 0.0, -5.0],
        "max_updates": 4,
    }
    job = load_job(_program(project, [lower, upper]))
    assert job.total_updates == 7
    outcome = run_job(job, out=tmp_path / "run", db=tmp_path / "db.sqlite", progress=False)
    assert outcome.results.status == "complete" and outcome.results.stats["updates"] == 7
    trace = pq.read_table(tmp_path / "run" / "trace.parquet").to_pydict()
    z = np.asarray(trace["commanded_z_mm"])
    update = np.asarray(trace["update"])
    policy = np.asarray(trace["policy"])
    exploring = policy != POLICY_CODES["move"]
    assert z[exploring & (update < 3)].max() <= -11.0 + 1e-6  # the lower box's top
    assert z[exploring & (update >= 3)].min() >= -9.0 - 1e-6  # the upper box's floor
    log = (tmp_path / "run" / "run.log").read_text()
    assert "step 2/2 'upper': exploring: budget 4 updates in the box" in log


def test_a_touch_that_finds_nothing_fails_the_run_naming_the_step(project, tmp_path, capsys):
    miss = {**TOP, "name": "miss", "points_mm": [[-45.0, 0.0, 0.0]], "search_mm": 1.0}
    path = _program(project, [miss, EXPLORE], part={"pose_mm_deg": [0.0, 0.0, -2.5, 0, 0, 0]})
    code = main(["run", str(path), "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1, err
    assert "step 'miss', touch 1 of 1 at [-45.0, 0.0, 0.0] mm" in err
    assert "no contact within 1 mm past the nominal point" in err
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    assert results["status"] == "failed"


@pytest.mark.parametrize(
    "steps, message",
    [
        ([TOP], "steps: a program explores at least once here"),
        ([EXPLORE, {**EXPLORE, "name": "again"}], ""),  # twice is fine
        (
            [{**TOP, "max_updates": 3}, EXPLORE],
            "steps[0].max_updates: applies to an explore step only",
        ),
        (
            [{**EXPLORE, "workspace_min_mm": [-20.0, -20.0, -18.0]}],
            "steps[0].workspace_max_mm: give both corners of the step's box",
        ),
        (
            [{**EXPLORE, "start_mm": [0.0, 0.0, -30.0]}],
            "steps[0].start_mm: lies outside the step's box on z (-30.0 not in [-18.0, -2.0])",
        ),
        ([TOP, {**TOP}, EXPLORE], "steps[1].name: 'top face' names two steps"),
        (
            [{**TOP, "direction": None}, EXPLORE],
            "steps[0].direction: give one approach direction, or directions per point",
        ),
        (
            [{**OUTSIDE, "radius_mm": None}, EXPLORE],
            "steps[0].radius_mm: required for a circle pattern",
        ),
        (
            [{**EXPLORE, "direction": [0.0, 0.0, 1.0]}],
            "steps[0].direction: does not apply to an explore step",
        ),
        (
            [{**TOP, "points_mm": [[-45.0, 0.0, -22.0]]}, EXPLORE],
            "steps[0]: touch 1 of 1 ('top face') would start inside the material",
        ),
        (
            [{**TOP, "points_mm": [[-45.0, 0.0, 20.0]]}, EXPLORE],
            "steps[0]: touch 1 of 1 ('top face') at [-45.0, 0.0, 20.0] mm lies 20.00 mm from",
        ),
        ([TOP, EXPLORE], ""),
    ],
)
def test_program_mistakes_are_refused_naming_the_step(project, capsys, steps, message):
    steps = [{k: v for k, v in s.items() if v is not None} for s in steps]
    assert_validate_says(project, capsys, message, steps=steps)
