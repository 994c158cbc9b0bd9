"""What a run keeps while it explores: the trace (one part file per update, merged at the end) and
the checkpoint it resumes from. The trace's columns are defined here and nowhere else."""

from __future__ import annotations

import json
import shutil
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from metrology.control import ExplorerState, IterationRecord, TipSensing
from metrology.errors import MetrologyError
from metrology.files import atomic_writer
from metrology.outputs import RunDirectory

# the columns every servo trace starts with (a run's, an I++ DME session's): one control cycle
MOTION_COLUMNS = (
    "t_s",
    *(f"commanded_{a}_mm" for a in "xyz"),
    *(f"reported_{a}_mm" for a in "xyz"),
    *(f"f{a}_n" for a in "xyz"),
    "fresh",
    "contact",
)
# trace.parquet: one row per kept control cycle (Explorer.TRACE_EVERY), arm time across resumes
TRACE_COLUMNS = (*MOTION_COLUMNS, "policy", "update")


def motion_columns(
    t_s: np.ndarray,
    commanded_mm: np.ndarray,
    reported_mm: np.ndarray,
    force_n: np.ndarray,
    fresh: np.ndarray,
    contact_threshold_n: float,
) -> dict[str, np.ndarray]:
    """MOTION_COLUMNS of kept control cycles: time s, commanded and reported tip centre (n, 3)
    mm, force (n, 3) N, fresh; `contact` where the force exceeds the threshold."""
    columns = {
        "t_s": np.asarray(t_s),
        **{f"commanded_{a}_mm": commanded_mm[:, i] for i, a in enumerate("xyz")},
        **{f"reported_{a}_mm": reported_mm[:, i] for i, a in enumerate("xyz")},
        **{f"f{a}_n": force_n[:, i] for i, a in enumerate("xyz")},
        "fresh": np.asarray(fresh),
        "contact": np.linalg.norm(force_n, axis=1) > contact_threshold_n,
    }
    assert tuple(columns) == MOTION_COLUMNS
    return columns


# The model arrays every checkpoint holds (ERGPIS.state()); an ER-GPIS one adds R_GPIS_KEYS.
CHECKPOINT_MODEL_KEYS = ("contacts", "void", "e_X", "e_y", "updates")
SENSING_KEYS = (  # TipSensing's columns
    "point_mm",
    "normal",
    "located",
    "miss_mm",
    "friction",
    "sideways",
    "normal_force_n",
)
SENSING_SINCE = {"normal_force_n"}  # columns a checkpoint written before them lacks (NaN then)
R_GPIS_KEYS = ("r_X", "r_y")


@dataclass
class Checkpoint:
    """Everything a resume needs: the model's training sets and the explorer's state, with the
    run's statistics so far."""

    model: dict[str, np.ndarray]  # ERGPIS.state()
    explorer: ExplorerState
    policy_steps: dict[str, int] = field(default_factory=dict)
    variance_trace: list[float] = field(default_factory=list)
    arm_time_s: float = 0.0
    ft_samples: int = 0  # F/T samples read, and rejected by the spike filter, before it
    ft_rejected: int = 0
    sensing: TipSensing = field(default_factory=TipSensing.empty)  # the contacts on the tip
    strokes: dict[str, int] = field(default_factory=dict)  # the geodesic policy's stroke counts
    # [identify]: the posterior's history so far (results.json identification.history)
    identification_history: list[dict[str, Any]] = field(default_factory=list)

    @property
    def updates(self) -> int:
        return int(self.model["updates"])


def sensing_of(state: dict[str, np.ndarray]) -> TipSensing:
    """The contacts located on the tip a checkpoint's arrays hold (none in one written before
    they were located)."""
    if not all(f"sensing_{name}" in state for name in SENSING_KEYS if name not in SENSING_SINCE):
        return TipSensing.empty()
    rows = len(state["sensing_located"])
    return TipSensing(
        *(
            np.asarray(state[f"sensing_{name}"])
            if f"sensing_{name}" in state
            else np.full(rows, np.nan)
            for name in SENSING_KEYS
        )
    )


