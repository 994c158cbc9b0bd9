"""config: the job schema, loading and the one-line messages users read."""

import tomllib
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from metrology.config import Job, job_to_toml, load_job
from metrology.errors import JobError

ROOT = Path(__file__).resolve().parents[1]
JOBS = sorted((ROOT / "jobs").glob("*.toml"))


@pytest.mark.parametrize("path", JOBS, ids=lambda p: p.name)
def test_example_jobs_load(path):
    job = load_job(path)
    assert job.probe_spec.tip_radius_mm == 10.0
    assert Path(job.probe.file).is_absolute() and Path(job.probe.file).is_file()


def test_resolved_job_round_trips(project):
    job = load_job(project / "jobs" / "demo.toml")
    text = job_to_toml(job)
    again = Job.model_validate(tomllib.loads(text))
    assert again.model_dump() == job.model_dump()
    assert "control_period_s = 0.001" in text  # defaults are filled in


def test_budget_defaults_follow_the_part_type(project):
    assert load_job(project / "jobs" / "obj1-cylindrical-hole.toml").update_budget == 120
    assert load_job(project / "jobs" / "obj6-hemispherical-bump.toml").update_budget == 400


def _broken(project, old, new):
    path = project / "jobs" / "demo.toml"
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(JobError) as info:
        load_job(path)
    return [line.removeprefix(f"{path}: ") for line in info.value.problems]


@pytest.mark.parametrize(
    "old, new, message",
    [
        (
            "tol_plus_mm = 0.2",
            "tol_plus_mm = -0.01",
            "features[0].tol_plus_mm: must be > 0 (got -0.01)",
        ),
        (
            'type = "cavity"',
            'type = "cavty"',
            "part.type: must be one of 'cavity' or 'exterior' (got 'cavty')",
        ),
        (
            "friction = 0.3",
            "friction = 0.3\ncolour = 3",
            "cell.colour: unknown key (expected one of: backend, realtime, ft, xarm, netft, "
            "friction, friction_regions, texture, force_noise_n, torque_noise_nmm, force_bias_n, "
            "torque_bias_nmm, gravity, repeatability_mm, tcp_offset_mm, arm, faults)",
        ),
        (
            "force_limit_n = 10.0",
            "force_limt_n = 10.0",
            "motion.force_limt_n: unknown key (did you mean 'force_limit_n'?)",
        ),
        ("friction = 0.3", 'friction = "high"', "cell.friction: expected a number (got 'high')"),
        ("friction = 0.3", "friction = true", "cell.friction: expected a number (got true)"),
        ("seed = 7", "seed = 1.5", "seed: expected an integer (got 1.5)"),
        (
            "start_mm = [0.0, 0.0, -10.0]",
            "start_mm = [0.0, 0.0]",
            "part.start_mm[2]: missing value (expected 3 numbers)",
        ),
        (
            "start_mm = [0.0, 0.0, -10.0]",
            "start_mm = [0.0, 0.0, 10.0]",
            "part.start_mm: lies outside the workspace on z (10.0 not in [-18.0, -2.0])",
        ),
        (
            'generator = "obj1"',
            'generator = "obj9"',
            "part.generator: unknown part 'obj9' (expected one of bored_block, chamfered_boss, "
            "countersink, elliptical_pocket, filleted_boss, obj1, obj2, obj3, obj4, obj5, obj6, "
            "obj7, obj8, refsphere, rounded_pocket, sphere_cap, stepped_bore)",
        ),
        (
            'device = "auto"' if False else 'kernel = "se"',
            'kernel = "rbf"',
            "gpis.kernel: must be one of 'se', 'matern52' or 'thin_plate' (got 'rbf')",
        ),
        (
            'name = "demo"',
            'name = "my demo"',
            "name: must use only letters, digits, '_', '.', '-' (got 'my demo')",
        ),
        ("nominal_mm = 60.0\n", "", "features[0].nominal_mm: required for type 'diameter'"),
        (  # a job file from before the ⌀ zone (issue 23, item 2)
            'type = "roundness"\ntol_plus_mm = 0.1',
            'type = "position"\nnominal_position_mm = [0.0, 0.0, -15.0]\ntol_plus_mm = 0.05',
            "features[1].tol_plus_mm: a position's tolerance is the diameter of its zone (ISO "
            "1101: ⌀t) — write tol_diameter_mm; tol_plus_mm = 0.05 was a radius here before, the "
            "zone tol_diameter_mm = 0.1",
        ),
        (
            "z_min_mm = -16.0, z_max_mm = -14.0 }",
            "z_min_mm = -16.0, z_max_mm = -14.0 }\nsection_z_mm = -13.0",
            "features[1].section_z_mm: must lie in the region's z band [-16.0, -14.0] (got -13.0)",
        ),
        (
            'method = "lsq"\nnominal_mm',
            'method = "lsq"\nsection_z_mm = -10.0\nnominal_mm',
            "features[0].section_z_mm: applies to circle, ellipse and slot features and "
            "profile_line only (this one fits a cylinder)",
        ),
    ],
)
def test_each_mistake_gives_one_exact_line(project, old, new, message):
    assert _broken(project, old, new) == [message]


