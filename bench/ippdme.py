"""The I++ DME server over loopback (issue 22's benchmark): the latency of Get() and of a whole
PtMeas cycle, N pipelined commands without a lost or reordered answer, and PtMeas at 8 points
round the simulated OBJ.1 bore (its least-squares diameter against Ø60.000).

    cd bench && OMP_NUM_THREADS=1 ../.venv/bin/python ippdme.py [--pipelined 10000] [--seeds 1 2 3]
    cd bench && OMP_NUM_THREADS=1 ../.venv/bin/python ippdme.py --explore [--seeds 1 2 3]

--explore: ScanUnknownHint on OBJ.1 against `metrology run` of the same job and seed: the
Chamfer distance and RMSD of each point set to the reference (Table I's metrics).

The simulator runs on its arm clock: a PtMeas's wall time is the computing of its motion and
contact (a real arm adds its travel: the approach, the search at the approach speed, the dwell).
"""

from __future__ import annotations

import argparse
import platform
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from metrology.config import load_job  # noqa: E402
from metrology.measure import (  # noqa: E402
    chamfer_mm2,
    fit_circle,
    reference_mesh,
    reference_samples,
    rmsd_mm,
)
from metrology.run import run_job  # noqa: E402
from metrology.serve import DmeServer  # noqa: E402


class Client:
    def __init__(self, address):
        self.sock = socket.create_connection(address, timeout=60)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buffer = b""

    def send(self, line: str) -> None:
        self.sock.sendall(line.encode() + b"\r\n")

    def line(self) -> str:
        while b"\r\n" not in self.buffer:
            chunk = self.sock.recv(1 << 20)
            if not chunk:
                raise ConnectionError("closed")
            self.buffer += chunk
        out, self.buffer = self.buffer.split(b"\r\n", 1)
        return out.decode()

    def call(self, tag: str, method: str) -> list[str]:
        self.send(f"{tag} {method}")
        out = []
        while True:
            line = self.line()
            assert line.startswith(tag), line
            out.append(line[6:])
            if line[6:] == "%" or "! Error" in line:
                if "! Error" in line:
                    raise RuntimeError(line)
                return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--pipelined", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=200, help="Get() calls timed one by one")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--explore", action="store_true", help="ScanUnknownHint against metrology run")
    args = ap.parse_args()
    if args.explore:
        explore(args.seeds)
        return
    print(f"{platform.processor() or platform.machine()}, Python {platform.python_version()}")
    print("| seed | Get() p50 / p99 ms | PtMeas p50 / max ms | 8-point LSQ Ø (mm) | error (µm) |")
    print("|---|---|---|---|---|")
    scans = []
    for seed in args.seeds:
        out = Path(tempfile.mkdtemp(prefix="ippdme-bench-"))
        job = load_job(ROOT / "jobs" / "obj1-cylindrical-hole.toml")
        job = job.model_copy(update={"seed": seed})
        server = DmeServer(job, out, "127.0.0.1", 0)
        thread = threading.Thread(target=server.serve, daemon=True)
        thread.start()
        c = Client(server.address)
        c.call("00001", "StartSession()")
        c.call("00002", f'ChangeTool("{job.probe_spec.name}")')
        c.call("00003", "Home()")
        gets = []
        for k in range(args.repeats):
            t = time.perf_counter()
            c.call(f"{100 + k:05d}", "Get(X(), Y(), Z())")
            gets.append(time.perf_counter() - t)
        points, meas = [], []
        for k, a in enumerate(np.radians(np.arange(8) * 45.0 + 10.0)):
            x, y = 30 * np.cos(a), 30 * np.sin(a)
            t = time.perf_counter()
            [row] = [
                d
                for d in c.call(
                    f"{1000 + k:05d}",
                    f"PtMeas(X({x:.4f}), Y({y:.4f}), Z(-15), IJK({-np.cos(a):.6f}, "
                    f"{-np.sin(a):.6f}, 0))",
                )
                if d.startswith("#")
            ]
            meas.append(time.perf_counter() - t)
            values = dict(part.strip().rstrip(")").split("(") for part in row[2:].split("),"))
            points.append([float(values["X"]), float(values["Y"])])
        d = 2 * fit_circle(np.array(points)).radius
        t = time.perf_counter()
        rows = [
            x[2:]
            for x in c.call("01100", "ScanOnCircle(0, 0, -15, 30, 0, -15, 0, 0, 1, 360, 0, 5)")
            if x.startswith("#")
        ]
        scan_s = time.perf_counter() - t
        ring = np.array([float(v) for row in rows for v in row.split(",")]).reshape(-1, 3)
        scan = fit_circle(ring[:, :2])
        scans.append(
            f"| {seed} | {len(ring)} | {2 * scan.radius:.4f} | {1e3 * (2 * scan.radius - 60):+.1f} "
            f"| {1e3 * np.ptp(scan.residuals):.0f} | {scan_s:.1f} |"
        )
        print(
            f"| {seed} | {1e3 * np.median(gets):.3f} / {1e3 * np.percentile(gets, 99):.3f} | "
            f"{1e3 * np.median(meas):.0f} / {1e3 * max(meas):.0f} | {d:.4f} | "
            f"{1e3 * (d - 60.0):+.1f} |",
            flush=True,
        )
        if seed == args.seeds[0]:
            n = args.pipelined
            t = time.perf_counter()
            c.sock.sendall(b"".join(f"{10000 + k:05d} Get(X())\r\n".encode() for k in range(n)))
            lost = reordered = 0
            expect = [f"{10000 + k:05d}" for k in range(n)]
            seen = []
            while len(seen) < 3 * n:
                seen.append(c.line())
            order = [s[:5] for s in seen if s.endswith("%")]
            reordered = sum(a != b for a, b in zip(order, expect, strict=False))
            lost = n - len(order)
            acks = sum(s.endswith(" &") for s in seen)
            data = sum(" # X(" in s for s in seen)
            wall = time.perf_counter() - t
            pipelined = (
                f"{n} pipelined Get(X()): {acks} acknowledged, {data} answered, {len(order)} "
                f"completed, {lost} lost, {reordered} out of order, in {wall:.2f} s "
                f"({1e6 * wall / n:.0f} µs a command)"
            )
        c.call("00009", "EndSession()")
        c.sock.close()
        server.shutdown()
        thread.join(timeout=30)
    print()
    print("ScanOnCircle round the bore at z −15 (360°, StepW 5°):")
    print("| seed | points | LSQ Ø (mm) | error (µm) | form, max−min (µm) | wall s |")
    print("|---|---|---|---|---|---|")
    print("\n".join(scans))
    print()
    print(pipelined)


