"""Geodesic flows on implicit surfaces (seed 000) and the local policy that follows them: a
geodesic on a sphere is a great circle, on a cylinder a helix, on a GPIS fitted to a bore the
same helix; the stroke chosen is the one that gains most variance; the explorer follows it."""

import json

import numpy as np
import pytest

from metrology.control import Explorer
from metrology.control.planner import STROKE_STEP_MM, geodesic_stroke
from metrology.geometry import geodesics, tangent_fan
from metrology.run import run_job
from tests.jobs import interrupt_at, short_job
from tests.samples import bore_data, explore
from tests.test_explore import explore as explore_job

R = 20.0


def sphere(p, hessian):
    """f = |x|² − R²: a sphere of radius R about the origin."""
    hess = np.repeat(2 * np.eye(3)[None], len(p), axis=0) if hessian else None
    return (p * p).sum(axis=1) - R * R, 2 * p, hess


def cylinder(p, hessian):
    """f = x² + y² − R²: a cylinder of radius R about z."""
    h = np.diag([2.0, 2.0, 0.0])
    hess = np.repeat(h[None], len(p), axis=0) if hessian else None
    return p[:, 0] ** 2 + p[:, 1] ** 2 - R * R, 2 * p * [1.0, 1.0, 0.0], hess


def helix(start_angle, z0, pitch_angle, s):
    """The helix at unit speed on the cylinder: φ = φ0 + s cos β / R, z = z0 + s sin β."""
    phi = start_angle + s * np.cos(pitch_angle) / R
    return np.c_[R * np.cos(phi), R * np.sin(phi), z0 + s * np.sin(pitch_angle)]


@pytest.mark.parametrize("heading", [0.0, 0.3, 1.2])
def test_a_geodesic_on_a_sphere_is_a_great_circle(heading):
    x0 = np.array([R, 0.0, 0.0])
    t0 = np.array([0.0, np.cos(heading), np.sin(heading)])
    flow = geodesics(sphere, x0, t0[None], np.pi * R / 2, step_mm=0.5)
    p = flow.points[0]
    plane = np.cross(x0, t0) / R
    assert flow.lengths[0] == pytest.approx(np.pi * R / 2)
    assert np.abs(p @ plane).max() < 1e-9  # in the plane through the centre
    assert np.abs(np.linalg.norm(p, axis=1) - R).max() < 1e-9  # on the sphere
    assert np.linalg.norm(p[-1] - R * t0) < 1e-6  # a quarter of the circle along t0
    h = np.pi * R / 2 / (len(p) - 1)  # the arc length a step (≤ 0.5 mm: a whole number of steps)
    spacing = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert h <= 0.5 and spacing == pytest.approx(np.full(len(spacing), 2 * R * np.sin(h / 2 / R)))


@pytest.mark.parametrize("pitch", [0.0, 0.4, 1.0])
def test_a_geodesic_on_a_cylinder_is_a_helix(pitch):
    x0 = np.array([R, 0.0, 0.0])
    t0 = np.array([0.0, np.cos(pitch), np.sin(pitch)])
    flow = geodesics(cylinder, x0, t0[None], 60.0, step_mm=0.5)
    s = np.linspace(0, 60.0, flow.points.shape[1])
    assert np.abs(flow.points[0] - helix(0.0, 0.0, pitch, s)).max() < 1e-6


def test_a_geodesic_on_a_gpis_fitted_to_a_bore_is_its_helix():
    """The field a run follows: the R-GPIS mean, its gradient and its finite-difference Hessian
    (`ERGPIS.surface_field`), fitted to contacts on a Ø40 probe-centre cylinder."""
    contacts, void = bore_data(600, np.random.default_rng(3))
    model = explore(contacts, void)
    for pitch in (0.0, 0.6):
        t0 = np.array([0.0, -np.cos(pitch), np.sin(pitch)])
        flow = geodesics(model.surface_field, [-R, 0.0, -10.0], t0[None], 14.0, step_mm=0.5)
        s = np.linspace(0, 14.0, flow.points.shape[1])
        assert flow.lengths[0] == pytest.approx(14.0)
        assert np.abs(flow.points[0] - helix(np.pi, -10.0, pitch, s)).max() < 0.1


def test_the_fields_hessian_matches_its_gradients_change():
    contacts, void = bore_data(300, np.random.default_rng(4))
    model = explore(contacts, void)
    x = np.array([[-19.0, 2.0, -9.0], [5.0, 19.0, -12.0]])
    value, grad, hess = model.surface_field(x, hessian=True)
    v0, g0, none = model.surface_field(x)
    assert none is None and np.allclose(value, v0) and np.allclose(grad, g0)
    assert np.allclose(hess, hess.transpose(0, 2, 1))
    dx = np.array([0.0, 0.0, 0.2])
    _, g1, _ = model.surface_field(x + dx)
    _, g_1, _ = model.surface_field(x - dx)
    assert np.allclose((g1 - g_1) / 0.4, hess[:, :, 2], atol=1e-4 * np.abs(hess).max())


