"""control.servo: the control thread of a real-time run ([cell] realtime): it keeps the period
while the planner works, holds (never extrapolates) while the planner is late, stops the arm on
missed deadlines and hands every fault to the planner's thread. These tests are about what
happens, not how fast: timings belong to bench/realtime.py."""

import gc
import threading
import time

import numpy as np
import pytest
import trimesh

from metrology.cell import SimCell
from metrology.config import MotionSection
from metrology.control import MotionController, WrenchCompensator
from metrology.control.servo import DeadlineMonitor
from metrology.errors import DeadlineMissed, SafetyStop
from metrology.run import run_job
from tests.test_motion import PROBE  # 1 N/mm, no mass
from tests.test_sim import QUIET  # no noise, bias, gravity or friction

PLATE = trimesh.creation.box(
    extents=(200, 200, 20), transform=trimesh.transformations.translation_matrix([0, 0, -10])
)
BOX = (np.array([-50.0, -50.0, 0.0]), np.array([50.0, 50.0, 40.0]))
# real-time loops: on the same xdist worker as the tests that run whole jobs in subprocesses
pytestmark = pytest.mark.xdist_group("servo")

PERIOD = 0.002
# a whole run in real time, its watchdog widened to 1 s: a loaded CI machine's stall is not a test
REALTIME = {"cell": {"realtime": True}, "motion": {"max_late_cycles": 1000}}


@pytest.fixture
def realtime():
    """A motion controller on a quiet simulated plate, its control thread running."""
    cell = SimCell(PLATE, PROBE, QUIET, PERIOD, np.array([0, 0, 12.0]), np.random.default_rng(0))
    mc = MotionController(
        cell,
        MotionSection(control_period_s=PERIOD, force_limit_n=5.0),
        *BOX,
        WrenchCompensator(np.zeros(3), np.zeros(3)),
    )
    mc.start_realtime(max_late_cycles=200, priority=50)
    yield mc
    mc.close()
    assert not any(t.name == "metrology-servo" for t in threading.enumerate())
    assert gc.get_freeze_count() == 0  # what the loop froze is collectable again


def _press(mc):
    """Down onto the plate, then 1 N into it (the tip's centre 1 mm below touching)."""
    chunk = mc.move_to([0.0, 0.0, 0.0], until=lambda f: np.linalg.norm(f) > 0.1, timeout_s=5.0)
    assert np.linalg.norm(chunk.last_force_n) > 0.1
    return mc.move_to([0.0, 0.0, 9.0], timeout_s=2.0)


def test_a_late_planner_finds_the_arm_braked_along_its_path(realtime):
    mc = realtime
    _press(mc)
    for _ in range(5):  # slide along +x at 1 N
        mc.hybrid_step([2.0, 0.0, 0.0], 0.001)
    target = mc.target.copy()
    time.sleep(0.3)  # a slow GP update: the control thread runs on alone
    chunk = mc.hybrid_step([2.0, 0.0, 0.0], 0.001)
    assert chunk.waited_s >= 0.25 and chunk.held >= 0.1 / PERIOD
    # the cycles it held (waited_s / PERIOD overcounts them where a loaded machine's stall
    # skipped slots: CI of 2026-12-25 took the next motion's first rows for held ones)
    held = chunk.commanded_mm[: chunk.held]
    assert np.all(held[:, 1:] == target[1:])  # nothing along the normal: never into the part
    # braked along the path at the jerk and acceleration limits (from 20 mm/s: under 1 mm past
    # the target), never turning back (friction would reverse), then at rest
    assert np.all(np.diff(held[:, 0]) >= 0) and 0 < held[-1, 0] - target[0] < 1.0
    assert np.ptp(held[-10:], axis=0).max() == 0.0
    force = np.linalg.norm(chunk.force_n[: len(held)], axis=1)
    assert force.min() > 0.8 and force.max() < 1.2  # the contact force held
    assert np.all(np.diff(chunk.t_s) > 0)  # every cycle the arm ran is in the chunk


def test_a_fault_in_the_control_thread_is_raised_in_the_planner_s(realtime):
    mc = realtime
    _press(mc)
    with pytest.raises(SafetyStop, match="exceeded the limit"):
        mc.move_to([0.0, 0.0, 0.0], timeout_s=5.0)  # 9 N into the plate, over the 5 N limit
    assert mc.interrupted is not None and len(mc.interrupted.t_s) > 0
    with pytest.raises(SafetyStop):  # the loop stopped: the next motion says why again
        mc.move_to([0.0, 0.0, 20.0])


