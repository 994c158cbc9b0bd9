"""calibration.identification: arm kinematics recovered from sphere touches."""

import numpy as np


def _synthetic_touches(true, nominal, placements, radius):
    """Touches as a noise-free jointed arm makes them: the true tip on each sphere."""
    from metrology.calibration import ARM_DIRECTIONS_DEG, ArmTouches, arm_orientations
    from metrology.cell import HOME_DEG

    out, q = ArmTouches(), np.radians(HOME_DEG)
    for k, c in enumerate(placements):
        for rotation in arm_orientations(20.0, verify=False):
            for polar, azimuth in ARM_DIRECTIONS_DEG:
                p, a = np.radians(polar), np.radians(azimuth)
                u = np.array([np.sin(p) * np.cos(a), np.sin(p) * np.sin(a), np.cos(p)])
                q = true.solve(c + radius * u, rotation, q)
                out.q.append(q)
                out.deflection.append(np.zeros(3))
                out.measured.append(nominal.tip(q))
                out.placement.append(k)
    return out


def test_arm_identification_recovers_the_kinematics_and_drops_what_it_cannot_see():
    from metrology.calibration import identify_arm
    from metrology.cell import TOOL_DOWN, ArmModel, base_pose, rigid_residuals, true_minus_nominal
    from metrology.config import ArmSection

    cfg = ArmSection(
        model="xarm6",
        joint_offset_errors_deg=(0.03, -0.08, 0.07, 0.1, -0.08, 0.04),
        link_length_errors_mm=(0, 0.5, -0.6, 0.5, 0, 0.4),
        link_offset_errors_mm=(0.2, 0, 0, -0.3, 0, 0.3),
        twist_errors_deg=(0, 0.05, -0.05, 0.04, 0.05, -0.03),
        tool_error_mm=(0.2, -0.2, 0.3),
    )
    nominal = ArmModel(base=base_pose(cfg.base_mm))
    true = nominal.perturbed(true_minus_nominal(cfg))
    placements = [
        np.array(p) for p in ([-60, -60, 50.0], [60, -60, 90.0], [60, 60, 50.0], [-60, 60, 90.0])
    ]
    found = identify_arm(nominal, _synthetic_touches(true, nominal, placements, 22.5), 22.5)
    corrected = found.model
    assert {"theta1", "d1", "a1", "alpha1"} <= set(
        found.unobservable
    )  # the base pose: the centres absorb it
    assert len(found.identified) + len(found.unobservable) == 27
    assert found.condition_number < 1e4 and found.residual_rms_mm < 1e-3
    rng = np.random.default_rng(2)
    q = [
        nominal.solve(
            rng.uniform([-80, -80, 30], [80, 80, 110]),
            TOOL_DOWN,
            np.radians([0, -30, -60, 0, 90, 0]),
        )
        for _ in range(30)
    ]
    truth = np.array([true.tip(x) for x in q])
    before = rigid_residuals(np.array([nominal.tip(x) for x in q]), truth)
    after = rigid_residuals(np.array([corrected.tip(x) for x in q]), truth)
    assert before.max() > 0.1 and after.max() < 0.01 * before.max()
