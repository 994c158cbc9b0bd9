"""What the other papers' systems measure on the simulated cell, against its truth (issue 21).

`contact`: the contact located on the tip from the F/T sensor's force and torque (seed 004's
intrinsic contact sensing, `geometry.locate_on_sphere` through `control.sense_contacts`) against
the simulator's true contact normal, and the force's direction (what the paper's planner uses)
against the same truth, while the probe slides under the paper's force control: round the OBJ.1
bore wall, round OBJ.6's hemisphere, across a flat plate. The job's cell (demo.toml: friction
0.3, F/T noise 0.02 N and 0.5 N·mm, its bias tared out), the ruby-r10 probe (Ø20 tip, 120 mm
stylus); friction as given. Angles in degrees, friction as |tangential| / normal force.

`normals`: Table I's jobs (default the four cavities, seeds 1-3) run with the model given the
force's direction and the located normal (`[exploration] contact_normal`): CD, RMSD, diameter
error and the friction the run measured.

`friction`: Table I's jobs (default the cavities and OBJ.6) on a part whose half at x > 0 has μ 0.5
and the rest 0.2 (`[[cell.friction_regions]]`): the friction map against the simulator's
(`metrics.friction`: RMS error where the map knows μ to sd 0.05, strokes nearer the other friction).

`identify`: which part is this (seeds 001, 002): a library of the eight benchmark parts at scales
0.9, 1 and 1.1 and frictions 0.2 and 0.5 (48 candidates); each explored at a random pose per seed
with `[identify] stop_at_posterior` 0.95: the share identified right and the updates it took.

`geodesic`: Table II's row for seed 000's geodesic-flow strokes (`[exploration] local_policy`):
OBJ.1, OBJ.3 and OBJ.7, seeds 1-3, each with the paper's local policy and with the geodesic one:
CD, RMSD, diameter error, coverage, arm and wall time, and the strokes' fate.

`texture`: OBJ.1 (default) with a lay across y (`[cell.texture]`, 8 mm spacing) of amplitude 0
(smooth), 0.1 and 0.3 mm: the strokes' waviness (metrics.texture) against the lay's own.

Usage: python bench/seed_systems.py texture [--job obj1-cylindrical-hole] [--amplitudes 0 0.1 0.3]
       [--wavelength 8] [--seeds 1] [--updates 60] [--out DIR]
       python bench/seed_systems.py identify [--only obj1 ...] [--scales 1] [--frictions 0.2]
       [--seeds 1 2 3] [--updates 60] [--every 5] [--out DIR]
       python bench/seed_systems.py geodesic [--only obj1 ...] [--seeds 1 2 3] [--solver auto]
       [--out DIR]
       python bench/seed_systems.py friction [--only obj1 ...] [--seeds 1] [--updates N] [--out DIR]
       python bench/seed_systems.py normals [--only obj1 ...] [--seeds 1 2 3] [--out DIR]
       python bench/seed_systems.py contact [--steps N] [--friction MU ...] [--half-windows H ...]
       [--joined H ...]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
from pathlib import Path

import numpy as np
from _runs import fmt, run

from metrology.cell import SimCell
from metrology.config import load_job
from metrology.control import MotionChunk, open_motion, sense_contacts
from metrology.parts import PARTS

ROOT = Path(__file__).resolve().parents[1]
CONTACT_EVERY = 25  # as the explorer samples contacts
THRESHOLD_N = 0.3


class TruthCell:
    """A SimCell that keeps, each control cycle, its true contact normal (NaN out of contact)."""

    def __init__(self, cell: SimCell):
        self.cell = cell
        self.truth: list[np.ndarray] = []

    def __getattr__(self, name):
        return getattr(self.cell, name)

    def command(self, position_mm) -> None:
        self.cell.command(position_mm)
        contacts = self.cell.contacts
        self.truth.append(max(contacts, key=lambda c: c[2])[1] if contacts else np.full(3, np.nan))


# (name, part, start (mm), first move (mm), the axis the stroke turns about)
SCENES = (
    ("OBJ.1 bore wall", "obj1", [0.0, 0.0, -10.0], [25.0, 0.0, -10.0], [0.0, 0.0, 1.0]),
    ("OBJ.6 hemisphere", "obj6", [0.0, -20.0, 60.0], [0.0, -20.0, 0.0], [0.0, 0.0, 1.0]),
    ("OBJ.6 flat plate", "obj6", [45.0, -20.0, 25.0], [45.0, -20.0, 0.0], [1.0, 0.0, 0.0]),
)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


def slide(job, part: str, start, first, axis, steps: int, friction: float):
    """The probe's contact samples while sliding: (chunks, sample indices, truth normals)."""
    cfg = job.cell.model_copy(update={"friction": friction})
    box = {"workspace_min_mm": (-500.0,) * 3, "workspace_max_mm": (500.0,) * 3}
    job = job.model_copy(update={"part": job.part.model_copy(update=box)})  # no clamp here
    cell = TruthCell(
        SimCell(
            PARTS[part].mesh(),
            job.probe_spec,
            cfg,
            job.motion.control_period_s,
            np.asarray(start, dtype=np.float64),
            np.random.default_rng(0),
        )
    )
    mc = open_motion(job, cell, np.asarray(start, dtype=np.float64))  # type: ignore[arg-type]
    cell.truth.clear()
    chunk = mc.move_to(first, until=lambda f: np.linalg.norm(f) > 0.5)
    out = []
    for _ in range(steps):
        cell.truth.clear()
        f = chunk.last_force_n
        n = f / max(np.linalg.norm(f), 1e-9)
        t = np.cross(n, axis)
        t = t / max(np.linalg.norm(t), 1e-9)
        d = 0.4 * t + 1.0 * (np.linalg.norm(f) - 1.0) * n
        chunk = mc.hybrid_step(d, 0.001)
        truth = np.array(cell.truth)
        touching = np.flatnonzero(
            (np.linalg.norm(chunk.force_n, axis=1) > THRESHOLD_N) & chunk.fresh
        )[::CONTACT_EVERY]
        touching = touching[np.isfinite(truth[touching, 0])]
        out.append((chunk, touching, truth[touching]))
    return out