def test_a_pause_before_the_loop_starts_is_not_a_silent_sensor():
    """The planner opens the loop (and collects the garbage before it) between two cycles: a
    real cell's clock runs on meanwhile, and its driver (the xArm SDK's report thread, starved
    through the collection) may have no new sample for the first cycle. That pause is not the
    sensor's: the stale-sensor watchdog counts from the loop's first cycle (bench failure of
    2026-12-18: "no fresh F/T sample for 141 ms" on the first cycle, one start in three)."""
    from metrology.errors import StaleSensor

    cell = SimCell(PLATE, PROBE, QUIET, PERIOD, np.array([0, 0, 12.0]), np.random.default_rng(0))
    mc = MotionController(
        cell,
        MotionSection(control_period_s=PERIOD, ft_stale_s=0.05),
        *BOX,
        WrenchCompensator(np.zeros(3), np.zeros(3)),
    )
    cell._t += 0.2  # 200 ms between the controller's last cycle and the loop's first
    real, calls = cell.read_wrench, {"n": 0}

    def late_driver():  # its first reads find no new sample
        calls["n"] += 1
        w = real()
        return w._replace(fresh=False) if calls["n"] <= 5 else w

    cell.read_wrench = late_driver
    mc.start_realtime(max_late_cycles=1000, priority=0)
    try:
        chunk = mc.move_to([0.0, 0.0, 20.0], timeout_s=2.0)  # no safety stop
        assert len(chunk.t_s) > 0
        cell.read_wrench = lambda: real()._replace(fresh=False)  # now the sensor is silent
        with pytest.raises(StaleSensor, match="no fresh F/T sample"):
            mc.move_to([0.0, 0.0, 30.0], timeout_s=2.0)
    finally:
        mc.close()


def test_missed_deadlines_stop_the_arm(realtime):
    mc = realtime
    slow = mc.cell.command

    def late(position):  # a cell that takes two periods per cycle
        time.sleep(2 * PERIOD)
        slow(position)

    mc.cell.command = late
    with pytest.raises(DeadlineMissed, match=r"missed its 2 ms period for 20\d slots in a row"):
        mc.move_to([0.0, 0.0, 30.0], timeout_s=5.0)
    assert mc.cell._stopped


def test_the_control_thread_asks_for_the_real_time_scheduler(realtime):
    """SCHED_FIFO at [motion] servo_priority, asked from the control thread itself; where the OS
    grants it the thread runs under it."""
    import os

    mc = realtime
    _press(mc)  # the loop has run
    thread = next(t for t in threading.enumerate() if t.name == "metrology-servo")
    if mc.servo.scheduling == "SCHED_FIFO 50":
        assert os.sched_getscheduler(thread.native_id) == os.SCHED_FIFO
        assert os.sched_getparam(thread.native_id).sched_priority == 50
    else:  # refused (no root, no CAP_SYS_NICE): said, and the loop runs on
        assert mc.servo.scheduling.startswith("normal (SCHED_FIFO 50 refused")
    assert mc.servo.summary()["scheduling"] == mc.servo.scheduling
    assert gc.get_freeze_count() > 0  # a full collection does not walk what the run holds


def test_a_refused_real_time_priority_is_said_and_the_loop_runs_on(monkeypatch, caplog):
    import errno
    import os

    from metrology.control import servo

    def refuse(pid, policy, param):
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with caplog.at_level("WARNING", logger="metrology.control.servo"):
        said = servo.realtime_priority(50)
    assert said == "normal (SCHED_FIFO 50 refused: Operation not permitted)"
    assert "CAP_SYS_NICE" in caplog.text and "late cycles" in caplog.text
    assert servo.realtime_priority(0) == "normal ([motion] servo_priority = 0)"
    monkeypatch.delattr(os, "sched_setscheduler")
    assert servo.realtime_priority(50).startswith("normal (no real-time scheduler on")


def test_the_deadline_monitor_counts_late_cycles_and_percentiles():
    monitor = DeadlineMonitor(0.001, max_late_cycles=3)
    for lateness in (0.0, 0.0001, 0.0006, 0.0, 0.0007, 0.0008):
        monitor.cycle(lateness)
    with pytest.raises(DeadlineMissed):
        monitor.cycle(0.002)
    summary = monitor.summary()
    # 0.0006, 0.0007, 0.0008 late; 0.002 late and two slots skipped
    assert summary["cycles"] == 7 and summary["late_cycles"] == 6 and summary["slots"] == 9
    assert summary["late_in_a_row_max"] == 5 and summary["jitter_max_ms"] == 2.0
    assert summary["longest_stalls"][0]["late_ms"] == 2.0 and len(summary["longest_stalls"]) == 4


