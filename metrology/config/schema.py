"""The schema of job, probe and artefact files: frozen pydantic models, strict numbers."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, Strict, model_validator

from metrology.errors import JobError
from metrology.parts import PARTS

# Numbers are strict: TOML has real types, so "10" or true where a number belongs is a mistake.
Number = Annotated[float, Strict()]
Positive = Annotated[float, Strict(), Field(gt=0)]
NonNegative = Annotated[float, Strict(), Field(ge=0)]
Probability = Annotated[float, Strict(), Field(ge=0, le=1)]
Flag = Annotated[bool, Strict()]  # true or false, not 0, 1 or "yes"
Count = Annotated[int, Strict(), Field(ge=1)]
Vec3 = tuple[Number, Number, Number]
# Physical ranges: every number of a job has one, so a job that validates can run (a 1e-9 s servo
# period or a 1e-300 mm length scale is refused, not met at run time as a MemoryError).
CELL_REACH_MM = 2000.0  # positions in the cell frame: an xArm 6 reaches 700 mm
Coord = Annotated[float, Strict(), Field(ge=-CELL_REACH_MM, le=CELL_REACH_MM)]
Point = tuple[Coord, Coord, Coord]
Offset = Annotated[float, Strict(), Field(ge=-100.0, le=100.0)]  # a small error or offset (mm)
Angle = Annotated[float, Strict(), Field(ge=-10.0, le=10.0)]  # a small angular error (deg)
Force = Annotated[float, Strict(), Field(ge=-100.0, le=100.0)]  # a bias (N)
Torque = Annotated[float, Strict(), Field(ge=-10000.0, le=10000.0)]  # a bias (N·mm)
Tolerance = Annotated[float, Strict(), Field(gt=0, le=100.0)]  # a tolerance (mm or deg)
Duration = Annotated[float, Strict(), Field(ge=0.01, le=3600.0)]  # a dwell or hold (s)
MESH_SUFFIXES = (".stl", ".ply", ".obj")
MAX_UPDATES = 5000  # ER-GPIS updates a job may ask for (OBJ.5-8 use 400)
MAX_FEATURES = 200
MAX_ARM_TIME_S = 86400.0  # the exploration a job asks for: a day of arm time at most
FORM_NOISE_SIGMAS = 4.0  # a perfect form reads 3.5-7 σ of probing noise (BENCHMARKS, issue 24)
FILTERED_ROUNDNESS_SIGMAS = 2.5  # ... a roundness filtered at 50 UPR 2.6-3.4 σ (issue 23); a
# cylindricity filtered at 50 UPR and 2.5 mm still 3.5-5.6 σ at 300-3000 points: FORM_NOISE_SIGMAS
MAX_GRID_CELLS = 20_000_000  # the surface extraction grid over the workspace box
CLEARANCE_MM = 10.0  # moves between steps pass this far above the program's highest point


class Section(BaseModel):
    """A table of a metrology file: unknown keys refused, no NaN or infinity, frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class PartSection(Section):
    """The part under inspection: its reference mesh (file or generator) and the workspace."""

    name: str = Field("", description="Human-readable part name shown in the report.")
    type: Literal["cavity", "exterior"] = Field(
        description="cavity: explored from inside (bore, pocket); exterior: a surface standing on "
        "a plate."
    )
    mesh: str | None = Field(
        None, description="Reference mesh file (STL/PLY/OBJ, mm), relative to the job file."
    )
    generator: str | None = Field(
        None, description="Name of a built-in benchmark part (see `metrology parts list`)."
    )
    params: dict[str, Number] = Field(
        default_factory=dict, description="Generator parameters overriding its defaults (mm, deg)."
    )
    workspace_min_mm: Point = Field(description="Lower corner of the workspace box (mm).")
    workspace_max_mm: Point = Field(description="Upper corner of the workspace box (mm).")
    start_mm: Point = Field(description="Probe-centre start position, in free space (mm).")
    section_z_mm: Coord | None = Field(
        None, description="Height of the section for the circumscribed-diameter metric (mm)."
    )
    nominal: str | None = Field(
        None,
        description="The part's nominal model (STL/PLY/OBJ, mm, in the part's own frame), "
        "relative to the job file, for best-fit alignments and profile tolerances; none: the "
        "part's own mesh or generator, unposed.",
    )
    pose_mm_deg: tuple[Coord, Coord, Coord, Coord, Coord, Coord] | None = Field(
        None,
        description="Simulator: where the part stands in the cell, [x, y, z, rx, ry, rz] (mm, deg: "
        "its mesh turned about the cell's fixed x, y, z in that order, then moved), unknown to the "
        "measuring side, which finds it through its alignments.",
    )

    @model_validator(mode="after")
    def _check(self) -> PartSection:
        if (self.mesh is None) == (self.generator is None):
            raise ValueError("give exactly one of 'mesh' (a file) or 'generator' (a built-in part)")
        if self.params and self.generator is None:
            raise ValueError("params: only applies with 'generator'")
        if self.generator is not None:
            if self.generator not in PARTS:
                names = ", ".join(sorted(PARTS))
                raise ValueError(
                    f"generator: unknown part {self.generator!r} (expected one of {names})"
                )
            unknown = sorted(set(self.params) - set(PARTS[self.generator].defaults))
            if unknown:
                allowed = ", ".join(sorted(PARTS[self.generator].defaults))
                raise ValueError(
                    f"params: unknown parameter {unknown[0]!r} (expected one of {allowed})"
                )
            wrong = PARTS[self.generator].problems(self.params)
            if wrong:
                raise ValueError(wrong[0])
        for axis, lo, hi in zip("xyz", self.workspace_min_mm, self.workspace_max_mm, strict=True):
            if not lo < hi:
                raise ValueError(
                    f"workspace_max_mm: must be above workspace_min_mm on {axis} ({hi} <= {lo})"
                )
        if (
            self.section_z_mm is not None
            and self.type == "cavity"
            and not (self.workspace_min_mm[2] <= self.section_z_mm <= self.workspace_max_mm[2])
        ):
            raise ValueError(
                f"section_z_mm: {self.section_z_mm} lies outside the workspace's z range "
                f"[{self.workspace_min_mm[2]}, {self.workspace_max_mm[2]}]: no wall is probed there"
            )
        for axis, lo, p, hi in zip(
            "xyz", self.workspace_min_mm, self.start_mm, self.workspace_max_mm, strict=True
        ):
            if not lo <= p <= hi:
                raise ValueError(
                    f"start_mm: lies outside the workspace on {axis} ({p} not in [{lo}, {hi}])"
                )
        return self


class ProbeSection(Section):
    """Which probe the job uses."""

    file: str = Field(description="Probe definition (TOML), relative to the job file.")


class FaultSection(Section):
    """Faults the simulated cell injects; all off by default."""

    ft_dropout_prob: Probability = Field(0.0, description="Chance per cycle of no new F/T sample.")
    ft_spike_prob: Probability = Field(0.0, description="Chance per cycle of a force spike.")
    ft_spike_n: Annotated[float, Strict(), Field(ge=0, le=1000)] = Field(
        50.0, description="Magnitude of an injected spike (N)."
    )
    ft_nan_prob: Probability = Field(0.0, description="Chance per cycle of a NaN sample.")
    setpoint_reject_prob: Probability = Field(
        0.0, description="Chance per cycle the arm rejects a setpoint."
    )
    stall_after_s: Annotated[float, Strict(), Field(ge=0, le=86400)] | None = Field(
        None, description="Arm stops following after this arm time (s)."
    )
    ft_silent_after_s: Annotated[float, Strict(), Field(ge=0, le=86400)] | None = Field(
        None, description="The F/T sensor delivers no new sample after this arm time (s)."
    )


class ArmSection(Section):
    """The simulated arm's kinematics. "none": a Cartesian arm that puts the tip where told;
    "xarm6": a 6-DoF xArm 6 whose true parameters differ from its nominal ones by these errors,
    commanded through the nominal model (or a calibrated one), so poses carry a pose-dependent
    error."""

    model: Literal["none", "xarm6"] = Field(
        "none", description="Kinematic model of the simulated arm."
    )
    base_mm: Point = Field(
        (-400.0, 0.0, -250.0), description="Arm base position in the cell frame (mm)."
    )
    joint_offset_errors_deg: tuple[Angle, Angle, Angle, Angle, Angle, Angle] = Field(
        (0.0,) * 6, description="True minus nominal joint zero offsets (deg)."
    )
    link_length_errors_mm: tuple[Offset, Offset, Offset, Offset, Offset, Offset] = Field(
        (0.0,) * 6, description="True minus nominal DH lengths a (mm)."
    )
    link_offset_errors_mm: tuple[Offset, Offset, Offset, Offset, Offset, Offset] = Field(
        (0.0,) * 6, description="True minus nominal DH offsets d (mm)."
    )
    twist_errors_deg: tuple[Angle, Angle, Angle, Angle, Angle, Angle] = Field(
        (0.0,) * 6, description="True minus nominal DH twists α (deg)."
    )
    tool_error_mm: tuple[Offset, Offset, Offset] = Field(
        (0.0, 0.0, 0.0), description="True minus nominal tool vector, flange frame (mm)."
    )


Port = Annotated[int, Strict(), Field(ge=1, le=65535)]


class XArmSection(Section):
    """Where the xArm controller is ([cell] backend = "xarm"). The command port is UFACTORY's
    502; an emulator on a non-root account serves another (`metrology emulate xarm --port`)."""

    host: str | None = Field(
        None, description="The controller's address (or `metrology run --host`)."
    )
    control_port: Port = Field(
        502,
        description="The controller's command port (TCP); its real-time report is on 30003, "
        "which the SDK does not let change.",
    )
    connect_timeout_s: Annotated[float, Strict(), Field(ge=0.1, le=120)] = Field(
        10.0,
        description="How long to wait at open for the controller's report and for it to be "
        "ready in servo mode (s).",
    )
    move_speed_mm_s: Annotated[float, Strict(), Field(ge=1, le=200)] = Field(
        20.0,
        description="Peak speed of the straight move to the job's start when the cell opens, and "
        "of a turn of the tool (mm/s, or deg/s for the turn).",
    )


class NetFTSection(Section):
    """Where the ATI Net F/T is ([cell] ft = "netft")."""

    host: str | None = Field(None, description="The Net F/T's address.")
    rdt_port: Port = Field(49152, description="Its RDT streaming port (UDP).")
    http_port: Port = Field(
        80, description="Its web server, where the counts per unit are read (TCP)."
    )


