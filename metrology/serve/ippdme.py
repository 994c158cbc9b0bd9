"""An I++ DME server (VDMA 8722, the commands of I++ DME 1.4 listed in `HANDLERS`): CMM software
drives the cell over TCP as it would a CMM.

`Session` is the protocol's state machine for one client, apart from the socket: every line is
acknowledged (`&`) as it arrives; ordinary commands run in order on the session's worker thread,
each ending with `%` or an error; event commands (E tags: AbortE, GetErrStatusE, GetPropE,
OnMoveReportE) run at once on the reader's thread, ahead of the queue; an OnMoveReportE daemon
(`MoveReports`) sends the tip's position under its event tag while the arm moves. An error of
severity 2 or more in a session puts it in the error state: every command after it is answered
0514 until ClearAllErrors(). AbortE()
stops the running motion where it is, answers it and everything queued with 0006, and leaves the
session in the error state. A method the standard has and this server does not is refused with
0501 (unsupported command) — never a silent success.

`DmeServer` listens on a TCP port (1294 is the standard's; the loopback interface unless told
otherwise), serves one client's session at a time (a second client is told 0508 and closed),
and stops the arm when the client goes. Everything the session says and hears is written to its
directory: session.log (every line in and out, timed), points.csv (every measured point) and
trace.parquet (every motion's cycles, as a run's trace, with the tag of the command it ran for).
"""

from __future__ import annotations

import csv
import json
import logging
import queue
import re
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from metrology import __version__
from metrology.config import Job
from metrology.control import MotionController
from metrology.errors import MetrologyError
from metrology.files import atomic_write_text, utc_now
from metrology.outputs import write_session_report
from metrology.run import source_commit
from metrology.serve.csy import MACHINE, PART, ClientFrame, CsyStore, CsyTransformation
from metrology.serve.machine import SCAN_PLANE_GAIN, Aborted, Machine, Touch
from metrology.serve.protocol import (
    MAX_LINE,
    SERVER_TAG,
    Call,
    Command,
    DmeError,
    Name,
    Text,
    group,
    line_tag,
    number,
    parse_line,
    text,
)
from metrology.serve.trace import TRACE_EVERY, SessionTrace

DME_VERSION = "1.4"
DEFAULT_PORT = 1294
EVENT_METHODS = ("AbortE", "GetErrStatusE", "GetPropE", "OnMoveReportE")
# the methods that move the arm: while one runs, an OnMoveReportE daemon reports
MOTION_METHODS = ("Home", "GoTo", "PtMeas", "ScanOnLine", "ScanOnCircle", "ScanUnknownHint")
MOVE_REPORT_MIN_S = 0.1  # OnMoveReportE's Time(): no shorter (the standard's least)
MOVE_POLL_S = 0.02  # the daemon looks at the arm this often
ABORT_WAIT_S = 10.0  # AbortE waits this long for the running motion to stop before it answers
REPORTABLE = ("X", "Y", "Z", "IJK", "ER")  # what OnPtMeasReport / OnScanReport may ask for
CSY_STORE = "coordinate_systems.json"  # the server's named part coordinate systems, in --out
SCAN_POINTS_PER_LINE = 16  # a scan's points are sent this many to a data line
POINT_COLUMNS = (
    *("tag", "method", "x_mm", "y_mm", "z_mm", "i", "j", "k"),
    *("centre_x_mm", "centre_y_mm", "centre_z_mm", "radius_mm"),
    *("nominal_x_mm", "nominal_y_mm", "nominal_z_mm", "deviation_mm"),
)
_ERROR_LINE = re.compile(r'! Error\((\d), (\d{4}), "([^"]*)", "([^"]*)"')
# The properties a client reads and sets (mm, mm/s) and their ranges.
PROPERTY_RANGES = {
    "Tool.PtMeasPar.Approach": (0.2, 50.0),
    "Tool.PtMeasPar.Search": (0.2, 50.0),
    "Tool.PtMeasPar.Retract": (0.0, 50.0),
    "Tool.PtMeasPar.Speed": (0.01, 100.0),
    "Tool.GoToPar.Speed": (0.1, 1000.0),
}
READ_ONLY = ("Tool.Name", "Tool.AvrRadius")
# The methods of I++ DME this server does not carry out: refused with 0501, saying so.
REFUSED = (
    "EnableUser",
    "AlignTool",
    "AlignPart",
    "LockAxis",
    "ReadAllTemperatures",
    "GetChangeToolAction",
    "ScanOnCircleHint",
    "ScanOnLineHint",
    "ScanOnCurve",
    "ScanOnCurveHint",
    "ScanOnCurveDensity",
    "ScanOnHelix",
    "ScanUnknownDensity",
    "ScanInPlaneEndIsSphere",
    "ScanInPlaneEndIsPlane",
    "ScanInPlaneEndIsCyl",
    "ScanInCylEndIsSphere",
    "ScanInCylEndIsPlane",
    "Step",
    "GoToOnCircle",
    "PtMeasSelfCenter",
    "PtMeasSelfCenterLocked",
    "ReQualify",
    "SetProbePar",
    "Qualify",
)


