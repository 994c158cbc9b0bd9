"""The servo process of a real-time run: the control loop (`servo.ServoLoop`), the smoother, the
safety layer and the cell's driver in a process of their own, so that no lock of the planner's
interpreter (its GIL) is ever between the loop and its period.

In one process, the GIL was shared by the control thread, the planner's thread (the GP's Python
between its kernels) and the xArm SDK's own threads (its reply reader once a cycle, its report
thread polling every millisecond): each setpoint's round trip handed the GIL on twice, and
75-80 % of the late cycles over the emulator followed a cycle whose round trip overran
(BENCHMARKS.md, 2026-12-23). Here the planner's process holds the GP and the explorer; the servo
process holds the cell and the loop, and its main thread only relays:

- the planner hands it one motion at a time over a socket (`ServoProcess.run`: the smoother's
  target as data, `motion.Aim`; the cycles; the `until` as data, `motion.ForceAbove`) and gets
  the motion's cycles back (`MotionChunk`), or the fault that ended it with the cycles before it;
- the loop publishes each cycle's arm time, setpoint and reported position in a shared page
  (`SLOTS` doubles of an mmap'd file both processes map), which the planner reads while a motion
  runs (the arm time of a run, the I++ DME server's on-move reports), and the planner stops a
  motion through a flag in the same page (an AbortE, a Ctrl-C): the loop sees it at its next
  cycle and brakes, as it would on a contact.

What the loop does between two motions (brakes along its path and holds), its deadline monitor and
its safety stops are the control thread's, unchanged (`servo.py`). The servo process ignores
Ctrl-C (the planner's: it stops the motion, then closes the process), stops the arm and closes
the cell on SIGTERM, and when the planner's end of the socket closes — the planner killed — it
stops the arm after the motion it is running (each motion ends by itself: its cycles, a contact,
or its timeout). Its log lines come to the planner's log over the socket.

POSIX only (an inherited socket and file descriptor); on another system the control loop runs as a
thread of the planner's process, and says so.
"""

from __future__ import annotations

import logging
import mmap
import os
import pickle
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from metrology.cell import Cell, Wrench
from metrology.cell.factory import open_cell
from metrology.config import Job
from metrology.control.chunks import MotionChunk
from metrology.control.motion import (
    Aim,
    MotionController,
    SpikeFilter,
    WrenchCompensator,
    open_motion,
)
from metrology.control.servo import ServoLoop
from metrology.errors import CellError

if TYPE_CHECKING:
    import trimesh

    from metrology.cell.kinematics import ArmModel

# the shared page: doubles at these offsets
T_S, SETPOINT, REPORTED, STOP = 0, slice(1, 4), slice(4, 7), 7
SLOTS = 8
OPEN_TIMEOUT_S = 120.0  # start, imports, the controller's connection and the tare
CLOSE_TIMEOUT_S = 15.0
POLL_S = 0.01  # the planner's wait for a motion looks at its abort this often
SERVO_PROCESS = os.name == "posix"  # an inherited socket and file descriptor

log = logging.getLogger(__name__)


def open_controlled_cell(
    job: Job,
    start_mm: np.ndarray,
    rng: np.random.Generator,
    mesh: trimesh.Trimesh | None,
    arm_model: ArmModel | None = None,
    compensator: WrenchCompensator | None = None,
) -> MotionController:
    """The job's cell with the probe at `start_mm` and the MotionController that drives it (its
    `cell`): on the arm clock, both here (`open_cell` + `open_motion`; the cell closed again if
    the motion cannot open); with `[cell] realtime`, the cell and its control loop in a servo
    process (`open_servo_process`). What a run and the I++ DME server open."""
    if job.cell.realtime:
        return open_servo_process(job, start_mm, rng, mesh, arm_model, compensator)
    return _open_here(job, start_mm, rng, mesh, arm_model, compensator, loop=False)


