"""The UFACTORY xArm backend, through UFACTORY's SDK (xarm-python-sdk, `XArmAPI`).

At open the cell connects (the real-time report, 100 Hz), clears the controller's errors, enables
the motors, sets the controller's TCP to the probe's tip centre (the nominal tool, [0, 0, stylus]),
selects servo-Cartesian mode (mode 1), reads the F/T sensor's first sample and moves the probe in a
straight, jerk-free line to the start position. Each `command` streams one setpoint
(`set_servo_cartesian`, a round trip to the controller); a nonzero reply is turned into a
`ControllerFault` that says what the controller's error code means, a lost connection into a
`ConnectionLost`. Every exit path stops the arm (`set_state(4)`) and disconnects.

Frames: the cell frame is the controller's base frame shifted by `[cell.arm] base_mm` (axes
parallel), as on the simulator. An arm-calibration record's model is applied to the commands:
the controller moves its nominal model, so the tip lands where the calibrated model puts the joints
that nominal solution gives; a setpoint x is sent as x + e(x), e(x) = nominal(IK_calibrated(x)) − x,
linearised every few mm like the simulator's arm (`KinematicArm`), and a reported pose r is read
back as r − e(r − e(r)).

Time: the cell's clock is `time.monotonic()` since it opened. The reported pose is the one of the
report frame nearest the newest F/T sample, interpolated between frames, so a contact point and
its force describe the same instant (the report runs at 100 Hz, the servo faster).
"""

from __future__ import annotations

import array
import atexit
import contextlib
import io
import logging
import math
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

from metrology.cell.base import TOOL_DOWN, Cell, Wrench
from metrology.cell.ft import FTSource, NetFT, XArmFT
from metrology.cell.kinematics import ArmModel, KinematicArm, base_pose
from metrology.errors import CellError, ConnectionLost, ControllerFault, StartInContact

if TYPE_CHECKING:
    from metrology.config import CellSection, Probe

log = logging.getLogger(__name__)

SERVO_CARTESIAN_MODE = 1
STATE_READY, STATE_STOPPED = 0, 4
# a servo setpoint unanswered this long is a lost link: longer than the ~190 ms stalls the SDK's
# users report when streaming at 60-100 Hz (which the deadline monitor rides out: 50 × 4 ms)
REPLY_TIMEOUT_S = 0.5
ERR_TIMEOUT = 3  # the SDK's code for a reply that did not come (XCONF.UxbusState.ERR_TOUT)
MOVE_STOP_FORCE_N = 2.0  # a move to the start that feels this much more force stops: a contact
MIN_MOVE_S = 0.5
TESTED_SDK = "1.18.4"
EMULATOR_BOX = "METROLOGY-EMU"  # the control box serial `metrology emulate xarm` answers with
REPORT_PORT = 30003  # the real-time report's: the SDK parses reports from this port only


def rpy_of(rotation: np.ndarray) -> tuple[float, float, float]:
    """The xArm's roll, pitch, yaw (rad) of a rotation: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll, pitch, yaw = Rotation.from_matrix(rotation).as_euler("xyz")
    return float(roll), float(pitch), float(yaw)


def rotation_of(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The rotation (3, 3) of the xArm's roll, pitch, yaw (rad)."""
    return Rotation.from_euler("xyz", [roll, pitch, yaw]).as_matrix()


def _sdk_version() -> str:
    from xarm.version import __version__

    return str(__version__)


def controller_error_text(code: int) -> str:
    """What UFACTORY says an error code of the controller means."""
    from xarm.core.config.x_code import ControllerError

    info = ControllerError(code).info["en"]
    desc = f" ({info['desc']})" if info.get("desc") else ""
    return f"C{code}: {info['title']}{desc}"


def controller_warning_text(code: int) -> str:
    from xarm.core.config.x_code import ControllerWarn

    return f"W{code}: {ControllerWarn(code).info['en']['title']}"


