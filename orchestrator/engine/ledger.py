"""Exactly once: which trials are finished, which another live driver holds, which are stale.

The store is the ledger. A trial is claimed by creating its RUNNING child run, owned by this
invocation's parent run. A parent run is alive while it is RUNNING, its heartbeat tag is fresh
and, on this host, its driver process exists; a claim whose owner is not alive is stale (the
driver was killed) and is failed, deleted and rerun. Claims are made just before dispatch and
then checked: a driver that sees anyone else's live claim or a finished run for the same trial
drops its own. Two drivers racing for one trial may both drop it (neither proceeds twice) and
it is claimed again on a later round, after a random pause. Process liveness and the
heartbeat's timing: orchestrator.engine.driver.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from orchestrator.engine.driver import (
    STALE_S,
    Heartbeat,
    checkpoint,
    end_lost_run,
    process_alive,
    release_unwound,
)
from orchestrator.engine.tracking import (
    TAG_ROLE,
    Store,
    TrialRun,
    create_trial_run,
    discard_run,
    release_claims,
    source_tags,
    trial_runs,
    version_tags,
)
from workers.spec import TrialSpec

TAG_HOST, TAG_PID, TAG_BEAT = "anchorsweep.host", "anchorsweep.pid", "anchorsweep.heartbeat"
SWEEP_ROLE = "sweep"
"""The role of a sweep invocation's parent run."""


def _alive(run, now: float) -> bool:
    """Whether the driver of a parent run lives: RUNNING, a fresh heartbeat, and where it ran
    on this host, its process."""
    tags = run.data.tags
    if run.info.status != "RUNNING" or run.info.lifecycle_stage != "active":
        return False
    if now - float(tags.get(TAG_BEAT, 0)) > STALE_S:
        return False
    return process_alive(tags.get(TAG_HOST), int(tags.get(TAG_PID, -1))) is not False


def owner_alive(store: Store, run_id: str, now: float) -> bool:
    from mlflow.exceptions import MlflowException

    try:
        return _alive(store.client.get_run(run_id), now)
    except MlflowException:
        return False


def end_lost_parents(store: Store, role: str) -> None:
    """Ends the RUNNING parent runs of `role` in the store's experiment whose drivers are gone.
    `clean` ends those that left claims behind; this ends the rest, whose drivers died with no
    claim open (killed after releasing them, or before the first), which no trial run names."""
    runs = store.client.search_runs(
        [store.experiment_id],
        f"tags.`{TAG_ROLE}` = '{role}' and attributes.status = 'RUNNING'",
        max_results=1000,
    )
    now = time.time()
    for run in runs:
        if not _alive(run, now):
            end_lost_run(store.client, run.info.run_id)


@dataclass
class Invocation:
    """This driver's parent run, kept alive by a heartbeat thread, and the trials it claimed."""

    store: Store
    run_id: str
    claims: dict[str, str] = field(default_factory=dict)
    """trial id -> this invocation's RUNNING child run."""
    outcome: str = "FINISHED"
    """How the run ends when the body of `invocation` returns (FAILED where trials failed)."""
    _heartbeat: Heartbeat = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._heartbeat = Heartbeat("anchorsweep-heartbeat", self._beat, lambda: (self.run_id,))

    @classmethod
    def start(
        cls, store: Store, run_name: str, tags: dict[str, str], role: str = SWEEP_ROLE
    ) -> Invocation:
        own = {TAG_ROLE: role, TAG_HOST: socket.gethostname(), TAG_PID: str(os.getpid())}
        own |= {TAG_BEAT: str(time.time()), **source_tags(), **version_tags()}
        run = store.client.create_run(store.experiment_id, run_name=run_name, tags=tags | own)
        return cls(store, run.info.run_id)

    def _beat(self, run_id: str) -> None:
        self.store.client.set_tag(run_id, TAG_BEAT, str(time.time()))

    def end(self, status: str) -> None:
        """Ends the heartbeat; claims still open (an interrupt) are discarded KILLED, all at once
        (release_claims), then the run ends. They are found by their owner in the store, not by
        `claims`: a second signal inside claim() can land after a run was created and before
        this invocation knew its id."""
        self._heartbeat.stop()
        release_claims(self.store, self.run_id, "KILLED")
        self.claims.clear()
        self.store.client.set_terminated(self.run_id, status)


