"""Optuna search over the budget split: resumable studies, trials on Ray, K* per budget.

    python -m orchestrator search --N 100 --trials 60 [--task stack] [--sampler tpe] ...
    python -m orchestrator optuna-ui [--storage sqlite:///optuna.db]

One invocation creates or resumes the study `<base>-<task>-N<N>` (printed) and runs until it
holds --trials finished (COMPLETE) trials. Ask and tell: a batch of trials sized to one cohort
is asked, each trial's seeds become TrialSpecs that run through the same Ray cohort path as a
sweep (orchestrator.engine.dispatch), and a trial is told as soon as its last seed arrives; TPE's
constant liar stands in for the trials still running.

Resumption: the study (in --storage) is the record. A trial carries its driver's identity
(host, pid, process start time: orchestrator.engine.driver) and a storage heartbeat. On start,
and between rounds, RUNNING trials of a driver that is gone (same host: its process is dead;
another host: no heartbeat for STALE_S) are failed and their parameters re-enqueued, so the next
ask() runs them again. A study remembers the fingerprint of what it searches (space, fixed
settings, objective, seeds) and a run with a different one is refused.

Tracking: one MLflow experiment per study, a parent run per invocation and a child run per
Optuna trial (params, value, tags optuna.study and optuna.trial_number); the trial's user attr
`mlflow_run_id` points back. MLflow is an output: results travel through Ray, values live in
the study, and runs a lost driver left RUNNING are ended from what the study holds, as are a
driver's own at its end (an interrupt). The experiment opens in the dashboard on its trials
(orchestrator.engine.tracking.View), and the study names its objective for optuna-dashboard.

Exit codes as `orchestrator.cli`: 0 the study holds TRIALS finished trials; 1 it does not (a
round failed every trial it ran); 2 bad input (one line naming the flag, nothing started);
130 interrupted (running trials are failed and re-enqueued: rerun to resume).

The package, one module a job (dependencies point down the list): `cli` (the commands, their
flags and the summary printed), `loop` (one invocation: the ask-and-tell loop), `report` (K*
per budget and reports/search_<study>/), `runs` (MLflow bookkeeping), `drivers` (recovery
of lost drivers' trials), `storage` (the study as the record: storage, samplers,
opening a study), `options` (what a search is asked to do, and its plan) and `space` (the
search space, the objective and the study's fingerprint; pure, no I/O).
"""

from orchestrator.search.cli import add_search_commands
from orchestrator.search.drivers import recover
from orchestrator.search.options import SearchOptions, build_plan
from orchestrator.search.report import fit_kstar
from orchestrator.search.storage import (
    ATTR_DRIVER,
    ATTR_RETRY_OF,
    check_sampler,
    make_sampler,
    open_storage,
    open_study,
)

__all__ = [
    "ATTR_DRIVER",
    "ATTR_RETRY_OF",
    "SearchOptions",
    "add_search_commands",
    "build_plan",
    "check_sampler",
    "fit_kstar",
    "make_sampler",
    "open_storage",
    "open_study",
    "recover",
]
