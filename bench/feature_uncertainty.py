"""Do the features' uncertainty intervals cover the truth? The demo job over seeds.

The demo's part is a perfect Ø60 bore in the simulated cell (its mesh, a 360-gon, is round to
0.0011 mm), so the truth is known: diameter 60.000 mm, roundness 0.001 mm. For each seed the job
runs end to end; its measured surface is then rebuilt from the checkpoint and its features measured
with today's code the runner's way (errors drawn from the R-GPIS joint posterior; extreme-value
features' bias on its side), and again with independent errors of the posterior σ per point, with
and without the bias (without: the way before 2026-12-15, a symmetric ± U) for comparison. Prints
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

from metrology.measure import COVERAGE_K, decide


def _u(r) -> float:
    """The standard uncertainty of a result (its U on the side no bias extends)."""
    return (
        min(
            r.uncertainty, r.uncertainty_lower if r.uncertainty_lower is not None else r.uncertainty
        )
        / COVERAGE_K
    )


TRUTH = {
    "diameter": 60.0,
    "roundness": 30 * (1 - np.cos(np.pi / 360)),
}  # the 360-gon's radial range


def remeasure(run_dir: Path) -> dict[str, dict[str, object]]:
    """The run's features measured on its surface (rebuilt from the checkpoint) with today's code:
    the runner's way (joint posterior) and with independent per-point errors of the same σ."""
    from metrology.calibration import calibration_in_use
    from metrology.config import load_job
    from metrology.gpis import ERGPIS
    from metrology.measure import IndependentErrors, feature_result
    from metrology.run import measured_surface

    job = load_job(run_dir / "job.toml")
    state = dict(np.load(run_dir / "checkpoint.npz", allow_pickle=True))
    model = ERGPIS.from_state(job.gpis, np.random.default_rng(job.seed), state)
    surface = measured_surface(
        model, job, calibration_in_use(job, logging.getLogger(__name__)).tip_radius_mm
    )
    out: dict[str, dict[str, object]] = {}
    for name, errors in (
        ("joint posterior", model.surface_errors(surface.centres)),
        ("independent", IndependentErrors(model.surface_sigma_mm(surface.centres))),
    ):
        rng = np.random.default_rng([job.seed, 1])  # as the runner seeds its features
        for feature in job.features:
            r = feature_result(feature, surface.points, surface.normals, errors, rng)
            out.setdefault(feature.name, {})[name] = r
    return out


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--job", type=Path, default=ROOT / "jobs" / "demo.toml")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    ap.add_argument(
        "--parallel",
        type=int,
        default=1,
        help="runs at once (give each one thread: OMP_NUM_THREADS=1)",
    )
    ap.add_argument(
        "--out", type=Path, default=None, help="where the runs go; runs already there are reused"
    )
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="feature-uncertainty-"))
    print(
        f"# Feature uncertainty against the truth on {args.job.name} — "
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.machine()}, seeds "
        f"{' '.join(map(str, args.seeds))}, runs in {out}"
    )

    def one(seed: int) -> dict:
        done = sorted(
            (out / f"seed{seed}").glob("*/results.json")
        )  # a run left in --out by an earlier call
        if done:
            return json.loads(done[0].read_text()) | {"run_dir": str(done[0].parent)}
        return run(args.job, out / f"seed{seed}", f"seed = {seed}")

    with ThreadPoolExecutor(args.parallel) as pool:
        runs = list(pool.map(one, args.seeds))
    print(
        "| seed | feature | errors | value mm | error mm | interval (k = 2) mm | covers | verdict |"
    )
    print("|---|---|---|---|---|---|---|---|")
    covered: dict[tuple[str, str], list[bool]] = {}
    for seed, results in zip(args.seeds, runs, strict=True):
        if "error" in results:
            print(f"| {seed} | run failed: {results['error']} | | | | | | |")
            continue
        for name, by_method in remeasure(Path(results["run_dir"])).items():
            joint, indep = by_method["joint posterior"], by_method["independent"]
            truth = TRUTH[joint.type]
            before = decide(
                indep.measured,
                COVERAGE_K * _u(indep),
                joint.nominal,
                joint.tol_plus,
                joint.tol_minus,
            )
            rows = [
                (
                    "joint posterior + bias (now)",
                    joint.measured,
                    joint.uncertainty,
                    joint.uncertainty_lower,
                    joint.verdict,
                ),
                (
                    "independent + bias",
                    indep.measured,
                    indep.uncertainty,
                    indep.uncertainty_lower,
                    indep.verdict,
                ),
                ("independent, ± U (before)", indep.measured, COVERAGE_K * _u(indep), None, before),
            ]
            for method, value, U, U_lower, verdict in rows:
                below = U if U_lower is None else U_lower
                hit = value - below <= truth <= value + U
                covered.setdefault((name, method), []).append(hit)
                interval = f"+{U:.4f} / −{below:.4f}" if U_lower is not None else f"± {U:.4f}"
                print(
                    f"| {seed} | {name} | {method} | {value:.4f} | {value - truth:+.4f} | "
                    f"{interval} | {'yes' if hit else 'NO'} | {verdict} |"
                )
    print()
    print("| feature | errors | truth covered |")
    print("|---|---|---|")
    for (name, method), hits in covered.items():
        print(f"| {name} | {method} | {sum(hits)} of {len(hits)} |")


if __name__ == "__main__":
    main()