def _open_here(
    job: Job,
    start_mm: np.ndarray,
    rng: np.random.Generator,
    mesh: trimesh.Trimesh | None,
    arm_model: ArmModel | None,
    compensator: WrenchCompensator | None,
    loop: bool,
) -> MotionController:
    """The cell and its MotionController in this process (with `loop`, its control loop started
    as a thread here); the cell closed again if the rest cannot open."""
    cell = open_cell(job, start_mm, rng, mesh, arm_model=arm_model)
    try:
        mc = open_motion(job, cell, start_mm, compensator=compensator)
        if loop:
            mc.start_realtime(job.motion.max_late_cycles, job.motion.servo_priority)
    except BaseException:
        cell.close()
        raise
    return mc


def open_servo_process(
    job: Job,
    start_mm: np.ndarray,
    rng: np.random.Generator,
    mesh: trimesh.Trimesh | None,
    arm_model: ArmModel | None = None,
    compensator: WrenchCompensator | None = None,
) -> MotionController:
    """The job's cell opened in a servo process of its own, its control loop running there at
    the cell's period, and the planner's MotionController for it: `open_cell` + `open_motion` +
    `start_realtime` of one process, with the loop in another. Its `cell` stands for the cell
    there (arm time, reported position, description); a fault opening it is raised here."""
    if not SERVO_PROCESS:
        log.warning(
            "the servo loop runs as a thread of the planner's process (no servo process on %s)",
            sys.platform,
        )
        return _open_here(job, start_mm, rng, mesh, arm_model, compensator, loop=True)
    process = ServoProcess(
        {
            "job": job,
            "start_mm": np.asarray(start_mm, dtype=np.float64),
            "rng": rng.spawn(1)[0],  # the cell's noise: a stream of its own
            "mesh": mesh if job.cell.backend == "sim" else None,
            "arm_model": arm_model,
            "compensator": compensator,
        }
    )
    opened = process.opened
    probe, part = job.probe_spec, job.part
    mc = MotionController(
        ProcessCell(process),
        job.motion,
        part.workspace_min_mm,
        part.workspace_max_mm,
        opened["compensator"],
        start_mm=opened["setpoint"],
        # the filter runs there; this one keeps its counts (results.json's ft_samples, rejected)
        spike_filter=SpikeFilter(
            probe.stiffness_n_mm,
            job.motion.max_velocity_mm_s,
            opened["period_s"],
            job.motion.spike_margin_n,
        ),
        stylus_mm=(0.0, 0.0, probe.stylus_length_mm),
    )
    process.attach(mc)
    return mc


