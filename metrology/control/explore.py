"""One exploration: the planner's policies executed through the motion layer, feeding ER-GPIS.

The Explorer owns no files: the runner calls `approach()` once, then `iteration()` until the
budget is spent, and checkpoints, logs and records what each returns.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from metrology.config import Job, StepSection
from metrology.control.chunks import MotionChunk
from metrology.control.motion import ForceAbove, MotionController
from metrology.control.planner import (
    APPROACH,
    GEODESIC,
    GLOBAL,
    MOVE,
    POLICY_CODES,
    RECONTACT,
    SLIDE,
    STROKE_STEP_MM,
    TOUCH,
    Planner,
    geodesic_stroke,
    global_target,
    local_direction,
    unit,
    utility_gradient,
)
from metrology.errors import MetrologyError
from metrology.geometry import locate_on_sphere
from metrology.gpis import ERGPIS

CONTACT_EVERY = 25  # control cycles between contact samples (4 per planning step at 1 kHz / 10 Hz)
# A contact's place on the tip is located from the wrench averaged over the in-contact cycles
# within this many of its sample, either side (one F/T sample locates it to 12-23°, median,
# through a 120 mm stylus at 0.02 N noise; ±50 to 1.8-3.0°; BENCHMARKS.md "The other papers'
# systems")
SENSING_HALF_WINDOW = 50
SENSING_MIN_SAMPLES = 20  # fewer in the window: not located (the force's direction stands)
SLIDING_MIN_MM_S = 2.0  # the setpoints' tangential speed below which a contact is not sliding
# cycles either side of a sample the tip's sliding velocity is taken over
SENSING_VELOCITY_HALF = 10
STRAIGHT_MIN = 0.98  # |Σ Δx| / Σ |Δx| over a sample's window: sliding straight (within ~11°)
# The F/T check: a torque the calibration left in moves the located contact by torque / force,
# so friction appears across the motion (about 0.1 × the normal force for 1 N·mm at 1 N on a
# 10 mm tip), with a sign that turns with the stroke; the located contacts' own noise (0.02 N
# through a 120 mm stylus, ±50 cycles) leaves a median |across| of about 0.035.
SENSING_CHECK_MIN = 100  # contacts (sliding ones, for the friction across) a check needs
SENSING_SIDEWAYS_MAX = 0.15  # median |friction across the motion| / normal force
SENSING_OFF_TIP_RATE = 0.05  # force lines that miss the tip
VOID_EVERY = 20  # control cycles between void samples on free paths
VOID_OFFSET_MM = 4.0  # void points placed this far from each contact along its force direction
TRACE_EVERY = 10  # the trace keeps one control cycle in ten (100 Hz at 1 kHz)
RECONTACT_REACH_MM = 15.0  # how far a recontact move may go before giving up
DETACH_MM = 2.0  # a global move first backs off the surface this far
APPROACH_ZONE_MM = 4.0  # the last stretch before an expected contact runs at approach speed
GLOBAL_MIN_CONTACTS = 20  # a global move needs an S_recon: at least this many contacts
APPROACH_TIMEOUT_S = 120.0  # the first contact must come within this much arm time
BOX_MARGIN_MM = 1.0  # a step's moves are clamped to the box round its path, this much wider
# The geodesic policy aims each planning step at the point of its stroke this far ahead of the
# probe's nearest; a probe this far from every point of its stroke (where the model's surface is
# not yet the part's) leaves it for a new one from where it is
STROKE_LOOKAHEAD_MM = 1.0
STROKE_OFF_MM = 3.0


@dataclass(frozen=True)
class ExplorerState:
    """What an exploration needs, beside the model, to go on after a checkpoint."""

    setpoint_mm: np.ndarray  # (3,) the motion's last setpoint
    last_normal: np.ndarray  # (3,) unit direction of the last contact force (away from the part)


@dataclass
class TipSensing:
    """Where on the tip each contact sample was (`geometry.locate_on_sphere`, the wrench
    averaged round the sample) and the friction it showed; one row per contact of the record."""

    point_mm: np.ndarray  # (m, 3) the contact on the part: the tip centre less r × the normal
    normal: np.ndarray  # (m, 3) the located contact's surface normal, away from the part
    located: np.ndarray  # (m,) bool: enough samples in the window, the force's line met the tip
    miss_mm: np.ndarray  # (m,) how far the force's line passed outside the tip
    friction: np.ndarray  # (m,) |tangential force| / normal force where sliding (NaN: not)
    sideways: np.ndarray  # (m,) tangential force across the motion / normal force (0 for Coulomb
    # friction: an F/T calibration check)
    normal_force_n: np.ndarray  # (m,) the sample's own force along the located normal (N), not
    # the window's mean: the force's ripple along a stroke

    @classmethod
    def empty(cls) -> TipSensing:
        return cls(np.empty((0, 3)), np.empty((0, 3)), np.empty(0, bool), *np.empty((4, 0)))

    def __add__(self, other: TipSensing) -> TipSensing:
        return TipSensing(
            *(np.concatenate([a, b]) for a, b in zip(self.columns(), other.columns(), strict=True))
        )

    def columns(self) -> tuple[np.ndarray, ...]:
        return (
            self.point_mm,
            self.normal,
            self.located,
            self.miss_mm,
            self.friction,
            self.sideways,
            self.normal_force_n,
        )

    def summary(self) -> dict[str, Any]:
        """results.json's stats.contact_sensing: how many contacts were located on the tip, the
        friction the sliding ones showed and their tangential force across the motion (median and
        5-95 %)."""
        sliding = np.isfinite(self.friction)
        out: dict[str, Any] = {
            "contacts": int(len(self.located)),
            "located": int(self.located.sum()),
            "off_the_tip": int((self.miss_mm > 0).sum()),
            "sliding": int(sliding.sum()),
        }
        if sliding.any():
            for key, values in (("friction", self.friction), ("sideways", self.sideways)):
                v = values[sliding]
                out[key] = {
                    "median": round(float(np.median(v)), 4),
                    "p05": round(float(np.percentile(v, 5)), 4),
                    "p95": round(float(np.percentile(v, 95)), 4),
                }
        return out

    def warning(self) -> str | None:
        """What the located contacts say against the F/T calibration: a force whose line misses
        the tip, or friction across the motion instead of against it, is a torque the calibration
        did not take out (bias, the tool's mass or centre of mass)."""
        n = len(self.located)
        if n < SENSING_CHECK_MIN:
            return None
        off = int((self.miss_mm > 0).sum())
        sliding = np.isfinite(self.sideways)
        enough = sliding.sum() >= SENSING_CHECK_MIN
        across = float(np.median(np.abs(self.sideways[sliding]))) if enough else 0.0
        if off <= SENSING_OFF_TIP_RATE * n and across <= SENSING_SIDEWAYS_MAX:
            return None
        return (
            f"the F/T sensor's force and torque do not agree with a contact on the tip: "
            f"{off} of {n} contacts' force lines miss it, and the sliding contacts' friction runs "
            f"at a median {across:.3f} × the normal force across the motion (Coulomb friction: 0, "
            f"noise alone: below {SENSING_SIDEWAYS_MAX:g}): check the F/T calibration (bias, the "
            "tool's mass and centre of mass) and the probe file's stylus_length_mm"
        )


@dataclass
class IterationRecord:
    """What one ER-GPIS iteration produced."""

    update: int
    contacts: np.ndarray  # (m, 3) probe-centre positions in contact
    normals: np.ndarray  # (m, 3) unit force directions (away from the part)
    void: np.ndarray  # (k, 3) probe-centre positions known free
    trace: dict[str, np.ndarray]  # decimated control cycles
    probe_variance: list[float] = field(default_factory=list)  # σ²_E at the probe per planning step
    policy_steps: dict[str, int] = field(default_factory=dict)
    kept: tuple[int, int] = (0, 0)  # contacts, void points kept by the model after de-duplication
    planner_wait_s: dict[str, float] = field(default_factory=dict)  # real time: the arm held
    sensing: TipSensing = field(default_factory=TipSensing.empty)  # a row per contact
    # the geodesic policy's strokes: planned, followed to their end ("completed"), left where the
    # probe was STROKE_OFF_MM off them ("left"), broken off by a recontact or a global move
    strokes: dict[str, int] = field(default_factory=dict)


def sense_contacts(
    chunk: MotionChunk,
    samples: np.ndarray,
    threshold_n: float,
    radius_mm: float,
    stiffness_n_mm: float,
    half_window: int = SENSING_HALF_WINDOW,
) -> TipSensing:
    """Each contact sample (row indices of the chunk) located on a tip of radius_mm from the mean
    wrench of the chunk's fresh cycles above threshold_n within half_window of it, its friction
    (|tangential| / normal force) where it slides straight and the tangential force across the
    motion; the contact point from the sample's tip centre (the reported position plus the
    deflection f / stiffness, as the explorer's)."""
    n, h = len(chunk.t_s), half_window
    fmag = np.linalg.norm(chunk.force_n, axis=1)
    use = ((fmag > threshold_n) & chunk.fresh).astype(np.float64)
    cum = np.zeros((n + 1, 7))
    cum[1:, :3] = np.cumsum(chunk.force_n * use[:, None], axis=0)
    cum[1:, 3:6] = np.cumsum(chunk.torque_nmm * use[:, None], axis=0)
    cum[1:, 6] = np.cumsum(use)
    lo, hi = np.maximum(samples - h, 0), np.minimum(samples + h + 1, n)
    sums = cum[hi] - cum[lo]
    count = sums[:, 6]
    mean = sums[:, :6] / np.maximum(count, 1.0)[:, None]
    tip = locate_on_sphere(mean[:, :3], mean[:, 3:], radius_mm)
    located = (count >= min(SENSING_MIN_SAMPLES, 2 * h + 1)) & (tip.miss_mm == 0.0)
    # the tip's velocity round the sample (the setpoints': the reported positions carry the arm's
    # repeatability noise, 15° of direction over 20 ms at 4 mm/s), in its tangent plane there
    hv = SENSING_VELOCITY_HALF
    a, b = np.maximum(samples - hv, 0), np.minimum(samples + hv, n - 1)
    seconds = np.maximum(chunk.t_s[b] - chunk.t_s[a], 1e-12)
    v = (chunk.commanded_mm[b] - chunk.commanded_mm[a]) / seconds[:, None]  # not the noisy report
    v -= np.einsum("ij,ij->i", v, tip.normal)[:, None] * tip.normal
    speed = np.linalg.norm(v, axis=1)
    # The window's wrench is a mean: where the sliding direction turned within it, its friction
    # vectors partly cancel and |mean f_t| reads low. A sample slides straight when its window's
    # setpoint steps keep their direction: |Σ Δx| / Σ |Δx| above STRAIGHT_MIN.
    step = np.zeros((n, 3))
    step[1:] = np.diff(chunk.commanded_mm, axis=0)
    run = np.zeros((n + 1, 4))
    run[1:, :3] = np.cumsum(step, axis=0)
    run[1:, 3] = np.cumsum(np.linalg.norm(step, axis=1))
    path = run[np.maximum(hi, b + 1)] - run[np.minimum(lo, a)]  # the wrench's and velocity's span
    straight = np.linalg.norm(path[:, :3], axis=1) > STRAIGHT_MIN * np.maximum(path[:, 3], 1e-12)
    sliding = located & (speed > SLIDING_MIN_MM_S) & straight
    along = v / np.maximum(speed, 1e-12)[:, None]
    across = np.cross(tip.normal, along)
    fn = np.maximum(tip.normal_force_n, 1e-12)
    # sliding, |f_t| = μ f_n whatever the motion's direction does (its component against the
    # motion read low wherever the direction turned: a tail to 0 at the strokes' ends)
    friction = np.where(sliding, np.linalg.norm(tip.tangential_n, axis=1) / fn, np.nan)
    sideways = np.where(sliding, np.einsum("ij,ij->i", tip.tangential_n, across) / fn, np.nan)
    centre = chunk.reported_mm[samples] + chunk.force_n[samples] / stiffness_n_mm
    point = centre - radius_mm * tip.normal
    pressing = np.einsum("ij,ij->i", chunk.force_n[samples], tip.normal)
    return TipSensing(point, tip.normal, located, tip.miss_mm, friction, sideways, pressing)


class Explorer:
    """Drives one exploration on a cell through `MotionController`, learning into `ERGPIS`."""

    def __init__(self, job: Job, motion: MotionController, model: ERGPIS, rng: np.random.Generator):
        self.job = job
        self.cfg = job.exploration
        # whether a contact force (3,) N exceeds the contact threshold (a motion's `until` too)
        self.in_contact = ForceAbove(self.cfg.contact_threshold_n)
        self.mc = motion
        self.model = model
        self.rng = rng
        self.stiffness = job.probe_spec.stiffness_n_mm
        self.lo = np.asarray(job.part.workspace_min_mm, dtype=np.float64)
        self.hi = np.asarray(job.part.workspace_max_mm, dtype=np.float64)
        self.cavity = job.part.type == "cavity"
        self.cycles_per_step = max(
            1, int(round(1.0 / (job.motion.planning_rate_hz * job.motion.control_period_s)))
        )
        self.planner = Planner(
            self.cfg.global_policy, self.cfg.recontact_policy, self.cfg.global_trigger_mm
        )
        self.force = np.zeros(3)
        self.last_normal = np.array([-1.0, 0, 0]) if self.cavity else np.array([0, 0, 1.0])
        self._record: IterationRecord | None = None
        self._moving = APPROACH  # the policy whose motion is under way (every move of a policy
        # method belongs to it), for the cycles of a motion a fault stops
        self._partial: IterationRecord | None = None
        self._stroke: np.ndarray | None = None  # the geodesic stroke being followed, (m, 3) mm
        self._stroke_at = 0  # the index of its point nearest the probe at the last step

    @property
    def updates(self) -> int:
        """ER-GPIS updates so far (the model counts them)."""
        return self.model.updates

    def state(self) -> ExplorerState:
        """What a checkpoint keeps of the explorer (the model keeps its own `state`)."""
        return ExplorerState(self.mc.setpoint.copy(), np.array(self.last_normal, dtype=np.float64))

    @classmethod
    def from_state(
        cls,
        job: Job,
        motion: MotionController,
        model: ERGPIS,
        rng: np.random.Generator,
        state: ExplorerState,
    ) -> Explorer:
        """An explorer that goes on from a checkpoint: the last force direction restored, and
        the probe (reopened in free space near where it stopped) recontacting first."""
        explorer = cls(job, motion, model, rng)
        explorer.last_normal = np.asarray(state.last_normal, dtype=np.float64)
        explorer.planner.policy = RECONTACT
        return explorer

    # --- observation --------------------------------------------------------------------

    def centre(self) -> np.ndarray:
        """The tip centre: the arm's reported position plus the probe's deflection f/k."""
        return self.mc.reported_mm + self.force / self.stiffness

    def _take(self, chunk: MotionChunk, policy: str, contacts: bool = True) -> int:
        """Fold a motion's cycles into the iteration (contacts, void points, trace, policy count);
        returns the planning steps it took. contacts=False: none taken from its cycles (a touch
        step's motions: a touch is one contact, its dwell's mean)."""
        rec = self._record
        assert rec is not None, "_take runs inside an iteration's record"
        fmag = np.linalg.norm(chunk.force_n, axis=1)
        touching = np.flatnonzero((fmag > self.cfg.contact_threshold_n) & chunk.fresh)[
            ::CONTACT_EVERY
        ]
        if contacts and len(touching):
            f = chunk.force_n[touching]
            normals = f / fmag[touching, None]
            sensing = sense_contacts(
                chunk,
                touching,
                self.cfg.contact_threshold_n,
                self.job.probe_spec.tip_radius_mm,
                self.stiffness,
            )
            rec.sensing = rec.sensing + sensing
            if self.cfg.contact_normal == "located":
                normals[sensing.located] = sensing.normal[sensing.located]
            centres = chunk.reported_mm[touching] + f / self.stiffness
            rec.contacts = np.r_[rec.contacts, centres]
            rec.normals = np.r_[rec.normals, normals]
            rec.void = np.r_[rec.void, centres + VOID_OFFSET_MM * normals]
        free = np.flatnonzero(fmag < 0.5 * self.cfg.contact_threshold_n)[::VOID_EVERY]
        rec.void = np.r_[rec.void, chunk.reported_mm[free]]
        keep = slice(None, None, TRACE_EVERY)
        n = len(chunk.t_s[keep])
        for key, value in (
            ("t_s", chunk.t_s[keep]),
            ("commanded_mm", chunk.commanded_mm[keep]),
            ("reported_mm", chunk.reported_mm[keep]),
            ("force_n", chunk.force_n[keep]),
            ("fresh", chunk.fresh[keep]),
            ("policy", np.full(n, POLICY_CODES[policy])),
            ("update", np.full(n, self.updates)),
        ):
            rec.trace[key] = np.concatenate([rec.trace[key], value]) if key in rec.trace else value
        # the motion's own planning steps: cycles the arm held for the planner are not its
        steps = max(1, int(np.ceil((len(chunk.t_s) - chunk.held) / self.cycles_per_step)))
        rec.policy_steps[policy] = rec.policy_steps.get(policy, 0) + steps
        if chunk.waited_s:
            rec.planner_wait_s[policy] = rec.planner_wait_s.get(policy, 0.0) + chunk.waited_s
        if len(chunk.t_s):
            self.force = chunk.force_n[-1]
            if self.in_contact(self.force):
                self.last_normal = unit(self.force)
        return steps

    @contextlib.contextmanager
    def _box(self, points) -> Iterator[None]:
        """The motion's workspace clamp widened to the box round these points for a step's
        moves (and the probe's position), the exploration's box again after."""
        p = np.vstack([np.asarray(points, dtype=np.float64), self.mc.setpoint[None, :]])
        lo, hi = self.mc.lo, self.mc.hi
        self.mc.lo, self.mc.hi = p.min(axis=0) - BOX_MARGIN_MM, p.max(axis=0) + BOX_MARGIN_MM
        try:
            yield
        finally:
            self.mc.lo, self.mc.hi = lo, hi

    def transfer(self, goal, via, clearance_z: float) -> IterationRecord:
        """From where the probe is to `goal` (mm) through the clearance: straight up to
        clearance_z, through the via points, over the goal at clearance_z, down to it."""
        with self._recording() as rec:
            self._go(goal, via, clearance_z)
        return rec

    def _go(self, goal, via, clearance_z: float) -> None:
        here = self.mc.setpoint.copy()
        goal = np.asarray(goal, dtype=np.float64)
        path = [
            [here[0], here[1], max(clearance_z, here[2])],
            *[np.asarray(v, dtype=np.float64) for v in via],
            [goal[0], goal[1], max(clearance_z, goal[2])],
            goal,
        ]
        self._moving = MOVE
        fast = self.job.motion.max_velocity_mm_s
        with self._box(path):
            for point in path:
                self._take(self.mc.move_to(point, speed_mm_s=fast), MOVE, contacts=False)

    def touch(self, step: StepSection, clearance_z: float) -> IterationRecord:
        """A touch step: each of its points approached along its direction from the standoff
        until the trigger force, pressed to the target force and held for dwell_s; the dwell's
        mean tip centre is the contact (its force's direction the normal). Between points the
        probe backs off to the standoff (or up to the clearance). One ER-GPIS update takes the
        step's contacts and the free paths' void points. MetrologyError naming the step and the
        point where no contact comes within search_mm past it, or the contact is lost."""
        r = self.job.probe_spec.tip_radius_mm
        threshold, target = self.cfg.contact_threshold_n, self.cfg.f_target_n
        touches = step.touches()
        with self._recording() as rec:
            for i, (point, d) in enumerate(touches):
                p, u = np.asarray(point), np.asarray(d)
                standoff = p - (r + step.standoff_mm) * u
                end = p - (r - step.search_mm) * u
                path = [standoff, end]
                if i == 0 or step.retract == "clearance":  # through the clearance (and vias)
                    self._go(standoff, step.via_mm if i == 0 else [], clearance_z)
                with self._box(path):
                    self._moving = TOUCH
                    self._take(self.mc.move_to(standoff), TOUCH, contacts=False)
                    chunk = self.mc.move_to(end, until=self.in_contact)
                    self._take(chunk, TOUCH, contacts=False)
                    where = (
                        f"step {step.name!r}, touch {i + 1} of {len(touches)} at "
                        f"{np.round(p, 3).tolist()} mm along {np.round(u, 3).tolist()}"
                    )
                    if not self.in_contact(self.force):
                        raise MetrologyError(
                            f"{where}: no contact within {step.search_mm:g} mm past the nominal "
                            "point (check the point, the direction and the part's placement)"
                        )
                    press = (target - float(np.linalg.norm(self.force))) / self.stiffness
                    self._take(self.mc.move_to(self.mc.setpoint + press * u), TOUCH, contacts=False)
                    hold = self.mc.run_cycles(step.dwell_s)
                    self._take(hold, TOUCH, contacts=False)
                    above = np.linalg.norm(hold.force_n, axis=1) > threshold
                    held = hold.fresh & above
                    if (hold.fresh & ~above).any() or not held.any():
                        raise MetrologyError(f"{where}: the contact was lost while dwelling")
                    f = hold.force_n[held]
                    centre = (hold.reported_mm[held] + f / self.stiffness).mean(axis=0)
                    normal = unit(f.mean(axis=0))
                    tip = locate_on_sphere(f.mean(axis=0), hold.torque_nmm[held].mean(axis=0), r)
                    located = bool(held.sum() >= SENSING_MIN_SAMPLES and tip.miss_mm[0] == 0.0)
                    rec.sensing = rec.sensing + TipSensing(
                        centre[None, :] - r * tip.normal,
                        tip.normal,
                        np.array([located]),
                        tip.miss_mm,
                        np.full(1, np.nan),  # a touch does not slide: no friction
                        np.full(1, np.nan),
                        tip.normal_force_n,
                    )
                    if located and self.cfg.contact_normal == "located":
                        normal = tip.normal[0]
                    rec.contacts = np.r_[rec.contacts, centre[None, :]]
                    rec.normals = np.r_[rec.normals, normal[None, :]]
                    rec.void = np.r_[rec.void, (centre + VOID_OFFSET_MM * normal)[None, :]]
                    self._take(self.mc.move_to(standoff), TOUCH, contacts=False)
            rec.kept = self.model.update(rec.contacts, rec.void, rec.normals, touched=True)
        return rec

    def _new_record(self) -> IterationRecord:
        return IterationRecord(
            self.updates, np.empty((0, 3)), np.empty((0, 3)), np.empty((0, 3)), {}
        )

    # --- policies -----------------------------------------------------------------------

    @property
    def partial(self) -> IterationRecord | None:
        """What the last approach, iteration or step had recorded when a fault or a stop ended
        it (the cycles of the motion it stopped included); None when it returned."""
        return self._partial

    @contextlib.contextmanager
    def _recording(self) -> Iterator[IterationRecord]:
        self._record = rec = self._new_record()
        self._partial = None
        try:
            yield rec
        except MetrologyError:
            if self.mc.interrupted is not None:
                self._take(self.mc.interrupted, self._moving)
                self.mc.interrupted = None
            self._partial = rec
            raise
        finally:
            self._record = None

    def approach(self) -> IterationRecord:
        """First contact: cavities move sideways (+x), exterior parts descend, at approach speed."""
        with self._recording() as rec:
            start = self.mc.setpoint.copy()
            goal = (
                np.array([self.hi[0], start[1], start[2]])
                if self.cavity
                else np.array([start[0], start[1], self.lo[2]])
            )
            self._moving = APPROACH
            chunk = self.mc.move_to(goal, until=self.in_contact, timeout_s=APPROACH_TIMEOUT_S)
            self._take(chunk, APPROACH)
            if not self.in_contact(self.force):
                raise MetrologyError(
                    f"no contact found moving from {start.round(2).tolist()} to "
                    f"{goal.round(2).tolist()} mm: check part.start_mm and the workspace box"
                )
            self.planner.policy = SLIDE
        return rec

    def iteration(self) -> IterationRecord:
        """Planning steps until `steps_per_update` are spent, then one ER-GPIS update."""
        with self._recording() as rec:
            self.planner.begin_iteration(self.centre())
            steps = 0
            while steps < self.cfg.steps_per_update:
                steps += self._step()
                self.planner.observe(self.centre())
            if self.planner.wants_global() and len(self.model.contacts) >= GLOBAL_MIN_CONTACTS:
                self._global()
            rec.kept = self.model.update(
                rec.contacts, rec.void, rec.normals, next_query=self.centre()
            )
        return rec

    def step(self) -> IterationRecord:
        """One planning step of the current policy on its own, with no ER-GPIS update: what it
        produced (for tools and tests; `iteration` takes its steps the same way)."""
        with self._recording() as rec:
            self._step()
        return rec

    def _step(self) -> int:
        if self.planner.policy == RECONTACT:
            return self._recontact()
        if not self.in_contact(self.force) and self.planner.on_contact_lost() == RECONTACT:
            return self._recontact()
        x = self.centre()
        q = self.model.query(x)
        assert self._record is not None
        self._record.probe_variance.append(q.exploration_var)
        grad_a = utility_gradient(
            q.exploration_var_grad, x[2], self.lo[2], self.hi[2], self.cfg.workspace_penalty
        )
        force = self.force if self.in_contact(self.force) else 1e-9 * self.last_normal
        policy, toward = SLIDE, grad_a
        if self.cfg.local_policy == "geodesic":
            ahead = self._along_stroke(x)
            if ahead is not None:  # None: no surface to plan on yet, the gradient's step
                policy, toward = GEODESIC, ahead
        d = local_direction(
            force,
            toward,
            self.cfg.alpha,
            self.cfg.gamma,
            self.cfg.f_target_n,
            fallback_tangent=self._fallback_tangent(),
        )
        self._moving = policy
        return self._take(self.mc.hybrid_step(d, self.cfg.step_dt), policy)

    def _along_stroke(self, x: np.ndarray) -> np.ndarray | None:
        """The geodesic policy's heading at the probe centre x: toward the point of its stroke
        STROKE_LOOKAHEAD_MM further along it than the point nearest the probe; a new stroke
        (`geodesic_stroke`) when there is none, the nearest is its end, or the probe is
        STROKE_OFF_MM off it. The force term of eq. 10 keeps the contact, the projection onto the
        force's tangent plane the heading on the part's surface. None where the model has no
        surface at x yet."""
        rec = self._record
        assert rec is not None
        path = self._stroke
        if path is not None:
            d = np.linalg.norm(path[self._stroke_at :] - x, axis=1)
            self._stroke_at += int(np.argmin(d))
            if float(d.min()) > STROKE_OFF_MM:
                rec.strokes["left"] = rec.strokes.get("left", 0) + 1
                path = None
            elif self._stroke_at >= len(path) - 1:
                rec.strokes["completed"] = rec.strokes.get("completed", 0) + 1
                path = None
        if path is None:
            path = geodesic_stroke(
                self.model.surface_field,
                self.model.exploration_variance,
                x,
                self.cfg.geodesic_stroke_mm,
                self.cfg.geodesic_directions,
                self.lo,
                self.hi,
                self.cfg.workspace_penalty,
            )
            self._stroke, self._stroke_at = path, 0
            if path is None:
                return None
            rec.strokes["planned"] = rec.strokes.get("planned", 0) + 1
        ahead = min(
            self._stroke_at + int(round(STROKE_LOOKAHEAD_MM / STROKE_STEP_MM)), len(path) - 1
        )
        return path[ahead] - x

    def _break_stroke(self) -> None:
        """A recontact or a global move leaves the geodesic stroke under way (counted)."""
        if self._stroke is not None and self._record is not None:
            self._record.strokes["broken"] = self._record.strokes.get("broken", 0) + 1
        self._stroke = None

    def _fallback_tangent(self) -> np.ndarray:
        """Before the model knows anything: slide round the part (about the vertical)."""
        return (
            np.cross(self.last_normal, [0.0, 0.0, 1.0])
            if abs(self.last_normal[2]) < 0.9
            else np.array([1.0, 0, 0])
        )

    def _recontact(self) -> int:
        """Move along ∇μ_R (eq. 13) until contact; fall back on the last force direction. When
        neither finds the part within reach (the probe slid off the workspace's part, past a rim the
        workspace box does not let it follow), the global policy, when enabled, takes it back to
        S_recon: left to itself the probe would spend the rest of the budget recontacting in the
        air."""
        self._moving = RECONTACT
        self._break_stroke()  # a geodesic stroke is planned again from the new contact
        q = self.model.query(self.centre())
        d = q.toward_surface if np.any(q.toward_surface) else -self.last_normal
        steps = self._take(
            self.mc.move_to(self.mc.setpoint + RECONTACT_REACH_MM * d, until=self.in_contact),
            RECONTACT,
        )
        if not self.in_contact(self.force):
            steps += self._take(
                self.mc.move_to(
                    self.mc.setpoint - RECONTACT_REACH_MM * self.last_normal, until=self.in_contact
                ),
                RECONTACT,
            )
        self.planner.policy = SLIDE
        if (
            not self.in_contact(self.force)
            and self.cfg.global_policy
            and self.model.contacts.shape[0] >= GLOBAL_MIN_CONTACTS
        ):
            steps += self._global()
        return steps

    def _global(self) -> int:
        """Redirect to the most uncertain point of S_recon (eq. 11-12)."""
        self._moving = GLOBAL
        self._break_stroke()
        surface = self.model.surface(self.lo, self.hi, self.cfg.global_resolution_mm)
        if not len(surface.points):
            return 0
        var = self.model.exploration_variance(surface.points)
        target = global_target(
            surface.points, var, self.lo[2], self.hi[2], self.cfg.workspace_penalty
        )
        fast = self.job.motion.max_velocity_mm_s
        steps = self._take(self.mc.move_to(self.mc.setpoint + DETACH_MM * self.last_normal), GLOBAL)
        if self.cavity:
            d = unit(target - self.centre())
            steps += self._take(
                self.mc.move_to(
                    target - APPROACH_ZONE_MM * d, until=self.in_contact, speed_mm_s=fast
                ),
                GLOBAL,
            )
            if not self.in_contact(self.force):
                steps += self._take(
                    self.mc.move_to(target + RECONTACT_REACH_MM * d, until=self.in_contact), GLOBAL
                )
        else:
            top = self.hi[2]
            steps += self._take(
                self.mc.move_to([*self.mc.setpoint[:2], top], speed_mm_s=fast), GLOBAL
            )
            steps += self._take(
                self.mc.move_to([target[0], target[1], top], speed_mm_s=fast), GLOBAL
            )
            steps += self._take(
                self.mc.move_to(
                    [target[0], target[1], target[2] + APPROACH_ZONE_MM],
                    until=self.in_contact,
                    speed_mm_s=fast,
                ),
                GLOBAL,
            )
            if not self.in_contact(self.force):
                steps += self._take(
                    self.mc.move_to([target[0], target[1], self.lo[2]], until=self.in_contact),
                    GLOBAL,
                )
        self.planner.policy = SLIDE if self.in_contact(self.force) else RECONTACT
        return steps
