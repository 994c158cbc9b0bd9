"""Cost curves of the GP solvers against the number of training points N: one planner query (the
probe's variance, mean and both gradients) and one update (the next 40 points), exact vs inducing.

The data are what an exterior exploration gives, on a long generated part (z = 10 + 8 sin(x/30)
cos(y/25) mm, 100 mm wide, as long as N needs at OBJ.6's density): boustrophedon strokes of
probe-centre contacts 1 mm apart (label 0) and void points 2 mm apart above them (label 1), in
acquisition order, the E-GPIS's training set. Each GP is built on the first N points, then timed
on the next ones. Usage:

    python bench/scale.py [--sizes 1000 2000 ...] [--solvers exact inducing] [--device cpu]
        [--exact-max 20000] [--plot FILE]

One torch thread unless --threads says otherwise. Prints a markdown table; --plot writes the
curves (log-log) as a PNG.

    python bench/scale.py --replay RUNDIR [RUNDIR ...]

instead measures finished runs again from their checkpoints (`metrology reevaluate`, each in its
own process) with the GP exact and on inducing points: the same trajectory, so what differs is
the model alone — the metrics, each feature's value and U.

    python bench/scale.py --end CHECKPOINT.npz [--solvers exact inducing] [--tail 600]

measures what the planner pays at the end of a run: the last updates of each GP again (the
checkpoint's final training sets, default spacings) and the query `ERGPIS.query` makes at the
probe (the E-GPIS's variance and gradients, the R-GPIS's mean and gradient).

    python bench/scale.py --candidates CHECKPOINT.npz

compares the candidates on a run's final training sets (its R-GPIS and E-GPIS) against the exact
GP: local exact GPs conditioned on the points within a radius of each query (the screening a
partition into local GPs would rely on), and the inducing-point GP at several spacings.
Queries: --queries of the run's contacts (200) and as many points 2 mm (sd) off them; errors as
surface position (the mean's error over the exact gradient's norm), relative variance, time per
point.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import tomli_w
import torch

from metrology.gpis import ExactGP, InducingGP, make_kernel

BATCH = 40  # points an update adds (OBJ.6: 35 on average)


def long_part(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n training points in acquisition order (see the module's docstring)."""
    pts, labels = [], []
    have, x, direction = 0, 0.0, 1
    ys = np.arange(-50.0, 50.0, 1.0)
    while have < n:
        y = ys if direction > 0 else ys[::-1]
        surface = 10 + 8 * np.sin(x / 30) * np.cos(y / 25)
        contacts = np.c_[np.full(len(y), x), y, surface + rng.normal(0, 0.02, len(y))]
        lift = rng.uniform(2, 12, len(y) // 2)
        void = np.c_[np.full(len(lift), x), y[::2], surface[::2] + lift]
        for c, v in zip(np.array_split(contacts, 10), np.array_split(void, 10), strict=True):
            pts += [c, v]
            labels += [np.zeros(len(c)), np.ones(len(v))]
        have += len(contacts) + len(void)
        x += 1.5
        direction = -direction
    return np.concatenate(pts)[:n], np.concatenate(labels)[:n]


def make(solver: str, device: str):
    kernel = make_kernel("se", 10.0)
    if solver == "exact":
        return ExactGP(kernel, 0.05, 1.0, device)
    return InducingGP(kernel, 0.05, 1.0, device, 4.0)  # the E-GPIS's default exploration_spacing


def sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def measure(solver: str, n: int, device: str, X: np.ndarray, y: np.ndarray) -> dict:
    gp = make(solver, device)
    t0 = time.perf_counter()
    gp.add(X[:n], y[:n])
    sync(device)
    build = time.perf_counter() - t0
    updates, queries = [], []
    for k in range(5):
        lo = n + k * BATCH
        t0 = time.perf_counter()
        gp.add(X[lo : lo + BATCH], y[lo : lo + BATCH])
        sync(device)
        updates.append(time.perf_counter() - t0)
        for j in range(6):
            x = X[lo + j : lo + j + 1] + np.array([[0.0, 0.0, 3.0]])
            t0 = time.perf_counter()
            gp.predict(x, gradients=True)
            sync(device)
            queries.append(time.perf_counter() - t0)
    return {
        "build_s": build,
        "update_ms": 1e3 * float(np.median(updates)),
        "query_ms": 1e3 * float(np.median(queries)),
        "inducing": getattr(gp, "m", None),
    }


def replay(run_dir: str) -> None:
    """A finished run re-evaluated with each solver from its own checkpoint (see the docstring)."""
    src = Path(run_dir)
    print(f"\n{src} ({json.loads((src / 'results.json').read_text())['job_name']})")
    print("| solver | CD mm² | RMSD mm | dia. err. mm | σ median mm | feature: value (U+ / U−) |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for solver in ("exact", "inducing"):
            copy = Path(tmp) / solver / "source"
            shutil.copytree(src, copy)
            job = tomllib.loads((copy / "job.toml").read_text())
            job.setdefault("gpis", {})["solver"] = solver
            (copy / "job.toml").write_text(tomli_w.dumps(job))
            cmd = [
                sys.executable,
                "-m",
                "metrology",
                "reevaluate",
                str(copy),
                "--job",
                str(src / "job.toml"),
                "--out",
                str(Path(tmp) / solver / "out"),
                "--quiet",
            ]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                print(f"| {solver} | failed: {proc.stderr.strip().splitlines()[-1]} |")
                continue
            r = json.loads((Path(tmp) / solver / "out" / "results.json").read_text())
            m = r["metrics"]
            feats = "; ".join(
                f"{f['name']} {f['measured']:.4f} (+{f['uncertainty']:.4f} / "
                f"−{f['uncertainty_lower'] or f['uncertainty']:.4f})"
                for f in r["features"]
                if f["measured"] is not None
            )
            print(
                f"| {solver} | {m['chamfer_mm2']:.4f} | {m['rmsd_mm']:.4f} | "
                f"{m['diameter_error_mm'] or float('nan'):.4f} | "
                f"{m['surface_sigma_mm_median']:.4f} | {feats} |",
                flush=True,
            )


def candidates(path: str, n_queries: int) -> None:
    """The candidates against the exact GP on a checkpoint's training sets (see the docstring)."""
    from scipy.spatial import cKDTree

    d = np.load(path)
    kernel = make_kernel("se", 10.0)
    rng = np.random.default_rng(0)
    c = d["contacts"][rng.choice(len(d["contacts"]), n_queries, replace=False)]
    q = np.r_[c, c + rng.normal(scale=2.0, size=c.shape)]
    print(f"\n{path}: {int(d['updates'])} updates")
    print(
        "| GP | N | candidate | points per query / M | surface position p99 / max µm "
        "(on / off the surface) | variance rel. err. p99 | ms per point |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, X, y, prior in (("R", d["r_X"], d["r_y"], 0.0), ("E", d["e_X"], d["e_y"], 1.0)):
        exact = ExactGP(kernel, 0.05, prior, "cpu")
        exact.add(X, y)
        ref = exact.predict(q, gradients=True)
        g = np.linalg.norm(ref["mean_grad"], axis=1)
        n = len(X)

        def row(label, size, mean, var, ms, ref=ref, g=g, name=name, n=n):
            pos = np.abs(mean - ref["mean"]) / g * 1e3
            rel = np.percentile(np.abs(var - ref["var"]) / ref["var"], 99)
            print(
                f"| {name}-GPIS | {n:,} | {label} | {size} | "
                f"{np.percentile(pos[:n_queries], 99):.2f} / {pos[:n_queries].max():.2f} "
                f"({np.percentile(pos[n_queries:], 99):.1f} off) | {rel:.2g} | {ms:.2f} |",
                flush=True,
            )

        tree = cKDTree(X)
        for radius in (20.0, 30.0, 40.0):
            mean, var, sizes = np.empty(len(q)), np.empty(len(q)), []
            t0 = time.perf_counter()
            for i, x in enumerate(q):
                idx = tree.query_ball_point(x, radius)
                local = ExactGP(kernel, 0.05, prior, "cpu")
                local.add(X[idx], y[idx])
                p = local.predict(x[None])
                mean[i], var[i] = p["mean"][0], p["var"][0]
                sizes.append(len(idx))
            ms = 1e3 * (time.perf_counter() - t0) / len(q)
            row(f"local exact GP, r = {radius:g} mm", f"{np.mean(sizes):,.0f}", mean, var, ms)
        for spacing in (2.5, 3.0, 4.0):
            ind = InducingGP(kernel, 0.05, prior, "cpu", spacing)
            ind.add(X, y)
            t0 = time.perf_counter()
            p = ind.predict(q, gradients=True)
            ms = 1e3 * (time.perf_counter() - t0) / len(q)
            row(f"inducing, spacing {spacing:g} mm", f"{ind.m:,}", p["mean"], p["var"], ms)


def end_of_run(path: str, solvers: list[str], tail: int) -> None:
    """The planner's costs at the end of a run, from its checkpoint: each GP (E-GPIS on the
    exploration spacing, R-GPIS on the surface spacing, the defaults) built on its final training
    set less the last `tail` points, which then come in update-sized batches (the run's own
    points per update); then what `ERGPIS.query` asks at the probe, 60 times near the last
    contact: the E-GPIS's variance and both gradients, the R-GPIS's mean and gradient."""
    d = np.load(path)
    kernel = make_kernel("se", 10.0)
    updates = int(d["updates"])
    print(f"\n{path}: {updates} updates; the last {tail} points of each GP replayed")
    print(
        "| solver | GP | N | M | update ms median / max (CPU ms) "
        "| planner query (both GPs) ms median / p90 |"
    )
    print("|---|---|---|---|---|---|")
    probe = d["contacts"][-1] + 0.5 * d["normals"][-1]
    for solver in solvers:
        gps, rows = {}, []
        for name, spacing, prior in (("E", 4.0, 1.0), ("R", 2.5, 0.0)):
            X, y = d[f"{name.lower()}_X"], d[f"{name.lower()}_y"]
            batch = max(1, round(len(X) / max(updates, 1)))
            gp = (
                ExactGP(kernel, 0.05, prior, "cpu")
                if solver == "exact"
                else InducingGP(kernel, 0.05, prior, "cpu", spacing)
            )
            gp.add(X[:-tail], y[:-tail])
            wall, cpu = [], []
            for i in range(len(X) - tail, len(X), batch):
                t0, c0 = time.perf_counter(), time.process_time()
                gp.add(X[i : i + batch], y[i : i + batch])
                wall.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
            gps[name] = gp
            rows.append((name, gp.n, getattr(gp, "m", None), wall, cpu))
        queries = []
        for j in range(65):
            x = (probe + 0.05 * j * np.array([1.0, 0.5, 0.0]))[None]
            t0 = time.perf_counter()
            gps["E"].predict(x, gradients=True)
            gps["R"].predict(x, variance=False, gradients=True)
            queries.append(time.perf_counter() - t0)
        q = 1e3 * np.array(queries[5:])
        for name, n, m, wall, cpu in rows:
            print(
                f"| {solver} | {name}-GPIS | {n:,} | {'–' if m is None else f'{m:,}'} | "
                f"{1e3 * np.median(wall):.0f} / {1e3 * max(wall):.0f} "
                f"({1e3 * np.median(cpu):.0f}) | "
                f"{np.median(q):.2f} / {np.percentile(q, 90):.2f} |",
                flush=True,
            )
        del gps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--sizes", type=int, nargs="*", default=[1000, 2000, 5000, 10000, 20000, 35000, 50000]
    )
    ap.add_argument("--solvers", nargs="*", default=["exact", "inducing"])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--exact-max", type=int, default=20000, help="largest N the exact GP runs at")
    ap.add_argument("--plot", default=None)
    ap.add_argument("--replay", nargs="*", default=None, help="finished run directories")
    ap.add_argument("--candidates", default=None, help="a run's checkpoint.npz")
    ap.add_argument("--queries", type=int, default=200, help="contacts queried by --candidates")
    ap.add_argument("--end", default=None, help="a run's checkpoint.npz: the planner's costs there")
    ap.add_argument("--tail", type=int, default=600, help="points --end replays in updates")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.end:
        end_of_run(args.end, args.solvers, args.tail)
        return
    if args.candidates:
        candidates(args.candidates, args.queries)
        return
    if args.replay:
        for run_dir in args.replay:
            replay(run_dir)
        return
    X, y = long_part(max(args.sizes) + 6 * BATCH, np.random.default_rng(0))
    print(
        f"# GP cost against N — {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.machine()}, "
        f"{args.device}, {args.threads} thread(s), part {X[:, 0].max():.0f} x 100 mm"
    )
    print("| solver | N | inducing M | build s | update ms | query ms | peak RSS MB |")
    print("|---|---|---|---|---|---|---|")
    curves: dict[str, list[tuple[int, float, float]]] = {}
    for solver in args.solvers:
        for n in args.sizes:
            if solver == "exact" and n > args.exact_max:
                continue
            r = measure(solver, n, args.device, X, y)
            rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            m = "–" if r["inducing"] is None else f"{r['inducing']:,}"
            print(
                f"| {solver} | {n:,} | {m} | {r['build_s']:.1f} | {r['update_ms']:.1f} | "
                f"{r['query_ms']:.2f} | {rss:,.0f} |",
                flush=True,
            )
            curves.setdefault(solver, []).append((n, r["update_ms"], r["query_ms"]))
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        for solver, rows in curves.items():
            n, upd, qry = (np.array(c) for c in zip(*rows, strict=True))
            ax.loglog(n, upd, "o-", label=f"{solver}: update (40 points)")
            ax.loglog(n, qry, "s--", label=f"{solver}: planner query")
        ax.axhline(300, color="grey", lw=0.8, ls=":")
        ax.axhline(5, color="grey", lw=0.8, ls=":")
        ax.set_xlabel("training points N")
        ax.set_ylabel("time (ms)")
        ax.set_title(f"GP cost against N ({args.device}, {args.threads} thread)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)


if __name__ == "__main__":
    main()
