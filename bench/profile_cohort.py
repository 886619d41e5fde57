"""Profile of one cohort on this device: wall time per phase (collection, Stage 1, deviation
scoring, Stage 2, evaluation) with the GPU's utilisation and memory in each, then, under
torch.profiler, the GPU's kernel and host<->device copy time over the whole cohort.

    python -m bench.profile_cohort              # a GPU: the 64 trials of sweeps/bench_sim_gpu.yaml
    python -m bench.profile_cohort --trials 1   # a CPU smoke run on sweeps/bench_sim_cpu.yaml
    python -m bench.profile_cohort --sweep sweeps/bench_mechanism_gpu.yaml   # the mechanism cohorts

The sweep's trials are grouped as the engine groups them (workers.keys.cohort_key: one cohort per
policy kind, observation mode and so on), each group one cohort. After one untimed warm-up trial
per cohort the cohorts run plain while nvidia-smi samples utilisation (the share of time a kernel
ran) and memory every SAMPLE_MS, each sample set against the phase running then. On a GPU it then
runs again under the profiler, which records device activity only (host-side op tracing of a
cohort's millions of launches would not fit in memory): the sum of kernel and copy durations and
the busy share of the run (the union of both). Ray and MLflow overhead is bench_sweep's engine
row against its cohort row. Writes bench/results/profile_<cpu|gpu>.json (with --sweep,
profile_<sweep name>_<cpu|gpu>.json); with --no-control-graph (the control step launched kernel
by kernel around the physics graph, and the policy's chunks decoded kernel by kernel: the state
before sim.env.ControlStep's and Ensemble.chunk_sampler's graphs) profile_no_control_graph_...,
the before of a before/after pair.
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from datetime import datetime
from pathlib import Path

import torch
from torch.autograd import DeviceType
from torch.profiler import ProfilerActivity, profile

from bench.bench_sweep import SWEEPS, phase_seconds, warm_up_spec
from bench.common import write
from core import graphs
from orchestrator.engine.sweepfile import load_sweep
from workers import sim_cohort
from workers.cohort import pick_device, run_cohort
from workers.keys import cohort_key

SAMPLE_MS = 200
SMI = ["nvidia-smi", "--query-gpu=timestamp,utilization.gpu,memory.used", "--format=csv,noheader,nounits"]  # fmt: skip


def _union(spans: list[tuple[int, int]]) -> int:
    """Length of the union of (start, end) spans, in their unit."""
    total, reach = 0, None
    for start, end in sorted(spans):
        if reach is None or end > reach:
            total += end - (start if reach is None else max(start, reach))
            reach = end
    return total


def _samples(text: str) -> list[tuple[float, float, float]]:
    """nvidia-smi loop output -> (unix time, utilisation %, memory MiB) per line."""
    out = []
    for line in text.splitlines():
        parts = [p.strip() for p in line.split(",")]
        try:
            stamp = datetime.strptime(parts[0], "%Y/%m/%d %H:%M:%S.%f").timestamp()
            out.append((stamp, float(parts[1]), float(parts[2])))
        except (ValueError, IndexError):  # a partial last line, or [N/A]
            continue
    return out


def by_phase(spans: list[tuple[str, float, float]], samples) -> dict:
    """Per phase: mean utilisation %, peak memory MiB and sample count of the samples inside."""
    rows: dict[str, dict] = {}
    for name, a, b in spans:
        for t, util, mem in samples:
            if a <= t < b:
                row = rows.setdefault(name, {"util_sum": 0.0, "samples": 0, "memory_mib": 0.0})
                row["util_sum"] += util
                row["samples"] += 1
                row["memory_mib"] = max(row["memory_mib"], mem)
    return {
        k: {"gpu_util_pct": r["util_sum"] / r["samples"], "memory_mib": r["memory_mib"],
            "samples": r["samples"]}
        for k, r in rows.items()
    }  # fmt: skip


def device_time(events) -> dict | None:
    """Kineto's device activity -> seconds of kernels, memsets and copies per direction, the
    busy seconds (their union) and the span from first to last; None if there was none (a
    container that withholds CUPTI, say)."""
    out = {"kernel_s": 0.0, "memset_s": 0.0, "copies": 0}
    spans = []
    for e in events:
        # is_user_annotation is newer than some torch builds the GPU machine may have.
        annotation = getattr(e, "is_user_annotation", lambda: False)()
        if e.device_type() != DeviceType.CUDA or annotation:
            continue
        spans.append((e.start_ns(), e.end_ns()))
        name, seconds = e.name(), e.duration_ns() / 1e9
        if name.startswith("Memcpy"):
            key = f"copy_{next((d for d in ('HtoD', 'DtoH', 'DtoD') if d in name), 'other')}_s"
            out[key] = out.get(key, 0.0) + seconds
            out["copies"] += 1
        else:
            out["memset_s" if name.startswith("Memset") else "kernel_s"] += seconds
    if not spans:
        return None
    out["busy_s"] = _union(spans) / 1e9
    out["span_s"] = (max(b for _, b in spans) - min(a for a, _ in spans)) / 1e9
    return out


def _gpu_id() -> str:
    """nvidia-smi's id of the GPU torch uses (it ignores CUDA_VISIBLE_DEVICES)."""
    return f"GPU-{torch.cuda.get_device_properties(0).uuid}"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sweep", type=Path, help="default: the device's sim bench sweep")
    p.add_argument("--trials", type=int, help="first trials of the sweep (default: all)")
    p.add_argument(
        "--no-control-graph",
        action="store_true",
        help="launch the rollouts' torch work kernel by kernel",
    )
    args = p.parse_args(argv)
    name = "profile"
    if args.no_control_graph:
        graphs.CONTROL_GRAPH, name = False, "profile_no_control_graph"
    device = pick_device()
    gpu = device.startswith("cuda")
    sweep = load_sweep(args.sweep or SWEEPS / f"bench_sim_{'gpu' if gpu else 'cpu'}.yaml")
    if args.sweep:
        name = f"{name}_{sweep.name}"
    specs = sweep.specs[: args.trials]
    cohorts: dict[tuple, list] = {}
    for spec in specs:
        cohorts.setdefault(cohort_key(spec), []).append(spec)
    for cohort in cohorts.values():
        run_cohort([warm_up_spec(cohort[0])], device)

    spans: list[tuple[str, float, float]] = []
    listener = lambda *span: spans.append(span)  # noqa: E731
    sim_cohort.PHASE_LISTENERS.append(listener)
    log = tempfile.TemporaryFile("w+")  # a file, not a pipe: nothing blocks nvidia-smi
    smi = (
        subprocess.Popen([*SMI, "-i", _gpu_id(), "-lms", str(SAMPLE_MS)], stdout=log)
        if gpu else None
    )  # fmt: skip
    try:
        start, results, cohort_wall = time.perf_counter(), [], []
        for cohort in cohorts.values():
            began = time.perf_counter()
            results += run_cohort(cohort, device)
            cohort_wall.append(time.perf_counter() - began)
        wall = time.perf_counter() - start
    finally:
        sim_cohort.PHASE_LISTENERS.remove(listener)
        if smi:
            smi.terminate()
            smi.wait()
    log.seek(0)
    samples = _samples(log.read())
    phases = phase_seconds(results)
    util = by_phase(spans, samples)
    payload = {
        "benchmark": "profile_cohort",
        "sweep": sweep.name,
        "n_trials": len(specs),
        "cohorts": [len(c) for c in cohorts.values()],
        "cohort_wall_s": cohort_wall,
        "control_graph": graphs.CONTROL_GRAPH,
        "wall_s": wall,
        "phases_s": phases,
        "phase_gpu": util,
        "gpu_samples": samples,
        "profiled": None,
    }
    write(name, device, payload)  # now, so that a failed profiled run keeps the split
    profiled = None
    if gpu:
        with profile(activities=[ProfilerActivity.CUDA]) as prof:
            for cohort in cohorts.values():
                run_cohort(cohort, device)
        profiled = device_time(prof.profiler.kineto_results.events())

    print(
        f"{len(specs)} trials of {sweep.name} in {len(cohorts)} cohort(s) on {device}: {wall:.1f} s"
        f" ({', '.join(f'{len(c)} in {s:.1f} s' for c, s in zip(cohorts.values(), cohort_wall))})"
    )
    print(f"{'phase':<10} {'wall s':>8} {'GPU util %':>11} {'memory MiB':>11}")
    for key, seconds in phases.items():
        u = util.get(key[:-2])
        cols = (
            f"{u['gpu_util_pct']:>11.0f} {u['memory_mib']:>11.0f}" if u else f"{'-':>11} {'-':>11}"
        )
        print(f"{key[:-2]:<10} {seconds:>8.1f} {cols}")
    if samples:
        mean = sum(s[1] for s in samples) / len(samples)
        print(
            f"whole cohort: GPU util {mean:.0f} %, peak memory {max(s[2] for s in samples):.0f} MiB"
        )
    if profiled and profiled["span_s"] > 0:
        busy = profiled["busy_s"] / profiled["span_s"]
        print(f"profiled: {profiled}; GPU busy {busy:.0%} of {profiled['span_s']:.1f} s")
    print(write(name, device, {**payload, "profiled": profiled}))


if __name__ == "__main__":
    main()