class FrictionRegion(Section):
    """A box of the cell frame where the part's surface has its own friction (the simulator's)."""

    min_mm: Vec3 = Field(description="The box's lower corner, cell frame (mm).")
    max_mm: Vec3 = Field(description="Its upper corner (mm).")
    friction: Annotated[float, Strict(), Field(ge=0, le=2)] = Field(
        description="Coulomb friction coefficient of the surface inside it."
    )

    @model_validator(mode="after")
    def _check(self) -> FrictionRegion:
        if any(lo >= hi for lo, hi in zip(self.min_mm, self.max_mm, strict=True)):
            raise ValueError(
                f"max_mm: must exceed min_mm on every axis ({list(self.min_mm)} to "
                f"{list(self.max_mm)})"
            )
        return self

    def holds(self, points) -> np.ndarray:
        """Which of the points (n, 3) lie in the box."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return np.all((p >= self.min_mm) & (p <= self.max_mm), axis=1)


class TextureSection(Section):
    """A lay on the simulated part's surface: its height along its normal varies as a sinusoid
    across a direction (a turned bore's feed marks across its axis, a milled face's passes)."""

    amplitude_mm: Annotated[float, Strict(), Field(ge=0, le=2)] = Field(
        0.0, description="Half the peak-to-valley height of the lay (mm); 0: a smooth surface."
    )
    wavelength_mm: Annotated[float, Strict(), Field(ge=0.05, le=500)] = Field(
        5.0, description="The lay's spacing (mm)."
    )
    direction: Vec3 = Field(
        (0.0, 0.0, 1.0),
        description="The direction the height varies along, cell frame (normalised): [0, 0, 1] "
        "rings round a vertical bore, [1, 0, 0] passes along y.",
    )

    @model_validator(mode="after")
    def _check(self) -> TextureSection:
        if not any(self.direction):
            raise ValueError("direction: must not be the zero vector")
        return self

    def height_at(self, points) -> np.ndarray:
        """The lay's height (n,) mm at surface points (n, 3) of the cell frame (+ out of the
        material)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        u = np.asarray(self.direction, dtype=np.float64)
        u = u / np.linalg.norm(u)
        return self.amplitude_mm * np.sin(2 * np.pi * (p @ u) / self.wavelength_mm)


class CellSection(Section):
    """Which cell runs the job, and the physics of the simulated one."""

    backend: Literal["sim", "xarm"] = Field(
        "sim",
        description="Cell backend: the embedded simulator, or a UFACTORY xArm through its SDK "
        "([cell.xarm]).",
    )
    realtime: Flag = Field(
        False,
        description="Run the cycles on a control thread at the servo period in wall time, the "
        "planner on its own (as a real arm needs; always so for the xArm); false: the "
        "simulator's arm clock, advanced one period per cycle, deterministic.",
    )
    ft: Literal["xarm", "netft"] = Field(
        "xarm",
        description="The xArm backend's F/T sensor: UFACTORY's own through the controller's "
        "real-time report, or an ATI Net F/T over UDP ([cell.netft]).",
    )
    xarm: XArmSection = Field(default_factory=XArmSection)
    netft: NetFTSection = Field(default_factory=NetFTSection)
    friction: Annotated[float, Strict(), Field(ge=0, le=2)] = Field(
        0.3, description="Coulomb friction coefficient, probe on part."
    )
    friction_regions: list[FrictionRegion] = Field(
        default_factory=list,
        description="Where the surface's friction differs ([[cell.friction_regions]]: boxes "
        "of the cell frame, the first that holds the contact point gives its friction; "
        "elsewhere `friction`).",
    )
    texture: TextureSection = Field(
        default_factory=TextureSection,
        description="The simulated surface's lay ([cell.texture]): a small height field "
        "measurable against truth.",
    )
    force_noise_n: Annotated[float, Strict(), Field(ge=0, le=5)] = Field(
        0.02, description="F/T force noise, standard deviation (N)."
    )
    torque_noise_nmm: Annotated[float, Strict(), Field(ge=0, le=500)] = Field(
        0.5, description="F/T torque noise, standard deviation (N·mm)."
    )
    force_bias_n: tuple[Force, Force, Force] = Field(
        (0.15, -0.08, 0.05), description="F/T force bias (N)."
    )
    torque_bias_nmm: tuple[Torque, Torque, Torque] = Field(
        (2.0, -1.5, 0.8), description="F/T torque bias (N·mm)."
    )
    gravity: Flag = Field(True, description="Tool gravity acts on the F/T sensor.")
    repeatability_mm: Annotated[float, Strict(), Field(ge=0, le=5)] = Field(
        0.05, description="Arm position noise, standard deviation (mm)."
    )
    tcp_offset_mm: tuple[Offset, Offset, Offset] = Field(
        (0.0, 0.0, 0.0), description="True TCP offset the controller does not know (mm)."
    )
    arm: ArmSection = Field(default_factory=ArmSection)
    faults: FaultSection = Field(default_factory=FaultSection)

    def friction_at(self, points) -> np.ndarray:
        """The simulated surface's friction coefficient at points (n, 3) of the cell frame."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        mu = np.full(len(p), self.friction)
        free = np.ones(len(p), dtype=bool)
        for region in self.friction_regions:
            inside = free & region.holds(p)
            mu[inside], free = region.friction, free & ~inside
        return mu

    @model_validator(mode="after")
    def _check(self) -> CellSection:
        if self.backend == "xarm":
            if "realtime" in self.model_fields_set and not self.realtime:
                raise ValueError(
                    "realtime: a real arm does not wait for the planner; the xArm backend always "
                    "runs in real time (remove the key, or set it true)"
                )
            object.__setattr__(self, "realtime", True)
            if self.ft == "netft" and self.netft.host is None:
                raise ValueError('netft.host: ft = "netft" needs the Net F/T\'s address')
        return self


class MotionSection(Section):
    """Control rates, jerk-limited smoothing limits and the safety limits."""

    control_period_s: Annotated[float, Strict(), Field(ge=1e-4, le=0.1)] = Field(
        0.001, description="Servo (ruckig) period (s)."
    )
    max_late_cycles: Annotated[int, Strict(), Field(ge=1, le=100000)] = Field(
        50,
        description="Real time: servo cycles in a row that may start more than half a period "
        "late (each slot a stall skips counts as one) before the arm is stopped (a safety stop).",
    )
    servo_priority: Annotated[int, Strict(), Field(ge=0, le=99)] = Field(
        50,
        description="Real time, on Linux: the servo thread's SCHED_FIFO priority (needs root or "
        "CAP_SYS_NICE; where refused the run goes on at normal priority and says so). 0: the "
        "normal scheduler.",
    )
    planning_rate_hz: Annotated[float, Strict(), Field(ge=0.1, le=1000)] = Field(
        10.0, description="Planning steps per second of arm time (Hz)."
    )
    max_velocity_mm_s: Annotated[float, Strict(), Field(ge=0.1, le=1000)] = Field(
        50.0, description="Cartesian velocity limit per axis (mm/s)."
    )
    max_acceleration_mm_s2: Annotated[float, Strict(), Field(ge=1, le=50000)] = Field(
        500.0, description="Acceleration limit per axis (mm/s²)."
    )
    max_jerk_mm_s3: Annotated[float, Strict(), Field(ge=10, le=1e7)] = Field(
        10000.0, description="Jerk limit per axis (mm/s³)."
    )
    approach_speed_mm_s: Annotated[float, Strict(), Field(ge=0.01, le=100)] = Field(
        5.0, description="Speed of moves that end on contact (mm/s)."
    )
    force_limit_n: Annotated[float, Strict(), Field(gt=0, le=200)] = Field(
        10.0, description="Safety stop above this contact force (N)."
    )
    ft_stale_s: Annotated[float, Strict(), Field(ge=0.001, le=10)] = Field(
        0.05,
        description="Safety stop when no fresh F/T sample has come for this long (s): the arm "
        "moves blind without one.",
    )
    spike_margin_n: Annotated[float, Strict(), Field(ge=0.01, le=50)] = Field(
        0.3,
        description="F/T spike filter: a sample that jumps from the last plausible one by more "
        "than the probe's stiffness, the velocity limit and friction allow, plus this margin for "
        "the sensor's noise, is rejected, counted and never becomes a contact (N).",
    )

    clearance_z_mm: Coord | None = Field(
        None,
        description="Moves between steps (and between a touch step's points with retract = "
        '"clearance") rise to this height first (mm); none: 10 mm above the program\'s highest '
        "point (the workspace box's top, the start, every touch's standoff and via point).",
    )

    @model_validator(mode="after")
    def _check(self) -> MotionSection:
        if self.planning_rate_hz * self.control_period_s > 1.0:
            raise ValueError(
                f"planning_rate_hz: a planning step must last at least one control period "
                f"({self.planning_rate_hz:g} Hz > 1 / {self.control_period_s:g} s)"
            )
        if self.approach_speed_mm_s > self.max_velocity_mm_s:
            raise ValueError(
                f"approach_speed_mm_s: must not exceed max_velocity_mm_s "
                f"({self.approach_speed_mm_s:g} > {self.max_velocity_mm_s:g})"
            )
        return self


class ExplorationSection(Section):
    """The planner's parameters (paper §III-B, §IV-A) and ablation switches."""

    step_dt: Annotated[float, Strict(), Field(ge=1e-6, le=0.1)] = Field(
        0.001, description="Paper Δt: a planning step moves |d|·Δt metres."
    )
    alpha: Annotated[float, Strict(), Field(ge=0, le=100)] = Field(
        0.4, description="Weight of the tangential (exploration) term, eq. 10."
    )
    gamma: Annotated[float, Strict(), Field(ge=0, le=100)] = Field(
        1.0, description="Weight of the normal (force) term, eq. 10."
    )
    workspace_penalty: Annotated[float, Strict(), Field(ge=0, le=1e6)] = Field(
        1000.0, description="λ of the workspace penalty ψ_z, eq. 9."
    )
    f_target_n: Annotated[float, Strict(), Field(ge=0.05, le=50)] = Field(
        1.0, description="Target contact force while sliding (N)."
    )
    contact_threshold_n: Annotated[float, Strict(), Field(ge=0.05, le=50)] = Field(
        0.3, description="Force above which the probe is in contact (N)."
    )
    max_updates: Annotated[int, Strict(), Field(ge=1, le=MAX_UPDATES)] | None = Field(
        None, description="ER-GPIS update budget; default 120 for cavities, 400 for exterior parts."
    )
    steps_per_update: Annotated[int, Strict(), Field(ge=1, le=1000)] = Field(
        30, description="Planning steps per ER-GPIS update."
    )
    global_trigger_mm: Annotated[float, Strict(), Field(gt=0, le=1000)] = Field(
        2.0,
        description="δ: global move when the iteration's largest displacement stays below this "
        "(mm).",
    )
    global_resolution_mm: Annotated[float, Strict(), Field(ge=0.5, le=100)] = Field(
        4.0,
        description="Grid step of the S_recon candidates a global target is picked from (mm): the "
        "target needs no finer grid than the probe's footprint, and each global move pays for the "
        "extraction.",
    )
    contact_normal: Literal["force", "located"] = Field(
        "force",
        description="The normal a contact gives the model: the force's direction (the paper's; "
        "friction tilts it by up to atan(μ)), or the contact located on the tip from the F/T "
        "sensor's force and torque (seed 004's intrinsic contact sensing).",
    )
    local_policy: Literal["gradient", "geodesic"] = Field(
        "gradient",
        description="gradient: slide along the projected gradient of σ²_E every planning step "
        "(the paper's eq. 7-10); geodesic: follow geodesic flows of the R-GPIS surface, each "
        "stroke the one of `geodesic_directions` from the contact that gains most σ²_E (seed "
        "000), under the same force control.",
    )
    geodesic_stroke_mm: Annotated[float, Strict(), Field(ge=1, le=500)] = Field(
        10.0, description="Length of a geodesic stroke (mm); the geodesic policy only."
    )
    geodesic_directions: Annotated[int, Strict(), Field(ge=2, le=72)] = Field(
        8,
        description="Starting tangents a geodesic stroke is chosen from, evenly round the "
        "contact's tangent plane; the geodesic policy only.",
    )
    global_policy: Flag = Field(True, description="Enable the global exploration policy.")
    recontact_policy: Flag = Field(True, description="Enable the contact recovery policy.")

    @model_validator(mode="after")
    def _check(self) -> ExplorationSection:
        if self.contact_threshold_n >= self.f_target_n:
            raise ValueError(
                f"contact_threshold_n: must be below f_target_n ({self.contact_threshold_n:g} >= "
                f"{self.f_target_n:g}): the probe would slide out of contact"
            )
        return self


