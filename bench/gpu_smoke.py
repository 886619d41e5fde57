"""The GPU smoke check: does every row the shipped sweeps use run on this GPU with CUDA graphs
on, and compute what it computes without them?

    make gpu-smoke                  # or: python -m bench.gpu_smoke (bench/gpu.sh runs it)

`sweeps/gpu_smoke.yaml` holds one franka_debug-sized trial of each row (the policy kinds, the
observation modes, the methods, the pretrained base, every task) and two seeds, run in three
parts, each through the whole engine in a driver process of its own (Ray, MLflow on SQLite):
with graphs on, seed 0 with `--cohort-size 1` (every row alone) and seeds 0 and 1 with
`--cohort-size 2` (every row in two-trial cohorts, rows that may share a cohort mixed as a
sweep mixes them); then seed 0 alone under ANCHORSWEEP_CUDA_GRAPH=0, EAGER_COHORTS at once (an
eager trial of this size waits on kernel launches, not on the GPU). A trial passes when it
finished and replayed its graphs (tag cuda_graph 'on': no fallback) and, where the eager run
has it, each of S@1..S@3 and S_train is within TOL_EPISODES episodes of the eager run's: the
seed-0 trial alone and in its pair both against its eager run, since a trial's result does not
depend on its cohort (MuJoCo Warp's contact solve is not bitwise repeatable, so a rollout on a
tolerance's edge can flip). A row passes when all its trials do. Writes
bench/results/<card>_<commit>/gpu_smoke.json (pass or fail per row, times, package versions,
commit); exits 1 when a row fails, 2 without a GPU.

A change to core/, sim/, policies/ or workers/ lands with a smoke result of a commit at or
after it (bench/README.md).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
import yaml

from bench.common import device_info, results_dir, write_json
from orchestrator.engine.sweepfile import load_sweep
from workers.spec import TrialSpec

SWEEP = Path(__file__).parents[1] / "sweeps" / "gpu_smoke.yaml"
TOL_EPISODES = 1
"""Episodes per region by which a graph run's success may differ from the eager run's."""
COMPARED = ("S_1", "S_2", "S_3", "S_train")


def row_name(spec: TrialSpec) -> str:
    """What distinguishes a row: task, method, policy kind (and its locality knob), what it
    sees, a pretrained base."""
    kind = spec.policy.kind + ("+fourier" if spec.policy.fourier_scale else "")
    base = " +base" if spec.pretrain.demos else ""
    return f"{spec.task} {spec.method} {kind} {spec.observation.mode}{base}"


PARTS = {"lone": ([0], 1), "pairs": ([0, 1], 2)}
"""Graph-run part -> (its seeds, trials per cohort); the eager run is the lone part's seeds."""
EAGER_COHORTS = 4
"""Cohorts at once on the GPU in the eager run."""


def parts(folder: Path) -> dict[str, Path]:
    """The smoke sweep's parts as sweep files in `folder`, named gpu_smoke_<part>."""
    data = yaml.safe_load(SWEEP.read_text())
    out = {}
    for part, (seeds, _) in PARTS.items():
        out[part] = folder / f"gpu_smoke_{part}.yaml"
        out[part].write_text(yaml.safe_dump({**data, "name": f"gpu_smoke_{part}", "seeds": seeds}))
    return out


def _sweep(path: Path, uri: str, reports: Path, size: int, at_once: int, graphs: bool):
    """Runs a sweep file through the engine in a driver process, cohorts of `size` trials,
    `at_once` of them on the GPU: (seconds, exit code)."""
    env = dict(os.environ)
    if not graphs:
        env["ANCHORSWEEP_CUDA_GRAPH"] = "0"
    cmd = [sys.executable, "-m", "orchestrator", "sweep", str(path), "--tracking-uri", uri]
    cmd += ["--reports-dir", str(reports), "--cohort-size", str(size)]
    cmd += ["--cohorts-per-gpu", str(at_once)]
    start = time.perf_counter()
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    print(out.stdout[-1500:], out.stderr[-1500:], sep="\n", flush=True)
    return time.perf_counter() - start, out.returncode


