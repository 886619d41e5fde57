"""Faults of the store during a run: a full disk, a store or file system turned read-only, a
database or server gone. They are told apart from bugs so that a run they end says so in one
line, with what the store kept, and exits with its own code (orchestrator.cli), its traceback
in a log file: every trial FINISHED before the fault is kept, and rerunning resumes.

A fault that passes on its own (the database restarting or failing over, a dropped
connection, a network blip, a locked SQLite file) is ridden out: every store call is retried
with backoff for up to RETRY_S (Outage), and only an outage longer than that ends the run.
"""

from __future__ import annotations

import errno
import functools
import logging
import os
import re
import sqlite3
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar

from orchestrator.engine.redaction import redact

T = TypeVar("T")

RETRY_S = 30.0
"""How long a store that is unreachable is retried before the run ends: a PostgreSQL restart
or failover takes seconds, a network blip less."""
BACKOFF_S = (0.25, 0.5, 1.0, 2.0, 4.0)
"""Waits between tries of one store call (the last one repeated)."""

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
)
"""What an error's text says of a store that will not come back by itself, where no errno
does: SQLite's messages, as MLflow passes them on (wrapped in an MlflowException)."""
UNREACHABLE = "the store is unreachable"
_PASSING_TEXTS = (
    "the database system is shutting down",
    "the database system is starting up",
    "the database system is in recovery mode",
    "terminating connection due to administrator command",
    "could not connect to server",
    "server closed the connection",
    "connection already closed",
    "connection refused",
    "database is locked",
    "max retries exceeded",
)
"""PostgreSQL's, SQLite's and the HTTP client's words for a store that is away for now, for
errors that reach here as text only (an MlflowException that kept no cause)."""
_WRAPPED_TYPE = re.compile(r"^\((?:psycopg2|psycopg|pymysql|MySQLdb|sqlalchemy)[\w.]*\.(\w+)\)")
"""The driver's exception type that MLflow and SQLAlchemy write at the head of a message:
'(psycopg2.OperationalError) connection to server ...'."""
_PASSING_TYPE_NAMES = frozenset(
    {"OperationalError", "InterfaceError", "DisconnectionError", "AdminShutdown",
     "CannotConnectNow", "ConnectionException", "ConnectionFailure"}
)  # fmt: skip
"""The names of _passing_types() and of psycopg2's subclasses of them, as a message names them
(SQLite's are left out: its OperationalError is also every bad statement's)."""


def _passing_types() -> tuple[type, ...]:
    """The exception types of a connection lost or refused: SQLAlchemy's (which wrap every
    driver's), psycopg2's own OperationalError family (AdminShutdown, CannotConnectNow, ...)
    and InterfaceError, and the HTTP client's. Imported here: a command that opens no store
    does not load them."""
    import psycopg2
    import requests
    from sqlalchemy import exc

    return (
        exc.OperationalError, exc.InterfaceError, exc.DisconnectionError,
        psycopg2.OperationalError, psycopg2.InterfaceError, requests.ConnectionError,
    )  # fmt: skip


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


def _lasting(x: BaseException, text: str) -> str | None:
    """What `x` says of a store that will not come back by itself (a full disk, ...)."""
    words = _ERRNOS.get(x.errno) if isinstance(x, OSError) else None
    return words or next((w for key, w in _TEXTS if key in text.lower()), None)


def _passing(x: BaseException, text: str) -> bool:
    """Whether `x` is a store away for now, by its type, the type its message names, or its
    words. SQLite's OperationalError is also every bad statement's, so it counts only where it
    says the file is locked."""
    if isinstance(x, sqlite3.OperationalError):
        return "database is locked" in text.lower()
    wrapped = _WRAPPED_TYPE.match(text)
    if wrapped and wrapped[1] in _PASSING_TYPE_NAMES:
        return True
    if isinstance(x, _passing_types()) and not isinstance(getattr(x, "orig", None), sqlite3.Error):
        return True
    return any(key in text.lower() for key in _PASSING_TEXTS)


def _classify(e: BaseException) -> tuple[str, bool] | None:
    """(what failed, in a few words and the error's own first line; whether it may pass by
    itself) for the store's fault that `e` is or was raised from, else None. A lasting fault
    anywhere in the chain outranks a passing one: a full disk is not retried."""
    found = None
    for x in _chain(e):
        text = str(x).strip()
        first = redact(text.splitlines()[0] if text else type(x).__name__)[:160]
        words = _lasting(x, text)
        if words:
            return f"{words} ({first})", False
        if found is None and _passing(x, text):
            found = (f"{UNREACHABLE} ({first})", True)
    return found


def store_fault(e: BaseException) -> str | None:
    """The store's fault that `e` is or was raised from, in a few words and the error's own
    first line; None where it is none (a bug keeps its traceback)."""
    found = _classify(e)
    return found and found[0]


def passes(e: BaseException) -> bool:
    """Whether `e` is a fault of the store that may pass by itself (worth retrying)."""
    found = _classify(e)
    return bool(found and found[1])


_log = logging.getLogger(__name__)


class Outage:
    """When one store stopped answering, shared by every call made on it. A call that fails
    for a store away for now is tried again with backoff until the store has been away for
    RETRY_S; once one call has waited that long, every later call tries once until the store
    answers again, so that ending the run (what was kept, the claims, the parent run) takes
    seconds rather than a window for each call."""

    def __init__(self) -> None:
        self.since: float | None = None
        """time.monotonic() of the first failure since the store last answered."""

    def call(self, fn: Callable[..., T], *args, **kwargs) -> T:
        """fn(*args, **kwargs), ridden out as the class says; any other error at once."""
        waits = iter(BACKOFF_S)
        while True:
            try:
                result = fn(*args, **kwargs)
            except Exception as e:
                now = time.monotonic()
                if not passes(e):
                    raise
                if self.since is None:
                    self.since = now
                    _log.warning("%s; retrying for up to %.0f s", store_fault(e), RETRY_S)
                left = self.since + RETRY_S - now
                if left <= 0:
                    raise
                time.sleep(min(next(waits, BACKOFF_S[-1]), left))
            else:
                self.since = None
                return result


class RidingClient:
    """An MlflowClient whose every call rides out a store away for now (Outage); `ride` does
    the same for a call that goes around the client (a batch UPDATE on its database)."""

    def __init__(self, client, outage: Outage) -> None:
        self.client, self.outage = client, outage

    @classmethod
    def open(cls, make: Callable[[], object]) -> RidingClient:
        """The client make() returns, itself made riding out the store's absence."""
        outage = Outage()
        return cls(outage.call(make), outage)

    def ride(self, fn: Callable[..., T], *args, **kwargs) -> T:
        return self.outage.call(fn, *args, **kwargs)

    def __getattr__(self, name: str):
        attr = getattr(self.client, name)
        if name.startswith("_") or not callable(attr):
            return attr
        return functools.partial(self.outage.call, attr)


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


def write_log(e: BaseException) -> str:
    """Writes the traceback of `e` to a log file in the temporary folder; says where, or why
    there is none (that folder may sit on the full disk)."""
    try:
        fd, path = tempfile.mkstemp(prefix="anchorsweep-fault-", suffix=".log")
        with os.fdopen(fd, "w") as f:
            f.write(redact("".join(traceback.format_exception(e))))
    except OSError:
        return "no room for its traceback: rerun with --debug to see it"
    return f"traceback in {path}"


def add_debug_flag(parser) -> None:
    """`--debug` on an argparse parser of a command that faults end (orchestrator.cli.main)."""
    parser.add_argument(
        "--debug", action="store_true", help="print the traceback of a store's fault on stderr"
    )
