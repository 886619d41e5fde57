"""Optuna search over the budget split: resumable studies, trials on Ray, K* per budget.

    python -m orchestrator search --N 100 --trials 60 [--task stack] [--sampler tpe] ...
    python -m orchestrator optuna-ui [--storage sqlite:///optuna.db]

One invocation creates or resumes the study `<base>-<task>-N<N>` (printed) and runs until it
holds --trials finished (COMPLETE) trials. Ask and tell: a batch of trials sized to one cohort
is asked, each trial's seeds become TrialSpecs that run through the same Ray cohort path as a
sweep (orchestrator.dispatch), and a trial is told as soon as its last seed arrives; TPE's
constant liar stands in for the trials still running.

Resumption: the study (in --storage) is the record. A trial carries its driver's identity
(host, pid, process start time) and a storage heartbeat. On start, and between rounds, RUNNING
trials of a driver that is gone (same host: its process is dead; another host: no heartbeat for
STALE_S) are failed and their parameters re-enqueued, so the next ask() runs them again. A study
remembers the fingerprint of what it searches (space, fixed settings, objective, seeds) and a
run with a different one is refused.

Tracking: one MLflow experiment per study, a parent run per invocation and a child run per
Optuna trial (params, value, tags optuna.study and optuna.trial_number); the trial's user attr
`mlflow_run_id` points back. MLflow is an output: results travel through Ray, values live in
the study, and runs a lost driver left RUNNING are ended from what the study holds.

Exit codes as `orchestrator.cli`: 0 the study holds TRIALS finished trials; 1 it does not (a
round failed every trial it ran); 2 bad input (one line naming the flag, nothing started);
130 interrupted (running trials are failed and re-enqueued: rerun to resume).
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import os
import signal
import socket
import sys
import threading
import time
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.errors import BadInput
from orchestrator.search_space import (
    OBJECTIVES,
    RADIUS_RANGE,
    SEARCHED,
    Objective,
    SearchPlan,
    SearchSpace,
    Split,
    differences,
    merge,
    stage2_method,
)

DEFAULT_STORAGE = "sqlite:///optuna.db"
DEFAULT_UI_PORT = 8080
SAMPLERS = ("tpe", "gp", "cmaes")
HEARTBEAT_S = 10
"""Seconds between a driver's storage heartbeats for its running trials."""
STALE_S = 60
"""A trial without a heartbeat for this long belongs to a lost driver (on another host)."""
OWNERLESS_S = 10
"""A RUNNING trial with no driver recorded this long after it started was asked by a driver
killed between ask() and its next write (which takes milliseconds)."""
POLL_S = 2.0
"""How often to look again while other live drivers hold the trials still missing."""

ATTR_FP, ATTR_PLAN, ATTR_FAMILY = (
    "anchorsweep.fingerprint",
    "anchorsweep.plan",
    "anchorsweep.family",
)
ATTR_BASE, ATTR_TASK, ATTR_N = "anchorsweep.base", "anchorsweep.task", "anchorsweep.N"
ATTR_DRIVER, ATTR_RETRY_OF = "anchorsweep.driver", "anchorsweep.retry_of"
ATTR_ERROR, ATTR_RUN = "anchorsweep.error", "mlflow_run_id"
TAG_STUDY, TAG_NUMBER = "optuna.study", "optuna.trial_number"
ROLE_PARENT, ROLE_TRIAL = "search", "search_trial"
ATTR_PER_SEED = "per_seed"
METRIC_KEYS = ("S_1", "S_2", "S_3", "S_mean")
HELD = ("COMPLETE", "RUNNING")
"""States that count towards --trials while a round asks (RUNNING ones may still fail)."""


# ---------------------------------------------------------------------------------------------
# Input: flags -> a validated SearchOptions, or a BadInput naming the flag


@dataclass(frozen=True)
class SearchOptions:
    plan: SearchPlan
    study: str
    base: str
    task: str
    trials: int
    """Finished trials the study should hold."""
    storage: str
    tracking_uri: str
    sampler: str = "tpe"
    seed: int = 0
    batch: int | None = None
    """Trials asked together (one cohort); default: cohort capacity // seeds."""
    num_cpus: int | None = None
    reports_dir: Path = Path("reports")


def study_name(base: str, task: str, N: int) -> str:
    return f"{base}-{task}-N{N}"


def _base_name(task: str, base: str | None) -> str:
    from orchestrator.bases import BASE_NAMES, get_base
    from sim.tasks import TASK_NAMES

    tasks = (*TASK_NAMES, "surrogate")
    if task not in tasks:
        raise BadInput("--task", "", f"unknown task {task!r}", f"use one of {', '.join(tasks)}")
    name = base or ("surrogate" if task == "surrogate" else "franka_stack")
    if name not in BASE_NAMES:
        raise BadInput(
            "--base", "", f"unknown base {name!r}", f"use one of {', '.join(BASE_NAMES)}"
        )
    if (get_base(name)["kind"] == "surrogate") != (task == "surrogate"):
        fix = "use --base surrogate" if task == "surrogate" else "use a sim base (franka_stack)"
        raise BadInput("--base", "", f"base {name!r} does not run task {task!r}", fix)
    return name


