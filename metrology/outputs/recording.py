"""The rerun recording of a run (recording.rrd): probe path by policy, contacts, forces, σ²_E,
surfaces."""

from __future__ import annotations

import logging
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

from metrology.control import POLICY_CODES, POLICY_COLOURS, IterationRecord
from metrology.outputs.report import FRICTION_MAP_SD, FRICTION_MAP_SPAN, read_trace
from metrology.outputs.rundir import RunDirectory

FORCE_ARROW_EVERY = 50  # trace rows between force arrows
ARROW_MM_PER_N = 5.0


def write_recording(
    run_dir: RunDirectory,
    mesh: trimesh.Trimesh,
    contacts,
    surface_points,
    probe_variance: list[float],
    surface_mesh=None,
    nominal=None,
    friction=None,
) -> None:
    """Build recording.rrd from the run directory's trace and the final model (viewer optional);
    surface_mesh: (vertices, faces) of the measured surface's mesh, where one was made; nominal:
    (vertices, faces, deviations, limit_mm) — the nominal model where a best fit placed it, and
    each surface point's signed deviation from it, coloured over ±limit_mm; friction: (points,
    μ, sd) — the friction map at the measured surface's points, coloured as the report's map
    where its sd is below FRICTION_MAP_SD, grey elsewhere."""
    import rerun as rr

    rec = rr.RecordingStream("metrology")
    path = run_dir.file("recording.rrd")
    tmp = path.with_name(".recording.rrd.tmp")
    rec.save(str(tmp))
    rec.log(
        "reference",
        rr.Mesh3D(
            vertex_positions=mesh.vertices,
            triangle_indices=mesh.faces,
            vertex_normals=mesh.vertex_normals,
            albedo_factor=[0.7, 0.7, 0.75, 0.35],
        ),
        static=True,
    )
    trace_file = run_dir.file("trace.parquet")
    if trace_file.exists():
        t = read_trace(trace_file)
        pos = np.c_[t["reported_x_mm"], t["reported_y_mm"], t["reported_z_mm"]]
        policy = np.asarray(t["policy"])
        names = {code: name for name, code in POLICY_CODES.items()}
        # One strip per run of the same policy: black sliding, red global, blue recontact (Fig. 4).
        cuts = np.flatnonzero(np.diff(policy)) + 1
        starts, ends = np.r_[0, cuts], np.r_[cuts, len(policy)]
        strips, colours = [], []
        for a, b in zip(starts, ends, strict=True):
            strips.append(pos[max(a - 1, 0) : b])
            colours.append(POLICY_COLOURS[names[int(policy[a])]])
        rec.log("probe/path", rr.LineStrips3D(strips, colors=colours, radii=0.15), static=True)
        force = np.c_[t["fx_n"], t["fy_n"], t["fz_n"]]
        for i in range(0, len(pos), FORCE_ARROW_EVERY):
            rec.set_time("arm_time", duration=float(t["t_s"][i]))
            rec.log("probe/position", rr.Points3D(pos[i : i + 1], radii=1.0))
            rec.log(
                "probe/force",
                rr.Arrows3D(origins=pos[i : i + 1], vectors=ARROW_MM_PER_N * force[i : i + 1]),
            )
    for step, var in enumerate(probe_variance):
        rec.set_time("planning_step", sequence=step)
        rec.log("exploration/probe_variance", rr.Scalars(var))
    if contacts is not None and len(contacts):
        rec.log("contacts", rr.Points3D(contacts, radii=0.3, colors=CONTACT_COLOUR), static=True)
    if surface_points is not None and len(surface_points):
        rec.log(
            "reconstruction",
            rr.Points3D(surface_points, radii=0.3, colors=[40, 160, 90]),
            static=True,
        )
    if surface_mesh is not None and len(surface_mesh[1]):
        rec.log(
            "reconstruction/mesh",
            rr.Mesh3D(
                vertex_positions=surface_mesh[0],
                triangle_indices=surface_mesh[1],
                albedo_factor=[0.25, 0.65, 0.4, 0.8],
            ),
            static=True,
        )
    if nominal is not None and surface_points is not None and len(surface_points):
        vertices, faces, deviations, limit = nominal
        rec.log(
            "nominal",
            rr.Mesh3D(
                vertex_positions=vertices,
                triangle_indices=faces,
                albedo_factor=[0.55, 0.6, 0.75, 0.3],
            ),
            static=True,
        )
        rec.log(
            "nominal/deviation",
            rr.Points3D(surface_points, radii=0.35, colors=deviation_colours(deviations, limit)),
            static=True,
        )
    if friction is not None and len(friction[0]):
        points, mu, sd = (np.asarray(a, dtype=float) for a in friction)
        rec.log(
            "friction",
            rr.Points3D(points, radii=0.35, colors=friction_colours(mu, sd)),
            static=True,
        )
    rec.flush()
    del rec
    tmp.replace(path)