class ServoProcess:
    """The planner's end of a servo process: starts it, hands it motions, reads the shared page,
    closes it. `run` and `summary` have the control thread's signatures (`servo.ServoLoop`)."""

    def __init__(self, opening: dict[str, Any]):
        self._file = tempfile.TemporaryFile()
        self._file.truncate(mmap.PAGESIZE)
        self._page = mmap.mmap(self._file.fileno(), mmap.PAGESIZE)
        self.state = np.frombuffer(self._page, dtype=np.float64, count=SLOTS)
        ours, theirs = socket.socketpair()
        for end in (ours, theirs):  # a default socket timeout (the SDK's) would make them
            end.setblocking(True)  # non-blocking, which multiprocessing's Connection is not for
        self._conn = Connection(ours.detach())
        fds = (theirs.fileno(), self._file.fileno())
        # the planner's own metrology, wherever it was imported from (a checkout, a snapshot)
        root = str(Path(__file__).resolve().parents[2])
        path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
        self._child = subprocess.Popen(
            [sys.executable, "-m", "metrology.control.servo_process", *map(str, fds)],
            pass_fds=fds,
            stdin=subprocess.DEVNULL,
            env=os.environ | {"PYTHONPATH": path},
        )
        theirs.close()
        self.mc: MotionController | None = None
        self.period_s = float("nan")
        self.ft_out_of_order = 0
        self._figures: dict | None = None  # the loop's figures, once it closed
        self._unread = 0  # replies a Ctrl-C left in the socket
        self._closed = False
        try:
            self._conn.send(opening)
            kind, *body = self._reply(None, OPEN_TIMEOUT_S)
        except BaseException:
            self._end()
            raise
        if kind == "error":
            self._end()
            raise body[0]
        self.opened: dict[str, Any] = body[0]
        self.period_s = self.opened["period_s"]
        self.last_wrench: Wrench = self.opened["wrench"]
        self.ft_out_of_order = self.opened["ft_out_of_order"]

    def attach(self, mc: MotionController) -> None:
        """The planner's MotionController, kept in step with the loop's after every motion."""
        self.mc = mc
        mc.servo = self
        mc.wall_clock = None  # the loop keeps the period
        self._sync(self.opened)

    # --- the control thread's interface -------------------------------------------------

    def run(
        self,
        aim: Aim | None,
        cycles: int,
        until: Callable[[np.ndarray], bool] | None = None,
        stop_when_reached: bool = False,
    ) -> MotionChunk:
        """Hand the servo process a motion and wait for its cycles (`ServoLoop.run`). A fault
        there is raised here, its cycles kept in `MotionController.interrupted`."""
        assert self.mc is not None, "attach the MotionController first"
        self._drain()
        if self._closed:
            raise CellError("the servo process was closed: the cell is no longer driven")
        self.state[STOP] = 0.0
        self._conn.send(("run", aim, max(1, cycles), until, stop_when_reached))
        try:
            kind, *body = self._reply(getattr(until, "abort", None))
        except KeyboardInterrupt:  # Ctrl-C: the motion is withdrawn, the arm brakes and holds
            self.state[STOP] = 1.0
            self._unread += 1
            raise
        if kind == "done":
            chunk, state = body
            self._sync(state)
            return chunk
        exc, interrupted, state = body
        self._sync(state)
        self.mc.interrupted = interrupted
        raise exc

    def reported_now(self) -> np.ndarray:
        """Where the arm said it was at the loop's last cycle (mm), while a motion runs."""
        return self.state[REPORTED].copy()

    def summary(self) -> dict:
        """The loop's figures for results.json (`ServoLoop.summary`): asked of the process while
        it runs, kept from its close after."""
        if self._figures is not None:
            return self._figures | {"servo_process": True}
        return self._ask(("figures", False)) | {"servo_process": True}

    def restart_figures(self) -> dict:
        """The loop's figures so far, and a fresh deadline monitor from now (bench/realtime.py's
        idle and loaded phases)."""
        return self._ask(("figures", True))

    def close(self) -> None:
        """Stop the loop and close the cell there, keep the loop's figures, end the process."""
        if self._closed:
            return
        self._closed = True
        try:
            self._drain()
            self._conn.send(("close",))
            kind, *body = self._reply(None, CLOSE_TIMEOUT_S)
            if kind == "closed":
                self._figures, self.ft_out_of_order = body
        except (OSError, EOFError, CellError) as exc:
            log.warning("the servo process did not close cleanly: %s", exc)
        finally:
            self._end()

    # --- the socket ------------------------------------------------------------------------

    def _ask(self, message: tuple) -> dict:
        self._drain()
        if self._closed:
            raise CellError("the servo process was closed")
        self._conn.send(message)
        return self._reply(None, CLOSE_TIMEOUT_S)[1]

    def _reply(self, abort: threading.Event | None, timeout_s: float | None = None) -> tuple:
        """The process's next reply (its log lines re-logged here on the way): a motion's end, or
        a fault's; an abort set meanwhile stops the motion there; a process that ended without
        a reply is a CellError."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            if self._conn.poll(POLL_S):
                try:
                    message = self._conn.recv()
                except EOFError:
                    message = None
                if message is None:
                    raise self._gone()
                if message[0] == "log":
                    _, name, level, text = message
                    logging.getLogger(name).log(level, "%s", text)
                    continue
                return message
            if abort is not None and abort.is_set():
                self.state[STOP] = 1.0
            if self._child.poll() is not None:
                raise self._gone()
            if deadline is not None and time.monotonic() > deadline:
                raise CellError(f"the servo process did not answer in {timeout_s:g} s")

    def _drain(self) -> None:
        """Read the replies of motions a Ctrl-C withdrew (they end at the loop's next cycle)."""
        while self._unread:
            self._unread -= 1
            kind, *body = self._reply(None, CLOSE_TIMEOUT_S)
            if kind in ("done", "fault"):
                self._sync(body[-1])

    def _gone(self) -> CellError:
        code = self._child.poll()
        self._closed = True
        return CellError(
            "the servo process ended without a word"
            + (f" (exit code {code})" if code is not None else "")
            + ": the arm is no longer driven; the motion it ran is lost, the run is resumable"
        )

    def _sync(self, state: dict) -> None:
        """The loop's MotionController state after a motion, into the planner's."""
        mc = self.mc
        if mc is None:
            return
        mc.setpoint = state["setpoint"]
        mc.target = state["target"]
        mc.reported_mm = state["reported_mm"]
        mc.out_of_order = state["out_of_order"]
        if mc.spikes is not None:
            mc.spikes.samples, mc.spikes.rejected = state["spikes"]
        self.ft_out_of_order = state["ft_out_of_order"]
        self.last_wrench = state["wrench"]

    def _end(self) -> None:
        self._closed = True
        try:
            self._child.wait(CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            log.warning("the servo process did not end: killed")
            self._child.kill()
            self._child.wait()
        self._conn.close()


class ProcessCell(Cell):
    """The planner's stand-in for a cell its servo process drives: the arm time and the reported
    position from the shared page, the description and the orientation from its opening. Every
    motion goes through the MotionController; a command here is a mistake."""

    realtime = True

    def __init__(self, process: ServoProcess):
        self.process = process
        self._pose = np.asarray(process.opened["pose"], dtype=np.float64)

    @property
    def control_period_s(self) -> float:
        return self.process.period_s

    @property
    def time_s(self) -> float:
        return float(self.process.state[T_S])

    def read_pose(self) -> np.ndarray:
        pose = self._pose.copy()
        pose[:3, 3] = self.process.state[REPORTED]
        return pose

    def read_wrench(self) -> Wrench:
        """The last F/T sample the loop read (at the last motion's end)."""
        return self.process.last_wrench

    def command(self, position_mm: np.ndarray) -> None:
        raise CellError("this cell is driven by its servo process: move it through its motion")

    def stop(self) -> None:
        self.process.close()

    def describe(self) -> str:
        return self.process.opened["description"]

    def ft_out_of_order(self) -> int:
        return self.process.ft_out_of_order


# --- the servo process itself ---------------------------------------------------------------


class _Sender:
    """The process's end of the socket, for the relay and for log lines from any thread."""

    def __init__(self, conn: Connection):
        self.conn = conn
        self._lock = threading.Lock()

    def send(self, message: tuple) -> None:
        with self._lock:
            self.conn.send(message)


class _LogToPlanner(logging.Handler):
    def __init__(self, sender: _Sender):
        super().__init__(logging.INFO)
        self.sender = sender

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.sender.send(("log", record.name, record.levelno, record.getMessage()))
        except Exception:  # noqa: BLE001 - the planner is gone: nobody to tell
            pass


class _StopOrUntil:
    """A motion's `until`, or the planner's stop flag in the shared page."""

    def __init__(self, until: Callable[[np.ndarray], bool] | None, state: np.ndarray):
        self.until, self.state = until, state

    def __call__(self, force: np.ndarray) -> bool:
        if self.state[STOP] != 0.0:
            return True
        return self.until is not None and bool(self.until(force))


def _portable(exc: BaseException) -> BaseException:
    """The exception as the planner can unpickle it (an unexpected one with its traceback)."""
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:  # noqa: BLE001 - whatever does not travel becomes a CellError
        return CellError(f"in the servo process: {type(exc).__name__}: {exc}")
    if not isinstance(exc, Exception) or type(exc).__module__.startswith("metrology"):
        return exc
    return RuntimeError(
        "in the servo process:\n" + "".join(traceback.format_exception(exc)).rstrip()
    )


def _state(mc: MotionController) -> dict:
    spikes = mc.spikes
    return {
        "setpoint": mc.setpoint.copy(),
        "target": mc.target.copy(),
        "reported_mm": np.array(mc.reported_mm, dtype=np.float64),
        "out_of_order": mc.out_of_order,
        "spikes": (spikes.samples, spikes.rejected) if spikes is not None else (0, 0),
        "ft_out_of_order": mc.cell.ft_out_of_order(),
        "wrench": mc._last_sample,
    }


def serve(sender: _Sender, state: np.ndarray, opening: dict) -> int:
    """The servo process: open the cell and its loop, then relay the planner's motions until it
    closes it (or its end of the socket closes)."""
    job: Job = opening["job"]
    try:
        cell = open_cell(
            job, opening["start_mm"], opening["rng"], opening["mesh"], opening["arm_model"]
        )
    except BaseException as exc:  # noqa: BLE001 - every fault goes to the planner
        sender.send(("error", _portable(exc)))
        return 1
    try:
        mc = open_motion(job, cell, opening["start_mm"], compensator=opening["compensator"])
        mc.start_realtime(job.motion.max_late_cycles, job.motion.servo_priority)
    except BaseException as exc:  # noqa: BLE001
        cell.close()
        sender.send(("error", _portable(exc)))
        return 1
    servo = mc.servo
    assert isinstance(servo, ServoLoop)
    servo.monitor.where = lambda: "(the planner: its own process)"

    def publish() -> None:
        state[T_S] = cell.time_s
        state[SETPOINT] = mc.setpoint
        state[REPORTED] = mc.reported_mm

    publish()
    servo.on_cycle = publish
    orphaned = False
    sender.send(
        (
            "opened",
            {
                "description": cell.describe(),
                "package": str(Path(__file__).resolve().parents[1]),  # the metrology it runs
                "period_s": cell.control_period_s,
                "pose": cell.read_pose(),
                "compensator": mc.compensator,
                **_state(mc),
            },
        )
    )
    try:
        while True:
            try:
                message = sender.conn.recv()
            except EOFError:  # the planner is gone: nobody to log to but stderr
                orphaned = True
                break
            if message[0] == "run":
                _, aim, cycles, until, stop_when_reached = message
                if aim is not None:  # the planner's target (a contact's brake moves it here)
                    mc.target = np.array(aim.position_mm, dtype=np.float64)
                try:
                    chunk = servo.run(aim, cycles, _StopOrUntil(until, state), stop_when_reached)
                except Exception as exc:  # noqa: BLE001 - a SIGTERM's SystemExit ends the process
                    sender.send(("fault", _portable(exc), mc.interrupted, _state(mc)))
                else:
                    sender.send(("done", chunk, _state(mc)))
            elif message[0] == "figures":
                sender.send(("figures", servo.restart_figures() if message[1] else servo.summary()))
            else:  # close
                break
    finally:
        mc.close()
        figures, out_of_order = servo.summary(), cell.ft_out_of_order()
        cell.close()
        if orphaned:
            print(
                "metrology servo process: the planner's end closed (the planner ended without "
                "closing it): the arm is stopped and the cell closed",
                file=sys.stderr,
                flush=True,
            )
        else:
            try:
                sender.send(("closed", figures, out_of_order))
            except OSError:  # the planner went meanwhile
                pass
    return 0


def main(argv: list[str]) -> int:
    """`python -m metrology.control.servo_process SOCKET_FD PAGE_FD` (ServoProcess starts it)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the planner's Ctrl-C: it stops the motion

    def terminate(signum, frame):
        raise SystemExit(128 + signum)  # the relay's finally stops the arm and closes the cell

    signal.signal(signal.SIGTERM, terminate)
    conn_fd, page_fd = map(int, argv)
    os.set_blocking(conn_fd, True)
    sender = _Sender(Connection(conn_fd))
    page = mmap.mmap(page_fd, mmap.PAGESIZE)
    state = np.frombuffer(page, dtype=np.float64, count=SLOTS)
    root = logging.getLogger()
    root.addHandler(_LogToPlanner(sender))
    root.setLevel(logging.INFO)
    try:
        opening = sender.conn.recv()
    except EOFError:
        return 1
    return serve(sender, state, opening)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