def _runs(uri: str) -> dict[str, tuple[str, dict, dict]]:
    """trial id -> (status, tags, metrics) of every trial run in the store."""
    from mlflow import MlflowClient

    client = MlflowClient(uri)
    ids = [e.experiment_id for e in client.search_experiments()]
    runs = client.search_runs(ids, "tags.`anchorsweep.role` = 'trial'", max_results=1000)
    return {r.data.tags["trial_id"]: (r.info.status, r.data.tags, r.data.metrics) for r in runs}


def _verdict(spec: TrialSpec, g, e, reference: bool) -> dict:
    """One graph-run trial against its eager run (where `reference`: the eager run has it)."""
    if g is None or g[0] != "FINISHED":
        return {"ok": False, "why": "not FINISHED with graphs on"}
    if g[1].get("cuda_graph") != "on":
        return {"ok": False, "why": f"cuda_graph tag {g[1].get('cuda_graph')!r}, not 'on'"}
    if not reference:
        return {"ok": True}
    if e is None or e[0] != "FINISHED":
        return {"ok": False, "why": "not FINISHED in the eager run"}
    n = spec.eval.episodes_per_region
    diff = {k: abs(g[2][k] - e[2][k]) for k in COMPARED}
    return {
        "ok": all(d * n <= TOL_EPISODES + 1e-9 for d in diff.values()),
        "episodes_apart": max(d * n for d in diff.values()),
        "graph": {k: g[2][k] for k in COMPARED},
        "eager": {k: e[2][k] for k in COMPARED},
    }


def compare(specs: list[TrialSpec], on: dict[str, dict], off: dict) -> list[dict]:
    """One row per row_name: the verdict of each of its trials in each graph-run part (`on`:
    part -> that part's runs), and the largest success difference from the eager runs `off`."""
    rows: dict[str, dict] = {}
    eager_seeds = PARTS["lone"][0]
    for part, (seeds, _) in PARTS.items():
        for spec in (s for s in specs if s.seed in seeds):
            row = rows.setdefault(row_name(spec), {"row": row_name(spec), "trials": [], "ok": True})
            g, e = on[part].get(spec.trial_id), off.get(spec.trial_id)
            trial = {"part": part, "trial_id": spec.trial_id, "seed": spec.seed}
            trial |= _verdict(spec, g, e, spec.seed in eager_seeds)
            row["trials"].append(trial)
            row["ok"] &= trial["ok"]
    return list(rows.values())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--keep", type=Path, help="keep the stores in this folder")
    args = p.parse_args(argv)
    if not torch.cuda.is_available():
        print("gpu_smoke: no CUDA device here; the smoke check runs on a GPU")
        return 2
    specs = load_sweep(SWEEP).specs
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        files, times, codes = parts(folder), {}, {}
        uris = {part: f"sqlite:///{folder / f'graphs_on_{part}.db'}" for part in PARTS}
        for part, (_, size) in PARTS.items():
            key = f"graphs_on_{part}"
            # One cohort at a time: with two per GPU the planner would halve a pair to fill
            # whole rounds when the rows are odd in number, and that row would never run as a
            # two-trial cohort.
            times[key], codes[key] = _sweep(
                files[part], uris[part], folder / f"reports_{part}", size, 1, graphs=True
            )
        eager = f"sqlite:///{folder / 'graphs_off.db'}"
        times["graphs_off_lone"], codes["graphs_off_lone"] = _sweep(
            files["lone"], eager, folder / "reports_off", 1, EAGER_COHORTS, graphs=False
        )
        rows = compare(specs, {part: _runs(uri) for part, uri in uris.items()}, _runs(eager))
    ok = all(r["ok"] for r in rows)
    for r in rows:
        worst = max((t.get("episodes_apart", 0) for t in r["trials"]), default=0)
        print(f"{'pass' if r['ok'] else 'FAIL'}  {r['row']:<42} episodes apart <= {worst:g}")
    print(", ".join(f"{k} {v:.0f} s" for k, v in times.items()), "pass" if ok else "FAIL")
    info = device_info("cuda")
    path = write_json(
        results_dir(info) / "gpu_smoke.json",
        {
            **info, "ok": ok, "rows": rows, "seconds": times, "exit_codes": codes,
            "tolerance_episodes": TOL_EPISODES, "trials": len(specs),
        },
    )  # fmt: skip
    print(f"wrote {path}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
