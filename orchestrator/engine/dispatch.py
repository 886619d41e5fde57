"""Cohorts as Ray tasks: a bounded number in flight, outcomes yielded in completion order; and
the pretrained bases a sweep's cohorts fine-tune, one task each, before them.

This is the one path from specs to results that grid sweeps and the Optuna search share; it
writes nothing anywhere (the caller logs what it yields).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace

from orchestrator.engine.cluster import Cluster
from orchestrator.engine.driver import LOG_GRACE_S, checkpoint, stopping, wait_one
from workers.cohort import run_base, run_cohort
from workers.spec import TrialResult, TrialSpec

MAX_RETRIES = 3
"""Reruns of a cohort whose worker process died (SIGKILL, OOM kill, lost node)."""


@dataclass(frozen=True)
class TrialFailure:
    """A trial whose cohort raised, or whose worker died more than MAX_RETRIES times."""

    spec: TrialSpec
    error: str
    """One line, for the progress bar and the run's tag."""
    detail: str
    """The full traceback, for the run's artifact."""

    @property
    def trial_id(self) -> str:
        return self.spec.trial_id


Outcome = TrialResult | TrialFailure


@dataclass(frozen=True)
class BaseOutcome:
    """What one base task gave: the base's info and checkpoint file, or the error it raised."""

    spec: TrialSpec
    """A trial of the base (any other with its base key has the same base)."""
    info: dict[str, float] = field(default_factory=dict)
    checkpoint: bytes = b""
    error: str = ""
    """One line, empty when the base was trained or found; the detail has the traceback."""
    detail: str = ""


FALLBACK_ENV = {"ANCHORSWEEP_CUDA_GRAPH": "0"}
"""The environment of a cohort retried after its CUDA graph capture failed: a runtime_env of
its own, so Ray starts it in a fresh worker process, with graphs off."""

_tainted = False
"""This worker process saw a capture fail: its CUDA state is not trusted for another cohort."""


def anchorsweep_cohort(specs: list[TrialSpec]) -> list[TrialResult]:
    """The Ray task body; Ray titles the worker process `ray::anchorsweep_cohort` while it runs.
    Each result records where and when its cohort ran, for the multi-GPU accounting. A worker
    whose capture failed ends its process at the next cohort it is given, which Ray then
    reruns in another (a worker death, retried like any other)."""
    import ray

    global _tainted
    if _tainted:
        os._exit(1)
    start = time.time()
    try:
        results = run_cohort(specs)
    except Exception as e:
        _tainted = _capture_failed(e)
        raise
    placement = {
        "gpu_ids": [str(g) for g in ray.get_gpu_ids()], "pid": os.getpid(),
        "node": ray.get_runtime_context().get_node_id(), "start": start, "end": time.time(),
    }  # fmt: skip
    return [replace(r, placement=placement) for r in results]


def anchorsweep_base(spec: TrialSpec) -> tuple[dict[str, float], bytes]:
    """The Ray task body of one pretrained base (`ray::anchorsweep_base` while it runs)."""
    return run_base(spec)


def _cause(e: BaseException) -> BaseException:
    """The exception a task raised, unwrapped from Ray's RayTaskError where Ray kept it."""
    return getattr(e, "cause", None) or e


def _error(e: BaseException) -> tuple[str, str]:
    """(one line, the full text) of a task's error: the line is the raised exception's type and
    the first line of its message, never a fragment of the traceback Ray wraps it in."""
    cause = _cause(e)
    message = next((line.strip() for line in str(cause).splitlines() if line.strip()), "")
    line = f"{type(cause).__name__}: {message}" if message else type(cause).__name__
    return line[:300], str(e).strip() or line


def _capture_failed(e: BaseException) -> bool:
    # Looked up, not imported: core.graphs loads torch, which a surrogate worker and the driver
    # never need; a GraphCaptureError exists only where core.graphs was imported (in the worker
    # that raised it, and in the driver by unpickling it).
    graphs = sys.modules.get("core.graphs")
    return graphs is not None and isinstance(_cause(e), graphs.GraphCaptureError)