def _parse_set(item: str) -> tuple[str, Any]:
    import yaml

    from orchestrator.sweepfile import SPEC_KEYS

    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise BadInput("--set", "", f"{item!r} is not KEY=VALUE", "write e.g. --set sigma=0.1")
    if key in SEARCHED:
        raise BadInput("--set", key, "is set by the search itself", "use --N, --seeds or the space")
    if key not in SPEC_KEYS:
        raise BadInput("--set", key, "not a TrialSpec field", "see TrialSpec in workers/spec.py")
    return key, yaml.safe_load(text)


def _nested(key: str, value: Any) -> dict[str, Any]:
    head, _, sub = key.partition(".")
    return {head: {sub: value}} if sub else {head: value}


def _ranks(text: str | None, fixed_keys: set[str], kind: str, stage2: bool) -> tuple[int, ...]:
    if text is None:
        return ()
    try:
        ranks = tuple(sorted({int(r) for r in text.split(",")}))
    except ValueError:
        ranks = ()
    if not ranks or ranks[0] < 1:
        raise BadInput("--ranks", "", f"{text!r} is not a list of ranks >= 1", "write 4,8,16,32")
    if kind != "sim" or not stage2:
        raise BadInput("--ranks", "", "only sim trials of an ACA method have a Stage-2 rank")
    if "lora.rank" in fixed_keys:
        raise BadInput("--ranks", "", "lora.rank is also fixed by --set", "drop one of the two")
    return ranks


def _spec_error(e: Exception) -> str:
    errors = getattr(e, "errors", None)
    if errors is None:
        return str(e)
    err = e.errors()[0]
    loc = ".".join(str(p) for p in err["loc"])
    return (f"{loc}: " if loc else "") + str(err["msg"]).removeprefix("Value error, ")


def build_plan(
    N: int,
    base: str,
    task: str,
    sets: Sequence[str] = (),
    objective: str = "mean",
    weights: str | None = None,
    seeds: int = 2,
    ranks: str | None = None,
) -> SearchPlan:
    """The plan a study searches: the base's fields, the task and --set values held fixed."""
    from optuna.trial import FixedTrial
    from pydantic import ValidationError

    from orchestrator.bases import get_base
    from sim.layouts import LAYOUTS

    fields = {k: v for k, v in get_base(base).items() if k not in SEARCHED}
    fields["task"] = task
    fixed_keys = set()
    for item in sets:
        key, value = _parse_set(item)
        fields = merge(fields, _nested(key, value))
        fixed_keys.add(key)
    method = fields.get("method", "aca")
    if method == "diverse":
        raise BadInput(
            "--set", "method", "'diverse' has no anchors (K = 0) to search", "use anchor or aca"
        )
    stage2 = stage2_method(str(method))
    space = SearchSpace(
        N,
        stage2,
        layouts=() if "layout" in fixed_keys else tuple(LAYOUTS),
        radius=RADIUS_RANGE if stage2 and "radius" not in fixed_keys else None,
        ranks=_ranks(ranks, fixed_keys, str(fields.get("kind")), stage2),
    )
    if N < space.min_N:
        what = "two K values and one probe" if stage2 else "two K values"
        raise BadInput(
            "--N",
            "",
            f"N = {N} is too small for the search space of method {method!r}",
            f"use N >= {space.min_N} ({what})",
        )
    try:
        parsed = None if weights is None else [float(w) for w in weights.split(",")]
        obj = Objective.make(objective, parsed)
    except ValueError as e:
        flag = "--weights" if weights is not None and objective in OBJECTIVES else "--objective"
        raise BadInput(flag, "", str(e)) from None
    plan = SearchPlan(fields, space, obj, tuple(range(seeds)))
    try:
        for params in space.corners():
            plan.specs(space.suggest(FixedTrial(params)))
    except (ValidationError, TypeError, ValueError) as e:
        raise BadInput("--set" if sets else "--base", "", _spec_error(e)) from None
    return plan


def options_from_args(args: argparse.Namespace) -> SearchOptions:
    """Every check that can fail, in flag order, before anything is written or started."""
    from orchestrator.tracking import check_uri, resolve_uri

    if args.trials < 1:
        raise BadInput("--trials", "", f"TRIALS = {args.trials} is below 1", "pass --trials 40")
    if args.seeds < 1:
        raise BadInput("--seeds", "", f"{args.seeds} seeds: need at least 1", "pass --seeds 2")
    if args.batch is not None and args.batch < 1:
        raise BadInput("--batch", "", f"{args.batch} is below 1", "leave it out for the default")
    check_sampler(args.sampler)
    base = _base_name(args.task, args.base)
    plan = build_plan(
        args.N, base, args.task, args.set, args.objective, args.weights, args.seeds, args.ranks
    )
    check_storage(args.storage)
    uri = resolve_uri(args.tracking_uri)
    check_uri(uri)
    name = args.study or study_name(base, args.task, args.N)
    return SearchOptions(
        plan=plan,
        study=name,
        base=base,
        task=args.task,
        trials=args.trials,
        storage=args.storage,
        tracking_uri=uri,
        sampler=args.sampler,
        seed=args.seed,
        batch=args.batch,
        num_cpus=args.num_cpus,
        reports_dir=args.reports_dir,
    )


