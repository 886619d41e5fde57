"""Cohorts: which trials a worker runs together on one device (docs/architecture.md: batching)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from workers.cohort import cohort_capacity
from workers.spec import TrialSpec, cohort_key


def _split(trials: list[TrialSpec], n: int) -> list[list[TrialSpec]]:
    """n contiguous chunks whose sizes differ by at most one."""
    q, r = divmod(len(trials), n)
    bounds = [i * q + min(i, r) for i in range(n + 1)]
    return [trials[a:b] for a, b in zip(bounds, bounds[1:], strict=False)]


def _demos(spec: TrialSpec) -> tuple[int, int]:
    """(Stage-1 demonstrations, Stage-2 ones): a member's training steps grow with each, and a
    cohort's members train in lockstep for its longest member's steps."""
    return spec.N_A, spec.N - spec.N_A


def _cost(cohort: list[TrialSpec]) -> int:
    """Member-steps a cohort trains, in demonstrations: M times its longest stages."""
    stage1, stage2 = (max(x) for x in zip(*map(_demos, cohort), strict=True))
    return len(cohort) * (stage1 + stage2)


def plan_cohorts(
    specs: Sequence[TrialSpec],
    device: str,
    slots: int = 1,
    cohort_size: int | None = None,
    capacity: Callable[[str, str], int] = cohort_capacity,
) -> list[list[TrialSpec]]:
    """Cohorts, each at most the device's capacity (or `cohort_size`), longest first.

    Within a compatible group, trials are ordered by their stages' sizes (expansion order among
    equals) and spread evenly over the fewest cohorts that fit, so members of one length share a
    cohort and few train on with a learning rate of 0 while a longer one finishes; then, while
    the cohorts do not fill whole rounds of the device slots, the costliest is halved: a last
    round of one cohort beside idle slots takes as long as a full round (and two half cohorts
    on two GPUs finish sooner than one full cohort on one). The longest cohorts go first, so no
    long one starts last beside idle slots.
    """
    groups: dict[tuple, list[TrialSpec]] = {}
    for spec in specs:
        groups.setdefault(cohort_key(spec), []).append(spec)
    cohorts: list[list[TrialSpec]] = []
    for trials in groups.values():
        trials.sort(key=_demos)
        size = cohort_size or capacity(trials[0].kind, device)
        cohorts.extend(_split(trials, -(-len(trials) // size)))
    while len(cohorts) % slots and max(map(len, cohorts)) > 1:
        i = max(range(len(cohorts)), key=lambda j: (len(cohorts[j]) > 1, _cost(cohorts[j])))
        cohorts[i : i + 1] = _split(cohorts[i], 2)
    return sorted(cohorts, key=_cost, reverse=True)