def test_missing_probe_file_names_key_and_resolved_path(project):
    lines = _broken(project, "../probes/ruby-r10.toml", "../probes/nope.toml")
    assert lines == [f"probe.file: file not found: {(project / 'probes' / 'nope.toml').resolve()}"]


def test_missing_mesh_file(project):
    lines = _broken(project, 'generator = "obj1"', 'mesh = "parts/bore.stl"')
    assert lines == [
        f"part.mesh: file not found: {(project / 'jobs' / 'parts' / 'bore.stl').resolve()}"
    ]


def test_problems_in_the_probe_file_name_the_probe_file(project):
    probe = project / "probes" / "ruby-r10.toml"
    probe.write_text(probe.read_text().replace("tip_radius_mm = 10.0", "tip_radius_mm = 0.0"))
    with pytest.raises(JobError) as info:
        load_job(project / "jobs" / "demo.toml")
    assert info.value.problems == [f"{probe.resolve()}: tip_radius_mm: must be >= 0.1 (got 0.0)"]


def test_every_problem_is_reported_at_once(project):
    path = project / "jobs" / "demo.toml"
    text = (
        path.read_text()
        .replace("seed = 7", "seed = -1")
        .replace("friction = 0.3", "friction = -1.0")
    )
    path.write_text(text.replace("../probes/ruby-r10.toml", "missing.toml"))
    with pytest.raises(JobError) as info:
        load_job(path)
    assert len(info.value.problems) == 3


@pytest.mark.parametrize(
    "content, message",
    [
        (
            b'name = "x"\n[part\n',
            "invalid TOML: Expected ']' at the end of a table declaration (at line 2, column 6)",
        ),
        (b"\xff\xfe", "not UTF-8 text (byte 0xff at offset 0)"),
    ],
)
def test_unreadable_files(tmp_path, content, message):
    path = tmp_path / "x.toml"
    path.write_bytes(content)
    with pytest.raises(JobError) as info:
        load_job(path)
    assert info.value.problems == [f"{path}: {message}"]


def test_missing_job_file(tmp_path):
    with pytest.raises(JobError, match="file not found"):
        load_job(tmp_path / "none.toml")


# --- fuzz: the loader accepts or raises JobError, nothing else, ever -------------------

DEMO = tomllib.loads((ROOT / "jobs" / "demo.toml").read_text())
JUNK = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.booleans(),
    st.lists(st.integers(), max_size=4),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=3),
    st.just(10**300),
    st.just(-1e308),
)


def _paths(obj, prefix=()):
    if isinstance(obj, dict):
        for key, value in obj.items():
            yield prefix + (key,)
            yield from _paths(value, prefix + (key,))
    elif isinstance(obj, list):
        for i, value in enumerate(obj):
            yield prefix + (i,)
            yield from _paths(value, prefix + (i,))


PATHS = list(_paths(DEMO))


