"""ER-GPIS speed against a gpytorch ExactGP refit-per-update baseline, in one run.

For N contacts on the OBJ.1 probe-centre surface (a cylinder r = 20 mm) plus N/2 void points
inside it, as an explorer makes them: both ER-GPIS models hold 1.5 N points. Measures
  - add: one update of 20 contacts + 10 void points (both models),
  - refactor: the periodic refactorisation of both factors, per update, amortised over its period,
  - query: σ²_E, ∇σ²_E, μ_R, ∇μ_R at the probe (both models), the first after that update,
  - planner step = add + refactor + query (the rate the exploration loop can run at), the mean of
    20 in sequence, so the occasional fold of the factor's tail and the lazy solves are counted; the
    median of three such sequences on fresh models (--repeats), with their range,
  - a 10,000-point E-GPIS variance batch, surface extraction (points, and the marching-cubes
    mesh) over the bore workspace,
  - peak resident memory (and GPU memory on CUDA).
The baseline (metrology.gpis.reference: fixed hyperparameters, float64, Cholesky at any size,
exact variances) is checked to agree with ours to 1e-6 before it is timed; its planner step is
a refit of both models with the new points plus the same query, gradients by autograd.

Usage: python bench/gpis_speed.py [--sizes 250 500 1000 2000 4000] [--device auto]
"""

from __future__ import annotations

import argparse
import platform
import resource
import time

import numpy as np
import torch

from metrology.config import GpisSection
from metrology.gpis import ERGPIS, resolve_device
from metrology.gpis.reference import GPyTorchReference


def bore(n, rng):
    th, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(-18, -2, n)
    contacts = np.c_[20 * np.cos(th), 20 * np.sin(th), z] + rng.normal(0, 0.05, (n, 3))
    m = n // 2
    rv, tv, zv = (
        18 * np.sqrt(rng.uniform(0, 1, m)),
        rng.uniform(0, 2 * np.pi, m),
        rng.uniform(-18, -2, m),
    )
    return contacts, np.c_[rv * np.cos(tv), rv * np.sin(tv), zv]