@dataclass
class SessionLog:
    """A session's record in its directory: session.log, every line in (<) and out (>) with the
    time since the session began; points.csv, every measured point (with a PtMeas's nominal and
    its deviation along the nominal normal); trace.parquet, the servo trace (`SessionTrace`);
    session.json at the end, what served it (software, commit, job, cell, the calibration used),
    when, and what it did (commands, errors, points, each cell's servo figures); then report.html
    (and .pdf, as `formats` ask) from those."""

    directory: Path
    formats: tuple[str, ...] = ("html", "pdf")  # the session's report, as the job's [report] asks
    started: float = field(default_factory=time.perf_counter)
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("metrology.serve"))

    def __post_init__(self) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self.began_utc = utc_now().isoformat()
        self.summary: dict[str, Any] = {}  # what session.json says of the job, cell, calibration
        self.commands = 0
        self.errors: list[dict[str, str]] = []
        self.points = 0
        self.coordinate_systems: list[dict[str, Any]] = []  # each change, in the order made
        self.trace: SessionTrace | None = None  # the servo trace, once a cell opens
        self.running = SERVER_TAG  # the tag of the command the cell runs for
        self.servo: list[dict[str, Any]] = []  # each cell's servo figures, as it closed
        self._log = (self.directory / "session.log").open("a", encoding="ascii", errors="replace")
        self._log.write(f"# I++ DME {DME_VERSION} session, {self.began_utc}\n")
        path = self.directory / "points.csv"
        fresh = not path.is_file()
        self._points = path.open("a", newline="", encoding="ascii")
        self._csv = csv.writer(self._points)
        if fresh:
            self._csv.writerow(POINT_COLUMNS)

    def line(self, way: str, line: str) -> None:
        with self._lock:
            self._log.write(f"{time.perf_counter() - self.started:10.4f} {way} {line}\n")
            self._log.flush()
            if way == "<":
                self.commands += 1
            elif " ! Error(" in line:
                m = _ERROR_LINE.search(line)
                if m is not None:
                    number, cause, words = m.group(2, 3, 4)
                    self.errors.append(
                        {"tag": line[:5], "number": number, "cause": cause, "text": words}
                    )

    def coordinate_system(self, tag: str, frame: ClientFrame) -> None:
        """The client's coordinate system as a command left it (points.csv stays in MachineCsy:
        this is how to read the session's points in the client's)."""
        with self._lock:
            self.coordinate_systems.append(
                {
                    "tag": tag,
                    "at_s": round(time.perf_counter() - self.started, 4),
                    "active": frame.active,
                    "part_csy": asdict(frame.part),
                }
            )

    def watch(self, mc: MotionController, contact_threshold_n: float) -> None:
        """Every motion of a cell just opened into the trace, with its command's tag."""
        if self.trace is None:
            self.trace = SessionTrace(self.directory, contact_threshold_n)
        trace = self.trace
        trace.cell_opened()
        mc.on_chunk = lambda chunk: trace.chunk(chunk, self.running)

    def point(self, tag: str, method: str, touch: Touch, nominal=None, direction=None) -> None:
        """One measured point; a PtMeas's with its nominal point and direction (IJK), whose
        deviation is the measured point's distance from the nominal along it (mm, + outward)."""
        row = [tag, method, *np.round(touch.point, 6), *np.round(touch.normal, 8)]
        row += [*np.round(touch.centre, 6), round(touch.radius_mm, 6)]
        if nominal is not None and direction is not None:
            n = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
            row += [*np.round(nominal, 6), round(float((touch.point - nominal) @ n), 6)]
        else:
            row += ["", "", "", ""]
        with self._lock:
            self._csv.writerow(row)
            self._points.flush()
            self.points += 1

    def close(self) -> None:
        with self._lock:
            self._log.close()
            self._points.close()
            if self.trace is not None:
                self.trace.close()
            record = {
                "protocol": f"I++ DME {DME_VERSION}",
                "software_version": __version__,
                "source_commit": source_commit(),
                "started_utc": self.began_utc,
                "ended_utc": utc_now().isoformat(),
                **self.summary,
                "commands": self.commands,
                "points": self.points,
                "points_csy": MACHINE,
                "coordinate_systems": self.coordinate_systems,
                "errors": self.errors,
                "trace_rows": 0 if self.trace is None else self.trace.rows,
                "trace_every": TRACE_EVERY,
                "servo": self.servo,
            }
            atomic_write_text(
                self.directory / "session.json", json.dumps(record, indent=2, default=str) + "\n"
            )
        if self.formats:
            try:  # the record is written; a report that fails says so and loses nothing
                write_session_report(self.directory, self.formats)
            except Exception:  # noqa: BLE001
                self.log.exception("the session's report in %s", self.directory)