def friction_colours(mu: np.ndarray, sd: np.ndarray) -> np.ndarray:
    """RGB (n, 3) uint8 of the friction map as the report draws it: viridis over the known points'
    range (at least FRICTION_MAP_SPAN wide), grey where the map's sd is FRICTION_MAP_SD or
    more."""
    from matplotlib import colormaps

    known = sd < FRICTION_MAP_SD
    lo, hi = (float(mu[known].min()), float(mu[known].max())) if known.any() else (0.0, 1.0)
    middle, half = (lo + hi) / 2, max(hi - lo, FRICTION_MAP_SPAN) / 2
    x = np.clip((mu - middle + half) / (2 * half), 0.0, 1.0)
    out = (colormaps["viridis"](x)[:, :3] * 255).astype(np.uint8)
    out[~known] = 160
    return out


def deviation_colours(deviations: np.ndarray, limit_mm: float) -> np.ndarray:
    """RGB (n, 3) uint8 of signed deviations on the report's diverging scale (blue into the
    material, red into free space), saturating at ±limit_mm."""
    from matplotlib import colormaps

    x = np.clip(np.asarray(deviations, dtype=float) / max(limit_mm, 1e-12), -1.0, 1.0)
    return (colormaps["coolwarm"]((x + 1) / 2)[:, :3] * 255).astype(np.uint8)


def viewer_executable() -> str | None:
    """The rerun viewer: the one beside this Python (the venv's, activated or not), else on PATH."""
    here = Path(sys.executable).with_name("rerun")
    if here.is_file() and os.access(here, os.X_OK):
        return str(here)
    return shutil.which("rerun")


def viewer_command() -> list[str]:
    """The viewer's command line, without its address: a window (empty: none installed)."""
    exe = viewer_executable()
    return [exe] if exe else []


def viewer_unavailable() -> str | None:
    """Why no viewer window can open here (said plainly before the run), or None when one can."""
    if viewer_executable() is None:
        return "no rerun viewer is installed (no `rerun` beside this Python nor on PATH)"
    linux = sys.platform.startswith("linux")
    if linux and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "there is no display here (DISPLAY and WAYLAND_DISPLAY are unset: an SSH session?)"
    return None