# ---------------------------------------------------------------------------------------------
# Storage and samplers

_STORAGE_FIX = "use sqlite:///optuna.db or postgresql+psycopg2://USER@HOST:PORT/DB"


def redact(url: str) -> str:
    """The URL with any password masked (nothing printed or logged carries credentials)."""
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 - an unparseable URL is shown by its scheme only
        return url.split(":", 1)[0] + "://..."


def check_storage(url: str, flag: str = "--storage") -> None:
    """Rejects a storage URL that cannot work: bad scheme, missing folder, no server."""
    import sqlalchemy
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    try:
        u = make_url(url)
    except ArgumentError:
        raise BadInput(flag, "", f"{url!r} is not a database URL", _STORAGE_FIX) from None
    backend = u.get_backend_name()
    if backend not in ("sqlite", "postgresql", "mysql"):
        raise BadInput(flag, "", f"unsupported database {backend!r} in {redact(url)}", _STORAGE_FIX)
    if backend == "sqlite":
        if u.database in (None, "", ":memory:"):
            raise BadInput(flag, "", "an in-memory SQLite study cannot be resumed", _STORAGE_FIX)
        folder = Path(u.database).parent
        if not folder.is_dir():
            raise BadInput(
                flag, "", f"folder {str(folder)!r} does not exist", "create it or fix the path"
            )
        return
    engine = None
    try:
        engine = sqlalchemy.create_engine(url, connect_args={"connect_timeout": 5})
        engine.connect().close()
    except Exception as e:  # noqa: BLE001 - driver errors have no common base
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise BadInput(
            flag, "", f"cannot connect to {redact(url)} ({first})", "check host, port and database"
        ) from None
    finally:
        if engine is not None:
            engine.dispose()


@contextmanager
def _no_experimental_warnings() -> Iterator[None]:
    """Heartbeats and fail_stale_trials are marked experimental; the driver relies on them
    knowingly, so their warnings would only clutter the progress bar."""
    from optuna.exceptions import ExperimentalWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ExperimentalWarning)
        yield


def open_storage(url: str):
    """Optuna's RDB storage with heartbeats on: a lost driver's trials go stale, then requeue."""
    from optuna.storages import RDBStorage
    from sqlalchemy.exc import IntegrityError, ProgrammingError

    engine = {}
    if not url.startswith("sqlite"):
        engine = {"pool_pre_ping": True, "connect_args": {"connect_timeout": 5}}
    for attempt in range(3):
        try:
            with _no_experimental_warnings():
                return RDBStorage(
                    url,
                    engine_kwargs=engine,
                    heartbeat_interval=HEARTBEAT_S,
                    grace_period=STALE_S,
                    heartbeat_stale_trial_callback=_requeue,
                )
        except (IntegrityError, ProgrammingError):
            # Two drivers creating the schema of a fresh database at once: one wins the
            # CREATE and the other fails; a moment later the schema is simply there.
            if attempt == 2:
                raise
            time.sleep(0.5 + attempt)


def check_sampler(name: str) -> None:
    if name not in SAMPLERS:
        raise BadInput(
            "--sampler", "", f"unknown sampler {name!r}", f"use one of {', '.join(SAMPLERS)}"
        )
    if name == "cmaes" and importlib.util.find_spec("cmaes") is None:
        raise BadInput(
            "--sampler",
            "",
            "cmaes needs the 'cmaes' package, which is not installed",
            "pip install cmaes, or use tpe or gp",
        )


def make_sampler(name: str, seed: int):
    """TPE (multivariate, constant liar) by default; GP and CMA-ES handle running trials their
    own way (CMA-ES samples the categorical layout independently)."""
    import optuna

    with _no_experimental_warnings():
        if name == "tpe":
            return optuna.samplers.TPESampler(multivariate=True, constant_liar=True, seed=seed)
        if name == "gp":
            return optuna.samplers.GPSampler(seed=seed)
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)


def open_study(opts: SearchOptions, storage):
    """Creates the study or resumes it; refuses one made for another space or by something else.

    The sampler is seeded with --seed plus the trials the study already holds, so a resumed run
    does not replay the first run's random draws."""
    import optuna

    study = optuna.create_study(
        storage=storage, study_name=opts.study, direction="maximize", load_if_exists=True
    )
    where = f"study {opts.study!r} in {redact(opts.storage)}"
    # Trials before attrs: a driver sets the attrs before its first ask, so a study seen with
    # trials and, after that, without a fingerprint was not made by this search.
    has_trials = bool(study.get_trials(deepcopy=False))
    attrs = study.user_attrs
    plan = opts.plan
    if ATTR_FP not in attrs:
        if has_trials:
            raise BadInput(
                "--study",
                "",
                f"{where} holds trials but no anchorsweep search space",
                "name a new study with --study",
            )
        own = {ATTR_PLAN: plan.describe(), ATTR_FAMILY: plan.family(), ATTR_BASE: opts.base}
        # The fingerprint last: it marks the attrs complete.
        own |= {ATTR_TASK: opts.task, ATTR_N: plan.space.N, ATTR_FP: plan.fingerprint()}
        for key, value in own.items():
            study.set_user_attr(key, value)
    elif attrs[ATTR_FP] != plan.fingerprint():
        diff = differences(attrs.get(ATTR_PLAN, {}), plan.describe())
        raise BadInput(
            "--study",
            "",
            f"{where} was created with a different search space ({diff})",
            "rerun with the flags it was created with, or start a new study with --study NAME",
        )
    study.sampler = make_sampler(opts.sampler, opts.seed + len(study.get_trials(deepcopy=False)))
    return study


