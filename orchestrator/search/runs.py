"""MLflow bookkeeping: a parent run per invocation and a child run per Optuna trial (its
params, resolved specs and, once told, its value), and reconcile_runs, which ends the runs a
lost driver left RUNNING from what the study holds. MLflow is an output only: nothing is read
back from it but the runs to end."""

from __future__ import annotations

import json
import time
from datetime import datetime

from orchestrator.search.drivers import driver_alive
from orchestrator.search.options import SearchOptions
from orchestrator.search.storage import ATTR_DRIVER, ATTR_ERROR, ATTR_FP, METRIC_KEYS, redact

TAG_STUDY, TAG_NUMBER = "optuna.study", "optuna.trial_number"
ROLE_PARENT, ROLE_TRIAL = "search", "search_trial"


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