class XArmCell(Cell):
    """A UFACTORY xArm 6 in servo-Cartesian mode with an F/T sensor (its own or a Net F/T)."""

    realtime = True

    def __init__(
        self,
        cfg: CellSection,
        probe: Probe,
        control_period_s: float,
        start_mm,
        arm_model: ArmModel | None = None,
    ):
        self.cfg = cfg
        self.host = cfg.xarm.host
        if not self.host:
            raise CellError(
                '[cell] backend = "xarm" needs the controller\'s address: set [cell.xarm] host, '
                "or run with --host"
            )
        self._dt = float(control_period_s)
        self._reply_timeout_s = max(REPLY_TIMEOUT_S, 10 * self._dt)
        self._base = np.asarray(cfg.arm.base_mm, dtype=np.float64)
        nominal = ArmModel(
            tool_mm=np.array([0.0, 0.0, probe.stylus_length_mm]), base=base_pose(cfg.arm.base_mm)
        )
        # what the controller does with a command, against what the calibration says it should
        self._correction = None if arm_model is None else KinematicArm(nominal, arm_model)
        self._tool = (0.0, 0.0, float(probe.stylus_length_mm), 0.0, 0.0, 0.0)
        self._opened_at = time.monotonic()
        self._stopped = False
        self._lock = threading.Lock()
        self._frames: list[tuple[float, np.ndarray, np.ndarray]] = []  # (t, pose6, joints)
        self._rotation = TOOL_DOWN.copy()
        self._rpy = rpy_of(self._rotation)
        self._last_command = np.asarray(start_mm, dtype=np.float64).copy()
        self._round_trips = array.array("d")  # each setpoint's round trip to the controller (s)
        self.api: Any = None
        self.ft: FTSource | None = None
        atexit.register(self.close)  # an exception that ends the process stops the arm too
        try:
            self._connect()
            self.ft = (
                NetFT(cfg.netft, self._opened_at)
                if cfg.ft == "netft"
                else XArmFT(self.api, self._frame_time_s, self.address)
            )
            self._enter_servo_mode()
            self._move(np.asarray(start_mm, dtype=np.float64), TOOL_DOWN, watch_force=True)
        except BaseException:
            self.close()
            raise

    @property
    def address(self) -> str:
        return f"{self.host}:{self.cfg.xarm.control_port}"

    # --- opening --------------------------------------------------------------------

    def _connect(self) -> None:
        from xarm.core.config.x_config import XCONF
        from xarm.wrapper import XArmAPI

        XCONF.SocketConf.TCP_CONTROL_PORT = self.cfg.xarm.control_port  # the SDK's own setting
        logging.getLogger("origin.print").setLevel(logging.WARNING)  # its "ready to move" lines
        banner = io.StringIO()
        # The SDK sets the process's default socket timeout to 1 s (socket.setdefaulttimeout in
        # its SocketPort, again at each reconnect): every other socket of the process sets its own.
        try:
            with contextlib.redirect_stdout(banner):  # the SDK prints its version banner
                self.api = XArmAPI(self.host, is_radian=True, report_type="real", forbid_uds=True)
        except Exception as exc:  # noqa: BLE001 - the SDK raises bare Exceptions
            raise ConnectionLost(
                f"cannot connect to the xArm controller at {self.address}: {exc}; check the "
                "address, the network (does the controller answer ping?) and that no other "
                "program holds it"
            ) from exc
        log.info("xArm %s: %s", self.address, banner.getvalue().strip())
        self.api.register_report_location_callback(
            self._on_report, report_cartesian=True, report_joints=True
        )
        deadline = time.monotonic() + self.cfg.xarm.connect_timeout_s
        while not self._frames:
            if time.monotonic() > deadline or not self.api.connected:
                raise ConnectionLost(
                    f"the xArm controller at {self.address} sends no real-time report on port "
                    f"{REPORT_PORT}"
                )
            time.sleep(0.005)

    def _on_report(self, data: dict) -> None:
        """Each report frame (the SDK's report thread): its arrival, pose and joints."""
        frame = (
            time.monotonic() - self._opened_at,
            np.asarray(data["cartesian"][:6], dtype=np.float64),
            np.asarray(data["joints"][:6], dtype=np.float64),
        )
        with self._lock:
            self._frames = [*self._frames[-1:], frame]

    def _frame_time_s(self) -> float:
        with self._lock:
            return self._frames[-1][0]

    def _enter_servo_mode(self) -> None:
        api = self.api
        code, (error, warning) = api.get_err_warn_code()
        if error:
            log.warning("xArm %s: clearing %s", self.address, controller_error_text(error))
            api.clean_error()
        if warning:
            log.warning("xArm %s: clearing %s", self.address, controller_warning_text(warning))
            api.clean_warn()
        steps = (
            ("enable the motors", lambda: api.motion_enable(enable=True)),
            ("set the TCP to the tip centre", lambda: api.set_tcp_offset(self._tool, wait=False)),
            ("select servo-Cartesian mode", lambda: api.set_mode(SERVO_CARTESIAN_MODE)),
            ("make the arm ready", lambda: api.set_state(STATE_READY)),
        )
        for what, step in steps:
            code = step()
            if code != 0:
                self._raise_controller(f"could not {what}", code)
        deadline = time.monotonic() + self.cfg.xarm.connect_timeout_s
        while True:
            code, state = api.get_state()
            if code == 0 and state in (0, 1, 2) and api.mode == SERVO_CARTESIAN_MODE:
                api.set_timeout(self._reply_timeout_s)  # streaming: a late reply is a dead link
                return
            if time.monotonic() > deadline:
                self._raise_controller(
                    f"the arm is not ready in servo-Cartesian mode (state {state}, mode "
                    f"{api.mode})",
                    code,
                )
            time.sleep(0.02)

    def _move(self, target: np.ndarray, rotation: np.ndarray, watch_force: bool) -> None:
        """A straight, quintic (jerk-free at its ends) move from the reported pose to `target`
        at the tool `rotation`, streamed at the servo period; with watch_force, a rise of
        MOVE_STOP_FORCE_N on the sensor stops it (a contact) with a CellError."""
        pose = self.read_pose()
        p0, r0 = pose[:3, 3], pose[:3, :3]
        distance = float(np.linalg.norm(target - p0))
        turn_vector = Rotation.from_matrix(r0.T @ rotation).as_rotvec()
        turn = math.degrees(float(np.linalg.norm(turn_vector)))
        speed = self.cfg.xarm.move_speed_mm_s
        duration = max(MIN_MOVE_S, 1.875 * max(distance, turn) / speed)  # quintic peak: 1.875 v̄
        f0 = self.read_wrench().force_n
        steps = max(1, math.ceil(duration / self._dt))
        start = time.monotonic()
        for k in range(1, steps + 1):
            tau = k / steps
            s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
            self._rotation = r0 @ Rotation.from_rotvec(s * turn_vector).as_matrix()
            self._rpy = rpy_of(self._rotation)
            self.command(p0 + s * (target - p0))
            if watch_force:
                rise = float(np.linalg.norm(self.read_wrench().force_n - f0))
                if rise > MOVE_STOP_FORCE_N:
                    self.stop()
                    raise StartInContact(
                        f"the probe touched something {rise:.1f} N hard on the way to "
                        f"{np.round(target, 3).tolist()} mm (at "
                        f"{np.round(self._last_command, 3).tolist()} mm): the arm was stopped"
                    )
            delay = start + k * self._dt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        self._rotation, self._rpy = rotation.copy(), rpy_of(rotation)

    # --- the Cell interface ---------------------------------------------------------

    @property
    def control_period_s(self) -> float:
        return self._dt

    @property
    def time_s(self) -> float:
        return time.monotonic() - self._opened_at

    def read_pose(self) -> np.ndarray:
        """The reported tool-centre pose at the newest F/T sample's time, in the cell frame."""
        with self._lock:
            frames = list(self._frames)
        t = self.ft.last_t_s if self.ft is not None else frames[-1][0]
        pose6 = _at_time(frames, t)
        pose = np.eye(4)
        pose[:3, :3] = rotation_of(*pose6[3:6])
        reported = pose6[:3] + self._base
        if self._correction is not None:
            e = self._correction.error
            reported = reported - e(reported - e(reported, pose[:3, :3]), pose[:3, :3])
        pose[:3, 3] = reported
        return pose

    def read_wrench(self) -> Wrench:
        assert self.ft is not None
        return self.ft.read()

    def command(self, position_mm) -> None:
        """Stream one servo-Cartesian setpoint (3,) mm (tool orientation held)."""
        if self._stopped:
            raise CellError("the xArm cell is stopped; no further setpoints are accepted")
        x = np.asarray(position_mm, dtype=np.float64)
        sent = x if self._correction is None else x + self._correction.error(x, self._rotation)
        x_c, y_c, z_c = (sent - self._base).tolist()
        t0 = time.perf_counter()
        code = self.api.set_servo_cartesian([x_c, y_c, z_c, *self._rpy], is_radian=True)
        self._round_trips.append(time.perf_counter() - t0)
        if code != 0:
            self._stop_quietly()
            self._raise_controller(f"refused the setpoint {np.round(x, 3).tolist()} mm", code)
        self._last_command = x

    def stop(self) -> None:
        """Stop the arm (state 4: the controller brakes and holds); later commands raise."""
        if self._stopped:
            return
        self._stopped = True
        self._stop_quietly()

    def orient(self, rotation: np.ndarray) -> None:
        """Turn the tool to `rotation` at its current position (F/T calibration), jerk-free."""
        rotation = np.asarray(rotation, dtype=np.float64)
        if rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9):
            raise ValueError(
                f"rotation: expected a (3, 3) rotation matrix, got shape {rotation.shape}"
            )
        self._move(self._last_command.copy(), rotation, watch_force=False)

    def read_joints(self) -> np.ndarray:
        """The joint angles (6,) rad of the newest report frame."""
        with self._lock:
            return self._frames[-1][2].copy()

    @property
    def tool_rotation(self) -> np.ndarray:
        return self._rotation.copy()

    def describe(self) -> str:
        """ "xarm" with the controller's serials, firmware and sensor; "xarm-emulated …" when the
        controller is `metrology emulate` (its control box says so), which a report marks
        SIMULATED like the simulator."""
        api = self.api
        kind = "xarm-emulated" if self.emulated else "xarm"
        if api is None:
            return kind
        firmware = ".".join(map(str, api.version_number))
        return (
            f"{kind} {self.address} (arm {api.sn or '?'}, control box {api.control_box_sn or '?'}, "
            f"firmware v{firmware}, F/T {self.cfg.ft}, SDK {_sdk_version()})"
        )

    @property
    def emulated(self) -> bool:
        return self.api is not None and self.api.control_box_sn == EMULATOR_BOX

    def ft_out_of_order(self) -> int:
        return self.ft.out_of_order if self.ft is not None else 0

    def link_figures(self) -> dict:
        """The setpoints' round trips to the controller (send to reply, through the SDK's reader
        thread): p50/p99/max ms, and how many took longer than a period."""
        ms = np.frombuffer(self._round_trips, dtype=np.float64) * 1000.0
        if not len(ms):
            return {}
        p50, p99 = np.percentile(ms, [50, 99])
        return {
            "round_trip_p50_ms": round(float(p50), 4),
            "round_trip_p99_ms": round(float(p99), 4),
            "round_trip_max_ms": round(float(ms.max()), 4),
            "round_trips_over_period": int(np.count_nonzero(ms > self._dt * 1000.0)),
        }

    def close(self) -> None:
        """Stop the arm, the F/T stream and the connection (every exit path comes here)."""
        atexit.unregister(self.close)
        self._stopped = True
        if self.api is not None:
            self._stop_quietly()
        if self.ft is not None:
            self.ft.close()
            self.ft = None
        if self.api is not None:
            api, self.api = self.api, None
            with contextlib.suppress(Exception):
                api.disconnect()

    # --- faults -----------------------------------------------------------------------

    def _stop_quietly(self) -> None:
        with contextlib.suppress(Exception):  # the connection may be what failed
            if self.api is not None and self.api.connected:
                self.api.set_state(STATE_STOPPED)

    def _raise_controller(self, what: str, code: int) -> None:
        api = self.api
        if api is None or not api.connected or code == ERR_TIMEOUT:
            why = (
                f"no reply within {self._reply_timeout_s * 1000:.0f} ms"
                if code == ERR_TIMEOUT
                else "the link is down"
            )
            raise ConnectionLost(
                f"the connection to the xArm controller at {self.address} was lost ({what}: "
                f"{why}); check the cable and the controller"
            )
        _, (error, warning) = api.get_err_warn_code()
        if error:
            raise ControllerFault(
                f"the xArm controller at {self.address} {what}: {controller_error_text(error)}"
            )
        detail = f"; {controller_warning_text(warning)}" if warning else ""
        raise CellError(f"the xArm controller at {self.address} {what} (SDK code {code}{detail})")


def _at_time(frames: list[tuple[float, np.ndarray, np.ndarray]], t: float) -> np.ndarray:
    """The pose6 at time t, linear between the two frames (held outside them)."""
    if len(frames) < 2 or t >= frames[-1][0]:
        return frames[-1][1]
    (t0, a, _), (t1, b, _) = frames[-2], frames[-1]
    if t <= t0 or t1 <= t0:
        return a
    w = (t - t0) / (t1 - t0)
    out = a + w * (b - a)
    out[3:] = a[3:] + w * ((b[3:] - a[3:] + math.pi) % (2 * math.pi) - math.pi)
    return out
