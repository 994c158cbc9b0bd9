"""The cell as the I++ DME server drives it: the job's cell (the simulator, or a real arm) through
the same motion and safety layers as `metrology run`, the probe at its qualified radius, and the
moves and touches a CMM program asks for.

Coordinates are the cell's (the I++ DME machine coordinate system), in mm; a position is the
probe tip's centre. A touch (`touch`) is a touch step's: from the standoff along −IJK until the
trigger force, pressed to the probing force and held, the dwell's mean tip centre the contact
and the force's direction (or, with `[exploration] contact_normal = "located"`, the contact
located on the tip) the measured normal; the surface point is the centre less the radius along
that normal.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from metrology.calibration import calibration_in_use
from metrology.cell import Cell
from metrology.config import Job
from metrology.control import (
    Explorer,
    ForceAbove,
    MotionController,
    local_direction,
    open_controlled_cell,
    sense_contacts,
)
from metrology.errors import (
    CellError,
    DeadlineMissed,
    MetrologyError,
    SafetyStop,
    StaleSensor,
)
from metrology.geometry import locate_on_sphere
from metrology.gpis import ERGPIS
from metrology.measure import reference_mesh
from metrology.run.reconstruction import measured_surface
from metrology.serve.protocol import DmeError

SENSING_MIN_SAMPLES = 5  # a located contact needs this many fresh samples in contact
DWELL_S = 0.3  # a touch's hold at the probing force, as a touch step's default (s)
SCAN_LOST_STEPS = 20  # planning steps in a row out of contact end a scan: the contact is lost
SCAN_PLANE_GAIN = 0.5  # per mm off the scan's plane, the heading's pull back onto it
SCAN_PATH_FACTOR = 3.0  # a scan stops after this many times its nominal path
SCAN_SETTLED = 0.5  # a scan's point is taken only with the force within this share of the target


class Aborted(Exception):
    """AbortE() arrived while a motion ran: it stopped where it was. A scan's points measured
    before it come with it (the client is told 0006; the session's record keeps them)."""

    def __init__(self, points: list[Touch] | None = None):
        super().__init__("aborted")
        self.points = list(points or [])


@dataclass(frozen=True)
class Touch:
    """One measured point: the surface point and its normal (unit, out of the material), the
    tip centre at contact (mm) and the radius it was compensated by."""

    point: np.ndarray
    normal: np.ndarray
    centre: np.ndarray
    radius_mm: float


class Machine:
    """The job's cell opened for a session: `goto`, `touch`, `home`, `position`, `close`."""

    def __init__(self, job: Job, log: logging.Logger):
        self.job = job
        self.log = log
        self.calibration = calibration_in_use(job, log)
        self.radius_mm = self.calibration.tip_radius_mm
        self.home_mm = np.asarray(job.part.start_mm, dtype=np.float64)
        self.lo = np.asarray(job.part.workspace_min_mm, dtype=np.float64)
        self.hi = np.asarray(job.part.workspace_max_mm, dtype=np.float64)
        self.abort = threading.Event()  # set by AbortE(): the running motion stops
        threshold = job.exploration.contact_threshold_n
        self._in_contact = ForceAbove(threshold)
        self._stopping = ForceAbove(threshold, abort=self.abort)  # a probing motion's `until`
        self.homed = False
        self.touches = 0
        rng = np.random.default_rng(job.seed)
        # in real time the cycles run in a servo process at the period, as a run's
        self.mc: MotionController = open_controlled_cell(
            job,
            self.home_mm,
            rng,
            reference_mesh(job.part),
            self.calibration.arm_model,
            self.calibration.compensator,
        )
        self.cell: Cell = self.mc.cell
        self.description = self.cell.describe()

    def close(self) -> None:
        """Stop the arm where it is and close the cell (every session's end, however it ends)."""
        try:
            self.mc.brake()
            self.mc.close()
        finally:
            self.cell.close()

    @property
    def position(self) -> np.ndarray:
        """Where the arm says the tip centre is (mm)."""
        return self.mc.reported_now()

    def _checked(self, point, cause: str) -> np.ndarray:
        p = np.asarray(point, dtype=np.float64)
        if not np.isfinite(p).all():
            raise DmeError("0509", cause, "coordinates must be finite numbers")
        if (p < self.lo).any() or (p > self.hi).any():
            raise DmeError(
                "1008",
                cause,
                f"{np.round(p, 3).tolist()} mm is outside the workspace box "
                f"{self.lo.tolist()} - {self.hi.tolist()} mm",
            )
        return p

    def goto(self, point, cause: str = "GoTo", speed_mm_s: float | None = None) -> None:
        """A move of the tip centre to a point, in a straight line; 1008 outside the workspace,
        1001 where the probe touches something on the way (it stops there)."""
        p = self._checked(point, cause)
        with self._faults(cause):
            chunk = self.mc.move_to(p, until=self._stopping, speed_mm_s=speed_mm_s)
        if self.abort.is_set():
            raise Aborted()
        if self._in_contact(chunk.last_force_n):
            at = np.round(self.position, 3).tolist()
            raise DmeError("1001", cause, f"the probe touched something at {at} mm on the way")

    def home(self) -> None:
        """Up to the workspace's top, then to the job's start (the cell's home)."""
        up = self.position.copy()
        up[2] = min(max(up[2], self.home_mm[2]), self.hi[2])
        self.goto(up, "Home")
        self.goto(self.home_mm, "Home")
        self.homed = True

    def touch(
        self,
        nominal,
        direction,
        approach_mm: float,
        search_mm: float,
        retract_mm: float,
        dwell_s: float = DWELL_S,
        cause: str = "PtMeas",
    ) -> Touch:
        """A touch at a nominal surface point along −direction (the nominal surface normal, out of
        the material): from approach_mm off it, searching up to search_mm past it; back off
        retract_mm along the measured normal after. 1006 where nothing is touched, 1010 for a
        direction without a norm, 2001 past the force limit."""
        n = np.asarray(direction, dtype=np.float64)
        if not np.isfinite(n).all() or np.linalg.norm(n) < 1e-9:
            raise DmeError("1010", cause, "IJK has no direction")
        n = n / np.linalg.norm(n)
        p = np.asarray(nominal, dtype=np.float64)
        r = self.radius_mm
        standoff = self._checked(p + (r + approach_mm) * n, cause)
        end = self.mc.clamp(p + (r - search_mm) * n)
        threshold = self.job.exploration.contact_threshold_n
        target = self.job.exploration.f_target_n
        stiffness = self.job.probe_spec.stiffness_n_mm
        with self._faults(cause):
            self.goto(standoff, cause)
            chunk = self.mc.move_to(end, until=self._stopping)
            if self.abort.is_set():
                raise Aborted()
            if not self._in_contact(chunk.last_force_n):
                self.mc.move_to(standoff)
                raise DmeError(
                    "1006",
                    cause,
                    f"no contact within {search_mm:g} mm past {np.round(p, 3).tolist()} mm "
                    f"along {np.round(-n, 4).tolist()}",
                )
            press = (target - float(np.linalg.norm(chunk.last_force_n))) / stiffness
            self.mc.move_to(self.mc.setpoint - press * n)
            hold = self.mc.run_cycles(dwell_s)
            held = hold.fresh & (np.linalg.norm(hold.force_n, axis=1) > threshold)
            if not held.any() or (hold.fresh & ~held).any():
                self.mc.move_to(standoff)
                raise DmeError("1006", cause, "the contact was lost while dwelling")
            f = hold.force_n[held]
            centre = (hold.reported_mm[held] + f / stiffness).mean(axis=0)
            normal = f.mean(axis=0) / np.linalg.norm(f.mean(axis=0))
            if self.job.exploration.contact_normal == "located":
                tip = locate_on_sphere(f.mean(axis=0), hold.torque_nmm[held].mean(axis=0), r)
                if held.sum() >= SENSING_MIN_SAMPLES and tip.miss_mm[0] == 0.0:
                    normal = tip.normal[0]
            self.mc.move_to(centre + retract_mm * normal)
        self.touches += 1
        return Touch(centre - r * normal, normal, centre, r)

    def scan(
        self,
        start,
        direction,
        heading,
        step_mm: float,
        approach_mm: float,
        search_mm: float,
        retract_mm: float,
        length_mm: float,
        cause: str,
    ) -> tuple[list[Touch], str | None]:
        """A scan by sliding contact: a touch at the start point along −direction (no dwell), then
        eq. 10's hybrid force-position steps (the force term holding `[exploration] f_target_n`,
        the tangential one along `heading(centre)`, the direction to slide the tip centre in, None
        at the scan's end), a point every step_mm of path (the tip centre less the radius along
        the force's direction), then back off retract_mm. The points, and why the scan stopped
        early (contact lost, longer than SCAN_PATH_FACTOR × length_mm) or None."""
        n = np.asarray(direction, dtype=np.float64)
        if not np.isfinite(n).all() or np.linalg.norm(n) < 1e-9:
            raise DmeError("1010", cause, "the surface normal has no direction")
        n = n / np.linalg.norm(n)
        p, r = np.asarray(start, dtype=np.float64), self.radius_mm
        cfg, stiffness = self.job.exploration, self.job.probe_spec.stiffness_n_mm
        standoff = self._checked(p + (r + approach_mm) * n, cause)
        points: list[Touch] = []
        why = None
        with self._faults(cause):
            self.goto(standoff, cause)
            chunk = self.mc.move_to(self.mc.clamp(p + (r - search_mm) * n), until=self._stopping)
            if self.abort.is_set():
                raise Aborted()
            if not self._in_contact(chunk.last_force_n):
                self.mc.move_to(standoff)
                raise DmeError(
                    "1006", cause, f"no contact at the scan's start {p.round(3).tolist()}"
                )
            force, normal, out, steps = chunk.last_force_n, n, 0, 0
            stride = 1000.0 * cfg.step_dt * max(cfg.alpha, 1e-9)  # mm along a planning step
            most = int(SCAN_PATH_FACTOR * length_mm / stride) + SCAN_LOST_STEPS
            while True:
                centre = self.mc.reported_mm + force / stiffness
                toward = heading(centre)
                if toward is None:
                    break
                if steps >= most:
                    why = f"the scan took {steps} steps, {SCAN_PATH_FACTOR:g} times its path's"
                    break
                # out of contact, eq. 10's force term presses back along the last normal (the
                # force on the tip points out of the material)
                f = force if self._in_contact(force) else 1e-9 * normal
                d = local_direction(f, toward, cfg.alpha, cfg.gamma, cfg.f_target_n, toward)
                n_f = f / np.linalg.norm(f)
                slide = toward - float(toward @ n_f) * n_f  # the way the tip slides on the part
                slide /= max(float(np.linalg.norm(slide)), 1e-12)
                chunk = self.mc.hybrid_step(d, cfg.step_dt)
                steps += 1
                if self.abort.is_set():
                    raise Aborted(points)
                touching = chunk.fresh & (
                    np.linalg.norm(chunk.force_n, axis=1) > cfg.contact_threshold_n
                )
                out = 0 if touching.any() else out + 1
                if out >= SCAN_LOST_STEPS:
                    why = f"the contact was lost after {len(points)} points"
                    break
                rows = np.flatnonzero(touching)
                # the surface's normal: the contact located on the tip from the wrench averaged
                # round the sample (seed 004: the friction in it solved for); where it is not
                # located, the force less its component along the slide (Coulomb friction
                # opposes the tip's velocity)
                sensed = sense_contacts(chunk, rows, cfg.contact_threshold_n, r, stiffness)
                for j, k in enumerate(rows):
                    fk = chunk.force_n[k]
                    if (
                        abs(float(np.linalg.norm(fk)) - cfg.f_target_n)
                        > SCAN_SETTLED * cfg.f_target_n
                    ):
                        continue  # the force not yet at the target: the contact still settling
                    c = chunk.reported_mm[k] + fk / stiffness
                    if sensed.located[j]:
                        normal = sensed.normal[j]
                    else:
                        pushed = fk - float(fk @ slide) * slide
                        normal = pushed / np.linalg.norm(pushed)
                    on = c - r * normal  # a point every step_mm on the surface
                    if not points or np.linalg.norm(on - points[-1].point) >= step_mm:
                        points.append(Touch(on, normal, c, r))
                force = chunk.last_force_n
            self.mc.move_to(self.mc.clamp(self.position + retract_mm * normal))
        self.touches += len(points)
        return points, why

    def explore(self, updates: int, cause: str) -> list[Touch]:
        """The cell's own scan of the unknown: `metrology run`'s ER-GPIS exploration of the job's
        workspace box from where the probe stands (the first contact as a run's: sideways in a
        cavity, down onto an exterior part), `updates` updates, then the measured surface as a
        run extracts it (S_recon compensated by the tip radius, points inside the tip's ball at a
        contact and outliers dropped). AbortE is seen between updates."""
        rng = np.random.default_rng([self.job.seed, self.touches])
        model = ERGPIS(self.job.gpis, rng)
        explorer = Explorer(self.job, self.mc, model, rng)
        with self._faults(cause):
            explorer.approach()
            for _ in range(updates):
                if self.abort.is_set():
                    raise Aborted()
                explorer.iteration()
            surface = measured_surface(model, self.job, self.radius_mm)
        self.touches += len(model.contacts)
        self.log.info(
            "%s: %d updates, %d contacts, %d surface points",
            cause,
            updates,
            len(model.contacts),
            len(surface.points),
        )
        outward = -surface.normals  # the package's normals point toward the material
        return [
            Touch(p, n, c, self.radius_mm)
            for p, n, c in zip(surface.points, outward, surface.centres, strict=True)
        ]

    @contextlib.contextmanager
    def _faults(self, cause: str) -> Iterator[None]:
        """The cell's faults as the standard's errors: the force limit 2001; the other safety
        stops — no fresh F/T sample, the servo loop's deadline missed — 0500 (the machine
        stopped itself: an emergency stop, not a force); a cell fault (a lost link, a controller
        error) 0503; anything else the package raises 0511. The arm is stopped where it is."""
        try:
            yield
        except (DmeError, Aborted):
            raise
        except (StaleSensor, DeadlineMissed) as exc:
            raise DmeError("0500", cause, str(exc)) from exc
        except SafetyStop as exc:
            raise DmeError("2001", cause, str(exc)) from exc
        except CellError as exc:
            raise DmeError("0503", cause, str(exc)) from exc
        except MetrologyError as exc:
            raise DmeError("0511", cause, str(exc)) from exc
