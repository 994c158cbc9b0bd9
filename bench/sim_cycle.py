"""Cost of one simulated control cycle (distance query + contact + sensor + ruckig + safety).

Slides the probe round the OBJ.1 bore wall under the paper's force control (eq. 10 with a
tangential direction), the state a cell spends most of an exploration in, and times every
planning step of 100 control cycles. Usage: python bench/sim_cycle.py [--steps N]
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np

from metrology.cell import SimCell
from metrology.config import load_job
from metrology.control import open_motion
from metrology.parts import PARTS

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--steps", type=int, default=300, help="planning steps to time (100 cycles each)"
    )
    args = ap.parse_args()
    job = load_job(ROOT / "jobs" / "demo.toml")
    cell = SimCell(
        PARTS["obj1"].mesh(),
        job.probe_spec,
        job.cell,
        job.motion.control_period_s,
        np.array([0.0, 0.0, -10.0]),
        np.random.default_rng(0),
    )
    mc = open_motion(job, cell, np.array([0.0, 0.0, -10.0]))  # the tare and the spike filter
    chunk = mc.move_to([25.0, 0.0, -10.0], until=lambda f: np.linalg.norm(f) > 0.5)
    per_cycle, contact_cycles, forces = [], 0, []
    for _ in range(args.steps):
        f = chunk.last_force_n
        n = f / max(np.linalg.norm(f), 1e-9)
        d = 0.4 * np.cross(n, [0.0, 0.0, 1.0]) + 1.0 * (np.linalg.norm(f) - 1.0) * n
        t0 = time.perf_counter()
        chunk = mc.hybrid_step(d, 0.001)
        per_cycle.append((time.perf_counter() - t0) / len(chunk.t_s))
        forces.append(np.linalg.norm(chunk.force_n, axis=1))
        contact_cycles += int(np.sum(np.linalg.norm(chunk.force_n, axis=1) > 0.3))
    per_cycle_us = np.array(per_cycle) * 1e6
    forces = np.concatenate(forces)
    cycles = args.steps * 100

    # The parts: one closest-point query, one ruckig update.
    x = np.array([20.0, 0.1, -10.0])
    t0 = time.perf_counter()
    for _ in range(5000):
        cell.surface.closest(x)
    query_us = (time.perf_counter() - t0) / 5000 * 1e6
    sm = mc.smoother
    sm.set_target(sm.position + [0.4, 0, 0], [4.0, 0, 0], 0.1)
    t0 = time.perf_counter()
    for _ in range(5000):
        sm.next()
    ruckig_us = (time.perf_counter() - t0) / 5000 * 1e6

    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_version()}")
    print(
        f"sliding round the OBJ.1 bore: {args.steps} planning steps, {cycles} control cycles, "
        f"{contact_cycles / cycles:.0%} of them in contact"
    )
    print(
        f"contact force while sliding: mean {forces.mean():.3f} N, 5-95 % "
        f"[{np.percentile(forces, 5):.3f}, {np.percentile(forces, 95):.3f}] N (target 1.0 N)"
    )
    print(
        f"control cycle: median {np.median(per_cycle_us):.1f} µs, p90 "
        f"{np.percentile(per_cycle_us, 90):.1f} µs (goal <= 50 µs)"
    )
    print(f"  closest-point query {query_us:.1f} µs, ruckig update {ruckig_us:.1f} µs")
    print(
        "  => a 120-update job (120 x 30 planning steps x 100 cycles) costs "
        f"{np.median(per_cycle_us) * 360000 / 1e6:.0f} s of motion"
    )


if __name__ == "__main__":
    main()
