"""One invocation of a sweep: skip finished trials (in a study, those finished in its other
sweeps' experiments too), train the pretrained bases they need, claim, run on Ray, log as
results arrive, report. Rerunning the same command resumes; see orchestrator.engine.ledger for
exactly-once and orchestrator.study.run for the sweeps of a study."""

from __future__ import annotations

import json
import random
import time
from dataclasses import dataclass
from pathlib import Path

from orchestrator.engine.cluster import COHORTS_PER_GPU, Cluster, ray_cluster
from orchestrator.engine.cohorts import plan_cohorts
from orchestrator.engine.cost import CostModel, calibrate
from orchestrator.engine.dispatch import Outcome, TrialFailure, run_bases, run_cohorts
from orchestrator.engine.driver import POLL_S, checkpoint, log_specs, pause, stamp
from orchestrator.engine.errors import BadInput
from orchestrator.engine.faults import store_faults
from orchestrator.engine.ledger import (
    SWEEP_ROLE,
    Invocation,
    claim,
    clean,
    end_lost_parents,
    invocation,
    kept,
    read_ledger,
)
from orchestrator.engine.progress import StudyProgress, SweepProgress
from orchestrator.engine.redaction import redact
from orchestrator.engine.report import METRICS, Report, record, write_report
from orchestrator.engine.sweepfile import Sweep
from orchestrator.engine.tracking import (
    COMPUTE_S,
    DEFAULT_URI,
    Store,
    TrialRun,
    View,
    create_base_run,
    experiment_exists,
    fail_trial_run,
    finish_base_run,
    finish_trial_run,
    finished_bases,
    open_store,
    sqlite_path,
    trial_metrics,
)
from workers.keys import base_key, needs_base


@dataclass(frozen=True)
class SweepOptions:
    tracking_uri: str = DEFAULT_URI
    cohort_size: int | None = None
    """Trials per cohort task; default: the workers' capacity for the device."""
    max_in_flight: int | None = None
    """Cohort tasks submitted at once; default: one per device slot and one queued."""
    num_cpus: int | None = None
    """CPUs of a local Ray cluster this driver starts (default: all)."""
    reports_dir: Path = Path("reports")
    cohorts_per_gpu: int = COHORTS_PER_GPU
    """Cohort tasks run at once on each GPU (Ray gives each 1 / cohorts_per_gpu of it)."""
    cohort_seconds: float | None = None
    """The cost model's target for one cohort (default: orchestrator.engine.cost.TARGET_S)."""
    ray_address: str | None = None
    """The Ray cluster to join (orchestrator.engine.cluster.check_ray_address); None: RAY_ADDRESS,
    else a local one."""
    shared_experiments: tuple[str, ...] = ()
    """The other sweeps of a study, by name: a trial FINISHED in one of their experiments is
    reused here rather than run again, and one they hold is waited for."""


@dataclass(frozen=True)
class SweepSummary:
    name: str
    total: int
    ran: int
    """Trials this invocation ran to FINISHED."""
    failures: tuple[TrialFailure, ...]
    report: Report
    parent_run_id: str
    wall_s: float
    experiment_id: str
    reused: int
    """Finished trials of the sweep whose runs live in a shared experiment."""


def _log_inputs(inv: Invocation, sweep: Sweep) -> None:
    """The sweep file and every resolved spec, on the parent run, before anything runs."""
    client = inv.store.client
    client.log_param(inv.run_id, "n_trials", len(sweep.trials))
    client.log_text(inv.run_id, sweep.text, "sweep.yaml")
    log_specs(client, inv.run_id, sweep.specs, "trials.jsonl")


def _log(inv: Invocation, outcome: Outcome) -> None:
    run_id = inv.claims.pop(outcome.trial_id)
    if isinstance(outcome, TrialFailure):
        fail_trial_run(inv.store, run_id, outcome.error, outcome.detail)
    else:
        finish_trial_run(inv.store, run_id, outcome)


def _prepare_bases(inv: Invocation, sweep: Sweep, cluster: Cluster, bar) -> None:
    """Trains the pretrained bases that unfinished trials fine-tune, one Ray task each, before
    any cohort runs, and logs each as its own run. A base with a FINISHED run is left to the
    workers' cache (where it is gone, the first cohort that needs it trains it again, the same
    bit for bit); one whose task failed gets a FAILED run and is tried again next time."""
    wanted = [s for s in sweep.specs if needs_base(s)]
    if not wanted:
        return  # spares the store two searches
    finished, logged = read_ledger(inv.store, inv.run_id).finished, finished_bases(inv.store)
    bases = {base_key(s): s for s in wanted if s.trial_id not in finished}
    todo = [s for key, s in bases.items() if key not in logged]
    if not todo:
        return
    done = len(finished.keys() & {s.trial_id for s in sweep.specs})
    bar.set(done, 0, f"pretraining {len(todo)} base(s)")
    for outcome in run_bases(todo, cluster):
        run_id = create_base_run(inv.store, outcome.spec, inv.run_id)
        if outcome.error:
            fail_trial_run(inv.store, run_id, outcome.error, outcome.detail)
        else:
            finish_base_run(inv.store, run_id, outcome.info, outcome.checkpoint)


