"""Which part is this (seeds 001, 002): the library, the strokes, the pose search and the
sequential Bayesian classifier, against parts whose truth is known; and a run that identifies
its part and stops exploring."""

import dataclasses
import json

import numpy as np
import open3d as o3d
import pytest
import trimesh

from metrology.config import IdentifySection, load_job
from metrology.control import Explorer
from metrology.errors import JobError
from metrology.geometry import ClosestPoints
from metrology.measure import (
    Candidate,
    Identifier,
    Strokes,
    checked_candidates,
    compare_with_nominal,
    contact_strokes,
    load_candidates,
)
from metrology.measure.identify import CandidateFit
from metrology.measure.reference import part_pose
from metrology.parts import PARTS
from metrology.run import run_job
from tests.jobs import interrupt_at, short_job, write_job

POSE = [3.0, -2.0, 0.0, 0.0, 0.0, 37.0]


def wall_strokes(part: str, pose, count: int, rng, noise=0.03, friction=0.3):
    """Strokes round a cavity's wall as the probe makes them: arcs at random heights, each point
    where a ray from the pocket's axis meets the wall of the posed part, with noise."""
    mesh = PARTS[part].mesh()
    transform = part_pose(pose)
    mesh.apply_transform(transform)
    scene = ClosestPoints(mesh).scene
    axis = transform[:3, 3]
    points, frictions = [], []
    for _ in range(count):
        a = rng.uniform(0, 2 * np.pi) + np.arange(40) * 0.01
        z = rng.uniform(-16, -4)
        d = np.c_[np.cos(a), np.sin(a), np.zeros_like(a)]
        start = np.c_[axis[0] + 5 * d[:, 0], axis[1] + 5 * d[:, 1], np.full_like(a, z)]
        rays = o3d.core.Tensor(np.c_[start, d].astype(np.float32))
        hit = scene.cast_rays(rays)["t_hit"].numpy()
        p = start + hit[:, None] * d
        p = p[np.isfinite(hit)] + rng.normal(0, noise, (int(np.isfinite(hit).sum()), 3))
        points.append(p)
        frictions.append(friction + rng.normal(0, 0.03, len(p)))
    return Strokes(points, frictions)


def candidates(*names, scales=(), frictions=None):
    """Benchmark parts as candidates, each also at the scales given; frictions: name → μ."""
    out = []
    for name in names:
        mesh = PARTS[name].mesh()
        mu = (frictions or {}).get(name)
        out.append(Candidate(name, mesh, mu))
        for s in scales:
            scaled = mesh.copy()
            scaled.apply_scale(s)
            out.append(Candidate(f"{name}x{s:g}", scaled, mu))
    return out


def test_the_right_part_is_identified_at_its_pose_among_scaled_variants():
    strokes = wall_strokes("obj3", POSE, 8, np.random.default_rng(1))
    found = Identifier(candidates("obj3", "obj4", "obj1", scales=(0.9, 1.1)), IdentifySection())
    result = found.update(strokes, updates=8)
    assert result is not None and result.identified is not None
    assert result.best.name == "obj3" and result.best.posterior > 0.99
    assert result.best.fit_rms_mm < 0.05
    x, y, _, rx, ry, rz = result.best.pose_mm_deg
    assert abs(x - 3.0) < 0.05 and abs(y + 2.0) < 0.05 and abs(rz - 37.0) < 0.2
    assert rx == 0.0 and ry == 0.0  # upright
    assert "z" in result.best.unfixed  # walls alone do not fix the height


def test_a_part_not_in_the_library_is_none_of_them():
    strokes = wall_strokes("obj3", POSE, 8, np.random.default_rng(2))
    found = Identifier(candidates("obj1", "obj4"), IdentifySection())
    result = found.update(strokes, updates=8)
    assert result is not None and result.identified is None
    assert result.none_posterior > 0.99 and result.best.fit_rms_mm > 0.3


def test_friction_tells_two_parts_of_one_shape_apart():
    strokes = wall_strokes("obj1", POSE, 10, np.random.default_rng(3), friction=0.5)
    mesh = PARTS["obj1"].mesh()
    library = [
        Candidate("smooth", mesh, 0.2),
        Candidate("rough", mesh, 0.5),
        Candidate("unknown", mesh, None),
    ]
    result = Identifier(library, IdentifySection()).update(strokes, updates=10)
    assert result is not None
    order = [c.name for c in result.candidates]
    assert order == ["rough", "unknown", "smooth"]  # unknown friction: between the two
    assert result.best.posterior > 0.9 and "mean friction" in result.features


def test_one_stroke_over_an_edge_does_not_decide_the_friction():
    strokes = wall_strokes("obj1", POSE, 3, np.random.default_rng(7), friction=0.25)
    odd = wall_strokes("obj1", POSE, 1, np.random.default_rng(8), friction=0.93)
    both = Strokes(strokes.points + odd.points, strokes.friction + odd.friction)
    mesh = PARTS["obj1"].mesh()
    library = [Candidate("smooth", mesh, 0.2), Candidate("rough", mesh, 0.5)]
    result = Identifier(library, IdentifySection()).update(both, updates=4)
    assert result is not None and result.identified is not None
    assert result.identified.name == "smooth"