class GpisSection(Section):
    """The Gaussian process implicit surfaces."""

    model: Literal["er", "single"] = Field(
        "er", description="er: E-GPIS + R-GPIS; single: one GPIS (Driess et al.)."
    )
    kernel: Literal["se", "matern52", "thin_plate"] = Field(
        "se", description="Covariance function."
    )
    length_scale_mm: Annotated[float, Strict(), Field(ge=0.5, le=1000)] = Field(
        10.0, description="Kernel length scale (mm)."
    )
    signal_variance: Annotated[float, Strict(), Field(ge=1e-4, le=1e4)] = Field(
        1.0, description="Kernel signal variance (prior variance far from data)."
    )
    noise_std: Annotated[float, Strict(), Field(ge=1e-4, le=10)] = Field(
        0.05, description="Observation noise σ_n on the labels."
    )
    device: Literal["auto", "cpu", "cuda"] = Field(
        "auto", description="auto: CUDA when present, else CPU."
    )
    solver: Literal["auto", "exact", "inducing"] = Field(
        "auto",
        description="exact: the full GP posterior (O(N²) a query and an update); inducing: the "
        "projected process on inducing points a spacing apart on the data (O(M²), M the inducing "
        'points; BENCHMARKS.md "Scale"); auto: exact until a GP holds exact_max_points, '
        "then inducing.",
    )
    exact_max_points: Annotated[int, Strict(), Field(ge=100, le=1_000_000)] = Field(
        4000,
        description="With solver = auto: the training set size past which a GP is rebuilt on "
        "inducing points.",
    )
    inducing_spacing_mm: Annotated[float, Strict(), Field(ge=0.5, le=100)] = Field(
        2.5,
        description="Least distance between the surface GP's inducing points (mm; about a "
        "quarter of the length scale keeps the surface within a micrometre or two of the exact "
        "GP's).",
    )
    exploration_spacing_mm: Annotated[float, Strict(), Field(ge=0.5, le=100)] = Field(
        4.0,
        description="Least distance between E-GPIS's inducing points in the er model (mm): its "
        "variance guides the exploration and its mean is not the surface, so it can be coarser.",
    )
    void_spacing_mm: Annotated[float, Strict(), Field(ge=0.1, le=100)] = Field(
        2.0, description="Spacing of void points along the probe path (mm)."
    )
    aux_per_contact: Annotated[float, Strict(), Field(gt=0, le=10)] = Field(
        0.25, description="R-GPIS auxiliary void points drawn per new contact."
    )
    grid_resolution_mm: Annotated[float, Strict(), Field(ge=0.1, le=50)] = Field(
        1.0, description="Surface extraction grid step (mm)."
    )
    max_points: Annotated[int, Strict(), Field(ge=10, le=1_000_000)] | None = Field(
        None, description="Bound on each training set (the GP point filter)."
    )
    point_filter: Flag = Field(
        False,
        description="Keep a contact only if it is informative: E-GPIS variance above 1 % of the "
        "prior, or its force normal more than 30° from the model's (off by default: it costs "
        "accuracy, see BENCHMARKS.md).",
    )


class SurfaceSection(Section):
    """Turning S_recon into measured surface points."""

    outlier_neighbors: Annotated[int, Strict(), Field(ge=1, le=1000)] = Field(
        20, description="Neighbours of statistical outlier removal."
    )
    outlier_std_ratio: Annotated[float, Strict(), Field(ge=0.5, le=100)] = Field(
        2.0, description="Outlier removal threshold, in standard deviations."
    )
    section_band_mm: Annotated[float, Strict(), Field(ge=0.05, le=100)] = Field(
        1.0,
        description="Half height of the section for the diameter metric (mm); at least the "
        "extraction grid step: on a wall the points lie on levels half a step apart and are "
        "carried to the plane.",
    )
    free_space_margin_mm: Annotated[float, Strict(), Field(ge=0.01, le=1000)] = Field(
        0.2,
        description="A measured point (of the surface, the mesh or the compensated contacts) "
        "deeper than this inside the tip's ball at a contact is dropped: the tip was there and "
        "felt no material (mm; a few times the contacts' noise; above the tip radius keeps "
        "every point, as the paper's extraction does).",
    )
    mesh: Flag = Field(
        True,
        description="Also write surface_mesh.ply: a triangle mesh of the measured surface "
        "(marching cubes on the surface GP at the extraction grid step, tip-compensated).",
    )


class MeasureSection(Section):
    """How the features are measured from the exploration's evidence."""

    points: Literal["contacts", "surface"] = Field(
        "contacts",
        description="What a feature is fitted to: the tip-compensated contacts, as a CMM fits its "
        "probed points (the region chosen by the reconstruction's normals, each contact then "
        "compensated along the normal of the shape fitted to the region's probe centres; a region "
        "with fewer than 20 contacts falls back to the surface), or the reconstructed surface "
        "(the paper's way), whose bias where the contacts misfit it then goes into U.",
    )
    edge_margin_mm: Annotated[float, Strict(), Field(ge=0, le=50)] = Field(
        2.0,
        description="Region points this close to an edge (where the surface turns more than "
        "edge_angle_deg from the fitted feature) are left out (mm); 0 keeps them all.",
    )
    edge_angle_deg: Annotated[float, Strict(), Field(ge=1, le=80)] = Field(
        10.0, description="How far the surface's normal may turn from the feature's (deg)."
    )


class RegionSection(Section):
    """Which reconstructed points a feature is fitted to."""

    box_min_mm: Point | None = Field(None, description="Lower corner of a selection box (mm).")
    box_max_mm: Point | None = Field(None, description="Upper corner of a selection box (mm).")
    z_min_mm: Coord | None = Field(None, description="Lower bound of a z band (mm).")
    z_max_mm: Coord | None = Field(None, description="Upper bound of a z band (mm).")
    normal: Vec3 | None = Field(
        None, description="Keep points whose normal is near this direction."
    )
    max_angle_deg: Annotated[float, Strict(), Field(gt=0, le=180)] = Field(
        30.0, description="Largest angle to `normal` (deg)."
    )

    @model_validator(mode="after")
    def _check(self) -> RegionSection:
        if (self.box_min_mm is None) != (self.box_max_mm is None):
            raise ValueError("box_max_mm: give both box_min_mm and box_max_mm, or neither")
        if self.box_min_mm is not None and self.box_max_mm is not None:
            for axis, lo, hi in zip("xyz", self.box_min_mm, self.box_max_mm, strict=True):
                if not lo < hi:
                    raise ValueError(
                        f"box_max_mm: must be above box_min_mm on {axis} ({hi} <= {lo})"
                    )
        if (
            self.z_min_mm is not None
            and self.z_max_mm is not None
            and self.z_min_mm >= self.z_max_mm
        ):
            raise ValueError(
                f"z_max_mm: must be above z_min_mm ({self.z_max_mm} <= {self.z_min_mm})"
            )
        if self.normal is not None and math.hypot(*self.normal) == 0:
            raise ValueError("normal: must not be the zero vector")
        return self


DEFAULT_FILTER_UPR = 50  # ISO 12181-2's usual roundness cut-off on a CMM (and a cylinder's round)
DEFAULT_FILTER_CUTOFF_MM = 2.5  # a cylindricity's cut-off along its axis (ISO 12780-2's series)
FEATURE_GEOMETRIES = {
    "diameter": ("circle", "cylinder", "sphere"),
    "roundness": ("circle",),
    "cylindricity": ("cylinder",),
    "flatness": ("plane",),
    "sphericity": ("sphere",),
    "cone_angle": ("cone",),
    "depth": ("plane",),
    "position": ("circle", "cylinder", "sphere"),
    "parallelism": ("plane", "cylinder"),
    "perpendicularity": ("plane", "cylinder"),
    "angularity": ("plane", "cylinder"),
    "coaxiality": ("cylinder",),
    "concentricity": ("circle",),
    "circular_runout": ("circle",),
    "total_runout": ("cylinder",),
    "profile_surface": ("surface",),
    "profile_line": ("line",),
    "length": ("ellipse", "slot"),
    "width": ("ellipse", "slot"),
    "symmetry": ("plane",),
}
PAIRS = ("depth", "symmetry")  # features of two opposed faces: region and region_to
SECTIONS = ("circle", "ellipse", "slot")  # geometries fitted in a z section (x-y)
PROFILES = ("profile_surface", "profile_line")  # judged against the nominal model
ORIENTATIONS = ("parallelism", "perpendicularity", "angularity")  # ISO 1101: to one datum
# characteristics toleranced against a datum axis (ISO 1101 location and run-out)
TO_AXIS = ("coaxiality", "concentricity", "circular_runout", "total_runout")
DIAMETER_ZONES = ("position", "coaxiality", "concentricity")  # a ⌀t zone: tol_diameter_mm
# what a datum feature's element is (ISO 5459): a plane, an axis (a cylinder's; a circle's,
# vertical through its centre, as its section is a horizontal one) or a point (a sphere's centre)
DATUM_ELEMENTS = {"plane": "plane", "cylinder": "axis", "circle": "axis", "sphere": "point"}
DatumLabel = Annotated[str, Field(pattern=r"^[A-Z][A-Z0-9]{0,3}$")]
# what a feature is fitted to; a profile's "surface" or "line": the nominal's, placed by a best fit
Geometry = Literal[
    "circle", "cylinder", "sphere", "plane", "cone", "surface", "line", "ellipse", "slot"
]