class Session:
    """One client's I++ DME session on the job's cell. `receive` each line as it arrives;
    `send` is called, from either thread, with each response line (without its CR LF)."""

    def __init__(
        self,
        job: Job,
        send: Callable[[str], None],
        record: SessionLog,
        log: logging.Logger | None = None,
        store: CsyStore | None = None,
    ):
        self.job = job
        self.store = store or CsyStore(None)  # the named coordinate systems
        self._send = send
        self.record = record
        self.log = log or logging.getLogger("metrology.serve")
        self.machine: Machine | None = None
        self.started = False
        self.failed: DmeError | None = None  # the error that put the session in the error state
        self.tool: str | None = None  # the active tool's name
        self.report: tuple[str, ...] = ("X", "Y", "Z")
        self.scan_report: tuple[str, ...] = ("X", "Y", "Z")
        self.frame = ClientFrame()  # the client's coordinates: MachineCsy until it says
        self.properties = {
            "Tool.PtMeasPar.Approach": 2.0,
            "Tool.PtMeasPar.Search": 4.0,
            "Tool.PtMeasPar.Retract": 2.0,
            "Tool.PtMeasPar.Speed": job.motion.approach_speed_mm_s,
            "Tool.GoToPar.Speed": job.motion.max_velocity_mm_s,
        }
        self.moving = False  # a method of MOTION_METHODS runs
        self.daemon: MoveReports | None = None  # the OnMoveReportE daemon, while one runs
        self._queue: queue.Queue[Command | None] = queue.Queue()
        self._idle = threading.Event()
        self._idle.set()
        self._worker = threading.Thread(target=self._work, name="ippdme-worker", daemon=True)
        self._worker.start()

    # --- the wire ------------------------------------------------------------------------

    def send(self, line: str) -> None:
        self.record.line(">", line)
        self._send(line)

    def receive(self, line: str) -> None:
        """A client's line (without CR LF): answered at once where it is malformed or an event,
        acknowledged and queued otherwise."""
        self.record.line("<", line)
        try:
            command = parse_line(line)
        except DmeError as exc:
            self.send(exc.line(line_tag(line) or SERVER_TAG))
            return
        name = command.method.name
        if command.event != (name in EVENT_METHODS):
            why = (
                f"{name} is an event method: it needs an event tag (E0001-E9999)"
                if name in EVENT_METHODS
                else f"{name} is not an event method: its tag is 00001-99999"
            )
            self.send(DmeError("0508", name, why).line(command.tag))
            return
        self.send(f"{command.tag} &")
        if command.event:
            self._run(command)
        else:
            self._idle.clear()
            self._queue.put(command)

    def close(self) -> None:
        """The client has gone: stop the arm, end the worker, close the cell."""
        if self.machine is not None:
            self.machine.abort.set()
        self.stop_daemon()
        self._queue.put(None)
        self._worker.join(timeout=ABORT_WAIT_S + 5)
        self._end()

    def stop_daemon(self) -> bool:
        """The OnMoveReportE daemon stopped, if one runs (whether one did)."""
        daemon, self.daemon = self.daemon, None
        if daemon is not None:
            daemon.stop()
        return daemon is not None

    # --- running commands ----------------------------------------------------------------

    def _work(self) -> None:
        while True:
            command = self._queue.get()
            if command is None:
                return
            try:
                self._run(command)
            finally:
                if self._queue.empty():
                    self._idle.set()

    def _run(self, command: Command) -> None:
        name, tag = command.method.name, command.tag
        try:
            if self.failed is not None and name not in ("ClearAllErrors", "EndSession"):
                if not command.event:
                    raise DmeError(
                        "0514", name, f"the session is in the error state ({self.failed})"
                    )
            if not self.started and name != "StartSession" and not command.event:
                raise DmeError("0508", name, "no session: send StartSession() first")
            if not command.event:  # an event runs beside the command the cell runs for
                self.record.running = tag
            handler = HANDLERS.get(name)
            if handler is None:
                why = (
                    "this server does not carry it out (README: the commands it serves)"
                    if name in REFUSED
                    else f"{name} is not a method of I++ DME {DME_VERSION}"
                )
                raise DmeError("0501", name, why)
            moves = name in MOTION_METHODS
            self.moving = self.moving or moves
            try:
                answer = handler(self, command) or []
            finally:
                self.moving = self.moving and not moves
            for data in answer:
                self.send(f"{tag} # {data}")
            self.send(f"{tag} %")
        except Aborted as exc:
            for touch in exc.points:  # measured before the abort: in the record, not lost
                self.record.point(tag, f"{name} (aborted)", touch)
            self.send(DmeError("0006", command.line).line(tag))
        except DmeError as exc:
            if not exc.cause:
                exc.cause = name
            for data in exc.data:
                self.send(f"{tag} # {data}")
            self.send(exc.line(tag))
            # the error state is a session's: before StartSession there is none to hold
            if exc.severity >= 2 and exc.number != "0514" and self.started:
                self.failed = self.failed or exc
            if exc.severity < 2:
                self.send(f"{tag} %")
        except Exception as exc:  # noqa: BLE001 - a fault in a method must not end the server
            self.log.exception("%s failed", command.line)
            error = DmeError("0511", name, f"{type(exc).__name__}: {exc}")
            self.failed = self.failed or error
            self.send(error.line(tag))

    def _end(self) -> None:
        self.stop_daemon()  # EndSession stops every daemon
        machine, self.machine = self.machine, None
        self.started = False
        if machine is not None:
            try:
                machine.close()
            except MetrologyError:
                self.log.exception("closing the cell")
            self.record.servo.append(machine.mc.servo_stats())

    def _machine(self, cause: str) -> Machine:
        assert self.machine is not None, cause
        return self.machine

    def _need_tool(self, cause: str) -> None:
        if self.tool is None:
            raise DmeError("1503", cause, "no tool is active: ChangeTool() or SetTool() first")

    def abort(self) -> None:
        """AbortE(): the running motion stopped, everything queued answered 0006."""
        if self.machine is not None:
            self.machine.abort.set()
        while True:
            try:
                waiting = self._queue.get_nowait()
            except queue.Empty:
                break
            if waiting is None:
                self._queue.put(None)
                break
            self.send(DmeError("0006", waiting.line).line(waiting.tag))
        self._idle.wait(ABORT_WAIT_S)
        self.stop_daemon()
        self.failed = self.failed or DmeError("0006", "AbortE", "aborted by the client")


class MoveReports:
    """An OnMoveReportE daemon: while the arm moves for a command (MOTION_METHODS), the tip
    centre's X(), Y(), Z() as asked, in the client's coordinates, under the daemon's event tag,
    each time `every_s` seconds of motion have passed or the tip stands `every_mm` from where
    the last report had it (either, as given; the distance a straight line, so that the arm's
    noise adds no phantom path). Its own thread looks every MOVE_POLL_S: the control thread is
    never asked for anything."""

    def __init__(
        self,
        session: Session,
        tag: str,
        axes: tuple[str, ...],
        every_s: float | None,
        every_mm: float | None,
    ):
        self.session, self.tag, self.axes = session, tag, axes
        self.every_s, self.every_mm = every_s, every_mm
        self.reports = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="ippdme-move-report", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def _loop(self) -> None:
        s = self.session
        last: np.ndarray | None = None  # where the last report had the tip (machine csy)
        moved_s = 0.0  # time in motion since the last report
        before = time.monotonic()
        while not self._stop.wait(MOVE_POLL_S):
            now = time.monotonic()
            step, before = now - before, now
            machine = s.machine
            if machine is None or not s.moving:
                continue
            here = machine.position
            if last is None:
                last = here
            moved_s += step
            due = self.every_s is not None and moved_s >= self.every_s
            far = self.every_mm is not None and np.linalg.norm(here - last) >= self.every_mm
            if due or far:
                out = s.frame.point_out(here)
                values = ", ".join(group(k, float(out["XYZ".index(k)])) for k in self.axes)
                if self._stop.is_set():
                    return
                s.send(f"{self.tag} # {values}")
                self.reports += 1
                last, moved_s = here, 0.0


# --- the methods ------------------------------------------------------------------------------


def _no_args(command: Command) -> None:
    if command.method.args:
        raise DmeError("0502", command.method.name, "takes no arguments")


def _tool_name(command: Command) -> str:
    args = command.method.args
    if len(args) != 1 or not isinstance(args[0], Text):
        raise DmeError("0502", command.method.name, 'takes one tool name: ("name")')
    return args[0].value


def _start_session(s: Session, command: Command) -> list[str]:
    _no_args(command)
    if s.started:
        raise DmeError("0508", "StartSession", "a session is already started")
    try:
        s.machine = Machine(s.job, s.log)
    except MetrologyError as exc:
        raise DmeError("0503", "StartSession", f"the cell did not open: {exc}") from exc
    s.started = True
    s.frame = ClientFrame()
    s.record.watch(s.machine.mc, s.job.exploration.contact_threshold_n)
    s.record.summary = {
        "job": s.job.name,
        "job_file": str(s.job.source),
        "cell": s.machine.description,
        "probe": s.job.probe_spec.name,
        "tip_radius_mm": s.machine.radius_mm,
        "f_target_n": s.job.exploration.f_target_n,
        "calibration": s.machine.calibration.summary,
    }
    s.log.info("session started on %s", s.machine.description)
    return []


