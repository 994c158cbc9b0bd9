"""control.motion: hybrid steps, ruckig smoothing, compensation and the safety layer."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from metrology.cell import SimCell
from metrology.config import CellSection, MotionSection, Probe
from metrology.control import MotionController, Smoother, WrenchCompensator, hybrid_step_mm
from metrology.errors import SafetyStop
from metrology.parts import PARTS

LIMITS = dict(max_velocity=50.0, max_acceleration=500.0, max_jerk=10000.0)
DT = 0.001


def test_hybrid_step_is_d_millimetres_at_the_paper_dt():
    np.testing.assert_allclose(hybrid_step_mm([0.4, 0, -0.2], 0.001), [0.4, 0, -0.2])


directions = st.lists(st.tuples(*[st.floats(-3, 3)] * 3), min_size=1, max_size=25)


@settings(max_examples=40, deadline=None)
@given(stream=directions)
def test_ruckig_never_exceeds_velocity_acceleration_jerk(stream):
    sm = Smoother(DT, position_mm=np.zeros(3), **LIMITS)
    target = np.zeros(3)
    last_a = np.zeros(3)
    for d in stream:
        step = hybrid_step_mm(d, 0.001)
        target = target + step
        sm.set_target(target, step * 10.0, 0.1)
        for _ in range(100):
            sm.next()
            v, a = sm.velocity, sm.acceleration
            assert np.all(np.abs(v) <= LIMITS["max_velocity"] * (1 + 1e-9))
            assert np.all(np.abs(a) <= LIMITS["max_acceleration"] * (1 + 1e-9))
            assert np.all(np.abs(a - last_a) <= LIMITS["max_jerk"] * DT * (1 + 1e-6))
            last_a = a


BORE = PARTS["obj1"].mesh()
PROBE = Probe(
    name="t",
    tip_radius_mm=10.0,
    stylus_length_mm=120.0,
    stiffness_n_mm=1.0,
    mass_kg=0.0,
    com_mm=(0.0, 0.0, 0.0),
)
BOX = (np.array([-25.0, -25.0, -18.0]), np.array([25.0, 25.0, -2.0]))


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    stream=st.lists(st.tuples(*[st.floats(-8, 8)] * 3), min_size=1, max_size=12),
    limit=st.floats(2.0, 10.0),
)
def test_safety_holds_whatever_the_planner_asks(stream, limit):
    cell = SimCell(
        BORE, PROBE, CellSection(), DT, np.array([0, 0, -10.0]), np.random.default_rng(0)
    )
    mc = MotionController(
        cell, MotionSection(force_limit_n=limit), *BOX, WrenchCompensator(np.zeros(3), np.zeros(3))
    )
    forces = []
    try:
        for d in stream:
            chunk = mc.hybrid_step(d, 0.001)
            assert np.all(chunk.commanded_mm >= BOX[0]) and np.all(chunk.commanded_mm <= BOX[1])
            forces.append(np.linalg.norm(chunk.force_n, axis=1))
    except SafetyStop:
        assert np.linalg.norm(cell.contact_force_world_n) < limit  # retracted: the load is off
    assert np.all(mc.setpoint >= BOX[0]) and np.all(mc.setpoint <= BOX[1])
    if forces:
        assert np.concatenate(forces).max() <= limit + 0.2  # sensor noise above the true force


def test_a_safety_stop_retracts_along_the_force():
    cell = SimCell(
        BORE, PROBE, CellSection(), DT, np.array([0, 0, -10.0]), np.random.default_rng(0)
    )
    mc = MotionController(
        cell, MotionSection(force_limit_n=3.0), *BOX, WrenchCompensator(np.zeros(3), np.zeros(3))
    )
    with pytest.raises(SafetyStop, match="retracted 5 mm") as info:
        for _ in range(40):
            mc.hybrid_step([4.0, 0, 0], 0.001)
    assert cell.contacts == [] and mc.setpoint[0] < 20.0
    # the message shows the force above the limit (issue 25: "10.00 N exceeded the limit 10 N")
    shown = float(str(info.value).split("contact force ")[1].split(" N")[0])
    assert shown > 3.0


def test_move_to_ends_when_the_target_is_reached():
    sm = Smoother(DT, position_mm=np.zeros(3), **LIMITS)
    sm.set_target([10.3, -4.1, 2.7])
    cycles = 0
    while not sm.at_rest_on_target() and cycles < 3000:
        sm.next()
        cycles += 1
    assert cycles < 1000  # ruckig lands within ulps of the target; exact equality never came


def test_a_tiny_move_ruckig_cannot_time_falls_back_to_time_optimal():
    """The input hypothesis found: ruckig's step 1 fails with a minimum duration."""
    sm = Smoother(DT, position_mm=np.zeros(3), **LIMITS)
    sm.inp.current_position = [0.0, 0.0, -3.272486347279099]
    sm.inp.current_velocity = [0.0, 0.0, 2.833684312440186]
    sm.inp.current_acceleration = [0.0, 0.0, -238.0623078249592]
    sm.set_target([0.0, 0.0, -3.24999988079071], [0.0, 0.0, 0.0], 0.1)
    for _ in range(200):
        sm.next()
    assert np.abs(sm.velocity).max() <= LIMITS["max_velocity"]


