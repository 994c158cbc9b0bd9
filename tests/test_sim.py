"""cell.sim: the simulated cell against the Cell contract, its physics and faults."""

import numpy as np
import pytest
import trimesh

from metrology.cell import TOOL_DOWN, SimCell
from metrology.config import CellSection, FaultSection, MotionSection, Probe, TextureSection
from metrology.control import MotionController, WrenchCompensator
from metrology.errors import (
    ArmStalled,
    CellError,
    SafetyStop,
    SensorFault,
    SetpointRejected,
    StaleSensor,
)
from metrology.parts import PARTS
from tests.cell_contract import CellContract

PROBE = Probe(
    name="t",
    tip_radius_mm=10.0,
    stylus_length_mm=120.0,
    stiffness_n_mm=2.0,
    mass_kg=0.12,
    com_mm=(0.0, 0.0, 45.0),
)
QUIET = CellSection(
    force_noise_n=0.0,
    torque_noise_nmm=0.0,
    force_bias_n=(0, 0, 0),
    torque_bias_nmm=(0, 0, 0),
    gravity=False,
    repeatability_mm=0.0,
    friction=0.0,
)
PLANE = trimesh.creation.box(
    extents=(200, 200, 20), transform=trimesh.transformations.translation_matrix([0, 0, -10])
)
BORE = PARTS["obj1"].mesh()


def assert_force(actual, expected, max_angle_deg=0.6, rtol=0.01):
    """Force within the mesh's own faceting: a 360-gon's facet normals are up to 0.5° off radial."""
    cos = actual @ expected / (np.linalg.norm(actual) * np.linalg.norm(expected))
    assert np.degrees(np.arccos(min(1.0, cos))) < max_angle_deg
    assert np.linalg.norm(actual) == pytest.approx(np.linalg.norm(expected), rel=rtol)


def make(mesh, cfg=QUIET, start=(0, 0, 50), seed=0, probe=PROBE):
    return SimCell(mesh, probe, cfg, 0.001, np.array(start, float), np.random.default_rng(seed))


class TestSimCellContract(CellContract):
    def make_cell(self):
        return make(PLANE, CellSection())


def test_start_in_contact_is_refused():
    with pytest.raises(CellError, match="in contact"):
        make(PLANE, start=(0, 0, 5))


@pytest.mark.parametrize("depth", [0.01, 0.3, 1.5])
def test_plane_force_is_k_delta_along_the_normal(depth):
    cell = make(PLANE)
    force = cell.update_contact(np.array([3.0, -4.0, 10.0 - depth]))
    np.testing.assert_allclose(force, [0, 0, PROBE.stiffness_n_mm * depth], atol=1e-9)


@pytest.mark.parametrize("x", [0.0, 1.0, 2.5, 4.0])
def test_a_lay_raises_the_surface_by_its_height(x):
    """[cell.texture]: a lay of 0.1 mm across x with a 4 mm spacing moves the plane's surface
    along its normal by 0.1 sin(2π x / 4): the same centre presses by that much more or less."""
    lay = {"amplitude_mm": 0.1, "wavelength_mm": 4.0, "direction": (1.0, 0.0, 0.0)}
    cell = make(PLANE, QUIET.model_copy(update={"texture": TextureSection(**lay)}))
    force = cell.update_contact(np.array([x, 0.0, 10.0 - 0.3]))
    height = 0.1 * np.sin(2 * np.pi * x / 4.0)
    np.testing.assert_allclose(force, [0, 0, PROBE.stiffness_n_mm * (0.3 + height)], atol=1e-9)


def test_between_the_crests_of_a_lay_the_tip_is_free():
    lay = TextureSection(amplitude_mm=0.2, wavelength_mm=4.0, direction=(1.0, 0.0, 0.0))
    cell = make(PLANE, QUIET.model_copy(update={"texture": lay}))
    trough = np.array([3.0, 0.0, 10.0 - 0.1])  # x = 3: the lay is 0.2 below the plane there
    assert not np.any(cell.update_contact(trough)) and not cell.contacts
    crest = np.array([1.0, 0.0, 10.0 + 0.1])  # x = 1: 0.2 above, reaching past the plane's r
    assert cell.update_contact(crest)[2] == pytest.approx(PROBE.stiffness_n_mm * 0.1)


