"""The live progress bar: trials done (of the whole sweep), failed, elapsed and ETA; in a study,
a bar of the whole study above it (each trial that two sweeps share counted once, which sweep
of how many runs now). Where stderr is no terminal (a log file, a scheduler), a plain line
instead, at most every LOG_EVERY_S seconds and at the end."""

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


def _progress(console: Console | None) -> Progress:
    return Progress(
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


def _task(bar: Progress, task_id):
    """A task by its id (rich's list of tasks shrinks as sweeps' tasks are removed)."""
    return next(t for t in bar.tasks if t.id == task_id)


def _counts(task) -> str:
    return f"{task.completed:.0f} of {task.total:.0f} trials ({task.fields['failed']} failed)"


class _Lines:
    """The plain-line clock: whether a line is due, and the seconds since the start. The last
    line is printed once: the count that completes the sweep, a recount of it (the next round's)
    and the end would each print it again."""

    def __init__(self) -> None:
        self.start = self.last = time.monotonic()
        self.printed: tuple | None = None

    def due(self, counts: tuple, finished: bool) -> bool:
        if finished:
            return counts != self.printed
        return time.monotonic() - self.last >= LOG_EVERY_S

    def elapsed(self, counts: tuple) -> float:
        self.last, self.printed = time.monotonic(), counts
        return self.last - self.start


def _key(task) -> tuple:
    return task.completed, task.fields["failed"]


class StudyProgress:
    """The study's bar: its distinct trials done of all, failed, and an ETA from this
    invocation's pace (rich measures speed from the updates, and the first count, trials found
    finished, is no pace). Each sweep's SweepProgress draws its own bar below it and reports
    here; in plain lines, only the study prints, naming the running sweep."""

    def __init__(self, name: str, total: int, sweeps: int, console: Console | None = None):
        self.bar = _progress(console)
        self._task = self.bar.add_task(f"study {name}", total=total, failed=0, note="")
        self.plain = not self.bar.console.is_terminal
        self._sweeps, self._lines = sweeps, _Lines()
        self._before = self._failed_before = self._failed_here = 0
        self._sweep = None

    def __enter__(self) -> StudyProgress:
        if not self.plain:
            self.bar.start()
        return self

    def __exit__(self, *exc) -> None:
        if self.plain:
            if self._lines.due(_key(_task(self.bar, self._task)), finished=True):
                self._line()
        else:
            self.bar.stop()

    def begin(self, index: int, name: str, done_elsewhere: int) -> None:
        """Sweep `index` (from 0) starts; `done_elsewhere`: the study's trials outside it that
        are finished."""
        self._before = done_elsewhere
        self._failed_before += self._failed_here
        self._failed_here = 0
        note = f"sweep {index + 1} of {self._sweeps}: {name}"
        self.bar.update(self._task, completed=done_elsewhere, note=note)

    def update(self, sweep_task, done_here: int, failed_here: int) -> None:
        """The running sweep's counts (its trials done or failed, and failed alone)."""
        self._sweep, self._failed_here = sweep_task, failed_here
        failed = self._failed_before + failed_here
        self.bar.update(self._task, completed=self._before + done_here, failed=failed)
        task = _task(self.bar, self._task)
        if self.plain and self._lines.due(_key(task), task.completed >= task.total):
            self._line()

    def _line(self) -> None:
        task = _task(self.bar, self._task)
        eta = task.time_remaining
        text = f"{task.description}: {_counts(task)}, {self._lines.elapsed(_key(task)):.0f} s"
        text += f", ETA {eta:.0f} s" if eta is not None else ""
        if self._sweep is not None:
            text += f"; {task.fields['note']}, {_counts(self._sweep)}"
        self.bar.console.print(text, highlight=False, soft_wrap=True)


class SweepProgress:
    """A context manager around one rich task; counts include trials finished before this run,
    while the ETA comes from this run's pace only (rich measures speed from the updates). In a
    study its task sits on the study's bar, below the study's own."""

    def __init__(
        self,
        name: str,
        total: int,
        console: Console | None = None,
        study: StudyProgress | None = None,
    ) -> None:
        self._study = study
        self._bar = study.bar if study else _progress(console)
        self._task = self._bar.add_task(name, total=total, failed=0, note="")
        self._plain = study.plain if study else not self._bar.console.is_terminal
        self._lines = _Lines()

    def __enter__(self) -> SweepProgress:
        if not self._plain and self._study is None:
            self._bar.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._study is not None:
            self._bar.remove_task(self._task)  # the next sweep's bar takes its place
        elif self._plain:
            if self._lines.due(_key(_task(self._bar, self._task)), finished=True):
                self._line()
        else:
            self._bar.stop()

    def set(self, done: int, failed: int, note: str = "") -> None:
        self._bar.update(self._task, completed=done + failed, failed=failed, note=note)
        self._tick()

    def advance(self, failed: bool) -> None:
        fields = _task(self._bar, self._task).fields
        self._bar.update(self._task, advance=1, failed=fields["failed"] + int(failed))
        self._tick()

    def _tick(self) -> None:
        task = _task(self._bar, self._task)
        if self._study is not None:
            self._study.update(task, int(task.completed), task.fields["failed"])
        elif self._plain and self._lines.due(_key(task), task.completed >= task.total):
            self._line()

    def _line(self) -> None:
        task = _task(self._bar, self._task)
        note = f", {task.fields['note']}" if task.fields["note"] else ""
        self._bar.console.print(
            f"{task.description}: {_counts(task)}, {self._lines.elapsed(_key(task)):.0f} s{note}",
            highlight=False,
            soft_wrap=True,
        )
