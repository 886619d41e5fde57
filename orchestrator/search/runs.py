"""MLflow bookkeeping: a parent run per invocation and a child run per Optuna trial (its
params, resolved specs and, once told, its value), and reconcile_runs, which ends the runs a
lost driver left RUNNING from what the study holds. MLflow is an output only: nothing is read
back from it but the runs to end."""

from __future__ import annotations

import json
import time

from orchestrator.engine.driver import (
    driver_alive,
    end_lost_run,
    log_metrics,
    log_params,
    log_specs,
    stamp,
)
from orchestrator.engine.redaction import redact
from orchestrator.engine.tracking import (
    TAG_ERROR,
    TAG_NOTE,
    TAG_ROLE,
    View,
    describe_split,
    source_tags,
    version_tags,
)
from orchestrator.search.options import SearchOptions
from orchestrator.search.storage import ATTR_DRIVER, ATTR_ERROR, ATTR_FP, METRIC_KEYS

TAG_STUDY, TAG_NUMBER = "optuna.study", "optuna.trial_number"
ROLE_PARENT, ROLE_TRIAL = "search", "search_trial"


def search_view(opts: SearchOptions) -> View:
    """The study's trials in the dashboard: the split each tried and its value, best first."""
    plan = opts.plan
    seeds = ", ".join(map(str, plan.seeds))
    note = f"""**Optuna study `{opts.study}`** (base `{opts.base}`, task `{opts.task}`, \
N = {plan.space.N}, storage `{redact(opts.storage)}`)

- One run per Optuna trial, named `<study> #<number>`; its description gives the split tried.
- `value` is the objective, {plan.objective.label}, averaged over seeds {seeds}; `S_1`, \
`S_2`, `S_3` are S@1, S@2, S@3 (MLflow forbids `@`), success over the nested centred boxes \
covering 25 %, 50 % and 90 % of the workspace, each the mean over the seeds; `S_mean` is \
their mean.
- Runs named `search <date>` are invocations (this view lists trials only: clear the filter \
to see them); the report with K* per budget is under their artifacts, `report/`."""
    params = ("K", "N_A", "N_probe", "N_bd", "k", "layout", "seeds")
    return View(note, ROLE_TRIAL, params, ("value", *METRIC_KEYS), order_by="value")


def start_parent(store, opts: SearchOptions, me: str) -> str:
    tags = {TAG_ROLE: ROLE_PARENT, TAG_STUDY: opts.study, ATTR_DRIVER: me}
    tags |= {
        "optuna.storage": redact(opts.storage),
        "sampler": opts.sampler,
        **source_tags(),
        **version_tags(),
    }
    tags |= {"trials_target": str(opts.trials), ATTR_FP: opts.plan.fingerprint()}
    run = store.client.create_run(store.experiment_id, run_name=f"search {stamp()}", tags=tags)
    store.client.log_text(run.info.run_id, json.dumps(opts.plan.describe(), indent=1), "plan.json")
    return run.info.run_id


def create_trial_run(store, parent: str, opts: SearchOptions, trial, specs, me: str) -> str:
    seeds = ", ".join(str(s.seed) for s in specs)
    note = f"Optuna trial #{trial.number}: {describe_split(specs[0])}; seeds {seeds}"
    tags = {TAG_NOTE: note, TAG_ROLE: ROLE_TRIAL, "mlflow.parentRunId": parent}
    tags[TAG_STUDY] = opts.study
    tags |= {TAG_NUMBER: str(trial.number), ATTR_DRIVER: me}
    tags["trial_ids"] = ",".join(s.trial_id for s in specs)
    run = store.client.create_run(
        store.experiment_id, run_name=f"{opts.study} #{trial.number}", tags=tags
    )
    params = {k: v for k, v in specs[0].flat_params().items() if k != "seed"}
    params |= {"seeds": seeds.replace(" ", ""), "objective": opts.plan.objective.name}
    params |= {f"optuna.{k}": v for k, v in trial.params.items()}
    log_params(store.client, run.info.run_id, params)
    log_specs(store.client, run.info.run_id, specs, "specs.jsonl")
    return run.info.run_id


def finish_trial_run(store, run_id: str, value: float, means: dict[str, float]) -> None:
    from mlflow.entities import Metric

    now = int(time.time() * 1000)
    metrics = [Metric("value", value, now, 0)] + [Metric(k, v, now, 0) for k, v in means.items()]
    log_metrics(store.client, run_id, metrics)
    store.client.set_terminated(run_id, "FINISHED")


def end_trial_run(store, run_id: str, status: str, error: str) -> None:
    store.client.set_tag(run_id, TAG_ERROR, error[:500])
    store.client.set_terminated(run_id, status)


def reconcile_runs(store, study, me: str, ending: bool = False) -> None:
    """Ends the runs that lost drivers left RUNNING, from what the study holds: a COMPLETE
    trial's run gets its values and FINISHED, any other finished trial's run FAILED. Ending,
    this driver's own trial runs too: an interrupt between a tell and its run's end, or
    between a run's creation and the trial's entry among those pending, leaves one RUNNING."""
    from optuna.trial import TrialState

    runs = store.client.search_runs(
        [store.experiment_id], "attributes.status = 'RUNNING'", max_results=5000
    )
    trials = {t.number: t for t in study.get_trials(deepcopy=False)}
    for run in runs:
        tags, run_id = run.data.tags, run.info.run_id
        owner = tags.get(ATTR_DRIVER, "")
        if owner == me:
            if not ending or tags.get(TAG_ROLE) == ROLE_PARENT:
                continue
        elif owner and driver_alive(owner):
            continue
        elif tags.get(TAG_ROLE) == ROLE_PARENT:
            # Another host's parent run may be alive: only a dead process here is known lost.
            if owner and driver_alive(owner) is False:
                end_lost_run(store.client, run_id)
            continue
        t = trials.get(int(tags.get(TAG_NUMBER, -1)))
        if t is None or t.state == TrialState.RUNNING:
            continue  # recover() fails it first
        if t.state == TrialState.COMPLETE:
            finish_trial_run(store, run_id, t.value, {k: t.user_attrs[k] for k in METRIC_KEYS})
        else:
            end_trial_run(store, run_id, "FAILED", t.user_attrs.get(ATTR_ERROR, "driver lost"))
