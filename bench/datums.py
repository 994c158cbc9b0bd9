"""Known answers for datums and geometrical tolerances (issue 19, in the spirit of ISO 10360-6).

The block of tests/known_parts.py — datum faces A, B, C, a bore D tilted and moved, a counterbore
off its axis, a tilted bottom face and a face at 60° + an error to A — at random poses (translation
±150 mm, tilt ±3° about x and y, any turn about z), sampled with noise of σ along the normals. For
each characteristic: the error of the value against the truth (computed from the true geometry),
its U, and whether the interval [v − U_lower, v + U] covers the truth (to 1 nm: noise-free the
value and the truth differ by rounding, and U is 0); for the A|B|C frame the
error of its origin and axes against the pose. Noise-free the errors are rounding (< 1 µm).
Usage: OMP_NUM_THREADS=1 python bench/datums.py [--poses 100] [--sigma 0 0.003 0.02]
"""

from __future__ import annotations

import argparse
import platform
import sys
from datetime import UTC, datetime

import numpy as np
from _runs import ROOT

sys.path.insert(0, str(ROOT))

from metrology.measure import feature_result, measure_frame  # noqa: E402
from tests.known_parts import block, sections  # noqa: E402
from tests.test_datums import CHARACTERISTICS  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--poses", type=int, default=100)
    parser.add_argument("--sigma", type=float, nargs="+", default=[0.0, 0.003, 0.02])
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args()
    print(
        f"# bench/datums.py — {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.node()}, "
        f"{args.poses} poses per σ"
    )
    for sigma in args.sigma:
        rng = np.random.default_rng([args.seed, int(sigma * 1e6)])
        rows = {name: [] for name in CHARACTERISTICS}
        origin_err, axis_err = [], []
        for _ in range(args.poses):
            pose = (*rng.uniform(-150, 150, 3), *rng.uniform(-3, 3, 2), rng.uniform(-180, 180))
            known = block(rng, pose, sigma_mm=sigma)
            found = sections(known)
            frame = measure_frame([found["A"], found["B"], found["C"]], known.points, known.normals)
            origin_err.append(float(np.linalg.norm(frame.origin - known.translation)))
            cosines = np.einsum("ij,ji->i", frame.axes, known.rotation)
            axis_err.append(float(np.degrees(np.arccos(np.clip(cosines, -1, 1))).max()))
            for name in CHARACTERISTICS:
                f = found[name]
                datums = [found[d] for d in f.datums or ()]
                r = feature_result(f, known.points, known.normals, sigma, rng, datums=datums)
                lower = r.uncertainty_lower if r.uncertainty_lower is not None else r.uncertainty
                truth = known.truth[name]
                slack = 1e-6  # 1 nm: noise-free, value and truth differ by rounding, U by 0
                covered = r.measured - lower - slack <= truth <= r.measured + r.uncertainty + slack
                rows[name].append((r.measured - truth, r.uncertainty, lower, covered))
        print(f"\n## σ = {sigma * 1000:g} µm along the normals\n")
        print(
            "| characteristic | error mean | error sd | max abs error | U mean "
            "| U_lower mean | covered |"
        )
        print("|---|---|---|---|---|---|---|")
        for name, values in rows.items():
            a = np.array(values, dtype=float)
            print(
                f"| {name} | {a[:, 0].mean() * 1000:+.2f} µm | {a[:, 0].std() * 1000:.2f} µm | "
                f"{np.abs(a[:, 0]).max() * 1000:.2f} µm | {a[:, 1].mean() * 1000:.2f} µm | "
                f"{a[:, 2].mean() * 1000:.2f} µm | {int(a[:, 3].sum())}/{len(a)} |"
            )
        print(
            f"\nA|B|C frame: origin error max {max(origin_err) * 1000:.3f} µm "
            f"(mean {np.mean(origin_err) * 1000:.3f}), axes' angle error max "
            f"{max(axis_err) * 3600:.2f}″ (mean {np.mean(axis_err) * 3600:.2f}″)"
        )


if __name__ == "__main__":
    main()
