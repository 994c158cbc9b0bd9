"""The I++ DME server, against a client written here from the standard (VDMA 8722): a tag, a
space, a method; the server's `&`, `#` data, `%` or `! Error(severity, number, ...)` per tag, and
E0000 for what has no tag. The simulated OBJ.1 bore behind it."""

import csv
import json
import os
import re
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from metrology.config import load_job
from metrology.errors import ConnectionLost, DeadlineMissed, SafetyStop, StaleSensor
from metrology.measure import fit_circle
from metrology.serve import DmeError, DmeServer, Session, SessionLog, machine, parse_line
from metrology.serve.ippdme import HANDLERS
from metrology.serve.protocol import Call, Name, Text
from tests.jobs import copy_project, short_job

ERROR = re.compile(r'! Error\((\d), (\d{4}), "(.*)", "(.*)"\)$')


class Client:
    """A CMM program's side of the line protocol over a socket."""

    def __init__(self, address, timeout=30.0):
        self.sock = socket.create_connection(address, timeout=timeout)
        self.buffer = b""
        self.lines: list[str] = []  # every line received, in order

    def send(self, line: str) -> None:
        self.sock.sendall(line.encode("latin-1") + b"\r\n")

    def line(self) -> str:
        while b"\r\n" not in self.buffer:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("the server closed the connection")
            self.buffer += chunk
        line, self.buffer = self.buffer.split(b"\r\n", 1)
        self.lines.append(line.decode("ascii"))
        return self.lines[-1]

    def until_done(self, tag: str) -> list[str]:
        """The responses to one tag up to its `%` or its error (others' lines kept aside)."""
        mine = []
        while True:
            line = self.line()
            if line.startswith(tag):
                mine.append(line[6:])
                if line[6:] == "%" or line[6:].startswith("!"):
                    return mine

    def call(self, tag: str, method: str) -> list[str]:
        self.send(f"{tag} {method}")
        return self.until_done(tag)

    def data(self, tag: str, method: str) -> list[str]:
        out = self.call(tag, method)
        assert out[0] == "&" and out[-1] == "%", out
        return [d[2:] for d in out if d.startswith("# ")]

    def close(self) -> None:
        self.sock.close()


def error_of(response: str) -> tuple[int, str]:
    m = ERROR.search(response)
    assert m, response
    return int(m.group(1)), m.group(2)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    project = copy_project(tmp_path_factory.mktemp("ippdme"))
    job = load_job(project / "jobs" / "obj1-cylindrical-hole.toml")
    html_only = job.report.model_copy(update={"formats": ["html"]})  # the PDF: tested below
    dme = DmeServer(job.model_copy(update={"report": html_only}), project / "runs", "127.0.0.1", 0)
    thread = threading.Thread(target=dme.serve, daemon=True)
    thread.start()
    yield dme
    dme.shutdown()
    thread.join(timeout=30)


@pytest.fixture
def client(server):
    c = Client(server.address)
    yield c
    c.close()
    _wait_free(server)


def _wait_free(server, timeout=30.0):
    end = time.monotonic() + timeout
    while server._busy.locked() and time.monotonic() < end:
        time.sleep(0.05)


def _session(c: Client) -> None:
    assert c.data("00001", "StartSession()") == []
    assert c.data("00002", 'ChangeTool("ruby-r10")') == []


# --- the wire format --------------------------------------------------------------------------


def test_the_standards_lines_parse():
    cmd = parse_line("00080 PtMeas(X(1.33), Y(-2.6E01), Z(30.998), IJK(2,2,2))")
    assert cmd.tag == "00080" and cmd.method.name == "PtMeas" and not cmd.event
    assert cmd.method.args[1] == Call("Y", (-26.0,))
    assert cmd.method.args[3] == Call("IJK", (2.0, 2.0, 2.0))
    prop = parse_line("00040 GetProp(Tool.PtMeasPar.Approach(), Tool.Name())").method
    assert prop.args == (Call("Tool.PtMeasPar.Approach"), Call("Tool.Name"))
    assert parse_line('00200 ChangeTool("Ref Tool")').method.args == (Text("Ref Tool"),)
    assert parse_line("00010 SetCoordSystem(MachineCsy)").method.args == (Name("MachineCsy"),)
    event = parse_line("E0001 AbortE()")
    assert event.event and event.method == Call("AbortE")
    spaced = parse_line("00120 GoTo( X(+1.245E01) , Y(-0.129),Z(.5) )").method
    assert [a.args[0] for a in spaced.args] == [12.45, -0.129, 0.5]


