"""Scaling over devices: one sweep through the whole engine on one slot, then on every slot.

    python -m bench.bench_scaling --cohort-size 16      # anchor-count sweep, 1 GPU vs all GPUs
    python -m bench.bench_scaling                       # on a CPU: the surrogate sweep, 1 vs all cores

A slot is a GPU where the machine has any (one cohort task per GPU), else a CPU core. Each run is
a fresh interpreter with its own MLflow store, so the second run finds nothing finished: the
one-slot run sees only GPU 0 (CUDA_VISIBLE_DEVICES) or starts Ray with one CPU. Both runs cut the
sweep into the same cohorts (--cohort-size), so the slots differ and nothing else. Prints trials/hour
of both and the scaling efficiency (all-slot rate / (slots x one-slot rate)); writes
bench/results/scaling_<cpu|gpu>.json with the card and the slot count.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from bench.bench_sweep import engine_row, fresh
from bench.common import write
from orchestrator.engine.sweepfile import load_sweep

SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"


def _slots() -> tuple[str, int]:
    import torch

    if torch.cuda.is_available():
        return "cuda", torch.cuda.device_count()
    return "cpu", os.cpu_count() or 1


def _run(sweep_path: str, slots: int, device: str, cohort_size: int | None) -> dict:
    """One engine run on `slots` slots, in this (fresh) interpreter: Ray reads
    CUDA_VISIBLE_DEVICES when the sweep starts its cluster."""
    if device == "cuda":
        os.environ["CUDA_VISIBLE_DEVICES"] = ",".join(str(i) for i in range(slots))
    return engine_row(
        load_sweep(Path(sweep_path)),
        cohort_size=cohort_size,
        num_cpus=slots if device == "cpu" else None,
        cohorts_per_gpu=1,  # a slot is a whole GPU, so the two runs differ in GPUs alone
    )


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sweep", type=Path, help="default: anchor_count.yaml on a GPU")
    p.add_argument("--slots", type=int, help="slots of the second run (default: all)")
    p.add_argument("--cohort-size", type=int, help="trials per cohort task in both runs")
    args = p.parse_args(argv)
    device, available = _slots()
    slots = args.slots or available
    sweep = args.sweep or SWEEPS / (
        "anchor_count.yaml" if device == "cuda" else "bench_surrogate.yaml"
    )
    one = {"slots": 1, **fresh(_run, str(sweep), 1, device, args.cohort_size)}
    every = {"slots": slots, **fresh(_run, str(sweep), slots, device, args.cohort_size)}
    efficiency = every["trials_per_hour"] / (slots * one["trials_per_hour"])
    print(f"sweep {sweep.name} on {device}: {slots} slot(s)")
    print(f"{'slots':>5} {'trials':>7} {'wall s':>9} {'trials/hour':>12}")
    for r in (one, every):
        print(f"{r['slots']:>5} {r['trials']:>7} {r['wall_s']:>9.1f} {r['trials_per_hour']:>12.0f}")
    print(f"scaling efficiency {efficiency:.2f} (goal >= 0.90 of linear)")
    payload = {
        "benchmark": "scaling",
        "sweep": os.path.relpath(sweep, SWEEPS.parent),
        "slot_kind": "gpu" if device == "cuda" else "cpu",
        "cohort_size": args.cohort_size,
        "rows": [one, every],
        "efficiency": efficiency,
    }
    print(write("scaling", device, payload))


if __name__ == "__main__":
    main()