def join(chunks: list[MotionChunk]) -> MotionChunk:
    """A scene's planning steps as one motion (windows that reach across steps)."""
    return MotionChunk(
        *(
            np.concatenate([getattr(c, key) for c in chunks])
            for key in ("t_s", "commanded_mm", "reported_mm", "force_n", "torque_nmm", "fresh")
        )
    )


def contact(args) -> None:
    job = load_job(ROOT / "jobs" / "demo.toml")
    radius, stiffness = job.probe_spec.tip_radius_mm, job.probe_spec.stiffness_n_mm
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_version()}")
    print(
        f"probe {job.probe_spec.name}: tip r {radius:g} mm, stylus "
        f"{job.probe_spec.stylus_length_mm:g} mm; F/T noise {job.cell.force_noise_n:g} N, "
        f"{job.cell.torque_noise_nmm:g} N·mm; {args.steps} planning steps a scene"
    )
    header = "| scene | μ | samples | force direction: median / p95 ° |"
    header += "".join(f" located ±{h}: median / p95 ° |" for h in args.half_windows)
    header += "".join(f" across planning steps ±{h}: median / p95 ° |" for h in args.joined)
    header += " friction median (5-95 %) |"
    print(header)
    print("|" + "---|" * (4 + len(args.half_windows) + len(args.joined) + 1))
    for mu in args.friction:
        for name, part, start, first, axis in SCENES:
            runs = slide(job, part, start, first, np.asarray(axis), args.steps, mu)
            truth = np.concatenate([t for _, _, t in runs])
            forces = np.concatenate([c.force_n[i] for c, i, _ in runs])
            force_err = angle_deg(forces / np.linalg.norm(forces, axis=1, keepdims=True), truth)
            row = f"| {name} | {mu:g} | {len(truth)} | {np.median(force_err):.1f} / "
            row += f"{np.percentile(force_err, 95):.1f} |"
            friction = None
            for h in args.half_windows:
                sensed = [
                    sense_contacts(c, i, THRESHOLD_N, radius, stiffness, h) for c, i, _ in runs
                ]
                normal = np.concatenate([s.normal for s in sensed])
                err = angle_deg(normal, truth)
                row += f" {np.median(err):.2f} / {np.percentile(err, 95):.2f} |"
                if h == max(args.half_windows):
                    friction = np.concatenate([s.friction for s in sensed])
            joined, samples, offset = join([c for c, _, _ in runs]), [], 0
            for c, i, _ in runs:
                samples.append(i + offset)
                offset += len(c.t_s)
            for h in args.joined:
                sensed = sense_contacts(
                    joined, np.concatenate(samples), THRESHOLD_N, radius, stiffness, h
                )
                err = angle_deg(sensed.normal, truth)
                row += f" {np.median(err):.2f} / {np.percentile(err, 95):.2f} |"
            assert friction is not None
            fr = friction[np.isfinite(friction)]
            row += (
                f" {np.median(fr):.3f} ({np.percentile(fr, 5):.3f}-{np.percentile(fr, 95):.3f}) |"
                if len(fr)
                else " – |"
            )
            print(row, flush=True)