def live_blueprint():
    """The live view's layout: the cell in 3-D with the probe path and the contacts growing over
    arm time (everything up to the time cursor), beside σ²_E at the probe per planning step."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                name="cell",
                origin="/",
                contents=["+ /**", "- /exploration/**"],
                time_ranges=rrb.VisibleTimeRange(
                    "arm_time",
                    start=rrb.TimeRangeBoundary.infinite(),
                    end=rrb.TimeRangeBoundary.cursor_relative(),
                ),
            ),
            rrb.TimeSeriesView(name="uncertainty at the probe (σ²_E)", origin="/exploration"),
            column_shares=[3, 1],
        )
    )


class LiveView:
    """A run shown while it goes: each update's probe path (coloured by policy) and contacts, the
    probe's position and σ²_E are streamed to a rerun viewer; the reconstruction once it is
    made. Where the viewer goes away (its window closed), the run goes on without it."""

    def __init__(self, rec, process: subprocess.Popen | None, log: logging.Logger):
        import rerun as rr

        self._rr = rr
        self.rec = rec
        self.process = process
        self.log = log
        self.active = True
        self.step = 0  # planning steps logged
        self._names = {code: name for name, code in POLICY_CODES.items()}
        rec.send_blueprint(live_blueprint())

    @classmethod
    def open(
        cls,
        mesh: trimesh.Trimesh,
        log: logging.Logger,
        command: list[str] | None = None,
        run_id: str = "",
    ) -> LiveView | None:
        """Start a rerun viewer listening on the loopback interface and connect to it (`command`:
        the viewer's command line without its port, the window by default); None, with the reason
        in run.log and on stderr, when it does not start."""
        import rerun as rr

        command = command or viewer_command()
        if not command:
            _say(log, "--viewer: no rerun viewer is installed; no live view")
            return None
        port = _free_port()
        args = [*command, "--bind", LOOPBACK, "--port", str(port)]
        try:
            process = subprocess.Popen(
                args,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,  # Ctrl-C stops the run, not the window
            )
        except OSError as exc:
            _say(log, f"--viewer: cannot start {args[0]} ({exc}); no live view")
            return None
        if not _listening(port, process):
            code = process.poll()
            if code is None:
                process.terminate()
            _say(
                log,
                f"--viewer: the rerun viewer did not start (exit code {code}); no live view "
                "(recording.rrd is written at the end)",
            )
            return None
        rec = rr.RecordingStream("metrology", recording_id=run_id or None)
        rec.connect_grpc(f"rerun+http://{LOOPBACK}:{port}/proxy")
        view = cls(rec, process, log)
        view.reference(mesh)
        log.info("live view: rerun viewer on %s:%d (pid %d)", LOOPBACK, port, process.pid)
        return view

    def _alive(self) -> bool:
        if self.active and self.process is not None and self.process.poll() is not None:
            self.log.info("live view: the viewer was closed; the run goes on without it")
            self.close()
        return self.active

    def reference(self, mesh: trimesh.Trimesh) -> None:
        """The part the simulated probe touches, as in recording.rrd."""
        self.rec.log(
            "reference",
            self._rr.Mesh3D(
                vertex_positions=mesh.vertices,
                triangle_indices=mesh.faces,
                vertex_normals=mesh.vertex_normals,
                albedo_factor=[0.7, 0.7, 0.75, 0.35],
            ),
            static=True,
        )

    def contacts(self, points: np.ndarray, arm_time_s: float = 0.0) -> None:
        """Contacts known before the live view began (a resumed run's)."""
        if self._alive() and len(points):
            self.rec.set_time("arm_time", duration=arm_time_s)
            self.rec.log("contacts", self._rr.Points3D(points, radii=0.3, colors=CONTACT_COLOUR))

    def iteration(self, record: IterationRecord, arm_time_before_s: float) -> None:
        """One update: its path strips by policy, its new contacts, the probe and σ²_E."""
        if not self._alive():
            return
        rr, rec, t = self._rr, self.rec, record.trace
        if t:
            pos, policy = np.asarray(t["reported_mm"]), np.asarray(t["policy"])
            rec.set_time("arm_time", duration=float(t["t_s"][-1]) + arm_time_before_s)
            cuts = np.flatnonzero(np.diff(policy)) + 1
            starts, ends = np.r_[0, cuts], np.r_[cuts, len(policy)]
            strips = [pos[max(a - 1, 0) : b] for a, b in zip(starts, ends, strict=True)]
            colours = [POLICY_COLOURS[self._names[int(policy[a])]] for a in starts]
            rec.log("probe/path", rr.LineStrips3D(strips, colors=colours, radii=0.15))
            if len(record.contacts):
                rec.log("contacts", rr.Points3D(record.contacts, radii=0.3, colors=CONTACT_COLOUR))
            rec.log("probe/position", rr.Points3D(pos[-1:], radii=1.0), static=True)
        for var in record.probe_variance:
            rec.set_time("planning_step", sequence=self.step)
            rec.log("exploration/probe_variance", rr.Scalars(var))
            self.step += 1

    def surface(self, points: np.ndarray | None, mesh=None) -> None:
        """The reconstruction, once it is made (points and mesh as in recording.rrd)."""
        if not self._alive():
            return
        if points is not None and len(points):
            self.rec.log(
                "reconstruction",
                self._rr.Points3D(points, radii=0.3, colors=[40, 160, 90]),
                static=True,
            )
        if mesh is not None and len(mesh[1]):
            self.rec.log(
                "reconstruction/mesh",
                self._rr.Mesh3D(
                    vertex_positions=mesh[0],
                    triangle_indices=mesh[1],
                    albedo_factor=[0.25, 0.65, 0.4, 0.8],
                ),
                static=True,
            )

    def close(self) -> None:
        """Send what is left and let go of the viewer (its window stays open)."""
        if not self.active:
            return
        self.active = False
        try:
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except RuntimeError as exc:  # the viewer went away: the run's files have it all
            self.log.info("live view: %s", exc)
        self.rec.disconnect()


LOOPBACK = "127.0.0.1"  # the viewer listens here only
FLUSH_TIMEOUT_S = 5.0
VIEWER_START_S = 20.0  # a first start of the viewer compiles its shaders
CONTACT_COLOUR = [255, 140, 0]


def _say(log: logging.Logger, text: str) -> None:
    log.warning("%s", text)
    print(f"warning: {text}", file=sys.stderr, flush=True)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def _listening(port: int, process: subprocess.Popen) -> bool:
    """Wait for the viewer to accept connections on the port (False when it exits first)."""
    deadline = time.monotonic() + VIEWER_START_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            return False
        try:
            with socket.create_connection((LOOPBACK, port), timeout=0.5):
                return True
        except OSError:
            time.sleep(0.1)
    return False
