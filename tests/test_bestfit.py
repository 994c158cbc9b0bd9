"""Best fit to a nominal mesh and profile tolerances against known answers (issue 19): points of
a known part at a known pose; noise-free the pose and the profiles come back within 1 µm."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from metrology.config import FeatureSection
from metrology.errors import NotMeasurable
from metrology.geometry import ClosestPoints
from metrology.measure import Registration, feature_result
from metrology.measure.reference import part_pose
from metrology.parts import PARTS
from tests.jobs import assert_validate_says


@pytest.fixture(scope="module")
def nominal():
    return PARTS["bored_block"].mesh()


def _sample(mesh, n, rng, where=None):
    """n points on the nominal's touchable faces (the top, two sides, the bore), its normals
    toward the material."""
    points, faces = trimesh.sample.sample_surface(mesh, 8 * n, seed=int(rng.integers(1 << 30)))
    normals = -mesh.face_normals[faces]
    keep = (points[:, 2] > -40) & (
        (points[:, 0] < -69.9)
        | (points[:, 1] < -54.9)
        | (points[:, 2] > -0.01)
        | (np.hypot(points[:, 0], points[:, 1]) < 30.01)
    )
    if where is not None:
        keep &= where(points)
    return points[keep][:n], normals[keep][:n]


def _posed(points, normals, pose):
    t = part_pose(pose)
    return points @ t[:3, :3].T + t[:3, 3], normals @ t[:3, :3].T


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_best_fit_recovers_the_pose_within_a_micrometre(nominal, seed):
    rng = np.random.default_rng(seed)
    pose = [*rng.uniform(-2, 2, 3), *rng.uniform(-1, 1, 3)]
    points, _ = _posed(*_sample(nominal, 3000, rng), pose)
    fit = Registration(nominal).fit(points)
    frame = fit.frame
    expected = part_pose(pose)
    assert np.allclose(frame.origin, expected[:3, 3], atol=1e-3)
    assert np.allclose(frame.axes, expected[:3, :3].T, atol=1e-6)
    assert fit.rms_mm < 1e-4 and fit.kept == fit.points


def test_a_locked_rotation_is_held_and_a_noisy_fit_says_its_uncertainty(nominal):
    rng = np.random.default_rng(4)
    pose = [0.5, -0.3, 0.2, 0.2, -0.1, 0.4]
    points, normals = _posed(*_sample(nominal, 3000, rng), pose)
    noisy = points + rng.normal(0, 0.02, len(points))[:, None] * normals
    fit = Registration(nominal).fit(noisy, locked=("rz",), rng=rng)
    assert fit.u_pose[5] == 0.0 and all(u > 0 for u in fit.u_pose[:5])
    found = Rotation.from_matrix(fit.to_nominal[:3, :3]).as_rotvec()
    # rz held at the start (0 about the nominal's z): the fit absorbs the rest
    assert abs(found[2]) < 1e-5  # (steps about x and y compose to a trace of z: 0.03″)
    free = Registration(nominal).fit(noisy, rng=np.random.default_rng(5))
    err = free.frame.pose_mm_deg()
    for i in range(3):  # the pose within 4 of its standard uncertainties
        assert abs(err[i] - pose[i]) < 4 * free.u_pose[i] + 1e-4, (i, err[i], pose[i])
    assert 0.015 < free.rms_mm < 0.025  # the noise's σ


def test_a_best_fit_far_off_says_why(nominal):
    rng = np.random.default_rng(6)
    sample = _sample(nominal, 500, rng)
    points, _ = _posed(*sample, [200.0, 0, 0, 0, 0, 0])
    with pytest.raises(NotMeasurable, match="lie within 5.00 mm of the nominal"):
        Registration(nominal).fit(points)
    points, _ = _posed(*sample, [40.0, 0, 0, 0, 0, 0])  # some of it lands on the nominal
    with pytest.raises(NotMeasurable, match="it did not find the part"):
        Registration(nominal).fit(points)


def test_a_profile_of_a_surface_reads_the_deviation_built_in(nominal):
    """The bore's wall carries a bump of 0.04 mm (a lobe): the profile, 2 × the largest deviation
    from the nominal placed by the fit, reads 0.08 mm; a perfect wall reads 0."""
    rng = np.random.default_rng(7)
    pose = [1.0, -0.5, 0.0, 0.3, 0.2, 1.0]
    points, normals = _sample(nominal, 4000, rng)
    bore = np.hypot(points[:, 0], points[:, 1]) < 30.01
    fit_points, _ = _posed(points, normals, pose)
    frame = Registration(nominal).fit(fit_points).frame  # the perfect part places the nominal
    lobe = bore & (points[:, 0] > 25)
    bumped = points.copy()
    bumped[lobe] += (
        0.04 * normals[lobe] * np.cos(np.arctan2(points[lobe, 1], points[lobe, 0]) * 3)[:, None]
    )
    truth = 2 * float(np.abs(ClosestPoints(nominal).signed_distances(bumped[bore])).max())
    cell_points, cell_normals = _posed(bumped, normals, pose)
    t = part_pose(pose)
    region = {"box_min_mm": (-31.0, -31.0, -29.0), "box_max_mm": (31.0, 31.0, -1.0)}
    box_lo, box_hi = np.array(region["box_min_mm"]), np.array(region["box_max_mm"])
    inside = np.all((points >= box_lo) & (points <= box_hi), axis=1) & bore
    # the region in the cell: the posed box's bounding box, about the bore only
    q = cell_points[inside]
    region = {"box_min_mm": tuple(q.min(axis=0) - 0.01), "box_max_mm": tuple(q.max(axis=0) + 0.01)}
    feature = FeatureSection(
        name="bore profile", type="profile_surface", alignment="BF", tol_plus_mm=0.1, region=region
    )
    r = feature_result(
        feature,
        cell_points,
        cell_normals,
        0.0,
        rng,
        frame=frame,
        nominal=ClosestPoints(nominal),
    )
    expected = 2 * float(
        np.abs(
            ClosestPoints(nominal).signed_distances(
                (
                    cell_points[
                        np.all(
                            (cell_points >= q.min(axis=0) - 0.01)
                            & (cell_points <= q.max(axis=0) + 0.01),
                            axis=1,
                        )
                    ]
                    - t[:3, 3]
                )
                @ t[:3, :3]
            )
        ).max()
    )
    assert r.verdict != "not_measured", r.note
    assert r.measured == pytest.approx(expected, abs=1e-3)
    assert truth == pytest.approx(0.08, abs=0.005)
    assert r.element["min_deviation_mm"] < -0.035 and r.element["frame"] == "BF"  # into the part


def test_a_profile_without_a_best_fit_is_refused_naming_the_key(project, capsys):
    feature = {"name": "p", "type": "profile_surface", "tol_plus_mm": 0.1}
    assert_validate_says(
        project,
        capsys,
        "features[0].alignment: a profile_surface is judged against the nominal model",
        features=[feature],
    )


def test_a_profile_of_a_line_is_judged_in_its_section_s_plane():
    """On a 45° countersink flank, points 0.02 mm off the nominal along its normal lie
    0.02 × √2 from the nominal's outline in a horizontal section: the line's profile reads
    2 × 0.0283, the surface's 2 × 0.02."""
    from metrology.measure.datums import CELL

    nominal = PARTS["countersink"].mesh()
    rng = np.random.default_rng(8)
    t, z = rng.uniform(0, 2 * np.pi, 1500), rng.uniform(-13.0, -11.0, 1500)
    top, bottom, depth = 45.0, 20.0, 25.0
    r = top + (bottom - top) * (-z / depth)  # the flank's radius at z
    slope = np.arctan((top - bottom) / depth)
    # into the material: out from the axis and down (the flank widens upward)
    outward = np.c_[
        np.cos(slope) * np.cos(t), np.cos(slope) * np.sin(t), np.full(1500, -np.sin(slope))
    ]
    points = np.c_[r * np.cos(t), r * np.sin(t), z] + 0.02 * outward  # into the material
    normals = outward  # toward the material
    region = {"z_min_mm": -13.5, "z_max_mm": -10.5}
    surface = ClosestPoints(nominal)
    common = dict(alignment="BF", tol_plus_mm=0.1, region=region)
    line = FeatureSection(name="line", type="profile_line", section_z_mm=-12.0, **common)
    face = FeatureSection(name="surface", type="profile_surface", **common)
    r_line = feature_result(line, points, normals, 0.0, rng, frame=CELL, nominal=surface)
    r_face = feature_result(face, points, normals, 0.0, rng, frame=CELL, nominal=surface)
    # (the nominal is a 360-gon: its chords lie up to 1.3 µm inside the true cone)
    assert r_face.measured == pytest.approx(0.04, abs=0.004), r_face.note
    assert r_line.measured == pytest.approx(0.04 / np.cos(slope), abs=0.005), r_line.note
    assert r_line.measured > 1.3 * r_face.measured


