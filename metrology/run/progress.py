"""The terminal's progress bar of an exploration."""

from __future__ import annotations

from types import TracebackType

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn


class ExplorationProgress:
    """A rich progress bar of updates, contacts, policy, σ²_E at the probe and arm time (and the
    wall time); a context manager that draws nothing when disabled."""

    def __init__(self, enabled: bool, budget: int, done: int):
        self.enabled, self.budget, self.done = enabled, budget, done
        self._progress: Progress | None = None

    def __enter__(self) -> ExplorationProgress:
        if self.enabled:
            self._progress = Progress(
                TextColumn("exploring"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[info]}"),
                TimeElapsedColumn(),
                transient=False,
            )
            self._progress.__enter__()
            self._task = self._progress.add_task(
                "updates", total=self.budget, completed=self.done, info=""
            )
        return self

    def update(
        self, updates: int, contacts: int, policy: str, variance: float, arm_time_s: float
    ) -> None:
        """Show the progress after an update."""
        if self._progress is None:
            return
        info = f"contacts {contacts}  policy {policy}  σ²_E {variance:.2e}  arm {arm_time_s:.0f} s"
        self._progress.update(self._task, completed=updates, info=info)

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._progress is not None:
            self._progress.__exit__(kind, exc, tb)
