"""One invocation: run_search opens the study, MLflow and Ray, and _Search runs the
ask-and-tell loop, asking a batch of trials sized to one cohort, dispatching their seeds
through the Ray cohort path and telling each trial as its last seed arrives, in rounds until
the study holds --trials finished trials; trials still running at an interrupt are failed and
re-enqueued."""

from __future__ import annotations

import sys
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.engine.cluster import ray_cluster
from orchestrator.engine.cohorts import plan_cohorts
from orchestrator.engine.dispatch import TrialFailure, run_cohorts
from orchestrator.engine.driver import POLL_S, Heartbeat, checkpoint, driver_id, pause
from orchestrator.engine.faults import store_faults
from orchestrator.engine.progress import SweepProgress
from orchestrator.engine.redaction import redact
from orchestrator.engine.tracking import open_store
from orchestrator.search.drivers import recover, tell_failed
from orchestrator.search.options import SearchOptions
from orchestrator.search.report import BudgetRow, write_search_report
from orchestrator.search.runs import (
    create_trial_run,
    end_trial_run,
    finish_trial_run,
    reconcile_runs,
    search_view,
    start_parent,
)
from orchestrator.search.space import Split
from orchestrator.search.storage import (
    ATTR_DRIVER,
    ATTR_ERROR,
    ATTR_PER_SEED,
    ATTR_RUN,
    METRIC_KEYS,
    count_trials,
    open_storage,
    open_study,
    requeue,
)
from workers.cohort import cohort_capacity

HELD = ("COMPLETE", "RUNNING")
"""States that count towards --trials while a round asks (RUNNING ones may still fail)."""


@dataclass
class _Pending:
    """An asked trial waiting for its seeds' results."""

    trial: Any
    storage_id: int
    split: Split
    specs: list
    run_id: str
    results: dict[str, dict[str, float]] = field(default_factory=dict)


def _seed_cache(study) -> dict[str, dict[str, float]]:
    """trial_id -> metrics of every seed a COMPLETE trial ran: a spec the sampler proposes
    again (the same K, split and seed) is deterministic, so it is answered without a rerun."""
    from optuna.trial import TrialState

    cache = {}
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        for row in t.user_attrs.get(ATTR_PER_SEED, []):
            cache[row["trial_id"]] = {k: row[k] for k in METRIC_KEYS}
    return cache


