"""gpis.extraction: S_recon points and meshes on known shapes, and what the probe felt."""

import numpy as np
import pytest

from metrology.gpis import ERGPIS
from tests.samples import bore_data, explore


def _check_surface(surface, distance_fn, normal_fn, tol_mm=0.2, tol_deg=3.0):
    assert len(surface.points) > 100
    assert np.abs(distance_fn(surface.points)).max() <= tol_mm
    cos = np.einsum("ij,ij->i", surface.normals, normal_fn(surface.points))
    angles = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert np.percentile(angles, 95) <= tol_deg


def test_bore_surface_and_normals():
    contacts, void = bore_data(900, np.random.default_rng(8))
    er = explore(contacts, void)
    s = er.surface([-25, -25, -16], [25, 25, -4])

    def radial(p):
        return np.c_[p[:, :2] / np.linalg.norm(p[:, :2], axis=1, keepdims=True), np.zeros(len(p))]

    _check_surface(
        s, lambda p: np.linalg.norm(p[:, :2], axis=1) - 20.0, radial
    )  # normals point outward


def _check_mesh(mesh, distance_fn, away_fn, area_mm2, tol_mm=0.2, tol_deg=3.0):
    """Vertices on the surface, vertex normals toward the material, every face wound away from it,
    the area of the region asked for (within 5 %)."""
    import trimesh

    assert len(mesh.faces) > 100 and mesh.faces.max() < len(mesh.vertices)
    assert np.abs(distance_fn(mesh.vertices)).max() <= tol_mm
    cos = -np.einsum("ij,ij->i", mesh.normals, away_fn(mesh.vertices))
    assert np.percentile(np.degrees(np.arccos(np.clip(cos, -1, 1))), 95) <= tol_deg
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    assert np.all(np.einsum("ij,ij->i", tm.face_normals, away_fn(tm.triangles_center)) > 0.8)
    assert tm.is_winding_consistent and tm.area == pytest.approx(area_mm2, rel=0.05)


def test_bore_mesh(monkeypatch):
    contacts, void = bore_data(900, np.random.default_rng(8))
    er = explore(contacts, void)
    asked = []
    predict = er.rgpis.predict
    monkeypatch.setattr(
        er.rgpis, "predict", lambda x, **kw: asked.append(len(x)) or predict(x, **kw)
    )
    mesh = er.mesh([-25, -25, -16], [25, 25, -4])

    def toward_axis(p):
        return np.c_[-p[:, :2] / np.linalg.norm(p[:, :2], axis=1, keepdims=True), np.zeros(len(p))]

    _check_mesh(
        mesh, lambda p: np.linalg.norm(p[:, :2], axis=1) - 20.0, toward_axis, 2 * np.pi * 20 * 12
    )
    assert asked[1] < 0.2 * 51 * 51 * 13  # the grid's values near the band only, not the whole box


def test_sphere_mesh():
    rng = np.random.default_rng(9)
    u = rng.normal(size=(900, 3))
    u[:, 2] = np.abs(u[:, 2])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = rng.normal(size=(1800, 3))
    v[:, 2] = np.abs(v[:, 2])
    er = explore(
        45.0 * u, v / np.linalg.norm(v, axis=1, keepdims=True) * rng.uniform(47, 60, (1800, 1))
    )
    mesh = er.mesh([-40, -40, 10], [40, 40, 44])
    xy = (
        np.linspace(-40, 40, 801)[:-1] + 0.05
    )  # the sphere's area in the box: ∫∫ R / z dx dy, 10 <= z <= 44
    z = np.sqrt(np.maximum(45.0**2 - xy[:, None] ** 2 - xy[None] ** 2, 1e-9))
    cap = float(np.sum(np.where((z >= 10) & (z <= 44), 45.0 / z, 0.0)) * 0.1**2)
    _check_mesh(
        mesh,
        lambda p: np.linalg.norm(p, axis=1) - 45.0,
        lambda p: p / np.linalg.norm(p, axis=1)[:, None],
        cap,
        tol_mm=0.25,
    )


