"""Calibration accuracy on the sim cell with injected truth, over several seeds.

Probe qualification: r_eff against the tip radius the simulator uses (its reference sphere's
facets lie 0.2 µm inside the true sphere on average), P_Form, sigma. F/T: bias, mass and centre
of mass against the job's [cell] settings and the probe file. Arm: tip error of the nominal and the
corrected kinematics against the simulator's truth on fresh poses, and the sphere residual of
fresh touches. Usage: python bench/calibration.py [--seeds 5] [--only probe ft arm]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from metrology.calibration import calibrate_arm, calibrate_ft, qualify_probe
from metrology.config import load_job

ROOT = Path(__file__).resolve().parents[1]


def reseeded(job, seed):
    j = job.model_copy(update={"seed": seed})
    j._source, j._probe = job._source, job._probe
    return j


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument(
        "--only", nargs="*", default=["probe", "ft", "arm"], choices=["probe", "ft", "arm"]
    )
    args = ap.parse_args()
    if "probe" in args.only:
        probe_table(args.seeds)
    if "ft" in args.only:
        ft_table(args.seeds)
    if "arm" in args.only:
        arm_table(args.seeds)


def probe_table(seeds: int) -> None:
    job = load_job(ROOT / "jobs" / "calibrate-probe.toml")
    truth = job.probe_spec.tip_radius_mm
    print(
        f"probe qualification ({job.calibrate.dwell_s:g} s dwell, arm repeatability "
        f"{job.cell.repeatability_mm} mm, F/T noise {job.cell.force_noise_n} N):"
    )
    print(
        "| seed | r_eff mm | error µm | σ µm | P_Form µm | P_Size µm | wall s "
        "|\n|---|---|---|---|---|---|---|"
    )
    errors, forms = [], []
    for seed in range(1, seeds + 1):
        t0 = time.perf_counter()
        rec = qualify_probe(reseeded(job, seed))
        errors.append((rec.effective_radius_mm - truth) * 1000)
        forms.append(rec.p_form_mm * 1000)
        print(
            f"| {seed} | {rec.effective_radius_mm:.5f} | {errors[-1]:+.1f} | "
            f"{rec.sigma_mm * 1000:.1f} | {forms[-1]:.1f} | {rec.p_size_mm * 1000:+.1f} | "
            f"{time.perf_counter() - t0:.0f} |",
            flush=True,
        )
    print(
        f"r_eff error: mean {np.mean(errors):+.1f} µm, max |error| {np.max(np.abs(errors)):.1f} "
        f"µm; P_Form: mean {np.mean(forms):.1f} µm, max {np.max(forms):.1f} µm"
    )


def ft_table(seeds: int) -> None:
    ft_job = load_job(ROOT / "jobs" / "calibrate-ft.toml")
    cell, probe = ft_job.cell, ft_job.probe_spec
    print("\nF/T calibration:")
    print(
        "| seed | force bias err N | torque bias err N·mm | mass err % | com err mm "
        "|\n|---|---|---|---|---|"
    )
    for seed in range(1, seeds + 1):
        rec = calibrate_ft(reseeded(ft_job, seed))
        fb = np.abs(np.subtract(rec.force_bias_n, cell.force_bias_n)).max()
        tb = np.abs(np.subtract(rec.torque_bias_nmm, cell.torque_bias_nmm)).max()
        mass = abs(rec.mass_kg - probe.mass_kg) / probe.mass_kg * 100
        com = np.linalg.norm(np.subtract(rec.com_mm, probe.com_mm))
        print(f"| {seed} | {fb:.4f} | {tb:.3f} | {mass:.3f} | {com:.3f} |", flush=True)


def arm_table(seeds: int) -> None:
    job = load_job(ROOT / "jobs" / "calibrate-arm.toml")
    print(
        f"\narm kinematic calibration ({len(job.calibrate.sphere_positions_mm)} placements, "
        f"{job.calibrate.arm_dwell_s:g} s dwell, arm repeatability {job.cell.repeatability_mm} mm):"
    )
    print(
        "| seed | touches | identified | condition | tip error before, RMS / max mm | volumetric "
        "before, RMS / max mm | volumetric after, RMS / max mm | fresh-touch residual before → "
        "after µm | wall s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for seed in range(1, seeds + 1):
        t0 = time.perf_counter()
        rec = calibrate_arm(reseeded(job, seed))
        (ab, am), (vb, vm), (va, vam) = (
            rec.absolute_before_mm,
            rec.volumetric_before_mm,
            rec.volumetric_after_mm,
        )
        print(
            f"| {seed} | {rec.touches} + {rec.verify_touches} | {len(rec.identified)} | "
            f"{rec.condition_number:.0f} | {ab:.3f} / {am:.3f} | {vb:.3f} / {vm:.3f} | {va:.4f} / "
            f"{vam:.4f} | {rec.verify_before_rms_mm * 1000:.0f} → "
            f"{rec.verify_after_rms_mm * 1000:.1f} | {time.perf_counter() - t0:.0f} |",
            flush=True,
        )
    print(f"unobservable (kept nominal): {', '.join(rec.unobservable)}")


if __name__ == "__main__":
    main()
