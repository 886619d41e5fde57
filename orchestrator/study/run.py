"""One invocation of a study: its sweeps in order, each through the sweep engine in its own
experiment, then the index beside the paper's numbers (orchestrator.study.report), logged as
the artifacts of one parent run in the study's own experiment.

Trials shared by two sweeps run once: every sweep's ledger reads the trial runs of all the
study's experiments (tracking.Store.shared_ids), so a trial that an earlier sweep finished is
reused, not run again, and one that another driver of the study holds is waited for, under the
same claim-then-check rule as within one sweep (orchestrator.engine.ledger). Each sweep keeps
its own experiment, report and resume, and links on its parent run the runs it reused. Rerunning
the command resumes: finished sweeps run nothing, and a sweep cut short carries on where it
stopped.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

from orchestrator.engine.cluster import ray_cluster
from orchestrator.engine.dispatch import TrialFailure
from orchestrator.engine.driver import stamp
from orchestrator.engine.faults import store_faults
from orchestrator.engine.ledger import end_lost_parents, invocation, kept
from orchestrator.engine.progress import StudyProgress
from orchestrator.engine.sweep import SweepOptions, SweepSummary, run_sweep
from orchestrator.engine.tracking import Store, open_store, trial_runs
from orchestrator.study.file import Study
from orchestrator.study.report import StudyIndex, write_index

ROLE = "study"
TAG_EXPERIMENT, TAG_RUN = "study.{}.experiment_id", "study.{}.run_id"
"""Tags of the study's parent run, per sweep name: its experiment and its invocation's run."""


@dataclass(frozen=True)
class StudySummary:
    name: str
    total: int
    """Distinct trials of the study."""
    sweeps: tuple[SweepSummary, ...]
    index: StudyIndex
    parent_run_id: str
    wall_s: float

    @property
    def failures(self) -> tuple[TrialFailure, ...]:
        return tuple(f for s in self.sweeps for f in s.failures)

    @property
    def ran(self) -> int:
        return sum(s.ran for s in self.sweeps)


def _finished(ledger: Store) -> set[str]:
    return {r.trial_id for r in trial_runs(ledger) if r.status == "FINISHED"}


def run_study(study: Study, opts: SweepOptions) -> StudySummary:
    """Runs every sweep of the study (each resuming), then writes and logs the index. A fault
    of the store ends it as a StoreFault (orchestrator.engine.faults), a sweep's as that sweep's."""
    start, ledger, names = time.time(), None, study.sweep_names
    with store_faults(lambda: kept(ledger, set(study.trials()))):
        store = open_store(opts.tracking_uri, study.experiment)
        ledger = open_store(opts.tracking_uri, names[0], shared=names)  # every sweep's trial runs
        return _run(study, opts, store, ledger, start)


def _run(
    study: Study, opts: SweepOptions, store: Store, ledger: Store, start: float
) -> StudySummary:
    """run_study, with `store` the study's experiment and `ledger` every sweep's trial runs."""
    end_lost_parents(store, ROLE)  # the sweeps' own runs are the sweeps' to end
    names = study.sweep_names
    by_name = dict(zip(names, ledger.ledger_ids, strict=True))
    tags = {"study_file": str(study.path)}
    tags |= {TAG_EXPERIMENT.format(n): eid for n, eid in by_name.items()}
    with invocation(store, f"study {study.name} {stamp()}", tags, role=ROLE) as inv:
        client = store.client
        client.log_text(inv.run_id, study.text, "study.yaml")
        trials = study.trials()
        client.log_param(inv.run_id, "n_trials", len(trials))
        shared = replace(opts, shared_experiments=names)
        summaries = []
        with ray_cluster(opts.num_cpus, opts.cohorts_per_gpu, opts.ray_address):
            with StudyProgress(study.name, len(trials), len(names)) as bar:
                for i, (_, sweep) in enumerate(study.sweeps):
                    own = {s.trial_id for s in sweep.specs}
                    bar.begin(i, sweep.name, len((trials.keys() - own) & _finished(ledger)))
                    summary = run_sweep(sweep, shared, study=bar)
                    client.set_tag(inv.run_id, TAG_RUN.format(sweep.name), summary.parent_run_id)
                    summaries.append(summary)
        folder = opts.reports_dir / study.experiment
        index = write_index(study, summaries, folder)
        client.log_artifacts(inv.run_id, str(folder), "index")
        failed = sum(len(s.failures) for s in summaries)
        ran, wall = sum(s.ran for s in summaries), time.time() - start
        for key, value in {"ran": ran, "failed": failed, "wall_s": wall}.items():
            client.log_metric(inv.run_id, key, value)
        inv.outcome = "FAILED" if failed else "FINISHED"
        return StudySummary(study.name, len(trials), tuple(summaries), index, inv.run_id, wall)
