"""The live progress bar: trials done (of the whole sweep), failed, elapsed and ETA; where
stderr is no terminal (a log file, a scheduler), a plain line instead, at most every
LOG_EVERY_S seconds and at the end."""

from __future__ import annotations

import time

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

LOG_EVERY_S = 10.0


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
        self._plain = not self._bar.console.is_terminal
        self._start = self._last_line = time.monotonic()

    def __enter__(self) -> SweepProgress:
        if not self._plain:
            self._bar.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._plain:
            self._line()
        else:
            self._bar.stop()

    def set(self, done: int, failed: int, note: str = "") -> None:
        self._bar.update(self._task, completed=done + failed, failed=failed, note=note)
        self._tick()

    def advance(self, failed: bool) -> None:
        fields = self._bar.tasks[0].fields
        self._bar.update(self._task, advance=1, failed=fields["failed"] + int(failed))
        self._tick()

    def _tick(self) -> None:
        task = self._bar.tasks[0]
        if self._plain and (
            task.completed >= task.total or time.monotonic() - self._last_line >= LOG_EVERY_S
        ):
            self._line()

    def _line(self) -> None:
        task, now = self._bar.tasks[0], time.monotonic()
        self._last_line = now
        note = f", {task.fields['note']}" if task.fields["note"] else ""
        self._bar.console.print(
            f"{task.description}: {task.completed:.0f} of {task.total:.0f} trials "
            f"({task.fields['failed']} failed), {now - self._start:.0f} s{note}",
            highlight=False,
        )
