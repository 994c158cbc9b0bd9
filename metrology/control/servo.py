"""The control thread of a real-time run: the servo loop that streams ruckig setpoints to the cell
at its period, whatever the planner is doing, and the deadline monitor that watches it.

The planner thread (planning steps, GP queries and updates) hands the loop one motion at a time
(`ServoLoop.run`: aim the smoother, then n cycles, or until a contact, or until arrival) and waits
for its cycles. Between two motions, while the planner is late, the loop does what a careful
operator would: the smoother brakes to rest along the current motion (ruckig's velocity
interface), so the probe decelerates along its path, jerk-limited, and holds where it stops — in
contact at the contact force, without turning back (a sliding contact's friction never reverses)
and without extrapolating into the part. Those cycles are measured (the time the arm waited for
the planner) and lead the next motion's chunk, so the trace has every cycle the arm ran.

Each cycle's lateness against its slot on the period's grid is recorded; a cycle that starts
more than LATE_FRACTION of a period after its slot is late, and `max_late_cycles` late cycles in
a row stop the arm (DeadlineMissed, a safety stop). A cycle more than a period behind skips the
slots it missed (a real controller gets no burst of catch-up setpoints), and each slot skipped
counts as a late cycle: a stall of 200 ms at 4 ms is 50 late cycles in a row, not one. The
longest stalls are kept with the time they came and where the planner's thread was when the
loop got going again (its innermost frames: one long call holding the GIL shows there; a planner
found waiting for the loop says the stall was someone else's — the driver's threads, the
machine), for the run's figures.

torch and numpy release the GIL in their kernels; the planner's Python between them is cut into
slices of at most a quarter period while the loop runs (`sys.setswitchinterval`). (0.1 ms was
tried: a planner in pure Python then made none of the xArm backend's cycles late against 7.7 %
at 1 ms — `bench/realtime.py --xarm-load`'s last row — but OBJ.6 end to end over the emulator
went from 0.44 % to 1.54 % late and stopped on a stale F/T sample: more hand-overs of the GIL,
each a chance to land on a thread the OS then preempts. BENCHMARKS.md says more.) On Linux the
control thread runs under the real-time scheduler (SCHED_FIFO at `[motion] servo_priority`), so
it wakes at its slot and takes the GIL at the next switch instead of queueing behind the planner's
threads and the OS's; where that is not allowed (no root, no CAP_SYS_NICE) it runs at the normal
priority and says so.

Python's cyclic garbage collector stops every thread while it runs: a full collection over the
half a million objects a run holds took 150 ms (measured on OBJ.1 — a 37-slot stall at 4 ms).
The loop collects once and freezes what exists when it starts (`gc.freeze`: those objects are
left out of every later collection, which then walks only what the run made since), and
unfreezes them when it stops.
"""

from __future__ import annotations

import array
import gc
import logging
import os
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING

import numpy as np

from metrology.control.chunks import GrowingRows, MotionChunk
from metrology.errors import DeadlineMissed

if TYPE_CHECKING:
    from metrology.control.motion import Aim, MotionController

LATE_FRACTION = 0.5  # a cycle starting this much of a period after its slot is late
WAIT_POLL_S = 0.1  # the planner's wait wakes this often (Ctrl-C is seen within it)
SWITCH_FRACTION = 0.25  # the planner holds the GIL at most this much of a period at a time
JOIN_TIMEOUT_S = 5.0
STALLS = 5  # the longest stalls kept for the run's figures

log = logging.getLogger(__name__)


def realtime_priority(priority: int) -> str:
    """Put the calling thread under the real-time scheduler (SCHED_FIFO at `priority`, 1-99; 0
    leaves it alone) and say, in words, what it runs under — for the run's figures."""
    if priority == 0:
        return "normal ([motion] servo_priority = 0)"
    if not hasattr(os, "sched_setscheduler"):  # not Linux
        return f"normal (no real-time scheduler on {sys.platform})"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:  # EPERM: neither root nor CAP_SYS_NICE nor an rtprio limit
        log.warning(
            "the servo thread runs at normal priority: SCHED_FIFO %d was refused (%s). Run as "
            "root, grant the Python binary CAP_SYS_NICE (setcap cap_sys_nice+ep), or raise "
            "rtprio in /etc/security/limits.conf; expect more late cycles",
            priority,
            exc.strerror or exc,
        )
        return f"normal (SCHED_FIFO {priority} refused: {exc.strerror or exc})"
    return f"SCHED_FIFO {priority}"


