"""The worker entry point: run a cohort of trials of one kind together on one device.

The orchestrator calls `run_cohort` inside a Ray task, and `run_base` in one for each pretrained
base before the cohorts that fine-tune it; `run_naive` is the one-trial, one-episode-at-a-time
baseline the sweep benchmark compares against.
"""

from __future__ import annotations

from collections.abc import Sequence

from workers.spec import TrialResult, TrialSpec


def pick_device(device: str | None = None) -> str:
    """'cuda' when a GPU is visible (and not overridden), else 'cpu'."""
    if device is not None:
        return device
    import torch  # here, not at the top: the driver imports this module and needs no torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def cohort_capacity(kind: str, device: str) -> int:
    """How many trials one cohort task holds on this device."""
    if kind == "surrogate":
        return 64
    return 64 if device.startswith("cuda") else 4


def run_cohort(specs: Sequence[TrialSpec], device: str | None = None) -> list[TrialResult]:
    """Runs every spec (all of one kind) and returns their results in the same order."""
    if not specs:
        return []
    kinds = {s.kind for s in specs}
    if len(kinds) != 1:
        raise ValueError(f"kind: a cohort holds one kind of trial, got {sorted(kinds)}")
    device = pick_device(device)
    # The trial modules load torch (and the simulator); here, not at the top, because the driver
    # imports this module for cohort_capacity and must stay torch-free.
    if kinds == {"surrogate"}:
        from workers.surrogate import run_surrogate_cohort

        return run_surrogate_cohort(list(specs))
    from workers.sim_cohort import run_sim_cohort

    return run_sim_cohort(list(specs), device=device)


def run_naive(spec: TrialSpec, device: str | None = None) -> TrialResult:
    """One trial alone, every episode simulated one at a time (the benchmark's baseline)."""
    device = pick_device(device)
    # Deferred for the same reason as in run_cohort.
    if spec.kind == "surrogate":
        from workers.surrogate import run_surrogate_cohort

        return run_surrogate_cohort([spec])[0]
    from workers.sim_cohort import run_sim_cohort

    return run_sim_cohort([spec], device=device, naive=True)[0]


def run_base(spec: TrialSpec, device: str | None = None) -> tuple[dict[str, float], bytes]:
    """Trains the pretrained base of a sim spec into the cache, or finds it there; returns its
    info and its checkpoint file's bytes (no torch object, so the driver logs it torch-free,
    from whichever node trained it)."""
    device = pick_device(device)
    # Deferred for the same reason as in run_cohort.
    import torch

    from workers.pretrain import cached_base

    # As run_sim_cohort sets torch, so a base trained here equals one a cohort would train.
    torch.manual_seed(0)
    if device == "cpu":
        torch.set_num_threads(1)
    path, info = cached_base(spec, device)
    return info, path.read_bytes()