@pytest.mark.parametrize("direction", [(0, 0, 1), (1, 1, 1), (-0.3, 0.8, 0.5)])
def test_sphere_force_is_radial(direction):
    sphere = trimesh.creation.icosphere(subdivisions=6, radius=30.0)
    u = np.array(direction, float) / np.linalg.norm(direction)
    cell = make(sphere, start=(0, 0, 80))
    force = cell.update_contact((40.0 - 0.5) * u)
    assert_force(force, PROBE.stiffness_n_mm * 0.5 * u)


def test_inside_a_bore_the_force_points_to_the_axis():
    cell = make(BORE, start=(0, 0, -10))
    u = np.array([np.cos(0.7), np.sin(0.7), 0.0])
    force = cell.update_contact(np.array([0, 0, -10.0]) + 20.4 * u)
    assert_force(force, -PROBE.stiffness_n_mm * 0.4 * u)


def test_a_sphere_in_a_corner_gets_the_sum_of_two_normals():
    cell = make(BORE, start=(0, 0, -10))
    force = cell.update_contact(
        np.array([20.3, 0.0, -20.2])
    )  # 0.3 into the wall, 0.2 into the floor
    assert_force(force, PROBE.stiffness_n_mm * np.array([-0.3, 0, 0.2]))
    assert len(cell.contacts) == 2


def test_friction_opposes_sliding_with_mu_fn():
    cfg = QUIET.model_copy(update={"friction": 0.3})
    cell = make(PLANE, cfg)
    cell.update_contact(np.array([0.0, 0.0, 9.5]))
    force = cell.update_contact(np.array([0.01, 0.0, 9.5]))  # sliding +x at 10 mm/s
    fn = PROBE.stiffness_n_mm * 0.5
    np.testing.assert_allclose(force, [-0.3 * fn, 0, fn], atol=1e-6)


def test_sensor_bias_gravity_and_noise_statistics():
    cfg = CellSection(repeatability_mm=0.0)
    cell = make(PLANE, cfg, seed=3)
    samples = []
    for _ in range(4000):
        cell.command(np.array([0, 0, 50.0]))
        samples.append(np.r_[cell.read_wrench().force_n, cell.read_wrench().torque_nmm])
    samples = np.array(samples)
    weight = TOOL_DOWN.T @ np.array([0, 0, -PROBE.mass_kg * 9.80665])
    expected_f = np.array(cfg.force_bias_n) + weight
    expected_t = np.array(cfg.torque_bias_nmm) + np.cross(PROBE.com_mm, weight)
    np.testing.assert_allclose(samples[:, :3].mean(0), expected_f, atol=4 * 0.02 / np.sqrt(4000))
    np.testing.assert_allclose(samples[:, 3:].mean(0), expected_t, atol=4 * 0.5 / np.sqrt(4000))
    np.testing.assert_allclose(samples[:, :3].std(0), 0.02, rtol=0.06)
    np.testing.assert_allclose(samples[:, 3:].std(0), 0.5, rtol=0.06)


def test_arm_repeatability_and_tcp_offset():
    cfg = QUIET.model_copy(update={"repeatability_mm": 0.05, "tcp_offset_mm": (0.3, 0.0, 0.0)})
    cell = make(PLANE, cfg, seed=1)
    errors = []
    for _ in range(20000):
        cell.command(np.array([0, 0, 50.0]))
        errors.append(cell.read_pose()[:3, 3] - [0, 0, 50.0])
    assert np.std(errors) == pytest.approx(0.05, rel=0.25)  # AR(1): correlated, so a loose check
    np.testing.assert_allclose(
        cell.true_position_mm, [0.3, 0, 50.0]
    )  # the offset the arm does not know