def thread_at(ident: int, depth: int = 3) -> str:
    """Where a thread is now, as its innermost `depth` frames ("file:line function", innermost
    first, paths from the package or the library's folder)."""
    frame = sys._current_frames().get(ident)
    if frame is None:
        return "(gone)"
    out = []
    for summary in reversed(traceback.extract_stack(frame)[-depth:]):
        path = summary.filename.replace(os.sep, "/")
        short = path.split("/site-packages/")[-1] if "/site-packages/" in path else path
        if "/metrology/" in short:
            short = "metrology/" + short.rsplit("/metrology/", 1)[-1]
        out.append(f"{short}:{summary.lineno} {summary.name}")
    return " < ".join(out)


class WallClock:
    """Paces a caller's cycles at a real-time cell's period on the wall clock (the simulator's arm
    clock needs none): for the loops that drive a cell directly, outside a servo loop (a tare,
    a calibration pose, a motion before real time starts)."""

    def __init__(self, period_s: float):
        self.period_s = period_s
        self._slot: float | None = None

    @classmethod
    def of(cls, cell) -> WallClock | None:
        """The pacer a cell needs: None for one on the arm clock."""
        return cls(cell.control_period_s) if cell.realtime else None

    def wait(self) -> None:
        """Sleep to the next slot (a caller more than a period behind starts a new grid)."""
        now = time.perf_counter()
        if self._slot is None or now - self._slot > self.period_s:
            self._slot = now
            return
        self._slot += self.period_s
        delay = self._slot - now
        if delay > 0:
            time.sleep(delay)


