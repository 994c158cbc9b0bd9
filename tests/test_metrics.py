"""measure.metrics: Chamfer distance, RMSD, section diameter and the reachable reference."""

import numpy as np
import pytest
import trimesh

from metrology.measure import (
    chamfer_mm2,
    reconstruction_metrics,
    reference_samples,
    rmsd_mm,
    section_diameter_mm,
)
from metrology.parts import PARTS

SPHERE = trimesh.creation.icosphere(subdivisions=5, radius=30.0)


def test_metrics_of_a_mesh_against_itself_are_zero():
    ref = trimesh.sample.sample_surface(SPHERE, 2000, seed=1)[0]
    assert chamfer_mm2(ref, ref) == 0.0
    assert rmsd_mm(trimesh.sample.sample_surface(SPHERE, 20000, seed=2)[0], SPHERE) < 1e-4


def test_metrics_against_an_offset_equal_the_offset():
    ref = trimesh.sample.sample_surface(SPHERE, 2000, seed=4)[0]
    offset = ref * (30.5 / 30.0)  # the same points, 0.5 mm outward
    assert rmsd_mm(offset, SPHERE) == pytest.approx(0.5, abs=0.01)
    assert chamfer_mm2(offset, ref) == pytest.approx(0.25 + 0.25, abs=0.01)  # 0.5² each way


def test_chamfer_has_the_reference_sampling_floor():
    """A perfect dense reconstruction still scores the 2,000-point reference's spacing."""
    ref = trimesh.sample.sample_surface(SPHERE, 2000, seed=4)[0]
    dense = trimesh.sample.sample_surface(SPHERE, 20000, seed=5)[0]
    area_per_point = SPHERE.area / 2000
    assert 0.05 * area_per_point < chamfer_mm2(dense, ref) < 0.5 * area_per_point


def test_section_diameter_is_the_circumscribed_circle():
    th = np.linspace(0, 2 * np.pi, 400)
    ring = np.c_[30 * np.cos(th), 30 * np.sin(th), np.full(400, -15.0)]
    assert section_diameter_mm(ring, -15.0, 0.5) == pytest.approx(60.0, abs=1e-3)
    assert section_diameter_mm(ring, 0.0, 0.5) is None


def test_reference_samples_are_reachable_wall_points_of_the_bore():
    mesh = PARTS["obj1"].mesh()
    ref = reference_samples(mesh, [-35, -35, -18], [35, 35, -2], 10.0)
    r = np.linalg.norm(ref[:, :2], axis=1)
    np.testing.assert_allclose(
        r, 30.0, atol=0.01
    )  # only the wall: top face and floor are out of reach
    m = reconstruction_metrics(ref, mesh, ref, -15.0, 60.0, 1.0)
    assert m.rmsd_mm < 1e-3 and m.coverage == 1.0


def test_reference_excludes_surfaces_the_probe_cannot_get_to():
    """OBJ.4's box reaches past the block's outer wall; only the pocket side is reachable from
    inside."""
    mesh = PARTS["obj4"].mesh()
    box = ([-65, -65, -8], [65, 65, -2])
    everything = reference_samples(mesh, *box, 10.0)
    reachable = reference_samples(mesh, *box, 10.0, start_mm=[0, 0, -5])
    assert np.linalg.norm(everything[:, :2], axis=1).max() > 74  # the block's outer wall (r = 75)
    assert np.linalg.norm(reachable[:, :2], axis=1).max() < 61  # pocket walls only (ears reach 60)


def test_the_reachable_space_asked_in_slabs_is_the_same(monkeypatch):
    """The free space's voxels go to the mesh a few x-slabs at a time (bounded memory on a large
    workspace): the same reference points as asked all at once."""
    import metrology.measure.metrics as metrics

    mesh = PARTS["obj4"].mesh()
    box = ([-65, -65, -8], [65, 65, -2])
    whole = reference_samples(mesh, *box, 10.0, start_mm=[0, 0, -5])
    monkeypatch.setattr(metrics, "REACH_QUERY_POINTS", 1000)  # one x-slab at a time, and less
    np.testing.assert_array_equal(reference_samples(mesh, *box, 10.0, start_mm=[0, 0, -5]), whole)


def test_section_of_a_sloped_flank_is_taken_at_the_plane():
    """A 45° cone: the band ±0.5 mm spans ±0.5 mm of radius; with normals the section is exact."""
    rng = np.random.default_rng(3)
    th, z = rng.uniform(0, 2 * np.pi, 4000), rng.uniform(-0.5, 0.5, 4000)
    r = 30.0 - z  # radius 30 at z = 0, shrinking upward
    pts = np.c_[r * np.cos(th), r * np.sin(th), z]
    normals = -np.c_[np.cos(th), np.sin(th), np.ones(4000)] / np.sqrt(2)  # into the material
    assert section_diameter_mm(pts, 0.0, 0.5) == pytest.approx(
        61.0, abs=0.05
    )  # the band's widest radius
    assert section_diameter_mm(pts, 0.0, 0.5, normals) == pytest.approx(60.0, abs=1e-6)
    flat = np.tile([0.0, 0.0, -1.0], (4000, 1))
    assert section_diameter_mm(pts, 0.0, 0.5, flat) is None  # a level surface has no section
