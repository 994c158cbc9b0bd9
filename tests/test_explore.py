"""The Explorer on the simulated cell, through its public steps: which policies it takes, and how
it hands over between them (no reconstruction, features or report: those are the runner's)."""

import numpy as np

from metrology.cell import open_cell
from metrology.config import load_job
from metrology.control import POLICY_CODES, RECONTACT, SLIDE, Explorer, open_motion
from metrology.gpis import ERGPIS, ExactGP
from metrology.measure import reference_mesh
from tests.jobs import short_job

NAMES = {code: name for name, code in POLICY_CODES.items()}


def open_job_motion(job, start, rng):
    """The job's simulated cell at `start`, tared, and its MotionController."""
    cell = open_cell(job, start, rng, reference_mesh(job.part))
    return open_motion(job, cell, start)


def explore(job) -> tuple[Explorer, set[str]]:
    """The job's exploration as the runner starts it (same streams, same tare), to its budget;
    the policies its trace rows name."""
    rng = np.random.default_rng(job.seed)
    model = ERGPIS(job.gpis, rng)
    explorer = Explorer(
        job, open_job_motion(job, np.asarray(job.part.start_mm, float), rng), model, rng
    )
    records = [explorer.approach()]
    while explorer.updates < job.update_budget:
        records.append(explorer.iteration())
    seen = {NAMES[int(c)] for r in records if r.trace for c in np.unique(r.trace["policy"])}
    return explorer, seen


def test_dome_exploration_reaches_contact_slides_goes_global_and_recontacts(project):
    explorer, seen = explore(short_job(project, "obj7-smooth-dome.toml", max_updates=10, alpha=2.0))
    assert {"approach", "slide", "global", "recontact"} <= seen  # α = 2: fast, so it loses contact
    assert explorer.updates == 10 and len(explorer.model.contacts) > 0


def test_switching_the_global_policy_off_removes_global_moves(project):
    _, seen = explore(short_job(project, global_policy=False))
    assert "global" not in seen and "slide" in seen


def test_switching_recontact_off_removes_recontact_moves(project):
    job = short_job(
        project, "obj7-smooth-dome.toml", max_updates=10, alpha=2.0, recontact_policy=False
    )
    _, seen = explore(job)
    assert "recontact" not in seen


def test_state_round_trips_into_an_explorer_that_recontacts_first(project):
    job = short_job(project, max_updates=2)
    explorer, _ = explore(job)
    state = explorer.state()
    np.testing.assert_array_equal(state.setpoint_mm, explorer.mc.setpoint)
    rng = np.random.default_rng(1)
    free = state.setpoint_mm + 8.0 * state.last_normal  # off the surface, as a resume reopens
    again = Explorer.from_state(job, open_job_motion(job, free, rng), explorer.model, rng, state)
    assert again.planner.policy == RECONTACT and again.updates == explorer.updates == 2
    np.testing.assert_array_equal(again.last_normal, state.last_normal)
    steps = again.step().policy_steps  # the first step recontacts
    assert steps.get("recontact", 0) > 0 and again.in_contact(again.force)


def test_a_recontact_that_finds_nothing_hands_over_to_the_global_policy(project):
    """Past the dome's rim the workspace floor keeps the probe from the part: recontact finds
    nothing within reach, and the global policy takes the probe back to S_recon (it used to
    recontact in the air for the rest of the budget)."""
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