class DeadlineMonitor:
    """Every servo cycle's lateness (s) against its slot: p50/p99/max, late cycles (a cycle that
    starts late, and each slot a stall skipped), the longest stalls, and a safety stop after
    `max_late_cycles` late cycles in a row.

    Where a late cycle's time went: after a cycle that overran its slot (its own work — the
    cell's round trip, the smoother — took the period), or after one that ended in time and
    slept, its thread waking late (no core, or the GIL held by another thread); and each cycle's
    work, from its start to the end of its command, for the same figures."""

    def __init__(self, period_s: float, max_late_cycles: int):
        self.period_s = period_s
        self.max_late_cycles = max_late_cycles
        self.lateness = array.array("d")  # 8 bytes a cycle: 2.4 M cycles on OBJ.6
        self.late = 0
        self.skipped = 0  # slots no cycle ran in (a stall longer than a period)
        self.in_a_row = 0
        self.longest_run = 0
        # the longest, ≤ STALLS: (lateness s, at s, where the planner's thread was)
        self.stalls: list[tuple[float, float, str]] = []
        self.where: Callable[[], str] | None = None  # where the planner's thread is now
        self.work = array.array("d")  # each cycle's work (s): its start to its command's end
        self.late_after_overrun = 0  # late cycles whose previous cycle ran past this one's slot
        self._started = time.perf_counter()

    def cycle(self, lateness_s: float, overran: bool = False) -> None:
        """One cycle's lateness (overran: the cycle before it ended after this one's slot, so
        it never slept); raises DeadlineMissed when too many in a row were late (each slot a
        stall skipped counts as one)."""
        self.lateness.append(lateness_s)
        if lateness_s > LATE_FRACTION * self.period_s:
            self.late_after_overrun += int(overran)
            skipped = int(lateness_s // self.period_s)
            self.skipped += skipped
            self.late += 1 + skipped
            self.in_a_row += 1 + skipped
            self.longest_run = max(self.longest_run, self.in_a_row)
            if len(self.stalls) < STALLS or lateness_s > self.stalls[-1][0]:
                at = time.perf_counter() - self._started
                where = self.where() if self.where is not None else ""
                self.stalls = sorted([*self.stalls, (lateness_s, at, where)], reverse=True)
                del self.stalls[STALLS:]
            if self.in_a_row >= self.max_late_cycles:
                raise DeadlineMissed(
                    f"the servo loop missed its {self.period_s * 1000:g} ms period for "
                    f"{self.in_a_row} slots in a row (cycles late or skipped; the last "
                    f"{lateness_s * 1000:.1f} ms late; "
                    f"[motion] max_late_cycles = {self.max_late_cycles}): the arm was stopped. "
                    "A machine this busy cannot hold the period: close other work, or lengthen "
                    "[motion] control_period_s"
                )
        else:
            self.in_a_row = 0

    def worked(self, seconds: float) -> None:
        """One cycle's work, from its start to the end of its command."""
        self.work.append(seconds)

    def summary(self) -> dict:
        """The figures results.json keeps: cycles, jitter percentiles (ms), late cycles."""
        late = np.maximum(np.frombuffer(self.lateness, dtype=np.float64), 0.0) * 1000.0
        if not len(late):
            return {"cycles": 0}
        return {
            "cycles": len(late),
            "slots": len(late) + self.skipped,  # the period's grid: cycles run and slots skipped
            "jitter_p50_ms": round(float(np.percentile(late, 50)), 4),
            "jitter_p99_ms": round(float(np.percentile(late, 99)), 4),
            "jitter_max_ms": round(float(late.max()), 4),
            "late_cycles": self.late,
            # of the late cycles run (late_cycles less skipped_slots): after a cycle that
            # overran; the others after a sleep that woke late
            "late_after_overrun": self.late_after_overrun,
            "skipped_slots": self.skipped,
            "late_in_a_row_max": self.longest_run,
            "longest_stalls": [
                {"late_ms": round(lateness * 1000, 2), "at_s": round(at, 2), "planner_at": where}
                for lateness, at, where in self.stalls
            ],
            **_percentiles_ms("work", self.work),
        }


def _percentiles_ms(name: str, seconds: array.array) -> dict:
    """p50/p99/max (ms) of a series of durations, as `{name}_p50_ms` …; empty when it is."""
    ms = np.frombuffer(seconds, dtype=np.float64) * 1000.0
    if not len(ms):
        return {}
    p50, p99 = np.percentile(ms, [50, 99])
    return {
        f"{name}_p50_ms": round(float(p50), 4),
        f"{name}_p99_ms": round(float(p99), 4),
        f"{name}_max_ms": round(float(ms.max()), 4),
    }


@dataclass
class _Request:
    """One motion the planner hands the loop."""

    aim: Aim | None  # the smoother's new target, set in the loop's cycle
    cycles: int
    until: Callable[[np.ndarray], bool] | None
    stop_when_reached: bool
    rows: GrowingRows
    done_cycles: int = 0
    started: bool = False
    done: bool = False
    waited_s: float = 0.0  # the arm held, waiting for the planner, before this motion
    held: int = 0  # ... for this many cycles, which lead the motion's rows


class ServoLoop:
    """The control thread: one cycle of `MotionController` per period of the cell, paced at wall
    time; the planner thread hands it motions through `run`."""

    def __init__(self, motion: MotionController, max_late_cycles: int, priority: int = 0):
        self.mc = motion
        self.period_s = motion.cell.control_period_s
        self.priority = priority
        self.scheduling = "not started"  # what the control thread runs under, once it runs
        self.monitor = DeadlineMonitor(self.period_s, max_late_cycles)
        self.monitor.where = partial(thread_at, threading.get_ident())  # the planner's thread
        self.waited_s = 0.0  # the whole run's time holding for the planner
        self._cv = threading.Condition()
        self._request: _Request | None = None
        self._idle = GrowingRows()
        self._pending_wait_s = 0.0
        self._holding = False
        self._error: BaseException | None = None
        self._running = True
        self._slot = 0.0
        self._overran = False  # the last cycle ended after the next one's slot (it never slept)
        self.on_cycle: Callable[[], None] | None = None  # told after each cycle (the servo process)
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch, self.period_s * SWITCH_FRACTION))
        gc.collect()  # before the loop runs: what is garbage now costs no stall later
        gc.freeze()
        motion.pace = self._next_slot  # the safety layer's retraction keeps the period too
        self._thread = threading.Thread(target=self._loop, name="metrology-servo", daemon=True)
        self._thread.start()

    # --- the planner's side ------------------------------------------------------------

    def run(
        self,
        aim: Aim | None,
        cycles: int,
        until: Callable[[np.ndarray], bool] | None = None,
        stop_when_reached: bool = False,
    ) -> MotionChunk:
        """Hand the loop a motion and wait for its cycles: `aim` (the smoother's new target) is
        applied in the loop's next cycle, then `cycles` cycles run, fewer when until(force) or
        (stop_when_reached) arrival ends it. A fault in the loop is raised here, its cycles kept
        in `MotionController.interrupted`."""
        request = _Request(aim, max(1, cycles), until, stop_when_reached, GrowingRows())
        with self._cv:
            self._raise_failure(request)
            self._request = request
            self._cv.notify_all()
            try:
                while not request.done and self._error is None:
                    self._cv.wait(WAIT_POLL_S)
            except BaseException:  # Ctrl-C: the motion is withdrawn, the arm holds
                if self._request is request:
                    self._request = None
                raise
            self._raise_failure(request)
        return request.rows.chunk(request.waited_s, request.held)

    def _raise_failure(self, request: _Request) -> None:
        if self._error is not None:
            request.rows.take(self._idle)
            self.mc.interrupted = request.rows.chunk(request.waited_s)
            raise self._error

    def close(self) -> None:
        """Stop the loop (the cell's motion stops with it) and wait for its thread."""
        with self._cv:
            self._running = False
            self._cv.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(JOIN_TIMEOUT_S)
        sys.setswitchinterval(self._switch)
        gc.unfreeze()
        self.mc.pace = None

    def restart_figures(self) -> dict:
        """The figures so far, and a fresh deadline monitor from now (bench/realtime.py's idle
        and loaded phases)."""
        out = self.summary()
        where = self.monitor.where
        self.monitor = DeadlineMonitor(self.period_s, self.monitor.max_late_cycles)
        self.monitor.where = where
        return out

    def reported_now(self) -> np.ndarray:
        """Where the arm said it was at the loop's last cycle (mm), while a motion runs."""
        return np.array(self.mc.reported_mm, dtype=np.float64)

    def summary(self) -> dict:
        """The servo figures of results.json's stats."""
        return {
            "realtime": True,
            "period_ms": round(self.period_s * 1000, 6),
            "scheduling": self.scheduling,
            "servo_process": False,  # a thread of the planner's process (ServoProcess: True)
            **self.monitor.summary(),
            **self.mc.cell.link_figures(),
            "planner_wait_s": round(self.waited_s, 3),
        }

    # --- the control thread --------------------------------------------------------------

    def _loop(self) -> None:
        self.scheduling = realtime_priority(self.priority)
        self.mc.rearm_stale_watchdog()
        self._slot = time.perf_counter()
        try:
            while self._running:
                start = time.perf_counter()
                lateness = start - self._slot
                self.monitor.cycle(lateness, self._overran)
                if lateness > self.period_s:  # the slots it missed are gone: take the current one
                    self._slot += np.floor(lateness / self.period_s) * self.period_s
                with self._cv:
                    if not self._running:
                        break
                    self._cycle()
                if self.on_cycle is not None:
                    self.on_cycle()
                self.monitor.worked(time.perf_counter() - start)
                self._next_slot()
        except BaseException as exc:  # noqa: BLE001 - every fault goes to the planner's thread
            try:
                self.mc.cell.stop()  # no further setpoint reaches the arm
            except Exception:  # noqa: BLE001 - the first fault is the one to report
                pass
            with self._cv:
                self._error = exc
                self._cv.notify_all()

    def _next_slot(self) -> None:
        """Sleep to the next slot on the period's grid."""
        self._slot += self.period_s
        delay = self._slot - time.perf_counter()
        self._overran = bool(delay <= 0)
        if delay > 0:
            time.sleep(delay)

    def _cycle(self) -> None:
        """One control cycle (the condition's lock held): the motion's, or a hold while the
        planner is late."""
        mc, request = self.mc, self._request
        if request is None:
            if not self._holding:  # decelerate along the path and hold where it stops
                mc.smoother.brake_along_path()
                self._holding = True
            mc.cycle(self._idle)
            self._pending_wait_s += self.period_s
            return
        if not request.started:
            if request.aim is not None:
                mc.smoother.set_target(*request.aim)
            request.started, self._holding = True, False
            request.waited_s, self._pending_wait_s = self._pending_wait_s, 0.0
            self.waited_s += request.waited_s
            request.held = len(self._idle.t)
            request.rows.take(self._idle)  # the held cycles lead the motion's chunk
        force = mc.cycle(request.rows)
        request.done_cycles += 1
        if request.until is not None and request.until(force):
            mc.brake()
            self._finish(request)
        elif request.stop_when_reached and mc.smoother.at_rest_on_target():
            self._finish(request)
        elif request.done_cycles >= request.cycles:
            self._finish(request)

    def _finish(self, request: _Request) -> None:
        request.done = True
        self._request = None
        self._cv.notify_all()
