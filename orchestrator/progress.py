"""The live progress bar: trials done (of the whole sweep), failed, elapsed and ETA."""

from __future__ import annotations

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


class SweepProgress:
    """A context manager around one rich task; counts include trials finished before this run,
    while the ETA comes from this run's pace only (rich measures speed from the updates)."""

    def __init__(self, name: str, total: int, console: Console | None = None) -> None:
        self._bar = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("[red]{task.fields[failed]} failed"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[note]}"),
            console=console or Console(stderr=True),
        )
        self._task = self._bar.add_task(name, total=total, failed=0, note="")

    def __enter__(self) -> SweepProgress:
        self._bar.start()
        return self

    def __exit__(self, *exc) -> None:
        self._bar.stop()

    def set(self, done: int, failed: int, note: str = "") -> None:
        self._bar.update(self._task, completed=done + failed, failed=failed, note=note)

    def advance(self, failed: bool) -> None:
        fields = self._bar.tasks[0].fields
        self._bar.update(self._task, advance=1, failed=fields["failed"] + int(failed))