def _end_session(s: Session, command: Command) -> list[str]:
    _no_args(command)
    s._end()
    s.failed = None
    return []


def _clear_all_errors(s: Session, command: Command) -> list[str]:
    _no_args(command)
    s.failed = None
    if s.machine is not None:
        s.machine.abort.clear()
    return []


def _get_dme_version(s: Session, command: Command) -> list[str]:
    _no_args(command)
    return [f"DMEVersion({text(DME_VERSION)})"]


def _get_err_status(s: Session, command: Command) -> list[str]:
    _no_args(command)
    return [f"ErrStatus({1 if s.failed is not None else 0})"]


def _get_xtd_err_status(s: Session, command: Command) -> list[str]:
    _no_args(command)
    homed = s.machine is not None and s.machine.homed
    out = [f"IsHomed({int(homed)})", "IsUserEnabled(0)"]
    if s.failed is not None:
        f = s.failed
        out.append(f"Error({f.severity}, {f.number}, {text(f.cause)}, {text(f.title)})")
    return out


def _abort(s: Session, command: Command) -> list[str]:
    _no_args(command)
    s.abort()
    return []


def _home(s: Session, command: Command) -> list[str]:
    _no_args(command)
    s._machine("Home").home()
    return []


def _is_homed(s: Session, command: Command) -> list[str]:
    _no_args(command)
    return [f"IsHomed({int(s._machine('IsHomed').homed)})"]


def _disable_user(s: Session, command: Command) -> list[str]:
    _no_args(command)  # the cell has no manual jog to disable
    return []


def _is_user_enabled(s: Session, command: Command) -> list[str]:
    _no_args(command)
    return ["IsUserEnabled(0)"]


def _get_machine_class(s: Session, command: Command) -> list[str]:
    _no_args(command)
    return ["GetMachineClass(CartCMM)"]


def _enum_tools(s: Session, command: Command) -> list[str]:
    _no_args(command)
    return [text(s.job.probe_spec.name)]


def _change_tool(s: Session, command: Command) -> list[str]:
    name = _tool_name(command)
    if name != s.job.probe_spec.name:
        raise DmeError(
            "1502",
            command.method.name,
            f"{name!r}: the cell's one tool is {s.job.probe_spec.name!r}",
        )
    s.tool = name
    return []


def _find_tool(s: Session, command: Command) -> list[str]:
    name = _tool_name(command)
    if name != s.job.probe_spec.name:
        raise DmeError(
            "1502", "FindTool", f"{name!r}: the cell's one tool is {s.job.probe_spec.name!r}"
        )
    return []


def _property(s: Session, call: Call, cause: str) -> str:
    """One GetProp argument's data: Tool.Name("probe"), Tool.PtMeasPar.Approach(2.0)."""
    if call.args:
        raise DmeError("0509", cause, f"{call.name}() is read with empty parentheses")
    if call.name.startswith("Tool."):
        s._need_tool(cause)
    if call.name == "Tool.Name":
        return group(call.name, text(s.tool or ""))
    if call.name == "Tool.AvrRadius":
        return group(call.name, s._machine(cause).radius_mm)
    if call.name in s.properties:
        return group(call.name, s.properties[call.name])
    raise DmeError("0510", cause, f"{call.name} is not a property of this server")


def _get_prop(s: Session, command: Command) -> list[str]:
    args = command.method.args
    if not args or not all(isinstance(a, Call) for a in args):
        raise DmeError("0502", command.method.name, "takes properties: Tool.Name(), …")
    return [", ".join(_property(s, a, command.method.name) for a in args)]  # type: ignore[arg-type]


def _set_prop(s: Session, command: Command) -> list[str]:
    args = command.method.args
    if not args or not all(isinstance(a, Call) for a in args):
        raise DmeError("0502", "SetProp", "takes properties with values: Tool.PtMeasPar.Search(5)")
    new = {}
    for a in args:
        assert isinstance(a, Call)
        if a.name in READ_ONLY:
            raise DmeError("0510", "SetProp", f"{a.name} is read-only")
        if a.name not in PROPERTY_RANGES:
            raise DmeError("0510", "SetProp", f"{a.name} is not a property of this server")
        s._need_tool("SetProp")
        value = a.number("SetProp")
        lo, hi = PROPERTY_RANGES[a.name]
        if a.name.endswith("Speed"):
            hi = min(hi, s.job.motion.max_velocity_mm_s)
        if not lo <= value <= hi:
            raise DmeError("0509", "SetProp", f"{a.name} {value:g} is outside {lo:g} to {hi:g}")
        new[a.name] = value
    s.properties.update(new)  # all or none
    return []


def _enum_prop(s: Session, command: Command) -> list[str]:
    args = command.method.args
    if len(args) != 1 or not isinstance(args[0], Call) or args[0].args:
        raise DmeError("0502", "EnumProp", "takes one property: EnumProp(Tool.PtMeasPar())")
    prefix = args[0].name + "."
    names = [*READ_ONLY, *PROPERTY_RANGES]
    if prefix == "Tool.":
        children = ["Name", "AvrRadius", "PtMeasPar", "GoToPar"]
    else:
        children = [n[len(prefix) :] for n in names if n.startswith(prefix)]
    if not children:
        raise DmeError("0510", "EnumProp", f"{args[0].name} has no properties here")
    kinds = {"Name": "String", "PtMeasPar": "Property", "GoToPar": "Property"}
    return [f"{text(c)}, {text(kinds.get(c, 'Number'))}" for c in children]


def _enum_all_prop(s: Session, command: Command) -> list[str]:
    """EnumAllProp(Tool()): every property under the one given, at every depth, by its name
    relative to it (PtMeasPar.Approach), with its type."""
    args = command.method.args
    if len(args) != 1 or not isinstance(args[0], Call) or args[0].args:
        raise DmeError("0502", "EnumAllProp", "takes one property: EnumAllProp(Tool())")
    prefix = args[0].name + "."
    leaves = [n for n in (*READ_ONLY, *PROPERTY_RANGES) if n.startswith(prefix)]
    if not leaves:
        raise DmeError("0510", "EnumAllProp", f"{args[0].name} has no properties here")
    out: dict[str, str] = {}
    for leaf in leaves:
        parts = leaf[len(prefix) :].split(".")
        for depth in range(1, len(parts)):
            out.setdefault(".".join(parts[:depth]), "Property")
        out[".".join(parts)] = "String" if leaf == "Tool.Name" else "Number"
    return [f"{text(name)}, {text(kind)}" for name, kind in out.items()]