def _count(study, *states: str) -> int:
    """Trials in the named states ('COMPLETE', 'RUNNING', ...)."""
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=tuple(TrialState[s] for s in states)))


# ---------------------------------------------------------------------------------------------
# Drivers, and the trials of lost ones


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


def _requeue(study, trial) -> None:
    """Puts a lost trial's parameters back in the queue: the next ask() runs them again."""
    study.enqueue_trial(dict(trial.params), user_attrs={ATTR_RETRY_OF: trial.number})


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


# ---------------------------------------------------------------------------------------------
# MLflow: a parent run per invocation, a child run per Optuna trial


def _start_parent(store, opts: SearchOptions, me: str) -> str:
    from orchestrator.tracking import TAG_ROLE, git_commit

    stamp = datetime.now().strftime("%Y-%m-%d %H:%M:%S")
    tags = {TAG_ROLE: ROLE_PARENT, TAG_STUDY: opts.study, ATTR_DRIVER: me}
    tags |= {
        "optuna.storage": redact(opts.storage),
        "sampler": opts.sampler,
        "git_commit": git_commit(),
    }
    tags |= {"trials_target": str(opts.trials), ATTR_FP: opts.plan.fingerprint()}
    run = store.client.create_run(store.experiment_id, run_name=f"search {stamp}", tags=tags)
    store.client.log_text(run.info.run_id, json.dumps(opts.plan.describe(), indent=1), "plan.json")
    return run.info.run_id


def _create_trial_run(store, parent: str, opts: SearchOptions, trial, specs, me: str) -> str:
    from mlflow.entities import Param

    from orchestrator.tracking import TAG_ROLE

    tags = {TAG_ROLE: ROLE_TRIAL, "mlflow.parentRunId": parent, TAG_STUDY: opts.study}
    tags |= {TAG_NUMBER: str(trial.number), ATTR_DRIVER: me}
    tags["trial_ids"] = ",".join(s.trial_id for s in specs)
    run = store.client.create_run(
        store.experiment_id, run_name=f"{opts.study} #{trial.number}", tags=tags
    )
    params = {k: v for k, v in specs[0].flat_params().items() if k != "seed"}
    params |= {"seeds": ",".join(str(s.seed) for s in specs), "objective": opts.plan.objective.name}
    params |= {f"optuna.{k}": v for k, v in trial.params.items()}
    entries = [Param(k, str(v)) for k, v in params.items()]
    for i in range(0, len(entries), 100):  # MLflow's per-call param limit
        store.client.log_batch(run.info.run_id, params=entries[i : i + 100])
    # The resolved specs, written before the trial runs (what reran it needs to reproduce).
    lines = "".join(
        json.dumps({"trial_id": s.trial_id, **s.model_dump(mode="json")}) + "\n" for s in specs
    )
    store.client.log_text(run.info.run_id, lines, "specs.jsonl")
    return run.info.run_id


def _finish_trial_run(store, run_id: str, value: float, means: dict[str, float]) -> None:
    from mlflow.entities import Metric

    now = int(time.time() * 1000)
    metrics = [Metric("value", value, now, 0)] + [Metric(k, v, now, 0) for k, v in means.items()]
    store.client.log_batch(run_id, metrics=metrics)
    store.client.set_terminated(run_id, "FINISHED")


def _end_trial_run(store, run_id: str, status: str, error: str) -> None:
    from orchestrator.tracking import TAG_ERROR

    store.client.set_tag(run_id, TAG_ERROR, error[:500])
    store.client.set_terminated(run_id, status)


def reconcile_runs(store, study, me: str) -> None:
    """Ends the runs that lost drivers left RUNNING, from what the study holds: a COMPLETE
    trial's run gets its values and FINISHED, any other finished trial's run FAILED."""
    from optuna.trial import TrialState

    from orchestrator.tracking import TAG_ROLE

    runs = store.client.search_runs(
        [store.experiment_id], "attributes.status = 'RUNNING'", max_results=5000
    )
    trials = {t.number: t for t in study.get_trials(deepcopy=False)}
    for run in runs:
        tags, run_id = run.data.tags, run.info.run_id
        owner = tags.get(ATTR_DRIVER, "")
        if owner == me or (owner and driver_alive(owner)):
            continue
        if tags.get(TAG_ROLE) == ROLE_PARENT:
            # Another host's parent run may be alive: only a dead process here is known lost.
            if owner and driver_alive(owner) is False:
                store.client.set_tag(run_id, "anchorsweep.ended", "driver lost")
                store.client.set_terminated(run_id, "FAILED")
            continue
        t = trials.get(int(tags.get(TAG_NUMBER, -1)))
        if t is None or t.state == TrialState.RUNNING:
            continue  # recover() fails it first
        if t.state == TrialState.COMPLETE:
            _finish_trial_run(store, run_id, t.value, {k: t.user_attrs[k] for k in METRIC_KEYS})
        else:
            _end_trial_run(store, run_id, "FAILED", t.user_attrs.get(ATTR_ERROR, "driver lost"))


