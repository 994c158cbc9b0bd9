"""The rerun recording of a run (recording.rrd): probe path by policy, contacts, forces, σ²_E,
surfaces."""

from __future__ import annotations

import logging
import shutil
import subprocess
from pathlib import Path

import numpy as np
import trimesh

from metrology.control import POLICY_CODES, POLICY_COLOURS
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
) -> None:
    """Build recording.rrd from the run directory's trace and the final model (viewer optional);
    surface_mesh: (vertices, faces) of the measured surface's mesh, where one was made."""
    import pyarrow.parquet as pq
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
        t = pq.read_table(trace_file).to_pydict()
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
        rec.log("contacts", rr.Points3D(contacts, radii=0.3, colors=[255, 140, 0]), static=True)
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
    rec.flush()
    del rec
    tmp.replace(path)


def spawn_viewer(path: Path, log: logging.Logger) -> None:
    """Open the rerun viewer on a recording, where one is installed (it runs on by itself)."""
    exe = shutil.which("rerun")
    if exe is None:
        log.warning("--viewer: no rerun viewer installed; open recording.rrd elsewhere")
        return
    subprocess.Popen([exe, str(path)])