@pytest.mark.parametrize(
    ("line", "number"),
    [
        ("0001 StartSession()", "0001"),  # a short tag
        ("00000 StartSession()", "0001"),  # reserved
        ("E0000 AbortE()", "0001"),  # the server's own
        ("00001StartSession()", "0002"),
        ("00001 Start\x01Session()", "0007"),
        ("00001 StartSession(", "0008"),
        ("00001 GoTo(X(1), Y(2)", "0008"),
        ('00001 ChangeTool("probe)', "0008"),
        ("00001 12Bad()", "0008"),
        ("00001 GoTo(X(1)) junk", "0008"),
    ],
)
def test_malformed_lines_get_the_standards_error(line, number):
    with pytest.raises(DmeError) as caught:
        parse_line(line)
    assert caught.value.number == number


# --- a session on the simulated bore ----------------------------------------------------------


def test_pt_meas_round_the_bore_gives_its_diameter(client, server):
    c = client
    greeting = c.call("00001", "StartSession()")
    assert greeting == ["&", "%"]
    assert c.data("00002", "GetDMEVersion()") == ['DMEVersion("1.4")']
    assert c.data("00003", "EnumTools()") == ['"ruby-r10"']
    assert c.data("00004", 'ChangeTool("ruby-r10")') == []
    radius = c.data("00005", "GetProp(Tool.AvrRadius())")[0]
    assert radius.startswith("Tool.AvrRadius(")
    assert c.data("00006", "OnPtMeasReport(X(), Y(), Z(), IJK(), ER())") == []
    assert c.data("00007", "Home()") == [] and c.data("00008", "IsHomed()") == ["IsHomed(1)"]
    points = []
    for k, a in enumerate(np.radians(np.arange(8) * 45.0 + 10.0)):
        x, y = 30 * np.cos(a), 30 * np.sin(a)
        [row] = c.data(
            f"{10 + k:05d}",
            f"PtMeas(X({x:.4f}), Y({y:.4f}), Z(-15), IJK({-np.cos(a):.6f}, {-np.sin(a):.6f}, 0))",
        )
        values = {
            m[0]: [float(v) for v in m[1].split(",")] for m in re.findall(r"(\w+)\(([^)]*)\)", row)
        }
        assert set(values) == {"X", "Y", "Z", "IJK", "ER"}
        points.append([values["X"][0], values["Y"][0], values["Z"][0]])
        normal = np.array(values["IJK"])
        assert np.degrees(np.arccos(normal @ [-np.cos(a), -np.sin(a), 0])) < 3.0
    circle = fit_circle(np.array(points)[:, :2])
    assert abs(2 * circle.radius - 60.0) < 0.02
    [where] = c.data("00030", "Get(X(), Y(), Z())")
    assert where.startswith("X(") and "Z(" in where
    assert c.data("00031", "EndSession()") == []
    c.close()
    _wait_free(server)
    record = max((server.out).glob("ippdme-*"), key=lambda p: p.stat().st_mtime)
    rows = list(csv.DictReader((record / "points.csv").open()))
    assert len(rows) == 8 and {r["method"] for r in rows} == {"PtMeas"}
    assert max(abs(float(r["deviation_mm"])) for r in rows) < 0.1  # from the nominal, along IJK
    summary = json.loads((record / "session.json").read_text())
    assert summary["points"] == 8 and summary["commands"] == 18 and summary["errors"] == []
    assert summary["cell"] and summary["probe"] == "ruby-r10" and summary["source_commit"]
    log = (record / "session.log").read_text()
    assert "< 00010 PtMeas(" in log and "> 00031 %" in log
    report = (record / "report.html").read_text()  # the session's report, from its record
    assert "I++ DME session — obj1-cylindrical-hole" in report and "SIMULATED" in report
    assert report.count("<tr><td>000") == 8 and "8 (PtMeas 8)" in report
    assert not (record / "report.pdf").exists()  # the job's [report] formats: html here
    # the servo trace, as a run's: every motion's cycles with the tag it ran for
    trace = pq.read_table(record / "trace.parquet").to_pydict()
    assert len(trace["t_s"]) == summary["trace_rows"] > 0 and not (record / "trace").exists()
    assert np.all(np.diff(trace["t_s"]) > 0)
    tags = np.asarray(trace["tag"])
    touched = {t for t, c in zip(tags, trace["contact"], strict=True) if c}
    assert touched == {f"{10 + k:05d}" for k in range(8)}  # in contact only in the PtMeas
    assert "00007" in set(tags)  # Home() moved too
    [servo] = summary["servo"]  # one cell, on the simulator's arm clock here
    assert servo["realtime"] is False and servo["period_ms"] > 0
    assert 'id="servo"' in report and "contact force against time" in report


