"""Table II: the ablations on OBJ.1, ours beside the paper's figures.

(1) full framework; (2) without the global policy; (3) without contact recovery; (4) without
both; (5) the single-GPIS baseline of Driess et al. (one GPIS, neither policy); (6) the baseline
with our global policy. Usage: python bench/table2.py [--out DIR] [--seeds 1 2 3]
One run per variant is one trajectory: on OBJ.1, where every variant covers most of the bore, the
differences between variants are of the order of the seed-to-seed spread, so --seeds averages.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from _runs import ROOT, fmt, run

VARIANTS = [
    ("Full framework", "", (3.02, 0.85, 3.81)),
    ("w/o global policy", "exploration.global_policy = false", (5.91, 2.32, 4.65)),
    ("w/o recontact policy", "exploration.recontact_policy = false", (7.78, 2.85, 5.14)),
    (
        "w/o global + recontact",
        "exploration.global_policy = false\nexploration.recontact_policy = false",
        (19.92, 5.41, None),
    ),
    (
        "Driess et al. (single GPIS)",
        'gpis.model = "single"\nexploration.global_policy = false\n'
        "exploration.recontact_policy = false",
        (12.45, 2.49, 14.18),
    ),
    (
        "Driess et al. + global policy",
        'gpis.model = "single"\nexploration.recontact_policy = false',
        (11.02, 2.35, 11.47),
    ),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=None,
        help="run every variant with each of these job seeds and print the means (default: the "
        "job's seed)",
    )
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="table2-"))
    job = ROOT / "jobs" / "obj1-cylindrical-hole.toml"
    seeds = args.seeds or [None]
    print(
        f"# Table II (OBJ.1) — {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.machine()}, runs "
        f"in {out}"
        + (
            f", seeds {' '.join(map(str, seeds))} (means; CD per seed in the last column)"
            if args.seeds
            else ""
        )
    )
    print(
        "| variant | CD mm² (paper) | RMSD mm (paper) | dia. err. mm (paper) | coverage | arm "
        "time s | wall time s |" + (" CD per seed |" if args.seeds else "")
    )
    print("|---|---|---|---|---|---|---|" + ("---|" if args.seeds else ""))
    for i, (name, overrides, paper) in enumerate(VARIANTS, 1):
        rows = []
        for seed in seeds:
            extra = "" if seed is None else f"\nseed = {seed}"
            r = run(job, out / (f"v{i}" if seed is None else f"v{i}-s{seed}"), overrides + extra)
            if "error" in r:
                print(f"| ({i}) {name} | failed (seed {seed}): {r['error']} |", flush=True)
                break
            rows.append(r)
        else:
            m = {
                k: float(np.mean([r["metrics"][k] for r in rows]))
                for k in ("chamfer_mm2", "rmsd_mm", "diameter_error_mm", "coverage")
            }
            s = {
                k: float(np.mean([r["stats"][k] for r in rows]))
                for k in ("arm_time_s", "wall_time_s")
            }
            per_seed = (
                " " + " ".join(fmt(r["metrics"]["chamfer_mm2"]) for r in rows) + " |"
                if args.seeds
                else ""
            )
            print(
                f"| ({i}) {name} | {fmt(m['chamfer_mm2'])} ({fmt(paper[0], 2)}) | "
                f"{fmt(m['rmsd_mm'])} ({fmt(paper[1], 2)}) | {fmt(m['diameter_error_mm'])} "
                f"({fmt(paper[2], 2)}) | {m['coverage']:.0%} | {s['arm_time_s']:.0f} | "
                f"{s['wall_time_s']:.0f} |{per_seed}",
                flush=True,
            )


if __name__ == "__main__":
    main()
