"""Drivers and the trials of lost ones: a driver's identity (host, pid, process start time),
whether it still lives, and recover, which fails the RUNNING trials of drivers that are gone
and re-enqueues their parameters exactly once."""

from __future__ import annotations

import os
import socket
from datetime import datetime
from pathlib import Path

from orchestrator.search.storage import (
    ATTR_DRIVER,
    ATTR_RETRY_OF,
    _no_experimental_warnings,
    _requeue,
)

OWNERLESS_S = 10
"""A RUNNING trial with no driver recorded this long after it started was asked by a driver
killed between ask() and its next write (which takes milliseconds)."""


def _proc_stat(pid: int) -> tuple[str, str] | None:
    """(state, start time in clock ticks) of a process, from /proc; None if it has no entry."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return fields[0], fields[19]


def driver_id() -> str:
    """host:pid:start-ticks; the start time keeps a recycled pid from passing for alive."""
    pid = os.getpid()
    stat = _proc_stat(pid)
    return f"{socket.gethostname()}:{pid}:{stat[1] if stat else ''}"


def driver_alive(driver: str) -> bool | None:
    """Whether the driver's process lives; None for another host's (heartbeats decide there)."""
    host, pid, started = driver.rsplit(":", 2)
    if host != socket.gethostname():
        return None
    stat = _proc_stat(int(pid))
    if stat is not None:
        return stat[0] != "Z" and (not started or stat[1] == started)  # a zombie is dead
    if Path("/proc/self/stat").exists():
        return False
    try:  # no /proc (macOS): the pid alone
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def _tell_failed(study, number: int) -> bool:
    """Fails a RUNNING trial; False when another driver finished or failed it first."""
    from optuna.exceptions import UpdateFinishedTrialError
    from optuna.trial import TrialState

    try:
        study.tell(number, state=TrialState.FAIL)
    except (ValueError, UpdateFinishedTrialError):
        return False
    return True


def _lost(trial, me: str, now: datetime) -> bool:
    owner = trial.user_attrs.get(ATTR_DRIVER)
    if owner == me:
        return False
    if owner:
        return driver_alive(owner) is False
    return (now - trial.datetime_start).total_seconds() > OWNERLESS_S


def recover(study, me: str) -> list[int]:
    """Fails the RUNNING trials of lost drivers and re-enqueues their parameters (each exactly
    once: only the driver whose FAIL lands requeues). Returns their numbers."""
    from optuna.storages import fail_stale_trials
    from optuna.trial import TrialState

    now = datetime.now()
    running = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    lost = []
    for t in running:
        if _lost(t, me, now) and _tell_failed(study, t.number):
            _requeue(study, t)
            lost.append(t.number)
    with _no_experimental_warnings():
        fail_stale_trials(study)  # other hosts' drivers: no heartbeat for STALE_S; requeues too
    waiting = study.get_trials(deepcopy=False, states=(TrialState.WAITING,))
    requeued = {t.user_attrs.get(ATTR_RETRY_OF) for t in waiting}
    lost += [t.number for t in running if t.number in requeued and t.number not in lost]
    return sorted(lost)
