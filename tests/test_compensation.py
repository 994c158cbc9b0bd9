"""measure.compensation: tip-radius compensation of points and meshes, outlier removal."""

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from metrology.measure import (
    compensate,
    compensate_mesh,
    remove_outliers,
    tip_intrusion,
)


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 10_000), radius=st.floats(0.1, 20))
def test_compensation_moves_each_point_by_exactly_the_tip_radius(seed, radius):
    rng = np.random.default_rng(seed)
    p, n = rng.normal(size=(50, 3)) * 30, rng.normal(size=(50, 3))
    moved = compensate(p, n, radius)
    np.testing.assert_allclose(np.linalg.norm(moved - p, axis=1), radius, rtol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", moved - p, n) > 0, True)


def test_compensation_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"expected \(n, 3\), got \(5, 2\)"):
        compensate(np.zeros((5, 2)), np.ones((5, 2)), 1.0)


def test_mesh_compensation_keeps_a_smooth_offset_and_drops_what_folds():

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=20.0)  # faces wound outward
    out = sphere.vertices / 20.0
    v, f = compensate_mesh(
        sphere.vertices, out, sphere.faces, 10.0
    )  # a spherical cavity: r 20 -> 30
    assert len(f) == len(sphere.faces) and np.allclose(np.linalg.norm(v, axis=1), 30.0)
    th, z = np.meshgrid(np.linspace(0, 2 * np.pi, 65)[:-1], np.linspace(0, 20, 11), indexing="ij")
    tube = np.c_[
        20 * np.cos(th.ravel()), 20 * np.sin(th.ravel()), z.ravel()
    ]  # a shaft's centre surface, r 20
    i, j = np.meshgrid(np.arange(64), np.arange(10), indexing="ij")
    a, b, c, d = 11 * i + j, 11 * ((i + 1) % 64) + j, 11 * ((i + 1) % 64) + j + 1, 11 * i + j + 1
    faces = np.r_[np.c_[a.ravel(), b.ravel(), c.ravel()], np.c_[a.ravel(), c.ravel(), d.ravel()]]
    toward_axis = -np.c_[tube[:, :2] / 20.0, np.zeros(len(tube))]
    v, f = compensate_mesh(tube, toward_axis, faces, 15.0)  # a Ø10 shaft
    assert len(f) == len(faces) and np.allclose(np.linalg.norm(v[:, :2], axis=1), 5.0)
    _, f = compensate_mesh(
        tube, toward_axis, faces, 25.0
    )  # tighter than the tip round the axis: all turn over
    assert len(f) == 0
    wavy = tube * (1 + 0.075 * np.sin(8 * th.ravel()))[:, None] * [1, 1, 0] + tube * [0, 0, 1]
    normals = np.array(trimesh.Trimesh(wavy, faces, process=False).vertex_normals)
    normals *= -np.sign(np.einsum("ij,ij->i", normals, wavy * [1, 1, 0]))[
        :, None
    ]  # toward the axis
    v, f = compensate_mesh(
        wavy, normals, faces, 15.0
    )  # the crests curve at ≈ 4 mm: they fold, the troughs do not
    assert 0.1 * len(faces) < len(faces) - len(f) < 0.6 * len(faces)
    assert f.max() == len(v) - 1 and len(np.unique(f)) == len(v)


def _rolled_over_an_edge(radius=10.0):
    """The tip rolled over a block's edge along y (material where x < 0 and z < 0): its centres
    along the top face, round the edge and down the side, and the true normals toward the material
    at them."""
    a = np.linspace(-30.0, 0.0, 31)
    phi = np.radians(np.linspace(0.0, 90.0, 19))[1:-1]
    b = np.linspace(0.0, -30.0, 31)
    centres = np.r_[
        np.c_[a, 0 * a, radius + 0 * a],
        np.c_[radius * np.sin(phi), 0 * phi, radius * np.cos(phi)],
        np.c_[radius + 0 * b, 0 * b, b],
    ]
    normals = np.r_[
        np.tile([0.0, 0.0, -1.0], (31, 1)),
        -np.c_[np.sin(phi), 0 * phi, np.cos(phi)],
        np.tile([-1.0, 0.0, 0.0], (31, 1)),
    ]
    return centres, normals


def test_points_where_the_tip_had_been_are_found_by_how_deep_they_lie_in_its_balls():
    centres, normals = _rolled_over_an_edge()
    true = compensate(centres, normals, 10.0)  # the faces and the edge itself
    assert np.all(tip_intrusion(true, centres, 10.0) < 1e-9)
    # a kernel that rounds the edge: the normals turn smoothly from the top's to the side's from
    # 10 mm before the roll to 10 mm after it along the centres' path
    path = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(centres, axis=0), axis=1))] - 30.0
    t = np.clip((path + 10.0) / (10.0 * np.pi / 2 + 20.0), 0, 1)
    smooth = -np.c_[np.sin(t * np.pi / 2), 0 * t, np.cos(t * np.pi / 2)]
    moved = compensate(centres, smooth, 10.0)
    depth = tip_intrusion(moved, centres, 10.0)
    free = np.hypot(np.maximum(moved[:, 0], 0), np.maximum(moved[:, 2], 0))  # from the block
    assert (free > 0.5).sum() > 10  # off the part, in the open, by over 0.5 mm
    assert np.all(depth[free > 0.5] > 0.2)  # each where the tip had been and felt nothing
    assert np.all(depth <= free + 1e-9)  # the depth never overstates how far off a point is


def test_mesh_compensation_drops_the_faces_where_the_tip_had_been():
    centres, normals = _rolled_over_an_edge()
    y = np.array([-5.0, 5.0])
    vertices = np.concatenate([centres + [0, yy, 0] for yy in y])
    n = len(centres)
    i = np.arange(n - 1)
    faces = np.r_[np.c_[i, i + 1, n + i + 1], np.c_[i, n + i + 1, n + i]]
    both = np.r_[normals, normals]
    _, kept = compensate_mesh(vertices, both, faces, 10.0, vertices, 0.2)
    _, every = compensate_mesh(vertices, both, faces, 10.0)
    assert len(kept) == len(every)  # the true offset: nothing where the tip had been
    bent = both.copy()
    bent[: n // 2] = bent[n : n + n // 2] = [0.0, 0.0, -1.0]  # the top's normal carried round
    _, kept = compensate_mesh(vertices, bent, faces, 10.0, vertices, 0.2)
    _, every = compensate_mesh(vertices, bent, faces, 10.0)
    assert len(kept) < len(every)


def test_outlier_removal_drops_the_far_points():
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-10, 10, (500, 2)), rng.normal(0, 0.01, 500)]
    far = np.array([[0, 0, 8.0], [5, 5, -9.0]])
    keep = remove_outliers(np.r_[plane, far])
    assert not keep[-2:].any() and keep[:-2].mean() > 0.95