def test_an_error_holds_the_session_until_clear_all_errors(client):
    c = client
    _session(c)
    refused = c.call("00003", "ScanOnHelix(1)")
    assert refused[0] == "&" and error_of(refused[1]) == (3, "0501")
    unknown = c.call("00004", "FlyToTheMoon()")
    assert error_of(unknown[1])[1] == "0514"  # the session is in the error state
    status = c.call("E0001", "GetErrStatusE()")
    assert status == ["&", "# ErrStatus(1)", "%"]
    assert c.data("00005", "ClearAllErrors()") == []
    assert error_of(c.call("00006", "FlyToTheMoon()")[1])[1] == "0501"
    assert c.data("00007", "ClearAllErrors()") == []
    out = c.call("00008", "GoTo(X(500))")  # outside the workspace box
    assert error_of(out[1]) == (3, "1008")
    assert c.data("00009", "ClearAllErrors()") == []
    assert c.data("00010", "GetDMEVersion()") == ['DMEVersion("1.4")']


def test_a_command_before_start_session_is_bad_context(client):
    assert error_of(client.call("00001", "Home()")[1])[1] == "0508"
    # no session, so no error state to hold: the client starts one next (it could not before)
    assert client.data("00002", "StartSession()") == []


def test_malformed_lines_are_answered_and_the_server_serves_on(client):
    c = client
    _session(c)
    c.send("12 Home()")
    assert error_of(c.line())[1] == "0001" and c.lines[-1].startswith("E0000")
    c.send("00003 GoTo(X(1), Y(2)")
    assert c.line().startswith("00003 ! Error(3, 0008")
    c.send("00004 " + "A" * 70_000)
    assert c.line().startswith("00004 ! Error(3, 0008")
    c.sock.sendall(b"\x00\xff\xfe junk\r\n")
    assert error_of(c.line())[1] in ("0001", "0007")
    assert error_of(c.call("E0002", "Home()")[0])[1] == "0508"  # not an event method
    assert c.data("00005", "ClearAllErrors()") == []
    assert c.data("00006", "GetDMEVersion()") == ['DMEVersion("1.4")']


def test_abort_stops_the_move_and_answers_what_was_queued(client):
    c = client
    _session(c)
    assert c.data("00003", "SetProp(Tool.GoToPar.Speed(0.1))") == []
    c.send(
        "00004 GoTo(X(20), Y(0), Z(-15))"
    )  # 200 s of arm time at 0.1 mm/s (the sim computes it in seconds)
    c.send("00005 GoTo(X(0), Y(0), Z(-15))")
    time.sleep(0.3)
    c.send("E0001 AbortE()")
    seen = [c.line() for _ in range(6)]
    assert "00004 &" in seen and "00005 &" in seen and "E0001 &" in seen
    errors = {line[:5]: error_of(line) for line in seen if "! Error" in line}
    assert errors == {"00004": (2, "0006"), "00005": (2, "0006")}
    assert seen[-1] == "E0001 %"
    assert error_of(c.call("00006", "GetDMEVersion()")[1])[1] == "0514"
    assert c.data("00007", "ClearAllErrors()") == []
    [x] = c.data("00008", "Get(X())")
    assert 0.0 < float(x[2:-1]) < 19.0  # stopped where it was, short of the target


def test_a_second_client_is_refused_while_a_session_runs(client, server):
    _session(client)
    other = Client(server.address)
    line = other.line()
    assert line.startswith("E0000") and error_of(line)[1] == "0508"
    with pytest.raises(ConnectionError):
        other.line()
    other.close()


def test_a_client_gone_mid_command_stops_the_arm_and_frees_the_server(server):
    first = Client(server.address)
    _session(first)
    first.data("00003", "SetProp(Tool.GoToPar.Speed(0.1))")
    first.send("00004 GoTo(X(20), Y(0), Z(-15))")
    time.sleep(0.2)
    first.close()
    _wait_free(server)
    second = Client(server.address)  # a new session on a cell opened afresh
    assert second.data("00001", "StartSession()") == []
    assert second.data("00002", "GetDMEVersion()") == ['DMEVersion("1.4")']
    second.close()
    _wait_free(server)


def test_scans_slide_round_and_along_the_bore(client):
    c = client
    _session(c)
    assert c.data("00003", "OnScanReport(X(), Y(), Z(), IJK())") == []
    rows = c.data("00004", "ScanOnCircle(0, 0, -15, 30, 0, -15, 0, 0, 1, 360, 0, 10)")
    ring = np.array([float(v) for row in rows for v in row.split(",")]).reshape(-1, 6)
    assert len(ring) >= 30
    circle = fit_circle(ring[:, :2])
    assert abs(2 * circle.radius - 60.0) < 0.1 and np.ptp(circle.residuals) < 0.5
    inward = -ring[:, :2] / np.linalg.norm(ring[:, :2], axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.einsum("ij,ij->i", ring[:, 3:5], inward).clip(-1, 1))).max() < 10
    rows = c.data("00005", "ScanOnLine(0, 30, -6, 0, 30, -16, 0, -1, 0, 1)")
    line = np.array([float(v) for row in rows for v in row.split(",")]).reshape(-1, 6)
    assert 9 <= len(line) <= 16 and np.abs(line[:, 1] - 30.0).max() < 0.15
    assert line[:, 2].max() - line[:, 2].min() > 8.0  # along the wall, down its 10 mm


