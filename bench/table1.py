"""Table I: the eight benchmark parts, ours beside the paper's figures.

Runs jobs/obj1-*.toml ... jobs/obj8-*.toml (each in its own process, so peak memory is per job)
and prints CD (mm²), RMSD (mm), diameter error (mm), arm time, wall time and peak memory.
Usage: python bench/table1.py [--only obj1 obj5] [--out DIR]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
from datetime import UTC, datetime
from pathlib import Path

from _runs import ROOT, fmt, run

PAPER = {  # Table I of the paper: CD mm², RMSD mm, diameter error mm, run time
    "obj1": (3.02, 0.85, 3.81, "6m18s"),
    "obj2": (4.50, 1.10, 2.10, "6m03s"),
    "obj3": (4.35, 5.17, 4.89, "6m15s"),
    "obj4": (8.53, 2.81, 5.29, "8m39s"),
    "obj5": (7.54, 1.94, 2.12, "25m00s"),
    "obj6": (2.86, 1.19, 0.97, "14m19s"),
    "obj7": (3.01, 1.22, 1.08, "18m15s"),
    "obj8": (8.80, 2.09, 2.66, "21m39s"),
}


def mmss(seconds: float) -> str:
    return f"{int(seconds // 60)}m{int(seconds % 60):02d}s"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="table1-"))
    print(
        f"# Table I — {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.machine()}, runs in {out}"
    )
    print(
        "| object | CD mm² (paper) | RMSD mm (paper) | dia. err. mm (paper) | coverage | updates "
        "| contacts | arm time (paper) | wall time | peak MB |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    sums, n = [0.0, 0.0, 0.0], 0
    for job in sorted((ROOT / "jobs").glob("obj*.toml")):
        key = job.name.split("-")[0]
        if args.only and key not in args.only:
            continue
        r = run(job, out)
        p = PAPER[key]
        if "error" in r:
            print(f"| {key} | failed: {r['error']} |")
            continue
        m, s = r["metrics"], r["stats"]
        print(
            f"| {key} | {fmt(m['chamfer_mm2'])} ({p[0]}) | {fmt(m['rmsd_mm'])} ({p[1]}) | "
            f"{fmt(m['diameter_error_mm'])} ({p[2]}) | {m['coverage']:.0%} | {s['updates']} | "
            f"{s['contacts']} | {mmss(s['arm_time_s'])} ({p[3]}) | {s['wall_time_s']:.0f} s | "
            f"{s['peak_memory_mb']:.0f} |",
            flush=True,
        )
        if m["diameter_error_mm"] is not None:
            sums = [
                sums[0] + m["chamfer_mm2"],
                sums[1] + m["rmsd_mm"],
                sums[2] + m["diameter_error_mm"],
            ]
            n += 1
    if n:
        print(
            f"| average | {sums[0] / n:.3f} (5.270) | {sums[1] / n:.3f} (2.046) | "
            f"{sums[2] / n:.3f} (2.865) | | | | | | |"
        )


if __name__ == "__main__":
    main()