class _Search:
    """One invocation's ask-and-tell loop; the study stays the record of everything."""

    def __init__(self, opts: SearchOptions, study, storage, store, parent: str, cluster, me: str):
        self.opts, self.study, self.storage, self.store = opts, study, storage, store
        self.parent, self.cluster, self.me = parent, cluster, me
        kind = str(opts.plan.fixed.get("kind", "sim"))
        self.capacity = cohort_capacity(kind, cluster.device)
        self.batch = opts.batch or max(1, self.capacity // len(opts.plan.seeds))
        self.study_id = storage.get_study_id_from_name(opts.study)
        self.pending: dict[int, _Pending] = {}
        self.waiting: dict[str, list[int]] = {}
        """spec trial_id -> numbers of the trials waiting for it (a spec runs once)."""
        self.cache = _seed_cache(study)
        self.ran = self.failed = 0
        self.lost: list[int] = []
        """Trials of lost drivers this invocation failed and re-enqueued."""
        self.bar = None
        self._round = (0, 0)
        """(ran, failed) when the current round began."""
        self._heartbeat = Heartbeat(
            "anchorsweep-search-heartbeat",
            storage.record_heartbeat,
            lambda: [p.storage_id for p in list(self.pending.values())],
        )

    def _ask(self) -> list:
        """Asks one trial; returns its specs that must run (none when all are known)."""
        from pydantic import ValidationError

        with warnings.catch_warnings():
            # Optuna warns that heartbeats are meant for optimize(); ask-and-tell beats itself.
            warnings.filterwarnings("ignore", "Heartbeat of storage", UserWarning)
            trial = self.study.ask()
        trial.set_user_attr(ATTR_DRIVER, self.me)  # first: owns it before anything can fail
        storage_id = self.storage.get_trial_id_from_study_id_trial_number(
            self.study_id, trial.number
        )
        self.storage.record_heartbeat(storage_id)
        split = self.opts.plan.space.suggest(trial)
        for key in ("N_A", "N_probe", "N_bd", "k"):
            trial.set_user_attr(key, getattr(split, key))
        try:
            specs = self.opts.plan.specs(split)
        except ValidationError as e:  # a bug of the space, not of this trial's luck
            tell_failed(self.study, trial.number)
            raise RuntimeError(f"search space produced an invalid split {split}: {e}") from e
        run_id = create_trial_run(self.store, self.parent, self.opts, trial, specs, self.me)
        trial.set_user_attr(ATTR_RUN, run_id)
        p = _Pending(trial, storage_id, split, specs, run_id)
        self.pending[trial.number] = p
        todo = []
        for spec in specs:
            tid = spec.trial_id
            if tid in self.cache:
                p.results[tid] = self.cache[tid]
                continue
            if tid not in self.waiting:
                todo.append(spec)
            self.waiting.setdefault(tid, []).append(trial.number)
        if len(p.results) == len(specs):
            self._finish(p)
        return todo

    def _cohorts(self) -> Iterator[list]:
        """Cohorts asked just in time: run_cohorts pulls one only when a slot frees, so every
        ask sees every result told so far."""
        while True:
            missing = self.opts.trials - count_trials(self.study, *HELD)
            if missing <= 0 or self._failing():
                return
            todo = []
            for _ in range(min(missing, self.batch)):
                checkpoint()  # no trial asked, and no run made, once a stop was asked
                todo += self._ask()
            yield from plan_cohorts(todo, self.cluster.device, 1, self.capacity)

    def _on_outcome(self, outcome) -> None:
        for number in self.waiting.pop(outcome.trial_id, []):
            p = self.pending.get(number)
            if p is None:
                continue  # already failed by another of its seeds
            if isinstance(outcome, TrialFailure):
                self._fail(p, outcome.error)
                continue
            metrics = {k: float(outcome.metrics[k]) for k in METRIC_KEYS}
            self.cache[outcome.trial_id] = metrics
            p.results[outcome.trial_id] = metrics
            if len(p.results) == len(p.specs):
                self._finish(p)

    def _finish(self, p: _Pending) -> None:
        from optuna.exceptions import UpdateFinishedTrialError

        rows = [{"seed": s.seed, "trial_id": s.trial_id, **p.results[s.trial_id]} for s in p.specs]
        means = {k: float(np.mean([r[k] for r in rows])) for k in METRIC_KEYS}
        value = self.opts.plan.objective.value(means)
        del self.pending[p.trial.number]
        try:
            for key, v in means.items():
                p.trial.set_user_attr(key, v)
            p.trial.set_user_attr(ATTR_PER_SEED, rows)
            self.study.tell(p.trial, value)
        except (ValueError, UpdateFinishedTrialError):  # another driver took it for lost
            end_trial_run(self.store, p.run_id, "FAILED", "failed by another driver meanwhile")
            return
        finish_trial_run(self.store, p.run_id, value, means)
        self.ran += 1
        self._progress()

    def _fail(self, p: _Pending, error: str) -> None:
        """A trial whose seed raised: failed, not requeued (seeded code would raise again)."""
        del self.pending[p.trial.number]
        try:
            p.trial.set_user_attr(ATTR_ERROR, error[:500])
        except Exception:  # noqa: BLE001 - already finished elsewhere
            pass
        tell_failed(self.study, p.trial.number)
        end_trial_run(self.store, p.run_id, "FAILED", error)
        self.failed += 1
        self._progress()

    def _failing(self) -> bool:
        """A batch of this round's trials failed and none completed: asking more would fail
        them too (the trial code is seeded), so the round stops."""
        return self.failed - self._round[1] >= self.batch and self.ran == self._round[0]

    def _progress(self) -> None:
        if self.bar is not None:
            self.bar.set(count_trials(self.study, "COMPLETE"), self.failed)

    def run(self, bar) -> bool:
        """Rounds until the study holds TRIALS finished trials; False when a round's every
        trial failed (rerunning would fail them again)."""
        self.bar = bar
        while True:
            checkpoint()
            lost = recover(self.study, self.me)
            if lost:
                self.lost += lost
                print(f"re-enqueued lost trials {lost}", file=sys.stderr, flush=True)
            complete, held = count_trials(self.study, "COMPLETE"), count_trials(self.study, *HELD)
            bar.set(complete, self.failed)
            if complete >= self.opts.trials:
                return True
            if held >= self.opts.trials:  # other live drivers hold the rest
                pause(POLL_S)
                continue
            self._round = (self.ran, self.failed)
            for outcome in run_cohorts(self._cohorts(), self.cluster, self.cluster.slots):
                self._on_outcome(outcome)
            if self.failed > self._round[1] and self.ran == self._round[0]:
                return False

    def close(self) -> None:
        """Stops the heartbeat; trials still running (an interrupt) are failed and requeued,
        also one asked but not yet pending, and no run of this driver's is left RUNNING."""
        from optuna.trial import TrialState

        self._heartbeat.stop()
        for p in list(self.pending.values()):
            del self.pending[p.trial.number]
            if tell_failed(self.study, p.trial.number):
                requeue(self.study, p.trial)
            end_trial_run(self.store, p.run_id, "KILLED", "interrupted; parameters re-enqueued")
        for t in self.study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            if t.user_attrs.get(ATTR_DRIVER) == self.me and tell_failed(self.study, t.number):
                requeue(self.study, t)
        reconcile_runs(self.store, self.study, self.me, ending=True)


@dataclass(frozen=True)
class SearchSummary:
    study: str
    finished: int
    target: int
    ran: int
    """Trials this invocation told COMPLETE."""
    failed: int
    lost: tuple[int, ...]
    """Trials of lost drivers failed and re-enqueued at start."""
    reached: bool
    report: Path
    rows: tuple[BudgetRow, ...]
    parent_run_id: str
    wall_s: float


def run_search(opts: SearchOptions) -> SearchSummary:
    """Creates or resumes the study and runs it until it holds opts.trials finished trials. A
    fault of either store, the study's or MLflow's (orchestrator.engine.faults), ends it as a
    StoreFault that says how many trials the study keeps COMPLETE."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = open_storage(opts.storage)
    study = open_study(opts, storage)  # a refused study stops here, before MLflow and Ray
    with store_faults(lambda: _kept(study)):
        return _search(opts, storage, study)


def _kept(study) -> str:
    """What the study keeps after a fault: its COMPLETE trials, where it still reads."""
    try:
        return f"{count_trials(study, 'COMPLETE')} trials COMPLETE in the study and kept"
    except Exception:  # noqa: BLE001 - the study's own storage may be what failed
        return "every trial COMPLETE before it is kept"


def _search(opts: SearchOptions, storage, study) -> SearchSummary:
    """run_search, once the study is open."""
    start = time.time()
    store = open_store(opts.tracking_uri, opts.study, search_view(opts).tags())
    me = driver_id()
    done = count_trials(study, "COMPLETE")
    print(
        f"study '{opts.study}' in {redact(opts.storage)}: {done} of {opts.trials} trials finished",
        flush=True,
    )
    parent = start_parent(store, opts, me)
    status, search = "KILLED", None  # stays KILLED on KeyboardInterrupt / SIGTERM
    try:
        reconcile_runs(store, study, me)
        with ray_cluster(opts.num_cpus, address=opts.ray_address) as cluster:
            search = _Search(opts, study, storage, store, parent, cluster, me)
            with SweepProgress(opts.study, opts.trials) as bar:
                reached = search.run(bar)
        reconcile_runs(store, study, me)
        folder, rows = write_search_report(study, opts, storage)
        store.client.log_artifacts(parent, str(folder), "report")
        status = "FINISHED" if reached else "FAILED"
        wall = time.time() - start
        store.client.log_metric(parent, "wall_s", wall)
        finished = count_trials(study, "COMPLETE")
        return SearchSummary(
            opts.study,
            finished,
            opts.trials,
            search.ran,
            search.failed,
            tuple(search.lost),
            reached,
            folder,
            tuple(rows),
            parent,
            wall,
        )
    except Exception:
        status = "FAILED"
        raise
    finally:
        if search is not None:
            search.close()
        store.client.set_terminated(parent, status)
