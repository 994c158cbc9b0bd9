"""The surface's friction (issue 21 §1): the simulator's friction regions, the friction map over
the sliding contacts located on the tip, its strokes, and what a run writes of them."""

import csv
import json

import numpy as np
import pytest

from metrology.config import CellSection, FrictionRegion
from metrology.control import ExplorerState, TipSensing, sense_contacts
from metrology.gpis import FrictionMap, strokes
from metrology.gpis.friction import FRICTION_PRIOR_SD, FRICTION_TILE_TOLERANCE
from metrology.outputs.rundir import RunDirectory
from metrology.run import run_job
from metrology.run.recorder import Checkpoint, Recorder
from tests.jobs import assert_validate_says, short_job
from tests.test_intrinsic import _slide
from tests.test_recording import _entities

HALF = {"min_mm": [0.0, -100.0, -100.0], "max_mm": [100.0, 100.0, 100.0], "friction": 0.5}


def test_the_first_region_that_holds_a_point_gives_its_friction():
    cell = CellSection(
        friction=0.3,
        friction_regions=[
            FrictionRegion(min_mm=(0.0, -9.0, -9.0), max_mm=(9.0, 9.0, 9.0), friction=0.1),
            FrictionRegion(**HALF),
        ],
    )
    mu = cell.friction_at([[1.0, 0, 0], [20.0, 0, 0], [-1.0, 0, 0]])
    np.testing.assert_array_equal(mu, [0.1, 0.5, 0.3])


def test_a_box_inside_out_is_refused_by_key(project, capsys):
    bad = {"min_mm": [0.0, 0.0, 0.0], "max_mm": [0.0, 1.0, 1.0], "friction": 0.5}
    assert_validate_says(
        project, capsys, "max_mm: must exceed min_mm", cell={"friction_regions": [bad]}
    )


def test_the_simulator_slides_with_the_regions_friction(project):
    job = short_job(project, tables={"cell": {"friction_regions": [HALF]}})
    sensing = TipSensing.empty()
    for chunk, samples, _ in _slide(job, steps=25):  # round the bore from +x: μ 0.5 there
        sensing = sensing + sense_contacts(chunk, samples, 0.3, 10.0, 1.0)
    sliding = np.isfinite(sensing.friction)
    assert sliding.sum() > 50
    assert np.median(sensing.friction[sliding]) == pytest.approx(0.5, abs=0.02)
    assert (sensing.point_mm[sliding, 0] > 0).all()  # where the region is


def test_the_map_recovers_two_frictions_and_knows_where_it_has_not_been():
    rng = np.random.default_rng(0)
    x = np.c_[rng.uniform(-50, 50, (3000, 2)), np.zeros(3000)]
    x = x[x[:, 1] < 20]  # nothing slid at y > 20
    truth = np.where(x[:, 0] > 0, 0.5, 0.2)
    survey = FrictionMap(x, truth + rng.normal(scale=0.04, size=len(x)))
    q = np.c_[rng.uniform(-50, 50, (2000, 2)), np.zeros(2000)]
    mean, sd = survey.predict(q)
    seen = (np.abs(q[:, 0]) > 5) & (q[:, 1] < 15)
    error = mean[seen] - np.where(q[seen, 0] > 0, 0.5, 0.2)
    assert np.sqrt(np.mean(error**2)) < 0.02
    assert np.median(sd[seen]) < 0.03 and np.median(sd[q[:, 1] > 40]) > 0.12  # the prior's 0.15
    with pytest.raises(ValueError, match="no sliding contact"):
        FrictionMap(x[:3], np.full(3, np.nan))


def test_a_map_of_many_voxels_answered_by_tiles_is_the_one_gps_within_the_tolerance():
    """Past its exact size the map is answered tile by tile (bounded memory on a large part): its μ
    and sd within FRICTION_TILE_TOLERANCE of the one GP's on the same voxels, the prior far away."""
    rng = np.random.default_rng(3)
    xy = rng.uniform(-40, 40, (6000, 2))
    x = np.c_[xy, 20 * np.exp(-(xy**2).sum(1) / (2 * 25**2))]
    truth = 0.3 + 0.15 * np.sin(xy[:, 0] / 12) * np.cos(xy[:, 1] / 9) + 0.1 * (xy[:, 0] > 10)
    mu = truth + rng.normal(scale=0.04, size=len(x))
    tiled, one = FrictionMap(x, mu, exact_max=300), FrictionMap(x, mu)
    assert tiled.tiled and not one.tiled and len(one.points) > 1000
    qxy = rng.uniform(-45, 45, (3000, 2))
    q = np.r_[np.c_[qxy, 20 * np.exp(-(qxy**2).sum(1) / (2 * 25**2))], [[0.0, 0.0, 500.0]]]
    (m1, s1), (m0, s0) = tiled.predict(q), one.predict(q)
    assert np.abs(m1 - m0).max() <= FRICTION_TILE_TOLERANCE
    assert np.abs(s1 - s0).max() <= FRICTION_TILE_TOLERANCE
    assert m1[-1] == pytest.approx(one.median) and s1[-1] == pytest.approx(FRICTION_PRIOR_SD)