def posed_surface(part: str, pose, count: int, rng, noise=0.0) -> np.ndarray:
    """Points evenly on a posed benchmark part's surface (its cavity's or boss's faces), with
    noise (mm)."""
    mesh = PARTS[part].mesh()
    mesh.apply_transform(part_pose(pose))
    points, _ = trimesh.sample.sample_surface_even(mesh, count, seed=int(rng.integers(1 << 30)))
    return np.asarray(points) + rng.normal(0, noise, (len(points), 3)) if noise else points


def test_the_identified_part_becomes_the_nominal_the_surface_is_compared_with():
    rng = np.random.default_rng(4)
    contacts = posed_surface("obj3", POSE, 600, rng, noise=0.01)
    surface = posed_surface("obj3", POSE, 3000, rng)
    result = Identifier(candidates("obj3", "obj4"), IdentifySection()).update(
        wall_strokes("obj3", POSE, 8, rng), updates=8
    )
    assert result is not None and result.identified is not None
    [pocket] = candidates("obj3")
    comparison = compare_with_nominal(pocket, result.identified, contacts, surface)
    x, y, z, rx, ry, rz = comparison.fit.frame.pose_mm_deg()
    assert abs(x - 3.0) < 0.01 and abs(y + 2.0) < 0.01 and abs(rz - 37.0) < 0.05
    assert abs(z) < 0.01 and rx == ry == 0.0  # the floor fixes z; upright holds the tilt
    assert {"rx", "ry"} <= set(comparison.fit.locked)
    assert len(comparison.deviations) == len(surface)
    assert np.sqrt(np.mean(comparison.deviations**2)) < 0.01


def test_a_bore_compared_with_its_nominal_holds_the_turn_its_facets_barely_fix():
    rng = np.random.default_rng(5)
    surface = posed_surface("obj1", POSE, 2000, rng, noise=0.03)
    [bore] = candidates("obj1")
    start = CandidateFit("obj1", 1.0, 0.0, 0.05, np.linalg.inv(part_pose(POSE)), None, ())
    start = dataclasses.replace(start, to_nominal=_moved(start.to_nominal, 0.2, -0.1))
    comparison = compare_with_nominal(bore, start, surface, surface)
    assert "rz" in comparison.fit.locked  # held after the free fit did not settle
    assert np.sqrt(np.mean(comparison.deviations**2)) < 0.04


def _moved(to_nominal: np.ndarray, dx: float, dy: float) -> np.ndarray:
    out = to_nominal.copy()
    out[:2, 3] += [dx, dy]
    return out


def test_strokes_split_where_the_contacts_jump_and_leave_out_what_was_not_located():
    line = np.c_[np.arange(20) * 0.5, np.zeros(20), np.zeros(20)]
    points = np.r_[line, line + [0.0, 10.0, 0.0], line[:3] + [0.0, 20.0, 0.0]]
    located = np.ones(len(points), dtype=bool)
    located[5] = False
    friction = np.full(len(points), np.nan)
    friction[20:30] = 0.4
    strokes = contact_strokes(points, located, friction)
    assert len(strokes) == 2  # the three-contact run is too short to be a stroke
    assert len(strokes.points[0]) == 19 and len(strokes.points[1]) == 20
    assert len(strokes.friction[0]) == 0 and np.allclose(strokes.friction[1], 0.4)
    long = np.c_[np.arange(61) * 0.5, np.zeros(61), np.zeros(61)]  # 30 mm without a lift
    assert [len(p) for p in contact_strokes(long, np.ones(61, bool), np.zeros(61)).points] == [
        20,
        20,
        20,
    ]  # cut every 10 mm (the last contact alone is too short to be one)


def test_a_library_of_files_and_an_index(tmp_path):
    library = tmp_path / "library"
    library.mkdir()
    PARTS["obj1"].mesh().export(library / "bore.stl")
    (library / "library.toml").write_text(
        '[[parts]]\nname = "pocket rough"\ngenerator = "obj3"\nfriction = 0.5\n\n'
        '[[parts]]\nname = "pocket big"\ngenerator = "obj3"\nscale = 1.1\nfriction = 0.2\n'
    )
    found = load_candidates(IdentifySection(library=str(library), benchmark_parts=False))
    assert [c.name for c in found] == ["bore", "pocket rough", "pocket big"]
    assert found[1].friction == 0.5 and found[2].source == "generator obj3 × 1.1"
    assert found[2].mesh.bounds[0][0] == pytest.approx(1.1 * found[1].mesh.bounds[0][0])
    with_parts = load_candidates(IdentifySection(library=str(library)))
    assert [c.name for c in with_parts[:8]] == [f"OBJ.{i}" for i in range(1, 9)]


