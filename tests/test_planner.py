"""The planner's equations (paper eq. 7-13) and its state machine."""

import numpy as np
import pytest

from metrology.control.planner import (
    APPROACH,
    RECONTACT,
    SLIDE,
    Planner,
    global_target,
    local_direction,
    unit,
    utility,
    utility_gradient,
    workspace_penalty,
)


def test_workspace_penalty_is_zero_inside_and_quadratic_outside():
    psi, dpsi = workspace_penalty([-5.0, 0.0, 12.0, -13.0], -10.0, 10.0, 1000.0)
    np.testing.assert_array_equal(psi[:2], [0.0, 0.0])
    assert psi[2] == pytest.approx(1000 * 2.0**2) and dpsi[2] == pytest.approx(2 * 1000 * 2.0)
    assert psi[3] == pytest.approx(1000 * 3.0**2) and dpsi[3] == pytest.approx(-2 * 1000 * 3.0)


def test_utility_is_the_variance_less_the_penalty():
    a = utility(np.array([0.5, 0.5]), np.array([0.0, 11.0]), -10.0, 10.0, 2.0)
    np.testing.assert_allclose(a, [0.5, 0.5 - 2.0])
    g = utility_gradient(np.array([1.0, 2.0, 3.0]), 11.0, -10.0, 10.0, 2.0)
    np.testing.assert_allclose(g, [1.0, 2.0, 3.0 - 4.0])


def test_local_direction_slides_tangentially_and_holds_the_target_force():
    force = np.array([0.0, 0.0, 2.0])  # 2 N along +z: 1 N above a 1 N target
    grad = np.array([3.0, 0.0, 5.0])  # the normal part must be projected away
    d = local_direction(
        force, grad, alpha=0.4, gamma=1.0, f_target_n=1.0, fallback_tangent=np.zeros(3)
    )
    np.testing.assert_allclose(
        d, [0.4, 0.0, 1.0]
    )  # α along the unit tangent, γ (f - f_t) along n_f


def test_local_direction_falls_back_where_the_tangent_vanishes():
    force = np.array([0.0, 0.0, 1.0])
    d = local_direction(
        force, np.array([0, 0, 2.0]), 0.4, 1.0, 1.0, fallback_tangent=np.array([0, 1.0, 0])
    )
    np.testing.assert_allclose(d, [0.0, 0.4, 0.0])


def test_global_target_is_the_most_useful_candidate_in_the_workspace():
    points = np.array([[0, 0, 0.0], [1, 0, 0.0], [2, 0, 50.0]])
    var = np.array([0.1, 0.3, 0.9])  # the last is most uncertain but far above the workspace
    np.testing.assert_array_equal(global_target(points, var, -10.0, 10.0, 1000.0), points[1])


def test_unit_keeps_the_zero_vector():
    np.testing.assert_array_equal(unit(np.zeros(3)), np.zeros(3))
    np.testing.assert_allclose(unit(np.array([3.0, 4.0, 0.0])), [0.6, 0.8, 0.0])


def test_the_global_trigger_fires_only_when_the_iteration_stayed_within_delta():
    planner = Planner(global_policy=True, recontact_policy=True, global_trigger_mm=2.0)
    assert planner.policy == APPROACH
    planner.begin_iteration(np.zeros(3))
    planner.observe(np.array([1.0, 0.0, 0.0]))
    assert planner.wants_global()
    planner.observe(np.array([0.0, 2.5, 0.0]))
    assert not planner.wants_global()
    planner.begin_iteration(np.zeros(3))  # a new iteration starts afresh
    assert planner.wants_global()
    assert not Planner(False, True, 2.0).wants_global()


def test_losing_contact_recontacts_only_when_that_policy_is_on():
    assert Planner(True, True, 2.0).on_contact_lost() == RECONTACT
    assert Planner(True, False, 2.0).on_contact_lost() == SLIDE