def test_abort_during_a_scan_stops_it_sliding_and_answers_it(client, server, monkeypatch):
    """The standard's dialogue of an AbortE during a scan: the scan is answered 0006, so is what
    was queued behind it, AbortE itself completes, the session holds until ClearAllErrors, and
    the probe stands where the scan stopped."""
    c = client
    _session(c)
    slid = threading.Event()  # the scan's first point taken: the tip is sliding along the wall

    class Sliding(machine.Touch):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            slid.set()

    monkeypatch.setattr(machine, "Touch", Sliding)
    c.send("00003 ScanOnCircle(0, 0, -15, 30, 0, -15, 0, 0, 1, 360, 0, 5)")  # seconds of wall
    c.send("00004 Get(X(), Y())")
    # into the slide, however long a loaded machine takes to get there (an abort in the approach
    # is another case: no point to keep)
    assert slid.wait(60), "the scan took no point within 60 s"
    c.send("E0001 AbortE()")
    seen = []
    while "E0001 %" not in seen:
        seen.append(c.line())
    errors = {line[:5]: error_of(line) for line in seen if "! Error" in line}
    assert errors == {"00003": (2, "0006"), "00004": (2, "0006")}, seen
    assert not any(line.startswith("00003 # ") for line in seen)  # an aborted scan: no data
    assert error_of(c.call("00005", "Get(X())")[1])[1] == "0514"
    assert c.data("00006", "ClearAllErrors()") == []
    [here] = c.data("00007", "Get(X(), Y())")
    x, y = (float(v) for v in re.findall(r"\(([-\d.eE+]+)\)", here))
    assert 8.0 < np.hypot(x, y) < 22.0  # stopped at the wall's tip-centre radius, not backed off
    newest = max(server.out.glob("ippdme-*"), key=lambda d: d.stat().st_mtime)
    with (newest / "points.csv").open() as fh:
        kept = [row for row in csv.DictReader(fh) if row["tag"] == "00003"]
    assert kept and {row["method"] for row in kept} == {"ScanOnCircle (aborted)"}  # not lost


def test_scan_unknown_hint_explores_the_bore_and_returns_its_surface(tmp_path):
    project = copy_project(tmp_path)
    job = short_job(project, "obj1-cylindrical-hole.toml", max_updates=6)
    dme = DmeServer(job, project / "runs", "127.0.0.1", 0)
    thread = threading.Thread(target=dme.serve, kwargs={"sessions": 1}, daemon=True)
    thread.start()
    c = Client(dme.address, timeout=120)
    _session(c)
    assert c.data("00003", "OnScanReport(X(), Y(), Z(), IJK())") == []
    rows = c.data("00004", "ScanUnknownHint(2.0)")
    surface = np.array([float(v) for row in rows for v in row.split(",")]).reshape(-1, 6)
    assert len(surface) > 200
    radial = np.hypot(surface[:, 0], surface[:, 1])
    near_wall = np.abs(surface[:, 2] + 10) < 5
    assert np.median(np.abs(radial[near_wall] - 30.0)) < 0.5  # the bore's wall, Ø60
    assert error_of(c.call("00005", "ScanUnknownHint(0)")[1])[1] == "0509"
    c.close()
    thread.join(timeout=60)


def test_the_command_serves_a_session_and_stops(tmp_path):
    project = copy_project(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, "-m", "metrology", "serve", "ippdme"]
        + [str(project / "jobs" / "obj1-cylindrical-hole.toml"), "--port", "0", "--sessions", "1"]
        + ["--out", str(tmp_path / "sessions")],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    try:
        first = proc.stdout.readline()
        host, port = re.search(r"server on ([\d.]+):(\d+)", first).groups()
        c = Client((host, int(port)))
        _session(c)
        assert c.data("00003", "EndSession()") == []
        c.close()
        assert proc.wait(timeout=60) == 0
        assert "stopped after 1 session" in proc.stdout.read()
    finally:
        proc.kill()
    [record] = (tmp_path / "sessions").glob("ippdme-*")
    assert "> 00003 %" in (record / "session.log").read_text()


