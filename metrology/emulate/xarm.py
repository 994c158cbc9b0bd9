"""An xArm controller on the loopback interface, with the simulator's physics behind it: the job's
part, probe, noise, faults and xArm 6 kinematics, so the xArm backend (and UFACTORY's unmodified
SDK under it) is tested without the arm.

It serves the subset of the controller's private Modbus-TCP protocol that the SDK uses for this
cell — read from the SDK's source (xarm/core/wrapper/uxbus_cmd*.py, xarm/x3/base.py): a request
is u16 transaction id, u16 protocol id (2, or 3 once the SDK's heartbeat is on), u16 length, u8
register, parameters; the reply echoes the first three, then the register, a state byte (0x40 an
error is set, 0x20 a warning, 0x10 not ready to move, 0x08 invalid request) and the data. Integers
are big-endian, floats little-endian. Registers: the version and serial, motion enable, state,
mode, command count, error and warning codes and their clearing, servo-Cartesian setpoints, the
TCP offset, pose and joint reads, and the F/T sensor's enable, mode, zero and data. The real-time
report (its own port) sends a 135-byte frame at 100 Hz: length, state | mode << 4, command count,
7 joint angles, the TCP pose, 7 joint torques, the F/T sensor's external and raw wrenches. While
servo setpoints stream, a frame waits for the next setpoint's reply and goes out after it, in the
servo cycle's slack, so that its joint solution (~1 ms of the interpreter) never delays a reply.

Like the controller, it moves only when enabled, in servo-Cartesian mode (1) and state 0–2; an
error sets state 4 and stops it until cleared. A servo setpoint farther than MAX_STEP_MM from the
last is refused with error C24 (speed exceeds limit), as the controller refuses a jump.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from metrology.cell import ArmModel, KinematicArm, SimCell, base_pose
from metrology.cell.xarm import EMULATOR_BOX, REPORT_PORT, rotation_of, rpy_of
from metrology.emulate.netft import LOOPBACK, NetFTEmulator, check_loopback
from metrology.errors import CellError, SensorFault
from metrology.measure import reference_mesh

if TYPE_CHECKING:
    from metrology.config import Job

SERIAL = "XS1304EMU001"
# axis, type, arm serial, control box serial (which tells the xArm backend it is emulated), firmware
VERSION = f"6,5,{SERIAL},{EMULATOR_BOX},v2.5.0"
REPORT_HZ = 100.0
REPORT_SIZE = 135
MAX_STEP_MM = 5.0  # one servo setpoint may move the TCP this far (250 mm/s at 50 Hz)
START_RAISE_MM = 5.0  # the arm waits this far above the job's start (the cell moves it in)
FT_SILENT_ERROR_S = 0.05  # the controller's own F/T watchdog: C18 after this long without data
ERR_FT_COMM, ERR_SPEED, ERR_PLANNING = 18, 24, 25
# registers (XCONF.UxbusReg)
GET_VERSION, GET_ROBOT_SN = 1, 2
MOTION_EN, SET_STATE, GET_STATE, GET_CMDNUM, GET_ERROR, CLEAN_ERR, CLEAN_WAR = (
    11,
    12,
    13,
    14,
    15,
    16,
    17,
)
SET_MODE, MOVE_SERVO_CART, SET_TCP_OFFSET, GET_TCP_POSE, GET_JOINT_POS = 19, 30, 35, 41, 42
FT_GET_DATA, FT_ENABLE, FT_SET_MODE, FT_GET_MODE, FT_SET_ZERO = 200, 201, 202, 203, 206
HEARTBEAT = 0


class XArmEmulator:
    """The emulated controller (and, with ft = "netft", an ATI Net F/T beside it); `start()`
    serves until `close()`. Faults for tests: `raise_error(code)`, `drop_connections()`,
    `silence_ft()`."""

    def __init__(
        self,
        job: Job,
        control_port: int = 502,
        ft: str = "xarm",
        rdt_port: int = 49152,
        http_port: int = 80,
        host: str = LOOPBACK,
    ):
        check_loopback(host)
        self.host, self.job, self.ft = host, job, ft
        cfg, part = job.cell, job.part
        self._base = np.asarray(cfg.arm.base_mm, dtype=np.float64)
        start = np.asarray(part.start_mm, dtype=np.float64)
        start[2] = min(start[2] + START_RAISE_MM, part.workspace_max_mm[2])
        self.dt = job.motion.control_period_s
        self.sim = SimCell(
            reference_mesh(part),
            job.probe_spec,
            cfg,
            self.dt,
            start,
            np.random.default_rng(job.seed),
        )
        nominal = ArmModel(
            tool_mm=np.array([0.0, 0.0, job.probe_spec.stylus_length_mm]),
            base=base_pose(cfg.arm.base_mm),
        )
        self._joints_of = KinematicArm(nominal, nominal)  # the controller's own IK, for reports
        self._joints_lock = threading.Lock()
        self._exact: tuple | None = None  # ((x, rotation) bytes, q)
        self._lock = threading.RLock()
        self.setpoint = start.copy()  # cell frame, what the controller holds
        self.rotation = self.sim.tool_rotation.copy()
        self._target: tuple[np.ndarray, np.ndarray] | None = None
        self.enabled, self.state, self.mode, self._pending_mode = False, 4, 0, 0
        self.error_code = self.warn_code = 0
        self.tcp_offset = [0.0] * 6
        self.ft_enabled, self.ft_mode = False, 0
        self._ft_zero = np.zeros(6)
        self._ft_fresh_at = time.monotonic()
        self._silent = False
        self.servo_commands = 0
        # each servo reply sent (its count and time), for the report to follow: see _in_slack()
        self._served = threading.Condition()
        self._served_n, self._served_at = 0, -math.inf
        # where a client's stall was the emulator's: its physics thread's longest lateness on
        # its period, and the longest from a command frame read to its reply sent (s)
        self.physics_late_max_s = 0.0
        self.reply_max_s = 0.0
        self.unknown_registers: set[int] = set()
        self._running = False
        self._clients: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self.control = _listen(host, control_port)
        self.report = _listen(host, REPORT_PORT)
        self.control_port = self.control.getsockname()[1]
        self.report_port = self.report.getsockname()[1]
        self.netft = NetFTEmulator(rdt_port, http_port, host) if ft == "netft" else None

    # --- running ----------------------------------------------------------------------

    def start(self) -> XArmEmulator:
        self._running = True
        for name, target in (
            ("xarm-emu-control", lambda: self._accept(self.control, self._serve_control)),
            ("xarm-emu-report", lambda: self._accept(self.report, self._serve_report)),
            ("xarm-emu-physics", self._physics),
        ):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def close(self) -> None:
        """Stop serving; every socket and thread ends."""
        self._running = False
        self.drop_connections()
        for s in (self.control, self.report):
            with contextlib.suppress(OSError):
                s.close()
        if self.netft is not None:
            self.netft.close()
        for t in self._threads:
            t.join(2.0)

    def __enter__(self) -> XArmEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # --- faults -------------------------------------------------------------------------

    def raise_error(self, code: int) -> None:
        """The controller detects an error: it stops the arm (state 4) until it is cleared."""
        with self._lock:
            self.error_code, self.state, self._target = code, 4, None

    def drop_connections(self) -> None:
        """Every client connection breaks (a cable pulled); the servers keep listening."""
        with self._lock:
            clients, self._clients = self._clients, []
        for c in clients:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)
            with contextlib.suppress(OSError):
                c.close()

    def silence_ft(self) -> None:
        """The F/T sensor stops sending: a Net F/T goes quiet; the xArm's own sensor trips the
        controller's F/T watchdog (C18), as on the arm."""
        self._silent = True
        if self.netft is not None:
            self.netft.silent = True

    # --- physics ------------------------------------------------------------------------

    def _physics(self) -> None:
        """One simulator cycle per period of wall time, toward the newest servo setpoint."""
        slot = time.perf_counter()
        while self._running:
            with self._lock:
                try:
                    self._tick()
                except SensorFault:
                    self.raise_error(ERR_FT_COMM)
                except CellError:
                    self.raise_error(ERR_PLANNING)
            slot += self.dt
            delay = slot - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            else:
                self.physics_late_max_s = max(self.physics_late_max_s, -delay)
                if delay < -self.dt:
                    slot = time.perf_counter()

    def stall_figures(self) -> str:
        """In words: the physics thread's longest lateness and the slowest reply, for the
        emulator's last line (a client's stall that was the emulator's shows here)."""
        return (
            f"its physics thread at most {self.physics_late_max_s * 1000:.1f} ms late, the "
            f"slowest reply {self.reply_max_s * 1000:.1f} ms after its command was read"
        )

    def _tick(self) -> None:
        if self._target is not None and self._moving():
            position, rotation = self._target
            if not np.array_equal(rotation, self.rotation):
                self.sim.orient(rotation)
                self.rotation = rotation
            self.setpoint = position
        self.sim.command(self.setpoint)
        w = self.sim.read_wrench()
        now = time.monotonic()
        if w.fresh and not self._silent:
            self._ft_fresh_at = now
            if self.netft is not None:
                self.netft.send(w.force_n, w.torque_nmm)
        elif self.ft == "xarm" and self.ft_enabled and now - self._ft_fresh_at > FT_SILENT_ERROR_S:
            if not self.error_code:
                self.raise_error(ERR_FT_COMM)

    def _moving(self) -> bool:
        return self.enabled and self.mode == 1 and self.state < 3 and not self.error_code

    # --- the control port ---------------------------------------------------------------

    def _accept(self, server: socket.socket, serve) -> None:
        while self._running:
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            # blocking, whatever the process's default: the SDK sets it to 1 s
            # (socket.setdefaulttimeout in SocketPort), which an accepted socket inherits, and a
            # client quiet for a second (a loaded machine, no heartbeat yet) would lose its link
            conn.settimeout(None)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._clients.append(conn)
            threading.Thread(target=serve, args=(conn,), daemon=True).start()

    def _serve_control(self, conn: socket.socket) -> None:
        buffer = b""
        try:
            while self._running:
                data = conn.recv(4096)
                if not data:
                    return
                buffer += data
                while len(buffer) >= 6:
                    length = struct.unpack(">H", buffer[4:6])[0] + 6
                    if len(buffer) < length:
                        break
                    frame, buffer = buffer[:length], buffer[length:]
                    began = time.perf_counter()
                    reply = self._handle(frame)
                    if reply is not None:
                        conn.sendall(reply)
                        self.reply_max_s = max(self.reply_max_s, time.perf_counter() - began)
                        if frame[6] == MOVE_SERVO_CART:
                            self._servo_replied()
        except OSError:
            return
        finally:
            with contextlib.suppress(OSError):
                conn.close()

    def _handle(self, frame: bytes) -> bytes | None:
        trans_id, prot_id = struct.unpack(">HH", frame[:4])
        register, params = frame[6], frame[7:]
        if register == HEARTBEAT and prot_id != 2 and prot_id != 3:
            return None
        with self._lock:
            ok, data = self._register(register, params)
            flags = (0x40 if self.error_code else 0) | (0x20 if self.warn_code else 0)
            if not self.enabled or self.state >= 4:
                flags |= 0x10
            if not ok:
                flags |= 0x08
        body = bytes([register, flags]) + data
        return struct.pack(">HHH", trans_id, prot_id, len(body)) + body

    def _register(self, register: int, p: bytes) -> tuple[bool, bytes]:
        """(accepted, reply data) of one request; the lock is held."""
        if register == GET_VERSION:
            return True, VERSION.encode().ljust(40, b"\0")
        if register == GET_ROBOT_SN:
            return True, SERIAL.encode().ljust(40, b"\0")
        if register == MOTION_EN:
            self.enabled = bool(p[1]) if len(p) > 1 else False
            if not self.enabled:
                self.state = 4
            return True, b""
        if register == SET_STATE:
            value = p[0] if p else 0
            if value == 0:
                if not self.enabled or self.error_code:
                    return False, b""
                self.state, self.mode = 2, self._pending_mode
            else:
                self.state = value
                if value == 4:
                    self._target = None
            return True, b""
        if register == GET_STATE:
            return True, bytes([self.state])
        if register == GET_CMDNUM:
            return True, struct.pack(">H", 0)
        if register == GET_ERROR:
            return True, bytes([self.error_code, self.warn_code])
        if register == CLEAN_ERR:
            self.error_code, self._silent = 0, False
            self._ft_fresh_at = time.monotonic()
            return True, b""
        if register == CLEAN_WAR:
            self.warn_code = 0
            return True, b""
        if register == SET_MODE:
            self._pending_mode = p[0] if p else 0  # takes effect with set_state(0)
            return True, b""
        if register == MOVE_SERVO_CART:
            return self._servo(struct.unpack("<9f", p[:36])), b""
        if register == SET_TCP_OFFSET:
            self.tcp_offset = list(struct.unpack("<6f", p[:24]))
            return True, b""
        if register == GET_TCP_POSE:
            return True, struct.pack("<6f", *self._pose6())
        if register == GET_JOINT_POS:
            return True, struct.pack("<7f", *self._joints(), 0.0)
        if register == FT_ENABLE:
            self.ft_enabled = bool(p[0]) if p else False
            self._ft_fresh_at = time.monotonic()
            return True, b""
        if register == FT_SET_MODE:
            self.ft_mode = p[0] if p else 0
            return True, b""
        if register == FT_GET_MODE:
            return True, bytes([self.ft_mode])
        if register == FT_SET_ZERO:
            self._ft_zero = self._raw_ft()
            return True, b""
        if register == FT_GET_DATA:
            raw = bool(p) and p[0] == 1
            ft = self._raw_ft() if raw else self._raw_ft() - self._ft_zero
            return True, struct.pack("<6f", *ft.tolist())
        self.unknown_registers.add(register)
        return False, b""

    def _servo(self, values: tuple[float, ...]) -> bool:
        x, y, z, roll, pitch, yaw, _speed, _acc, tool_coord = values
        if tool_coord or not self._moving():
            return False
        position = np.array([x, y, z]) + self._base
        if float(np.linalg.norm(position - self.setpoint)) > MAX_STEP_MM:
            self.raise_error(ERR_SPEED)
            return True  # the reply carries the error flag
        self._target = (position, rotation_of(roll, pitch, yaw))
        self.state = 1
        self.servo_commands += 1
        return True

    # --- what the controller reports ------------------------------------------------

    def _pose6(self) -> list[float]:
        pose = self.sim.read_pose()
        roll, pitch, yaw = rpy_of(pose[:3, :3])
        return [*(pose[:3, 3] - self._base).tolist(), roll, pitch, yaw]

    def _joints(self) -> list[float]:
        return self._joints_at(self.setpoint.copy(), self.rotation.copy()).tolist()

    def _joints_at(self, x: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """The controller's joint solution for the TCP at x (its inverse kinematics, warm-started
        from the last; ~1 ms), kept while the arm stands still."""
        with self._joints_lock:
            key = (x.tobytes(), rotation.tobytes())
            if self._exact is None or self._exact[0] != key:
                self._exact = (key, self._joints_of.joints(x, rotation).copy())
            return self._exact[1]

    def _servo_replied(self) -> None:
        with self._served:
            self._served_n, self._served_at = self._served_n + 1, time.perf_counter()
            self._served.notify_all()

    def _in_slack(self) -> None:
        """While servo setpoints stream, wait (at most two servo periods) for the next one's
        reply to be sent: the report's inverse kinematics (~1 ms of the interpreter while the arm
        moves) then runs in the slack before the setpoint after, not in the way of its reply — as
        a controller's report task runs in its servo cycle's idle time."""
        with self._served:
            if time.perf_counter() - self._served_at > 2 * self.dt:
                return
            n = self._served_n
            self._served.wait_for(lambda: self._served_n != n, timeout=2 * self.dt)

    def _raw_ft(self) -> np.ndarray:
        """The sensor's wrench (sensor frame) in the xArm's units, N and N·m."""
        w = self.sim.read_wrench()
        return np.r_[w.force_n, w.torque_nmm / 1000.0]

    def _serve_report(self, conn: socket.socket) -> None:
        period = 1.0 / REPORT_HZ
        slot = time.perf_counter()
        try:
            while self._running:
                self._in_slack()
                with self._lock:
                    setpoint, rotation = self.setpoint.copy(), self.rotation.copy()
                    pose6 = self._pose6()
                    ft = self._raw_ft() if self.ft_enabled else np.zeros(6)
                    head = bytes([self.state | (self.mode << 4)])
                joints = self._joints_at(setpoint, rotation).tolist()
                frame = (
                    struct.pack(">I", REPORT_SIZE)
                    + head
                    + struct.pack(">H", 0)
                    + struct.pack("<7f", *joints, 0.0)
                    + struct.pack("<6f", *pose6)
                    + struct.pack("<7f", *[0.0] * 7)
                    + struct.pack("<6f", *(ft - self._ft_zero).tolist())
                    + struct.pack("<6f", *ft.tolist())
                )
                conn.sendall(frame)
                slot += period
                delay = slot - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -period:
                    slot = time.perf_counter()
        except OSError:
            return
        finally:
            with contextlib.suppress(OSError):
                conn.close()


def _listen(host: str, port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        s.bind((host, port))
    except PermissionError as exc:
        s.close()
        raise PermissionError(
            f"port {port} needs root on this machine: choose a port above 1023 (and set it in "
            "the job's [cell.xarm] or [cell.netft])"
        ) from exc
    except OSError as exc:
        s.close()
        raise OSError(f"cannot listen on {host}:{port}: {exc.strerror}") from exc
    s.listen(4)
    s.settimeout(0.1)
    return s