def test_strokes_break_where_the_probe_jumps_or_stops_sliding():
    p = np.c_[np.arange(10.0), np.zeros(10), np.zeros(10)]
    p[6:] += 50.0  # a jump between 5 and 6
    mu = np.full(10, 0.3)
    mu[2] = np.nan  # not sliding
    groups = strokes(p, mu)
    assert [g.tolist() for g in groups] == [[0, 1], [3, 4, 5], [6, 7, 8, 9]]


def test_a_checkpoint_keeps_the_located_contacts(tmp_path):
    rng = np.random.default_rng(1)
    sensing = TipSensing(
        rng.normal(size=(5, 3)),
        rng.normal(size=(5, 3)),
        np.array([True, True, False, True, True]),
        np.zeros(5),
        np.array([0.3, np.nan, np.nan, 0.31, 0.29]),
        np.array([0.01, np.nan, np.nan, 0.0, -0.02]),
        np.array([1.0, 1.1, 0.9, 1.02, 0.98]),
    )
    model = {"contacts": np.zeros((0, 3)), "void": np.zeros((0, 3)), "e_X": np.zeros((0, 3))}
    model |= {"e_y": np.zeros(0), "updates": np.array(2)}
    recorder = Recorder(RunDirectory(tmp_path), 0.3)
    recorder.save(
        Checkpoint(
            model, ExplorerState(np.zeros(3), np.array([0, 0, 1.0])), {}, [], 1.0, 0, 0, sensing
        )
    )
    back = recorder.load(with_rgpis=False).sensing
    for a, b in zip(back.columns(), sensing.columns(), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_run_maps_the_friction_and_writes_it(project, tmp_path):
    job = short_job(project, max_updates=12, tables={"cell": {"friction_regions": [HALF]}})
    outcome = run_job(job, out=tmp_path / "run", progress=False)
    friction = outcome.results.metrics["friction"]
    assert friction["samples"] > 200 and friction["strokes"] > 0
    assert 0.2 < friction["median"] < 0.55 and 0 < friction["covered"] <= 1
    assert friction["truth_rms_error"] < 0.1 and "truth_strokes_misclassified" in friction
    with open(tmp_path / "run" / "friction.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 100 and set(rows[0]) == {"x_mm", "y_mm", "z_mm", "friction", "friction_sd"}
    with open(tmp_path / "run" / "friction_strokes.csv") as f:
        assert len(list(csv.DictReader(f))) == friction["strokes"]
    saved = json.loads((tmp_path / "run" / "results.json").read_text())
    assert saved["stats"]["contact_sensing"]["located"] > 0
    html = (tmp_path / "run" / "report.html").read_text()
    assert "Surface friction" in html and 'alt="friction map"' in html
    layers = _entities(tmp_path / "run" / "recording.rrd")  # the map in the recording too
    assert "static=True" in layers["/friction"][1]


def test_a_lay_the_ball_can_feel_shows_in_the_strokes_waviness(project, tmp_path):
    """[cell.texture] on the demo's bore: 0.3 mm across y every 8 mm, the strokes' waviness
    (tip centres about the reconstructed surface) against the smooth part's, and the lay's own."""
    lay = {"amplitude_mm": 0.3, "wavelength_mm": 8.0, "direction": [0.0, 1.0, 0.0]}
    found = {}
    for name, cell in (("smooth", {}), ("lay", {"texture": lay})):
        job = short_job(project, max_updates=10, tables={"cell": cell} if cell else None)
        found[name] = run_job(job, out=tmp_path / name, progress=False).results.metrics["texture"]
    smooth, rough = found["smooth"], found["lay"]
    assert "truth_waviness_um_median" not in smooth and rough["truth_waviness_um_median"] > 50
    assert rough["waviness_um_median"] > smooth["waviness_um_median"] + 20
    with open(tmp_path / "lay" / "texture_strokes.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == rough["strokes"] > 5 and "truth_waviness_um" in rows[0]