def _on_move_report(s: Session, command: Command) -> list[str]:
    """OnMoveReportE(Time(s), Dis(mm), X(), Y(), Z()): a daemon that reports the tip centre
    while the arm moves, every Time seconds or every Dis millimetres (one or both given), under
    this command's event tag; answered at once (the reports follow), one daemon at a time."""
    cause = "OnMoveReportE"
    if not s.started:
        raise DmeError("0508", cause, "no session: send StartSession() first")
    if s.daemon is not None:
        raise DmeError("0515", cause, f"{s.daemon.tag} reports already: StopDaemon({s.daemon.tag})")
    every: dict[str, float] = {}
    axes: list[str] = []
    for a in command.method.args:
        if not isinstance(a, Call):
            raise DmeError("0502", cause, "takes Time(s), Dis(mm) and X(), Y(), Z()")
        if a.name in ("Time", "Dis"):
            if a.name in every:
                raise DmeError("0509", cause, f"{a.name} given twice")
            every[a.name] = a.number(cause)
        elif a.name in ("X", "Y", "Z"):
            if a.args or a.name in axes:
                raise DmeError("0509", cause, f"{a.name}() is an empty group, given once")
            axes.append(a.name)
        else:
            raise DmeError("0506", cause, f"{a.name}: this cell reports X, Y, Z")
    if not every:
        raise DmeError("0502", cause, "needs Time(s) or Dis(mm), or both: when to report")
    if not axes:
        raise DmeError("0502", cause, "needs what to report: X(), Y(), Z()")
    if "Time" in every and every["Time"] < MOVE_REPORT_MIN_S:
        raise DmeError("0509", cause, f"Time({every['Time']:g}) is under {MOVE_REPORT_MIN_S:g} s")
    if "Dis" in every and not every["Dis"] > 0:
        raise DmeError("0509", cause, f"Dis({every['Dis']:g}) must be positive (mm)")
    s.daemon = MoveReports(s, command.tag, tuple(axes), every.get("Time"), every.get("Dis"))
    return []


def _stop_daemon(s: Session, command: Command) -> list[str]:
    args = command.method.args
    if len(args) != 1 or not isinstance(args[0], Name) or not args[0].value.startswith("E"):
        raise DmeError("0502", "StopDaemon", "takes the daemon's event tag: StopDaemon(E0001)")
    if s.daemon is None or s.daemon.tag != args[0].value:
        raise DmeError("0513", "StopDaemon", f"no daemon reports under {args[0].value}")
    s.stop_daemon()
    return []


def _stop_all_daemons(s: Session, command: Command) -> list[str]:
    _no_args(command)
    if not s.stop_daemon():
        raise DmeError("0512", "StopAllDaemons", "none runs")
    return []


def _report_format(command: Command) -> tuple[str, ...]:
    cause, args = command.method.name, command.method.args
    if not args or not all(isinstance(a, Call) and not a.args for a in args):
        raise DmeError("0502", cause, "takes empty groups: X(), Y(), Z(), IJK(), ER()")
    names = [a.name for a in args]  # type: ignore[union-attr]
    wrong = [n for n in names if n not in REPORTABLE]
    if wrong:
        raise DmeError(
            "0506", cause, f"{', '.join(wrong)}: this server reports {', '.join(REPORTABLE)}"
        )
    if len(set(names)) != len(names):
        raise DmeError("0509", cause, "an argument given twice")
    return tuple(names)


def _on_pt_meas_report(s: Session, command: Command) -> list[str]:
    s.report = _report_format(command)
    return []


def _on_scan_report(s: Session, command: Command) -> list[str]:
    s.scan_report = _report_format(command)
    return []


def _positional(command: Command, names: str) -> dict[str, float]:
    """A scan's bare numbers by the standard's names (space-separated in `names`)."""
    keys = names.split()
    args = command.method.args
    if len(args) != len(keys) or not all(isinstance(a, float) for a in args):
        raise DmeError("0502", command.method.name, f"takes {len(keys)} numbers: {', '.join(keys)}")
    return dict(zip(keys, (float(a) for a in args), strict=True))  # type: ignore[arg-type]


def _scan_lines(s: Session, points: list[Touch]) -> list[str]:
    """A scan's points as data lines: each point's values in OnScanReport's order, unnamed."""
    rows = []
    for t in points:
        p, n = s.frame.point_out(t.point), s.frame.direction_out(t.normal)
        values = {"X": [p[0]], "Y": [p[1]], "Z": [p[2]], "IJK": list(n), "ER": [t.radius_mm]}
        rows.append(", ".join(number(float(v)) for k in s.scan_report for v in values[k]))
    return [
        ", ".join(rows[i : i + SCAN_POINTS_PER_LINE])
        for i in range(0, len(rows), SCAN_POINTS_PER_LINE)
    ]


def _scanned(s: Session, command: Command, points: list[Touch], why: str | None) -> list[str]:
    """A scan's answer: its points recorded and as data lines; stopped early, the points so far
    and then 1006 saying why."""
    for t in points:
        s.record.point(command.tag, command.method.name, t)
    lines = _scan_lines(s, points)
    if why is not None:
        error = DmeError("1006", command.method.name, why)
        error.data = lines
        raise error
    return lines


def _scan_on_line(s: Session, command: Command) -> list[str]:
    """ScanOnLine(Sx, Sy, Sz, Ex, Ey, Ez, i, j, k, StepW): from the start to the end point of a
    line on the surface, its normal ijk at the start, a point every StepW mm."""
    a = _positional(command, "Sx Sy Sz Ex Ey Ez i j k StepW")
    machine = s._machine("ScanOnLine")
    s._need_tool("ScanOnLine")
    start = s.frame.point_in([a["Sx"], a["Sy"], a["Sz"]])
    end = s.frame.point_in([a["Ex"], a["Ey"], a["Ez"]])
    n = s.frame.direction_in([a["i"], a["j"], a["k"]])
    length = float(np.linalg.norm(end - start))
    if length < 1e-6 or not a["StepW"] > 0 or np.linalg.norm(n) < 1e-9:
        raise DmeError("0509", "ScanOnLine", "the line needs a length, ijk a norm, StepW > 0")
    u = (end - start) / length
    n_unit = n / float(np.linalg.norm(n))
    side = np.cross(u, n_unit)
    if np.linalg.norm(side) < 1e-6:
        raise DmeError("0509", "ScanOnLine", "ijk runs along the line: it is the surface's normal")
    side /= np.linalg.norm(side)
    r = machine.radius_mm

    def heading(centre: np.ndarray) -> np.ndarray | None:
        if (centre - start - r * n_unit) @ u >= length:
            return None
        return u - SCAN_PLANE_GAIN * float((centre - start) @ side) * side

    p = s.properties
    points, why = machine.scan(
        start,
        n,
        heading,
        a["StepW"],
        p["Tool.PtMeasPar.Approach"],
        p["Tool.PtMeasPar.Search"],
        p["Tool.PtMeasPar.Retract"],
        length,
        "ScanOnLine",
    )
    return _scanned(s, command, points, why)


