"""Hybrid force-position steps, ruckig jerk-limited smoothing, and the safety layer.

Everything the planner asks for passes through here before it reaches a cell: the workspace
box clamps every setpoint, ruckig keeps velocity, acceleration and jerk within the job's limits,
and a contact force above the limit retracts the probe along the force and raises SafetyStop.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from metrology.cell import DOWN, GRAVITY_M_S2, Cell, Wrench
from metrology.config import Job
from metrology.control.chunks import FixedRows, GrowingRows, MotionChunk
from metrology.control.servo import ServoLoop, WallClock
from metrology.errors import ArmStalled, MetrologyError, SafetyStop, StaleSensor
from metrology.geometry import norm3

if TYPE_CHECKING:
    from metrology.control.servo_process import ServoProcess

RETRACT_MM = 5.0
NUDGE_MM = 1e-7
STALL_TOLERANCE_MM = 1.0
STALL_CYCLES = 50
TARE_CYCLES = 200  # free-space samples a tare averages
# The spike filter's physics: between two F/T samples the contact force on a compliant tip moves
# by at most stiffness × relative speed × time (twice, for margin), plus a friction flip, which
# turns the tangential force μ|F| around in one cycle (2μ|F|, μ up to 0.5), plus the noise margin.
SPIKE_FRICTION_JUMP = 1.0  # 2 μ_max: a friction flip moves the force by up to this times |F|
SPIKE_RATE_MARGIN = 2.0  # times stiffness × the velocity limit
SPIKE_STEP_CYCLES = 5  # rejected samples in a row that agree are a new level, not a spike


class Aim(NamedTuple):
    """A motion's target for the smoother (`Smoother.set_target`'s arguments): data, so that a
    servo loop in another process can be handed it."""

    position_mm: np.ndarray
    velocity_mm_s: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0)
    minimum_duration_s: float | None = None
    max_velocity: float | None = None


@dataclass(frozen=True)
class ForceAbove:
    """A motion's `until`: the contact force's magnitude above `threshold_n` (N), or `abort` set
    (the I++ DME server's AbortE). Data, for a servo loop in another process: the abort stays
    with the planner, which stops the motion through the servo process's stop flag."""

    threshold_n: float
    abort: threading.Event | None = field(default=None, compare=False)

    def __call__(self, force) -> bool:
        if self.abort is not None and self.abort.is_set():
            return True
        return norm3(force) > self.threshold_n

    def __reduce__(self):
        return (ForceAbove, (self.threshold_n,))


def hybrid_step_mm(d: np.ndarray, step_dt: float) -> np.ndarray:
    """The paper's setpoint increment Δx = d·Δt with positions in metres, returned in mm."""
    return 1000.0 * step_dt * np.asarray(d, dtype=np.float64)


@dataclass(frozen=True)
class WrenchCompensator:
    """Turns a raw sensor-frame wrench into the contact force on the tip in the world frame.

    Subtracts the sensor bias and the tool's weight (mass and centre of mass in the sensor
    frame). `from_tare` folds both into one bias measured in free space at a fixed orientation.
    """

    force_bias_n: np.ndarray
    torque_bias_nmm: np.ndarray
    mass_kg: float = 0.0
    com_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def from_tare(
        cls,
        wrenches: list[Wrench],
        mass_kg: float = 0.0,
        com_mm=(0.0, 0.0, 0.0),
        tool_rotation: np.ndarray | None = None,
    ) -> WrenchCompensator:
        """Bias from samples in free space. With a tool mass, its weight at the tare orientation
        (`tool_rotation`) is taken out of the bias and modelled instead, so the compensation holds
        when the tool turns; without, the tare holds at the tare orientation only."""
        fresh = [w for w in wrenches if w.fresh] or wrenches
        force, torque = (
            np.mean([w.force_n for w in fresh], axis=0),
            np.mean([w.torque_nmm for w in fresh], axis=0),
        )
        if mass_kg:
            com = np.asarray(com_mm, dtype=np.float64)
            weight = np.asarray(tool_rotation).T @ (mass_kg * GRAVITY_M_S2 * DOWN)
            force, torque = force - weight, torque - np.cross(com, weight)
        return cls(force, torque, mass_kg, np.asarray(com_mm, dtype=np.float64))

    def contact_wrench(
        self, wrench: Wrench, tool_rotation: np.ndarray, stylus_mm
    ) -> tuple[np.ndarray, np.ndarray]:
        """The contact force on the tip (3,) N and its torque (3,) N·mm about the tip centre
        (`stylus_mm` from the sensor origin, sensor frame), world frame: the sample's less the
        bias and the tool's weight (at its centre of mass). On Python floats: it runs every
        control cycle, where numpy's cost per operation on 3-vectors is most of it."""
        fx, fy, fz = (wrench.force_n - self.force_bias_n).tolist()
        tx, ty, tz = (wrench.torque_nmm - self.torque_bias_nmm).tolist()
        if self.mass_kg:
            wx, wy, wz = (tool_rotation.T @ (self.mass_kg * GRAVITY_M_S2 * DOWN)).tolist()
            cx, cy, cz = self.com_mm.tolist()
            fx, fy, fz = fx - wx, fy - wy, fz - wz
            tx, ty, tz = (
                tx - (cy * wz - cz * wy),
                ty - (cz * wx - cx * wz),
                tz - (cx * wy - cy * wx),
            )
        sx, sy, sz = stylus_mm
        tx, ty, tz = tx - (sy * fz - sz * fy), ty - (sz * fx - sx * fz), tz - (sx * fy - sy * fx)
        (a, b, c), (d, e, f), (g, h, i) = tool_rotation.tolist()
        return (
            np.array(
                [a * fx + b * fy + c * fz, d * fx + e * fy + f * fz, g * fx + h * fy + i * fz]
            ),
            np.array(
                [a * tx + b * ty + c * tz, d * tx + e * ty + f * tz, g * tx + h * ty + i * tz]
            ),
        )


class SpikeFilter:
    """Rejects F/T samples no contact can produce: a force jump, from the last plausible sample,
    beyond what the probe's stiffness, the arm's velocity limit and friction allow in the time
    between them. A rejected sample is replaced by the last plausible one for control and never
    becomes a contact. SPIKE_STEP_CYCLES rejected samples in a row are a real change of level
    (the filter follows it); a force above the force limit stops the arm whatever this says."""

    def __init__(
        self, stiffness_n_mm: float, max_velocity_mm_s: float, period_s: float, margin_n: float
    ):
        self.rate_n = SPIKE_RATE_MARGIN * stiffness_n_mm * max_velocity_mm_s * period_s
        self.margin_n = margin_n
        self.last: np.ndarray | None = None
        self._last = (0.0, 0.0, 0.0)  # the same as Python floats: this runs every control cycle
        self._last_norm = 0.0
        self.cycles = 0  # since the last plausible sample
        self.run = 0  # rejected samples in a row
        self.samples = 0
        self.rejected = 0

    def bound_n(self) -> float:
        """The largest jump from the last plausible sample a contact could make now (N)."""
        return SPIKE_FRICTION_JUMP * self._last_norm + self.rate_n * self.cycles + self.margin_n

    def at_rest(self, samples: list[Wrench]) -> list[Wrench]:
        """Samples taken at rest in free space (a tare's) less those a spike moved from their
        median by more than the margin; they are counted with the rest."""
        forces = np.array([w.force_n for w in samples])
        far = np.linalg.norm(forces - np.median(forces, axis=0), axis=1) > self.margin_n
        self.samples += len(samples)
        self.rejected += int(far.sum())
        return [w for w, bad in zip(samples, far, strict=True) if not bad] or samples

    def __call__(self, force: np.ndarray) -> tuple[np.ndarray, bool]:
        """The force to use for this cycle's sample, and whether the sample was plausible."""
        self.samples += 1
        fx, fy, fz = force.tolist()
        if self.last is not None:
            self.cycles += 1
            lx, ly, lz = self._last
            jump = math.sqrt((fx - lx) ** 2 + (fy - ly) ** 2 + (fz - lz) ** 2)
            if jump > self.bound_n() and self.run < SPIKE_STEP_CYCLES:
                self.run += 1
                self.rejected += 1
                return self.last, False
        self.last, self._last, self.cycles, self.run = force, (fx, fy, fz), 0, 0
        self._last_norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        return force, True


class Smoother:
    """Online 3-DoF Cartesian ruckig: targets change every planning step without stopping."""

    def __init__(
        self,
        control_period_s: float,
        max_velocity: float,
        max_acceleration: float,
        max_jerk: float,
        position_mm: np.ndarray,
    ):
        from ruckig import (
            ControlInterface,
            InputParameter,
            OutputParameter,
            Result,
            Ruckig,
            RuckigError,
        )

        self._interface = ControlInterface

        self._ok = (Result.Working, Result.Finished)
        # ruckig raises ValueError ("-101 is not a valid Result") for a code its enum lacks
        self._error = (RuckigError, ValueError)
        self.otg = Ruckig(3, control_period_s)
        self.inp = InputParameter(3)
        self.out = OutputParameter(3)
        self.inp.max_velocity = [max_velocity] * 3
        self.inp.max_acceleration = [max_acceleration] * 3
        self.inp.max_jerk = [max_jerk] * 3
        self.inp.current_position = list(map(float, position_mm))
        self.inp.current_velocity = [0.0] * 3
        self.inp.current_acceleration = [0.0] * 3
        self.inp.target_position = list(map(float, position_mm))
        self.inp.target_velocity = [0.0] * 3
        self.max_velocity = max_velocity

    def set_target(
        self,
        position_mm,
        velocity_mm_s=(0.0, 0.0, 0.0),
        minimum_duration_s: float | None = None,
        max_velocity: float | None = None,
    ):
        """A new target position (3,) mm and the velocity (3,) mm/s to arrive with."""
        limit = self.max_velocity if max_velocity is None else min(max_velocity, self.max_velocity)
        self.inp.control_interface = self._interface.Position
        self.inp.max_velocity = [limit] * 3
        v = np.clip(np.asarray(velocity_mm_s, dtype=np.float64), -limit, limit)
        self.inp.target_position = list(map(float, position_mm))
        self.inp.target_velocity = list(map(float, v))
        self.inp.minimum_duration = minimum_duration_s

    def next(self) -> np.ndarray:
        """Advance one control period; returns the new smoothed position (3,) mm."""
        try:
            res = self.otg.update(self.inp, self.out)
        except self._error:
            res = None
        if res in self._ok:
            self.out.pass_to_input(self.inp)
            return np.array(self.out.new_position)
        if self.inp.minimum_duration is not None:
            # ruckig's step 1 can fail on tiny moves with a minimum duration (hypothesis found
            # one); the time-optimal trajectory to the same target still respects every limit.
            self.inp.minimum_duration = None
            try:
                res = self.otg.update(self.inp, self.out)
            except self._error:
                res = None
        if res not in self._ok:
            # ruckig 0.19 also fails on a few exact states near a target (measured: a 22 µm move
            # while braking); a target 0.1 nm away plans fine. Nothing physical notices 0.1 nm.
            self.inp.target_position = [t + NUDGE_MM for t in self.inp.target_position]
            try:
                res = self.otg.update(self.inp, self.out)
            except self._error as exc:
                raise MetrologyError(f"ruckig could not plan the motion: {exc}") from None
        if res not in self._ok:
            raise MetrologyError(
                f"ruckig could not plan the motion ({res}); check the [motion] limits"
            )
        self.out.pass_to_input(self.inp)
        return np.array(self.out.new_position)

    @property
    def position(self) -> np.ndarray:
        return np.array(self.inp.current_position)

    @property
    def velocity(self) -> np.ndarray:
        return np.array(self.inp.current_velocity)

    @property
    def acceleration(self) -> np.ndarray:
        return np.array(self.inp.current_acceleration)

    def at_rest_on_target(self, tol_mm: float = 1e-9) -> bool:
        """Arrived and stopped (ruckig lands within a few ulp of the target, not on it)."""
        inp = self.inp
        return all(
            abs(c - t) <= tol_mm
            for c, t in zip(inp.current_position, inp.target_position, strict=True)
        ) and all(abs(v) <= 1e-9 for v in inp.current_velocity)

    def brake_along_path(self) -> None:
        """Come to rest along the current motion, jerk- and acceleration-limited (ruckig's
        velocity interface to zero velocity): it stops past the target by its stopping distance
        instead of turning back to it, so a sliding contact's friction never reverses."""
        self.inp.control_interface = self._interface.Velocity
        self.inp.target_velocity = [0.0] * 3
        self.inp.target_acceleration = [0.0] * 3
        self.inp.minimum_duration = None

    def hold(self, position_mm) -> None:
        """Continue from `position_mm` at rest (after the safety layer overrode the trajectory)."""
        self.inp.current_position = list(map(float, position_mm))
        self.inp.current_velocity = [0.0] * 3
        self.inp.current_acceleration = [0.0] * 3


class MotionController:
    """Runs motion on a cell through ruckig and the safety layer, one control cycle at a time."""

    def __init__(
        self,
        cell: Cell,
        motion,
        workspace_min_mm,
        workspace_max_mm,
        compensator: WrenchCompensator,
        start_mm=None,
        spike_filter: SpikeFilter | None = None,
        stylus_mm=(0.0, 0.0, 0.0),
    ):
        self.cell = cell
        self.spikes = spike_filter
        self.stylus_mm = tuple(map(float, stylus_mm))  # sensor origin -> tip centre, sensor frame
        self.cfg = motion
        self.lo = np.asarray(workspace_min_mm, dtype=np.float64)
        self.hi = np.asarray(workspace_max_mm, dtype=np.float64)
        self.compensator = compensator
        start = (
            cell.read_pose()[:3, 3] if start_mm is None else np.asarray(start_mm, dtype=np.float64)
        )
        self.setpoint = np.clip(start, self.lo, self.hi)
        self.smoother = Smoother(
            cell.control_period_s,
            motion.max_velocity_mm_s,
            motion.max_acceleration_mm_s2,
            motion.max_jerk_mm_s3,
            self.setpoint,
        )
        self.target = self.setpoint.copy()
        self.reported_mm = cell.read_pose()[:3, 3]  # where the arm said it was, last cycle
        self._last_sample = cell.read_wrench()  # the newest F/T sample taken as fresh
        self._fresh_at_s = cell.time_s  # the arm time it came at
        self.out_of_order = 0  # samples older than the one before: dropped, counted
        self._stall_count = 0
        self.interrupted: MotionChunk | None = None  # the cycles of a motion a fault stopped
        # the control loop of a real-time run: a thread here, or a servo process of its own
        self.servo: ServoLoop | ServoProcess | None = None
        self.pace: Callable[[], None] | None = None  # sleeps to the next period, in real time
        self.wall_clock = WallClock.of(cell)  # a real cell's cycles outside the servo loop
        # told every motion's cycles (a fault's too), in the planner's thread: a session's trace
        self.on_chunk: Callable[[MotionChunk], None] | None = None

    def start_realtime(self, max_late_cycles: int, priority: int) -> None:
        """From now on a control thread runs the cycles at the cell's period in wall time (the
        planner's calls hand it motions and wait for them), under SCHED_FIFO at `priority` where
        the OS allows it (0: the normal scheduler)."""
        if self.servo is None:
            self.wall_clock = None  # the loop keeps the period from now on
            self.servo = ServoLoop(self, max_late_cycles, priority)

    def rearm_stale_watchdog(self) -> None:
        """Count the F/T sensor's silence from now: the control thread's first cycle (the pause
        before it, the planner opening the loop and its collection, is not the sensor's)."""
        self._fresh_at_s = self.cell.time_s

    def close(self) -> None:
        """Stop the control thread, if one runs (the arm holds where it is)."""
        if self.servo is not None:
            self.servo.close()  # its figures stay for servo_stats
            self.wall_clock = WallClock.of(self.cell)

    def servo_stats(self) -> dict[str, Any]:
        """The servo figures results.json keeps: real time or the arm clock, and for real time
        the period, its jitter, late cycles and the time the arm waited for the planner."""
        if self.servo is None:
            return {"realtime": False, "period_ms": round(self.cell.control_period_s * 1000, 6)}
        return self.servo.summary()

    def reported_now(self) -> np.ndarray:
        """Where the arm says the tip centre is now (mm): while a real-time motion runs, at the
        control loop's last cycle; else at the last cycle run."""
        if self.servo is not None:
            return self.servo.reported_now()
        return np.array(self.reported_mm, dtype=np.float64)

    @property
    def planning_period_s(self) -> float:
        return 1.0 / self.cfg.planning_rate_hz

    def clamp(self, position_mm) -> np.ndarray:
        """The point inside the workspace box nearest to position_mm (np.clip costs 5 µs here)."""
        return np.minimum(np.maximum(np.asarray(position_mm, dtype=np.float64), self.lo), self.hi)

    def hybrid_step(self, d, step_dt: float) -> MotionChunk:
        """One planning step: move the target by d·Δt (mm) and track it for one planning period."""
        new_target = self.clamp(self.target + hybrid_step_mm(d, step_dt))
        velocity = (new_target - self.target) / self.planning_period_s
        velocity[(new_target <= self.lo) | (new_target >= self.hi)] = (
            0.0  # never aim out of the box
        )
        self.target = new_target
        period = self.planning_period_s
        return self._track(Aim(new_target, velocity, period), period)

    def move_to(
        self,
        target_mm,
        until: Callable[[np.ndarray], bool] | None = None,
        timeout_s: float = 30.0,
        speed_mm_s: float | None = None,
    ) -> MotionChunk:
        """Move to a point and stop there, or stop early when `until(force_n)` becomes true.

        A move with `until` (one that may end on contact) runs at the approach speed unless
        `speed_mm_s` says otherwise, so braking after first contact does not overload the probe.
        """
        target = self.target = self.clamp(target_mm)
        if speed_mm_s is None and until is not None:
            speed_mm_s = self.cfg.approach_speed_mm_s
        aim = Aim(target, max_velocity=speed_mm_s)
        return self._track(aim, timeout_s, until=until, stop_when_reached=True)

    def _track(
        self,
        aim: Aim | None,
        duration_s: float,
        until: Callable[[np.ndarray], bool] | None = None,
        stop_when_reached: bool = False,
    ) -> MotionChunk:
        """Aim the smoother and track for duration_s: here, cycle by cycle on the arm clock, or
        by the control thread in real time (which aims in its own cycle); `on_chunk` is told the
        cycles, those a fault stopped too."""
        try:
            chunk = self._cycles(aim, duration_s, until, stop_when_reached)
        except MetrologyError:
            if self.on_chunk is not None and self.interrupted is not None:
                self.on_chunk(self.interrupted)
            raise
        if self.on_chunk is not None:
            self.on_chunk(chunk)
        return chunk

    def _cycles(
        self,
        aim: Aim | None,
        duration_s: float,
        until: Callable[[np.ndarray], bool] | None,
        stop_when_reached: bool,
    ) -> MotionChunk:
        n = max(1, int(round(duration_s / self.cell.control_period_s)))
        if self.servo is not None:
            return self.servo.run(aim, n, until, stop_when_reached)
        self.interrupted = None
        if aim is not None:
            self.smoother.set_target(*aim)
        rows = FixedRows(n)
        try:
            for _ in range(n):
                force = self.cycle(rows)
                if until is not None and until(force):
                    self.brake()
                    break
                if stop_when_reached and self.smoother.at_rest_on_target():
                    break
        except MetrologyError:
            self.interrupted = rows.chunk()  # the cycles before a fault or a stop, for the trace
            raise
        return rows.chunk()

    def brake(self) -> None:
        """Stop here: brake from the current state (ruckig overshoots, as an arm would)."""
        self.target = self.setpoint.copy()
        self.smoother.set_target(self.target)

    def run_cycles(
        self,
        duration_s: float,
        until: Callable[[np.ndarray], bool] | None = None,
        stop_when_reached: bool = False,
    ) -> MotionChunk:
        """Track the current target for duration_s (s), stopping early when until(force_n), or
        (stop_when_reached) on arrival."""
        return self._track(None, duration_s, until, stop_when_reached)

    def cycle(self, rows: FixedRows | GrowingRows) -> np.ndarray:
        """One control cycle: the next smoothed setpoint to the cell, its wrench and pose read
        back, compensated, filtered, recorded in rows and checked (tracking, force limit)."""
        setpoint = self.clamp(self.smoother.next())
        if self.wall_clock is not None:
            self.wall_clock.wait()
        self.cell.command(setpoint)
        self.setpoint = setpoint
        wrench = self._sample()
        pose = self.cell.read_pose()
        self.reported_mm = pose[:3, 3]
        # the torque about the tip centre locates the contact on the tip (geometry.intrinsic)
        raw, torque = self.compensator.contact_wrench(wrench, pose[:3, :3], self.stylus_mm)
        force, plausible = (raw, True) if self.spikes is None else self.spikes(raw)
        rows.add(self.cell.time_s, setpoint, pose[:3, 3], force, torque, wrench.fresh and plausible)
        self._check_tracking(setpoint, pose[:3, 3])
        magnitude = norm3(raw)
        if magnitude > self.cfg.force_limit_n:  # safety trusts no filter
            self._safety_stop(raw, magnitude)
        return force

    def _sample(self) -> Wrench:
        """This cycle's F/T sample: a sample older than the last fresh one is dropped (the last
        one stands in, not fresh) and counted; no fresh sample for ft_stale_s stops the arm."""
        wrench, now = self.cell.read_wrench(), self.cell.time_s
        if wrench.fresh and wrench.t_s < self._last_sample.t_s:
            self.out_of_order += 1
            wrench = self._last_sample._replace(fresh=False)
        elif wrench.fresh:
            self._last_sample, self._fresh_at_s = wrench, now
        if now - self._fresh_at_s > self.cfg.ft_stale_s:
            self.cell.stop()
            raise StaleSensor(
                f"no fresh F/T sample for {(now - self._fresh_at_s) * 1000:.0f} ms (the last at "
                f"t = {self._fresh_at_s:.3f} s; [motion] ft_stale_s = {self.cfg.ft_stale_s:g} s): "
                "the arm was stopped where it was, since it cannot feel a contact without the "
                "sensor; check the sensor's cable, power and network"
            )
        return wrench

    def _check_tracking(self, setpoint, reported) -> None:
        if norm3(setpoint - reported) > STALL_TOLERANCE_MM:
            self._stall_count += 1
            if self._stall_count >= STALL_CYCLES:
                raise ArmStalled(
                    f"arm stopped following: setpoint {setpoint.round(3).tolist()} mm, reported "
                    f"{np.round(reported, 3).tolist()} mm at t = {self.cell.time_s:.3f} s"
                )
        else:
            self._stall_count = 0

    def _safety_stop(self, force, magnitude) -> None:
        """Retract along the force (away from the part), then raise SafetyStop."""
        at = self.setpoint.copy()
        away = self.clamp(at + RETRACT_MM * force / magnitude)
        self.smoother.hold(at)
        self.smoother.set_target(away)
        self.target = away
        for _ in range(int(5.0 / self.cell.control_period_s)):
            setpoint = self.clamp(self.smoother.next())
            if self.pace is not None:
                self.pace()
            elif self.wall_clock is not None:
                self.wall_clock.wait()
            self.cell.command(setpoint)
            self.setpoint = setpoint
            if self.smoother.at_rest_on_target():
                break
        limit = self.cfg.force_limit_n
        digits = next(
            (d for d in range(2, 7) if round(magnitude, d) > limit), 6
        )  # show it is above
        raise SafetyStop(
            f"contact force {magnitude:.{digits}f} N exceeded the limit {limit:g} N at "
            f"{np.round(at, 3).tolist()} mm; retracted {RETRACT_MM:g} mm along the force"
        )


def open_motion(
    job: Job,
    cell: Cell,
    start_mm: np.ndarray,
    compensator: WrenchCompensator | None = None,
    tare: bool = True,
    tool_gravity: bool = False,
) -> MotionController:
    """The job's MotionController on an opened cell whose probe is still at `start_mm`.

    The contact force is compensated with `compensator` (an F/T calibration) when given, else
    with a tare of TARE_CYCLES samples in free space (`tare`; with `tool_gravity`, the probe
    file's mass and centre of mass model the tool's weight, for routines that turn the tool),
    else not at all (for F/T calibration itself). On the arm clock: a run with `[cell] realtime`
    starts its control thread (`start_realtime`) and closes it.
    """
    probe = job.probe_spec
    spikes = SpikeFilter(
        probe.stiffness_n_mm,
        job.motion.max_velocity_mm_s,
        cell.control_period_s,
        job.motion.spike_margin_n,
    )
    if compensator is None:
        if tare:
            samples, wall = [], WallClock.of(cell)
            for _ in range(TARE_CYCLES):
                if wall is not None:
                    wall.wait()
                cell.command(start_mm)
                samples.append(cell.read_wrench())
            samples = spikes.at_rest(samples)
            if tool_gravity:
                compensator = WrenchCompensator.from_tare(
                    samples, probe.mass_kg, probe.com_mm, cell.tool_rotation
                )
            else:
                compensator = WrenchCompensator.from_tare(samples)
        else:
            compensator = WrenchCompensator(np.zeros(3), np.zeros(3))
    part = job.part
    return MotionController(
        cell,
        job.motion,
        part.workspace_min_mm,
        part.workspace_max_mm,
        compensator,
        start_mm=start_mm,
        spike_filter=spikes,
        stylus_mm=(0.0, 0.0, probe.stylus_length_mm),
    )