def _round(
    inv, todo, cluster: Cluster, opts: SweepOptions, bar, outcomes: dict, model: CostModel
) -> None:
    """Runs `todo` once: each cohort is claimed just before it is submitted."""
    cohorts = plan_cohorts(
        todo, cluster.device, cluster.slots, opts.cohort_size, model=model,
        target_s=opts.cohort_seconds,
    )  # fmt: skip
    claimed = (claim(inv, cohort) for cohort in cohorts)
    for outcome in run_cohorts(claimed, cluster, opts.max_in_flight):
        _log(inv, outcome)
        outcomes[outcome.trial_id] = outcome
        bar.advance(failed=isinstance(outcome, TrialFailure))


def _run_rounds(inv: Invocation, sweep: Sweep, cluster, opts, bar, outcomes: dict) -> None:
    """Rounds until every trial is finished somewhere or was attempted here, each logged trial
    added to `outcomes`: a trial that failed here is not retried by this invocation (the next
    one retries it)."""
    by_id = {s.trial_id: s for s in sweep.specs}
    ids = set(by_id)
    while True:
        checkpoint()
        ledger = read_ledger(inv.store, inv.run_id)
        clean(inv.store, ledger)
        done, busy = ids & ledger.finished.keys(), ids & ledger.busy
        failed = sum(isinstance(o, TrialFailure) for o in outcomes.values())
        bar.set(len(done), failed, f"{len(busy)} held by another driver" if busy else "")
        todo = [s for s in sweep.specs if s.trial_id not in done | busy | outcomes.keys()]
        if todo:
            # Priced by what this device measured of the sweep's finished trials (a resumed
            # sweep's earlier jobs), else by the stated rates.
            measured = [
                (by_id[t], r.metrics) for t, r in ledger.finished.items()
                if t in by_id and r.device == cluster.device
            ]  # fmt: skip
            model = CostModel(cluster.device, calibrate(measured, cluster.device))
            _round(inv, todo, cluster, opts, bar, outcomes, model)
            if any(s.trial_id not in outcomes for s in todo):
                # Lost a claim race: pause a random while so two drivers fall out of step.
                pause(random.uniform(0.2, 1.0) * POLL_S)
        elif busy:
            pause(random.uniform(0.5, 1.5) * POLL_S)
        else:
            return


def _log_reused(inv: Invocation, sweep: Sweep, finished: dict[str, TrialRun]) -> int:
    """Links, on the parent run, the trials of the sweep that finished in a shared experiment
    (reused.jsonl: trial id, run id, experiment id); returns how many."""
    ids = dict.fromkeys(s.trial_id for s in sweep.specs)
    runs = [finished[t] for t in ids if t in finished]
    reused = [r for r in runs if r.experiment_id != inv.store.experiment_id]
    if reused:
        links = (
            json.dumps(
                {"trial_id": r.trial_id, "run_id": r.run_id, "experiment_id": r.experiment_id}
            )
            for r in reused
        )
        inv.store.client.log_text(
            inv.run_id, "".join(line + "\n" for line in links), "reused.jsonl"
        )
    return len(reused)


def _records(sweep: Sweep, outcomes: dict, finished: dict[str, TrialRun]) -> list:
    """Every finished trial of the sweep: from this run's results, else from the store."""
    records = []
    for spec in sweep.specs:
        outcome = outcomes.get(spec.trial_id)
        if outcome is not None and not isinstance(outcome, TrialFailure):
            records.append(record(spec, trial_metrics(outcome)))
        elif spec.trial_id in finished:
            records.append(record(spec, finished[spec.trial_id].metrics))
    return records


def _report(store: Store, inv: Invocation, sweep: Sweep, outcomes, opts) -> tuple[Report, int]:
    """Every finished trial of the sweep: this run's from its results, earlier or other drivers'
    (or another sweep's of the study) from the store; and how many were reused."""
    finished = read_ledger(store, inv.run_id).finished
    reused = _log_reused(inv, sweep, finished)
    records = _records(sweep, outcomes, finished)
    missing = len(sweep.specs) - len(records)
    report = write_report(sweep, records, opts.reports_dir / sweep.name, missing)
    store.client.log_artifacts(inv.run_id, str(report.folder), "report")
    return report, reused


