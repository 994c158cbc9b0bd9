"""Real time (issue 17): the same jobs on the simulator's arm clock and in real time.

(a) `[cell] realtime = false`: the arm clock advances one servo period per cycle, so the planner
    (GP queries and updates, planning steps) costs no arm time; deterministic.
(b) `[cell] realtime = true`: a control thread streams the setpoints at the servo period in wall
    time while the planner thread works; where the planner is late the arm holds.
(c) `[cell] backend = "xarm"`: the xArm backend through UFACTORY's SDK, talking to
    `metrology emulate xarm` (its own process, on the loopback) with the same job's physics.

Per run: arm time, wall time, the time the arm waited for the planner (and its share of the arm
time), servo jitter p50/p99/max (ms), late cycles (more than half a period late), CD, RMSD and
diameter error. Run it on a quiet machine, one run at a time, with one torch thread
(OMP_NUM_THREADS=1): the control thread needs the other core.

With --gp-load N: the control thread alone, holding a probe in free space, first idle, then while
the planner thread makes ER-GPIS updates (20 contacts + 10 void points, and the next query) on
models of N contacts (+ N/2 void points) — does the servo keep its period while an update runs?
With --xarm-load N: the same over the xArm backend and its emulator, then with the planner's
thread in pure Python (holding the GIL but at the switch interval, `--switch` to set it).
With --xarm-stream S: S seconds of the xArm backend's setpoints over the emulator with the arm
moving in free space and a core kept busy — each setpoint's round trip to the emulated controller,
the part of a whole run over it that makes its late cycles, in seconds instead of half an hour.

Every real-time figure is bounded below by the machine's own floor: a thread under SCHED_FIFO
that does nothing but sleep to a 4 ms grid, on an otherwise idle machine, wakes late too (on a
virtual machine the hypervisor may run another guest on its core). The runs' table is framed by
that floor (`--floor-s` seconds before the first run and after each; 0 leaves it out), and
`--floor-only` measures it alone, so a late-cycle figure can be read against what the machine
allowed at the time.

Usage: OMP_NUM_THREADS=1 python -u bench/realtime.py [--only obj1 obj6] [--seeds 7] [--out DIR]
           [--modes clock realtime xarm] [--run-period 0.004] [--emulator-cpus 1]
           [--emulator-priority 40]
       OMP_NUM_THREADS=1 python -u bench/realtime.py --gp-load 15000 [--period 0.001]
       OMP_NUM_THREADS=1 python -u bench/realtime.py --xarm-load 15000 [--in-process]
       OMP_NUM_THREADS=1 python -u bench/realtime.py --xarm-stream 30
       python bench/realtime.py --floor-only [--floor-s 10]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from _runs import ROOT, fmt, run


def gp_load(n: int, period_s: float, updates: int, priority: int) -> None:
    """The servo's jitter idle and under ER-GPIS updates at N contacts (see the docstring)."""
    import time

    from gpis_speed import bore

    from metrology.cell import SimCell
    from metrology.config import CellSection, GpisSection, MotionSection, Probe
    from metrology.control import MotionController, WrenchCompensator
    from metrology.gpis import ERGPIS
    from metrology.parts import PARTS

    rng = np.random.default_rng(0)
    er = ERGPIS(GpisSection(), rng)
    contacts, void = bore(n, rng)
    t0 = time.perf_counter()
    for i in range(0, n, 200):
        er.update(contacts[i : i + 200], void[i // 2 : (i + 200) // 2])
    print(
        f"# servo under GP load — {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.machine()}: "
        f"{n} contacts asked, E-GPIS holds {er.egpis.n} points, R-GPIS {er.rgpis.n} (built in "
        f"{time.perf_counter() - t0:.0f} s); servo period {period_s * 1000:g} ms"
    )
    probe = Probe(
        name="t",
        tip_radius_mm=10.0,
        stylus_length_mm=120.0,
        stiffness_n_mm=1.0,
        mass_kg=0.0,
        com_mm=(0.0, 0.0, 0.0),
    )
    cell = SimCell(
        PARTS["obj1"].mesh(), probe, CellSection(), period_s, np.zeros(3) + [0, 0, -10.0], rng
    )
    box = (np.array([-25.0, -25.0, -18.0]), np.array([25.0, 25.0, -2.0]))
    mc = MotionController(
        cell,
        MotionSection(control_period_s=period_s),
        *box,
        WrenchCompensator(np.zeros(3), np.zeros(3)),
    )
    mc.start_realtime(max_late_cycles=10**9, priority=priority)
    servo = mc.servo
    assert servo is not None
    time.sleep(1.0)
    print(f"# servo thread: {servo.scheduling}")
    rows = servo_idle_then_loaded(servo, er, rng, updates, idle_s=5.0)
    mc.close()
    print_servo_rows(rows)


def machine_floor(seconds: float, period_s: float, priority: int, stop=None) -> str:
    """The machine's own floor, as a line: a bare loop under SCHED_FIFO (where allowed) sleeping to
    a grid of `period_s` for `seconds` (or until the event `stop` is set), each wake's lateness
    (ms) and the wakes late by more than half a period — what no servo loop on this machine can
    do better than."""
    import threading

    from metrology.control.servo import LATE_FRACTION, realtime_priority

    said: dict = {}

    def loop() -> None:
        said["scheduling"] = realtime_priority(priority)
        late, slot = [], time.perf_counter()
        for _ in range(max(1, int(seconds / period_s))):
            if stop is not None and stop.is_set():
                break
            slot += period_s
            delay = slot - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            late.append(time.perf_counter() - slot)
        said["late"] = np.asarray(late) * 1000.0

    started = datetime.now(UTC)
    thread = threading.Thread(target=loop, name="floor")
    thread.start()
    while thread.is_alive():
        thread.join(0.2)
    ms = said["late"]
    over = int(np.count_nonzero(ms > LATE_FRACTION * period_s * 1000.0))
    return (
        f"machine floor ({started:%H:%M:%S}-{datetime.now(UTC):%H:%M:%S} UTC, {len(ms)} wakes of "
        f"a bare {period_s * 1000:g} ms sleep loop, {said['scheduling']}): lateness p50 / p99 / "
        f"max {np.percentile(ms, 50):.3f} / {np.percentile(ms, 99):.3f} / {ms.max():.2f} ms, "
        f"{over} late ({over / len(ms):.3%})"
    )


class floor_beside:
    """The machine's floor measured beside a run, in a process of its own (no GIL shared with
    anything): what a servo loop that shares neither the planner's interpreter nor the driver's
    would have met on this machine at the time. Its line is `said` after the block."""

    def __init__(self, period_s: float, priority: int):
        self.args = [sys.executable, __file__, "--floor-only", "--floor-s", "1e7"]
        self.args += ["--run-period", str(period_s), "--priority", str(priority)]
        self.said = ""

    def __enter__(self) -> floor_beside:
        self.proc = subprocess.Popen(self.args, stdout=subprocess.PIPE, text=True)
        return self

    def __exit__(self, *exc) -> None:
        self.proc.terminate()
        out, _ = self.proc.communicate(timeout=30)
        self.said = out.strip()


def servo_idle_then_loaded(servo, er, rng, updates: int, idle_s: float) -> list:
    """The servo's figures idle for idle_s, then while `updates` ER-GPIS updates (20 contacts +
    10 void points, each with its next query) run on the planner's thread. `servo`: the control
    thread (`ServoLoop`) or a servo process (`ServoProcess`)."""
    from gpis_speed import bore

    rows = []
    servo.restart_figures()
    time.sleep(idle_s)
    rows.append((f"idle, {idle_s:g} s", servo.restart_figures(), ""))
    spent = []
    more, more_void = bore(20 * updates, rng)
    for k in range(updates):
        t = time.perf_counter()
        er.update(
            more[20 * k : 20 * k + 20], more_void[10 * k : 10 * k + 10], next_query=np.zeros(3)
        )
        er.query(np.zeros(3))
        spent.append(time.perf_counter() - t)
    rows.append(
        (
            f"{updates} updates + queries",
            servo.restart_figures(),
            f"{np.median(spent) * 1000:.0f} ms median, {max(spent) * 1000:.0f} max",
        )
    )
    return rows


def python_load(servo, seconds: float) -> tuple:
    """The servo's figures while the planner's thread runs pure Python for `seconds` (the
    explorer's and the planner's own code between the kernels: it holds the GIL throughout), and
    how many loops of it ran a second (the planner's pace under the switch interval)."""
    servo.restart_figures()
    loops, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        total = 0
        for i in range(10_000):
            total += i * i
        loops += 1
    return (
        f"pure Python, {seconds:g} s",
        servo.restart_figures(),
        f"{loops / seconds:.0f} loops/s",
    )


def print_servo_rows(rows: list) -> None:
    print("| servo while | cycles | jitter p50 / p99 / max ms | late cycles | planner |")
    print("|---|---|---|---|---|")
    for what, sv, upd in rows:
        rate = sv["late_cycles"] / sv["slots"]
        print(
            f"| {what} | {sv['cycles']} | {sv['jitter_p50_ms']:.3f} / {sv['jitter_p99_ms']:.3f} / "
            f"{sv['jitter_max_ms']:.2f} | {sv['late_cycles']} ({rate:.3%}) | {upd} |"
        )


class emulator:
    """`metrology emulate xarm` on the job (with the run's overrides) in its own process."""

    def __init__(
        self,
        job: Path,
        overrides: str,
        port: int,
        cpus: list[int] | None = None,
        priority: int | None = None,
    ):
        from _runs import with_overrides

        self.copy = with_overrides(job, overrides)

        def place() -> None:  # in the child, before it runs: its threads inherit both
            if cpus:
                os.sched_setaffinity(0, cpus)
            if priority:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))

        self.proc = subprocess.Popen(
            [sys.executable, "-m", "metrology", "emulate", "xarm", "--port", str(port)]
            + [str(self.copy)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=os.environ | {"OMP_NUM_THREADS": "1"},
            # --emulator-cpus, --emulator-priority: the controller on cores of its own, or ahead
            # of the planner's threads, as a real one answers from a computer of its own
            preexec_fn=place if cpus or priority else None,
        )

    def __enter__(self) -> emulator:
        assert self.proc.stdout is not None
        deadline, said = time.monotonic() + 60, []
        for line in self.proc.stdout:
            if line.startswith("serving"):
                return self
            said.append(line)
            if time.monotonic() > deadline:
                break
        self.__exit__()
        raise RuntimeError("the emulator did not start: " + "".join(said[-5:]))

    def __exit__(self, *exc) -> None:
        self.proc.terminate()
        self.proc.wait(10)
        self.copy.unlink(missing_ok=True)
        assert self.proc.stdout is not None
        # its last line: the setpoints it served, its physics thread's longest lateness and its
        # slowest reply (a stall of the run's that was the emulator's shows there)
        self.said = next(
            (line.strip() for line in self.proc.stdout if line.startswith("stopped after")), ""
        )


def xarm_load(
    n: int, port: int, updates: int, switch_s: float | None, priority: int, in_process: bool
) -> None:
    """The xArm backend's control loop over the emulator (its own process), holding the probe
    in free space: idle, then while the planner thread makes ER-GPIS updates at N contacts, then
    in pure Python. The loop in a servo process of its own (a run's), or with `in_process` a
    thread of the planner's process (the loop before 2026-12-25, and off POSIX)."""
    from gpis_speed import bore

    from metrology.cell import open_cell
    from metrology.config import GpisSection, load_job
    from metrology.control import open_motion, open_servo_process
    from metrology.gpis import ERGPIS

    path = ROOT / "jobs" / "xarm-obj1-emulated.toml"
    overrides = f"cell.xarm.control_port = {port}"
    with emulator(path, overrides, port) as emu:
        job = load_job(emu.copy)
        rng = np.random.default_rng(0)
        er = ERGPIS(GpisSection(), rng)
        contacts, void = bore(n, rng)
        for i in range(0, n, 200):
            er.update(contacts[i : i + 200], void[i // 2 : (i + 200) // 2])
        start = np.asarray(job.part.start_mm, float)
        job = job.model_copy(
            update={"motion": job.motion.model_copy(update={"max_late_cycles": 10**9})}
        )
        if in_process:
            cell = open_cell(job, start, rng, None)
            mc = open_motion(job, cell, start)
            mc.start_realtime(max_late_cycles=10**9, priority=priority)
            where = "a thread of the planner's process"
        else:
            mc = open_servo_process(job, start, rng, None)
            cell, where = mc.cell, "a servo process of its own"
        if switch_s is not None:  # after the loop started: it replaces the loop's own
            sys.setswitchinterval(switch_s)
        servo = mc.servo
        assert servo is not None
        time.sleep(0.5)
        print(
            f"# xArm backend over the emulator — {datetime.now(UTC):%Y-%m-%d %H:%M} UTC: period "
            f"{servo.period_s * 1000:g} ms, switch interval {sys.getswitchinterval() * 1000:g} "
            f"ms; E-GPIS {er.egpis.n} points; the loop in {where}, under "
            f"{servo.summary()['scheduling']}"
        )
        rows = servo_idle_then_loaded(servo, er, rng, updates, idle_s=10.0)
        rows.append(python_load(servo, 20.0))
        mc.close()
        cell.close()
    print_servo_rows(rows)


def xarm_stream(seconds: float, port: int, priority: int) -> None:
    """The xArm backend's setpoints over the emulator (its own process) with the arm moving —
    a 3 mm circle in free space, one turn in 4 s (4.7 mm/s), at 4 ms — while a process in pure
    Python keeps a core busy (the planner's stand-in): each setpoint's round trip, what a run's
    late cycles over the emulator follow. (--xarm-load holds the arm still, which hides the
    emulated controller's joint solution for its report: it runs only while the arm moves.)
    Also the time of one inverse-kinematics solve a step of 0.02 mm away, the report's cost."""
    from metrology.cell import TOOL_DOWN, ArmModel, KinematicArm, open_cell
    from metrology.config import load_job

    model = ArmModel()
    arm, x0, solves = KinematicArm(model, model), np.array([350.0, 0.0, 200.0]), []
    arm.joints(x0, TOOL_DOWN)
    for i in range(200):
        t0 = time.perf_counter()
        arm.joints(x0 + [0.02 * i, 0.0, 0.0], TOOL_DOWN)
        solves.append(time.perf_counter() - t0)
    period = 0.004
    overrides = "\n".join(
        [
            'cell.backend = "xarm"',
            'cell.xarm.host = "127.0.0.1"',
            f"cell.xarm.control_port = {port}",
            f"motion.control_period_s = {period}",
        ]
    )
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        with emulator(ROOT / "jobs" / "obj6-hemispherical-bump.toml", overrides, port) as emu:
            job = load_job(emu.copy)
            start = np.asarray(job.part.start_mm, dtype=np.float64)
            cell = open_cell(job, start, np.random.default_rng(0), None)
            with contextlib.suppress(PermissionError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            n, late = int(seconds / period), 0
            t0 = time.perf_counter()
            for k in range(n):
                a = 2.0 * np.pi * k * period / 4.0
                cell.command(start + [3.0 * np.cos(a) - 3.0, 3.0 * np.sin(a), 0.0])
                delay = t0 + (k + 1) * period - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -period / 2:
                    late += 1
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            link = cell.link_figures()  # with the move to the start, before the stream
            cell.close()
    finally:
        burner.kill()
    p50, p99 = np.percentile(np.array(solves) * 1000.0, [50, 99])
    print(
        f"# xArm setpoints over the emulator, the arm moving — {datetime.now(UTC):%Y-%m-%d %H:%M} "
        f"UTC: {n} setpoints at {period * 1000:g} ms, a busy core beside\n"
        f"round trip p50 / p99 / max {link['round_trip_p50_ms']:.3f} / "
        f"{link['round_trip_p99_ms']:.3f} / {link['round_trip_max_ms']:.2f} ms, "
        f"{link['round_trips_over_period']} over the period (with the move to the start); "
        f"{late} cycles more than half a period late\n"
        f"the emulator: {emu.said}\n"
        f"an inverse-kinematics solve 0.02 mm on: p50 / p99 {p50:.2f} / {p99:.2f} ms"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--only", nargs="*", default=["obj1", "obj6"])
    ap.add_argument("--seeds", nargs="*", type=int, default=None, help="default: the job's")
    ap.add_argument("--modes", nargs="*", default=["clock", "realtime"])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--gp-load", type=int, default=None, metavar="N")
    ap.add_argument(
        "--xarm-load", type=int, default=None, metavar="N", help="--gp-load on the xArm backend"
    )
    ap.add_argument(
        "--xarm-stream",
        type=float,
        default=None,
        metavar="S",
        help="S seconds of xArm setpoints over the emulator, the arm moving, a core kept busy",
    )
    ap.add_argument("--period", type=float, default=0.001, help="servo period for --gp-load (s)")
    ap.add_argument("--updates", type=int, default=20, help="updates timed with --gp-load")
    ap.add_argument(
        "--run-period", type=float, default=None, help="[motion] control_period_s of the runs (s)"
    )
    ap.add_argument("--switch", type=float, default=None, help="thread switch interval (s)")
    ap.add_argument(
        "--in-process",
        action="store_true",
        help="--xarm-load with the loop a thread of the planner's process, not a servo process",
    )
    ap.add_argument("--port", type=int, default=5020, help="the emulated controller's port")
    ap.add_argument(
        "--emulator-cpus",
        nargs="*",
        type=int,
        default=None,
        help="the cores the emulator's process may run on (default: any)",
    )
    ap.add_argument(
        "--emulator-priority",
        type=int,
        default=None,
        metavar="P",
        help="the emulator's process (all its threads) under SCHED_FIFO P (default: normal)",
    )
    ap.add_argument(
        "--priority", type=int, default=None, help="[motion] servo_priority (default: the job's)"
    )
    ap.add_argument(
        "--floor-s",
        type=float,
        default=10.0,
        help="seconds of the machine's floor (a bare sleep loop) before and after each run (0: "
        "none); it is also measured beside each real-time run, in a process of its own",
    )
    ap.add_argument(
        "--floor-only", action="store_true", help="measure the machine's floor alone, then stop"
    )
    args = ap.parse_args()
    priority = 50 if args.priority is None else args.priority
    floor_period = args.run_period or 0.004
    if args.floor_only:  # SIGTERM ends it early (`floor_beside`), with its line
        import signal
        import threading

        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        print(machine_floor(args.floor_s or 10.0, floor_period, priority, stop), flush=True)
        return
    if args.gp_load:
        gp_load(args.gp_load, args.period, args.updates, priority)
        return
    if args.xarm_load:
        xarm_load(
            args.xarm_load, args.port + 1, args.updates, args.switch, priority, args.in_process
        )
        return
    if args.xarm_stream:
        xarm_stream(args.xarm_stream, args.port + 2, priority)
        return
    out = args.out or Path(tempfile.mkdtemp(prefix="realtime-"))
    print(f"# Real time — {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.machine()}, in {out}")
    print(
        "| object | seed | mode | arm time s | wall time s | arm waited s (share) | jitter p50 / "
        "p99 / max ms | late cycles | CD mm² | RMSD mm | dia. err. mm |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    notes: list[str] = []
    if args.floor_s:
        notes.append("before the runs: " + machine_floor(args.floor_s, floor_period, priority))
    for job in sorted((ROOT / "jobs").glob("obj*.toml")):
        key = job.name.split("-")[0]
        if key not in args.only:
            continue
        for seed in args.seeds or [None]:
            for mode in args.modes:
                if mode == "xarm":
                    lines = [
                        'cell.backend = "xarm"',
                        'cell.xarm.host = "127.0.0.1"',
                        f"cell.xarm.control_port = {args.port}",
                    ]
                else:
                    lines = [f"cell.realtime = {'true' if mode == 'realtime' else 'false'}"]
                if seed is not None:
                    lines.append(f"seed = {seed}")
                if args.run_period is not None:
                    lines.append(f"motion.control_period_s = {args.run_period}")
                if args.priority is not None:
                    lines.append(f"motion.servo_priority = {args.priority}")
                tag = f"{key}-{mode}" + (f"-s{seed}" if seed is not None else "")
                beside = floor_beside(floor_period, priority)
                with contextlib.ExitStack() as stack:
                    if args.floor_s and mode != "clock":
                        stack.enter_context(beside)
                    emu = None
                    if mode == "xarm":
                        emu = emulator(
                            job,
                            "\n".join(lines),
                            args.port,
                            args.emulator_cpus,
                            args.emulator_priority,
                        )
                        stack.enter_context(emu)
                    r = run(job, out / tag, "\n".join(lines))
                if beside.said:
                    notes.append(f"beside {key} {mode}: {beside.said}")
                if emu is not None:
                    notes.append(f"the emulator of {key} {mode}: {emu.said}")
                if "error" in r:
                    print(f"| {key} | {seed} | {mode} | failed: {r['error']} |", flush=True)
                    continue
                m, s = r["metrics"], r["stats"]
                sv = s.get("servo", {})
                if sv.get("realtime"):
                    share = sv["planner_wait_s"] / max(s["arm_time_s"], 1e-9)
                    waited = f"{sv['planner_wait_s']:.1f} ({share:.1%})"
                    jitter = (
                        f"{sv['jitter_p50_ms']:.3f} / {sv['jitter_p99_ms']:.3f} / "
                        f"{sv['jitter_max_ms']:.2f}"
                    )
                    rate = sv["late_cycles"] / sv["slots"]
                    late = f"{sv['late_cycles']} of {sv['slots']} ({rate:.3%})"
                    # where the late cycles' time went, each cycle's work, the link's round trip
                    where = f"after an overrun {sv.get('late_after_overrun', '?')}"
                    if "work_p99_ms" in sv:
                        where += (
                            f"; work p50 / p99 / max {sv['work_p50_ms']:.3f} / "
                            f"{sv['work_p99_ms']:.3f} / {sv['work_max_ms']:.1f} ms"
                        )
                    if "round_trip_p99_ms" in sv:
                        where += (
                            f"; round trip p50 / p99 / max {sv['round_trip_p50_ms']:.3f} / "
                            f"{sv['round_trip_p99_ms']:.3f} / {sv['round_trip_max_ms']:.1f} ms, "
                            f"{sv['round_trips_over_period']} over the period"
                        )
                    notes.append(f"{key} {mode} seed {r.get('seed')}: late cycles {where}")
                else:
                    waited, jitter, late = "– (arm clock)", "–", "–"
                print(
                    f"| {key} | {r.get('seed')} | {mode} | {s['arm_time_s']:.1f} | "
                    f"{s['wall_time_s']:.0f} | {waited} | {jitter} | {late} | "
                    f"{fmt(m.get('chamfer_mm2'))} | {fmt(m.get('rmsd_mm'))} | "
                    f"{fmt(m.get('diameter_error_mm'))} |",
                    flush=True,
                )
                if args.floor_s:
                    notes.append(
                        f"after {key} {mode}: "
                        + machine_floor(args.floor_s, floor_period, priority)
                    )
    for note in notes:  # after the table: where the late cycles' time went
        print(note, flush=True)


if __name__ == "__main__":
    main()