def test_a_flow_stops_where_the_surface_has_no_normal():
    """Past x = 5.2 the field is flat (no data there): the flow that heads there stops."""

    def shelf(p, hessian):
        inside = p[:, 0] < 5.2
        g = np.where(inside[:, None], [0.0, 0.0, 1.0], 0.0)
        return p[:, 2], g, np.zeros((len(p), 3, 3)) if hessian else None

    flow = geodesics(shelf, [0.0, 0, 0], [[1.0, 0, 0], [-1.0, 0, 0]], 10.0, step_mm=0.5)
    assert flow.lengths[0] == pytest.approx(5.0) and flow.lengths[1] == pytest.approx(10.0)
    assert np.allclose(flow.points[0, -1], [5.0, 0, 0])


def test_the_fan_spans_the_tangent_plane():
    n = np.array([0.3, -0.2, 0.9])
    fan = tangent_fan(n, 8)
    assert np.allclose(fan @ (n / np.linalg.norm(n)), 0.0)
    assert np.allclose(np.linalg.norm(fan, axis=1), 1.0)
    assert np.allclose(fan.sum(axis=0), 0.0)  # evenly round


def plane(p, hessian):
    return (
        p[:, 2],
        np.tile([0.0, 0, 1.0], (len(p), 1)),
        np.zeros((len(p), 3, 3)) if hessian else None,
    )


def test_the_stroke_chosen_is_the_one_that_gains_most_variance():
    lo, hi = np.array([-50.0, -50, -10]), np.array([50.0, 50, 10])
    toward = np.array([-0.6, 0.8, 0.0])

    def variance(p):  # rises along `toward`
        return 0.5 + 0.01 * (p @ toward)

    path = geodesic_stroke(plane, variance, np.zeros(3), 10.0, 16, lo, hi, 1000.0)
    assert path is not None and len(path) == int(10.0 / STROKE_STEP_MM) + 1
    heading = (path[-1] - path[0]) / np.linalg.norm(path[-1] - path[0])
    assert heading @ toward > np.cos(np.radians(360 / 16 / 2) + 1e-9)
    # the same rise, but the workspace's side is 3 mm away that way: past it nothing is gained
    side = np.array([50.0, 3.0, 10.0])
    path = geodesic_stroke(plane, variance, np.zeros(3), 10.0, 16, lo, side, 1000.0)
    assert path is not None and (path[:, 1] <= 3.0 + 1e-9).all()


def test_no_stroke_before_the_model_has_a_surface():
    def flat(p, hessian):
        return np.zeros(len(p)), np.zeros((len(p), 3)), np.zeros((len(p), 3, 3))

    lo, hi = -np.ones(3) * 50, np.ones(3) * 50
    assert geodesic_stroke(flat, lambda p: np.ones(len(p)), np.zeros(3), 10, 8, lo, hi, 0) is None


def test_the_explorer_follows_geodesic_strokes_round_the_bore(project):
    explorer, seen = explore_job(
        short_job(project, "obj1-cylindrical-hole.toml", max_updates=6, local_policy="geodesic")
    )
    assert "geodesic" in seen
    contacts = explorer.model.contacts
    assert len(contacts) > 50
    # on the bore wall all along (Ø60 bore, r 10 tip: the centres 20 mm off its axis)
    r = np.hypot(contacts[:, 0], contacts[:, 1])
    assert np.percentile(np.abs(r - 20.0), 95) < 0.3


def test_a_killed_geodesic_run_resumes_with_its_stroke_counts(project, tmp_path, monkeypatch):
    job = short_job(project, "obj1-cylindrical-hole.toml", max_updates=6, local_policy="geodesic")
    real = interrupt_at(monkeypatch, Explorer, "iteration", 4)
    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        run_job(job, out=run, progress=False)
    with np.load(run / "checkpoint.npz") as saved:
        before = dict(zip(saved["stroke_names"], saved["stroke_counts"], strict=True))
    assert before["planned"] >= 1
    monkeypatch.setattr(Explorer, "iteration", real)
    outcome = run_job(job, resume=run, progress=False)
    stats = json.loads(outcome.run_dir.file("results.json").read_text())["stats"]
    strokes = stats["geodesic_strokes"]
    assert strokes["planned"] > before["planned"]
    assert strokes["planned"] >= strokes["completed"] + strokes["left"] + strokes["broken"]
    assert stats["policy_steps"]["geodesic"] > 0
