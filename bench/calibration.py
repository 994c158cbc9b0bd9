"""Calibration accuracy on the sim cell with injected truth, over several seeds.

Probe qualification: r_eff against the tip radius the simulator uses (its reference sphere's
facets lie 0.2 µm inside the true sphere on average), P_Form, sigma. F/T: bias, mass and centre
of mass against the job's [cell] settings and the probe file. Usage: python bench/calibration.py [--seeds 5]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from metrology.calibration import calibrate_ft, qualify_probe
from metrology.job import load_job

ROOT = Path(__file__).resolve().parents[1]


def reseeded(job, seed):
    j = job.model_copy(update={"seed": seed})
    j._source, j._probe = job._source, job._probe
    return j


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    job = load_job(ROOT / "jobs" / "calibrate-probe.toml")
    truth = job.probe_spec.tip_radius_mm
    print(f"probe qualification ({job.calibrate.dwell_s:g} s dwell, arm repeatability {job.cell.repeatability_mm} mm, "
          f"F/T noise {job.cell.force_noise_n} N):")
    print("| seed | r_eff mm | error µm | σ µm | P_Form µm | P_Size µm | wall s |\n|---|---|---|---|---|---|---|")
    errors, forms = [], []
    for seed in range(1, args.seeds + 1):
        t0 = time.perf_counter()
        rec = qualify_probe(reseeded(job, seed))
        errors.append((rec.effective_radius_mm - truth) * 1000)
        forms.append(rec.p_form_mm * 1000)
        print(f"| {seed} | {rec.effective_radius_mm:.5f} | {errors[-1]:+.1f} | {rec.sigma_mm * 1000:.1f} | "
              f"{forms[-1]:.1f} | {rec.p_size_mm * 1000:+.1f} | {time.perf_counter() - t0:.0f} |", flush=True)
    print(f"r_eff error: mean {np.mean(errors):+.1f} µm, max |error| {np.max(np.abs(errors)):.1f} µm; "
          f"P_Form: mean {np.mean(forms):.1f} µm, max {np.max(forms):.1f} µm")
    ft_job = load_job(ROOT / "jobs" / "calibrate-ft.toml")
    cell, probe = ft_job.cell, ft_job.probe_spec
    print("\nF/T calibration:")
    print("| seed | force bias err N | torque bias err N·mm | mass err % | com err mm |\n|---|---|---|---|---|")
    for seed in range(1, args.seeds + 1):
        rec = calibrate_ft(reseeded(ft_job, seed))
        fb = np.abs(np.subtract(rec.force_bias_n, cell.force_bias_n)).max()
        tb = np.abs(np.subtract(rec.torque_bias_nmm, cell.torque_bias_nmm)).max()
        mass = abs(rec.mass_kg - probe.mass_kg) / probe.mass_kg * 100
        com = np.linalg.norm(np.subtract(rec.com_mm, probe.com_mm))
        print(f"| {seed} | {fb:.4f} | {tb:.3f} | {mass:.3f} | {com:.3f} |", flush=True)


if __name__ == "__main__":
    main()
