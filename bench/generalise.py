"""Honest verdicts on shapes outside the benchmark set (issue 24): twelve parts of our own, three
seeds each, every characteristic against its known truth.

The parts differ from the eight benchmark parts: a stepped bore and a counterbore, a slot, pockets
whose corner radius is 0.8, 1.5 and 3 times the tip radius, an elliptical pocket, a countersink, a
chamfered and a filleted boss, a sphere sunk into a plate, and a block with two bores (a mesh file,
through `[part] mesh`). Each job asks what a drawing would: sizes, form, position, depth, a cone's
angle. The truth of a characteristic is its value on the reference mesh itself, sampled densely
inside the feature's region with the mesh's own normals (a perfect part: sizes are the drawing's
within the facets' micrometres, form is the facets').

For each characteristic: the error against the truth, U (its two sides), whether the interval
covers the truth, the verdict against the job's tolerance and the truth's own verdict. Then the
figures the issue asks for: coverage of the intervals, false FAILs (a true value inside its
tolerance by more than U, failed), false PASSes (a true value outside its tolerance, passed), the
median U against the median |error|, and how many characteristics were not measured.

Usage: OMP_NUM_THREADS=1 python -u bench/generalise.py [--seeds 1 2 3] [--only slot ellipse]
       [--parallel 2] [--out DIR]
Runs already in --out are not run again, their features are measured again from their checkpoints
with today's code, by the runner's own path (`metrology.run.measure_run`).
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import tomli_w
from _runs import ROOT, run

TIP_MM = 10.0  # probes/ruby-r10.toml
HELD_OUT = ("pocket_r15", "counterbore", "filleted_boss", "two_bores")  # run only at the end


@dataclass
class Case:
    """One part of the set: its [part] table, the exploration budget and its features."""

    name: str
    part: dict
    features: list[dict]
    max_updates: int = 120
    note: str = ""
    extra: dict = field(default_factory=dict)


def _cyl(name, nominal, tol, region, **kw):
    return {
        "name": name,
        "type": "diameter",
        "geometry": "cylinder",
        "method": "lsq",
        "nominal_mm": nominal,
        "tol_plus_mm": tol,
        "tol_minus_mm": tol,
        "region": region,
    } | kw


def _form(name, kind, tol, region, **kw):
    return {"name": name, "type": kind, "tol_plus_mm": tol, "region": region} | kw


def _cavity(generator, params, lo, hi, start, section_z):
    return {
        "name": generator,
        "type": "cavity",
        "generator": generator,
        "params": params,
        "workspace_min_mm": lo,
        "workspace_max_mm": hi,
        "start_mm": start,
        "section_z_mm": section_z,
    }


def _exterior(generator, params, lo, hi, start, section_z):
    return _cavity(generator, params, lo, hi, start, section_z) | {"type": "exterior"}


DOWN = [0.0, 0.0, -1.0]  # the normal (toward the material) of a floor or a top face
CASES = [
    Case(
        "stepped",
        _cavity(
            "stepped_bore", {}, [-30.0, -30.0, -18.0], [30.0, 30.0, -2.0], [0.0, 0.0, -10.0], -13.0
        ),
        [
            _cyl(
                "lower bore Ø, 1 below the step", 46.0, 0.1, {"z_min_mm": -16.0, "z_max_mm": -11.0}
            ),
            _form(
                "lower bore roundness",
                "roundness",
                0.3,
                {"z_min_mm": -15.0, "z_max_mm": -13.0},
                geometry="circle",
            ),
            {
                "name": "lower bore position",
                "type": "position",
                "geometry": "circle",
                "nominal_position_mm": [0.05, 0.0, -14.0],
                "tol_diameter_mm": 0.2,
                "region": {"z_min_mm": -16.0, "z_max_mm": -12.0},
                "section_z_mm": -14.0,
            },
        ],
        note="the issue's case: Ø46 bore 1 mm below a Ø70 step",
    ),
    Case(
        "counterbore",
        _cavity(
            "stepped_bore",
            {
                "upper_diameter_mm": 80.0,
                "step_depth_mm": 20.0,
                "lower_diameter_mm": 40.0,
                "depth_mm": 40.0,
            },
            [-38.0, -38.0, -28.0],
            [38.0, 38.0, 4.0],
            [0.0, 0.0, -15.0],
            -25.0,
        ),
        [
            _cyl("counterbore Ø", 80.0, 0.1, {"z_min_mm": -8.0, "z_max_mm": -3.0}),
            _cyl("through bore Ø", 40.05, 0.03, {"z_min_mm": -27.0, "z_max_mm": -22.0}),
            _form(
                "step face flatness",
                "flatness",
                0.2,
                {"z_min_mm": -21.0, "z_max_mm": -19.0, "normal": DOWN, "max_angle_deg": 10.0},
            ),
        ],
        max_updates=160,
    ),
    Case(
        "slot",
        _cavity(
            "rounded_pocket",
            {"length_mm": 80.0, "width_mm": 36.0, "corner_radius_mm": 18.0},
            [-40.0, -18.0, -18.0],
            [40.0, 18.0, -2.0],
            [0.0, 0.0, -10.0],
            -10.0,
        ),
        [
            {
                "name": "slot end Ø",
                "type": "diameter",
                "geometry": "circle",
                "method": "lsq",
                "nominal_mm": 36.0,
                "tol_plus_mm": 0.1,
                "tol_minus_mm": 0.1,
                "section_z_mm": -10.0,
                "region": {"box_min_mm": [23.0, -18.0, -8.0], "box_max_mm": [41.0, 18.0, -3.0]},
            },
            _form(
                "slot side flatness",
                "flatness",
                0.1,
                {"box_min_mm": [-15.0, 10.0, -9.0], "box_max_mm": [15.0, 19.0, -3.0]},
            ),
            {
                "name": "slot end position",
                "type": "position",
                "geometry": "circle",
                "nominal_position_mm": [22.0, 0.0, -10.0],
                "tol_diameter_mm": 0.4,
                "section_z_mm": -10.0,
                "region": {"box_min_mm": [23.0, -18.0, -8.0], "box_max_mm": [41.0, 18.0, -3.0]},
            },
        ],
    ),
    Case(
        "pocket_r8",
        _cavity(
            "rounded_pocket",
            {"corner_radius_mm": 8.0},
            [-35.0, -25.0, -12.0],
            [35.0, 25.0, -2.0],
            [0.0, 0.0, -7.0],
            -10.0,
        ),
        [
            _form(
                "long wall flatness",
                "flatness",
                0.1,
                {"box_min_mm": [-20.0, 18.0, -9.0], "box_max_mm": [20.0, 26.0, -3.0]},
            ),
            _form(
                "floor flatness",
                "flatness",
                0.1,
                {
                    "box_min_mm": [-20.0, -10.0, -21.0],
                    "box_max_mm": [20.0, 10.0, -19.0],
                    "normal": DOWN,
                    "max_angle_deg": 10.0,
                },
            ),
        ],
        note="corner radius 8 < tip radius 10: the tip wedges in the corners",
    ),
    Case(
        "pocket_r15",
        _cavity(
            "rounded_pocket",
            {"corner_radius_mm": 15.0},
            [-35.0, -25.0, -12.0],
            [35.0, 25.0, -2.0],
            [0.0, 0.0, -7.0],
            -10.0,
        ),
        [
            _form(
                "long wall flatness",
                "flatness",
                0.1,
                {"box_min_mm": [-15.0, 18.0, -9.0], "box_max_mm": [15.0, 26.0, -3.0]},
            ),
            _form(
                "short wall flatness",
                "flatness",
                0.1,
                {"box_min_mm": [28.0, -8.0, -9.0], "box_max_mm": [36.0, 8.0, -3.0]},
            ),
            _form(
                "floor flatness",
                "flatness",
                0.1,
                {
                    "box_min_mm": [-15.0, -8.0, -21.0],
                    "box_max_mm": [15.0, 8.0, -19.0],
                    "normal": DOWN,
                    "max_angle_deg": 10.0,
                },
            ),
        ],
    ),
    Case(
        "pocket_r30",
        _cavity(
            "rounded_pocket",
            {"length_mm": 90.0, "width_mm": 64.0, "corner_radius_mm": 30.0},
            [-45.0, -32.0, -18.0],
            [45.0, 32.0, -2.0],
            [0.0, 0.0, -10.0],
            -10.0,
        ),
        [
            _form(
                "long wall flatness",
                "flatness",
                0.1,
                {"box_min_mm": [-12.0, 26.0, -9.0], "box_max_mm": [12.0, 33.0, -3.0]},
            ),
            {
                "name": "corner arc Ø",
                "type": "diameter",
                "geometry": "circle",
                "method": "lsq",
                "nominal_mm": 60.0,
                "tol_plus_mm": 0.2,
                "tol_minus_mm": 0.2,
                "section_z_mm": -10.0,
                "region": {"box_min_mm": [22.0, 9.0, -8.0], "box_max_mm": [46.0, 33.0, -3.0]},
            },
        ],
    ),
    Case(
        "ellipse",
        _cavity(
            "elliptical_pocket",
            {},
            [-35.0, -25.0, -18.0],
            [35.0, 25.0, -2.0],
            [0.0, 0.0, -10.0],
            -10.0,
        ),
        [
            {
                "name": "circumscribed Ø",
                "type": "diameter",
                "geometry": "circle",
                "method": "min_circumscribed",
                "nominal_mm": 70.0,
                "tol_plus_mm": 0.2,
                "tol_minus_mm": 0.2,
                "section_z_mm": -10.0,
                "region": {"z_min_mm": -11.0, "z_max_mm": -9.0},
            },
            {
                "name": "centre position",
                "type": "position",
                "geometry": "circle",
                "method": "min_circumscribed",
                "nominal_position_mm": [0.0, 0.0, -10.0],
                "tol_diameter_mm": 0.4,
                "section_z_mm": -10.0,
                "region": {"z_min_mm": -11.0, "z_max_mm": -9.0},
            },
        ],
    ),
    Case(
        "countersink",
        _cavity(
            "countersink", {}, [-40.0, -40.0, -14.0], [40.0, 40.0, -2.0], [0.0, 0.0, -8.0], -12.5
        ),
        [
            {
                "name": "countersink angle",
                "type": "cone_angle",
                "geometry": "cone",
                "nominal_deg": 90.0,
                "tol_plus_deg": 0.5,
                "tol_minus_deg": 0.5,
                "region": {"z_min_mm": -20.0, "z_max_mm": -5.0},
            },
        ],
    ),
    Case(
        "chamfered_boss",
        _exterior(
            "chamfered_boss", {}, [-45.0, -45.0, 3.0], [45.0, 45.0, 40.0], [0.0, 0.0, 38.0], 10.0
        ),
        [
            _cyl("boss Ø", 50.0, 0.1, {"z_min_mm": 6.0, "z_max_mm": 16.0}),
            _form(
                "boss cylindricity",
                "cylindricity",
                0.3,
                {"z_min_mm": 6.0, "z_max_mm": 16.0},
                geometry="cylinder",
            ),
            _form(
                "top face flatness",
                "flatness",
                0.1,
                {"z_min_mm": 24.5, "z_max_mm": 25.5, "normal": DOWN, "max_angle_deg": 10.0},
            ),
        ],
        max_updates=150,
    ),
    Case(
        "filleted_boss",
        _exterior(
            "filleted_boss", {}, [-45.0, -45.0, 3.0], [45.0, 45.0, 40.0], [0.0, 0.0, 38.0], 8.0
        ),
        [
            _cyl("boss Ø", 49.95, 0.03, {"z_min_mm": 5.0, "z_max_mm": 14.0}),
            {
                "name": "boss position",
                "type": "position",
                "geometry": "circle",
                "nominal_position_mm": [0.0, 0.0, 10.0],
                "tol_diameter_mm": 0.2,
                "section_z_mm": 10.0,
                "region": {"z_min_mm": 8.0, "z_max_mm": 12.0},
            },
            _form(
                "top face flatness",
                "flatness",
                0.1,
                {"z_min_mm": 24.5, "z_max_mm": 25.5, "normal": DOWN, "max_angle_deg": 10.0},
            ),
        ],
        max_updates=150,
    ),
    Case(
        "sphere_cap",
        _exterior(
            "sphere_cap", {}, [-45.0, -45.0, 8.0], [45.0, 45.0, 50.0], [0.0, 0.0, 48.0], 20.0
        ),
        [
            {
                "name": "sphere Ø",
                "type": "diameter",
                "geometry": "sphere",
                "method": "lsq",
                "nominal_mm": 60.0,
                "tol_plus_mm": 0.1,
                "tol_minus_mm": 0.1,
                "region": {"z_min_mm": 15.0},
            },
            _form("sphericity", "sphericity", 0.3, {"z_min_mm": 15.0}, geometry="sphere"),
            {
                "name": "sphere centre position",
                "type": "position",
                "geometry": "sphere",
                "nominal_position_mm": [0.0, 0.0, 5.0],
                "tol_diameter_mm": 0.2,
                "region": {"z_min_mm": 15.0},
            },
        ],
        max_updates=150,
    ),
    Case(
        "two_bores",
        {
            "name": "two bores",
            "type": "cavity",
            "mesh": "two_bores.stl",
            "workspace_min_mm": [-48.0, -18.0, -18.0],
            "workspace_max_mm": [48.0, 18.0, 12.0],
            "start_mm": [-30.0, 0.0, -10.0],
            "section_z_mm": -10.0,
        },
        [
            _cyl(
                "left bore Ø",
                40.0,
                0.1,
                {"box_min_mm": [-55.0, -25.0, -13.0], "box_max_mm": [-5.0, 25.0, -3.0]},
            ),
            _cyl(
                "right bore Ø",
                40.0,
                0.1,
                {"box_min_mm": [5.0, -25.0, -13.0], "box_max_mm": [55.0, 25.0, -3.0]},
            ),
            {
                "name": "right bore position",
                "type": "position",
                "geometry": "circle",
                "nominal_position_mm": [30.0, 0.0, -10.0],
                "tol_diameter_mm": 0.2,
                "section_z_mm": -10.0,
                "region": {"box_min_mm": [5.0, -25.0, -12.0], "box_max_mm": [55.0, 25.0, -8.0]},
            },
        ],
        max_updates=160,
        note="a mesh file: a Ø150 × 40 block, two Ø40 bores 25 deep at x = ±30",
    ),
]


def two_bores_mesh(path: Path) -> None:
    """The two-bore block as an STL (mm): a Ø150 × 40 cylinder less two Ø40 × 25 bores."""
    import pymeshlab
    import trimesh

    block = trimesh.creation.cylinder(radius=75.0, height=40.0, sections=360)
    block.apply_translation([0.0, 0.0, -20.0])
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(block.vertices, block.faces))
    for x in (-30.0, 30.0):
        bore = trimesh.creation.cylinder(radius=20.0, height=40.0, sections=360)
        bore.apply_translation([x, 0.0, -5.0])  # z from -25 to 15
        ms.add_mesh(pymeshlab.Mesh(bore.vertices, bore.faces))
    ms.generate_boolean_difference(first_mesh=0, second_mesh=1)
    ms.generate_boolean_difference(first_mesh=ms.mesh_number() - 1, second_mesh=2)
    ms.meshing_merge_close_vertices()
    ms.meshing_remove_duplicate_faces()
    m = ms.current_mesh()
    mesh = trimesh.Trimesh(m.vertex_matrix(), m.face_matrix(), process=True)
    mesh.merge_vertices(digits_vertex=6)
    if not mesh.is_watertight:
        raise RuntimeError("two-bore block: the boolean left the mesh open")
    path.write_bytes(mesh.export(file_type="stl"))


def write_job(case: Case, seed: int, folder: Path) -> Path:
    """The case's job file in folder (its probe and calibration from the project)."""
    folder.mkdir(parents=True, exist_ok=True)
    part = dict(case.part)
    if "mesh" in part:
        mesh = folder / part["mesh"]
        if not mesh.exists():
            two_bores_mesh(mesh)
        part["mesh"] = str(mesh)
    if not part.get("params"):
        part.pop("params", None)
    job = {
        "name": f"gen-{case.name}-s{seed}",
        "seed": seed,
        "operator": "bench",
        "part_serial": f"GEN-{case.name.upper()}",
        "part": part,
        "probe": {"file": str(ROOT / "probes" / "ruby-r10.toml")},
        "exploration": {"max_updates": case.max_updates},
        "calibration": {"directory": str(ROOT / "calibration")},
        "report": {"formats": ["html"]},
        "features": case.features,
    } | case.extra
    path = folder / f"{case.name}.toml"
    path.write_text(tomli_w.dumps(job))
    return path


