"""The trials of lost drivers: recover fails the RUNNING trials of drivers that are gone
(orchestrator.engine.driver says which) and re-enqueues their parameters exactly once."""

from __future__ import annotations

from datetime import datetime

from orchestrator.engine.driver import driver_alive
from orchestrator.search.storage import (
    ATTR_DRIVER,
    ATTR_RETRY_OF,
    no_experimental_warnings,
    requeue,
)

OWNERLESS_S = 10
"""A RUNNING trial with no driver recorded this long after it started was asked by a driver
killed between ask() and its next write (which takes milliseconds)."""


def tell_failed(study, number: int) -> bool:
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
        if _lost(t, me, now) and tell_failed(study, t.number):
            requeue(study, t)
            lost.append(t.number)
    with no_experimental_warnings():
        fail_stale_trials(study)  # other hosts' drivers: no heartbeat for STALE_S; requeues too
    waiting = study.get_trials(deepcopy=False, states=(TrialState.WAITING,))
    requeued = {t.user_attrs.get(ATTR_RETRY_OF) for t in waiting}
    lost += [t.number for t in running if t.number in requeued and t.number not in lost]
    return sorted(lost)