def _scan_on_circle(s: Session, command: Command) -> list[str]:
    """ScanOnCircle(Cx, Cy, Cz, Sx, Sy, Sz, i, j, k, delta, sfa, StepW): round a circle about the
    centre C in the plane of normal ijk, from the start point S through delta degrees (its sign
    the sense about ijk), a point every StepW degrees. sfa 0 only (a cylindrical surface): a bore
    when the probe stands nearer the axis than S, a boss otherwise."""
    a = _positional(command, "Cx Cy Cz Sx Sy Sz i j k delta sfa StepW")
    machine = s._machine("ScanOnCircle")
    s._need_tool("ScanOnCircle")
    if a["sfa"] != 0.0:
        raise DmeError("0506", "ScanOnCircle", "sfa: this cell scans cylindrical surfaces (sfa 0)")
    c = s.frame.point_in([a["Cx"], a["Cy"], a["Cz"]])
    start = s.frame.point_in([a["Sx"], a["Sy"], a["Sz"]])
    axis = s.frame.direction_in([a["i"], a["j"], a["k"]])
    if np.linalg.norm(axis) < 1e-9 or not a["StepW"] > 0 or a["delta"] == 0.0:
        raise DmeError(
            "0509", "ScanOnCircle", "needs an axis ijk, StepW > 0 and delta other than 0"
        )
    axis = axis / np.linalg.norm(axis)
    rho0 = (start - c) - float((start - c) @ axis) * axis
    radius = float(np.linalg.norm(rho0))
    if radius < 1e-3:
        raise DmeError("0509", "ScanOnCircle", "the start point lies on the axis")
    here = machine.position - c
    inside = np.linalg.norm(here - float(here @ axis) * axis) < radius
    normal = -rho0 / radius if inside else rho0 / radius
    sense = float(np.sign(a["delta"]))
    target = float(np.radians(abs(a["delta"])))
    swept = {"angle": 0.0}
    last = [rho0 / radius]

    def heading(centre: np.ndarray) -> np.ndarray | None:
        rho = (centre - c) - float((centre - c) @ axis) * axis
        rho /= max(float(np.linalg.norm(rho)), 1e-12)
        turn = np.arctan2(float(np.cross(last[0], rho) @ axis), float(last[0] @ rho))
        swept["angle"] += sense * float(turn)
        last[0] = rho
        if swept["angle"] >= target:
            return None
        along = sense * np.cross(axis, rho)
        return along - SCAN_PLANE_GAIN * float((centre - start) @ axis) * axis

    p = s.properties
    points, why = machine.scan(
        start,
        normal,
        heading,
        float(np.radians(a["StepW"])) * radius,
        p["Tool.PtMeasPar.Approach"],
        p["Tool.PtMeasPar.Search"],
        p["Tool.PtMeasPar.Retract"],
        target * radius,
        "ScanOnCircle",
    )
    return _scanned(s, command, points, why)


def _axes(command: Command, allowed: tuple[str, ...]) -> dict[str, Call]:
    """A move's or a touch's named groups by name, each allowed and given once."""
    out: dict[str, Call] = {}
    for a in command.method.args:
        if not isinstance(a, Call):
            raise DmeError("0502", command.method.name, f"takes {', '.join(allowed)}()")
        if a.name not in allowed:
            raise DmeError(
                "0506", command.method.name, f"{a.name}: this cell takes {', '.join(allowed)}"
            )
        if a.name in out:
            raise DmeError("0509", command.method.name, f"{a.name} given twice")
        out[a.name] = a
    return out


def _point(s: Session, given: dict[str, Call], cause: str) -> np.ndarray:
    """A move's or a touch's target in machine coordinates: the axes given, in the client's
    coordinates, the others where the probe stands (in them too)."""
    here = s.frame.point_out(s._machine(cause).position)
    return s.frame.point_in(
        [given[k].number(cause) if k in given else here[i] for i, k in enumerate("XYZ")]
    )


def _goto(s: Session, command: Command) -> list[str]:
    given = _axes(command, ("X", "Y", "Z"))
    if not given:
        raise DmeError("0502", "GoTo", "takes X(), Y() and/or Z()")
    s._need_tool("GoTo")
    s._machine("GoTo").goto(_point(s, given, "GoTo"), speed_mm_s=s.properties["Tool.GoToPar.Speed"])
    return []


def _get(s: Session, command: Command) -> list[str]:
    given = _axes(command, ("X", "Y", "Z"))
    if not given or any(c.args for c in given.values()):
        raise DmeError("0502", "Get", "takes empty groups: X(), Y(), Z()")
    here = s.frame.point_out(s._machine("Get").position)
    return [", ".join(group(k, float(here["XYZ".index(k)])) for k in given)]


def _pt_meas(s: Session, command: Command) -> list[str]:
    given = _axes(command, ("X", "Y", "Z", "IJK"))
    machine = s._machine("PtMeas")
    s._need_tool("PtMeas")
    nominal = _point(s, {k: v for k, v in given.items() if k != "IJK"}, "PtMeas")
    if "IJK" in given:
        direction = s.frame.direction_in(given["IJK"].numbers(3, "PtMeas"))
    else:  # the standard's fallback: back toward where the probe stands
        direction = machine.position - nominal
    p = s.properties
    touch = machine.touch(
        nominal,
        direction,
        p["Tool.PtMeasPar.Approach"],
        p["Tool.PtMeasPar.Search"],
        p["Tool.PtMeasPar.Retract"],
    )
    s.record.point(command.tag, "PtMeas", touch, nominal, direction)
    point, normal = s.frame.point_out(touch.point), s.frame.direction_out(touch.normal)
    values = {
        "X": group("X", float(point[0])),
        "Y": group("Y", float(point[1])),
        "Z": group("Z", float(point[2])),
        "IJK": group("IJK", *(float(v) for v in normal)),
        "ER": group("ER", touch.radius_mm),
    }
    return [", ".join(values[k] for k in s.report)]