def test_a_best_fit_far_off_starts_from_a_datum_frame(nominal):
    """A part set down 30 mm and 25° from its nominal placement: from where the nominal stands the
    fit finds nothing; from its A|B|C frame (the corner where the nominal has it) it finds the
    pose to a micrometre."""
    from metrology.measure import measure_frame, start_from

    rng = np.random.default_rng(9)
    points, normals = _sample(nominal, 4000, rng)
    pose = [30.0, -12.0, 1.0, 0.5, -0.4, 25.0]
    cell, cell_n = _posed(points, normals, pose)
    faces = {
        "A": points[:, 2] > -0.01,
        "B": points[:, 0] < -69.9,
        "C": points[:, 1] < -54.9,
    }
    datums = []
    for label, on in faces.items():
        q = cell[on]
        region = {
            "box_min_mm": tuple(q.min(axis=0) - 0.5),
            "box_max_mm": tuple(q.max(axis=0) + 0.5),
            "normal": tuple(cell_n[on][0]),
            "max_angle_deg": 5.0,
        }
        datums.append(
            FeatureSection(name=label, type="flatness", tol_plus_mm=0.1, datum=label, region=region)
        )
    registration = Registration(nominal)
    with pytest.raises(NotMeasurable):
        registration.fit(cell)
    frame = measure_frame(datums, cell, cell_n)
    start = start_from(frame, [-70.0, -55.0, 0.0, 0.0, 0.0, 0.0])  # the corner, in the nominal
    fit = registration.fit(cell, start=start)
    expected = part_pose(pose)
    assert np.allclose(fit.frame.origin, expected[:3, 3], atol=1e-3)
    assert np.allclose(fit.frame.axes, expected[:3, :3].T, atol=1e-6)


def test_a_best_fit_s_start_must_be_an_earlier_datums_alignment(project, capsys):
    assert_validate_says(
        project,
        capsys,
        "alignments[0].start: 'PCS' is not a datums alignment listed before this one",
        alignments=[{"name": "BF", "method": "best_fit", "start": "PCS"}],
    )