def test_sphere_surface_and_normals():
    rng = np.random.default_rng(9)
    u = rng.normal(size=(900, 3))
    u[:, 2] = np.abs(u[:, 2])  # the upper half, as an exterior part shows it
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    contacts = 45.0 * u  # R35 bump + r10 tip
    v = rng.normal(size=(1800, 3))
    v[:, 2] = np.abs(v[:, 2])
    void = v / np.linalg.norm(v, axis=1, keepdims=True) * rng.uniform(47, 60, (1800, 1))
    er = explore(contacts, void)
    s = er.surface([-40, -40, 10], [40, 40, 44])
    # 900 contacts on the hemisphere are ≈ 3.8 mm apart: 99 % of the points within 0.13 mm, all
    # within 0.25
    _check_surface(
        s,
        lambda p: np.linalg.norm(p, axis=1) - 45.0,
        lambda p: -p / np.linalg.norm(p, axis=1)[:, None],
        tol_mm=0.25,
    )


def test_plane_surface_and_normals():
    rng = np.random.default_rng(10)
    contacts = np.c_[rng.uniform(-30, 30, (800, 2)), np.full(800, 10.0)]
    void = np.c_[rng.uniform(-30, 30, (1600, 2)), rng.uniform(12, 25, 1600)]
    er = explore(contacts, void)
    s = er.surface([-20, -20, 5], [20, 20, 15])
    _check_surface(s, lambda p: p[:, 2] - 10.0, lambda p: np.tile([0, 0, -1.0], (len(p), 1)))


def _lobed_wall(th):
    """OBJ.3's pocket wall r(θ) = 30 (1 + 0.15 sin 2θ + 0.10 cos 3θ + 0.05 sin 5θ) in plan, with
    outward normals."""
    r = 30 * (1 + 0.15 * np.sin(2 * th) + 0.10 * np.cos(3 * th) + 0.05 * np.sin(5 * th))
    dr = 30 * (0.30 * np.cos(2 * th) - 0.30 * np.sin(3 * th) + 0.25 * np.cos(5 * th))
    t = np.c_[dr * np.cos(th) - r * np.sin(th), dr * np.sin(th) + r * np.cos(th)]
    return np.c_[r * np.cos(th), r * np.sin(th)], np.c_[t[:, 1], -t[:, 0]] / np.linalg.norm(
        t, axis=1, keepdims=True
    )


def test_extraction_for_compensation_leaves_no_gaps_in_a_pockets_lobes():
    """In a lobe the wall curves round the probe: the centre surface is several times tighter than
    the wall, so evenly spaced centre points land far apart once compensated, unless extraction
    knows the offset and samples finer there."""
    rng = np.random.default_rng(12)
    p, n = _lobed_wall(rng.uniform(0, 2 * np.pi, 1200))
    contacts = np.c_[p - 10 * n, rng.uniform(-14, -4, 1200)]  # probe centres, r = 10 tip
    p, n = _lobed_wall(rng.uniform(0, 2 * np.pi, 1200))
    void = np.c_[(p - 10 * n) * rng.uniform(0.1, 0.85, (1200, 1)), rng.uniform(-14, -4, 1200)]
    er = explore(contacts, void)
    p, _ = _lobed_wall(np.linspace(0, 2 * np.pi, 2000))
    wall = np.c_[np.repeat(p, 5, axis=0), np.tile(np.linspace(-11, -7, 5), 2000)]
    from scipy.spatial import cKDTree

    gaps, between_levels = {}, {}
    for offset in (0.0, 10.0):
        s = er.surface([-50, -50, -12], [50, 50, -6], offset_mm=offset)
        gaps[offset] = cKDTree(s.points + 10 * s.normals).query(wall)[0].max()
        between_levels[offset] = np.mean(np.abs(s.points[:, 2] - np.round(s.points[:, 2])) > 0.25)
    assert gaps[0.0] > 1.2 and gaps[10.0] < 0.8  # measured 1.37 and 0.69 mm
    # the measured surface comes from a body-centred lattice: on a wall, rings every half step, not
    # every step
    assert between_levels[0.0] < 0.05 and between_levels[10.0] > 0.3


def test_surface_keeps_only_what_the_probe_felt():
    """With force normals the surface is kept where they agree; flipped normals disown it all."""
    contacts, void = bore_data(900, np.random.default_rng(8))
    radial = np.c_[contacts[:, :2], np.zeros(len(contacts))] / 20.0
    felt = explore(contacts, void, -radial)  # the force pushes the probe toward the axis
    s = felt.surface([-25, -25, -16], [25, 25, -4])
    assert len(s.points) > 100
    wrong = explore(contacts, void, radial)
    assert len(wrong.surface([-25, -25, -16], [25, 25, -4]).points) == 0
    again = ERGPIS.from_state(felt.cfg, np.random.default_rng(0), felt.state())
    np.testing.assert_array_equal(again.normals, felt.normals)