def truth_of(feature, mesh, part) -> float:
    """The feature's value on the reference mesh: dense samples in its region within the tip's
    reach of the workspace box (not the block's outside), with the mesh's normals turned toward
    the material, as the measured surface's are."""
    from metrology.measure.features import select, value

    points, faces = mesh.sample(600_000, return_index=True)
    lo, hi = np.asarray(part.workspace_min_mm) - TIP_MM, np.asarray(part.workspace_max_mm) + TIP_MM
    near = np.all((points >= lo) & (points <= hi), axis=1)
    points, normals = points[near], -mesh.face_normals[faces[near]]
    regions = [select(points, normals, feature.region)]
    if feature.region_to is not None:
        regions.append(select(points, normals, feature.region_to))
    sets = [(points[r], normals[r]) for r in regions]
    return float(value(feature, *[a for s in sets for a in s]))


def verdict_of_truth(truth: float, r) -> str:
    lower = r.nominal - r.tol_minus if r.tol_minus is not None else -np.inf
    return "pass" if lower <= truth <= r.nominal + r.tol_plus else "fail"


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--only", nargs="*", default=None, help="case names (default: all twelve)")
    ap.add_argument("--tuning", action="store_true", help="leave the held-out cases out")
    ap.add_argument("--parallel", type=int, default=1, help="runs at once (OMP_NUM_THREADS=1)")
    ap.add_argument("--out", type=Path, default=None, help="runs there already are reused")
    ap.add_argument("--json", type=Path, default=None, help="write the rows here too")
    ap.add_argument(
        "--measure",
        default=None,
        help="[measure] rules instead of the job's, as TOML (e.g. 'points = \"surface\"'), or "
        "'paper' (the surface as it is: no edge rule, no bias term)",
    )
    args = ap.parse_args()
    import tomllib

    from metrology.config import FeatureSection, MeasureSection, load_job
    from metrology.measure import reference_mesh
    from metrology.run import measure_run

    rules = (
        args.measure
        if args.measure in (None, "paper")
        else MeasureSection.model_validate(tomllib.loads(args.measure))
    )

    out = args.out or Path(tempfile.mkdtemp(prefix="generalise-"))
    cases = [
        c
        for c in CASES
        if (args.only is None or c.name in args.only) and not (args.tuning and c.name in HELD_OUT)
    ]
    print(
        f"# Generalisation set — {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.machine()}, "
        f"{len(cases)} parts × seeds {' '.join(map(str, args.seeds))}, runs in {out}"
    )
    tasks = [(c, s) for c in cases for s in args.seeds]

    def one(task) -> dict:
        case, seed = task
        folder = out / f"{case.name}-s{seed}"
        done = folder / case.name / "results.json"
        if done.exists():
            return json.loads(done.read_text()) | {"run_dir": str(done.parent)}
        return run(write_job(case, seed, folder), folder)

    with ThreadPoolExecutor(args.parallel) as pool:
        runs = list(pool.map(one, tasks))
    rows = []
    print("| part | seed | characteristic | value | error | U (+/−) | covers | verdict | truth's |")
    print("|---|---|---|---|---|---|---|---|---|")
    truths: dict[tuple[str, str], float] = {}
    for (case, seed), results in zip(tasks, runs, strict=True):
        if "error" in results:
            print(f"| {case.name} | {seed} | run failed: {results['error']} | | | | | | |")
            rows.append({"part": case.name, "seed": seed, "run_error": results["error"]})
            continue
        run_dir = Path(results["run_dir"])
        job = load_job(run_dir / "job.toml")
        mesh = reference_mesh(job.part)
        features = [FeatureSection.model_validate(f) for f in case.features]  # today's
        for feature, r in zip(features, measure_run(run_dir, rules, features), strict=True):
            key = (case.name, feature.name)
            if key not in truths:
                truths[key] = truth_of(feature, mesh, job.part)
            truth = truths[key]
            row = {
                "part": case.name,
                "seed": seed,
                "name": r.name,
                "type": r.type,
                "unit": r.unit,
                "truth": truth,
                "verdict": r.verdict,
                "note": r.note,
                "truth_verdict": verdict_of_truth(truth, r),
                "nominal": r.nominal,
                "tol_plus": r.tol_plus,
                "tol_minus": r.tol_minus,
            }
            if r.measured is None:
                print(f"| {case.name} | {seed} | {r.name} | not measured: {r.note} | | | | | |")
                rows.append(row)
                continue
            up = r.uncertainty
            down = r.uncertainty_lower if r.uncertainty_lower is not None else up
            covers = r.measured - down <= truth <= r.measured + up
            row |= {
                "value": r.measured,
                "error": r.measured - truth,
                "U_upper": up,
                "U_lower": down,
                "covers": bool(covers),
            }
            rows.append(row)
            print(
                f"| {case.name} | {seed} | {r.name} | {r.measured:.4f} {r.unit} | "
                f"{r.measured - truth:+.4f} | +{up:.4f} / −{down:.4f} | "
                f"{'yes' if covers else '**NO**'} | {r.verdict} | {row['truth_verdict']} |"
            )
    summarise(rows)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


