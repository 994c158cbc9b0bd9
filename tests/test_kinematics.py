"""The xArm 6 model: forward and inverse kinematics, parameters, the simulated arm's error field."""

import numpy as np
import pytest

from metrology.cell import (
    HOME_DEG,
    PARAMETERS,
    TOOL_DOWN,
    ArmModel,
    base_pose,
    rigid_residuals,
)


def test_inverse_kinematics_reaches_the_pose_it_is_asked_for():
    arm = ArmModel(tool_mm=np.array([0.0, 0.0, 120.0]), base=base_pose((-400.0, 0.0, -250.0)))
    target = np.array([10.0, -20.0, 30.0])
    q = arm.solve(target, TOOL_DOWN, np.radians(HOME_DEG))
    np.testing.assert_allclose(arm.tip(q), target, atol=1e-6)


def test_parameters_round_trip_and_a_perturbation_moves_the_tip():
    arm = ArmModel(base=base_pose((-400.0, 0.0, -250.0)))
    assert len(arm.parameters()) == len(PARAMETERS) == 27
    again = ArmModel.from_parameters(arm.parameters(), base_pose((-400.0, 0.0, -250.0)))
    q = np.radians(HOME_DEG)
    np.testing.assert_allclose(again.tip(q), arm.tip(q), atol=1e-12)
    delta = np.zeros(len(PARAMETERS))
    delta[PARAMETERS.index("a2")] = 0.5  # mm
    assert np.linalg.norm(arm.perturbed(delta).tip(q) - arm.tip(q)) == pytest.approx(0.5, rel=0.2)


def test_rigid_residuals_ignore_a_rigid_motion():
    rng = np.random.default_rng(0)
    a = rng.uniform(-50, 50, (20, 3))
    angle = np.radians(10)
    rotation = np.array(
        [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    )
    b = a @ rotation.T + [1.0, 2.0, 3.0]
    assert rigid_residuals(a, b).max() < 1e-9
    b[0] += [0.1, 0, 0]
    assert rigid_residuals(a, b).max() > 0.05