class Recorder:
    """Writes a run's trace parts and checkpoints atomically, and merges the trace at the end."""

    def __init__(self, run_dir: RunDirectory, contact_threshold_n: float):
        self.run_dir = run_dir
        self.contact_threshold_n = contact_threshold_n

    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir.file("checkpoint.npz")

    def trace_part(self, rec: IterationRecord, arm_time_before_s: float) -> None:
        """One iteration's trace rows as their own part file (nothing when it has none)."""
        t = rec.trace
        if not t:
            return
        columns = {
            **motion_columns(
                t["t_s"] + arm_time_before_s,
                t["commanded_mm"],
                t["reported_mm"],
                t["force_n"],
                t["fresh"],
                self.contact_threshold_n,
            ),
            "policy": t["policy"].astype(np.int8),
            "update": t["update"].astype(np.int32),
        }
        assert tuple(columns) == TRACE_COLUMNS
        name = f"part-{rec.update:05d}-{int(t['t_s'][0] * 1000):09d}.parquet"
        with atomic_writer(self.run_dir.file("trace") / name) as fh:
            pq.write_table(pa.table(columns), fh)

    def save(self, checkpoint: Checkpoint) -> None:
        """The checkpoint, replacing the last one atomically."""
        state: dict[str, Any] = dict(checkpoint.model)
        state |= {
            "setpoint": checkpoint.explorer.setpoint_mm,
            "last_normal": checkpoint.explorer.last_normal,
            "policy_names": np.array(list(checkpoint.policy_steps), dtype=str),
            "policy_counts": np.array(list(checkpoint.policy_steps.values())),
            "variance_trace": np.array(checkpoint.variance_trace),
            "arm_time_s": np.array(checkpoint.arm_time_s),
            "ft_counts": np.array([checkpoint.ft_samples, checkpoint.ft_rejected]),
            "stroke_names": np.array(list(checkpoint.strokes), dtype=str),
            "stroke_counts": np.array(list(checkpoint.strokes.values()), dtype=np.int64),
            "identification_history": np.array(json.dumps(checkpoint.identification_history)),
        }
        state |= {
            f"sensing_{name}": column
            for name, column in zip(SENSING_KEYS, checkpoint.sensing.columns(), strict=True)
        }
        with atomic_writer(self.checkpoint_path) as fh:
            np.savez(fh, **state)

    def load(self, with_rgpis: bool = True) -> Checkpoint:
        """The last checkpoint saved; a damaged one (truncated, a key missing) is refused by name.
        with_rgpis: the job's model is ER-GPIS, so the R-GPIS training set must be there too."""
        path = self.checkpoint_path
        try:
            with np.load(path) as npz:
                state = {key: npz[key] for key in npz.files}
            names, counts = state.pop("policy_names"), state.pop("policy_counts")
            ft = state.pop("ft_counts", np.zeros(2, dtype=int))  # none before the spike filter
            stroke_names = state.pop("stroke_names", np.empty(0, dtype=str))  # none before them
            stroke_counts = state.pop("stroke_counts", np.empty(0, dtype=np.int64))
            history = json.loads(str(state.pop("identification_history", "[]")))
            explorer = ExplorerState(state.pop("setpoint"), state.pop("last_normal"))
            sensing = sensing_of(state)
            for name in SENSING_KEYS:
                state.pop(f"sensing_{name}", None)
            checkpoint = Checkpoint(
                model=state,
                explorer=explorer,
                policy_steps={str(k): int(v) for k, v in zip(names, counts, strict=True)},
                variance_trace=list(state.pop("variance_trace")),
                arm_time_s=float(state.pop("arm_time_s")),
                ft_samples=int(ft[0]),
                ft_rejected=int(ft[1]),
                sensing=sensing,
                strokes={str(k): int(v) for k, v in zip(stroke_names, stroke_counts, strict=True)},
                identification_history=history,
            )
            required = CHECKPOINT_MODEL_KEYS + (R_GPIS_KEYS if with_rgpis else ())
            missing = [key for key in required if key not in state]
            if missing:
                raise KeyError(missing[0])
            checkpoint.updates  # noqa: B018 - an unreadable count fails here, not in the resume
        except FileNotFoundError:
            raise MetrologyError(f"{path}: no checkpoint to resume from") from None
        except KeyError as exc:
            raise MetrologyError(
                f"{path}: damaged checkpoint (no {exc.args[0]!r} array); it cannot be resumed: "
                "run the job again"
            ) from None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise MetrologyError(
                f"{path}: damaged checkpoint ({type(exc).__name__}: {exc}); it cannot be "
                "resumed: run the job again"
            ) from None
        return checkpoint

    def drop_parts_from(self, update: int) -> int:
        """Remove the trace parts of updates >= `update` (written after the checkpoint a resume
        starts from: they would be recorded twice); how many there were."""
        parts = [
            p
            for p in self.run_dir.file("trace").glob("part-*.parquet")
            if int(p.name.split("-")[1]) >= update
        ]
        for p in parts:
            p.unlink()
        return len(parts)

    def merge_trace(self) -> None:
        """trace.parquet: every part's rows in time order."""
        parts = sorted(self.run_dir.file("trace").glob("part-*.parquet"))
        if not parts:
            return
        table = pa.concat_tables([pq.read_table(p) for p in parts]).sort_by("t_s")
        with atomic_writer(self.run_dir.file("trace.parquet")) as fh:
            pq.write_table(table, fh)  # streamed: no copy of the file in memory first

    def drop_trace_parts(self) -> None:
        """After a complete run trace.parquet holds every row; the per-update parts go."""
        if self.run_dir.file("trace.parquet").exists():
            shutil.rmtree(self.run_dir.file("trace"), ignore_errors=True)