# ---------------------------------------------------------------------------------------------
# The driver: ask a batch, dispatch its seeds through Ray, tell each trial as it completes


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
        from workers.cohort import cohort_capacity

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
        self._stop = threading.Event()
        threading.Thread(
            target=self._beat, name="anchorsweep-search-heartbeat", daemon=True
        ).start()

    def _beat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            for p in list(self.pending.values()):
                try:
                    self.storage.record_heartbeat(p.storage_id)
                except Exception:  # noqa: BLE001 - a missed beat must not kill the driver
                    pass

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
            _tell_failed(self.study, trial.number)
            raise RuntimeError(f"search space produced an invalid split {split}: {e}") from e
        run_id = _create_trial_run(self.store, self.parent, self.opts, trial, specs, self.me)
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
        from orchestrator.cohorts import plan_cohorts

        while True:
            missing = self.opts.trials - _count(self.study, *HELD)
            if missing <= 0 or self._failing():
                return
            todo = [spec for _ in range(min(missing, self.batch)) for spec in self._ask()]
            yield from plan_cohorts(todo, self.cluster.device, 1, self.capacity)

    def _on_outcome(self, outcome) -> None:
        from orchestrator.dispatch import TrialFailure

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
            _end_trial_run(self.store, p.run_id, "FAILED", "failed by another driver meanwhile")
            return
        _finish_trial_run(self.store, p.run_id, value, means)
        self.ran += 1
        self._progress()

    def _fail(self, p: _Pending, error: str) -> None:
        """A trial whose seed raised: failed, not requeued (seeded code would raise again)."""
        del self.pending[p.trial.number]
        try:
            p.trial.set_user_attr(ATTR_ERROR, error[:500])
        except Exception:  # noqa: BLE001 - already finished elsewhere
            pass
        _tell_failed(self.study, p.trial.number)
        _end_trial_run(self.store, p.run_id, "FAILED", error)
        self.failed += 1
        self._progress()

    def _failing(self) -> bool:
        """A batch of this round's trials failed and none completed: asking more would fail
        them too (the trial code is seeded), so the round stops."""
        return self.failed - self._round[1] >= self.batch and self.ran == self._round[0]

    def _progress(self) -> None:
        if self.bar is not None:
            self.bar.set(_count(self.study, "COMPLETE"), self.failed)

    def run(self, bar) -> bool:
        """Rounds until the study holds TRIALS finished trials; False when a round's every
        trial failed (rerunning would fail them again)."""
        from orchestrator.dispatch import run_cohorts

        self.bar = bar
        while True:
            lost = recover(self.study, self.me)
            if lost:
                self.lost += lost
                print(f"re-enqueued lost trials {lost}", file=sys.stderr, flush=True)
            complete, held = _count(self.study, "COMPLETE"), _count(self.study, *HELD)
            bar.set(complete, self.failed)
            if complete >= self.opts.trials:
                return True
            if held >= self.opts.trials:  # other live drivers hold the rest
                time.sleep(POLL_S)
                continue
            self._round = (self.ran, self.failed)
            for outcome in run_cohorts(self._cohorts(), self.cluster, self.cluster.slots):
                self._on_outcome(outcome)
            if self.failed > self._round[1] and self.ran == self._round[0]:
                return False

    def close(self) -> None:
        """Stops the heartbeat; trials still running (an interrupt) are failed and requeued."""
        self._stop.set()
        for p in list(self.pending.values()):
            del self.pending[p.trial.number]
            if _tell_failed(self.study, p.trial.number):
                _requeue(self.study, p.trial)
            _end_trial_run(self.store, p.run_id, "KILLED", "interrupted; parameters re-enqueued")


# ---------------------------------------------------------------------------------------------
# K* per budget: the search's, the grid's and the theory's


@dataclass(frozen=True)
class BudgetRow:
    """K* evidence of one budget N (one study of the family)."""

    N: int
    study: str
    trials: int
    best_value: float
    best_K: int
    k_fit: float
    k_fit_ci: tuple[float, float]
    grid: Any = None
    """analysis.kstar.KStar of a sweep at this N with the same fixed settings, if any."""
    grid_name: str = ""
    theory: float = float("nan")
    K: np.ndarray = field(default_factory=lambda: np.zeros(0))
    values: np.ndarray = field(default_factory=lambda: np.zeros(0))