def test_a_fault_in_a_method_is_an_error_and_the_session_serves_on(tmp_path, monkeypatch):
    project = copy_project(tmp_path)
    job = load_job(project / "jobs" / "obj1-cylindrical-hole.toml")
    monkeypatch.setitem(HANDLERS, "GetDMEVersion", lambda s, c: 1 / 0)
    sent: list[str] = []
    session = Session(job, sent.append, SessionLog(tmp_path / "session"))
    session.started = True  # no cell needed for these
    session.receive("00001 GetDMEVersion()")
    session.receive("00002 ClearAllErrors()")
    session.receive("00003 GetMachineClass()")
    end = time.monotonic() + 10
    while "00003 %" not in sent and time.monotonic() < end:
        time.sleep(0.01)
    [fault] = [line for line in sent if line.startswith("00001 !")]
    assert error_of(fault) == (3, "0511") and "ZeroDivisionError" in fault
    assert "00002 %" in sent and "00003 # GetMachineClass(CartCMM)" in sent
    session.close()


@pytest.mark.parametrize(
    "fault, number",
    [
        (SafetyStop("contact force 31 N over the limit 30 N"), "2001"),
        (StaleSensor("no fresh F/T sample for 61 ms"), "0500"),
        (DeadlineMissed("50 slots in a row late"), "0500"),
        (ConnectionLost("the controller stopped answering"), "0503"),
    ],
)
def test_the_cells_faults_are_the_standards_errors(fault, number):
    """A safety stop is the standard's error with the stop's own words: the force limit a head
    error (2001), a silent sensor or a missed deadline an emergency stop (0500), not a force."""
    from metrology.serve.machine import Machine

    machine = Machine.__new__(Machine)  # only its fault mapping
    with pytest.raises(DmeError) as caught, machine._faults("PtMeas"):
        raise fault
    assert caught.value.number == number and str(fault) in caught.value.detail
    assert caught.value.cause == "PtMeas"


# --- the part's coordinate system -------------------------------------------------------------


def test_the_part_csy_is_the_standards_transformation():
    """p' = R (p − t), R = Rz'(Phi) Rx'(Theta) Rz'(Psi) — rotations of the axes, as written in
    the standard — against CsyTransformation's Euler angles."""
    from metrology.serve.csy import CsyTransformation

    def axes_z(a):
        c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
        return np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])

    def axes_x(a):
        c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
        return np.array([[1, 0, 0], [0, c, s], [0, -s, c]])

    rng = np.random.default_rng(3)
    for _ in range(20):
        t = rng.uniform(-100, 100, 3)
        theta, psi, phi = rng.uniform(0, 180), rng.uniform(-400, 400), rng.uniform(-400, 400)
        csy = CsyTransformation(*t, theta, psi, phi)
        r = axes_z(phi) @ axes_x(theta) @ axes_z(psi)
        p = rng.uniform(-100, 100, 3)
        assert np.allclose(csy.to_part(p), r @ (p - t), atol=1e-9)
        assert np.allclose(csy.to_machine(csy.to_part(p)), p, atol=1e-9)
        assert 0 <= csy.psi < 360 and 0 <= csy.phi < 360
    turned = CsyTransformation(10, 0, 0, 0, 90, 0)  # the part's x along the machine's y
    assert np.allclose(turned.to_machine([1, 0, 0]), [10, 1, 0])
    assert np.allclose(turned.direction_to_part([0, 1, 0]), [1, 0, 0])


