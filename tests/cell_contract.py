"""The contract every cell backend satisfies; a backend's tests subclass CellContract."""

import numpy as np
import pytest

from metrology.cell import Cell
from metrology.control import WallClock
from metrology.errors import CellError


class CellContract:
    """Subclasses provide make_cell() returning a fresh cell at rest in free space."""

    def make_cell(self) -> Cell:
        raise NotImplementedError

    def test_pose_is_a_rigid_transform(self):
        pose = self.make_cell().read_pose()
        assert pose.shape == (4, 4)
        np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(pose[3], [0, 0, 0, 1])

    def test_wrench_has_force_and_torque(self):
        w = self.make_cell().read_wrench()
        assert w.force_n.shape == (3,) and w.torque_nmm.shape == (3,)
        assert np.isfinite(w.force_n).all() and np.isfinite(w.torque_nmm).all()

    def test_each_command_is_one_control_cycle(self):
        """On the arm clock a command advances time one period; a real-time cell keeps the wall
        clock and its caller paces the commands (WallClock)."""
        cell = self.make_cell()
        p = cell.read_pose()[:3, 3]
        t0 = cell.time_s
        stamps, wall = [], WallClock.of(cell)
        for _ in range(10):
            if wall is not None:
                wall.wait()
            cell.command(p)
            stamps.append(cell.read_wrench().t_s)
        if cell.realtime:
            assert cell.time_s - t0 >= 9 * cell.control_period_s
        else:
            assert cell.time_s == pytest.approx(t0 + 10 * cell.control_period_s)
        assert np.all(np.diff(stamps) >= 0)

    def test_commands_after_stop_raise(self):
        cell = self.make_cell()
        p = cell.read_pose()[:3, 3]
        cell.stop()
        with pytest.raises(CellError):
            cell.command(p)
