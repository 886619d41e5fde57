"""Stop latency: seconds from SIGTERM or SIGINT to the exit of a driver stopped mid-sweep.

    python -m bench.bench_stop [--stops 10] [--trials 32] [--cohort-size 8] [--n-eval 20000]

Each stop runs a fresh surrogate sweep (its own experiment in one temporary SQLite store) in a
driver process of its own, which joins one local Ray cluster through RAY_ADDRESS (a driver that
starts its own cluster shuts it down after the store is settled, which adds Ray's shutdown to
its exit). The signal goes as soon as the store shows the first FINISHED trial: the driver is
then logging its first cohort, with that cohort's other results in hand and the next cohorts'
claims open, the case where a stop has the most to do. --stops of each signal, alternating.
Per stop: the latency, the exit code, the trial runs created and results logged after the
signal, and what the store holds afterwards (runs RUNNING, the parent's status). The load
average before and after says what else the machine ran. Writes bench/results/stop_cpu.json.
"""

from __future__ import annotations

import argparse
import os
import secrets
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import write
from orchestrator.cli import positive_int
from orchestrator.engine.cluster import ray_cluster

SIGNALS = (signal.SIGTERM, signal.SIGINT)
POLL_S = 0.05
"""How often the store is read for the first FINISHED trial."""
START_S = 600
"""Longest a driver may take to its first result (minutes on a loaded 2-core machine)."""


def _sigint_as_at_a_terminal() -> None:
    # A benchmark started in the background inherits SIGINT ignored (POSIX shells ignore it for
    # background jobs); the driver must take Ctrl-C as it does at a terminal.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _sweep(folder: Path, trials: int, n_eval: int) -> tuple[str, Path]:
    name = f"stop_{secrets.token_hex(4)}"
    path = folder / f"{name}.yaml"
    path.write_text(
        f"name: {name}\nbase: surrogate\nset:\n  method: aca\n  surrogate.n_eval: {n_eval}\n"
        f"seeds: {trials}\n"
    )
    return name, path


def _experiment_runs(client, name: str) -> list:
    exp = client.get_experiment_by_name(name)
    return [] if exp is None else client.search_runs([exp.experiment_id], "", max_results=5000)


def _first_finished(client, name: str, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + START_S
    while time.monotonic() < deadline and proc.poll() is None:
        if any(r.info.status == "FINISHED" for r in _experiment_runs(client, name)):
            return
        time.sleep(POLL_S)
    raise RuntimeError(f"the driver of {name} logged no trial (exit {proc.poll()})")


def stop_once(sig: signal.Signals, folder: Path, uri: str, address: str, args) -> dict:
    """One driver, stopped by `sig` as its first result is logged."""
    from mlflow import MlflowClient

    client = MlflowClient(uri)
    name, path = _sweep(folder, args.trials, args.n_eval)
    cmd = [sys.executable, "-m", "orchestrator", "sweep", str(path), "--tracking-uri", uri]
    cmd += ["--cohort-size", str(args.cohort_size), "--reports-dir", str(folder / "reports")]
    with open(folder / f"{name}.log", "w") as log:
        proc = subprocess.Popen(
            cmd, cwd=folder, env={**os.environ, "RAY_ADDRESS": address}, stdout=log,
            stderr=subprocess.STDOUT, preexec_fn=_sigint_as_at_a_terminal,
        )  # fmt: skip
        _first_finished(client, name, proc)
        sent_ms = time.time() * 1000
        start = time.monotonic()
        proc.send_signal(sig)
        rc = proc.wait()
        latency = time.monotonic() - start
    runs = _experiment_runs(client, name)
    trials = [r for r in runs if r.data.tags.get("anchorsweep.role") == "trial"]
    parents = [r.info.status for r in runs if r.data.tags.get("anchorsweep.role") == "sweep"]
    return {
        "signal": sig.name,
        "latency_s": latency,
        "exit_code": rc,
        "logged_after_signal": sum(
            r.info.status == "FINISHED" and r.info.end_time > sent_ms for r in trials
        ),
        "created_after_signal": sum(r.info.start_time > sent_ms for r in trials),
        "finished": sum(r.info.status == "FINISHED" for r in trials),
        "left_running": sum(r.info.status == "RUNNING" for r in runs),
        "parent": parents[0] if len(parents) == 1 else parents,
    }


def summarise(stops: list[dict]) -> list[dict]:
    """Per signal: how many stops, the median and max latency, and the worst of what each stop
    left (results logged after the signal at most, runs created after it, runs RUNNING)."""
    rows = []
    for sig in dict.fromkeys(s["signal"] for s in stops):
        mine = [s for s in stops if s["signal"] == sig]
        latency = [s["latency_s"] for s in mine]
        rows.append({
            "signal": sig, "stops": len(mine), "median_s": statistics.median(latency),
            "max_s": max(latency), "min_s": min(latency),
            "most_logged_after_signal": max(s["logged_after_signal"] for s in mine),
            "created_after_signal": sum(s["created_after_signal"] for s in mine),
            "left_running": sum(s["left_running"] for s in mine),
            "exit_codes": sorted({s["exit_code"] for s in mine}),
            "parents": sorted({str(s["parent"]) for s in mine}),
        })  # fmt: skip
    return rows


def _print(rows: list[dict]) -> None:
    print(f"{'signal':<8} {'stops':>5} {'median s':>9} {'max s':>7} {'logged after':>13} "
          f"{'created after':>14} {'left RUNNING':>13}  parent")  # fmt: skip
    for r in rows:
        print(
            f"{r['signal']:<8} {r['stops']:>5} {r['median_s']:>9.2f} {r['max_s']:>7.2f} "
            f"{r['most_logged_after_signal']:>13} {r['created_after_signal']:>14} "
            f"{r['left_running']:>13}  {'/'.join(r['parents'])}"
        )


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--stops", type=positive_int, default=10, help="stops per signal")
    p.add_argument("--trials", type=positive_int, default=32, help="trials of each sweep")
    p.add_argument("--cohort-size", type=positive_int, default=8)
    p.add_argument("--n-eval", type=positive_int, default=20_000, help="surrogate.n_eval")
    args = p.parse_args(argv)
    load_before = os.getloadavg()
    stops = []
    with tempfile.TemporaryDirectory() as tmp, ray_cluster(os.cpu_count()) as cluster:
        uri = f"sqlite:///{tmp}/mlflow.db"
        for i in range(args.stops * len(SIGNALS)):
            stops.append(
                stop_once(SIGNALS[i % len(SIGNALS)], Path(tmp), uri, cluster.address, args)
            )
            print(stops[-1], flush=True)
    rows = summarise(stops)
    _print(rows)
    path = write("stop", "cpu", {
        "benchmark": "stop", "trials": args.trials, "cohort_size": args.cohort_size,
        "n_eval": args.n_eval, "load_average_before": load_before,
        "load_average_after": os.getloadavg(), "rows": rows, "stops": stops,
    })  # fmt: skip
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
