"""From S_recon to measured surface points: probe-radius compensation and outlier removal."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from metrology.geometry import check_points


def compensate(points, normals, tip_radius_mm: float) -> np.ndarray:
    """Shift probe-centre points by the tip radius along their unit normals (toward the material).

    points, normals : (n, 3). For a cavity the normals point away from its axis, for an exterior
    part into it; every point moves by exactly `tip_radius_mm`.
    """
    p, n = check_points(points), check_points(normals, name="normals")
    if p.shape != n.shape:
        raise ValueError(f"points {p.shape} and normals {n.shape} differ")
    lengths = np.linalg.norm(n, axis=1, keepdims=True)
    if np.any(lengths == 0):
        raise ValueError("normals: zero-length normal")
    return p + tip_radius_mm * n / lengths


def tip_intrusion(points, centres, tip_radius_mm: float) -> np.ndarray:
    """How deep (mm) each of points (n, 3) lies inside the tip's ball at the nearest contact centre
    of centres (m, 3); 0 outside every ball.

    In contact the tip's ball holds no material but the point it touches, so all of the part lies
    outside every contact's ball: a measured point d inside one is at least d (less the centres'
    noise) from any material — where the tip has been, and felt nothing. A compensated contact
    lies exactly on its own ball; a point deep inside another is a compensation along a normal
    the reconstruction got wrong (the kernel rounding an edge or a step sharper than its length
    scale)."""
    p = check_points(points)
    c = check_points(centres, name="centres")
    if not len(p) or not len(c):
        return np.zeros(len(p))
    d, _ = cKDTree(c).query(p)
    return np.maximum(tip_radius_mm - d, 0.0)


def compensate_mesh(
    vertices,
    normals,
    faces,
    tip_radius_mm: float,
    centres=None,
    margin_mm: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """A probe-centre mesh moved by the tip radius: (vertices, faces).

    Where the centre surface curves tighter than the tip the offset folds over itself, and the faces
    there turn over (the probe cannot have touched such a part surface with those normals); those
    faces are dropped, and the vertices no face uses with them. With the contact centres (m, 3)
    and a margin, so are the faces with a vertex deeper than the margin inside a contact's tip
    ball (`tip_intrusion`)."""
    moved = compensate(vertices, normals, tip_radius_mm) if len(vertices) else np.empty((0, 3))
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if not len(f):
        return moved, f
    if centres is not None and margin_mm is not None:
        free = tip_intrusion(moved, centres, tip_radius_mm) > margin_mm
        f = f[~free[f].any(axis=1)]

    def face_normals(v):
        return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])

    kept = f[
        np.einsum(
            "ij,ij->i", face_normals(np.asarray(vertices, dtype=np.float64)), face_normals(moved)
        )
        > 0
    ]
    used, index = np.unique(kept, return_inverse=True)
    return moved[used], index.reshape(-1, 3)


def remove_outliers(points, neighbors: int = 20, std_ratio: float = 2.0) -> np.ndarray:
    """Mask of the points kept by statistical outlier removal (Open3D).

    A point is an outlier when its mean distance to its `neighbors` nearest neighbours exceeds
    the global mean of that distance by more than `std_ratio` standard deviations.
    """
    import open3d as o3d

    p = check_points(points)
    keep = np.zeros(len(p), dtype=bool)
    if len(p) <= neighbors:
        keep[:] = True
        return keep
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    _, index = cloud.remove_statistical_outlier(nb_neighbors=neighbors, std_ratio=std_ratio)
    keep[np.asarray(index, dtype=np.int64)] = True
    return keep
