"""control.servo_process: a real-time run's control loop, smoother, safety layer and cell in a
process of their own. What the loop does is test_servo.py's; here, that the planner's side of it
behaves as the loop in its own process did: motions come back whole, the state crosses, a fault
keeps its cycles, an abort stops a motion, and the arm is stopped when the planner dies."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from metrology.control import ForceAbove, hybrid_step_mm, open_servo_process
from metrology.control.servo_process import ProcessCell
from metrology.errors import SafetyStop
from metrology.measure import reference_mesh
from tests.jobs import short_job, write_job

pytestmark = pytest.mark.xdist_group("servo")  # real-time loops, with test_servo's
REALTIME = {"cell": {"realtime": True}, "motion": {"max_late_cycles": 1000}}


@pytest.fixture
def served(project):
    """The demo job's simulated cell (OBJ.1, a bore about the start) in a servo process."""
    job = short_job(project, tables=REALTIME)
    start = np.asarray(job.part.start_mm, dtype=np.float64)
    mc = open_servo_process(job, start, np.random.default_rng(0), reference_mesh(job.part))
    yield mc, start
    mc.close()


def test_motions_run_in_the_servo_process_and_come_back_whole(served):
    mc, start = served
    assert isinstance(mc.cell, ProcessCell) and mc.cell.describe() == "sim"
    assert not any(t.name == "metrology-servo" for t in threading.enumerate())  # not here
    assert mc.servo.opened["pose"].shape == (4, 4)
    # the planner's own code there, wherever it came from (a checkout, a benchmark's snapshot)
    import metrology

    assert mc.servo.opened["package"] == str(Path(metrology.__file__).resolve().parent)
    t0 = mc.cell.time_s
    up = mc.move_to(start + [0.0, 0.0, 5.0], timeout_s=3.0)  # free space
    assert np.allclose(mc.setpoint, start + [0.0, 0.0, 5.0], atol=1e-6)
    assert np.array_equal(up.commanded_mm[-1], mc.setpoint)  # the loop's state, crossed over
    assert mc.cell.time_s > t0 + 0.1  # the arm's time, from the shared page
    assert np.allclose(mc.reported_now(), mc.reported_mm, atol=0.05)
    chunks = [mc.hybrid_step([2.0, 0.0, 0.0], 0.001) for _ in range(5)]
    t = np.concatenate([c.t_s for c in chunks])
    assert len(t) >= 5 * 9 and np.all(np.diff(t) > 0)  # every cycle, in order
    assert np.isclose(mc.target[0], start[0] + 5 * hybrid_step_mm([2.0, 0.0, 0.0], 0.001)[0])
    touch = mc.move_to(start + [0.0, 0.0, 5.0] + [34.0, 0.0, 0.0], until=ForceAbove(0.2))
    assert np.linalg.norm(touch.last_force_n) > 0.2  # the bore's wall, before the target
    assert mc.setpoint[0] < start[0] + 30.0
    figures = mc.servo_stats()
    assert figures["realtime"] and figures["servo_process"] and figures["cycles"] > 100


def test_an_abort_in_the_planner_stops_the_motion_there(served):
    mc, start = served
    abort = threading.Event()
    threading.Timer(0.3, abort.set).start()
    began = time.monotonic()
    chunk = mc.move_to(start + [0.0, 0.0, 7.0], until=ForceAbove(1e9, abort=abort), speed_mm_s=2.0)
    assert time.monotonic() - began < 2.0  # 3.5 s of motion at 2 mm/s, stopped after 0.3
    assert chunk.commanded_mm[-1, 2] < start[2] + 3.0
    after = mc.move_to(mc.setpoint + [0.0, 0.0, 0.5], timeout_s=2.0)  # the next runs on
    assert np.allclose(after.commanded_mm[-1], mc.setpoint)


def test_a_safety_stop_there_is_raised_here_with_its_cycles(served):
    mc, start = served
    with pytest.raises(SafetyStop, match="exceeded the limit"):
        mc.move_to(start + [34.0, 0.0, 0.0], timeout_s=10.0)  # through the bore's wall
    assert mc.interrupted is not None and len(mc.interrupted.t_s) > 10
    assert np.linalg.norm(mc.interrupted.force_n, axis=1).max() > 0.5
    with pytest.raises(SafetyStop):  # the loop stopped: the next motion says why again
        mc.move_to(start)


def test_off_posix_the_loop_is_a_thread_of_the_planner_s_process(project, monkeypatch, caplog):
    from metrology.control import servo_process

    monkeypatch.setattr(servo_process, "SERVO_PROCESS", False)
    job = short_job(project, tables=REALTIME)
    start = np.asarray(job.part.start_mm, dtype=np.float64)
    with caplog.at_level("WARNING", logger="metrology.control.servo_process"):
        mc = open_servo_process(job, start, np.random.default_rng(0), reference_mesh(job.part))
    try:
        assert "runs as a thread of the planner's process" in caplog.text
        assert any(t.name == "metrology-servo" for t in threading.enumerate())
        mc.move_to(start + [0.0, 0.0, 2.0], timeout_s=2.0)
        assert mc.servo_stats()["servo_process"] is False
    finally:
        mc.close()
        mc.cell.close()


def test_the_servo_process_needs_no_torch():
    code = "import sys, metrology.control.servo_process; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def _state(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return "gone"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_killed_planner_leaves_the_arm_stopped(project):
    """The planner killed (SIGKILL: nothing of its runs): the servo process sees its socket
    close, stops the arm, closes the cell and ends."""
    path = write_job(project, **REALTIME)
    code = (
        "import sys, time, numpy as np\n"
        "from metrology.config import load_job\n"
        "from metrology.control import open_servo_process\n"
        "from metrology.measure import reference_mesh\n"
        f"job = load_job({str(path)!r})\n"
        "mc = open_servo_process(job, np.asarray(job.part.start_mm, float),\n"
        "    np.random.default_rng(0), reference_mesh(job.part))\n"
        "print(mc.servo._child.pid, flush=True)\n"
        "time.sleep(120)\n"
    )
    planner = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert planner.stdout is not None
        pid = int(planner.stdout.readline())
        assert _state(pid) not in ("gone", "Z")
        os.kill(planner.pid, signal.SIGKILL)
        planner.wait(10)
        deadline = time.monotonic() + 30
        while _state(pid) not in ("gone", "Z") and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _state(pid) in ("gone", "Z")
        assert "the arm is stopped" in planner.stderr.read()
    finally:
        planner.kill()
        planner.wait()
