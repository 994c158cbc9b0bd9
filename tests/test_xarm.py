"""The xArm backend over its emulator (issue 17): UFACTORY's unmodified SDK talks to
`metrology.emulate`'s controller (and an ATI Net F/T) on a loopback address, with the simulator's
physics behind them. The cell contract, whole runs, and the faults a real cell has: a controller
error, a dropped connection, a silent F/T, a late planner, Ctrl-C. Each emulator gets its own
127.x.y.z address (the SDK reads its real-time report from port 30003 only); every test stops its
servers. Timings belong to bench/realtime.py."""

import random
import socket
import struct
import threading
import time

import numpy as np
import pytest

from metrology.cell import open_cell
from metrology.cli import main
from metrology.emulate import XArmEmulator
from metrology.errors import ConnectionLost, JobError
from metrology.run import run_job
from metrology.run.runner import Run, RunFailed
from tests.cell_contract import CellContract
from tests.jobs import after_checkpoint, ctrl_c_after_checkpoint, short_job

PERIOD = 0.004  # 250 Hz servo-Cartesian streaming


def loopback_address() -> str:
    """A loopback address whose port 30003 is free."""
    rng = random.Random(time.monotonic_ns())
    for _ in range(100):
        host = f"127.{rng.randint(1, 250)}.{rng.randint(1, 250)}.{rng.randint(2, 250)}"
        with socket.socket() as s:
            try:
                s.bind((host, 30003))
            except OSError:
                continue
        return host
    raise RuntimeError("no free loopback address for port 30003")


@pytest.fixture
def emulated(project):
    """make(ft, **exploration) -> (the demo job, short, on the xArm backend; its emulator)."""
    emulators = []

    def make(ft="xarm", **exploration):
        host = loopback_address()
        # behaviour, not timing: watchdogs a loaded CI machine (two workers on two cores, the
        # emulators' threads beside them) does not trip; the silent sensor still trips them
        motion = {"control_period_s": PERIOD, "ft_stale_s": 0.5, "max_late_cycles": 500}
        sim_job = short_job(project, tables={"motion": motion}, **exploration)
        emulator = XArmEmulator(sim_job, 0, ft, 0, 0, host).start()
        emulators.append(emulator)
        cell = {"backend": "xarm", "ft": ft, "xarm": {"host": host, "control_port": 0}}
        cell["xarm"]["control_port"] = emulator.control_port
        if ft == "netft":
            netft = emulator.netft
            cell["netft"] = {"host": host, "rdt_port": netft.rdt_port, "http_port": netft.http_port}
        return short_job(project, tables={"motion": motion, "cell": cell}, **exploration), emulator

    yield make
    for emulator in emulators:
        emulator.close()
    time.sleep(0.05)
    assert not any(t.name.startswith("xarm-emu") for t in threading.enumerate())


def _open(job):
    return open_cell(job, np.asarray(job.part.start_mm, dtype=np.float64), None, None)


class TestXArmCellContract(CellContract):
    @pytest.fixture(autouse=True)
    def _emulator(self, emulated):
        self.job, self.emulator = emulated()
        self.cells = []
        yield
        for cell in self.cells:
            cell.close()
        assert self.emulator.state == 4  # every cell left the arm stopped
        assert not self.emulator.unknown_registers  # the SDK asked only what the emulator serves

    def make_cell(self):
        self.cells.append(_open(self.job))
        return self.cells[-1]