@contextmanager
def invocation(
    store: Store, run_name: str, tags: dict[str, str], role: str = SWEEP_ROLE
) -> Iterator[Invocation]:
    """Starts an invocation and ends its run however the body ends: with the body's `outcome`,
    FAILED on an error, KILLED on an interrupt (Ctrl-C, or SIGTERM as the driver takes it)."""
    inv = Invocation.start(store, run_name, tags, role)
    status = "KILLED"
    try:
        yield inv
        status = inv.outcome
    except KeyboardInterrupt as e:
        release_unwound(e)
        raise
    except Exception:
        status = "FAILED"
        raise
    finally:
        inv.end(status)


@dataclass(frozen=True)
class Ledger:
    finished: dict[str, TrialRun]
    """trial id -> its FINISHED run."""
    busy: frozenset[str]
    """Trials claimed by another live invocation."""
    stale: tuple[TrialRun, ...]
    """Runs that must not count: claims of lost drivers, failed or killed attempts of others."""
    dead_owners: frozenset[str]


def read_ledger(store: Store, me: str) -> Ledger:
    runs = list(trial_runs(store))
    now = time.time()
    others = {r.owner for r in runs if r.status == "RUNNING" and r.owner != me}
    alive = {o for o in others if owner_alive(store, o, now)}
    finished, busy, stale = {}, set(), []
    for r in runs:
        if r.status == "FINISHED":
            finished.setdefault(r.trial_id, r)
        elif r.owner == me:
            continue
        elif r.status == "RUNNING" and r.owner in alive:
            busy.add(r.trial_id)
        else:
            stale.append(r)
    return Ledger(finished, frozenset(busy), tuple(stale), frozenset(others - alive))


def clean(store: Store, ledger: Ledger, rerun: Iterable[str] = ()) -> None:
    """Discards lost drivers' claims and ends their parent runs; for the trials about to be
    `rerun`, also discards earlier failed attempts (kept until then, for inspection)."""
    rerun = set(rerun)
    for r in ledger.stale:
        if r.status != "RUNNING" and r.trial_id in rerun:
            discard_run(store, r.run_id)
    for owner in ledger.dead_owners:  # the owners of every stale RUNNING run
        release_claims(store, owner, "FAILED")
        run = store.client.get_run(owner)
        if run.info.status == "RUNNING":
            end_lost_run(store.client, owner)


def claim(inv: Invocation, cohort: list[TrialSpec]) -> list[TrialSpec]:
    """Claims the cohort's trials and returns those this invocation now holds alone."""
    before = read_ledger(inv.store, inv.run_id)
    # Looking first spares creating (and then dropping) runs for trials plainly taken.
    taken = before.finished.keys() | before.busy
    cohort = [s for s in cohort if s.trial_id not in taken]
    made = {}
    for spec in cohort:
        checkpoint()  # no new run once a stop was asked
        made[spec.trial_id] = create_trial_run(inv.store, spec, inv.run_id)
    after = read_ledger(inv.store, inv.run_id)
    clean(inv.store, after, made)
    held = []
    for spec in cohort:
        tid = spec.trial_id
        if tid in after.finished or tid in after.busy:
            discard_run(inv.store, made[tid])
        else:
            inv.claims[tid] = made[tid]
            held.append(spec)
    return held


def kept(store: Store | None, ids: set[str], logged: int | None = None) -> str:
    """What the store keeps of trials `ids` after a fault: those FINISHED, read back where the
    store still reads, else the `logged` ones this invocation finished, where it counted."""
    try:
        logged = len(ids & {r.trial_id for r in trial_runs(store) if r.status == "FINISHED"})
    except Exception:  # noqa: BLE001 - the store may be gone altogether (or never opened)
        if logged is None:
            return "every trial FINISHED before it is kept"
    return f"{logged} trials FINISHED and kept"
