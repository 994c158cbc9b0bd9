"""Known-answer tests in the manner of ISO 10360-6: generated points, known parameters, any pose."""

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from metrology.measure import (
    fit_circle,
    fit_cone,
    fit_cylinder,
    fit_plane,
    fit_sphere,
    fit_wall,
)

UM = 1e-3


seeds = st.integers(0, 2**31)


def pose(seed):
    rng = np.random.default_rng(seed)
    return Rotation.random(random_state=seed).as_matrix(), rng.uniform(-100, 100, 3), rng


@settings(max_examples=40, deadline=None)
@given(seed=seeds, arc_deg=st.floats(90, 360), radius=st.floats(2, 200))
def test_circle_arcs_exact(seed, arc_deg, radius):
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, np.radians(arc_deg), 60)
    angle, shift = rng.uniform(0, 2 * np.pi), rng.uniform(-100, 100, 2)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    pts = np.c_[radius * np.cos(th), radius * np.sin(th)] @ rot.T + shift
    fit = fit_circle(pts)
    assert abs(fit.radius - radius) <= UM and np.linalg.norm(fit.centre - shift) <= UM


@settings(max_examples=30, deadline=None)
@given(seed=seeds, radius=st.floats(3, 100), length=st.floats(5, 80))
def test_cylinder_any_orientation_exact(seed, radius, length):
    R, t, rng = pose(seed)
    th, z = rng.uniform(0, 2 * np.pi, 200), rng.uniform(0, length, 200)
    pts = np.c_[radius * np.cos(th), radius * np.sin(th), z] @ R.T + t
    normals = np.c_[np.cos(th), np.sin(th), 0 * z] @ R.T
    fit = fit_cylinder(pts, normals=normals)
    assert abs(fit.radius - radius) <= UM and abs(abs(fit.axis @ R[:, 2]) - 1) <= 1e-9
    assert np.abs(fit.residuals).max() <= UM


@settings(max_examples=30, deadline=None)
@given(seed=seeds, half_deg=st.floats(10, 60))
@example(seed=2452, half_deg=27.75)  # a nearly isotropic cloud: its principal axes miss the axis
def test_cone_any_orientation_exact(seed, half_deg):
    R, t, rng = pose(seed)
    a = np.radians(half_deg)
    h, ph = rng.uniform(5, 30, 300), rng.uniform(0, 2 * np.pi, 300)
    pts = np.c_[h * np.tan(a) * np.cos(ph), h * np.tan(a) * np.sin(ph), h] @ R.T + t
    fit = fit_cone(pts)
    assert abs(fit.angle_deg - 2 * half_deg) <= 1e-6 and np.linalg.norm(fit.apex - t) <= UM


@settings(max_examples=30, deadline=None)
@given(seed=seeds, radius=st.floats(1, 100))
def test_sphere_and_plane_exact(seed, radius):
    R, t, rng = pose(seed)
    u = rng.normal(size=(100, 3))
    u[:, 2] = np.abs(u[:, 2])  # a hemisphere, as a probe sees a sphere on a plate
    sphere = radius * u / np.linalg.norm(u, axis=1, keepdims=True) @ R.T + t
    fit = fit_sphere(sphere)
    assert abs(fit.radius - radius) <= UM and np.linalg.norm(fit.centre - t) <= UM
    plane = np.c_[rng.uniform(-50, 50, (50, 2)), np.zeros(50)] @ R.T + t
    assert fit_plane(plane).form <= UM and abs(abs(fit_plane(plane).normal @ R[:, 2]) - 1) <= 1e-9


def test_noisy_fits_are_within_their_statistics():
    rng = np.random.default_rng(1)
    th = rng.uniform(0, 2 * np.pi, 400)
    errors = []
    for _ in range(50):
        pts = np.c_[30 * np.cos(th), 30 * np.sin(th)] + rng.normal(0, 0.01, (400, 2))
        errors.append(fit_circle(pts).radius - 30)
    # radius std of a full-circle LSQ fit: sigma / sqrt(n)
    assert np.std(errors) == pytest.approx(0.01 / np.sqrt(400), rel=0.35)
    assert abs(np.mean(errors)) < 3 * 0.01 / np.sqrt(400 * 50) + 1e-5


@settings(max_examples=20, deadline=None)
@given(seed=seeds)
def test_minimum_zone_never_exceeds_least_squares_and_sizes_are_ordered(seed):
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, 80)
    wobble = 0.02 * np.sin(3 * th) + rng.normal(0, 0.01, 80)
    pts = np.c_[(25 + wobble) * np.cos(th), (25 + wobble) * np.sin(th)]
    lsq, mz = fit_circle(pts), fit_circle(pts, "min_zone")
    assert mz.form <= lsq.form + 1e-9
    mc, mi = fit_circle(pts, "min_circumscribed"), fit_circle(pts, "max_inscribed")
    assert mc.diameter >= lsq.diameter >= mi.diameter
    u = rng.normal(size=(120, 3))
    sph = (20 + rng.normal(0, 0.01, 120))[:, None] * u / np.linalg.norm(u, axis=1, keepdims=True)
    assert fit_sphere(sph, "min_zone").form <= fit_sphere(sph).form + 1e-9
    plane = np.c_[rng.uniform(-10, 10, (60, 2)), rng.normal(0, 0.01, 60)]
    assert fit_plane(plane, "min_zone").form <= fit_plane(plane).form + 1e-9


def test_cylinder_minimum_zone_and_ordering():
    rng = np.random.default_rng(3)
    th, z = rng.uniform(0, 2 * np.pi, 300), rng.uniform(-10, 10, 300)
    r = 20 + rng.normal(0, 0.01, 300)
    pts = np.c_[r * np.cos(th), r * np.sin(th), z]
    normals = np.c_[np.cos(th), np.sin(th), 0 * z]
    lsq = fit_cylinder(pts, normals=normals)
    assert fit_cylinder(pts, "min_zone", normals).form <= lsq.form + 1e-9
    assert fit_cylinder(pts, "min_circumscribed", normals).diameter >= lsq.diameter
    assert fit_cylinder(pts, "max_inscribed", normals).diameter <= lsq.diameter


def test_wall_fits_a_flank_slope_and_all_or_holds_a_given_slope():
    rng = np.random.default_rng(5)
    th, z = rng.uniform(-1.5, 1.5, 300), rng.uniform(-8.0, -4.0, 300)
    rho = 8.0 + 0.5 * (z + 6.0)  # a flank: 0.5 mm of radius per mm of height about (22, -3)
    pts = np.c_[22.0 + rho * np.cos(th), -3.0 + rho * np.sin(th), z]
    wall = fit_wall(pts)
    np.testing.assert_allclose(wall.centre, [22.0, -3.0], atol=1e-9)
    assert wall.slope == pytest.approx(0.5, abs=1e-9)
    assert wall.radius + wall.slope * (-6.0 - wall.z0) == pytest.approx(8.0, abs=1e-9)
    np.testing.assert_allclose(wall.residuals, 0.0, atol=1e-9)
    held = fit_wall(pts, slope=0.0)  # held vertical: the flank's height shows in the residuals
    assert held.slope == 0.0 and np.ptp(held.residuals) > 1.5