def test_the_spike_filter_rejects_a_jump_no_contact_makes_and_follows_real_changes():
    """Issue 25, item 8: a 5 N spike is rejected (the last plausible force held instead); a
    friction flip (2 μ |F| in one cycle) and a force building up at the velocity limit are
    not; a new level that stays is followed after SPIKE_STEP_CYCLES samples."""
    from metrology.control.motion import SPIKE_STEP_CYCLES, SpikeFilter

    f = SpikeFilter(stiffness_n_mm=1.0, max_velocity_mm_s=50.0, period_s=DT, margin_n=0.3)
    one = np.array([1.0, 0.0, 0.0])
    assert f(one)[1]
    held, ok = f(one + [0.0, 5.0, 0.0])
    assert not ok and np.array_equal(held, one)
    assert f(one)[1]  # back at once: the spike was one sample
    assert f(np.array([1.0, 0.6, 0.0]))[1]  # friction turning round at μ = 0.3
    rising = np.array([1.0, 0.6, 0.0])
    for _ in range(100):  # pressing in at the velocity limit: 0.05 N per cycle
        rising = rising + [0.05, 0.0, 0.0]
        assert f(rising)[1]
    level = rising + [0.0, 0.0, 20.0]
    verdicts = [f(level)[1] for _ in range(SPIKE_STEP_CYCLES + 1)]
    assert verdicts == [False] * SPIKE_STEP_CYCLES + [True]
    assert (f.samples, f.rejected) == (104 + SPIKE_STEP_CYCLES + 1, 1 + SPIKE_STEP_CYCLES)


def test_a_tare_leaves_out_its_spikes():
    """The free-space tare averaged every sample: one 5 N spike in 200 moved the bias 25 mN."""
    from metrology.cell import Wrench
    from metrology.control.motion import SpikeFilter

    rng = np.random.default_rng(3)
    samples = [
        Wrench(np.array([0.15, -0.08, 0.05]) + rng.normal(0, 0.02, 3), np.zeros(3), 0.0)
        for _ in range(199)
    ]
    samples.append(Wrench(np.array([5.15, -0.08, 0.05]), np.zeros(3), 0.0))
    f = SpikeFilter(stiffness_n_mm=1.0, max_velocity_mm_s=50.0, period_s=DT, margin_n=0.3)
    kept = f.at_rest(samples)
    assert len(kept) == 199 and (f.samples, f.rejected) == (200, 1)
    assert abs(np.mean([w.force_n[0] for w in kept]) - 0.15) < 0.005
