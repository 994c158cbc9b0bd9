"""Closest points on a triangle mesh: the simulator's contact oracle and the metrics' reference.

Open3D's stubs lack its Tensor-from-numpy constructor: those calls carry a type: ignore.
"""

from __future__ import annotations

import functools
import math

import numpy as np


class ClosestPoints:
    """Closest-point queries on a triangle mesh (Open3D RaycastingScene), refined in float64."""

    def __init__(self, mesh):
        import open3d as o3d

        self._o3d = o3d
        self.vertices = np.asarray(mesh.vertices, dtype=np.float64)
        self.faces = np.asarray(mesh.faces, dtype=np.int64)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(self.vertices.astype(np.float32)),  # type: ignore[call-overload]
            o3d.core.Tensor(self.faces.astype(np.uint32)),  # type: ignore[call-overload]
        )
        tri = self.vertices[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.face_normals = n / np.linalg.norm(n, axis=1, keepdims=True)
        self.face_offsets = np.einsum("ij,ij->i", self.face_normals, tri[:, 0])
        # Query buffers shared with Open3D: building a tensor per call costs more than the query.
        self._buffers = {m: np.zeros((m, 3), dtype=np.float32) for m in (1, 2)}
        self._queries = {m: o3d.core.Tensor.from_numpy(b) for m, b in self._buffers.items()}

    @functools.cached_property
    def _face_planes(self) -> list[tuple[float, float, float, float]]:
        """The faces' planes (unit normal, offset) as Python floats: the control loop's scalar
        path reads these per query. Built on its first call only (0.3 kB a face: 51 MB for the
        large dome's 175,000, which the reports' and metrics' queries never read)."""
        return [
            (a, b, c, o)
            for (a, b, c), o in zip(
                self.face_normals.tolist(), self.face_offsets.tolist(), strict=True
            )
        ]

    def prepare_scalar_queries(self) -> None:
        """Build what `closest_scalar` reads (the faces' planes) now, not at its first use: a
        control loop's first contact must not pay for it (0.2 s for 131,040 faces)."""
        self._face_planes  # noqa: B018 - the cached property's first call builds it

    def closest(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Unsigned distance from x (3,) to the surface and the unit direction surface -> x."""
        return self.closest_many(x)[0]

    def closest_many(self, *xs: np.ndarray) -> list[tuple[float, np.ndarray]]:
        """`closest` for one or two points in one Open3D call."""
        return [(d, np.array(n)) for d, n in self.closest_scalar(*(x.tolist() for x in xs))]

    def closest_scalar(self, *xs: list[float]) -> list[tuple[float, tuple[float, float, float]]]:
        """`closest_many` on points given as [x, y, z] lists, answering (distance, unit normal as a
        tuple): the control loop's path, where numpy's per-call cost on 3-vectors dominates."""
        buf = self._buffers[len(xs)]
        buf[: len(xs)] = xs
        hit = self.scene.compute_closest_points(self._queries[len(xs)])
        uvs, faces = hit["primitive_uvs"].numpy().tolist(), hit["primitive_ids"].numpy().tolist()
        points = None
        out = []
        for i, (x, (u, v), face) in enumerate(zip(xs, uvs, faces, strict=True)):
            if u > 1e-4 and v > 1e-4 and u + v < 1 - 1e-4:
                # Interior of a face: the exact float64 plane distance (Open3D works in float32).
                a, b, c, o = self._face_planes[face]
                d = a * x[0] + b * x[1] + c * x[2] - o
                out.append((d, (a, b, c)) if d >= 0 else (-d, (-a, -b, -c)))
                continue
            if points is None:
                points = hit["points"].numpy().astype(np.float64).tolist()
            p = points[i]
            dx, dy, dz = x[0] - p[0], x[1] - p[1], x[2] - p[2]
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            out.append(
                (d, (dx / d, dy / d, dz / d)) if d > 0 else (d, tuple(self._face_planes[face][:3]))
            )
        return out

    def distances(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distances (n,) of many points (float32 precision)."""
        query = self._o3d.core.Tensor(np.asarray(points, dtype=np.float32))  # type: ignore[call-overload]
        return self.scene.compute_distance(query).numpy().astype(np.float64)

    def signed_distances(self, points: np.ndarray) -> np.ndarray:
        """Signed distances (n,) of many points (float32 precision): + in free space, - inside
        the material (the mesh must be closed)."""
        query = self._o3d.core.Tensor(np.asarray(points, dtype=np.float32))  # type: ignore[call-overload]
        return self.scene.compute_signed_distance(query).numpy().astype(np.float64)

    def nearest_planes(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For many points, the plane of the face nearest each (as the mesh winds it): unit
        normals (n, 3) and offsets (n,), so that n·x − offset is a point's signed distance from
        that face's plane, in float64 (the point-to-plane distance of a registration); and each
        point's distance from the surface itself (n,), float32 precision (a point far beyond a
        face's edge lies on its plane, not on it)."""
        p = np.asarray(points, dtype=np.float64)
        query = self._o3d.core.Tensor(p.astype(np.float32))  # type: ignore[call-overload]
        hit = self.scene.compute_closest_points(query)
        faces = hit["primitive_ids"].numpy().astype(np.int64)
        distance = np.linalg.norm(p - hit["points"].numpy().astype(np.float64), axis=1)
        return self.face_normals[faces], self.face_offsets[faces], distance

    def face_normals_at(self, points: np.ndarray) -> np.ndarray:
        """The unit normals (n, 3) of the faces nearest to many points (as the mesh winds them:
        outward for a closed, outward-wound mesh)."""
        query = self._o3d.core.Tensor(np.asarray(points, dtype=np.float32))  # type: ignore[call-overload]
        faces = self.scene.compute_closest_points(query)["primitive_ids"].numpy()
        return self.face_normals[faces.astype(np.int64)]