# The coordinate systems of a CartCMM this cell has none of (no moveable machine, no multiple
# arms, no rotary table, no jog panel, no sensor of its own to place).
NO_SUCH_CSY = (
    "MoveableMachineCsy",
    "MultipleArmCsy",
    "RotaryTableVarCsy",
    "RotaryTableFixCsy",
    "JogDisplayCsy",
    "JogMoveCsy",
    "SensorCsy",
)


def _csy_name(command: Command, allowed: tuple[str, ...]) -> str:
    args = command.method.args
    name = command.method.name
    if not args or not isinstance(args[0], Name):
        raise DmeError(
            "0502", name, f"takes a coordinate system's name first: {', '.join(allowed)}"
        )
    csy = args[0].value
    if csy in NO_SUCH_CSY:
        raise DmeError("0506", name, f"{csy}: this cell has none (it has {', '.join(allowed)})")
    if csy not in allowed:
        raise DmeError("0505", name, f"{csy} is not a coordinate system of {', '.join(allowed)}")
    return csy


def _set_coord_system(s: Session, command: Command) -> list[str]:
    """SetCoordSystem(MachineCsy | PartCsy): the coordinates of every later command and answer
    (the probe does not move; Get() reads where it stands in the new system)."""
    csy = _csy_name(command, (MACHINE, PART))
    if len(command.method.args) != 1:
        raise DmeError("0502", "SetCoordSystem", "takes one name: MachineCsy or PartCsy")
    s.frame.active = csy
    s.record.coordinate_system(command.tag, s.frame)
    return []


def _get_coord_system(s: Session, command: Command) -> list[str]:
    _no_args(command)
    return [f"CoordSystem({s.frame.active})"]


def _set_csy_transformation(s: Session, command: Command) -> list[str]:
    """SetCsyTransformation(PartCsy, X0, Y0, Z0, Theta, Psi, Phi): where the part's coordinate
    system lies in the machine's (mm; Euler angles in degrees, Theta in [0, 180])."""
    _csy_name(command, (PART,))
    s.frame.part = _csy_values(command, "PartCsy")
    s.record.coordinate_system(command.tag, s.frame)
    return []


def _get_csy_transformation(s: Session, command: Command) -> list[str]:
    _csy_name(command, (PART,))
    if len(command.method.args) != 1:
        raise DmeError("0502", "GetCsyTransformation", "takes one name: PartCsy")
    return _csy_group(s.frame.part)


def _csy_values(command: Command, first: str) -> CsyTransformation:
    """The six numbers after a command's first argument: X0, Y0, Z0, Theta, Psi, Phi."""
    values = command.method.args[1:]
    name = command.method.name
    if len(values) != 6 or not all(isinstance(v, float) for v in values):
        raise DmeError("0502", name, f"takes {first}, X0, Y0, Z0, Theta, Psi, Phi (numbers)")
    x0, y0, z0, theta, psi, phi = (float(v) for v in values)  # type: ignore[arg-type]
    if not 0.0 <= theta <= 180.0:
        raise DmeError("1007", name, f"Theta {number(theta)}: not in [0, 180]")
    return CsyTransformation(x0, y0, z0, theta, psi, phi)


def _csy_group(csy: CsyTransformation) -> list[str]:
    names = ("X0", "Y0", "Z0", "Theta", "Psi", "Phi")
    return [", ".join(group(k, v) for k, v in zip(names, csy.values(), strict=True))]


def _stored_name(command: Command, more: bool = False) -> str:
    args = command.method.args
    if not args or not isinstance(args[0], Text) or (len(args) > 1 and not more):
        raise DmeError("0502", command.method.name, 'takes a coordinate system\'s name: ("name")')
    if not args[0].value.strip():
        raise DmeError("0509", command.method.name, "the name is empty")
    return args[0].value


def _stored(s: Session, command: Command) -> CsyTransformation:
    name = _stored_name(command)
    csy = s.store.get(name)
    if csy is None:
        known = ", ".join(s.store.names()) or "none"
        raise DmeError("1013", command.method.name, f'"{name}" is not stored (stored: {known})')
    return csy


def _save_active_coord_system(s: Session, command: Command) -> list[str]:
    """SaveActiveCoordSystem("name"): the part's coordinate system kept under a name, on the
    server (it outlives the session)."""
    s.store.save(_stored_name(command), s.frame.part)
    return []


def _save_named_csy_transformation(s: Session, command: Command) -> list[str]:
    s.store.save(_stored_name(command, more=True), _csy_values(command, '"name"'))
    return []


def _load_coord_system(s: Session, command: Command) -> list[str]:
    """LoadCoordSystem("name"): the stored system becomes the part's (the active one stays)."""
    s.frame.part = _stored(s, command)
    s.record.coordinate_system(command.tag, s.frame)
    return []


def _get_named_csy_transformation(s: Session, command: Command) -> list[str]:
    return _csy_group(_stored(s, command))


def _delete_coord_system(s: Session, command: Command) -> list[str]:
    name = _stored_name(command)
    if not s.store.delete(name):
        raise DmeError("1013", "DeleteCoordSystem", f'"{name}" is not stored')
    return []


def _enum_coord_systems(s: Session, command: Command) -> list[str]:
    _no_args(command)
    return [text(name) for name in s.store.names()]


def _scan_unknown_hint(s: Session, command: Command) -> list[str]:
    """ScanUnknownHint(MinRadiusOfCurvature): in the standard, a hint for the scans of unknown
    contours; on this cell, the scan of the unknown itself: the ER-GPIS exploration of the job's
    workspace box to its budget ([exploration] max_updates, or the part's default) from where the
    probe stands, and the measured surface's points in OnScanReport's format, as `metrology run`
    measures them. The hint's radius must be positive; the exploration's own length scale governs
    what it resolves."""
    a = _positional(command, "MinRadiusOfCurvature")
    if not a["MinRadiusOfCurvature"] > 0:
        raise DmeError("0509", "ScanUnknownHint", "MinRadiusOfCurvature must be positive (mm)")
    machine = s._machine("ScanUnknownHint")
    s._need_tool("ScanUnknownHint")
    points = machine.explore(s.job.update_budget, "ScanUnknownHint")
    return _scanned(s, command, points, None)


