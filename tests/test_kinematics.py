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


def test_the_inverse_kinematics_jacobian_is_the_pose_errors_derivative():
    # the analytic Jacobian (one forward-kinematics pass) against central differences, on a
    # perturbed model with a tool offset, at joints far from the target's solution
    rng = np.random.default_rng(3)
    arm = ArmModel(tool_mm=np.array([3.0, -2.0, 120.0]), base=base_pose((-400.0, 0.0, -250.0)))
    arm = arm.perturbed(rng.normal(0.0, 1e-2, len(PARAMETERS)))
    target_p, q = np.array([10.0, -20.0, 30.0]), np.radians([12.0, -27.0, -51.0, 8.0, 75.0, -6.0])
    numeric, h = np.empty((6, 6)), 1e-6
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        numeric[:, j] = (
            arm._pose_error(arm._frames(q + dq), target_p, TOOL_DOWN)
            - arm._pose_error(arm._frames(q - dq), target_p, TOOL_DOWN)
        ) / (2 * h)
    np.testing.assert_allclose(
        arm._jacobian(arm._frames(q), TOOL_DOWN), numeric, atol=1e-4, rtol=1e-6
    )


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


def test_kinematic_arm_tip_error_is_the_true_model_at_the_controllers_joints():
    from metrology.cell import TOOL_DOWN, kinematic_arm
    from metrology.config import ArmSection, Probe

    probe = Probe(
        name="p",
        tip_radius_mm=10.0,
        stylus_length_mm=120.0,
        stiffness_n_mm=1.0,
        mass_kg=0.1,
        com_mm=(0, 0, 40.0),
    )
    arm = kinematic_arm(
        ArmSection(model="xarm6", link_length_errors_mm=(0, 0.5, 0, 0, 0, 0)), probe
    )
    x = np.array([10.0, 20.0, 60.0])
    q = arm.joints(x, TOOL_DOWN)
    np.testing.assert_allclose(
        arm.controller.tip(q), x, atol=1e-6
    )  # the controller hits its setpoint
    exact = arm.true.tip(q) - x
    np.testing.assert_allclose(arm.error(x, TOOL_DOWN), exact, atol=1e-9)
    moved = x + [1.5, -1.0, 2.0]  # within the re-linearisation distance: the linear model holds
    np.testing.assert_allclose(
        arm.error(moved, TOOL_DOWN), arm.true.tip(arm.joints(moved, TOOL_DOWN)) - moved, atol=1e-5
    )
    assert 0.1 < np.linalg.norm(exact) < 1.0