def timed(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def baseline_step(er, contacts, void, probe):
    """Refit both models in gpytorch with the new points, then the planner query by autograd."""
    cfg = er.cfg
    e = GPyTorchReference(cfg.kernel, cfg.length_scale_mm, cfg.noise_std, 1.0, cfg.signal_variance)
    r = GPyTorchReference(cfg.kernel, cfg.length_scale_mm, cfg.noise_std, 0.0, cfg.signal_variance)
    e.add(
        np.r_[er.egpis.X, contacts, void],
        np.r_[er.egpis.y, np.zeros(len(contacts)), np.ones(len(void))],
    )
    r.add(
        np.r_[er.rgpis.X, contacts, void[: len(contacts)]],
        np.r_[er.rgpis.y, np.ones(len(contacts)), np.zeros(min(len(void), len(contacts)))],
    )
    import gpytorch

    x = torch.tensor(probe[None], dtype=torch.float64, requires_grad=True)
    with gpytorch.settings.max_cholesky_size(10**6), gpytorch.settings.fast_pred_var(False):
        fe = e.model(x)
        torch.autograd.grad(fe.variance.sum(), x)
        fr = r.model(x)
        torch.autograd.grad(fr.mean.sum(), x)


def check_agreement(er, rng):
    cfg = er.cfg
    ref = GPyTorchReference(
        cfg.kernel, cfg.length_scale_mm, cfg.noise_std, 1.0, cfg.signal_variance
    )
    ref.add(er.egpis.X, er.egpis.y)
    q = np.c_[rng.uniform(-20, 20, (200, 2)), rng.uniform(-18, -2, 200)]
    ours, theirs = er.egpis.predict(q), ref.predict(q)
    err = max(
        np.abs(ours["mean"] - theirs["mean"]).max(), np.abs(ours["var"] - theirs["var"]).max()
    )
    if err > 1e-6:
        raise SystemExit(
            f"baseline disagrees with ours by {err:.2e} > 1e-6: not timing a wrong baseline"
        )
    return err


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--sizes", type=int, nargs="+", default=[250, 500, 1000, 2000, 4000])
    ap.add_argument("--device", default="auto")
    ap.add_argument(
        "--baseline-max", type=int, default=4000, help="largest N to time the baseline at"
    )
    ap.add_argument(
        "--repeats", type=int, default=3, help="fresh models whose planner-step means are medianed"
    )
    args = ap.parse_args()
    device = resolve_device(args.device)
    cfg = GpisSection(device=device.type)
    print(
        f"device: {device} "
        f"({torch.cuda.get_device_name() if device.type == 'cuda' else platform.processor()}), "
        f"torch {torch.__version__}, threads {torch.get_num_threads()}, kernel {cfg.kernel} l = "
        f"{cfg.length_scale_mm} mm, noise {cfg.noise_std}"
    )
    header = (
        "N",
        "GP pts",
        "add ms",
        "refactor ms",
        "query ms",
        "step ms (range)",
        "step Hz",
        "var10k ms",
        "extract s",
        "mesh s",
        "base step ms",
        "speed-up",
        "agree",
        "peak RSS MB",
    )
    print(" | ".join(header))
    for n in args.sizes:
        print(measure(n, cfg, device, n <= args.baseline_max, args.repeats), flush=True)


def built(n: int, cfg: GpisSection) -> ERGPIS:
    """ER-GPIS over N bore contacts and N/2 void points, added 200 contacts at a time."""
    contacts, void = bore(n, np.random.default_rng(n))
    er = ERGPIS(cfg, np.random.default_rng(0))
    for i in range(0, n, 200):
        er.update(contacts[i : i + 200], void[i // 2 : (i + 200) // 2])
    return er


def planner_steps(er: ERGPIS, n: int, probe: np.ndarray) -> tuple[float, float, float]:
    """Mean add and query times (s) over 20 planner steps in the loop's order: an update (20
    contacts, 10 void points, the probe as the next query), then the query on the updated model;
    and the periodic refactorisation's cost per step (s), amortised over its period.

    A refactorisation comes every max(refactor_every, N) appended points per model: one that falls
    in these 20 steps would count 20 times too much, one that does not would count nothing, so it is
    timed on its own (once per model, after the steps) and spread over the updates between two."""
    extra_c, extra_v = bore(400, np.random.default_rng(n + 1))
    gps = [gp for gp in (er.egpis, er.rgpis) if gp is not None]
    sizes = [gp.n for gp in gps]
    spent = [0.0]
    for gp in gps:  # time the refactorisations that fall in the window, to take them out

        def refactor(gp=gp, plain=gp.refactor):
            t0 = time.perf_counter()
            plain()
            spent[0] += time.perf_counter() - t0

        gp.refactor = refactor
    adds, queries = [], []
    for k in range(0, 400, 20):
        spent[0] = 0.0
        t0 = time.perf_counter()
        er.update(
            extra_c[k : k + 20] + 0.01, extra_v[k // 2 : k // 2 + 10] + 0.01, next_query=probe
        )
        t1 = time.perf_counter()
        er.query(probe)
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        adds.append(t1 - t0 - spent[0])
        queries.append(time.perf_counter() - t1)
    amortised = 0.0
    for gp, before in zip(gps, sizes, strict=True):
        del gp.refactor
        per_update = (gp.n - before) / 20
        t0 = time.perf_counter()
        gp.refactor()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        amortised += (time.perf_counter() - t0) / (max(gp.refactor_every, gp.n) / per_update)
    return (
        float(np.mean(adds)),
        float(np.mean(queries)),
        amortised,
    )  # means: the tail folds are paid too


def measure(
    n: int, cfg: GpisSection, device: torch.device, with_baseline: bool, repeats: int
) -> str:
    """One table row for N contacts. The planner step is the median over `repeats` fresh models
    (the same states) of the 20-step mean: one disturbed sequence on a shared machine moves a mean
    by a third."""
    rng = np.random.default_rng(n)
    probe = np.array([19.5, 0.5, -10.0])
    runs = []
    for _ in range(repeats):
        er = built(n, cfg)
        runs.append(planner_steps(er, n, probe))
    steps = [sum(run) for run in runs]
    t_add, t_query, t_refactor = runs[int(np.argsort(steps)[len(steps) // 2])]
    extra_c, extra_v = bore(400, np.random.default_rng(n + 1))
    Q = np.c_[rng.uniform(-20, 20, (10000, 2)), rng.uniform(-18, -2, 10000)]
    t_var = timed(lambda: er.exploration_variance(Q), 2 if n >= 2000 else 3)
    t_ext = timed(lambda: er.surface([-35, -35, -18], [35, 35, -2]), 1)
    t_mesh = timed(lambda: er.mesh([-35, -35, -18], [35, 35, -2]), 1)
    base, agree = float("nan"), float("nan")
    if with_baseline:
        agree = check_agreement(er, rng)
        base = timed(
            lambda: baseline_step(er, extra_c[:20], extra_v[:10], probe), 3 if n <= 2000 else 1
        )
    step = t_add + t_query + t_refactor
    spread = f" ({min(steps) * 1e3:.1f}-{max(steps) * 1e3:.1f})" if repeats > 1 else ""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    gpu = (
        f", GPU peak {torch.cuda.max_memory_allocated() / 2**20:.0f} MB"
        if device.type == "cuda"
        else ""
    )
    return (
        f"{n} | {er.egpis.n} | {t_add * 1e3:.1f} | {t_refactor * 1e3:.1f} | {t_query * 1e3:.1f} | "
        f"{step * 1e3:.1f}{spread} | {1 / step:.0f} | {t_var * 1e3:.0f} | {t_ext:.2f} | "
        f"{t_mesh:.2f} | {base * 1e3:.0f} | {base / step:.0f}x | {agree:.1e} | {rss:.0f}{gpu}"
    )


if __name__ == "__main__":
    main()
