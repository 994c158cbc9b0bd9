"""What a run shows while it goes, on stderr: a progress bar of the exploration on a terminal,
plain lines elsewhere (a log, a pipe, CI), and each stage after it as it starts."""

from __future__ import annotations

import sys
import time
from types import TracebackType

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

PLAIN_LINES = 10  # a non-terminal gets about this many lines over an exploration


def _words(contacts: int, policy: str, variance: float, arm_time_s: float) -> str:
    return (
        f"{contacts} contacts, policy {policy}, uncertainty at the probe {variance:.2e}, "
        f"arm time {arm_time_s:.0f} s"
    )


class ExplorationProgress:
    """The exploration's progress: updates done of the budget, contacts, the planner's policy,
    the uncertainty at the probe (σ²_E) and the arm time, with the time left; a rich bar on a
    terminal, a plain line every tenth of the budget elsewhere; nothing when disabled."""

    def __init__(self, enabled: bool, budget: int, done: int, label: str = "exploring"):
        self.enabled, self.budget, self.done, self.label = enabled, budget, done, label
        self._progress: Progress | None = None
        self._plain = enabled and not sys.stderr.isatty()
        self._every = max(1, budget // PLAIN_LINES)
        self._started = time.perf_counter()

    def __enter__(self) -> ExplorationProgress:
        if self.enabled and not self._plain:
            self._progress = Progress(
                TextColumn(self.label.replace("[", "\\[")),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("updates · {task.fields[info]}"),
                TimeElapsedColumn(),
                TextColumn("elapsed, about"),
                TimeRemainingColumn(),
                TextColumn("left"),
                console=Console(stderr=True),
                transient=False,
            )
            self._progress.__enter__()
            self._task = self._progress.add_task(
                "updates", total=self.budget, completed=self.done, info=""
            )
        elif self._plain:
            print(f"{self.label}: {self.done} of {self.budget} updates done", file=sys.stderr)
        return self

    def update(
        self, updates: int, contacts: int, policy: str, variance: float, arm_time_s: float
    ) -> None:
        """Show the progress after an update."""
        info = _words(contacts, policy, variance, arm_time_s)
        if self._progress is not None:
            self._progress.update(self._task, completed=updates, info=info)
        elif self._plain and (updates % self._every == 0 or updates == self.budget):
            elapsed = time.perf_counter() - self._started
            rate = elapsed / max(updates - self.done, 1)
            left = rate * (self.budget - updates)
            when = f"{left:.0f} s" if left < 120 else f"{left / 60:.0f} min"
            print(
                f"{self.label}: {updates} of {self.budget} updates, {info}; about {when} left",
                file=sys.stderr,
                flush=True,
            )

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._progress is not None:
            self._progress.__exit__(kind, exc, tb)


def stage(enabled: bool, text: str) -> None:
    """A stage of the run after the exploration, said on stderr as it starts (no silent minute
    after the last update)."""
    if enabled:
        print(f"{text} …", file=sys.stderr, flush=True)