class FeatureSection(Section):
    """One value to measure, its nominal and its tolerance."""

    name: str = Field(description="Feature label in the report.")
    type: Literal[
        "diameter",
        "roundness",
        "cylindricity",
        "flatness",
        "sphericity",
        "cone_angle",
        "depth",
        "position",
        "parallelism",
        "perpendicularity",
        "angularity",
        "coaxiality",
        "concentricity",
        "circular_runout",
        "total_runout",
        "profile_surface",
        "profile_line",
        "length",
        "width",
        "symmetry",
    ] = Field(description="What is measured (ISO 1101's word for a geometrical tolerance).")
    geometry: Geometry | None = Field(
        None, description="Geometry fitted; defaults to the first one the type allows."
    )
    method: Literal["lsq", "min_zone", "min_circumscribed", "max_inscribed"] = Field(
        "lsq", description="Fit criterion."
    )
    nominal_mm: Annotated[float, Strict(), Field(ge=-10000, le=10000)] | None = Field(
        None, description="Nominal value (mm); form features default to 0."
    )
    nominal_deg: Annotated[float, Strict(), Field(ge=0, le=180)] | None = Field(
        None,
        description="Nominal value of cone_angle; angularity: angle to the datum (deg).",
    )
    nominal_position_mm: Point | None = Field(
        None,
        description="Nominal centre for position (mm): in the frame of its datums where it names "
        "them, else in its alignment's, else the cell's.",
    )
    datum: DatumLabel | None = Field(
        None,
        description="This feature is the datum feature of this label (ISO 5459: A, B, C, …); its "
        "element (plane, axis or point) is fitted by least squares.",
    )
    datums: Annotated[list[DatumLabel], Field(min_length=1, max_length=3)] | None = Field(
        None,
        description="The datums a geometrical tolerance refers to, primary first (labels given "
        "by features' datum key): one for an orientation, coaxiality, concentricity or run-out, "
        "up to three (a datum reference frame) for a position.",
    )
    alignment: str | None = Field(
        None,
        description="The [[alignments]] entry whose coordinate system the fitted element (and a "
        "position's nominal, without datums) is given in; none: the cell's frame.",
    )
    tol_plus_mm: Tolerance | None = Field(None, description="Upper tolerance (mm).")
    tol_diameter_mm: Tolerance | None = Field(
        None,
        description="Position: the diameter of its tolerance zone (mm), ⌀t as ISO 1101 and ASME "
        "Y14.5 give it; the value is 2 × the centre's distance from its nominal.",
    )
    tol_minus_mm: Annotated[float, Strict(), Field(ge=0, le=100)] | None = Field(
        None, description="Lower tolerance, as a magnitude (mm)."
    )
    material_condition: Literal["none", "mmc", "lmc"] = Field(
        "none",
        description="Position: the material condition its tolerance applies at (ISO 2692: Ⓜ, "
        "Ⓛ): the zone grows by how far the size fitted to its points departs from the maximum "
        "(least) material size of its size_feature.",
    )
    size_feature: str | None = Field(
        None,
        description="Position at MMC or LMC: the name of the diameter feature whose nominal and "
        "tolerances give the sizes (a bore's maximum material size is its smallest).",
    )
    tol_plus_deg: Tolerance | None = Field(None, description="Upper tolerance of cone_angle (deg).")
    tol_minus_deg: Annotated[float, Strict(), Field(ge=0, le=100)] | None = Field(
        None, description="Lower tolerance of cone_angle (deg)."
    )
    region: RegionSection = Field(default_factory=RegionSection)
    region_to: RegionSection | None = Field(
        None,
        description="Second region: a depth's second plane, a symmetry's opposed face.",
    )
    filter_upr: Annotated[int, Strict(), Field(ge=0, le=1500)] | None = Field(
        None,
        description="Roundness and cylindricity: the Gaussian filter's cut-off round the "
        "feature in undulations per revolution (ISO 12181-2, ISO 12180-2, ISO 16610-21/-61); "
        "none: 50 UPR, 0: unfiltered round it.",
    )
    filter_cutoff_mm: Annotated[float, Strict(), Field(ge=0, le=1000)] | None = Field(
        None,
        description="Cylindricity: the Gaussian filter's cut-off along the axis (mm, ISO 12180-2, "
        "ISO 16610-61); none: 2.5 mm, 0: unfiltered along it.",
    )
    section_z_mm: Coord | None = Field(
        None,
        description="Circle features: the height of the section plane (mm); the region's points "
        "are carried to it along their tangent planes, so a band across a sloped flank is not "
        "widened by its height times the slope.",
    )

    @model_validator(mode="after")
    def _check(self) -> FeatureSection:
        allowed = FEATURE_GEOMETRIES[self.type]
        if self.geometry is not None and self.geometry not in allowed:
            raise ValueError(
                f"geometry: {self.geometry!r} does not fit type {self.type!r} (expected "
                f"{' or '.join(allowed)})"
            )
        angular = self.type == "cone_angle"
        given = {
            k
            for k in (
                "nominal_mm",
                "nominal_deg",
                "nominal_position_mm",
                "tol_plus_mm",
                "tol_minus_mm",
                "tol_plus_deg",
                "tol_minus_deg",
                "tol_diameter_mm",
            )
            if getattr(self, k) is not None
        }
        wrong = {k for k in given if k.endswith("_deg") != angular}
        if self.type == "position":
            if self.tol_plus_mm is not None:  # a job file from before the ⌀ zone
                raise ValueError(
                    f"tol_plus_mm: a position's tolerance is the diameter of its zone (ISO 1101: "
                    f"⌀t) — write tol_diameter_mm; tol_plus_mm = {self.tol_plus_mm:g} was a "
                    f"radius here before, the zone tol_diameter_mm = {2 * self.tol_plus_mm:g}"
                )
            wrong = {k for k in given if k not in ("nominal_position_mm", "tol_diameter_mm")}
        elif self.type in PROFILES:
            wrong = given - {"tol_plus_mm"}
        elif self.geometrical:
            keys = {"tol_plus_mm", "tol_diameter_mm"} if self.type in ORIENTATIONS else set()
            keys |= {"tol_diameter_mm"} if self.type in DIAMETER_ZONES else set()
            runout = self.type in ("circular_runout", "total_runout", "symmetry")
            keys |= {"tol_plus_mm"} if runout else set()
            keys |= {"nominal_deg"} if self.type == "angularity" else set()
            wrong = given - keys
        else:
            wrong |= {k for k in ("nominal_position_mm", "tol_diameter_mm") if k in given}
        if wrong:
            raise ValueError(f"{sorted(wrong)[0]}: does not apply to type {self.type!r}")
        if self.type in ORIENTATIONS:
            if self.tol_plus_mm is not None and self.tol_diameter_mm is not None:
                raise ValueError(
                    "tol_diameter_mm: give one zone, tol_plus_mm (between two planes) or "
                    "tol_diameter_mm (a cylinder ⌀t about an axis's nominal direction)"
                )
            if self.tol_diameter_mm is not None and self.fit_geometry == "plane":
                raise ValueError(
                    f"tol_diameter_mm: a plane's {self.type} zone lies between two planes "
                    "(ISO 1101): write tol_plus_mm"
                )
        if not given & {"tol_plus_mm", "tol_plus_deg", "tol_diameter_mm"}:
            raise ValueError(
                "a tolerance is required (tol_plus_mm; tol_plus_deg for cone_angle; "
                "tol_diameter_mm for position, coaxiality and concentricity, or an axis's "
                "orientation in a ⌀ zone)"
            )
        needs_nominal = {
            "diameter": "nominal_mm",
            "depth": "nominal_mm",
            "cone_angle": "nominal_deg",
            "position": "nominal_position_mm",
            "angularity": "nominal_deg",
            "length": "nominal_mm",
            "width": "nominal_mm",
        }
        key = needs_nominal.get(self.type)
        if key is not None and key not in given:
            raise ValueError(f"{key}: required for type {self.type!r}")
        if self.geometrical:
            if not self.datums:
                raise ValueError(
                    f"datums: required for type {self.type!r} (the label of the datum it refers "
                    'to, e.g. datums = ["A"])'
                )
            if len(self.datums) > 1:
                raise ValueError(
                    f"datums: {self.type} refers to one datum here (got {len(self.datums)}: "
                    f"{', '.join(self.datums)})"
                )
        elif self.datums is not None and self.type != "position":
            raise ValueError(f"datums: does not apply to type {self.type!r}")
        if self.material_condition != "none" and self.type != "position":
            raise ValueError(f"material_condition: applies to position (not {self.type!r})")
        if (self.material_condition != "none") != (self.size_feature is not None):
            raise ValueError(
                "size_feature: a position at MMC or LMC names the diameter feature that gives its "
                "sizes (and material_condition without one is RFS)"
            )
        if self.datums is not None and len(set(self.datums)) != len(self.datums):
            raise ValueError(f"datums: a datum named twice ({', '.join(self.datums)})")
        if self.datum is not None:
            if self.type in PROFILES or self.fit_geometry not in DATUM_ELEMENTS:
                raise ValueError(
                    f"datum: a datum feature is a plane (a depth's two faces: their centre "
                    f"plane), circle, cylinder or sphere (this one is a {self.type} of a "
                    f"{self.fit_geometry})"
                )
            if self.datums is not None and self.datum in self.datums:
                raise ValueError(f"datums: a feature cannot refer to its own datum {self.datum}")
        if self.filter_upr is not None and self.type not in ("roundness", "cylindricity"):
            raise ValueError(
                "filter_upr: applies to roundness and cylindricity only (this feature is "
                f"{self.type!r})"
            )
        if self.filter_cutoff_mm is not None and self.type != "cylindricity":
            raise ValueError(
                f"filter_cutoff_mm: applies to cylindricity only (this feature is {self.type!r})"
            )
        if self.type in PAIRS and self.region_to is None:
            raise ValueError(f"region_to: required for type {self.type!r} (the opposed face)")
        if self.region_to is not None and self.type not in PAIRS:
            raise ValueError(
                f"region_to: the opposed face of a depth or a symmetry; this feature's type is "
                f"{self.type!r}, which has one region"
            )
        if self.fit_geometry in ("ellipse", "slot") and self.method != "lsq":
            raise ValueError(
                f"method: an {self.fit_geometry} is fitted by least squares here (got "
                f"{self.method!r})"
            )
        if self.type == "profile_line" and self.section_z_mm is None:
            raise ValueError("section_z_mm: required for type 'profile_line' (its section plane)")
        if self.section_z_mm is not None:
            if self.fit_geometry not in (*SECTIONS, "line"):
                raise ValueError(
                    "section_z_mm: applies to circle, ellipse and slot features and profile_line "
                    f"only (this one fits a {self.fit_geometry})"
                )
            lo, hi = self.region.z_min_mm, self.region.z_max_mm
            if (lo is not None and self.section_z_mm < lo) or (
                hi is not None and self.section_z_mm > hi
            ):
                raise ValueError(
                    f"section_z_mm: must lie in the region's z band [{lo}, {hi}] (got "
                    f"{self.section_z_mm})"
                )
        return self

    @property
    def fit_geometry(self) -> str:
        return self.geometry or FEATURE_GEOMETRIES[self.type][0]

    @property
    def geometrical(self) -> bool:
        """Whether this is a geometrical tolerance to datums (orientation, coaxiality,
        concentricity, run-out, symmetry) whose value is a zone's width from 0."""
        return self.type in (*ORIENTATIONS, *TO_AXIS, "symmetry")

    @property
    def upr(self) -> int:
        """A roundness's or cylindricity's filter cut-off round it (UPR; 0: unfiltered); 0 for
        any other feature."""
        if self.type not in ("roundness", "cylindricity"):
            return 0
        return DEFAULT_FILTER_UPR if self.filter_upr is None else self.filter_upr

    @property
    def cutoff_mm(self) -> float:
        """A cylindricity's filter cut-off along its axis (mm; 0: unfiltered); 0 for any other."""
        if self.type != "cylindricity":
            return 0.0
        return DEFAULT_FILTER_CUTOFF_MM if self.filter_cutoff_mm is None else self.filter_cutoff_mm

    @property
    def filtered(self) -> bool:
        """Whether the feature's form is judged on a filtered profile or surface."""
        return bool(self.upr or self.cutoff_mm)

    def filter_text(self) -> str:
        """The filter in words, for notes and reports."""
        if self.type == "roundness":
            return (
                f"profile filtered: Gaussian, {self.upr} UPR (ISO 12181-2)"
                if self.upr
                else "raw profile, unfiltered (filter_upr = 0)"
            )
        if self.type != "cylindricity":
            return ""
        if not self.filtered:
            return "raw surface, unfiltered (filter_upr = 0, filter_cutoff_mm = 0)"
        parts = [f"{self.upr} UPR round it" if self.upr else "unfiltered round it"]
        parts.append(f"{self.cutoff_mm:g} mm along it" if self.cutoff_mm else "unfiltered along it")
        return f"surface filtered: Gaussian, {' and '.join(parts)} (ISO 12180-2, ISO 16610-61)"