def test_the_cell_opens_at_the_start_in_servo_mode_and_reads_the_sensor(emulated):
    job, emulator = emulated()
    cell = _open(job)
    try:
        start = np.asarray(job.part.start_mm)
        assert emulator.mode == 1 and emulator.state in (1, 2) and emulator.enabled
        assert emulator.tcp_offset[:3] == pytest.approx([0.0, 0.0, 120.0])  # the probe's stylus
        # moved in from 5 mm above, jerk-free; the arm's 0.05 mm repeatability shows in the pose.
        # The controller takes the last setpoint up at its next physics tick, which a loaded
        # machine may delay past the opening's return: wait for it (not a timing check)
        deadline = time.monotonic() + 2.0
        while np.abs(emulator.setpoint - start).max() > 1e-4 and time.monotonic() < deadline:
            time.sleep(PERIOD)
        np.testing.assert_allclose(emulator.setpoint, start, atol=1e-4)
        # and the report socket's next frame (100 Hz) brings it back, however late
        while np.abs(cell.read_pose()[:3, 3] - start).max() > 0.3 and time.monotonic() < deadline:
            time.sleep(PERIOD)
        np.testing.assert_allclose(cell.read_pose()[:3, 3], start, atol=0.3)
        np.testing.assert_allclose(cell.read_pose()[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-6)
        w = cell.read_wrench()  # the tool's weight and the bias, in N and N·mm
        assert 0.5 < np.linalg.norm(w.force_n) < 3.0 and np.isfinite(w.torque_nmm).all()
        assert cell.read_joints().shape == (6,)
    finally:
        cell.close()
    assert emulator.state == 4


def test_a_run_on_the_emulator_completes_and_the_arm_holds_for_a_late_planner(
    emulated, project, monkeypatch
):
    from metrology.gpis import ERGPIS

    job, emulator = emulated(max_updates=3)
    real = ERGPIS.update

    def slow(self, *args, **kwargs):  # an update that takes 0.3 s longer
        time.sleep(0.3)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(ERGPIS, "update", slow)
    outcome = run_job(job, out=project / "run", progress=False)
    assert outcome.results.status == "complete" and outcome.results.stats["updates"] == 3
    servo = outcome.results.stats["servo"]
    assert servo["realtime"] and servo["period_ms"] == 4.0
    assert servo["planner_wait_s"] >= 0.6  # the arm held through the slow updates
    # the link's round trips, each setpoint sent to the reply read, and each cycle's work
    trips = [servo[f"round_trip_{k}_ms"] for k in ("p50", "p99", "max")]
    assert 0 < trips[0] <= trips[1] <= trips[2] and servo["round_trips_over_period"] >= 0
    assert 0 < servo["work_p50_ms"] <= servo["work_max_ms"]
    assert 0 <= servo["late_after_overrun"] <= servo["late_cycles"]
    assert outcome.results.stats["contacts"] > 0
    assert emulator.servo_commands > 1000 and emulator.state == 4  # stopped when it ended
    assert not emulator.error_code
    cell = outcome.results.cell  # what the controller said: an emulator, so SIMULATED
    assert cell.startswith("xarm-emulated 127.") and "control box METROLOGY-EMU" in cell
    assert "firmware v2.5.0" in cell and "F/T xarm" in cell
    report = (project / "run" / "report.html").read_text(encoding="utf-8")
    assert 'id="simulated"' in report and "xarm-emulated" in report


FAULTS = [  # (fault, sensor, exit code: 5 a cell fault, 4 a safety stop, the message)
    ("error", "xarm", 5, r"C31: Collision Caused Abnormal Current"),
    ("drop", "xarm", 5, r"connection to the xArm controller .* was lost"),
    ("silent", "netft", 4, r"no fresh F/T sample"),
    ("silent", "xarm", 5, r"C18: Force Torque Sensor Communication Error"),
]


@pytest.mark.parametrize(("fault", "ft", "exit_code", "message"), FAULTS, ids=lambda v: str(v))
def test_a_fault_mid_run_stops_the_arm_keeps_the_data_and_the_run_resumes(
    emulated, project, monkeypatch, fault, ft, exit_code, message
):
    job, emulator = emulated(ft, max_updates=4)
    inject = {
        "error": lambda: emulator.raise_error(31),
        "drop": emulator.drop_connections,
        "silent": emulator.silence_ft,
    }[fault]
    real = after_checkpoint(monkeypatch, 2, inject)
    run = project / "run"
    with pytest.raises(RunFailed, match=message) as failed:
        run_job(job, out=run, progress=False)
    assert failed.value.exit_code == exit_code
    assert int(np.load(run / "checkpoint.npz")["updates"]) == 2  # nothing measured is lost
    assert emulator.state == 4 or fault == "drop"  # stopped (a dropped link: by the controller)
    monkeypatch.setattr(Run, "_checkpoint", real)
    if emulator.netft is not None:
        emulator.netft.silent = False  # the sensor's cable back in
    emulator._silent = False
    outcome = run_job(job, resume=run, progress=False)  # the cell clears the error at open
    assert outcome.results.status == "complete" and outcome.results.stats["updates"] == 4


def test_a_controller_error_exits_5_with_what_the_code_means(
    emulated, project, monkeypatch, capsys
):
    job, emulator = emulated(max_updates=3)
    after_checkpoint(monkeypatch, 1, lambda: emulator.raise_error(22))
    path = job.source
    code = main(["run", str(path), "--out", str(project / "run"), "--no-progress", "--db",
                 str(project / "r.sqlite")])  # fmt: skip
    assert code == 5
    assert "C22: Self-Collision Error" in capsys.readouterr().err


def test_ctrl_c_stops_the_arm_and_the_run_resumes(emulated, project, monkeypatch):
    job, emulator = emulated(max_updates=4)
    run = project / "run"
    with ctrl_c_after_checkpoint(monkeypatch, 2) as real, pytest.raises(KeyboardInterrupt):
        run_job(job, out=run, progress=False)
    assert emulator.state == 4  # the arm was stopped
    monkeypatch.setattr(Run, "_checkpoint", real)
    outcome = run_job(job, resume=run, progress=False)
    assert outcome.results.status == "complete" and outcome.results.stats["updates"] == 4


def test_a_net_ft_sample_out_of_order_is_dropped_and_counted(emulated):
    job, emulator = emulated("netft")
    cell = _open(job)
    try:
        emulator.netft.reorder_next = True
        deadline = time.monotonic() + 2.0
        while cell.ft_out_of_order() == 0 and time.monotonic() < deadline:
            cell.read_wrench()
            time.sleep(0.01)
        assert cell.ft_out_of_order() == 1
        w = cell.read_wrench()  # in N and N·mm, from counts per N and per N·m
        assert 0.5 < np.linalg.norm(w.force_n) < 3.0
    finally:
        cell.close()


def test_a_client_quiet_past_the_sdks_default_timeout_keeps_its_connection(project):
    """The SDK sets the process's default socket timeout to 1 s, which the emulator's accepted
    sockets inherited: a client quiet for a second (a loaded CI machine) lost its link (CI
    failure of 2026-12-17, `set_ft_sensor_enable` code 3 after "socket read failed")."""
    previous = socket.getdefaulttimeout()
    socket.setdefaulttimeout(0.2)
    try:
        host = loopback_address()
        with XArmEmulator(short_job(project), 0, "xarm", 0, 0, host) as emulator:
            with socket.create_connection((host, emulator.control_port), timeout=2.0) as client:
                client.sendall(struct.pack(">HHHB", 6, 2, 1, 13))  # GET_STATE: served
                assert client.recv(64)[:2] == struct.pack(">H", 6)
                time.sleep(0.5)  # then quiet for longer than the default timeout
                client.sendall(struct.pack(">HHHB", 7, 2, 1, 13))
                reply = client.recv(64)
    finally:
        socket.setdefaulttimeout(previous)
    assert reply[:4] == struct.pack(">HH", 7, 2) and reply[6] == 13 and reply[8] == 4


def test_while_setpoints_stream_the_report_waits_for_the_next_servo_reply(project):
    """The emulator's report (whose inverse kinematics holds the interpreter ~1 ms while the arm
    moves) goes out in the slack after a servo reply, not in the way of the next one's; with no
    setpoint for two periods it keeps its own 100 Hz clock."""
    period = 0.05
    job = short_job(project, tables={"motion": {"control_period_s": period}})
    emulator = XArmEmulator(job, 0, "xarm", 0, 0, loopback_address())
    try:
        began = time.perf_counter()
        emulator._in_slack()  # no setpoint yet: no wait
        assert time.perf_counter() - began < period
        emulator._servo_replied()
        sent = threading.Event()
        report = threading.Thread(target=lambda: (emulator._in_slack(), sent.set()))
        report.start()
        assert not sent.wait(0.02)  # streaming: it waits for the next reply...
        emulator._servo_replied()
        assert sent.wait(1.0)  # ...and goes out once it is sent
        report.join(1.0)
        time.sleep(2.5 * period)
        began = time.perf_counter()
        emulator._in_slack()  # the stream stopped: its own clock again
        assert time.perf_counter() - began < period
    finally:
        emulator.close()


@pytest.mark.parametrize("stop", ["SIGINT", "SIGTERM"])
def test_emulate_xarm_serves_until_ctrl_c_or_sigterm(project, stop):
    """`metrology emulate xarm` (the bench's controller, in its own process) says where it
    serves and the job settings that reach it; Ctrl-C, or SIGTERM (a service manager, `kill`),
    stops it cleanly. A shell's background job (CI's `... &`) starts with SIGINT ignored, and a
    Python started so leaves it ignored: the child gets Ctrl-C's default back, as a terminal's
    foreground process has it (without that, the Ctrl-C of this test never arrived in CI)."""
    import signal
    import subprocess
    import sys

    host = loopback_address()
    job = project / "jobs" / "demo.toml"
    proc = subprocess.Popen(
        [sys.executable, "-m", "metrology", "emulate", "xarm", "--host", host, "--port", "0"]
        + [str(job)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        said = [proc.stdout.readline()]
        assert f"xArm controller on {host}:" in said[0], said
        while "serving; Ctrl-C stops" not in said[-1]:
            said.append(proc.stdout.readline())
            assert said[-1], said  # it ended before serving
        assert any(f'[cell.xarm] host = "{host}"' in line for line in said)
        proc.send_signal(getattr(signal, stop))
        rest = proc.communicate(timeout=60)[0]
    finally:
        proc.kill()
    assert proc.returncode == 0 and "stopped after 0 servo setpoints" in rest, rest
    assert "its physics thread at most" in rest and "the slowest reply" in rest, rest


def test_no_controller_at_the_address_is_a_clear_error(project):
    host = loopback_address()
    with socket.socket() as s:
        s.bind((host, 0))
        port = s.getsockname()[1]  # nothing listens there
    job = short_job(project, tables={"cell": {"backend": "xarm", "xarm": {"host": host}}})
    job = job.model_copy(
        update={
            "cell": job.cell.model_copy(
                update={"xarm": job.cell.xarm.model_copy(update={"control_port": port})}
            )
        }  # fmt: skip
    ).bound(job.source, job.probe_spec)
    with pytest.raises(ConnectionLost, match=rf"cannot connect to the xArm controller at {host}"):
        _open(job)


def test_the_xarm_backend_is_always_real_time_and_netft_needs_an_address(project):
    with pytest.raises(JobError, match="realtime: a real arm does not wait"):
        short_job(project, tables={"cell": {"backend": "xarm", "realtime": False}})
    with pytest.raises(JobError, match="netft.host"):
        short_job(project, tables={"cell": {"backend": "xarm", "realtime": True, "ft": "netft"}})
    job = short_job(project, tables={"cell": {"backend": "xarm", "ft": "xarm", "realtime": True}})
    assert job.cell.realtime


def test_the_emulators_refuse_any_address_but_the_loopback(project):
    job = short_job(project)
    with pytest.raises(ValueError, match="loopback interface only"):
        XArmEmulator(job, 0, "xarm", 0, 0, "0.0.0.0")


def test_host_on_a_simulated_job_is_refused(project, capsys):
    short_job(project)
    assert main(["run", str(project / "jobs" / "demo.toml"), "--host", "10.0.0.5"]) == 1
    assert 'not "xarm"' in capsys.readouterr().err


def test_orient_turns_the_tool_where_it_stands(emulated):
    """What F/T calibration asks of the arm: a jerk-free turn at the current position."""
    from scipy.spatial.transform import Rotation

    job, emulator = emulated()
    cell = _open(job)
    try:
        before = emulator.setpoint.copy()
        for _ in range(40):  # the opening move's last setpoints may still be on their way
            time.sleep(0.05)
            if np.array_equal(emulator.setpoint, before):
                break
            before = emulator.setpoint.copy()
        turned = Rotation.from_euler("x", 15, degrees=True).as_matrix() @ np.diag([1.0, -1, -1])
        cell.orient(turned)
        deadline = time.monotonic() + 2.0  # the last setpoint is taken up at the next tick
        while np.abs(emulator.rotation - turned).max() > 1e-6 and time.monotonic() < deadline:
            time.sleep(PERIOD)
        np.testing.assert_allclose(emulator.rotation, turned, atol=1e-6)
        np.testing.assert_allclose(emulator.setpoint, before, atol=1e-4)  # it did not move
        np.testing.assert_allclose(cell.tool_rotation, turned, atol=1e-12)
    finally:
        cell.close()
