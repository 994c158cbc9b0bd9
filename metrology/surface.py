"""From S_recon to measured surface points: probe-radius compensation and outlier removal."""

from __future__ import annotations

import numpy as np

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
