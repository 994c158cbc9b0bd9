"""Do the features' uncertainty intervals cover the truth? The demo job over seeds.

The demo's part is a perfect Ø60 bore in the simulated cell (its mesh, a 360-gon, is round to
0.0011 mm), so the truth is known: diameter 60.000 mm, roundness 0.001 mm. For each seed the job
runs end to end (its features measured the runner's way: errors drawn from the R-GPIS joint
posterior, form's noise floor below); the same measured surface is then measured again with
independent errors of the posterior σ per point, with and without the noise floor (without: the
way before 2026-12-15, a symmetric ± U) for comparison. Prints
each feature's value, error against the truth, interval and whether it covers the truth, and the
verdict; then the coverage per feature and method.
Usage: OMP_NUM_THREADS=1 python bench/feature_uncertainty.py [--seeds 1 2 3 4 5 6] [--parallel 2]
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import tempfile
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from _runs import ROOT, run

from metrology.features import decide

TRUTH = {"diameter": 60.0, "roundness": 30 * (1 - np.cos(np.pi / 360))}  # the 360-gon's radial range


def independent(run_dir: Path) -> dict[str, tuple[float, float, float | None, str]]:
    """The run's features measured again on its surface, with independent per-point errors."""
    from metrology.features import IndependentErrors, feature_result
    from metrology.gpis import ERGPIS
    from metrology.job import load_job
    from metrology.runner import calibration_in_use, measured_surface

    job = load_job(run_dir / "job.toml")
    state = dict(np.load(run_dir / "checkpoint.npz", allow_pickle=True))
    model = ERGPIS.from_state(job.gpis, np.random.default_rng(job.seed), state)
    surface = measured_surface(model, job, calibration_in_use(job, logging.getLogger(__name__)).tip_radius_mm)
    errors = IndependentErrors(model.surface_sigma_mm(surface.centres))
    rng = np.random.default_rng([job.seed, 1])
    out = {}
    for feature in job.features:
        r = feature_result(feature, surface.points, surface.normals, errors, rng)
        out[feature.name] = (r.measured, r.uncertainty, r.uncertainty_lower, r.verdict)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--job", type=Path, default=ROOT / "jobs" / "demo.toml")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    ap.add_argument("--parallel", type=int, default=1, help="runs at once (give each one thread: OMP_NUM_THREADS=1)")
    ap.add_argument("--out", type=Path, default=None, help="where the runs go; runs already there are reused")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="feature-uncertainty-"))
    print(f"# Feature uncertainty against the truth on {args.job.name} — {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, "
          f"{platform.machine()}, seeds {' '.join(map(str, args.seeds))}, runs in {out}")
    def one(seed: int) -> dict:
        done = sorted((out / f"seed{seed}").glob("*/results.json"))  # a run left in --out by an earlier call
        if done:
            return json.loads(done[0].read_text()) | {"run_dir": str(done[0].parent)}
        return run(args.job, out / f"seed{seed}", f"seed = {seed}")

    with ThreadPoolExecutor(args.parallel) as pool:
        runs = list(pool.map(one, args.seeds))
    print("| seed | feature | errors | value mm | error mm | interval (k = 2) mm | covers | verdict |")
    print("|---|---|---|---|---|---|---|---|")
    covered: dict[tuple[str, str], list[bool]] = {}
    for seed, results in zip(args.seeds, runs, strict=True):
        if "error" in results:
            print(f"| {seed} | run failed: {results['error']} | | | | | | |")
            continue
        again = independent(Path(results["run_dir"]))
        for f in results["features"]:
            truth = TRUTH[f["type"]]
            value, U, U_lower, verdict = again[f["name"]]
            before = decide(value, U, 0.0 if f["type"] == "roundness" else f["nominal"], f["tol_plus"], f["tol_minus"])
            rows = [("joint posterior + floor", (f["measured"], f["uncertainty"], f.get("uncertainty_lower"), f["verdict"])),
                    ("independent + floor", again[f["name"]]), ("independent, ± U (before)", (value, U, None, before))]
            for method, (value, U, U_lower, verdict) in rows:
                below = U if U_lower is None else U_lower
                hit = value - below <= truth <= value + U
                covered.setdefault((f["name"], method), []).append(hit)
                interval = f"+{U:.4f} / −{below:.4f}" if U_lower is not None else f"± {U:.4f}"
                print(f"| {seed} | {f['name']} | {method} | {value:.4f} | {value - truth:+.4f} | {interval} | "
                      f"{'yes' if hit else 'NO'} | {verdict} |")
    print()
    print("| feature | errors | truth covered |")
    print("|---|---|---|")
    for (name, method), hits in covered.items():
        print(f"| {name} | {method} | {sum(hits)} of {len(hits)} |")


if __name__ == "__main__":
    main()
