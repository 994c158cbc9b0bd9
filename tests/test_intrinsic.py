"""Intrinsic contact sensing (issue 21 §2): the contact located on the spherical tip from force
and torque, exactly where the wrench is exact, and through the motion layer on the simulator."""

import numpy as np
import pytest

from metrology.cell import SimCell
from metrology.config import load_job
from metrology.control import TipSensing, open_motion, sense_contacts
from metrology.geometry import locate_on_sphere
from metrology.parts import PARTS
from tests.jobs import short_job
from tests.test_explore import explore

R = 10.0


def _contacts(n, mu, spin_sd=0.0, seed=0):
    """n contacts on a tip of radius R: surface normals, contact points, forces with friction
    mu · f_n along random tangents, spin torques; torques about the tip centre."""
    rng = np.random.default_rng(seed)
    normal = rng.normal(size=(n, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    t = rng.normal(size=(n, 3))
    t -= np.einsum("ij,ij->i", t, normal)[:, None] * normal
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    fn = rng.uniform(0.3, 3.0, n)
    q = -R * normal  # the contact seen from the tip centre: toward the part
    f = fn[:, None] * (normal + mu * t)
    k = spin_sd * rng.normal(size=n)
    m = np.cross(q, f) + (k / R)[:, None] * q
    return normal, q, f, m, fn, k


def angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


@pytest.mark.parametrize("mu", [0.0, 0.3, 0.8])
def test_an_exact_wrench_locates_the_contact_and_splits_the_force(mu):
    normal, q, f, m, fn, k = _contacts(500, mu, spin_sd=0.5)
    tip = locate_on_sphere(f, m, R)
    np.testing.assert_allclose(tip.point_mm, q, atol=1e-8)
    assert angle_deg(tip.normal, normal).max() < 1e-5
    np.testing.assert_allclose(tip.normal_force_n, fn, rtol=1e-9)
    np.testing.assert_allclose(tip.friction_ratio, mu, atol=1e-9)
    np.testing.assert_allclose(tip.spin_nmm, k, atol=1e-9)
    assert (tip.miss_mm == 0).all() and tip.residual_nmm.max() < 1e-9


def test_without_spin_the_closed_form_is_the_solution_and_the_force_direction_is_off():
    normal, _, f, m, _, _ = _contacts(200, 0.3)
    closed = locate_on_sphere(f, m, R, spin=False)
    assert angle_deg(closed.normal, normal).max() < 1e-5
    unit = f / np.linalg.norm(f, axis=1, keepdims=True)
    np.testing.assert_allclose(angle_deg(unit, normal), np.degrees(np.arctan(0.3)), atol=1e-6)


def test_a_force_line_that_misses_the_tip_says_by_how_much():
    f = np.array([[0.0, 0.0, 1.0]])  # 1 N along z whose line passes 12 mm from the centre
    m = np.cross([[12.0, 0.0, 0.0]], f)
    tip = locate_on_sphere(f, m, R, spin=False)
    assert tip.miss_mm[0] == pytest.approx(2.0)
    np.testing.assert_allclose(tip.point_mm[0], [R, 0.0, 0.0], atol=1e-12)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="force_n and torque_nmm"):
        locate_on_sphere(np.zeros((2, 3)), np.zeros((3, 3)), R)
    with pytest.raises(ValueError, match="radius_mm"):
        locate_on_sphere(np.ones(3), np.zeros(3), 0.0)


def _slide(job, steps=25, torque_bias_error=(0.0, 0.0, 0.0)):
    """The probe sliding round the OBJ.1 bore on a noise-free cell (friction 0.3): the chunks,
    their contact samples and the cell's true normals there."""
    cfg = job.cell.model_copy(
        update={"force_noise_n": 0.0, "torque_noise_nmm": 0.0, "repeatability_mm": 0.0}
    )
    start = np.array([0.0, 0.0, -10.0])
    cell = SimCell(
        PARTS["obj1"].mesh(), job.probe_spec, cfg, 0.001, start, np.random.default_rng(0)
    )
    mc = open_motion(job, cell, start)
    if any(torque_bias_error):  # a calibration that leaves a torque in
        comp = mc.compensator
        mc.compensator = type(comp)(
            comp.force_bias_n, comp.torque_bias_nmm + np.asarray(torque_bias_error)
        )
    chunk = mc.move_to([25.0, 0.0, -10.0], until=lambda f: np.linalg.norm(f) > 0.5)
    out = []
    for _ in range(steps):
        f = chunk.last_force_n
        n = f / np.linalg.norm(f)
        d = 0.4 * np.cross(n, [0.0, 0.0, 1.0]) + (np.linalg.norm(f) - 1.0) * n
        chunk = mc.hybrid_step(d, 0.001)
        samples = np.flatnonzero(np.linalg.norm(chunk.force_n, axis=1) > 0.3)[::25]
        truth = np.array([max(cell.contacts, key=lambda c: c[2])[1]]) if cell.contacts else None
        out.append((chunk, samples, truth))
    return out


def test_sliding_on_the_simulator_locates_the_true_normal_and_friction(project):
    job = load_job(project / "jobs" / "demo.toml")
    runs = _slide(job)
    sensing = TipSensing.empty()
    for chunk, samples, truth in runs:
        s = sense_contacts(chunk, samples, 0.3, job.probe_spec.tip_radius_mm, 1.0, half_window=0)
        sensing = sensing + s
        assert truth is not None and s.located.all()
        # the chunk's last sample against the cell's contact at its last cycle
        last = sense_contacts(chunk, np.array([len(chunk.t_s) - 1]), 0.3, 10.0, 1.0, half_window=0)
        assert angle_deg(last.normal, truth)[0] < 1e-6
        force = chunk.force_n[-1] / np.linalg.norm(chunk.force_n[-1])
        assert angle_deg(force[None], truth)[0] > 10.0  # friction tilts the force by ~17°
    sliding = np.isfinite(sensing.friction)
    assert sliding.mean() > 0.9
    assert np.median(sensing.friction[sliding]) == pytest.approx(0.3, abs=0.01)
    assert np.median(np.abs(sensing.sideways[sliding])) < 0.01
    summary = sensing.summary()
    assert summary["friction"]["median"] == pytest.approx(0.3, abs=0.01)
    assert summary["located"] == summary["contacts"] > 0 and summary["off_the_tip"] == 0


def test_a_torque_the_calibration_left_in_is_caught(project):
    job = load_job(project / "jobs" / "demo.toml")
    sensing = TipSensing.empty()
    for chunk, samples, _ in _slide(job, steps=30, torque_bias_error=(3.0, 3.0, 0.0)):
        sensing = sensing + sense_contacts(chunk, samples, 0.3, 10.0, 1.0)
    assert len(sensing.located) >= 100
    warning = sensing.warning()
    assert warning is not None and "F/T calibration" in warning
    clean = TipSensing.empty()
    for chunk, samples, _ in _slide(job, steps=30):
        clean = clean + sense_contacts(chunk, samples, 0.3, 10.0, 1.0)
    assert clean.warning() is None


def test_located_normals_go_to_the_model_where_the_contact_was_located(project):
    explorer, _ = explore(short_job(project, max_updates=3, contact_normal="located"))
    model = explorer.model
    assert explorer.cfg.contact_normal == "located" and len(model.contacts) > 0
    # every record's normals are the located ones wherever a contact was located
    rec = explorer.iteration()
    located = rec.sensing.located
    assert located.mean() > 0.9
    np.testing.assert_allclose(rec.normals[located], rec.sensing.normal[located])
    force = rec.normals[~located]
    np.testing.assert_allclose(np.linalg.norm(force, axis=1), 1.0)
