"""What the cycles of a motion produced (`MotionChunk`), and the row buffers that collect them:
preallocated for a motion of known length, growing for a real-time one."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class MotionChunk:
    """What the cycles of one motion command produced, one row per control cycle."""

    t_s: np.ndarray  # (n,)
    commanded_mm: np.ndarray  # (n, 3) setpoints sent to the cell
    reported_mm: np.ndarray  # (n, 3) positions the arm reported
    force_n: np.ndarray  # (n, 3) compensated contact force, world frame
    torque_nmm: np.ndarray  # (n, 3) compensated contact torque about the tip centre, world frame
    fresh: np.ndarray  # (n,) bool, a new F/T sample arrived
    waited_s: float = 0.0  # real time: the arm held, waiting for the planner, before it
    held: int = 0  # ... in these first rows: cycles of the arm's, not of this motion's

    @property
    def last_force_n(self) -> np.ndarray:
        return self.force_n[-1]


class FixedRows:
    """A motion's cycles when their number is known: preallocated."""

    def __init__(self, n: int):
        self.t = np.empty(n)
        self.cmd = np.empty((n, 3))
        self.rep = np.empty((n, 3))
        self.force = np.empty((n, 3))
        self.torque = np.empty((n, 3))
        self.fresh = np.empty(n, dtype=bool)
        self.k = 0

    def add(self, t, cmd, rep, force, torque, fresh) -> None:
        k = self.k
        self.t[k], self.cmd[k], self.rep[k], self.force[k], self.torque[k], self.fresh[k] = (
            t,
            cmd,
            rep,
            force,
            torque,
            fresh,
        )
        self.k += 1

    def chunk(self) -> MotionChunk:
        k = self.k
        return MotionChunk(
            self.t[:k], self.cmd[:k], self.rep[:k], self.force[:k], self.torque[:k], self.fresh[:k]
        )


@dataclass
class GrowingRows:
    """A motion's cycles when their number is not known in advance."""

    t: list = field(default_factory=list)
    cmd: list = field(default_factory=list)
    rep: list = field(default_factory=list)
    force: list = field(default_factory=list)
    torque: list = field(default_factory=list)
    fresh: list = field(default_factory=list)

    def add(self, t, cmd, rep, force, torque, fresh) -> None:
        self.t.append(t)
        self.cmd.append(cmd)
        self.rep.append(rep)
        self.force.append(force)
        self.torque.append(torque)
        self.fresh.append(fresh)

    def take(self, other: GrowingRows) -> None:
        """Move other's rows to the end of these."""
        for mine, theirs in (
            (self.t, other.t),
            (self.cmd, other.cmd),
            (self.rep, other.rep),
            (self.force, other.force),
            (self.torque, other.torque),
            (self.fresh, other.fresh),
        ):
            mine.extend(theirs)
            theirs.clear()

    def chunk(self, waited_s: float = 0.0, held: int = 0) -> MotionChunk:
        def stack(rows, width):
            return np.array(rows, dtype=np.float64).reshape(-1, width)

        return MotionChunk(
            np.array(self.t, dtype=np.float64),
            stack(self.cmd, 3),
            stack(self.rep, 3),
            stack(self.force, 3),
            stack(self.torque, 3),
            np.array(self.fresh, dtype=bool),
            waited_s,
            held,
        )