def _outcomes(ray, ref, cohort: list[TrialSpec], graphs: str = "") -> list[Outcome] | str:
    """The cohort's outcomes, or, where its CUDA graph capture failed on the first attempt
    (graphs empty), the error's one line: the caller retries the cohort with graphs off."""
    try:
        results = ray.get(ref)
    except Exception as e:  # noqa: BLE001 - any task error fails its trials, never the sweep
        error, detail = _error(e)
        if not graphs and _capture_failed(e):
            return error
        return [TrialFailure(s, error, detail) for s in cohort]
    if [r.trial_id for r in results] != [s.trial_id for s in cohort]:
        error = "the worker's results do not match its cohort's trials"
        return [TrialFailure(s, error, error) for s in cohort]
    return [replace(r, graphs=graphs) for r in results] if graphs else results


def _remote(ray, body, cluster: Cluster, **options):
    # Ray's retries cover worker death only: an exception from the trial code is its outcome,
    # and rerunning seeded, deterministic code would raise it again.
    remote = ray.remote(max_retries=MAX_RETRIES, retry_exceptions=False)(body)
    return remote.options(**cluster.task_options(), **options)


def run_bases(specs: Sequence[TrialSpec], cluster: Cluster) -> Iterator[BaseOutcome]:
    """Trains (or finds in the workers' cache) the base of each spec, one Ray task each, all
    submitted at once, and yields each as it finishes; a base whose task raised comes back with
    its error, never fails the sweep (its trials' cohorts meet the error themselves). Tasks
    still in flight when the consumer stops are cancelled."""
    import ray

    task = _remote(ray, anchorsweep_base, cluster)
    pending = {task.remote(s): s for s in specs}
    try:
        while pending:
            ref = wait_one(ray, list(pending))
            spec = pending.pop(ref)
            try:
                info, checkpoint = ray.get(ref)
            except Exception as e:  # noqa: BLE001 - as in _outcomes
                error, detail = _error(e)
                yield BaseOutcome(spec, error=error, detail=detail)
            else:
                yield BaseOutcome(spec, info, checkpoint)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)


def run_cohorts(
    cohorts: Iterable[Sequence[TrialSpec]], cluster: Cluster, max_in_flight: int | None = None
) -> Iterator[Outcome]:
    """Runs each cohort as one Ray task and yields its trials' outcomes as it finishes.

    `cohorts` is pulled lazily, only while fewer than `max_in_flight` tasks run (default: one per
    slot and one queued, so a slot never idles while the driver logs), so a generator can claim
    or ask for trials just in time; empty cohorts are skipped. Once a stop is asked no cohort is
    pulled or submitted, and outcomes already finished are yielded for LOG_GRACE_S more, then
    KeyboardInterrupt. Tasks still in flight when the consumer stops (done, error, interrupt)
    are cancelled.
    """
    import ray

    task = _remote(ray, anchorsweep_cohort, cluster)
    fallback = _remote(ray, anchorsweep_cohort, cluster, runtime_env={"env_vars": FALLBACK_ENV})
    limit = max_in_flight or cluster.slots + 1
    source = iter(cohorts)
    pending: dict = {}  # ref -> (cohort, '' or 'fallback')
    exhausted = False
    try:
        while True:
            while not exhausted and len(pending) < limit and not stopping():
                cohort = next(source, None)
                exhausted = cohort is None
                if cohort:
                    checkpoint()  # the stop may have come while the cohort was claimed
                    pending[task.remote(list(cohort))] = (list(cohort), "")
            if not pending:
                checkpoint()
                return
            ref = wait_one(ray, list(pending), LOG_GRACE_S)
            cohort, graphs = pending.pop(ref)
            outcomes = _outcomes(ray, ref, cohort, graphs)
            if isinstance(outcomes, str):
                print(
                    f"warning: CUDA graph capture failed in the cohort of {cohort[0].trial_id} "
                    f"({len(cohort)} trials): {outcomes}; retrying it once with graphs off",
                    file=sys.stderr, flush=True,
                )  # fmt: skip
                pending[fallback.remote(cohort)] = (cohort, "fallback")
                continue
            for outcome in outcomes:
                checkpoint(LOG_GRACE_S)  # between two results: the consumer logged the last
                yield outcome
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