def test_a_client_measures_the_bore_in_its_part_csy(client, server):
    """The part's system turned 30° about z and set off (5, −3, −15): touches sent and answered
    in it find the bore's axis where the machine has it, seen from the part."""
    from metrology.serve.csy import CsyTransformation

    c = client
    _session(c)
    part = CsyTransformation(5.0, -3.0, -15.0, 0.0, 30.0, 0.0)
    assert c.data("00003", "SetCsyTransformation(PartCsy, 5, -3, -15, 0, 30, 0)") == []
    assert c.data("00004", "SetCoordSystem(PartCsy)") == []
    assert c.data("00005", "GetCoordSystem()") == ["CoordSystem(PartCsy)"]
    assert c.data("00006", "GetCsyTransformation(PartCsy)") == [
        "X0(5.0), Y0(-3.0), Z0(-15.0), Theta(0.0), Psi(30.0), Phi(0.0)"
    ]
    assert c.data("00007", "OnPtMeasReport(X(), Y(), Z(), IJK())") == []
    axis = part.to_part([0.0, 0.0, -15.0])  # the bore's axis at mid-depth, in part coordinates
    points = []
    for k, a in enumerate(np.radians(np.arange(8) * 45.0 + 10.0)):
        radial = np.array([np.cos(a), np.sin(a), 0.0])
        x, y, z = axis + 30 * radial
        [row] = c.data(
            f"{10 + k:05d}",
            f"PtMeas(X({x:.4f}), Y({y:.4f}), Z({z:.4f}), IJK({-radial[0]:.6f}, "
            f"{-radial[1]:.6f}, 0))",
        )
        values = [float(v) for v in re.findall(r"-?\d+\.?\d*(?:[eE][-+]?\d+)?", row)]
        points.append(values[:3])
        assert np.degrees(np.arccos(np.clip(np.dot(values[3:6], -radial), -1, 1))) < 3.0
    circle = fit_circle(np.array(points)[:, :2])  # 8 touches of 0.05 mm arm repeatability
    assert abs(2 * circle.radius - 60.0) < 0.06
    assert np.linalg.norm(circle.centre - axis[:2]) < 0.05  # a frame turned wrong: millimetres
    [in_part] = c.data("00030", "Get(X(), Y(), Z())")
    assert c.data("00031", "SetCoordSystem(MachineCsy)") == []
    [in_machine] = c.data("00032", "Get(X(), Y(), Z())")

    def xyz(row):
        return np.array([float(v) for v in re.findall(r"\(([^)]*)\)", row)])

    assert np.allclose(part.to_machine(xyz(in_part)), xyz(in_machine), atol=1e-5)
    theta = c.call("00033", "SetCsyTransformation(PartCsy, 0, 0, 0, 200, 0, 0)")
    assert error_of(theta[1]) == (3, "1007")
    assert c.data("00034", "ClearAllErrors()") == []
    assert error_of(c.call("00035", "SetCoordSystem(RotaryTableVarCsy)")[1])[1] == "0506"
    assert c.data("00036", "ClearAllErrors()") == []
    assert error_of(c.call("00037", "SetCoordSystem(Elsewhere)")[1])[1] == "0505"
    assert c.data("00038", "ClearAllErrors()") == []
    assert c.data("00039", "EndSession()") == []
    c.close()
    _wait_free(server)
    record = max((server.out).glob("ippdme-*"), key=lambda p: p.stat().st_mtime)
    summary = json.loads((record / "session.json").read_text())
    assert summary["points_csy"] == "MachineCsy"
    assert [s["active"] for s in summary["coordinate_systems"]] == [
        "MachineCsy",
        "PartCsy",
        "MachineCsy",
    ]
    assert summary["coordinate_systems"][0]["part_csy"]["psi"] == 30.0
    rows = list(csv.DictReader((record / "points.csv").open()))
    radii = [np.hypot(float(r["x_mm"]), float(r["y_mm"])) for r in rows]
    assert np.allclose(radii, 30.0, atol=0.05)  # in machine coordinates: about the bore's axis


def test_a_session_s_report_says_its_errors_and_scans_and_comes_as_pdf(tmp_path):
    from metrology.serve.machine import Touch

    record = SessionLog(tmp_path / "session")
    record.summary = {"job": "j", "cell": "sim", "probe": "p", "tip_radius_mm": 1.0}
    record.line("<", "00003 ScanOnLine(0, 30, -6, 0, 30, -16, 0, -1, 0, 1)")
    for z in np.linspace(-6, -16, 11):
        p = np.array([0.0, 30.0, z])
        record.point("00003", "ScanOnLine", Touch(p, np.array([0.0, -1, 0]), p - [0, 1, 0], 1.0))
    record.line(">", '00004 ! Error(2, 1006, "ScanOnLine", "Surface not found: lost contact")')
    record.close()
    report = (tmp_path / "session" / "report.html").read_text()
    assert "Surface not found: lost contact" in report and "1006" in report
    assert '<td>00003</td><td>ScanOnLine</td><td class="n">11</td>' in report
    assert (tmp_path / "session" / "report.pdf").read_bytes().startswith(b"%PDF")


def test_a_session_s_trace_goes_to_parts_as_it_grows_and_continues_across_cells(
    tmp_path, monkeypatch
):
    """A long session's trace is not held in memory: parts as it grows (a server that dies
    keeps them), merged at the end; a second StartSession's cell clock continues the first's."""
    from metrology.control import MotionChunk
    from metrology.serve import trace as module

    monkeypatch.setattr(module, "PART_ROWS", 50)
    trace = module.SessionTrace(tmp_path, contact_threshold_n=0.2)

    def motion(n, force, t0=0.0):  # n cycles of 1 ms from the cell's time t0
        t = t0 + np.arange(n) * 0.001
        f = np.tile([0.0, 0.0, force], (n, 1))
        return MotionChunk(t, np.zeros((n, 3)), np.zeros((n, 3)), f, f, np.ones(n, bool))

    trace.cell_opened()
    trace.chunk(motion(600, 0.0), "00001")  # 60 rows kept: a part
    assert len(list((tmp_path / "trace").glob("part-*.parquet"))) == 1
    trace.chunk(motion(300, 1.0, t0=0.6), "00002")
    trace.cell_opened()  # a new session's cell: its clock starts at 0 again
    trace.chunk(motion(300, 0.0), "00003")
    trace.close()
    t = pq.read_table(tmp_path / "trace.parquet").to_pydict()
    assert len(t["t_s"]) == trace.rows == 60 + 30 + 30
    assert np.all(np.diff(t["t_s"]) >= 0)  # in order across both cells
    assert t["tag"][:60] == ["00001"] * 60 and t["tag"][-30:] == ["00003"] * 30
    assert t["contact"][60:90] == [True] * 30 and not any(t["contact"][:60])
    assert tuple(t) == module.SESSION_TRACE_COLUMNS and not (tmp_path / "trace").exists()