def normals(args) -> None:
    """Table I's jobs with the model given the force's direction against the located normal,
    each job seed in its own process (one torch thread): the effect of located normals."""
    jobs = sorted((ROOT / "jobs").glob("obj*.toml"))
    chosen = [j for j in jobs if j.stem.split("-")[0] in args.only]
    out_root = Path(args.out or tempfile.mkdtemp(prefix="seed-normals-"))
    print(f"runs in {out_root}; {platform.processor() or platform.machine()}")
    print("| part | seed | normal | CD mm² | RMSD mm | dia. err. mm | friction median | wall s |")
    print("|---|---|---|---|---|---|---|---|")
    table: dict[tuple[str, str], list[tuple[float, float, float]]] = {}
    for job in chosen:
        for seed in args.seeds:
            for normal in ("force", "located"):
                overrides = f'seed = {seed}\nexploration.contact_normal = "{normal}"'
                r = run(job, out_root / f"{normal}-s{seed}", overrides)
                if "error" in r:
                    print(f"| {job.stem} | {seed} | {normal} | {r['error']} |", flush=True)
                    continue
                m, st = r["metrics"], r["stats"]
                friction = st.get("contact_sensing", {}).get("friction", {}).get("median")
                row = (m["chamfer_mm2"], m["rmsd_mm"], m.get("diameter_error_mm"))
                table.setdefault((job.stem, normal), []).append(row)
                print(
                    f"| {job.stem} | {seed} | {normal} | {fmt(row[0])} | {fmt(row[1])} | "
                    f"{fmt(row[2])} | {fmt(friction)} | {st['wall_time_s']:.0f} |",
                    flush=True,
                )
    print("\nmeans over the seeds: | part | normal | CD | RMSD | dia. err. |")
    for (stem, normal), rows in table.items():
        a = np.array([[np.nan if v is None else v for v in row] for row in rows])
        print(f"| {stem} | {normal} | " + " | ".join(fmt(v) for v in np.nanmean(a, axis=0)) + " |")