Dimension = Annotated[float, Strict(), Field(gt=0, le=CELL_REACH_MM)]
GridCount = Annotated[int, Strict(), Field(ge=1, le=100)]
Margin = Annotated[float, Strict(), Field(gt=0, le=100)]


class StepSection(Section):
    """One step of an inspection program: the exploration, or discrete touches."""

    name: str = Field(description="The step's name (progress, run log, trace).")
    type: Literal["explore", "touch"] = Field(
        description="explore: the autonomous ER-GPIS exploration of [part]'s workspace box to "
        "[exploration]'s budget; touch: discrete touches, each approached along its direction "
        "from a standoff until contact, pressed to f_target_n and held."
    )
    points_mm: Annotated[list[Point], Field(min_length=1, max_length=500)] | None = Field(
        None, description="Touch: the nominal surface points to touch (mm)."
    )
    direction: Vec3 | None = Field(
        None,
        description="Touch: the approach direction into the material, for every point (a grid's "
        "too; the grid lies square to it).",
    )
    directions: Annotated[list[Vec3], Field(max_length=500)] | None = Field(
        None, description="Touch: one approach direction per point of points_mm."
    )
    pattern: Literal["grid", "circle"] | None = Field(
        None,
        description="Touch: the points from a pattern instead of points_mm: grid (a rectangle "
        "of grid points square to direction) or circle (count points round an axis, approached "
        "radially).",
    )
    centre_mm: Point | None = Field(None, description="Touch pattern: its centre (mm).")
    size_mm: tuple[Dimension, Dimension] | None = Field(
        None, description="Grid: its sides (mm), along u then v square to direction."
    )
    grid: tuple[GridCount, GridCount] | None = Field(
        None,
        description="Grid: points along u and v (u: the cell's x made square to direction, or "
        "its y when direction is near x; v = direction × u).",
    )
    radius_mm: Dimension | None = Field(None, description="Circle: its radius (mm).")
    count: Annotated[int, Strict(), Field(ge=3, le=500)] | None = Field(
        None, description="Circle: its number of points, evenly spaced."
    )
    axis: Vec3 = Field((0.0, 0.0, 1.0), description="Circle: its axis.")
    side: Literal["inside", "outside"] = Field(
        "inside",
        description="Circle: inside (a bore: approached outward from the axis) or outside (a "
        "boss: approached inward).",
    )
    standoff_mm: Margin = Field(
        3.0, description="Touch: each approach starts this far off the nominal point (mm)."
    )
    search_mm: Margin = Field(
        3.0, description="Touch: how far past the nominal point it searches for contact (mm)."
    )
    dwell_s: Duration = Field(0.3, description="Touch: hold time at each point; its mean (s).")
    retract: Literal["standoff", "clearance"] = Field(
        "standoff",
        description="Touch: between its points, back to the standoff (straight on to the next) "
        "or up to the clearance height.",
    )
    via_mm: Annotated[list[Point], Field(max_length=50)] = Field(
        default_factory=list,
        description="Points the probe passes through, in order, on its way to this step (mm), "
        "after rising to the clearance height.",
    )
    workspace_min_mm: Point | None = Field(
        None, description="Explore: the lower corner of its own box (mm); none: [part]'s."
    )
    workspace_max_mm: Point | None = Field(
        None, description="Explore: the upper corner of its own box (mm); none: [part]'s."
    )
    start_mm: Point | None = Field(
        None, description="Explore: its probe-centre start, in free space (mm); none: [part]'s."
    )
    max_updates: Annotated[int, Strict(), Field(ge=1, le=MAX_UPDATES)] | None = Field(
        None, description="Explore: its ER-GPIS updates; none: [exploration]'s budget."
    )

    @model_validator(mode="after")
    def _check(self) -> StepSection:
        touch_keys = (
            "points_mm",
            "direction",
            "directions",
            "pattern",
            "centre_mm",
            "size_mm",
            "grid",
            "radius_mm",
            "count",
        )
        given = [k for k in touch_keys if getattr(self, k) is not None]
        own = ("workspace_min_mm", "workspace_max_mm", "start_mm", "max_updates")
        if self.type == "explore":
            if given:
                raise ValueError(f"{given[0]}: does not apply to an explore step")
            if (self.workspace_min_mm is None) != (self.workspace_max_mm is None):
                raise ValueError(
                    "workspace_max_mm: give both corners of the step's box, or neither ([part]'s)"
                )
            if self.workspace_min_mm is not None and self.workspace_max_mm is not None:
                for axis, lo, hi in zip(
                    "xyz", self.workspace_min_mm, self.workspace_max_mm, strict=True
                ):
                    if not lo < hi:
                        raise ValueError(
                            f"workspace_max_mm: must be above workspace_min_mm on {axis} "
                            f"({hi} <= {lo})"
                        )
            return self
        for key in own:
            if getattr(self, key) is not None:
                raise ValueError(f"{key}: applies to an explore step only")
        if (self.points_mm is None) == (self.pattern is None):
            raise ValueError("points_mm: give the touch points, or a pattern (grid or circle)")
        if self.points_mm is not None:
            if (self.direction is None) == (self.directions is None):
                raise ValueError("direction: give one approach direction, or directions per point")
            if self.directions is not None and len(self.directions) != len(self.points_mm):
                raise ValueError(
                    f"directions: one per point ({len(self.directions)} for "
                    f"{len(self.points_mm)} points)"
                )
        need = {
            "grid": ("centre_mm", "size_mm", "grid", "direction"),
            "circle": ("centre_mm", "radius_mm", "count"),
        }
        if self.pattern is not None:
            for key in need[self.pattern]:
                if getattr(self, key) is None:
                    raise ValueError(f"{key}: required for a {self.pattern} pattern")
            wrong = {
                "grid": ("radius_mm", "count", "directions"),
                "circle": ("size_mm", "grid", "direction", "directions"),
            }[self.pattern]
            for key in wrong:
                if getattr(self, key) is not None:
                    raise ValueError(f"{key}: does not apply to a {self.pattern} pattern")
        for key in ("direction", "axis"):
            v = getattr(self, key)
            if v is not None and math.hypot(*v) == 0:
                raise ValueError(f"{key}: must not be the zero vector")
        for i, v in enumerate(self.directions or ()):
            if math.hypot(*v) == 0:
                raise ValueError(f"directions[{i}]: must not be the zero vector")
        return self

    def touches(self) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
        """A touch step's (nominal point, unit approach direction) pairs, in order (mm)."""

        def unit(v) -> tuple[float, float, float]:
            n = math.hypot(*v)
            return (v[0] / n, v[1] / n, v[2] / n)

        def add(a, b, k=1.0):
            return tuple(x + k * y for x, y in zip(a, b, strict=True))

        def cross(a, b):
            return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])

        def square_basis(d):
            e = (1.0, 0.0, 0.0) if abs(d[0]) < 0.9 else (0.0, 1.0, 0.0)
            dot = sum(x * y for x, y in zip(e, d, strict=True))
            u = unit(add(e, d, -dot))
            return u, cross(d, u)

        if self.points_mm is not None:
            if self.directions is not None:
                dirs = list(self.directions)
            else:
                assert self.direction is not None, "the validator requires one of them"
                dirs = [self.direction] * len(self.points_mm)
            return [(p, unit(d)) for p, d in zip(self.points_mm, dirs, strict=True)]
        assert self.centre_mm is not None
        out = []
        if self.pattern == "grid":
            assert self.direction is not None and self.size_mm is not None and self.grid
            d = unit(self.direction)
            u, v = square_basis(d)
            for i in range(self.grid[0]):
                for j in range(self.grid[1]):
                    a = (i / (self.grid[0] - 1) - 0.5) * self.size_mm[0] if self.grid[0] > 1 else 0
                    b = (j / (self.grid[1] - 1) - 0.5) * self.size_mm[1] if self.grid[1] > 1 else 0
                    out.append((add(add(self.centre_mm, u, a), v, b), d))
            return out
        assert self.radius_mm is not None and self.count is not None
        axis = unit(self.axis)
        u, v = square_basis(axis)
        outward = 1.0 if self.side == "inside" else -1.0
        for k in range(self.count):
            t = 2 * math.pi * k / self.count
            radial = add(tuple(math.cos(t) * x for x in u), tuple(math.sin(t) * x for x in v))
            out.append(
                (
                    add(self.centre_mm, radial, self.radius_mm),
                    unit(tuple(outward * x for x in radial)),
                )
            )
        return out