def _faulty(**faults):
    return make(PLANE, QUIET.model_copy(update={"faults": FaultSection(**faults)}))


def test_rejected_setpoints_raise():
    with pytest.raises(SetpointRejected):
        _faulty(setpoint_reject_prob=1.0).command(np.array([0, 0, 50.0]))


def test_nan_samples_raise_sensor_fault():
    with pytest.raises(SensorFault, match="NaN"):
        _faulty(ft_nan_prob=1.0).command(np.array([0, 0, 50.0]))


def test_dropouts_repeat_the_last_sample_flagged_stale():
    cell = _faulty(ft_dropout_prob=1.0)
    before = cell.read_wrench()
    cell.command(np.array([0, 0, 50.0]))
    after = cell.read_wrench()
    assert not after.fresh and after.t_s == before.t_s


def test_a_silent_sensor_stops_the_arm_after_ft_stale_s():
    """Issue 17: stale data is a fault. The sensor goes silent 0.1 s into a move: within
    ft_stale_s the arm is stopped, with the time of the last sample in the message."""
    cell = _faulty(ft_silent_after_s=0.1)
    mc = _controller(cell, ft_stale_s=0.02)
    with pytest.raises(
        StaleSensor, match=r"no fresh F/T sample for 2\d ms \(the last at t = 0\.(099|100) s"
    ):
        mc.move_to([0.0, 0.0, 55.0], timeout_s=1.0)
    assert 0.115 <= cell.time_s <= 0.125 and cell._stopped


def test_a_sample_older_than_the_last_is_dropped_and_counted():
    cell = _faulty()
    mc = _controller(cell)
    mc.move_to([0.0, 0.0, 49.0], timeout_s=0.05)
    late = cell.read_wrench()._replace(t_s=cell.time_s - 1.0)  # a stale packet arriving late
    real = cell.read_wrench
    cell.read_wrench = lambda: late
    chunk = mc.run_cycles(0.003)
    cell.read_wrench = real
    assert mc.out_of_order == 3 and not chunk.fresh.any()


def _controller(cell, **motion):
    cfg = MotionSection(**motion)
    comp = WrenchCompensator(np.zeros(3), np.zeros(3))
    return MotionController(cell, cfg, (-100, -100, 5), (100, 100, 60), comp)


def test_spikes_above_the_force_limit_stop_the_motion():
    with pytest.raises(SafetyStop, match="exceeded the limit 10 N"):
        _controller(_faulty(ft_spike_prob=1.0, ft_spike_n=50.0)).hybrid_step([0.1, 0, 0], 0.001)


def test_a_stalled_arm_is_detected():
    cell = _faulty(stall_after_s=0.05)
    with pytest.raises(ArmStalled):
        _controller(cell).move_to([40.0, 0, 50.0])


def test_same_seed_same_trace():
    def trace(seed):
        cell = make(PLANE, CellSection(), seed=seed)
        comp = WrenchCompensator(np.zeros(3), np.zeros(3))
        mc = MotionController(cell, MotionSection(), (-100, -100, 5), (100, 100, 60), comp)
        chunk = mc.move_to([0, 0, 0.0], until=lambda f: f[2] > 0.8)
        return np.c_[chunk.t_s, chunk.commanded_mm, chunk.reported_mm, chunk.force_n]

    np.testing.assert_array_equal(trace(5), trace(5))
    assert not np.array_equal(trace(5), trace(6))


def test_the_contact_query_s_face_planes_are_built_when_the_cell_opens():
    """Built at the first contact instead, they stalled a real-time loop 2 s into OBJ.6 (131,040
    faces: 0.1-0.45 s holding the GIL); the cell builds them before any cycle runs."""
    cell = make(trimesh.creation.icosphere(subdivisions=3, radius=20.0))
    assert "_face_planes" in cell.surface.__dict__