def fit_kstar(K, values, n_boot: int = 500, seed: int = 0) -> tuple[float, tuple[float, float]]:
    """K* from the trials: the vertex of a quadratic in log K fitted to the profile (the best
    value found at each K, the other parameters at their best) around its peak, as the grid's
    smoothed K* (analysis.kstar.smooth_peak); a 95 % interval from resampling the trials."""
    from analysis.kstar import smooth_peak

    K, values = np.asarray(K, dtype=np.int64), np.asarray(values, dtype=np.float64)

    def peak(idx: np.ndarray) -> float:
        ks, inverse = np.unique(K[idx], return_inverse=True)
        profile = np.full(len(ks), -np.inf)
        np.maximum.at(profile, inverse, values[idx])
        return smooth_peak(ks.astype(np.float64), profile)

    rng = np.random.default_rng(seed)
    boot = [peak(rng.integers(0, len(K), len(K))) for _ in range(n_boot)]
    lo, hi = np.nanpercentile(boot, [2.5, 97.5])
    return peak(np.arange(len(K))), (float(lo), float(hi))


def _comparable_fields(plan: SearchPlan) -> dict[str, Any]:
    """The spec fields a grid trial must share with the search to be comparable: all but the
    ones the search sets or searches."""
    from optuna.trial import FixedTrial

    split = plan.space.suggest(FixedTrial(plan.space.corners()[0]))
    flat = plan.specs(split)[0].flat_params()
    searched = set(SEARCHED)
    searched |= {"layout"} if plan.space.layouts else set()
    searched |= {"radius"} if plan.space.radius else set()
    searched |= {"lora.rank"} if plan.space.ranks else set()
    return {k: v for k, v in flat.items() if k not in searched}


def grid_kstar(reports_dir: Path, plan: SearchPlan, N: int):
    """(sweep name, KStar) of the first sweep report holding >= 3 K values at N with the search's
    fixed settings, on the search's objective; None if there is none."""
    from analysis.kstar import k_star_for_budget

    fixed = _comparable_fields(plan)
    for path in sorted(Path(reports_dir).glob("*/results.jsonl")):
        if path.parent.name.startswith("search_"):
            continue
        records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        match = [
            r
            for r in records
            if int(r.get("N", -1)) == N
            and all(r.get(k) == v for k, v in fixed.items())
            and all(k in r for k in ("S_1", "S_2", "S_3"))
        ]
        if len({int(r["K"]) for r in match if int(r["K"]) > 0}) >= 3:
            for r in match:
                r["objective"] = plan.objective.value(r)
            return path.parent.name, k_star_for_budget(match, N, "objective")
    return None


def _theory(plan: SearchPlan) -> float:
    """The bound's K* (analysis.theory, C = c = 1) for the surrogate, whose L and sigma are
    known; NaN for sim trials, whose L is not."""
    from analysis.theory import k_star

    f = plan.fixed
    if f.get("kind") != "surrogate":
        return float("nan")
    L = float(f.get("surrogate", {}).get("L", 1.0))
    return float(k_star(plan.space.N, L, float(f.get("sigma", 0.5)), int(f.get("d", 2))))


def budget_row(study, plan: SearchPlan, reports_dir: Path) -> BudgetRow | None:
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not trials:
        return None
    K = np.array([t.params["K"] for t in trials])
    values = np.array([t.value for t in trials])
    best = max(trials, key=lambda t: t.value)
    k_fit, ci = fit_kstar(K, values)
    grid = grid_kstar(reports_dir, plan, plan.space.N)
    name, ks = grid if grid else ("", None)
    return BudgetRow(
        N=plan.space.N,
        study=study.study_name,
        trials=len(trials),
        best_value=best.value,
        best_K=best.params["K"],
        k_fit=k_fit,
        k_fit_ci=ci,
        grid=ks,
        grid_name=name,
        theory=_theory(plan),
        K=K,
        values=values,
    )


def _family_rows(study, opts: SearchOptions, storage) -> list[BudgetRow]:
    """A row per budget N searched with this study's settings in this storage."""
    import optuna

    family = opts.plan.family()
    rows = []
    for summary in optuna.get_all_study_summaries(storage, include_best_trial=False):
        if summary.user_attrs.get(ATTR_FAMILY) != family:
            continue
        other = (
            study
            if summary.study_name == study.study_name
            else optuna.load_study(study_name=summary.study_name, storage=storage)
        )
        N = int(summary.user_attrs[ATTR_N])
        plan = replace(opts.plan, space=replace(opts.plan.space, N=N))
        row = budget_row(other, plan, opts.reports_dir)
        if row is not None:
            rows.append(row)
    return sorted(rows, key=lambda r: r.N)


def _fmt(x: float, digits: int = 1) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def kstar_table(rows: Sequence[BudgetRow]) -> str:
    head = "| N | study | trials | best value | best K | K* fit over K [95% CI] | grid K* [95% CI] | grid K* smoothed | theory K* (C = c = 1) |"
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        fit = f"{_fmt(r.k_fit)} [{_fmt(r.k_fit_ci[0])}, {_fmt(r.k_fit_ci[1])}]"
        if r.grid is not None:
            g = r.grid
            grid = f"{g.k_best} [{g.ci[0]:g}, {g.ci[1]:g}] ({r.grid_name})"
            smooth = f"{g.k_smooth:.1f}"
        else:
            grid, smooth = "- (no sweep with these settings)", "-"
        lines.append(
            f"| {r.N} | {r.study} | {r.trials} | {r.best_value:.3f} | {r.best_K} | {fit} | {grid} | {smooth} | {_fmt(r.theory)} |"
        )
    return "\n".join(lines)


