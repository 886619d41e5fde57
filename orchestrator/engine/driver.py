"""What every driver, sweep or search, does the same way: who it is and whether another driver
still lives, the heartbeat that says it does, how often it looks again at work others hold,
MLflow writes batched to the store's per-call limits, the resolved-spec record, the end of a
lost driver's parent run, an orderly stop on SIGINT or SIGTERM, and opening a store whose fresh database
another driver is creating the schema of.

A driver on this host is alive while its process is (checked by pid and, where recorded, by
the process start time, so a recycled pid does not pass); one on another host is alive while
its heartbeat is younger than STALE_S. Assumes drivers' clocks agree to well within STALE_S.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import TypeVar

from workers.spec import TrialSpec

HEARTBEAT_S = 10
"""Seconds between a driver's heartbeats (whole seconds: Optuna's storage takes an int)."""
STALE_S = 60
"""A driver whose last heartbeat is older than this is lost."""
POLL_S = 2.0
"""How often to look again while other live drivers hold the work still missing."""
PARAMS_PER_CALL = 100
"""MLflow's log_batch limit on params per call."""
ENTRIES_PER_CALL = 1000
"""MLflow's log_batch limit on entries per call."""
TAG_ENDED = "anchorsweep.ended"
"""Why a parent run was ended by a driver other than its own."""
SCHEMA_TRIES = 4
"""Attempts at opening a store while another driver creates its schema (waits 0.5, 1.5, 2.5 s)."""

T = TypeVar("T")


def proc_stat(pid: int) -> tuple[str, str] | None:
    """(state, start time in clock ticks) of a process, from /proc; None if it has no entry."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return fields[0], fields[19]


def driver_id() -> str:
    """host:pid:start-ticks of this process."""
    pid = os.getpid()
    stat = proc_stat(pid)
    return f"{socket.gethostname()}:{pid}:{stat[1] if stat else ''}"


def process_alive(host: str | None, pid: int, started: str = "") -> bool | None:
    """Whether the process lives; None where it cannot be checked from here (another host's,
    or no pid recorded): heartbeats decide there."""
    if host != socket.gethostname() or pid < 1:
        return None
    stat = proc_stat(pid)
    if stat is not None:
        return stat[0] != "Z" and (not started or stat[1] == started)  # a zombie is dead
    if Path("/proc/self/stat").exists():
        return False
    try:  # no /proc (macOS): the pid alone
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def driver_alive(driver: str) -> bool | None:
    """process_alive for a driver_id."""
    host, pid, started = driver.rsplit(":", 2)
    return process_alive(host, int(pid), started)


class Heartbeat:
    """A daemon thread that calls beat(target) for each of targets() every HEARTBEAT_S until
    stopped. A beat that raises is skipped: a missed beat must not kill the driver, and
    STALE_S leaves room for several."""

    def __init__(
        self, name: str, beat: Callable[[object], object], targets: Callable[[], Iterable]
    ):
        self._beat, self._targets = beat, targets
        self._stop = threading.Event()
        threading.Thread(target=self._run, name=name, daemon=True).start()

    def _run(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            for target in list(self._targets()):
                try:
                    self._beat(target)
                except Exception:  # noqa: BLE001 - see the class docstring
                    pass

    def stop(self) -> None:
        self._stop.set()


def stamp() -> str:
    """Now, as parent run names carry it."""
    return datetime.now().strftime("%Y-%m-%d %H:%M:%S")


def log_params(client, run_id: str, params: Mapping[str, object]) -> None:
    """Every param, as text, in as many log_batch calls as MLflow's limit needs."""
    # mlflow takes seconds to import; commands that never log (expand, plan) do not pay it.
    from mlflow.entities import Param

    entries = [Param(k, str(v)) for k, v in params.items()]
    for i in range(0, len(entries), PARAMS_PER_CALL):
        client.log_batch(run_id, params=entries[i : i + PARAMS_PER_CALL])


def log_metrics(client, run_id: str, metrics: Sequence, tags: Sequence = ()) -> None:
    """mlflow Metric entries in as many log_batch calls as MLflow's limit needs; the tags go
    with the first."""
    for i in range(0, len(metrics), ENTRIES_PER_CALL):
        batch = metrics[i : i + ENTRIES_PER_CALL]
        client.log_batch(run_id, metrics=batch, tags=list(tags) if i == 0 else [])


def log_specs(client, run_id: str, specs: Iterable[TrialSpec], name: str) -> None:
    """The resolved specs as a JSON-lines artifact, one {"trial_id", **fields} object a line:
    what a rerun needs to reproduce the trials, written before they run."""
    lines = (json.dumps({"trial_id": s.trial_id, **s.model_dump(mode="json")}) for s in specs)
    client.log_text(run_id, "".join(line + "\n" for line in lines), name)


