"""An I++ DME session's servo trace, as a run keeps one: every motion the cell ran for the client
(one control cycle in TRACE_EVERY, as `metrology run`'s trace.parquet), with the tag of the
command it ran for. Parts are written as the session goes (a server that dies keeps them), and
merged into trace.parquet when it ends."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from metrology.control import MotionChunk
from metrology.control.explore import TRACE_EVERY
from metrology.files import atomic_write_bytes
from metrology.run.recorder import MOTION_COLUMNS, motion_columns

# one row per kept control cycle; t_s: the cell's time, continued across StartSessions
SESSION_TRACE_COLUMNS = (*MOTION_COLUMNS, "tag")
PART_ROWS = 20_000  # rows held in memory before they go to a part file


class SessionTrace:
    """trace.parquet of a session directory: `chunk(motion, tag)` from the thread that runs the
    client's commands, `cell_opened()` at each StartSession, `close()` at the end."""

    def __init__(self, directory: Path, contact_threshold_n: float):
        self.directory = directory
        self.contact_threshold_n = contact_threshold_n
        self.rows = 0
        self._columns: dict[str, list[np.ndarray]] = {c: [] for c in SESSION_TRACE_COLUMNS}
        self._held = 0
        self._parts = 0
        self._offset_s = 0.0  # the time the cells opened before this one ran
        self._last_s = 0.0

    def cell_opened(self) -> None:
        """A new cell's clock starts at 0: its rows continue after the last one's."""
        self._offset_s = self._last_s

    def chunk(self, motion: MotionChunk, tag: str) -> None:
        keep = slice(None, None, TRACE_EVERY)
        t = motion.t_s[keep] + self._offset_s
        if not len(t):
            return
        columns = {
            **motion_columns(
                t,
                motion.commanded_mm[keep],
                motion.reported_mm[keep],
                motion.force_n[keep],
                motion.fresh[keep],
                self.contact_threshold_n,
            ),
            "tag": np.full(len(t), tag),
        }
        for name, values in columns.items():
            self._columns[name].append(np.asarray(values))
        self._last_s = float(t[-1])
        self._held += len(t)
        self.rows += len(t)
        if self._held >= PART_ROWS:
            self._flush()

    def _flush(self) -> None:
        if not self._held:
            return
        table = pa.table({c: np.concatenate(v) for c, v in self._columns.items()})
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink)
        parts = self.directory / "trace"
        parts.mkdir(exist_ok=True)
        atomic_write_bytes(parts / f"part-{self._parts:05d}.parquet", sink.getvalue().to_pybytes())
        self._parts += 1
        self._columns = {c: [] for c in SESSION_TRACE_COLUMNS}
        self._held = 0

    def close(self) -> None:
        """The parts merged into trace.parquet (none: no file), the parts removed."""
        self._flush()
        parts = sorted((self.directory / "trace").glob("part-*.parquet"))
        if not parts:
            return
        table = pa.concat_tables([pq.read_table(p) for p in parts])
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink)
        atomic_write_bytes(self.directory / "trace.parquet", sink.getvalue().to_pybytes())
        shutil.rmtree(self.directory / "trace", ignore_errors=True)