def summarise(rows: list[dict]) -> None:
    """The issue's goals over the rows."""
    measured = [r for r in rows if "value" in r]
    missing = [r for r in rows if "name" in r and "value" not in r]
    failed_runs = [r for r in rows if "run_error" in r]
    covered = sum(r["covers"] for r in measured)

    def inside_by_more_than_u(r) -> bool:
        lower = r["nominal"] - r["tol_minus"] if r["tol_minus"] is not None else -np.inf
        u = max(r["U_upper"], r["U_lower"])
        return lower + u <= r["truth"] <= r["nominal"] + r["tol_plus"] - u

    false_fail = [r for r in measured if r["verdict"] == "fail" and inside_by_more_than_u(r)]
    false_pass = [r for r in measured if r["verdict"] == "pass" and r["truth_verdict"] == "fail"]
    wrong_fail = [r for r in measured if r["verdict"] == "fail" and r["truth_verdict"] == "pass"]
    median_u = (
        float(np.median([max(r["U_upper"], r["U_lower"]) for r in measured]))
        if measured
        else float("nan")
    )
    median_err = float(np.median([abs(r["error"]) for r in measured])) if measured else float("nan")
    print()
    print(
        f"- characteristics: {len(measured) + len(missing)} ({len(missing)} not measured, "
        f"{len(failed_runs)} runs failed)"
    )
    print(
        f"- coverage: {covered} of {len(measured)} intervals hold the truth "
        f"({covered / max(len(measured), 1):.1%}; goal ≥ 95 %)"
    )
    print(
        f"- false FAIL: {len(false_fail)}; false PASS: {len(false_pass)} (goals 0, 0); FAIL of a "
        f"true value inside its tolerance, whatever U: {len(wrong_fail)}"
    )
    print(
        f"- median U {median_u:.4f} against median |error| {median_err:.4f} "
        f"(ratio {median_u / max(median_err, 1e-12):.2f}; goal ≤ 2)"
    )
    verdicts = {}
    for r in measured:
        verdicts[(r["verdict"], r["truth_verdict"])] = (
            verdicts.get((r["verdict"], r["truth_verdict"]), 0) + 1
        )
    print(
        "- verdict (truth's): "
        + ", ".join(f"{v} ({t}) {n}" for (v, t), n in sorted(verdicts.items()))
    )
    for r in false_fail + false_pass:
        print(
            f"  - {r['part']} s{r['seed']} {r['name']}: {r['verdict']} with truth {r['truth']:.4f}"
        )
    for r in missing:
        print(f"  - not measured: {r['part']} s{r['seed']} {r['name']}: {r['note']}")


if __name__ == "__main__":
    main()