def test_the_monitor_says_whether_a_late_cycle_followed_an_overrun_or_a_late_wake():
    monitor = DeadlineMonitor(0.004, max_late_cycles=50)
    monitor.cycle(0.003, overran=True)  # the cycle before ran past this one's slot
    monitor.cycle(0.0025, overran=False)  # the cycle before slept; this one woke late
    monitor.cycle(0.001, overran=True)  # on time, whatever came before
    for seconds in (0.0005, 0.001, 0.004):
        monitor.worked(seconds)
    summary = monitor.summary()
    assert summary["late_cycles"] == 2 and summary["late_after_overrun"] == 1
    assert summary["work_p50_ms"] == 1.0 and summary["work_max_ms"] == 4.0


def test_a_stall_says_where_the_planner_s_thread_was():
    from metrology.control.servo import thread_at

    release = threading.Event()

    def a_long_planner_call():
        release.wait(5.0)

    planner = threading.Thread(target=a_long_planner_call)
    planner.start()
    try:
        time.sleep(0.05)
        monitor = DeadlineMonitor(0.004, max_late_cycles=50)
        monitor.where = lambda: thread_at(planner.ident)
        monitor.cycle(0.010)
    finally:
        release.set()
        planner.join()
    (stall,) = monitor.summary()["longest_stalls"]
    # innermost first: the wait inside the threading module, then the planner's own function
    assert "threading.py" in stall["planner_at"].split(" < ")[0]
    assert (
        "tests/test_servo.py" in stall["planner_at"]
        and "a_long_planner_call" in stall["planner_at"]
    )
    assert thread_at(-1) == "(gone)"


def test_one_long_stall_is_as_many_late_cycles_as_the_slots_it_skipped():
    """A 200 ms stall at 4 ms is 50 missed setpoints: the safety stop's count, not one cycle."""
    monitor = DeadlineMonitor(0.004, max_late_cycles=50)
    monitor.cycle(0.150)  # 37 slots skipped: 38 late in a row, the arm rides it out
    monitor.cycle(0.0)
    assert monitor.summary()["late_cycles"] == 38 and monitor.in_a_row == 0
    with pytest.raises(DeadlineMissed, match="for 51 slots in a row"):
        monitor.cycle(0.201)


def test_a_realtime_run_completes_and_reports_its_servo(project):
    from tests.jobs import short_job

    job = short_job(project, max_updates=3, tables=REALTIME)
    outcome = run_job(job, out=project / "run", progress=False)
    assert outcome.results.status == "complete"
    servo = outcome.results.stats["servo"]
    assert servo["realtime"] and servo["period_ms"] == 1.0 and servo["cycles"] > 1000
    assert servo["scheduling"].startswith(("SCHED_FIFO 50", "normal (SCHED_FIFO 50 refused"))
    assert servo["servo_process"] is True  # the loop in a process of its own
    for key in ("jitter_p50_ms", "jitter_p99_ms", "jitter_max_ms", "late_cycles", "planner_wait_s"):
        assert key in servo
    assert servo["work_p50_ms"] <= servo["work_p99_ms"] <= servo["work_max_ms"]
    assert "round_trip_p50_ms" not in servo  # the simulator has no link to the controller
    assert set(servo["planner_wait_by_policy_s"]) <= {"approach", "slide", "global", "recontact"}
    assert not any(t.name == "metrology-servo" for t in threading.enumerate())
    clock = run_job(
        short_job(project, max_updates=3, tables={"cell": {"realtime": False}}),
        out=project / "clock",
        progress=False,
    )
    assert clock.results.stats["servo"] == {"realtime": False, "period_ms": 1.0}


def test_ctrl_c_in_real_time_stops_the_control_thread_and_the_run_resumes(project, monkeypatch):
    """Ctrl-C reaches the planner's thread while it waits for the control thread (0.3 s after
    the second checkpoint): the motion is withdrawn, the control thread stops with the
    exploration, and the run resumes from its checkpoint to the end."""
    from metrology.run.runner import Run
    from tests.jobs import ctrl_c_after_checkpoint, short_job

    job = short_job(project, max_updates=6, tables=REALTIME)
    run = project / "run"
    with ctrl_c_after_checkpoint(monkeypatch, 2) as real, pytest.raises(KeyboardInterrupt):
        run_job(job, out=run, progress=False)
    assert not any(t.name == "metrology-servo" for t in threading.enumerate())
    assert int(np.load(run / "checkpoint.npz")["updates"]) == 2
    monkeypatch.setattr(Run, "_checkpoint", real)
    outcome = run_job(job, resume=run, progress=False)
    assert outcome.results.status == "complete" and outcome.results.stats["updates"] == 6
