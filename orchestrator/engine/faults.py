"""Faults of the store during a run: a full disk, a store or file system turned read-only, a
database or server gone. They are told apart from bugs so that a run they end says so in one
line, with what the store kept, and exits with its own code (orchestrator.cli), its traceback
in a log file: every trial FINISHED before the fault is kept, and rerunning resumes.
"""

from __future__ import annotations

import errno
import os
import tempfile
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from orchestrator.engine.tracking import Store, trial_runs

_ERRNOS = {
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is used up",
    errno.EROFS: "the file system turned read-only",
    errno.EIO: "the disk failed",
}
"""What an OSError's errno says of the store."""
_TEXTS = (
    ("database or disk is full", "the disk is full"),
    ("no space left on device", "the disk is full"),
    ("readonly database", "the store turned read-only"),
    ("read-only file system", "the file system turned read-only"),
    ("disk i/o error", "the disk failed"),
    ("unable to open database file", "the database is gone"),
    ("no such table", "the database is gone"),
    ("could not connect to server", "the database is gone"),
    ("server closed the connection", "the database is gone"),
    ("connection refused", "the store is gone"),
    ("max retries exceeded", "the tracking server is gone"),
)
"""What an error's text says of the store, where no errno does: SQLite's, PostgreSQL's and
the HTTP client's messages, as MLflow passes them on (wrapped in an MlflowException)."""


class StoreFault(Exception):
    """A run ended by its store: `fault` says what failed, `kept` what the store holds."""

    def __init__(self, fault: str, kept: str) -> None:
        super().__init__(f"{fault}; {kept}; rerun to resume once it is fixed")


def _chain(e: BaseException) -> list[BaseException]:
    """e and the exceptions it was raised from or during, outermost first."""
    out: list[BaseException] = []
    while e is not None and all(e is not x for x in out):
        out.append(e)
        e = e.__cause__ or e.__context__
    return out


def store_fault(e: BaseException) -> str | None:
    """The store's fault that `e` is or was raised from, in a few words and the error's own
    first line; None where it is none (a bug keeps its traceback)."""
    for x in _chain(e):
        text = str(x).strip()
        words = _ERRNOS.get(x.errno) if isinstance(x, OSError) else None
        words = words or next((w for key, w in _TEXTS if key in text.lower()), None)
        if words:
            first = text.splitlines()[0] if text else type(x).__name__
            return f"{words} ({first[:160]})"
    return None


@contextmanager
def store_faults(kept: Callable[[], str]) -> Iterator[None]:
    """Turns a fault of the store raised inside into a StoreFault that says it and `kept()`;
    a StoreFault from further in (a study's sweep) passes as it is, and any other error too."""
    try:
        yield
    except StoreFault:
        raise
    except Exception as e:
        fault = store_fault(e)
        if fault is None:
            raise
        raise StoreFault(fault, kept()) from e


def kept(store: Store | None, ids: set[str], logged: int | None = None) -> str:
    """What the store keeps of trials `ids` after a fault: those FINISHED, read back where the
    store still reads, else the `logged` ones this invocation finished, where it counted."""
    try:
        logged = len(ids & {r.trial_id for r in trial_runs(store) if r.status == "FINISHED"})
    except Exception:  # noqa: BLE001 - the store may be gone altogether (or never opened)
        if logged is None:
            return "every trial FINISHED before it is kept"
    return f"{logged} trials FINISHED and kept"


def write_log(e: BaseException) -> str:
    """Writes the traceback of `e` to a log file in the temporary folder; says where, or why
    there is none (that folder may sit on the full disk)."""
    try:
        fd, path = tempfile.mkstemp(prefix="anchorsweep-fault-", suffix=".log")
        with os.fdopen(fd, "w") as f:
            traceback.print_exception(e, file=f)
    except OSError:
        return "no room for its traceback: rerun with --debug to see it"
    return f"traceback in {path}"


def add_debug_flag(parser) -> None:
    """`--debug` on an argparse parser of a command that faults end (orchestrator.cli.main)."""
    parser.add_argument(
        "--debug", action="store_true", help="print the traceback of a store's fault on stderr"
    )
