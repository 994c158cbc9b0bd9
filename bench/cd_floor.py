"""The Chamfer distance a perfect reconstruction would score on each benchmark part.

The metric (paper §IV-C) compares the reconstruction with 2000 points sampled from the reference
surface. A reconstruction that lies exactly on the part still scores the mean squared distance from
its points to the nearest of those 2000 samples, which grows with the part's reachable area (about
area / (π · 2000) for a dense reconstruction). This prints that floor per part: the CD of 40,000
points sampled from the same reachable surface (another seed) against the metric's own 2000.

Usage: python bench/cd_floor.py [JOB ...]   (default: jobs/obj*.toml)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from metrology.config import load_job
from metrology.measure import reference_mesh, reference_samples

ROOT = Path(__file__).resolve().parents[1]
DENSE = 40_000


def main() -> None:
    jobs = [Path(p) for p in sys.argv[1:]] or sorted((ROOT / "jobs").glob("obj*.toml"))
    print("| object | CD floor mm² | dense → reference | reference → dense |")
    print("|---|---|---|---|")
    total = 0.0
    for path in jobs:
        job = load_job(path)
        mesh = reference_mesh(job.part)
        radius = job.probe_spec.tip_radius_mm
        lo, hi = job.part.workspace_min_mm, job.part.workspace_max_mm
        ref = reference_samples(
            mesh, lo, hi, radius, rng=np.random.default_rng(job.seed), start_mm=job.part.start_mm
        )
        dense = reference_samples(
            mesh,
            lo,
            hi,
            radius,
            n=DENSE,
            rng=np.random.default_rng(job.seed + 1000),
            start_mm=job.part.start_mm,
        )
        a = float(np.mean(cKDTree(ref).query(dense)[0] ** 2))
        b = float(np.mean(cKDTree(dense).query(ref)[0] ** 2))
        total += a + b
        print(f"| {path.stem.split('-')[0]} | {a + b:.3f} | {a:.3f} | {b:.3f} |", flush=True)
    print(f"| average | {total / len(jobs):.3f} | | |")


if __name__ == "__main__":
    main()
