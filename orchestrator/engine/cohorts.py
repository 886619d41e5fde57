"""Cohorts: which trials a worker runs together on one device (docs/architecture.md: batching)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from orchestrator.engine.cost import TARGET_S, CostModel, device_type
from workers.cohort import cohort_capacity
from workers.keys import cohort_key
from workers.spec import TrialSpec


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


def _cut(trials: list[TrialSpec], size: int, fits: Callable[[list[TrialSpec]], bool]):
    """The fewest even chunks of at most `size` trials each of which fits (a lone trial always
    does: it cannot be cut)."""
    n = -(-len(trials) // size)
    while True:
        chunks = _split(trials, n)
        if n >= len(trials) or all(map(fits, chunks)):
            return chunks
        n += 1


def plan_cohorts(
    specs: Sequence[TrialSpec],
    device: str,
    slots: int = 1,
    cohort_size: int | None = None,
    capacity: Callable[[str, str], int] = cohort_capacity,
    model: CostModel | None = None,
    target_s: float | None = None,
) -> list[list[TrialSpec]]:
    """Cohorts, each at most the device's capacity (or `cohort_size`) and, by the cost model's
    estimate, at most `target_s` seconds (default TARGET_S of the device), longest first.

    Within a compatible group, trials are ordered by their stages' sizes (expansion order among
    equals) and spread evenly over the fewest cohorts that fit, so members of one length share a
    cohort and few train on with a learning rate of 0 while a longer one finishes; then, while
    the cohorts do not fill whole rounds of the device slots, the costliest is halved: a last
    round of one cohort beside idle slots takes as long as a full round (and two half cohorts
    on two GPUs finish sooner than one full cohort on one). The longest cohorts go first, so no
    long one starts last beside idle slots. A cohort logs its trials only when it ends, so the
    target bounds what a stopped driver or a job's time limit loses.
    """
    model = model or CostModel(device)
    target = target_s or TARGET_S[device_type(device)]

    def cost(cohort: list[TrialSpec]) -> tuple[float, int]:
        return model.seconds(cohort), _cost(cohort)

    groups: dict[tuple, list[TrialSpec]] = {}
    for spec in specs:
        groups.setdefault(cohort_key(spec), []).append(spec)
    cohorts: list[list[TrialSpec]] = []
    for trials in groups.values():
        trials.sort(key=_demos)
        size = cohort_size or capacity(trials[0].kind, device)
        cohorts.extend(_cut(trials, size, lambda c: model.seconds(c) <= target))
    while len(cohorts) % slots and max(map(len, cohorts)) > 1:
        i = max(range(len(cohorts)), key=lambda j: (len(cohorts[j]) > 1, cost(cohorts[j])))
        cohorts[i : i + 1] = _split(cohorts[i], 2)
    return sorted(cohorts, key=cost, reverse=True)