def explore(seeds: list[int]) -> None:
    """ScanUnknownHint's points against a `metrology run` of the same job and seed (CD, RMSD)."""
    print("| seed | source | points | CD (mm²) | RMSD (mm) | wall s |")
    print("|---|---|---|---|---|---|")
    for seed in seeds:
        job = load_job(ROOT / "jobs" / "obj1-cylindrical-hole.toml")
        job = job.model_copy(update={"seed": seed})
        mesh = reference_mesh(job.part)
        r = job.probe_spec.tip_radius_mm
        reference = reference_samples(
            mesh,
            job.part.workspace_min_mm,
            job.part.workspace_max_mm,
            r,
            rng=np.random.default_rng(seed),
            start_mm=job.part.start_mm,
        )
        out = Path(tempfile.mkdtemp(prefix="ippdme-explore-"))
        server = DmeServer(job, out, "127.0.0.1", 0)
        thread = threading.Thread(target=server.serve, daemon=True)
        thread.start()
        c = Client(server.address)
        c.sock.settimeout(3600)
        c.call("00001", "StartSession()")
        c.call("00002", f'ChangeTool("{job.probe_spec.name}")')
        t = time.perf_counter()
        rows = [d[2:] for d in c.call("00003", "ScanUnknownHint(2)") if d.startswith("#")]
        wall = time.perf_counter() - t
        points = np.array([float(v) for row in rows for v in row.split(",")]).reshape(-1, 3)
        print(
            f"| {seed} | ScanUnknownHint | {len(points)} | {chamfer_mm2(points, reference):.3f} | "
            f"{rmsd_mm(points, mesh):.4f} | {wall:.0f} |",
            flush=True,
        )
        c.call("00004", "EndSession()")
        c.sock.close()
        server.shutdown()
        thread.join(timeout=30)
        t = time.perf_counter()
        run = run_job(job, out=out / "run", progress=False)
        m = run.results.metrics
        print(
            f"| {seed} | metrology run | {m.get('n_points')} | {m.get('chamfer_mm2'):.3f} | "
            f"{m.get('rmsd_mm'):.4f} | {time.perf_counter() - t:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