@pytest.mark.parametrize(
    ("index", "message"),
    [
        ('[[parts]]\nname = "x"\ngenerator = "obj99"\n', "generator: unknown part 'obj99'"),
        ('[[parts]]\nname = "x"\nmesh = "gone.stl"\n', "mesh: file not found"),
        ('[[parts]]\nname = "OBJ.1"\ngenerator = "obj2"\n', "a second candidate named 'OBJ.1'"),
        ('[[parts]]\nname = "x"\n', "give exactly one of 'mesh'"),
    ],
)
def test_a_bad_library_is_refused_naming_the_file_and_the_part(project, index, message):
    library = project / "jobs" / "library"
    library.mkdir()
    (library / "library.toml").write_text(index)
    job = load_job(write_job(project, identify={"library": "library"}))
    with pytest.raises(JobError) as err:
        checked_candidates(job)
    assert message in str(err.value) and "library.toml" in str(err.value)
    assert str(job.source) in str(err.value)


def test_a_missing_library_directory_is_refused_by_key(project):
    with pytest.raises(JobError, match=r"identify\.library: directory not found"):
        load_job(write_job(project, identify={"library": "nowhere"}))


def test_one_candidate_is_not_enough(project):
    library = project / "jobs" / "library"
    library.mkdir()
    PARTS["obj1"].mesh().export(library / "bore.stl")
    job = load_job(write_job(project, identify={"library": "library", "benchmark_parts": False}))
    with pytest.raises(JobError, match="1 candidate part"):
        checked_candidates(job)


def test_a_run_identifies_its_part_and_stops_exploring(project):
    library = project / "jobs" / "library"
    library.mkdir()
    (library / "library.toml").write_text(
        '[[parts]]\nname = "bore"\ngenerator = "obj1"\n\n'
        '[[parts]]\nname = "bore 1.1"\ngenerator = "obj1"\nscale = 1.1\n\n'
        '[[parts]]\nname = "pocket"\ngenerator = "obj3"\n'
    )
    identify = {
        "library": "library",
        "benchmark_parts": False,
        "every_updates": 3,
        "stop_at_posterior": 0.99,
        "min_strokes": 3,
    }
    job = short_job(
        project,
        "obj1-cylindrical-hole.toml",
        max_updates=12,
        tables={"identify": identify, "part": {"pose_mm_deg": [2.0, 1.0, 0.0, 0.0, 0.0, 0.0]}},
    )
    outcome = run_job(job, out=project / "runs", progress=False)
    results = json.loads(outcome.run_dir.file("results.json").read_text())
    found = results["identification"]
    assert found["identified"] == "bore" and found["posterior"] >= 0.99
    assert found["stopped_exploring"] == results["stats"]["updates"] < 12
    assert found["history"][-1]["updates"] == found["stopped_exploring"]
    last, before = found["history"][-1], found["history"][-2]  # two in a row agree
    assert last["best"] == before["best"] == "bore" and before["posterior"] >= 0.99
    assert found["confident_at"]["updates"] <= found["stopped_exploring"]
    x, y = found["pose_mm_deg"][:2]
    assert abs(x - 2.0) < 0.2 and abs(y - 1.0) < 0.2
    assert {c["name"] for c in found["candidates"]} == {"bore", "bore 1.1", "pocket"}
    compared = found["nominal_comparison"]  # the identified part as the run's nominal
    assert compared["candidate"] == "bore" and outcome.run_dir.file(compared["file"]).is_file()
    assert abs(compared["origin_mm"][0] - 2.0) < 0.5 and abs(compared["origin_mm"][1] - 1.0) < 0.5
    assert {"rx", "ry"} <= set(compared["locked"])
    assert compared["deviation_mm"]["points"] > 0 and compared["residuals_mm"]["best fit"] < 0.3
    report = outcome.run_dir.file("report.html").read_text()
    assert "Part identification" in report and "<b>bore</b>" in report
    assert "Comparison with the identified part's nominal (bore)" in report


def test_a_resumed_run_keeps_the_posteriors_history(project, tmp_path, monkeypatch):
    identify = {"every_updates": 2, "benchmark_parts": True}
    job = short_job(
        project, "obj1-cylindrical-hole.toml", max_updates=6, tables={"identify": identify}
    )
    real = interrupt_at(monkeypatch, Explorer, "iteration", 5)
    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        run_job(job, out=run, progress=False)
    monkeypatch.setattr(Explorer, "iteration", real)
    outcome = run_job(job, resume=run, progress=False)
    history = json.loads(outcome.run_dir.file("results.json").read_text())["identification"][
        "history"
    ]
    assert [h["updates"] for h in history] == [2, 4, 6]


def test_an_identification_that_fails_does_not_lose_the_run(project, monkeypatch):
    def broken(self, strokes, updates):
        raise FloatingPointError("a degenerate pose")

    monkeypatch.setattr(Identifier, "update", broken)
    job = short_job(project, max_updates=4, tables={"identify": {"every_updates": 2}})
    outcome = run_job(job, out=project / "runs", progress=False)
    assert outcome.results.status == "complete" and outcome.results.features
    assert any("identification (FloatingPointError" in m for m in outcome.results.missing)
    assert "failed" in outcome.results.identification["message"]