def stored_report(sweep: Sweep, uri: str, reports_dir: Path) -> Report:
    """The report of the trials the sweep's experiment holds finished, the rest counted missing
    (an interrupted sweep's, or a running one's so far): runs nothing, writes only the report
    folder. Trials a study's sweep reused from its other sweeps live in their experiments."""
    db = sqlite_path(uri)
    if db is not None and not db.is_file():  # opening it would create a store of 1 MB
        raise BadInput(
            "report", "", f"no store {redact(uri)}: the sweep never ran there",
            "pass the --tracking-uri it ran with",
        )  # fmt: skip
    if not experiment_exists(uri, sweep.name):
        raise BadInput(
            "report", "", f"no experiment {sweep.name!r} in {redact(uri)}: none of it ran there",
            "pass the --tracking-uri it ran with",
        )  # fmt: skip
    store = open_store(uri, sweep.name)
    records = _records(sweep, {}, read_ledger(store, "").finished)
    return write_report(sweep, records, reports_dir / sweep.name, len(sweep.specs) - len(records))


def sweep_view(sweep: Sweep) -> View:
    """The sweep's trials in the dashboard: the budget, K, the method and every swept key, and
    S@1..S@3 with their mean, best first; the description says how to read them."""
    params = tuple(dict.fromkeys(("N", "K", "method", *sweep.swept_keys, "seed")))
    note = f"""**Sweep `{sweep.name}`** ({len(sweep.trials)} trials, base `{sweep.base}`, file \
`{sweep.path}`){": " + sweep.description if sweep.description else "."}

- One run per trial, named `N<N>-K<K>-<method>-s<seed>` (its trial id is the tag `trial_id`); \
its description says how it spends the budget N.
- `S_1`, `S_2`, `S_3` are S@1, S@2, S@3 (MLflow forbids `@`): success over conditions in the \
nested centred boxes covering 25 %, 50 % and 90 % of the workspace; `S_mean` is their mean; \
`_lo` / `_hi` columns are Wilson 95 % bounds.
- `{COMPUTE_S}`: seconds of the Ray task that computed the trial's cohort (its trials are \
computed together). The Duration column runs from the claim to the last logged value, so it \
also counts queueing and logging.
- Runs named `{sweep.name} <date>` are invocations of the sweep (this view lists trials only: \
clear the filter to see them); the report is under their artifacts, `report/summary.md`."""
    return View(note, "trial", params, (*METRICS, COMPUTE_S))


def run_sweep(sweep: Sweep, opts: SweepOptions, study: StudyProgress | None = None) -> SweepSummary:
    """Runs every trial of the sweep not yet finished in the store (or in a shared experiment),
    then writes the report; `study` is the view of the study this sweep is part of. A fault of
    the store (orchestrator.engine.faults) ends it as a StoreFault, which says what the store
    kept."""
    start = time.time()
    store, outcomes = None, {}

    def kept_here() -> str:
        finished = sum(not isinstance(o, TrialFailure) for o in outcomes.values())
        return kept(store, {s.trial_id for s in sweep.specs}, finished)

    with store_faults(kept_here):
        store = open_store(
            opts.tracking_uri, sweep.name, sweep_view(sweep).tags(), opts.shared_experiments
        )
        return _invoke(store, sweep, opts, study, outcomes, start)


def _invoke(store: Store, sweep: Sweep, opts, study, outcomes: dict, start: float) -> SweepSummary:
    """run_sweep, once the store is open: `outcomes` holds every trial logged here."""
    end_lost_parents(store, SWEEP_ROLE)
    tags = {"sweep_file": str(sweep.path), "sweep_base": sweep.base}
    if sweep.sets:  # the file alone no longer says what ran
        tags["sweep_set"] = json.dumps(dict(sweep.sets), sort_keys=True)
    # Ray outside the invocation: a stop releases the claims and ends the parent run before
    # a local cluster shuts down (seconds), so a container killed meanwhile leaves none RUNNING.
    with (
        ray_cluster(opts.num_cpus, opts.cohorts_per_gpu, opts.ray_address) as cluster,
        invocation(store, f"{sweep.name} {stamp()}", tags) as inv,
    ):
        _log_inputs(inv, sweep)
        with SweepProgress(sweep.name, len(sweep.trials), study=study) as bar:
            _prepare_bases(inv, sweep, cluster, bar)
            _run_rounds(inv, sweep, cluster, opts, bar, outcomes)
        report, reused = _report(store, inv, sweep, outcomes, opts)
        failures = tuple(o for o in outcomes.values() if isinstance(o, TrialFailure))
        ran = len(outcomes) - len(failures)
        wall = time.time() - start
        metrics = {"ran": ran, "failed": len(failures), "reused": reused, "wall_s": wall}
        for key, value in metrics.items():
            store.client.log_metric(inv.run_id, key, value)
        inv.outcome = "FAILED" if failures else "FINISHED"
        return SweepSummary(
            sweep.name, len(sweep.trials), ran, failures, report, inv.run_id, wall,
            store.experiment_id, reused,
        )  # fmt: skip