@st.composite
def mutated_jobs(draw):
    import copy

    data = copy.deepcopy(DEMO)
    for _ in range(draw(st.integers(1, 4))):
        path = draw(st.sampled_from(PATHS))
        parent = data
        try:
            for key in path[:-1]:
                parent = parent[key]
            last = path[-1]
            parent[last]
        except (KeyError, IndexError, TypeError):
            continue
        if not isinstance(parent, (dict, list)):
            continue
        action = draw(st.sampled_from(["drop", "rename", "junk"]))
        if action == "drop":
            if isinstance(parent, dict):
                del parent[last]
            else:
                parent.pop(last)
        elif action == "rename" and isinstance(parent, dict):
            parent[draw(st.text(min_size=1, max_size=12))] = parent.pop(last)
        else:
            parent[last] = draw(JUNK)
    return data


FUZZ = settings(
    max_examples=600, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@FUZZ
@given(data=mutated_jobs())
def test_fuzz_mutated_tables(project, data):
    path = project / "jobs" / "fuzz.toml"
    try:
        path.write_text(tomli_w.dumps(data))
    except (TypeError, ValueError, OverflowError):
        return  # not representable as TOML, so not a job file anyone can write
    try:
        load_job(path)
    except JobError as exc:
        assert exc.problems and all(line.startswith(f"{path}: ") for line in exc.problems)


DEMO_BYTES = (ROOT / "jobs" / "demo.toml").read_bytes()


@settings(
    max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(at=st.integers(0, len(DEMO_BYTES)), cut=st.integers(0, 40), junk=st.binary(max_size=30))
def test_fuzz_junk_bytes(project, at, cut, junk):
    path = project / "jobs" / "fuzz.toml"
    path.write_bytes(DEMO_BYTES[:at] + junk + DEMO_BYTES[at + cut :])
    try:
        load_job(path)
    except JobError as exc:
        assert exc.problems


def test_a_cavity_section_outside_the_probed_heights_is_refused(project):
    assert _broken(project, "section_z_mm = -15.0", "section_z_mm = -25.0") == [
        "part.section_z_mm: -25.0 lies outside the workspace's z range [-18.0, -2.0]: no wall is "
        "probed there"
    ]


def test_a_symlink_loop_is_a_problem_of_its_key_not_a_crash(project):
    """Issue 25, item 13: Path.resolve raised RuntimeError on a symlink loop (exit 3)."""
    (project / "jobs" / "a.stl").symlink_to("b.stl")
    (project / "jobs" / "b.stl").symlink_to("a.stl")
    problems = _broken(project, 'generator = "obj1"', 'mesh = "a.stl"')
    assert any(p.startswith("part.mesh: unusable path 'a.stl' (Symlink loop") for p in problems)


def test_a_key_nested_thousands_deep_is_reported_in_one_line(project):
    """Issue 25, item 13: a 5,000-deep dotted key overflowed the stack formatting its value."""
    deep = ".".join(["x"] * 5000) + " = 1\n"
    problems = _broken(project, "[part]", f"{deep}\n[part]")
    assert len(problems) == 1 and problems[0].startswith("x: unknown key (expected one of: name,")


def test_a_region_box_must_have_volume_and_a_temperature_be_physical(project):
    """Issue 25, item 16: `validate` said ok to box_min_mm > box_max_mm and to -273.16 °C."""
    problems = _broken(
        project,
        "region = { z_min_mm = -18.0, z_max_mm = -2.0 }",
        "region = { box_min_mm = [10.0, -5.0, -18.0], box_max_mm = [-10.0, 5.0, -2.0] }",
    )
    assert problems == [
        "features[0].region.box_max_mm: must be above box_min_mm on x (-10.0 <= 10.0)"
    ]
    problems = _broken(
        project, 'part_serial = "DEMO-0001"', 'part_serial = "DEMO-0001"\ntemperature_c = -273.16'
    )
    assert "temperature_c: must be >= -50 (got -273.16)" in problems  # (the box is still wrong)


def _validate(project, capsys, **tables):
    """`metrology validate` on demo.toml with tables overridden: (exit code, stderr)."""
    from metrology.cli import main
    from tests.jobs import write_job

    path = write_job(project, **tables)
    code = main(["validate", str(path)])
    return code, capsys.readouterr().err.replace(f"{path}: ", "")


@pytest.mark.parametrize(
    "tables, message",
    [  # issue 25, item 11: each of these validated, then crashed, hung or ran for ever
        ({"motion": {"control_period_s": 1e-9}}, "motion.control_period_s: must be >= 0.0001"),
        ({"motion": {"planning_rate_hz": 1e-9}}, "motion.planning_rate_hz: must be >= 0.1"),
        ({"gpis": {"length_scale_mm": 1e-300}}, "gpis.length_scale_mm: must be >= 0.5"),
        ({"gpis": {"grid_resolution_mm": 1e-6}}, "gpis.grid_resolution_mm: must be >= 0.1"),
        (
            {"part": {"workspace_min_mm": [-1e6, -1e6, -18.0]}},
            "part.workspace_min_mm[0]: must be >= -2000",
        ),
        (
            {"part": {"params": {"diameter_mm": 0.0}}},
            "part.params.diameter_mm: must be in [1, 500]",
        ),
        ({"part": {"params": {"depth_mm": 0.0}}}, "part.params.depth_mm: must be in [1, 500] mm"),
        ({"exploration": {"steps_per_update": 10**12}}, "steps_per_update: must be <= 1000"),
        (
            {"exploration": {"steps_per_update": 1000, "max_updates": 5000}},
            "exploration.steps_per_update: the job asks for 500,000 s of arm time",
        ),
        (
            {
                "part": {"workspace_min_mm": [-600.0, -600.0, -300.0]},
                "gpis": {"grid_resolution_mm": 0.5},
            },
            "gpis.grid_resolution_mm: the extraction grid over the workspace would have",
        ),
        ({"cell": {"force_bias_n": [1e308, 0.0, 0.0]}}, "cell.force_bias_n[0]: must be <= 100"),
        ({"temperature_c": -273.16}, "temperature_c: must be >= -50"),
        ({"motion": {"approach_speed_mm_s": 80.0}}, "must not exceed max_velocity_mm_s"),
        ({"exploration": {"contact_threshold_n": 2.0}}, "must be below f_target_n"),
        ({"exploration": {"f_target_n": 12.0}}, "exploration.f_target_n: must be below motion"),
        ({"part": {"start_mm": [25.0, 0.0, -10.0]}}, "part.start_mm: the probe tip (radius 10 mm)"),
        (
            {"part": {"start_mm": [0.0, 0.0, -10.0], "workspace_min_mm": [-35.0, -35.0, -60.0]}},
            "",
        ),
    ],
)
def test_validate_refuses_what_cannot_run_naming_the_key(project, capsys, tables, message):
    code, err = _validate(project, capsys, **tables)
    if not message:
        assert code == 0, err
        return
    assert code == 1 and message in err and "Traceback" not in err, err


def test_features_are_bounded(project, capsys):
    import tomllib

    feature = tomllib.loads((project / "jobs" / "demo.toml").read_text())["features"][0]
    code, err = _validate(project, capsys, features=[feature] * 201)
    assert code == 1 and "features: expected at most 200 values" in err


def test_the_start_position_inside_the_material_and_a_huge_tip_are_refused(project, capsys):
    """Issue 25, item 15: "start position … is in contact with the part" was exit 3 at run time
    (start inside the material, tip radius 40); now validate says so."""
    code, err = _validate(project, capsys, part={"start_mm": [0.0, 0.0, -17.0], "params": {}})
    assert code == 0, err
    code, err = _validate(project, capsys, part={"start_mm": [34.0, 34.0, -10.0]})
    assert code == 1 and "would start inside the material" in err
    probe = project / "probes" / "ruby-r10.toml"
    probe.write_text(probe.read_text().replace("tip_radius_mm = 10.0", "tip_radius_mm = 40.0"))
    code, err = _validate(project, capsys)
    assert code == 1 and "tip_radius_mm: must be <= 25 (got 40.0)" in err


@pytest.mark.parametrize(
    "kind, message",
    [  # issue 25, items 11 and 16: mesh files the run met as crashes or wrong messages
        ("empty", "holds no triangles"),
        ("garbage", "holds no triangles"),
        ("nan", "1 of its 1442 vertices are not finite numbers"),
        ("inverted", "its faces are wound inward"),
        ("metres", "is the mesh in metres?"),
        ("open", "not watertight"),
        ("binary_ply", ""),
    ],
)
def test_part_mesh_content_is_checked_at_validation(project, capsys, kind, message):
    from bench.soak import write_damaged_mesh
    from metrology.cli import main
    from tests.jobs import write_job

    suffix = "ply" if kind == "binary_ply" else "obj" if kind == "nan" else "stl"
    path = write_damaged_mesh(kind, project / f"part-{kind}.{suffix}")
    job = write_job(project)
    job.write_text(job.read_text().replace('generator = "obj1"', f'mesh = "../{path.name}"'))
    code = main(["validate", str(job)])
    err = capsys.readouterr().err
    if not message:
        assert code == 0, err
        return
    assert code == 1 and f"part.mesh: {path}: " in err and message in err, err


def test_an_invalid_artefact_file_is_reported_by_validate(project):
    """Issue 25, item 16: `validate` said ok to a job whose artefact file was invalid."""
    artefact = next((project / "calibration").glob("*.toml"))
    artefact.write_text(artefact.read_text().replace("certified_diameter_mm", "diameter"))
    with pytest.raises(JobError) as info:
        load_job(project / "jobs" / "calibrate-probe.toml")
    assert (
        f"{artefact.resolve()}: certified_diameter_mm: required key missing" in info.value.problems
    )


def test_a_region_beyond_the_tip_s_reach_is_a_warning(project, capsys):
    """Issue 24, item 5 (the workspace half): a feature region wholly beyond what the tip can
    touch from the workspace box can only be not_measured; validate says so before the run."""
    import tomllib

    original = tomllib.loads((project / "jobs" / "demo.toml").read_text())["features"]
    features = tomllib.loads((project / "jobs" / "demo.toml").read_text())["features"]
    features[1]["region"] = {"z_min_mm": -45.0, "z_max_mm": -40.0}  # reach: z in [-28, 8]
    code, err = _validate(project, capsys, features=features)
    assert code == 0
    assert "warning: features[1].region: the z band [-45.0, -40.0] mm lies outside" in err
    assert "(z [-28, 8] mm): 'bore roundness' will be not_measured" in err
    features[1]["region"] = {"box_min_mm": [50.0, -5.0, -20.0], "box_max_mm": [60.0, 5.0, -10.0]}
    code, err = _validate(project, capsys, features=features)
    assert code == 0 and "the selection box lies outside what the tip can touch" in err
    assert "(on x)" in err
    code, err = _validate(project, capsys, features=original)
    assert code == 0 and "lies outside" not in err


def test_a_region_on_surface_the_tip_cannot_touch_is_a_warning(project, capsys):
    """Issue 24, item 5 (against the mesh): the bore's floor (z = -30) and the wall's last 2 mm
    lie below what the tip reaches from a box ending at z = -18, though the band [-31, -27]
    overlaps the box's reach (-28): only the reference mesh shows it."""
    import tomllib

    original = tomllib.loads((project / "jobs" / "demo.toml").read_text())["features"]
    features = [dict(f) for f in original]
    features[1]["region"] = {"z_min_mm": -31.0, "z_max_mm": -27.0}
    code, err = _validate(project, capsys, features=features)
    assert code == 0, err
    assert "warning: features[1].region: holds none of the surface the tip can touch" in err
    assert "'bore roundness' will be not_measured" in err and "lies outside" not in err


def test_a_form_tolerance_below_the_cell_s_noise_is_a_warning(tmp_path):
    """Issue 24, item 5: the demo's 0.1 mm roundness on a cell whose probing noise is 0.054 mm (a
    perfect bore's roundness reads 0.3 mm of noise) can at best be indeterminate: said before."""
    job = load_job(ROOT / "jobs" / "demo.toml")
    (line,) = [w for w in job.warnings() if "resolves" in w]
    assert line.startswith("features[1].tol_plus_mm: 0.1 mm of roundness is below what this cell")
    assert "σ 0.054 mm" in line and "about 0.13 mm or more (filtered at 50 UPR)" in line
    quiet = job.model_copy(
        update={
            "cell": job.cell.model_copy(update={"repeatability_mm": 0.01, "force_noise_n": 0.005})
        }
    )
    assert not [w for w in quiet.warnings() if "resolves" in w]