def end_lost_run(client, run_id: str) -> None:
    """Ends the parent run of a driver known to be lost."""
    client.set_tag(run_id, TAG_ENDED, "driver lost")
    client.set_terminated(run_id, "FAILED")


WAIT_S = 0.5
"""Longest a driver waits on Ray, or sleeps, before it looks whether a stop was asked."""
LOG_GRACE_S = 2.0
"""How long after a stop a driver goes on logging results it already has (a cohort that just
ended): each one logged is kept, and logging a cohort takes longer than a container's grace
period leaves (`docker stop` kills at 10 s) only under heavy load."""
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _Stop:
    """The stop asked of this process by a signal, if any, and when (set on the main thread
    only)."""

    asked: int | None = None
    at: float = 0.0
    """time.monotonic() of the first signal."""


def _ask_stop(signum, frame) -> None:
    if _Stop.asked is not None:  # asked twice: stop now, wherever the driver is
        raise KeyboardInterrupt
    _Stop.asked, _Stop.at = signum, time.monotonic()


def stopping() -> bool:
    """Whether a stop was asked: nothing new (a claim, a cohort, a run) starts once it was."""
    return _Stop.asked is not None


def checkpoint(grace_s: float = 0.0) -> None:
    """Raises KeyboardInterrupt if a stop was asked (more than grace_s ago): drivers call this
    between steps, so an interrupt never lands inside a store write or a claim."""
    if stopping() and time.monotonic() - _Stop.at >= grace_s:
        raise KeyboardInterrupt


def pause(seconds: float) -> None:
    """time.sleep that a stop ends within WAIT_S."""
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        checkpoint()
        time.sleep(min(left, WAIT_S))
    checkpoint()


def wait_one(ray, refs: list, grace_s: float = 0.0):
    """The first of `refs` to finish (ray.wait), looking every WAIT_S whether a stop was asked.
    Once one was, it waits no more: a task already finished is still returned within grace_s
    of the stop, for its results to be logged."""
    while True:
        ready, _ = ray.wait(refs, num_returns=1, timeout=0 if stopping() else WAIT_S)
        checkpoint(grace_s if ready else 0.0)
        if ready:
            return ready[0]


def release_unwound(e: BaseException) -> None:
    """Drops the locals of the frames an interrupt unwound, before the driver ends its runs.
    A second signal stops the driver wherever it is, and one inside a read of a SQLite store
    leaves that read's statement open, and with it a lock that fails every write for as long as
    the traceback keeps the cursor alive: the orderly end would wait on it and fail."""
    traceback.clear_frames(e.__traceback__)


@contextmanager
def orderly_stop() -> Iterator[None]:
    """While inside, SIGINT (Ctrl-C) and SIGTERM (a cluster scheduler, `docker stop`) ask the
    driver to stop: it starts nothing new, raises KeyboardInterrupt at its next checkpoint,
    between steps (after up to LOG_GRACE_S more of logging results it has), and ends in order
    (claims released, runs ended KILLED); a second signal stops it at once. Signals reach only
    the main thread, so elsewhere this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _ask_stop) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        _Stop.asked = None


def _stop_now(signum, frame) -> None:
    raise KeyboardInterrupt


@contextmanager
def stop_at_once() -> Iterator[None]:
    """While inside, SIGINT and SIGTERM raise KeyboardInterrupt at once, for a step that may take
    minutes and holds nothing to end in order (ray.init: a local cluster starting, a remote one
    connecting); a stop asked before raises at its start. On the way out the handlers from
    before are put back, over those ray.init installs (which exit at once)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    checkpoint()
    previous = {s: signal.signal(s, _stop_now) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            if handler is not None:  # None: a handler not installed from Python
                signal.signal(s, handler)


def with_installed_driver(url: str) -> str:
    """A database URL with the installed PostgreSQL driver named: 'postgresql://' means
    SQLAlchemy's default driver, which may not be the one installed (psycopg2)."""
    return (
        "postgresql+psycopg2://" + url.removeprefix("postgresql://")
        if url.startswith("postgresql://")
        else url
    )


def _lost_schema_race(e: BaseException) -> bool:
    """A CREATE of a schema object that another connection created meanwhile: SQLAlchemy's
    IntegrityError (PostgreSQL's unique pg_type name) or ProgrammingError (table exists), raw
    or wrapped in an MlflowException."""
    from sqlalchemy.exc import IntegrityError, ProgrammingError

    return any(isinstance(x, (IntegrityError, ProgrammingError)) for x in (e, e.__cause__))


def open_once_created(open_: Callable[[], T]) -> T:
    """open_(), tried again when it lost the race to create a fresh database's schema: two
    drivers starting together both find no tables, one wins the CREATE and the other fails
    (its transaction rolled back); a moment later the schema is simply there."""
    for attempt in range(SCHEMA_TRIES - 1):
        try:
            return open_()
        except Exception as e:
            if not _lost_schema_race(e):
                raise
            time.sleep(0.5 + attempt)
    return open_()
