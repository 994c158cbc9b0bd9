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


def test_outlier_removal_drops_the_far_points():
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-10, 10, (500, 2)), rng.normal(0, 0.01, 500)]
    far = np.array([[0, 0, 8.0], [5, 5, -9.0]])
    keep = remove_outliers(np.r_[plane, far])
    assert not keep[-2:].any() and keep[:-2].mean() > 0.95