def geodesic(args) -> None:
    """Table II's new row: the paper's local policy (gradient) against geodesic-flow strokes on
    OBJ.1, OBJ.3 and OBJ.7 (default), each job seed in its own process (one torch thread)."""
    jobs = sorted((ROOT / "jobs").glob("obj*.toml"))
    chosen = [j for j in jobs if j.stem.split("-")[0] in args.only]
    out_root = Path(args.out or tempfile.mkdtemp(prefix="seed-geodesic-"))
    print(f"runs in {out_root}; {platform.processor() or platform.machine()}")
    print(
        "| part | seed | local policy | CD mm² | RMSD mm | dia. err. mm | coverage | arm s | "
        "wall s | strokes planned / completed / left / broken |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    table: dict[tuple[str, str], list[tuple]] = {}
    for job in chosen:
        for seed in args.seeds:
            for policy in ("gradient", "geodesic"):
                overrides = f'seed = {seed}\nexploration.local_policy = "{policy}"'
                if args.solver:
                    overrides += f'\ngpis.solver = "{args.solver}"'
                r = run(job, out_root / f"{policy}-s{seed}", overrides)
                if "error" in r:
                    print(f"| {job.stem} | {seed} | {policy} | {r['error']} |", flush=True)
                    continue
                m, st = r["metrics"], r["stats"]
                row = (
                    m["chamfer_mm2"],
                    m["rmsd_mm"],
                    m.get("diameter_error_mm"),
                    m.get("coverage"),
                    st["arm_time_s"],
                    st["wall_time_s"],
                )
                table.setdefault((job.stem, policy), []).append(row)
                s = st.get("geodesic_strokes", {})
                print(
                    f"| {job.stem} | {seed} | {policy} | {fmt(row[0])} | {fmt(row[1])} | "
                    f"{fmt(row[2])} | {fmt(row[3], 3)} | {row[4]:.0f} | {row[5]:.0f} | "
                    + " / ".join(
                        str(s.get(k, 0)) for k in ("planned", "completed", "left", "broken")
                    )
                    + " |",
                    flush=True,
                )
    print(
        "\nmeans over the seeds: | part | local policy | CD | RMSD | dia. err. | coverage | arm s |"
    )
    for (stem, policy), rows in table.items():
        a = np.array([[np.nan if v is None else v for v in row[:5]] for row in rows])
        print(f"| {stem} | {policy} | " + " | ".join(fmt(v) for v in np.nanmean(a, axis=0)) + " |")


def _scaled(part: str, scale: float) -> dict[str, float]:
    """A benchmark part's parameters with every length (a `_mm` one) scaled."""
    return {
        k: round(v * scale, 6) if k.endswith("_mm") else v for k, v in PARTS[part].defaults.items()
    }


def _inline(table: dict) -> str:
    return "{ " + ", ".join(f"{k} = {v!r}" for k, v in table.items()) + " }"


def identify(args) -> None:
    """Which part is this: the eight benchmark parts at the scales and frictions given, each a
    candidate of one library (a generator entry of library.toml per part × scale × friction),
    each explored at a random pose (a turn about z, ±3 mm in x and y) per job seed, with
    `[identify] stop_at_posterior` 0.95 over at most --updates updates."""
    out_root = Path(args.out or tempfile.mkdtemp(prefix="seed-identify-"))
    library = out_root / "library"
    library.mkdir(parents=True, exist_ok=True)
    classes = [
        (part, scale, mu)
        for part in [f"obj{i}" for i in range(1, 9)]
        for scale in args.library_scales
        for mu in args.library_frictions
    ]

    def name(part, scale, mu) -> str:
        return f"{part} x{scale:g} mu{mu:g}"

    def identify_overrides(seed: int, pose: list[float], updates: int, *lines: str) -> str:
        """A case's job overrides: its seed, the part's pose, no features, the library."""
        table = {
            "library": str(library),
            "benchmark_parts": False,
            "every_updates": args.every,
            "stop_at_posterior": 0.95,
        }
        return "\n".join(
            [
                f"seed = {seed}",
                *lines,
                f"part.pose_mm_deg = {pose}",
                f"exploration.max_updates = {updates}",
                "features = []",
                f"identify = {_inline(table)}".replace("'", '"').replace("False", "false"),
            ]
        )

    lines = []
    for part, scale, mu in classes:
        lines.append(
            f'[[parts]]\nname = "{name(part, scale, mu)}"\ngenerator = "{part}"\n'
            f"params = {_inline(_scaled(part, scale))}\nfriction = {mu}\n"
        )
    (library / "library.toml").write_text("\n".join(lines))
    print(
        f"runs in {out_root}; {len(classes)} candidates; "
        f"{platform.processor() or platform.machine()}"
    )
    print(
        "| part | scale | μ | seed | pose (x, y mm, rz °) | identified | posterior | right | "
        "updates run | updates to 0.95 | strokes | wall s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    right, total, reached = 0, 0, []
    jobs = {j.stem.split("-")[0]: j for j in sorted((ROOT / "jobs").glob("obj*.toml"))}
    for part in args.only:
        for scale in args.scales:
            for mu in args.frictions:
                for seed in args.seeds:
                    rng = np.random.default_rng(
                        [seed, int(part[3:]), int(scale * 100), int(mu * 100)]
                    )
                    pose = [
                        *(round(float(v), 3) for v in rng.uniform(-3, 3, 2)),
                        0.0,
                        0.0,
                        0.0,
                        round(float(rng.uniform(0, 360)), 2),
                    ]
                    overrides = identify_overrides(
                        seed,
                        pose,
                        args.updates,
                        f"part.params = {_inline(_scaled(part, scale))}",
                        f"cell.friction = {mu}",
                    )
                    r = run(jobs[part], out_root / f"{part}-x{scale:g}-mu{mu:g}-s{seed}", overrides)
                    where = (
                        f"| {part} | {scale:g} | {mu:g} | {seed} | "
                        f"{pose[0]:.1f}, {pose[1]:.1f}, {pose[5]:.0f} |"
                    )
                    if "error" in r:
                        print(f"{where} {r['error']} |", flush=True)
                        continue
                    found = r["identification"]
                    truth = name(part, scale, mu)
                    ok = found.get("identified") == truth
                    right += ok
                    total += 1
                    at = found.get("confident_at", {}).get("updates")
                    if at is not None and found["confident_at"]["best"] == truth:
                        reached.append(at)
                    print(
                        f"{where} {found.get('identified') or 'none'} | "
                        f"{fmt(found.get('posterior'), 4)} | {'yes' if ok else 'NO'} | "
                        f"{r['stats']['updates']} | {at if at is not None else '–'} | "
                        f"{found.get('strokes', 0)} | {r['stats']['wall_time_s']:.0f} |",
                        flush=True,
                    )
    for outsider in args.outsiders:
        base = "obj1" if PARTS[outsider].type == "cavity" else "obj6"
        for seed in args.seeds:
            rng = np.random.default_rng([seed, len(outsider)])
            pose = [*(round(float(v), 3) for v in rng.uniform(-3, 3, 2)), 0.0, 0.0, 0.0, 0.0]
            pose[5] = round(float(rng.uniform(0, 360)), 2)
            overrides = identify_overrides(
                seed,
                pose,
                args.outsider_updates,
                f'part.generator = "{outsider}"',
                "part.params = {}",
                # a shallower cavity's floor would touch the benchmark job's start
                *(["part.start_mm = [0.0, 0.0, -8.0]"] if base == "obj1" else []),
            )
            r = run(jobs[base], out_root / f"{outsider}-s{seed}", overrides)
            where = (
                f"| {outsider} (not in the library) | 1 | – | {seed} | "
                f"{pose[0]:.1f}, {pose[1]:.1f}, {pose[5]:.0f} |"
            )
            if "error" in r:
                print(f"{where} {r['error']} |", flush=True)
                continue
            found = r["identification"]
            ok = found.get("identified") is None
            right += ok
            total += 1
            print(
                f"{where} {found.get('identified') or 'none'} (best {found.get('best')}, "
                f"{fmt(found.get('fit_rms_mm'), 3)} mm) | "
                f"{fmt(found.get('none_of_them_posterior'), 4)} (none) | "
                f"{'yes' if ok else 'NO'} | {r['stats']['updates']} | – | "
                f"{found.get('strokes', 0)} | {r['stats']['wall_time_s']:.0f} |",
                flush=True,
            )
    print(
        f"\n{right} of {total} identified right ({100 * right / max(total, 1):.0f} %); updates to "
        f"posterior 0.95 on the right part: median {np.median(reached) if reached else '–'}, max "
        f"{max(reached) if reached else '–'} ({len(reached)} runs)"
    )


def texture(args) -> None:
    """The strokes' waviness (metrics.texture) on a part with a lay across y ([cell.texture]) of
    each amplitude given (0: smooth, the floor the arm's repeatability sets), against the lay's
    own heights at the same contacts."""
    job = ROOT / "jobs" / f"{args.job}.toml"
    out_root = Path(args.out or tempfile.mkdtemp(prefix="seed-texture-"))
    print(f"runs in {out_root}; {job.name}; {platform.processor() or platform.machine()}")
    print(
        "| amplitude mm | wavelength mm | seed | strokes | waviness µm median (p95) | lay µm "
        "median | measured − lay µm median | force ripple N median |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for amplitude in args.amplitudes:
        for seed in args.seeds:
            lay = {"amplitude_mm": amplitude, "wavelength_mm": args.wavelength}
            overrides = (
                f"seed = {seed}\nexploration.max_updates = {args.updates}\n"
                f"cell.texture = {_inline(lay)[:-2]}, direction = [0.0, 1.0, 0.0] }}"
            )
            r = run(job, out_root / f"a{amplitude:g}-s{seed}", overrides)
            if "error" in r:
                print(
                    f"| {amplitude:g} | {args.wavelength:g} | {seed} | {r['error']} |", flush=True
                )
                continue
            t = r["metrics"].get("texture", {})
            print(
                f"| {amplitude:g} | {args.wavelength:g} | {seed} | {t.get('strokes', 0)} | "
                f"{fmt(t.get('waviness_um_median'), 1)} ({fmt(t.get('waviness_um_p95'), 1)}) | "
                f"{fmt(t.get('truth_waviness_um_median'), 1)} | "
                f"{fmt(t.get('truth_waviness_error_um_median'), 1)} | "
                f"{fmt(t.get('force_ripple_n_median'), 3)} |",
                flush=True,
            )


TWO_FRICTIONS = (
    "cell.friction = 0.2\n"
    "cell.friction_regions = [{ min_mm = [0.0, -500.0, -500.0], max_mm = [500.0, 500.0, 500.0], "
    "friction = 0.5 }]"
)


def friction(args) -> None:
    """Table I's jobs on a part whose half at x > 0 has μ 0.5 and the rest 0.2: the friction map
    against the simulator's (metrics.friction), each job seed in its own process."""
    jobs = sorted((ROOT / "jobs").glob("obj*.toml"))
    chosen = [j for j in jobs if j.stem.split("-")[0] in args.only]
    out_root = Path(args.out or tempfile.mkdtemp(prefix="seed-friction-"))
    print(f"runs in {out_root}; {platform.processor() or platform.machine()}")
    print(
        "| part | seed | updates | sliding contacts | median μ | covered | map RMS error | strokes "
        "| misclassified | across regions | stroke error max | stroke sd median |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for job in chosen:
        for seed in args.seeds:
            overrides = f"seed = {seed}\n{TWO_FRICTIONS}"
            if args.updates:
                overrides += f"\nexploration.max_updates = {args.updates}"
            r = run(job, out_root / f"s{seed}", overrides)
            if "error" in r:
                print(f"| {job.stem} | {seed} | {r['error']} |", flush=True)
                continue
            f = r["metrics"].get("friction") or {}
            print(
                f"| {job.stem} | {seed} | {r['stats']['updates']} | {f.get('samples', 0)} | "
                f"{fmt(f.get('median'))} | {fmt(f.get('covered'), 2)} | "
                f"{fmt(f.get('truth_rms_error'))} | {f.get('strokes', 0)} | "
                f"{f.get('truth_strokes_misclassified', '–')} | "
                f"{f.get('truth_strokes_across_regions', '–')} | "
                f"{fmt(f.get('truth_stroke_error_max'))} | {fmt(f.get('stroke_sd_median'))} |",
                flush=True,
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    sub = ap.add_subparsers(dest="what", required=True)
    c = sub.add_parser("contact", help="the contact located on the tip against the truth")
    c.add_argument("--steps", type=int, default=150, help="planning steps (100 cycles) a scene")
    c.add_argument("--friction", type=float, nargs="+", default=[0.3, 0.5])
    c.add_argument(
        "--half-windows", type=int, nargs="+", default=[0, 12, 50], help="as the explorer does"
    )
    c.add_argument(
        "--joined", type=int, nargs="*", default=[100, 200], help="windows across planning steps"
    )
    t = sub.add_parser("normals", help="Table I's jobs with force against located normals")
    t.add_argument("--only", nargs="+", default=["obj1", "obj2", "obj3", "obj4"])
    t.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    t.add_argument("--out", help="where the runs go (default: a new temporary directory)")
    g = sub.add_parser("geodesic", help="Table II's row: gradient against geodesic strokes")
    g.add_argument("--only", nargs="+", default=["obj1", "obj3", "obj7"])
    g.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    g.add_argument("--solver", default=None, help="gpis.solver for every run (default the job's)")
    g.add_argument("--out", default=None)
    i = sub.add_parser("identify", help="which part is this: the library's parts at random poses")
    i.add_argument("--only", nargs="*", default=[f"obj{k}" for k in range(1, 9)])
    i.add_argument("--scales", type=float, nargs="+", default=[0.9, 1.0, 1.1])
    i.add_argument("--frictions", type=float, nargs="+", default=[0.2, 0.5])
    i.add_argument("--library-scales", type=float, nargs="+", default=[0.9, 1.0, 1.1])
    i.add_argument("--library-frictions", type=float, nargs="+", default=[0.2, 0.5])
    i.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    i.add_argument("--updates", type=int, default=60, help="each run's update budget at most")
    i.add_argument("--every", type=int, default=5, help="[identify] every_updates")
    i.add_argument(
        "--outsiders",
        nargs="*",
        default=[],
        help="parts not in the library (of `metrology parts list`), each should be 'none'",
    )
    i.add_argument("--outsider-updates", type=int, default=30)
    i.add_argument("--out", default=None)
    x = sub.add_parser("texture", help="the strokes' waviness against a simulated lay")
    x.add_argument("--job", default="obj1-cylindrical-hole")
    x.add_argument("--amplitudes", type=float, nargs="+", default=[0.0, 0.1, 0.3])
    x.add_argument("--wavelength", type=float, default=8.0)
    x.add_argument("--seeds", type=int, nargs="+", default=[1])
    x.add_argument("--updates", type=int, default=60)
    x.add_argument("--out", default=None)
    f = sub.add_parser("friction", help="the friction map against the simulator's, two regions")
    f.add_argument("--only", nargs="+", default=["obj1", "obj2", "obj3", "obj4", "obj6"])
    f.add_argument("--seeds", type=int, nargs="+", default=[1])
    f.add_argument("--updates", type=int, help="each job's update budget (default: the job's)")
    f.add_argument("--out", help="where the runs go (default: a new temporary directory)")
    args = ap.parse_args()
    chosen = {
        "contact": contact,
        "normals": normals,
        "friction": friction,
        "geodesic": geodesic,
        "identify": identify,
        "texture": texture,
    }
    chosen[args.what](args)


if __name__ == "__main__":
    main()