def test_named_coordinate_systems_outlive_the_session(tmp_path):
    """SaveActiveCoordSystem / SaveNamedCsyTransformation, then in a later session (a new
    server on the same directory) EnumCoordSystems, LoadCoordSystem, GetNamed…, Delete…."""
    from metrology.serve.csy import CsyStore

    project = copy_project(tmp_path)
    job = load_job(project / "jobs" / "obj1-cylindrical-hole.toml")
    job = job.model_copy(update={"report": job.report.model_copy(update={"formats": []})})
    sent: list[str] = []

    def session() -> Session:
        sent.clear()
        s = Session(job, sent.append, SessionLog(tmp_path / "s", ()), store=CsyStore(path))
        s.started = True  # no cell needed for these
        return s

    def answers(s: Session, tag: str) -> list[str]:
        end = time.monotonic() + 10
        while not any(x.startswith(f"{tag} %") or x.startswith(f"{tag} !") for x in sent):
            assert time.monotonic() < end, sent
            time.sleep(0.01)
        return [x[6:] for x in sent if x.startswith(tag)]

    path = tmp_path / "coordinate_systems.json"
    s = session()
    s.receive("00001 SetCsyTransformation(PartCsy, 1, 2, 3, 10, 20, 30)")
    s.receive('00002 SaveActiveCoordSystem("fixture A")')
    s.receive('00003 SaveNamedCsyTransformation("fixture B", 4, 5, 6, 0, 90, 0)')
    assert answers(s, "00003")[-1] == "%"
    s.close()
    assert set(json.loads(path.read_text())) == {"fixture A", "fixture B"}
    s = session()  # later: a new session, the store read back from its file
    s.receive("00001 EnumCoordSystems()")
    assert answers(s, "00001") == ["&", '# "fixture A"', '# "fixture B"', "%"]
    s.receive('00002 LoadCoordSystem("fixture A")')
    s.receive("00003 GetCsyTransformation(PartCsy)")
    assert "# X0(1.0), Y0(2.0), Z0(3.0), Theta(10.0), Psi(20.0), Phi(30.0)" in answers(s, "00003")
    s.receive('00004 GetNamedCsyTransformation("fixture B")')
    assert "# X0(4.0), Y0(5.0), Z0(6.0), Theta(0.0), Psi(90.0), Phi(0.0)" in answers(s, "00004")
    s.receive('00005 DeleteCoordSystem("fixture B")')
    s.receive('00006 LoadCoordSystem("fixture B")')
    assert error_of(answers(s, "00006")[1]) == (3, "1013")
    s.receive("00007 ClearAllErrors()")
    s.receive('00008 SaveNamedCsyTransformation("bad", 0, 0, 0, 181, 0, 0)')
    assert error_of(answers(s, "00008")[1]) == (3, "1007")
    s.close()
    assert set(json.loads(path.read_text())) == {"fixture A"}


def _reports(c: Client, tag: str, until: str) -> tuple[list[np.ndarray], list[str]]:
    """The daemon's reports under `tag` (as points) while `until`'s command runs, and its lines."""
    points, mine = [], []
    while True:
        line = c.line()
        if line.startswith(tag + " # "):
            points.append(np.array([float(v) for v in re.findall(r"\(([-\d.eE+]+)\)", line)]))
        elif line.startswith(until):
            mine.append(line[6:])
            if line[6:] == "%" or line[6:].startswith("!"):
                return points, mine


@pytest.fixture
def realtime_server(tmp_path):
    """A server on the simulator in real time (`[cell] realtime`): a move takes its arm time in
    wall time, as on an arm, so reports by time come as a client sees them."""
    project = copy_project(tmp_path)
    job = load_job(project / "jobs" / "obj1-cylindrical-hole.toml")
    cell = job.cell.model_copy(update={"realtime": True})
    report = job.report.model_copy(update={"formats": []})
    dme = DmeServer(
        job.model_copy(update={"cell": cell, "report": report}), tmp_path / "runs", "127.0.0.1", 0
    )
    thread = threading.Thread(target=dme.serve, daemon=True)
    thread.start()
    yield dme
    dme.shutdown()
    thread.join(timeout=30)


