"""The study is the record: the names its attributes carry, storage URLs checked (nothing
printed carries a password), Optuna's RDB storage opened with heartbeats, the samplers, and
open_study, which creates a study or resumes one made for the same search space and refuses
any other."""

from __future__ import annotations

import functools
import importlib.util
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from orchestrator.engine.driver import HEARTBEAT_S, STALE_S, open_once_created
from orchestrator.engine.errors import BadInput
from orchestrator.engine.faults import Outage
from orchestrator.engine.redaction import redact
from orchestrator.search.options import SearchOptions
from orchestrator.search.space import differences

SAMPLERS = ("tpe", "gp", "cmaes")

ATTR_FP, ATTR_PLAN, ATTR_FAMILY = (
    "anchorsweep.fingerprint",
    "anchorsweep.plan",
    "anchorsweep.family",
)
ATTR_BASE, ATTR_TASK, ATTR_N = "anchorsweep.base", "anchorsweep.task", "anchorsweep.N"
ATTR_DRIVER, ATTR_RETRY_OF = "anchorsweep.driver", "anchorsweep.retry_of"
ATTR_ERROR, ATTR_RUN = "anchorsweep.error", "mlflow_run_id"
ATTR_PER_SEED = "per_seed"
METRIC_KEYS = ("S_1", "S_2", "S_3", "S_mean")

_STORAGE_FIX = "use sqlite:///optuna.db or postgresql+psycopg2://USER@HOST:PORT/DB"


def check_storage(url: str, flag: str = "--storage") -> None:
    """Rejects a storage URL that cannot work: bad scheme, missing folder, no server."""
    import sqlalchemy
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    try:
        u = make_url(url)
    except ArgumentError:
        raise BadInput(flag, "", f"{redact(url)!r} is not a database URL", _STORAGE_FIX) from None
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
def no_experimental_warnings() -> Iterator[None]:
    """Heartbeats and fail_stale_trials are marked experimental; the driver relies on them
    knowingly, so their warnings would only clutter the progress bar."""
    from optuna.exceptions import ExperimentalWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ExperimentalWarning)
        yield


def _riding_storage(outage: Outage):
    """Optuna's RDBStorage, every storage and heartbeat call of it riding out `outage` (a
    database restarting or failing over, as MLflow's client does: orchestrator.engine.faults)."""
    from optuna.storages import BaseStorage, RDBStorage
    from optuna.storages._heartbeat import BaseHeartbeat

    def riding(method):
        @functools.wraps(method)
        def call(self, *args, **kwargs):
            return outage.call(method, self, *args, **kwargs)

        return call

    names = {n for base in (BaseStorage, BaseHeartbeat) for n in vars(base) if n[0] != "_"}
    own = {n: riding(getattr(RDBStorage, n)) for n in names if callable(getattr(RDBStorage, n))}
    return type("RidingRDBStorage", (RDBStorage,), own)


def open_storage(url: str):
    """Optuna's RDB storage with heartbeats on: a lost driver's trials go stale, then requeue."""
    engine = {}
    if not url.startswith("sqlite"):
        engine = {"pool_pre_ping": True, "connect_args": {"connect_timeout": 5}}
    outage = Outage()
    RDBStorage = _riding_storage(outage)  # noqa: N806 - a class

    def storage():
        with no_experimental_warnings():
            return RDBStorage(
                url,
                engine_kwargs=engine,
                heartbeat_interval=HEARTBEAT_S,
                grace_period=STALE_S,
                heartbeat_stale_trial_callback=requeue,
            )

    return outage.call(open_once_created, storage)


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

    with no_experimental_warnings():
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
    if study.metric_names != [plan.objective.label]:
        with no_experimental_warnings():
            study.set_metric_names([plan.objective.label])
    study.sampler = make_sampler(opts.sampler, opts.seed + len(study.get_trials(deepcopy=False)))
    return study


def count_trials(study, *states: str) -> int:
    """Trials in the named states ('COMPLETE', 'RUNNING', ...)."""
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=tuple(TrialState[s] for s in states)))


def requeue(study, trial) -> None:
    """Puts a lost trial's parameters back in the queue: the next ask() runs them again."""
    study.enqueue_trial(dict(trial.params), user_attrs={ATTR_RETRY_OF: trial.number})