HANDLERS: dict[str, Callable[[Session, Command], list[str] | None]] = {
    "StartSession": _start_session,
    "EndSession": _end_session,
    "ClearAllErrors": _clear_all_errors,
    "GetDMEVersion": _get_dme_version,
    "GetErrStatusE": _get_err_status,
    "GetXtdErrStatus": _get_xtd_err_status,
    "AbortE": _abort,
    "Home": _home,
    "IsHomed": _is_homed,
    "DisableUser": _disable_user,
    "IsUserEnabled": _is_user_enabled,
    "GetMachineClass": _get_machine_class,
    "EnumTools": _enum_tools,
    "ChangeTool": _change_tool,
    "SetTool": _change_tool,
    "FindTool": _find_tool,
    "GetProp": _get_prop,
    "GetPropE": _get_prop,
    "SetProp": _set_prop,
    "EnumProp": _enum_prop,
    "EnumAllProp": _enum_all_prop,
    "OnPtMeasReport": _on_pt_meas_report,
    "OnScanReport": _on_scan_report,
    "ScanOnLine": _scan_on_line,
    "ScanOnCircle": _scan_on_circle,
    "ScanUnknownHint": _scan_unknown_hint,
    "GoTo": _goto,
    "Get": _get,
    "PtMeas": _pt_meas,
    "SetCoordSystem": _set_coord_system,
    "GetCoordSystem": _get_coord_system,
    "SetCsyTransformation": _set_csy_transformation,
    "GetCsyTransformation": _get_csy_transformation,
    "SaveActiveCoordSystem": _save_active_coord_system,
    "SaveNamedCsyTransformation": _save_named_csy_transformation,
    "LoadCoordSystem": _load_coord_system,
    "GetNamedCsyTransformation": _get_named_csy_transformation,
    "DeleteCoordSystem": _delete_coord_system,
    "EnumCoordSystems": _enum_coord_systems,
    "OnMoveReportE": _on_move_report,
    "StopDaemon": _stop_daemon,
    "StopAllDaemons": _stop_all_daemons,
}


# --- the TCP server ---------------------------------------------------------------------------


class DmeServer:
    """The I++ DME server on (host, port) for the job's cell: `serve` accepts clients until
    `shutdown`; each session's record goes to a fresh directory under `out`."""

    def __init__(
        self,
        job: Job,
        out: Path,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        log: logging.Logger | None = None,
    ):
        self.job = job
        self.out = Path(out)
        self.log = log or logging.getLogger("metrology.serve")
        self.out.mkdir(parents=True, exist_ok=True)
        self.store = CsyStore(self.out / CSY_STORE)  # named coordinate systems, across sessions
        self._listen = socket.create_server((host, port))
        self._listen.settimeout(0.2)
        self.address: tuple[str, int] = self._listen.getsockname()[:2]
        self._stop = threading.Event()
        self._busy = threading.Lock()  # held while a client's session runs
        self.sessions = 0

    def serve(self, sessions: int | None = None) -> None:
        """Accept clients until shutdown (or until `sessions` sessions have ended)."""
        threads: list[threading.Thread] = []
        try:
            while not self._stop.is_set():
                if sessions is not None and self.sessions >= sessions and not self._busy.locked():
                    break
                try:
                    conn, peer = self._listen.accept()
                except TimeoutError:
                    continue
                conn.settimeout(None)
                # each answer is a few small writes (&, #, %): sent as they are, not held back
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                if not self._busy.acquire(blocking=False):
                    refusal = DmeError("0508", "", "another client's session is active")
                    self._say(conn, refusal.line(SERVER_TAG))
                    conn.close()
                    continue
                t = threading.Thread(target=self._client, args=(conn, peer), daemon=True)
                threads.append(t)
                t.start()
        finally:
            for t in threads:
                t.join(timeout=ABORT_WAIT_S + 10)
            self._listen.close()

    def shutdown(self) -> None:
        self._stop.set()

    @staticmethod
    def _say(conn: socket.socket, line: str) -> None:
        try:
            conn.sendall((line + "\r\n").encode("ascii", errors="replace"))
        except OSError:
            pass

    def _client(self, conn: socket.socket, peer) -> None:
        lock = threading.Lock()

        def send(line: str) -> None:
            with lock:
                self._say(conn, line)

        stamp = utc_now().strftime("%Y%m%dT%H%M%S")
        record = SessionLog(
            self.out / f"ippdme-{stamp}-{self.sessions + 1}",
            tuple(self.job.report.formats),
            log=self.log,
        )
        self.log.info("client %s:%s: session record in %s", *peer[:2], record.directory)
        session = Session(self.job, send, record, self.log, self.store)
        try:
            for line in _lines(conn, send):
                session.receive(line)
                if self._stop.is_set():
                    break
        finally:
            try:
                session.close()
                record.close()
            except Exception:  # noqa: BLE001 - the record must not keep the server busy
                self.log.exception("closing the session's record in %s", record.directory)
            finally:
                conn.close()
                self.sessions += 1
                self._busy.release()
            self.log.info("client %s:%s gone; the arm is stopped", *peer[:2])


def _lines(conn: socket.socket, send: Callable[[str], None]):
    """The client's lines (CR LF, or a bare LF, ended), until it disconnects. A line longer
    than MAX_LINE is answered 0008 and skipped to its end."""
    buffer = b""
    skipping: str | None = None  # the tag of a line too long, while its rest is read past
    while True:
        try:
            chunk = conn.recv(65536)
        except OSError:
            return
        if not chunk:
            return
        buffer += chunk
        while True:
            end = buffer.find(b"\n")
            if end < 0:
                if len(buffer) > MAX_LINE and skipping is None:
                    skipping = line_tag(buffer[:5].decode("ascii", "replace")) or SERVER_TAG
                    buffer = b""
                elif skipping is not None:
                    buffer = b""
                break
            raw, buffer = buffer[:end], buffer[end + 1 :]
            if skipping is not None:
                error = DmeError("0008", "", f"a line longer than {MAX_LINE} characters")
                send(error.line(skipping))
                skipping = None
                continue
            line = raw[:-1] if raw.endswith(b"\r") else raw
            if len(line) > MAX_LINE:
                tag = line_tag(line[:5].decode("ascii", "replace")) or SERVER_TAG
                send(DmeError("0008", "", f"a line longer than {MAX_LINE} characters").line(tag))
                continue
            yield line.decode("latin-1")
