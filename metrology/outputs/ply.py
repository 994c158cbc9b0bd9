"""The run's PLY files: binary little-endian float64, written atomically, read back by the
report and the benchmarks (one module, so the writer and the reader cannot drift apart)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from metrology.files import atomic_write_bytes
from metrology.geometry import check_points

_HEADER = "ply\nformat binary_little_endian 1.0\ncomment {comment}\n"
_VERTEX = "element vertex {n}\nproperty double x\nproperty double y\nproperty double z\n"
_NORMALS = "property double nx\nproperty double ny\nproperty double nz\n"
_FACES = "element face {n}\nproperty list uchar int vertex_indices\n"
_END = "end_header\n"


OUTWARD = "normals outward, away from the material"  # the files' convention, as scan software's
_OLD_INWARD = "normals toward the material"  # surface.ply before issue 23


def write_points(path: str | Path, points: np.ndarray, normals: np.ndarray) -> Path:
    """surface.ply: tip-compensated points (n, 3) mm; normals (n, 3) given toward the material
    (the package's convention) are written outward, away from it, as scan and inspection software
    expect and as surface_mesh.ply's faces are wound; the header says so."""
    p, n = check_points(points), check_points(normals, name="normals")
    header = (
        _HEADER.format(comment=f"metrology surface: tip-compensated points, mm; {OUTWARD}")
        + _VERTEX.format(n=len(p))
        + _NORMALS
        + _END
    )
    return atomic_write_bytes(path, header.encode() + np.hstack([p, -n]).astype("<f8").tobytes())


def write_mesh(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> Path:
    """surface_mesh.ply: a triangle mesh, vertices (v, 3) mm and faces (f, 3) vertex indices."""
    comment = f"metrology surface mesh: tip-compensated, mm; faces wound so their {OUTWARD}"
    header = (
        _HEADER.format(comment=comment)
        + _VERTEX.format(n=len(vertices))
        + _FACES.format(n=len(faces))
        + _END
    )
    rows = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    rows["n"], rows["v"] = 3, faces
    body = np.asarray(vertices, dtype="<f8").tobytes() + rows.tobytes()
    return atomic_write_bytes(path, header.encode() + body)


def read_points(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The points (n, 3) and normals (n, 3) of a file `write_points` wrote, the normals toward
    the material again (the package's convention; a file from before issue 23 had them so)."""
    data = Path(path).read_bytes()
    end = data.index(_END.encode()) + len(_END)
    header = data[:end].decode()
    n = int(
        next(line.split()[2] for line in header.splitlines() if line.startswith("element vertex"))
    )
    rows = np.frombuffer(data[end:], dtype="<f8", count=6 * n).reshape(n, 6)
    inward = _OLD_INWARD in header
    return rows[:, :3].copy(), rows[:, 3:].copy() * (1.0 if inward else -1.0)