GLOBAL_START = "global"  # a best fit's start: a global registration, not an earlier alignment


class AlignmentSection(Section):
    """A part coordinate system from datum features, the 3-2-1 construction (ISO 5459)."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", max_length=40)] = Field(
        description="The alignment's name, which features' alignment key gives."
    )
    method: Literal["datums", "best_fit"] = Field(
        "datums",
        description="datums: the 3-2-1 frame of its datums; best_fit: every compensated contact "
        "fitted to [part]'s nominal model (point-to-plane), its frame the nominal's own.",
    )
    datums: Annotated[list[DatumLabel], Field(max_length=3)] = Field(
        default_factory=list,
        description="Its datums, primary first (method datums): the primary's plane (or axis) "
        "gives z, the next that fixes a direction gives x, and each fixes the origin's "
        "coordinates it can.",
    )
    start: str | None = Field(
        None,
        description="Best fit: start from this earlier datums alignment, placed in the nominal "
        'at start_pose_mm_deg, or from "global", a global registration (surface features '
        "matched by RANSAC), instead of where the nominal stands (a part set down anywhere).",
    )
    start_pose_mm_deg: tuple[Coord, Coord, Coord, Coord, Coord, Coord] = Field(
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        description="Best fit from start: where that alignment's frame lies in the nominal's "
        "coordinates, [x, y, z, rx, ry, rz] (mm, deg, as pose_mm_deg): its origin and turn.",
    )
    locked: list[Literal["x", "y", "z", "rx", "ry", "rz"]] = Field(
        default_factory=list,
        description="Best fit: degrees of freedom held where the nominal stands (about and "
        "along the nominal's own axes), e.g. rz for a part turned symmetric about z.",
    )

    @model_validator(mode="after")
    def _check(self) -> AlignmentSection:
        if self.name == GLOBAL_START:
            raise ValueError(
                f"name: {GLOBAL_START!r} is a best fit's start from a global registration; "
                "name the alignment otherwise"
            )
        if len(set(self.datums)) != len(self.datums):
            raise ValueError(f"datums: a datum named twice ({', '.join(self.datums)})")
        if self.method == "datums" and not self.datums:
            raise ValueError("datums: required for method 'datums' (primary first)")
        if self.method == "best_fit" and self.datums:
            raise ValueError("datums: a best fit uses every contact, not datums (method 'datums')")
        if self.locked and self.method != "best_fit":
            raise ValueError("locked: applies to method 'best_fit'")
        if self.start is not None and self.method != "best_fit":
            raise ValueError("start: applies to method 'best_fit'")
        if len(self.locked) >= 6:
            raise ValueError("locked: every degree of freedom held leaves nothing to fit")
        return self


def frame_fixes(kinds: list[str]) -> set[str]:
    """What a datum reference frame of datum elements of these kinds ("plane", "axis", "point",
    primary first) fixes, as `measure.datums.datum_frame` builds it: "x", "y", "z", "rotation"
    (about z); a plane after an axis primary taken to lie across it (a flange's face)."""
    if not kinds or kinds[0] == "point":
        return set()
    fixed = {"z"} if kinds[0] == "plane" else {"x", "y"}
    for kind in kinds[1:]:
        if kind == "plane":
            if kinds[0] == "axis" and "z" not in fixed:
                fixed.add("z")
            elif "rotation" not in fixed:
                fixed |= {"rotation", "x"}
            else:
                fixed.add("y" if "x" in fixed else "x")
        else:
            if "x" not in fixed:
                fixed |= {"x", "y"}
            elif "rotation" not in fixed:
                fixed.add("rotation")
            else:
                fixed.add("y")
    return fixed


class ReportSection(Section):
    """Which report files a run writes, and their title."""

    formats: list[Literal["html", "pdf"]] = Field(
        ["html", "pdf"], description="Report files to write."
    )
    title: str | None = Field(None, description="Report title; default: the job name.")
    exports: list[Literal["qif", "dfq", "csv"]] = Field(
        default_factory=list,
        description="Exports written with every run, into its directory: qif (results.qif, QIF "
        "3.0 results), dfq (results.dfq, Q-DAS AQDEF), csv (features.csv); the same as "
        "`metrology export` writes later.",
    )
    deviation_scale_mm: Annotated[float, Strict(), Field(gt=0, le=100)] | None = Field(
        None,
        description="The deviation map's colour scale, ± this (mm); none: the tightest tolerance "
        "of the job's features (the 99th percentile of the deviations when there is none).",
    )


class CalibrateSection(Section):
    """Parameters of the calibration routines (`metrology calibrate probe|ft JOB`)."""

    artefact: str | None = Field(
        None, description="Reference-sphere artefact file (TOML), relative to the job."
    )
    dwell_s: Duration = Field(
        10.0, description="Hold time at each probing point; the mean is recorded (s)."
    )
    standoff_mm: Annotated[float, Strict(), Field(ge=0.5, le=100)] = Field(
        5.0, description="Start of each touch, this far off the expected surface (mm)."
    )
    orientations: Annotated[int, Strict(), Field(ge=6, le=200)] = Field(
        12, description="Tool orientations held for F/T calibration (at least 6)."
    )
    ft_dwell_s: Duration = Field(
        1.0, description="Hold time per orientation for F/T calibration (s)."
    )
    tilt_deg: Annotated[float, Strict(), Field(gt=0, le=90)] = Field(
        60.0, description="Largest tilt of the tool from straight down for F/T calibration (deg)."
    )
    sphere_positions_mm: Annotated[list[Point], Field(max_length=50)] | None = Field(
        None,
        description="Arm calibration: approximate centres of the reference sphere's placements "
        "(mm); none: the artefact's centre only.",
    )
    arm_tilt_deg: Annotated[float, Strict(), Field(ge=0, le=45)] = Field(
        20.0, description="Arm calibration: tilt of the tool in the tilted orientations (deg)."
    )
    arm_dwell_s: Duration = Field(1.0, description="Arm calibration: hold time at each touch (s).")
    mpe_p_form_mm: Annotated[float, Strict(), Field(gt=0, le=10)] | None = Field(
        None,
        description="Probe qualification's acceptance: the MPE of P_Form.Sph.1x25 (mm); none: "
        "the probe file's.",
    )
    mpe_p_size_mm: Annotated[float, Strict(), Field(gt=0, le=10)] | None = Field(
        None,
        description="Probe qualification's acceptance: the MPE of |P_Size.Sph.1x25| (mm); none: "
        "the probe file's.",
    )


class CalibrationSection(Section):
    """Where the calibration records are, and how old or missing they may be."""

    directory: str | None = Field(
        None,
        description="Folder of calibration records, relative to the job file; none: use no "
        "records.",
    )
    max_age_days: Annotated[float, Strict(), Field(gt=0, le=3650)] = Field(
        30.0, description="Warn (or refuse) when the newest record is older (days)."
    )
    require: Flag = Field(False, description="Refuse to run without a valid, recent probe record.")


class Artefact(Section):
    """A reference-sphere artefact file (calibration/*.toml)."""

    name: str = Field(description="Artefact name.")
    serial: str = Field(description="Serial number on its certificate.")
    certified_diameter_mm: Annotated[float, Strict(), Field(gt=0, le=500)] = Field(
        description="Calibrated diameter (mm)."
    )
    diameter_uncertainty_mm: Annotated[float, Strict(), Field(ge=0, le=1)] = Field(
        0.0, description="Expanded uncertainty of the diameter (mm)."
    )
    centre_mm: Point = Field(description="Approximate centre in the cell's frame (mm).")


class Probe(Section):
    """A probe definition file (probes/*.toml)."""

    name: str = Field(description="Probe name.")
    tip_radius_mm: Annotated[float, Strict(), Field(ge=0.1, le=25)] = Field(
        description="Nominal radius of the spherical tip (mm)."
    )
    stylus_length_mm: Annotated[float, Strict(), Field(gt=0, le=1000)] = Field(
        description="From the F/T sensor origin to the tip centre (mm)."
    )
    stiffness_n_mm: Annotated[float, Strict(), Field(ge=0.01, le=1e5)] = Field(
        description="Contact stiffness of tip + stylus + sensor (N/mm)."
    )
    mass_kg: Annotated[float, Strict(), Field(ge=0, le=10)] = Field(
        description="Mass carried by the sensor: stylus, tip, adapter (kg)."
    )
    com_mm: tuple[Coord, Coord, Coord] = Field(
        description="Centre of mass in the sensor frame (mm)."
    )
    sensor: str = Field("", description="F/T sensor model.")
    force_range_n: Annotated[float, Strict(), Field(gt=0, le=10000)] = Field(
        200.0, description="Sensor force range (N)."
    )
    mpe_p_form_mm: Annotated[float, Strict(), Field(gt=0, le=10)] | None = Field(
        None, description="ISO 10360-5 MPE of P_Form.Sph.1x25, the probing form error (mm)."
    )
    mpe_p_size_mm: Annotated[float, Strict(), Field(gt=0, le=10)] | None = Field(
        None, description="ISO 10360-5 MPE of |P_Size.Sph.1x25|, the probing size error (mm)."
    )


class IdentifySection(Section):
    """Which part is this (seeds 001, 002): the explored part against a library of nominal
    meshes, by a sequential Bayesian classifier over per-stroke features."""

    library: str | None = Field(
        None,
        description="A directory of candidate parts, relative to the job file: every STL, PLY or "
        "OBJ file in it (mm, in its own frame; its name the file's stem), and the parts its "
        "library.toml lists ([[parts]]: a mesh or a benchmark generator, a scale, and the "
        "friction the part is known to have).",
    )
    benchmark_parts: Flag = Field(
        True,
        description="The eight benchmark parts (OBJ.1-OBJ.8 at their defaults) are candidates.",
    )
    every_updates: Annotated[int, Strict(), Field(ge=1, le=1000)] = Field(
        10,
        description="The posterior is updated every this many ER-GPIS updates (and once at the "
        "end).",
    )
    stop_at_posterior: Annotated[float, Strict(), Field(ge=0.5, le=0.999999)] | None = Field(
        None,
        description="Stop exploring once one candidate's posterior reaches this at two updates "
        "of the posterior in a row; none: explore the whole budget.",
    )
    min_strokes: Annotated[int, Strict(), Field(ge=1, le=100000)] = Field(
        10,
        description="stop_at_posterior stops the exploration only once this many strokes are "
        "in (a few strokes fit several parts).",
    )
    upright: Flag = Field(
        True,
        description="The part stands upright on the cell's table: candidates are posed by "
        "moves and turns about the vertical only; false: any turn.",
    )
    fit_sd_mm: Annotated[float, Strict(), Field(gt=0, le=10)] = Field(
        0.05,
        description="A stroke's fitting error on the right part: the half-normal scale its RMS "
        "distance from the posed candidate is judged by (mm).",
    )
    friction_sd: Annotated[float, Strict(), Field(gt=0, le=1)] = Field(
        0.05, description="A stroke's mean friction's spread about its part's friction."
    )


class LibraryPart(Section):
    """One candidate of an identification library (library.toml's [[parts]])."""

    name: Annotated[str, Field(min_length=1, max_length=80)] = Field(
        description="The candidate's name, as the report gives it."
    )
    mesh: str | None = Field(
        None, description="Its nominal mesh (STL/PLY/OBJ, mm), relative to library.toml."
    )
    generator: str | None = Field(None, description="A benchmark part's name instead of a mesh.")
    params: dict[str, Number] = Field(
        default_factory=dict, description="The generator's parameters overriding its defaults."
    )
    scale: Annotated[float, Strict(), Field(gt=0.01, le=100)] = Field(
        1.0, description="The mesh scaled by this about its own origin."
    )
    friction: Annotated[float, Strict(), Field(ge=0, le=2)] | None = Field(
        None, description="The part's Coulomb friction against the probe, where known."
    )
    friction_sd: Annotated[float, Strict(), Field(ge=0, le=1)] | None = Field(
        None,
        description="The spread of the friction along a stroke on it (seed 002's roughness "
        "proxy), where known; used only when every candidate gives it.",
    )

    @model_validator(mode="after")
    def _check(self) -> LibraryPart:
        if (self.mesh is None) == (self.generator is None):
            raise ValueError(
                "give exactly one of 'mesh' (a file) or 'generator' (a benchmark part)"
            )
        if self.generator is not None and self.generator not in PARTS:
            names = ", ".join(sorted(PARTS))
            raise ValueError(
                f"generator: unknown part {self.generator!r} (expected one of {names})"
            )
        if self.params and self.generator is None:
            raise ValueError("params: only applies with 'generator'")
        return self


class Library(Section):
    """An identification library's index (library.toml)."""

    parts: Annotated[list[LibraryPart], Field(max_length=500)] = Field(
        default_factory=list, description="The candidates it lists ([[parts]])."
    )


class Job(Section):
    """A whole job file."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", max_length=80)] = Field(
        description="Job name; also the run folder name (letters, digits, _ . -)."
    )
    seed: Annotated[int, Strict(), Field(ge=0, lt=2**63)] = Field(
        0, description="Seed of every random stream."
    )
    operator: str = Field("", description="Who ran the job (report header).")
    part_serial: str = Field(
        "", description="Serial number of the part (report, results database)."
    )
    temperature_c: Annotated[float, Strict(), Field(ge=-50, le=150)] | None = Field(
        None, description="Part temperature, if measured (°C)."
    )
    drawing_number: str = Field("", description="The part's drawing number (report header).")
    drawing_revision: str = Field("", description="The drawing's revision (report header).")
    part: PartSection
    probe: ProbeSection
    cell: CellSection = Field(default_factory=CellSection)
    motion: MotionSection = Field(default_factory=MotionSection)
    exploration: ExplorationSection = Field(default_factory=ExplorationSection)
    gpis: GpisSection = Field(default_factory=GpisSection)
    surface: SurfaceSection = Field(default_factory=SurfaceSection)
    measure: MeasureSection = Field(default_factory=MeasureSection)
    steps: Annotated[list[StepSection], Field(max_length=50)] = Field(
        default_factory=list,
        description="The inspection program's steps, in order: [[steps]] tables (none: one "
        "explore step, the job as it reads).",
    )
    alignments: Annotated[list[AlignmentSection], Field(max_length=20)] = Field(
        default_factory=list,
        description="Part coordinate systems (3-2-1 from datum features), which features name.",
    )
    features: Annotated[list[FeatureSection], Field(max_length=MAX_FEATURES)] = Field(
        default_factory=list
    )
    report: ReportSection = Field(default_factory=ReportSection)
    calibration: CalibrationSection = Field(default_factory=CalibrationSection)
    calibrate: CalibrateSection = Field(default_factory=CalibrateSection)
    identify: IdentifySection | None = Field(
        None, description="Identify the part against a library ([identify]); none: not asked."
    )

    _source: Path | None = PrivateAttr(None)
    _probe: Probe | None = PrivateAttr(None)

    @property
    def source(self) -> Path | None:
        """The job file this job was loaded from."""
        return self._source

    def bound(self, source: Path | None, probe: Probe) -> Job:
        """This job tied to the file it was read from and its loaded probe (what load_job
        returns)."""
        job = self.model_copy()
        job._source, job._probe = source, probe
        return job

    @property
    def probe_spec(self) -> Probe:
        if self._probe is None:
            raise JobError("job has no loaded probe; use load_job()")
        return self._probe

    @model_validator(mode="after")
    def _check(self) -> Job:
        if self.exploration.f_target_n >= self.motion.force_limit_n:
            raise ValueError(
                f"exploration.f_target_n: must be below motion.force_limit_n "
                f"({self.exploration.f_target_n:g} >= {self.motion.force_limit_n:g})"
            )
        arm_time = (
            self.update_budget * self.exploration.steps_per_update / (self.motion.planning_rate_hz)
        )
        if arm_time > MAX_ARM_TIME_S:
            raise ValueError(
                f"exploration.steps_per_update: the job asks for {arm_time:,.0f} s of arm time "
                f"({self.update_budget} updates × {self.exploration.steps_per_update} steps at "
                f"{self.motion.planning_rate_hz:g} Hz; at most {MAX_ARM_TIME_S:,.0f} s)"
            )
        lo, hi = self.part.workspace_min_mm, self.part.workspace_max_mm
        step = self.gpis.grid_resolution_mm
        cells = math.prod((h - lo_) / step + 1 for lo_, h in zip(lo, hi, strict=True))
        if cells > MAX_GRID_CELLS:
            raise ValueError(
                f"gpis.grid_resolution_mm: the extraction grid over the workspace would have "
                f"{cells:,.0f} cells at {step:g} mm (at most {MAX_GRID_CELLS:,}): coarsen it or "
                "shrink the workspace box"
            )
        self._check_datums()
        if self.steps:
            explores = [i for i, step in enumerate(self.steps) if step.type == "explore"]
            if not explores:
                raise ValueError(
                    "steps: a program explores at least once here (no explore step): the "
                    "measured surface is the explorations'"
                )
            for i in explores:
                box_lo, box_hi = self.explore_box(self.steps[i])
                begin = self.explore_start(self.steps[i])
                for axis, a, p, b in zip("xyz", box_lo, begin, box_hi, strict=True):
                    if not a <= p <= b:
                        raise ValueError(
                            f"steps[{i}].start_mm: lies outside the step's box on {axis} ({p} not "
                            f"in [{a}, {b}])"
                        )
            names = [step.name for step in self.steps]
            for i, name in enumerate(names):
                if name in names[:i]:
                    raise ValueError(f"steps[{i}].name: {name!r} names two steps")
        return self

    @property
    def program(self) -> list[StepSection]:
        """The steps run in order: [[steps]], or the one explore step of a job without them."""
        return self.steps or [StepSection(name="explore", type="explore")]

    def clearance_z(self) -> float:
        """The height moves between steps rise to (mm): [motion] clearance_z_mm, or
        CLEARANCE_MM above the highest of the workspace box, the start, every touch's standoff
        and every via point."""
        if self.motion.clearance_z_mm is not None:
            return self.motion.clearance_z_mm
        return max(p[2] for p in self._program_points()) + CLEARANCE_MM

    def reach_box(self) -> tuple[list[float], list[float]]:
        """The box round everywhere the program takes the probe (mm): the workspace box, the
        touches' standoffs and search ends, the via points and the clearance height."""
        points = self._program_points()
        points.append((*self.part.start_mm[:2], self.clearance_z()))
        lo = [min(p[i] for p in points) for i in range(3)]
        hi = [max(p[i] for p in points) for i in range(3)]
        return lo, hi

    def explore_box(self, step: StepSection) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """An explore step's box (mm): its own, or [part]'s."""
        if step.workspace_min_mm is not None and step.workspace_max_mm is not None:
            return tuple(step.workspace_min_mm), tuple(step.workspace_max_mm)
        return tuple(self.part.workspace_min_mm), tuple(self.part.workspace_max_mm)

    def explore_start(self, step: StepSection) -> tuple[float, ...]:
        """An explore step's start (mm): its own, or [part]'s."""
        return tuple(step.start_mm if step.start_mm is not None else self.part.start_mm)

    def explore_budget(self, step: StepSection) -> int:
        """An explore step's ER-GPIS updates: its own, or [exploration]'s budget."""
        return step.max_updates if step.max_updates is not None else self.update_budget

    def explore_boxes(self) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
        """Every explore step's box, each once, in the program's order."""
        out: list[tuple[tuple[float, ...], tuple[float, ...]]] = []
        for step in self.program:
            if step.type == "explore" and self.explore_box(step) not in out:
                out.append(self.explore_box(step))
        return out

    def _program_points(self) -> list[tuple[float, ...]]:
        r = self.probe_spec.tip_radius_mm
        points: list[tuple[float, ...]] = [
            tuple(self.part.workspace_min_mm),
            tuple(self.part.workspace_max_mm),
            tuple(self.part.start_mm),
        ]
        for step in self.program:
            points += [tuple(v) for v in step.via_mm]
            if step.type == "explore":
                points += [*self.explore_box(step), self.explore_start(step)]
                continue
            for p, u in step.touches():
                for reach in (-(r + step.standoff_mm), -(r - step.search_mm)):
                    points.append(tuple(a + reach * b for a, b in zip(p, u, strict=True)))
        return points

    @property
    def total_updates(self) -> int:
        """The ER-GPIS updates a complete run makes: each explore step's budget and one per
        touch step (its touches join the model together)."""
        return sum(
            self.explore_budget(step) if step.type == "explore" else 1 for step in self.program
        )

    def datum_feature(self, label: str) -> FeatureSection:
        """The feature that is datum `label`."""
        for feature in self.features:
            if feature.datum == label:
                return feature
        raise KeyError(label)

    def alignment_named(self, name: str) -> AlignmentSection:
        for alignment in self.alignments:
            if alignment.name == name:
                return alignment
        raise KeyError(name)

    def size_limits(self, feature: FeatureSection) -> tuple[float, float] | None:
        """A position's smallest and largest size from its size_feature (mm), or None (RFS)."""
        if feature.size_feature is None:
            return None
        size = next(f for f in self.features if f.name == feature.size_feature)
        assert size.nominal_mm is not None and size.tol_plus_mm is not None
        assert size.tol_minus_mm is not None
        return size.nominal_mm - size.tol_minus_mm, size.nominal_mm + size.tol_plus_mm

    def datums_of(self, feature: FeatureSection) -> list[FeatureSection]:
        """The datum features a feature refers to, primary first: its datums; for a position
        without them, its alignment's (its nominal is in that frame)."""
        labels = feature.datums
        if labels is None and feature.type == "position" and feature.alignment is not None:
            labels = self.alignment_named(feature.alignment).datums
        return [self.datum_feature(label) for label in labels or ()]

    def _check_datums(self) -> None:
        """Datum labels given once, every datum and alignment a feature names defined, and each
        datum of the kind its use needs (ISO 5459, ISO 1101)."""
        given: dict[str, int] = {}
        for i, feature in enumerate(self.features):
            if feature.datum is None:
                continue
            if feature.datum in given:
                j = given[feature.datum]
                raise ValueError(
                    f"features[{i}].datum: datum {feature.datum} is given twice (features[{j}] "
                    f"{self.features[j].name!r} is datum {feature.datum} too)"
                )
            given[feature.datum] = i
        known = ", ".join(sorted(given)) or "none"
        names = [a.name for a in self.alignments]
        if len(set(names)) != len(names):
            raise ValueError("alignments: an alignment name is given twice")

        def kinds(key: str, labels: list[str]) -> list[str]:
            for label in labels:
                if label not in given:
                    raise ValueError(
                        f"{key}: no feature is datum {label} (datum features: {known})"
                    )
            return [DATUM_ELEMENTS[self.features[given[label]].fit_geometry] for label in labels]

        for i, alignment in enumerate(self.alignments):
            if alignment.method == "best_fit":
                earlier = {a.name: a for a in self.alignments[:i]}
                if alignment.start not in (None, GLOBAL_START) and (
                    alignment.start not in earlier or earlier[alignment.start].method != "datums"
                ):
                    before = [n for n, a in earlier.items() if a.method == "datums"]
                    raise ValueError(
                        f"alignments[{i}].start: {alignment.start!r} is not a datums alignment "
                        f"listed before this one (expected {GLOBAL_START!r} or one of: "
                        f"{', '.join(before) or 'none'})"
                    )
                continue
            found = kinds(f"alignments[{i}].datums", alignment.datums)
            if found[0] == "point":
                raise ValueError(
                    f"alignments[{i}].datums: the primary datum {alignment.datums[0]} is a "
                    "sphere's centre; a primary datum is a plane or an axis"
                )
        by_name = {f.name: f for f in self.features}
        for i, feature in enumerate(self.features):
            key = f"features[{i}]"
            if feature.size_feature is not None:
                size = by_name.get(feature.size_feature)
                if size is None or size.type != "diameter" or size.tol_minus_mm is None:
                    raise ValueError(
                        f"{key}.size_feature: {feature.size_feature!r} is not a diameter feature "
                        "with both tolerances (expected the name of one: its limits give the "
                        "maximum and least material sizes)"
                    )
            if feature.alignment is not None and feature.alignment not in names:
                raise ValueError(
                    f"{key}.alignment: no [[alignments]] entry {feature.alignment!r} (expected "
                    f"one of: {', '.join(names) or 'none defined'})"
                )
            if feature.type in PROFILES:
                if feature.alignment is None or (
                    self.alignment_named(feature.alignment).method != "best_fit"
                ):
                    raise ValueError(
                        f"{key}.alignment: a {feature.type} is judged against the nominal model "
                        "placed by a best-fit alignment: name one ([[alignments]] with method = "
                        '"best_fit")'
                    )
            labels = feature.datums
            if labels is None and feature.type == "position" and feature.alignment is not None:
                labels = self.alignment_named(feature.alignment).datums or None
                if labels is None:
                    raise ValueError(
                        f"{key}.alignment: a position's nominal is in a frame of datums; "
                        f"{feature.alignment!r} is a best fit (name the datums, or a datums "
                        "alignment)"
                    )
            if not labels:
                continue
            source = "datums" if feature.datums is not None else "alignment"
            found = kinds(f"{key}.{source}", labels)
            if feature.type in ORIENTATIONS and found[0] == "point":
                raise ValueError(
                    f"{key}.datums: datum {labels[0]} is a sphere's centre; an orientation "
                    "refers to a plane or an axis"
                )
            if feature.type == "symmetry" and found[0] != "plane":
                raise ValueError(
                    f"{key}.datums: datum {labels[0]} is {'an' if found[0] == 'axis' else 'a'} "
                    f"{found[0]}; a symmetry refers to a "
                    "plane (a depth feature's two faces give their centre plane)"
                )
            if feature.type in TO_AXIS and found[0] != "axis":
                raise ValueError(
                    f"{key}.datums: datum {labels[0]} is a {found[0]}; a {feature.type} refers "
                    "to an axis (a cylinder's or a circle's)"
                )
            if feature.type == "position":
                if found[0] == "point":
                    raise ValueError(
                        f"{key}.{source}: the primary datum {labels[0]} is a sphere's centre; a "
                        "primary datum is a plane or an axis"
                    )
                assert feature.nominal_position_mm is not None
                x, y, _ = feature.nominal_position_mm
                need = {"x", "y", "z"} if feature.fit_geometry == "sphere" else {"x", "y"}
                if math.hypot(x, y) > 1e-9:
                    need.add("rotation")
                loose = sorted(need - frame_fixes(found))
                if loose:
                    raise ValueError(
                        f"{key}.{source}: the datums {'|'.join(labels)} leave the frame's "
                        f"{', '.join(loose)} free, which its nominal_position_mm needs fixed"
                    )

    def warnings(self) -> list[str]:
        """What a valid job asks for that it will not get, one `key: message` line each: a
        feature region that lies wholly beyond the tip's reach from the workspace box (every
        point the tip touches is within its radius of the box; in a program, of the box round
        every step), which can only be `not_measured`."""
        radius = self.probe_spec.tip_radius_mm
        box_lo, box_hi = (
            self.reach_box()
            if self.steps
            else (
                self.part.workspace_min_mm,
                self.part.workspace_max_mm,
            )
        )
        lo = [v - radius for v in box_lo]
        hi = [v + radius for v in box_hi]
        reach = f"[{lo[2]:g}, {hi[2]:g}] mm"
        out = []
        for i, feature in enumerate(self.features):
            for name, region in (("region", feature.region), ("region_to", feature.region_to)):
                if region is None:
                    continue
                key = f"features[{i}].{name}"
                z_lo, z_hi = region.z_min_mm, region.z_max_mm
                if (z_lo is not None and z_lo > hi[2]) or (z_hi is not None and z_hi < lo[2]):
                    out.append(
                        f"{key}: the z band [{z_lo}, {z_hi}] mm lies outside what the tip can "
                        f"touch from the workspace box (z {reach}): {feature.name!r} will be "
                        "not_measured"
                    )
                if region.box_min_mm is not None and region.box_max_mm is not None:
                    apart = [
                        axis
                        for axis, a, b, l_, h in zip(
                            "xyz", region.box_min_mm, region.box_max_mm, lo, hi, strict=True
                        )
                        if b < l_ or a > h
                    ]
                    if apart:
                        out.append(
                            f"{key}: the selection box lies outside what the tip can touch from "
                            f"the workspace box (on {', '.join(apart)}): {feature.name!r} will be "
                            "not_measured"
                        )
        out += self._resolution_warnings()
        return out

    @property
    def probing_sigma_mm(self) -> float:
        """One contact's noise on this cell (σ, mm): the arm's repeatability and the F/T noise
        through the probe's stiffness."""
        cell = self.cell
        return math.hypot(
            cell.repeatability_mm, cell.force_noise_n / self.probe_spec.stiffness_n_mm
        )

    def _resolution_warnings(self) -> list[str]:
        """Form tolerances below what the cell resolves: its probing noise alone shows a form of
        FORM_NOISE_SIGMAS (3.5-7 measured) standard deviations (a roundness filtered at 50 UPR:
        FILTERED_ROUNDNESS_SIGMAS, 2.6-3.4 measured), so such a feature can at best be
        `indeterminate` (issue 24, item 5)."""
        cell, probe = self.cell, self.probe_spec
        sigma = self.probing_sigma_mm
        out = []
        for i, feature in enumerate(self.features):
            tol = feature.tol_plus_mm
            form = feature.type in ("roundness", "cylindricity", "flatness", "sphericity")
            round_filtered = feature.type == "roundness" and feature.upr
            shows = FILTERED_ROUNDNESS_SIGMAS if round_filtered else FORM_NOISE_SIGMAS
            if form and tol is not None and sigma > 0 and tol < shows * sigma:
                filtered = f" (filtered at {feature.upr} UPR)" if round_filtered else ""
                out.append(
                    f"features[{i}].tol_plus_mm: {tol:g} mm of {feature.type} is below what this "
                    f"cell resolves: its probing noise (σ {sigma:.3f} mm: repeatability "
                    f"{cell.repeatability_mm:g} mm, F/T noise {cell.force_noise_n:g} N at "
                    f"{probe.stiffness_n_mm:g} N/mm) alone shows a form of about "
                    f"{shows * sigma:.2f} mm or more{filtered}: {feature.name!r} can at best be "
                    "indeterminate"
                )
        return out

    @property
    def update_budget(self) -> int:
        if self.exploration.max_updates is not None:
            return self.exploration.max_updates
        return 120 if self.part.type == "cavity" else 400