def plot_kstar(rows: Sequence[BudgetRow], path: Path, title: str) -> Path:
    """Objective vs K per budget: every trial, the profile, the fitted K* (dashed), the best
    trial (star), the grid's means (dotted) and the theory's K* (grey)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for i, r in enumerate(rows):
        c = f"C{i % 10}"
        ax.scatter(r.K, r.values, s=10, color=c, alpha=0.5, label=f"N = {r.N}: trials")
        ks = np.unique(r.K)
        profile = [r.values[r.K == k].max() for k in ks]
        ax.plot(ks, profile, color=c, lw=1)
        ax.axvline(r.k_fit, color=c, ls="--", lw=1, label=f"K* fit {r.k_fit:.1f}")
        ax.plot([r.best_K], [r.best_value], marker="*", ms=14, color=c, mec="black")
        if r.grid is not None:
            ax.plot(
                r.grid.K_values,
                r.grid.mean,
                color=c,
                ls=":",
                marker=".",
                label=f"grid ({r.grid_name})",
            )
        if np.isfinite(r.theory):
            ax.axvline(r.theory, color="0.5", ls="-.", lw=1, label=f"theory {r.theory:.0f}")
    ax.set_xscale("log")
    ax.set_xlabel("K (distinct anchor conditions)")
    ax.set_ylabel("objective")
    ax.set_title(title)
    ax.legend(fontsize=7)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    return path


def _best_table(study) -> str:
    best = study.best_trial
    rows = {"trial": best.number, "value": f"{best.value:.4f}", **best.params}
    rows |= {
        k: best.user_attrs[k]
        for k in ("N_A", "N_probe", "N_bd", "k", *METRIC_KEYS)
        if k in best.user_attrs
    }
    return "| field | value |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows.items())


def _write_trials_csv(study, path: Path) -> None:
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    keys = [*dict.fromkeys(k for t in trials for k in t.params)]
    attrs = ["N_A", "N_probe", "N_bd", "k", *METRIC_KEYS]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["number", "value", *keys, *attrs])
        for t in trials:
            w.writerow(
                [
                    t.number,
                    t.value,
                    *(t.params.get(k) for k in keys),
                    *(t.user_attrs.get(a) for a in attrs),
                ]
            )


def write_search_report(study, opts: SearchOptions, storage) -> tuple[Path, list[BudgetRow]]:
    """reports/search_<study>/: summary.md (K* per budget, best trial), kstar.png, trials.csv."""
    folder = opts.reports_dir / f"search_{opts.study}"
    folder.mkdir(parents=True, exist_ok=True)
    rows = _family_rows(study, opts, storage)
    plan = opts.plan
    text = [
        f"# Search `{opts.study}`",
        f"Objective `{plan.objective.name}` (weights S@1..S@3 = "
        f"{', '.join(f'{w:.3g}' for w in plan.objective.weights)}) over seeds {list(plan.seeds)}; "
        f"space fingerprint `{plan.fingerprint()}`; {_count(study, 'COMPLETE')} finished trials.",
        "## K* per budget",
        kstar_table(rows),
        "K* fit over K: the vertex of a quadratic in log K fitted to the best objective found at "
        "each K (the other parameters at their best) around its peak, with a 95 % bootstrap "
        "interval over trials. Grid: analysis.kstar on a sweep's reports/<sweep>/results.jsonl "
        "with the same fixed settings. Theory: analysis.theory.k_star with C = c = 1, a scale "
        "rather than a prediction (the success threshold and constants are not in it).",
    ]
    if rows:
        text.append("![K*](kstar.png)")
    if _count(study, "COMPLETE"):
        text += ["## Best trial", _best_table(study)]
        _write_trials_csv(study, folder / "trials.csv")
    if rows:
        plot_kstar(rows, folder / "kstar.png", f"{opts.study}: objective vs K")
    (folder / "summary.md").write_text("\n\n".join(text) + "\n")
    return folder, rows


# ---------------------------------------------------------------------------------------------
# One invocation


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
    """Creates or resumes the study and runs it until it holds opts.trials finished trials."""
    import optuna

    from orchestrator.cluster import ray_cluster
    from orchestrator.progress import SweepProgress
    from orchestrator.tracking import open_store

    start = time.time()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = open_storage(opts.storage)
    study = open_study(opts, storage)  # a refused study stops here, before MLflow and Ray
    store = open_store(opts.tracking_uri, opts.study)
    me = driver_id()
    done = _count(study, "COMPLETE")
    print(
        f"study '{opts.study}' in {redact(opts.storage)}: {done} of {opts.trials} trials finished",
        flush=True,
    )
    parent = _start_parent(store, opts, me)
    status, search = "KILLED", None  # stays KILLED on KeyboardInterrupt / SIGTERM
    try:
        reconcile_runs(store, study, me)
        with ray_cluster(opts.num_cpus) as cluster:
            search = _Search(opts, study, storage, store, parent, cluster, me)
            with SweepProgress(opts.study, opts.trials) as bar:
                reached = search.run(bar)
        reconcile_runs(store, study, me)
        folder, rows = write_search_report(study, opts, storage)
        store.client.log_artifacts(parent, str(folder), "report")
        status = "FINISHED" if reached else "FAILED"
        wall = time.time() - start
        store.client.log_metric(parent, "wall_s", wall)
        finished = _count(study, "COMPLETE")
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


def print_summary(s: SearchSummary, opts: SearchOptions) -> None:
    print(
        f"study '{s.study}': {s.finished} finished trials (target {s.target}), {s.ran} run now, "
        f"{s.failed} failed, {len(s.lost)} lost trials re-enqueued, {s.wall_s:.0f} s"
    )
    if s.rows:
        print(kstar_table(s.rows))
    print(f"Report: {s.report / 'summary.md'}")
    print(
        f"Optuna dashboard: make optuna-ui (http://127.0.0.1:{DEFAULT_UI_PORT}), study '{s.study}'"
    )
    print(f"MLflow: experiment '{s.study}' in {redact(opts.tracking_uri)} (make ui)")


# ---------------------------------------------------------------------------------------------
# CLI


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt  # the same orderly stop as Ctrl-C: running trials requeued


def cmd_search(args: argparse.Namespace) -> int:
    """Bad input and interrupts propagate to orchestrator.cli.main, which turns them into exit
    codes 2 and 130 like every other command."""
    previous = None
    try:
        opts = options_from_args(args)
        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGTERM, _interrupt)
        summary = run_search(opts)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    print_summary(summary, opts)
    return 0 if summary.reached else 1


def cmd_optuna_ui(args: argparse.Namespace) -> int:
    """Serves optuna-dashboard for the storage on 127.0.0.1 (replaces this process)."""
    try:
        check_storage(args.storage)
    except BadInput as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(
        f"Optuna dashboard: http://127.0.0.1:{args.port}  (storage {redact(args.storage)}; Ctrl-C stops it)",
        flush=True,
    )
    exe = str(Path(sys.executable).with_name("optuna-dashboard"))
    os.execv(exe, [exe, args.storage, "--host", "127.0.0.1", "--port", str(args.port)])


def add_search_commands(subparsers) -> None:
    """Registers `search` and `optuna-ui` on an argparse subparsers object; each sets
    args.func(args) -> exit code."""
    s = subparsers.add_parser(
        "search", help="Optuna search over the budget split (creates or resumes the study)"
    )
    s.add_argument("--N", type=int, required=True, help="the budget N")
    s.add_argument(
        "--trials",
        type=int,
        default=40,
        help="finished trials the study should hold (TRIALS; default 40)",
    )
    s.add_argument(
        "--task",
        default="stack",
        help="stack (default), place, push, or surrogate (the analytic surrogate base)",
    )
    s.add_argument(
        "--base", help="named base (default: surrogate for --task surrogate, else franka_stack)"
    )
    s.add_argument(
        "--seeds", type=int, default=2, help="seeds each trial is averaged over (S; default 2)"
    )
    s.add_argument("--sampler", default="tpe", help=f"one of {', '.join(SAMPLERS)} (default tpe)")
    s.add_argument(
        "--objective", default="mean", help="mean of S@1..S@3 (default), s3, or weighted"
    )
    s.add_argument(
        "--weights",
        help="S@1,S@2,S@3 weights of --objective weighted (default: region areas 0.25,0.5,0.9)",
    )
    s.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="hold a spec field fixed (repeatable): e.g. sigma=0.1, method=aca; fixing layout, radius or lora.rank takes it out of the space",
    )
    s.add_argument(
        "--ranks",
        help="also search the Stage-2 LoRA rank over these values, e.g. 4,8,16,32 (sim, ACA)",
    )
    s.add_argument(
        "--storage", default=DEFAULT_STORAGE, help=f"Optuna storage URL (default {DEFAULT_STORAGE})"
    )
    s.add_argument(
        "--tracking-uri",
        help="MLflow tracking URI (default: $MLFLOW_TRACKING_URI, else sqlite:///mlflow.db)",
    )
    s.add_argument(
        "--batch", type=int, help="trials asked together (default: cohort capacity // seeds)"
    )
    s.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    s.add_argument("--study", help="study name (default: <base>-<task>-N<N>)")
    s.add_argument("--num-cpus", type=int, help="CPUs of a local Ray cluster (default: all)")
    s.add_argument("--reports-dir", type=Path, default=Path("reports"), help="default: reports/")
    s.set_defaults(func=cmd_search)
    u = subparsers.add_parser(
        "optuna-ui", help="serve optuna-dashboard for the study storage on 127.0.0.1"
    )
    u.add_argument(
        "--storage", default=DEFAULT_STORAGE, help=f"Optuna storage URL (default {DEFAULT_STORAGE})"
    )
    u.add_argument("--port", type=int, default=DEFAULT_UI_PORT)
    u.set_defaults(func=cmd_optuna_ui)
