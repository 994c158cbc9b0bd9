"""The GP point filter and the bound on the training sets (issue #4, item 5) against accuracy.

Runs one job (OBJ.1 by default) with the filter off (the default), on, and with `max_points` alone,
for each of the given job seeds, and prints the means of CD, RMSD and diameter error with the
final training-set sizes and the wall time: the filter stays off by default until this shows it
does not hurt accuracy. Usage: python bench/point_filter.py [--job jobs/X.toml] [--seeds 1 2 3]
[--max-points 2000] [--out DIR]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from _runs import ROOT, fmt, run


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--job", type=Path, default=ROOT / "jobs" / "obj1-cylindrical-hole.toml")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument(
        "--max-points",
        type=int,
        default=2000,
        help="the bound of the third variant (per training set)",
    )
    ap.add_argument(
        "--variants", type=int, nargs="+", default=[1, 2, 3], help="which of the three to run"
    )
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="point-filter-"))
    variants = [
        ("filter off (default)", ""),
        ("point filter", "gpis.point_filter = true"),
        (f"max_points {args.max_points}", f"gpis.max_points = {args.max_points}"),
    ]
    print(
        f"# GP point filter on {args.job.name} — {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, "
        f"{platform.machine()}, seeds {' '.join(map(str, args.seeds))} (means; CD per seed in the "
        f"last column), runs in {out}"
    )
    print(
        "| variant | CD mm² | RMSD mm | dia. err. mm | coverage | E-GPIS pts | R-GPIS pts | wall "
        "time s | CD per seed |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for i, (name, overrides) in enumerate(variants, 1):
        if i not in args.variants:
            continue
        rows = []
        for seed in args.seeds:
            r = run(args.job, out / f"v{i}-s{seed}", f"{overrides}\nseed = {seed}")
            if "error" in r:
                print(f"| {name} | failed (seed {seed}): {r['error']} |", flush=True)
                break
            rows.append(r)
        else:

            def mean(get, rows=rows):
                return float(np.mean([get(r) for r in rows]))

            m = {
                k: mean(lambda r, k=k: r["metrics"][k])
                for k in ("chamfer_mm2", "rmsd_mm", "diameter_error_mm", "coverage")
            }
            e, rg = (
                mean(lambda r: r["stats"]["gp_points"]["e_gpis"]),
                mean(lambda r: r["stats"]["gp_points"]["r_gpis"]),
            )
            print(
                f"| {name} | {fmt(m['chamfer_mm2'])} | {fmt(m['rmsd_mm'])} | "
                f"{fmt(m['diameter_error_mm'])} | {m['coverage']:.0%} | {e:.0f} | {rg:.0f} | "
                f"{mean(lambda r: r['stats']['wall_time_s']):.0f} | "
                + " ".join(fmt(r["metrics"]["chamfer_mm2"]) for r in rows)
                + " |",
                flush=True,
            )


if __name__ == "__main__":
    main()
