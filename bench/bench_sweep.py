"""Sweep throughput: trials/hour of one fixed sweep on this device, cohort path against naive path.

    python -m bench.bench_sweep                     # --kind sim once the sim worker exists
    python -m bench.bench_sweep --kind surrogate    # the analytic surrogate (milliseconds a trial)

Rows, all in one run and on the same trials (sweeps/bench_surrogate.yaml, or for sim
sweeps/bench_sim_gpu.yaml on a GPU and the CPU-sized sweeps/bench_sim_cpu.yaml on a CPU):
- naive: `workers.cohort.run_naive`, one trial at a time (one episode at a time for sim), on the
  first --naive-trials trials, scaled to trials/hour;
- cohort: `workers.cohort.run_cohort` on cohorts of the device's capacity (or of each
  --cohort-size), every trial;
- engine: the whole sweep engine (Ray task per cohort, MLflow logging to a
  temporary SQLite store, report), every trial; once per --cohorts-per-gpu value on a GPU
  (engine/2: two cohort tasks share the GPU, so one's simulation overlaps the other's training).
naive and cohort each run in a fresh interpreter after one untimed warm-up trial, so neither is
charged the one-off start-up (imports, CUDA context) nor helped by caches the other warmed.
--rows picks which of them run; rows of an earlier run at the same commit on the same device and
sweep are kept unless run again, so the rows can be measured in separate runs.
Writes bench/results/sweep[_surrogate]_<cpu|gpu>.json, or sweep_<stem>_<cpu|gpu>.json for --sweep.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import multiprocessing
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from bench.common import device_info, result_path, write
from orchestrator.cli import positive_int
from orchestrator.engine.cluster import COHORTS_PER_GPU
from orchestrator.engine.cohorts import plan_cohorts
from orchestrator.engine.sweep import SweepOptions, run_sweep
from orchestrator.engine.sweepfile import load_sweep
from workers.cohort import pick_device, run_cohort, run_naive
from workers.spec import TrialSpec

SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"
ROWS = ("naive", "cohort", "engine")


def _default_kind() -> str:
    return "sim" if importlib.util.find_spec("workers.sim_cohort") else "surrogate"


def _default_sweep(kind: str, device: str) -> Path:
    if kind == "surrogate":
        return SWEEPS / "bench_surrogate.yaml"
    return SWEEPS / ("bench_sim_gpu.yaml" if device.startswith("cuda") else "bench_sim_cpu.yaml")


def _row(path: str, trials: int, wall_s: float) -> dict:
    return {
        "path": path,
        "trials": trials,
        "wall_s": wall_s,
        "trials_per_hour": 3600 * trials / wall_s,
    }


def warm_up_spec(spec: TrialSpec) -> TrialSpec:
    """The smallest trial of spec's kind that runs every stage: compiles kernels and starts the
    CUDA context without charging either path for it."""
    if spec.kind == "surrogate":
        return spec
    fields = spec.model_dump(exclude={"N_A", "N_probe", "N_bd", "k"})
    fields.update(N=10, K=1, train={**fields["train"], "stage1_epochs": 0.01, "min_steps": 5,
                  "warmup_steps": 0, "stage2_epochs": 0.01}, eval={**fields["eval"], "episodes_per_region": 1})  # fmt: skip
    return TrialSpec(**fields)


def phase_seconds(results) -> dict:
    """Seconds per phase summed over cohorts (each trial carries its cohort's timings)."""
    out: dict[str, float] = {}
    for timings in {tuple(sorted(r.timings.items())) for r in results}:
        for k, v in timings:
            if k.endswith("_s"):
                out[k] = out.get(k, 0.0) + v
    return out


def _naive(specs, device: str) -> dict:
    run_naive(warm_up_spec(specs[0]), device)
    start = time.perf_counter()
    results = [run_naive(spec, device) for spec in specs]
    return {
        **_row("naive", len(specs), time.perf_counter() - start),
        "phases_s": phase_seconds(results),
    }


def _cohort(specs, device: str, size: int | None = None) -> dict:
    """size: trials per cohort (None: the device's capacity)."""
    run_cohort([warm_up_spec(specs[0])], device)
    start = time.perf_counter()
    cohorts = plan_cohorts(specs, device, cohort_size=size)
    results = [r for cohort in cohorts for r in run_cohort(cohort, device)]
    path = "cohort" if size is None else f"cohort@{size}"
    return {
        **_row(path, len(specs), time.perf_counter() - start),
        "cohorts": len(cohorts),
        "phases_s": phase_seconds(results),
    }


def fresh(fn, *args) -> dict:
    """fn(*args) in a new interpreter (spawned, so no state is inherited from this one)."""
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(fn, *args).result()


def engine_row(sweep, **options) -> dict:
    """The whole engine (Ray, MLflow in a temporary SQLite store, report) on every trial;
    options are further SweepOptions fields."""
    with tempfile.TemporaryDirectory() as tmp:
        opts = SweepOptions(
            f"sqlite:///{tmp}/mlflow.db", reports_dir=Path(tmp) / "reports", **options
        )
        start = time.perf_counter()
        summary = run_sweep(sweep, opts)
        row = _row("engine", summary.ran, time.perf_counter() - start)
    return {**row, "failed": len(summary.failures)}


def earlier_rows(path: Path, device: str, sweep: str) -> list[dict]:
    """The rows of path if it was written at this commit, on this device, for this sweep."""
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    here = device_info(device)
    same = (
        all(old.get(k) == here[k] for k in ("device_name", "commit")) and old.get("sweep") == sweep
    )
    return old.get("rows", []) if same else []


def merge_rows(rows: list[dict], row: dict) -> list[dict]:
    """rows with row in place of the one of the same path (or added at the end)."""
    paths = [r["path"] for r in rows]
    if row["path"] in paths:
        return [row if r["path"] == row["path"] else r for r in rows]
    return [*rows, row]


def cohort_vs_naive(rows: list[dict]) -> float | None:
    """The first cohort row's trials/hour over the naive row's (None until both are measured)."""
    naive = next((r for r in rows if r["path"] == "naive"), None)
    cohort = next((r for r in rows if r["path"].startswith("cohort")), None)
    return cohort["trials_per_hour"] / naive["trials_per_hour"] if naive and cohort else None


def _print(rows: list[dict], device: str, sweep_name: str) -> None:
    print(f"sweep {sweep_name} on {device}")
    print(f"{'path':<11} {'trials':>7} {'wall s':>9} {'trials/hour':>12} {'x naive':>8}")
    naive = next((r["trials_per_hour"] for r in rows if r["path"] == "naive"), float("nan"))
    for r in rows:
        speed = r["trials_per_hour"] / naive
        print(
            f"{r['path']:<11} {r['trials']:>7} {r['wall_s']:>9.2f} {r['trials_per_hour']:>12.0f} {speed:>8.1f}"
        )
        if r.get("phases_s"):
            print("         " + ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in r["phases_s"].items()))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kind", choices=("sim", "surrogate"), default=_default_kind())
    p.add_argument("--sweep", type=Path, help="default: the kind's (and device's) bench sweep")
    p.add_argument(
        "--naive-trials", type=int, help="default: 1 for sim on a GPU, 2 on a CPU, every surrogate"
    )
    p.add_argument(
        "--cohort-size",
        type=positive_int,
        nargs="+",
        help="cohort rows at these sizes (default: capacity)",
    )
    p.add_argument(
        "--rows", nargs="+", choices=ROWS, default=list(ROWS), help="which paths to time"
    )
    p.add_argument(
        "--cohorts-per-gpu",
        type=positive_int,
        nargs="+",
        default=[COHORTS_PER_GPU],
        help="engine rows, GPU only (default: the sweep's own)",
    )
    args = p.parse_args(argv)
    device = pick_device()
    sweep = load_sweep(args.sweep or _default_sweep(args.kind, device))
    specs = sweep.specs
    sim_naive = 1 if device.startswith("cuda") else 2
    n_naive = args.naive_trials or (sim_naive if args.kind == "sim" else len(specs))
    # One file per sweep: a --sweep run must not replace the default sweep's rows.
    default_name = {"sim": "sweep", "surrogate": "sweep_surrogate"}[args.kind]
    name = f"sweep_{sweep.path.stem}" if args.sweep else default_name
    sweep_rel = os.path.relpath(sweep.path, SWEEPS.parent)
    out = result_path(name, device)
    rows = earlier_rows(out, device, sweep_rel)

    def add(row: dict):
        # Written after every row, so a run cut off part-way keeps what it measured.
        nonlocal rows
        rows = merge_rows(rows, row)
        payload = {
            "benchmark": "sweep",
            "kind": args.kind,
            "sweep": sweep_rel,
            "n_trials": len(specs),
            "rows": rows,
            "cohort_vs_naive": cohort_vs_naive(rows),
            "note": "naive trials/hour is measured on the first `trials` trials of the sweep",
        }
        write(name, device, payload)

    if "naive" in args.rows:
        add(fresh(_naive, specs[:n_naive], device))
    if "cohort" in args.rows:
        for size in args.cohort_size or [None]:
            add(fresh(_cohort, specs, device, size))
    if "engine" in args.rows:
        shares = args.cohorts_per_gpu if device.startswith("cuda") else [1]
        for c in shares:
            row = engine_row(sweep, cohorts_per_gpu=c)
            add({**row, "path": "engine" if c == 1 else f"engine/{c}"})
    _print(rows, device, sweep.name)
    print(out)


if __name__ == "__main__":
    main()