def test_on_move_report_reports_the_tip_while_it_moves_until_stopped(realtime_server):
    c = Client(realtime_server.address)
    assert error_of(c.call("E0001", "OnMoveReportE(Time(0.2), X())")[1])[1] == "0508"
    _session(c)
    assert c.data("00003", "SetProp(Tool.GoToPar.Speed(4))") == []
    assert c.call("E0001", "OnMoveReportE(Time(0.2), X(), Y(), Z())") == ["&", "%"]
    assert error_of(c.call("E0002", "OnMoveReportE(Dis(1), X())")[1]) == (2, "0515")
    assert c.data("00004", "ClearAllErrors()") == []
    c.send("00005 GoTo(X(4), Y(0), Z(-15))")  # about 1.2 s, accelerating and braking
    points, answer = _reports(c, "E0001", "00005")
    assert answer == ["&", "%"]
    assert 3 <= len(points) <= 7, points  # Time(0.2): one each 0.2 s of the move
    xyz = np.array(points)
    assert xyz.shape[1] == 3 and (np.diff(xyz[:, 0]) > -0.2).all()  # on its way out along X
    assert (-0.3 < xyz[:, 0]).all() and (xyz[:, 0] < 4.3).all()
    assert np.allclose(xyz[:, 1:], [0.0, -15.0], atol=0.3)
    assert c.data("00006", "GetDMEVersion()") == ['DMEVersion("1.4")']  # no report: not moving
    assert c.call("00007", "StopDaemon(E0001)") == ["&", "%"]
    c.send("00008 GoTo(X(0))")
    points, answer = _reports(c, "E0001", "00008")
    assert answer == ["&", "%"] and points == []  # stopped: the move is not reported
    assert error_of(c.call("00009", "StopDaemon(E0001)")[1]) == (2, "0513")
    assert c.data("00010", "ClearAllErrors()") == []
    stop_all = c.call("00011", "StopAllDaemons()")  # none runs: a warning, then done
    assert error_of(stop_all[1]) == (1, "0512") and c.line() == "00011 %"
    # by distance: each report at least Dis from the one before, along the straight line
    assert c.call("E0003", "OnMoveReportE(Dis(1.5), X(), Y())") == ["&", "%"]
    c.send("00012 GoTo(X(4))")
    points, answer = _reports(c, "E0003", "00012")
    assert answer == ["&", "%"] and 1 <= len(points) <= 2, points
    xy = np.array([[0.0, 0.0], *points])
    assert (np.linalg.norm(np.diff(xy, axis=0), axis=1) >= 1.5 - 0.1).all()  # the arm's noise
    assert error_of(c.call("E0004", "OnMoveReportE(Time(1), X())")[1])[1] == "0515"
    assert c.data("00013", "ClearAllErrors()") == []
    assert c.data("00014", "EndSession()") == []  # every daemon stopped with it
    _session(c)
    assert error_of(c.call("E0005", "OnMoveReportE(Time(0.05), X())")[1])[1] == "0509"
    assert c.data("00015", "ClearAllErrors()") == []
    assert error_of(c.call("E0006", "OnMoveReportE(X())")[1])[1] == "0502"  # when to report?
    assert c.data("00016", "ClearAllErrors()") == []
    assert error_of(c.call("E0007", "OnMoveReportE(Time(1), R())")[1])[1] == "0506"
    c.close()


def test_enum_all_prop_lists_every_property_at_every_depth(client):
    c = client
    _session(c)
    rows = c.data("00003", "EnumAllProp(Tool())")
    names = dict(tuple(v.strip().strip('"') for v in row.split(",")) for row in rows)
    assert names["Name"] == "String" and names["AvrRadius"] == "Number"
    assert names["PtMeasPar"] == "Property" and names["PtMeasPar.Approach"] == "Number"
    assert names["GoToPar"] == "Property" and names["GoToPar.Speed"] == "Number"
    assert set(names) >= {"PtMeasPar.Search", "PtMeasPar.Retract", "PtMeasPar.Speed"}
    assert c.data("00004", "EnumAllProp(Tool.GoToPar())") == ['"Speed", "Number"']
    for key in names:  # every property it names, GetProp reads
        if names[key] != "Property":
            assert c.data("00005", f"GetProp(Tool.{key}())")
    assert error_of(c.call("00006", "EnumAllProp(Tool.Colour())")[1])[1] == "0510"
