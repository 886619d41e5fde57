"""The Optuna search end to end on the surrogate trial, with real Ray, Optuna and MLflow: it
recovers the known optimal K; a SIGKILLed driver's study finishes on restart with no trial lost
or duplicated; two drivers share a PostgreSQL study; a resumed study with another space is
refused; the dashboard serves on 127.0.0.1. One 2-CPU Ray cluster (conftest) serves them all;
drivers in subprocesses join it through RAY_ADDRESS."""

from __future__ import annotations

import json
import os
import re
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from collections import Counter
from pathlib import Path

import numpy as np
import optuna
import pytest
from optuna.trial import FixedTrial, TrialState

from analysis.kstar import k_star_for_budget
from orchestrator.cli import main
from orchestrator.engine.report import record
from orchestrator.search import (
    ATTR_DRIVER,
    ATTR_RETRY_OF,
    build_plan,
    fit_kstar,
    open_storage,
)
from workers.cohort import run_cohort

pytestmark = pytest.mark.slow

KNOWN_SETS = ["sigma=0.1", "surrogate.threshold=0.05", "layout=center_rect"]
"""The surrogate's known-answer workload: Stage 1 only (the base's method 'anchor'), N = 100,
d = 2, an interior K* (about 11 over seeds 0..7)."""
KNOWN_SEEDS = 8
K_TOLERANCE = 1.25
"""The best trial's K must lie within this factor of the brute-force optimum (K* = 11: 9..13)
and cost at most REGRET of objective; the fitted K* within K_FIT_TOLERANCE. Measured over
sampler seeds 0-9 at 40 trials, batch 4: best K = 11 in 9 of 10 runs, 10 in one (regret 0.010),
fitted K* 9.9-10.3."""
REGRET = 0.02
K_FIT_TOLERANCE = 1.5
COMPLETE = (TrialState.COMPLETE,)


def _flags(*pairs: str) -> list[str]:
    return [x for p in pairs for x in ("--set", p)]


def _known_truth() -> tuple[dict[int, float], list[dict]]:
    """The objective at every K by brute force (the same specs, in process), and the records a
    grid sweep over some of those K would have written."""
    plan = build_plan(100, "surrogate", "surrogate", KNOWN_SETS, seeds=KNOWN_SEEDS)
    truth, grid = {}, []
    for K in range(1, plan.space.K_max + 1):
        results = run_cohort(plan.specs(plan.space.suggest(FixedTrial({"K": K}))))
        means = {k: np.mean([r.metrics[k] for r in results]) for k in ("S_1", "S_2", "S_3")}
        truth[K] = plan.objective.value(means)
        if K in (2, 4, 6, 8, 10, 11, 12, 16, 24, 32, 48):
            grid += [record(r.spec, r.metrics) for r in results]
    return truth, grid


POSITIVE_SETS = ["layout=spread", "eval.episodes_per_region=8"]
"""The positive control (orchestrator.engine.bases: knn_positive_cpu) at N = 8 with few
episodes: the search holds the layout fixed, so its trials are the grid's own at the K they
share."""


def test_search_on_the_positive_control_lands_in_the_grids_k_star_interval(
    ray_cluster, sqlite_uri, tmp_path, monkeypatch
):
    """The sim's interior-K* capability on a real simulated learner, not the surrogate: the grid
    sweep's K* interval (every K of the space, two seeds) holds the search's best K, and the
    search report sets the two side by side."""
    monkeypatch.chdir(tmp_path)
    plan = build_plan(8, "knn_positive_cpu", "stack", POSITIVE_SETS, seeds=2)
    grid = []
    for K in range(1, plan.space.K_max + 1):
        results = run_cohort(plan.specs(plan.space.suggest(FixedTrial({"K": K}))))
        grid += [record(r.spec, r.metrics) for r in results]
    sweep = tmp_path / "reports" / "positive_grid"
    sweep.mkdir(parents=True)
    (sweep / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in grid))
    for r in grid:
        r["objective"] = plan.objective.value(r)
    ks = k_star_for_budget(grid, 8, "objective")
    storage = f"sqlite:///{tmp_path}/optuna.db"
    argv = ["search", "--N", "8", "--trials", "8", "--base", "knn_positive_cpu"]
    argv += [*_flags(*POSITIVE_SETS), "--seeds", "2", "--batch", "2", "--storage", storage]
    argv += ["--tracking-uri", sqlite_uri, "--reports-dir", str(tmp_path / "reports")]
    assert main(argv) == 0
    study = optuna.load_study(study_name="knn_positive_cpu-stack-N8", storage=storage)
    best_K = study.best_trial.params["K"]
    assert ks.ci[0] <= best_K <= ks.ci[1]
    summary = (tmp_path / "reports" / "search_knn_positive_cpu-stack-N8" / "summary.md").read_text()
    assert f"{ks.k_best} [{ks.ci[0]:g}, {ks.ci[1]:g}] (positive_grid)" in summary


def _mlflow_runs(uri: str, study_name: str):
    from mlflow import MlflowClient

    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(study_name)
    return client.search_runs([exp.experiment_id], max_results=5000)


def assert_mlflow_mirrors_study(uri: str, study) -> list:
    """One FINISHED child run per COMPLETE trial (value, params, tags, links both ways), no
    other FINISHED child runs, nothing left RUNNING; returns the parent runs."""
    runs = _mlflow_runs(uri, study.study_name)
    assert [r.info.run_name for r in runs if r.info.status == "RUNNING"] == []
    parents = [r for r in runs if r.data.tags["anchorsweep.role"] == "search"]
    children = [r for r in runs if r.data.tags["anchorsweep.role"] == "search_trial"]
    complete = {t.number: t for t in study.get_trials(states=COMPLETE)}
    finished = [r for r in children if r.info.status == "FINISHED"]
    numbers = Counter(int(r.data.tags["optuna.trial_number"]) for r in finished)
    assert set(numbers) == set(complete)
    assert set(numbers.values()) == {1}, f"trials logged twice: {numbers.most_common(3)}"
    parent_ids = {p.info.run_id for p in parents}
    for r in finished:
        t = complete[int(r.data.tags["optuna.trial_number"])]
        assert r.data.metrics["value"] == pytest.approx(t.value)
        assert r.data.params["K"] == str(t.params["K"])
        assert r.data.params["N_A"] == str(t.user_attrs["N_A"])
        assert r.data.tags["optuna.study"] == study.study_name
        assert r.data.tags["mlflow.parentRunId"] in parent_ids
        assert t.user_attrs["mlflow_run_id"] == r.info.run_id
    return parents


def test_search_recovers_the_known_optimal_K(ray_cluster, sqlite_uri, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    truth, grid = _known_truth()
    k_true = max(truth, key=truth.get)
    assert 4 <= k_true <= 30  # interior, or the test would prove little
    sweep = tmp_path / "reports" / "anchor_count_known"
    sweep.mkdir(parents=True)
    (sweep / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in grid))
    storage = f"sqlite:///{tmp_path}/optuna.db"
    argv = ["search", "--N", "100", "--trials", "40", "--task", "surrogate", *_flags(*KNOWN_SETS)]
    argv += ["--seeds", str(KNOWN_SEEDS), "--batch", "4", "--storage", storage]
    argv += ["--tracking-uri", sqlite_uri, "--reports-dir", str(tmp_path / "reports")]
    assert main(argv) == 0

    study = optuna.load_study(study_name="surrogate-surrogate-N100", storage=storage)
    trials = study.get_trials(states=COMPLETE)
    assert len(trials) == len(study.trials) == 40
    best_K = study.best_trial.params["K"]
    assert k_true / K_TOLERANCE <= best_K <= k_true * K_TOLERANCE
    assert truth[best_K] >= truth[k_true] - REGRET
    assert study.best_value == pytest.approx(truth[best_K])  # Ray's answer is the brute force's
    k_fit, _ = fit_kstar([t.params["K"] for t in trials], [t.value for t in trials])
    assert k_true / K_FIT_TOLERANCE <= k_fit <= k_true * K_FIT_TOLERANCE
    for t in trials:  # per-region values as user attrs, the objective their mean
        regions = [t.user_attrs[k] for k in ("S_1", "S_2", "S_3")]
        assert t.value == pytest.approx(np.mean(regions))
        assert len(t.user_attrs["per_seed"]) == KNOWN_SEEDS

    folder = tmp_path / "reports" / "search_surrogate-surrogate-N100"
    summary = (folder / "summary.md").read_text()
    grid_best = max({int(r["K"]) for r in grid}, key=lambda K: truth[K])
    assert f"| 100 | surrogate-surrogate-N100 | 40 | {study.best_value:.3f} | {best_K} |" in summary
    assert f"| {grid_best} [" in summary and "(anchor_count_known)" in summary
    best_rows = summary.split("## Best trial")[1]
    assert f"| value | {study.best_value:.3f} |" in best_rows
    assert not re.search(r"\d\.\d{4}", best_rows)  # shown to 3 decimals, the store keeps all
    assert (folder / "kstar.png").stat().st_size > 10_000
    (parent,) = assert_mlflow_mirrors_study(sqlite_uri, study)
    assert parent.info.status == "FINISHED"

    # Resuming runs only what is missing, and a met target runs nothing.
    values = {t.number: t.value for t in trials}
    assert main([*argv[:4], "44", *argv[5:]]) == 0
    assert main(argv) == 0
    study = optuna.load_study(study_name="surrogate-surrogate-N100", storage=storage)
    assert len(study.get_trials(states=COMPLETE)) == len(study.trials) == 44
    assert {n: study.trials[n].value for n in values} == values
    assert len(assert_mlflow_mirrors_study(sqlite_uri, study)) == 3


def _sigint_as_at_a_terminal() -> None:
    # A test run started in the background inherits SIGINT ignored (POSIX shells ignore it for
    # background jobs); the driver under test must get Ctrl-C as a user at a terminal does.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _driver(tmp_path: Path, argv: list[str], cluster, log: str) -> subprocess.Popen:
    env = {**os.environ, "RAY_ADDRESS": cluster.address}
    cmd = [sys.executable, "-m", "orchestrator", *argv]
    out = open(tmp_path / log, "w")  # noqa: SIM115 - closed with the process
    return subprocess.Popen(
        cmd, cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT,
        preexec_fn=_sigint_as_at_a_terminal,
    )  # fmt: skip


def _finish(proc: subprocess.Popen, tmp_path: Path, log: str, timeout: float = 200) -> str:
    rc = proc.wait(timeout=timeout)
    text = (tmp_path / log).read_text()
    assert rc == 0, text[-3000:]
    return text


def _wait_for_study(url: str, name: str, ready, timeout: float = 120) -> list:
    """Polls the study until `ready(trials)`; returns those trials."""
    storage = open_storage(url)  # one engine for every poll; waits out a schema being created
    deadline, trials = time.time() + timeout, []
    try:
        while time.time() < deadline:
            try:
                trials = optuna.load_study(study_name=name, storage=storage).get_trials()
            except KeyError:  # not created yet
                trials = []
            if ready(trials):
                return trials
            time.sleep(0.2)
    finally:
        storage.engine.dispose()
    raise AssertionError(f"study {name} never got ready: {Counter(t.state.name for t in trials)}")


def _slow_aca_argv(storage: str, uri: str, tmp_path: Path, trials: int) -> list[str]:
    """The full Stage-2 space on the surrogate; n_eval makes a 2-trial cohort take ~1 s."""
    argv = ["search", "--N", "60", "--trials", str(trials), "--task", "surrogate"]
    argv += [*_flags("method=aca", "sigma=0.2", "surrogate.n_eval=20000"), "--batch", "2"]
    return argv + ["--storage", storage, "--tracking-uri", uri, "--reports-dir", str(tmp_path)]


def _count(trials, state) -> int:
    return sum(t.state == state for t in trials)


def _driver_mid_search(tmp_path: Path, uri: str, cluster, log: str, complete: int):
    """A driver of the slow ACA study (12 trials, sqlite storage in tmp_path) in a subprocess,
    returned with its argv, its storage and the study's trials once it holds `complete`
    finished trials and one running."""
    storage = f"sqlite:///{tmp_path}/optuna.db"
    argv = _slow_aca_argv(storage, uri, tmp_path, 12)
    proc = _driver(tmp_path, argv, cluster, log)
    trials = _wait_for_study(
        storage,
        "surrogate-surrogate-N60",
        lambda ts: (
            _count(ts, TrialState.COMPLETE) >= complete and _count(ts, TrialState.RUNNING) >= 1
        ),
    )
    return proc, argv, storage, trials


def test_sigkill_of_the_driver_then_restart_loses_and_duplicates_nothing(
    ray_cluster, sqlite_uri, tmp_path, monkeypatch, capsys
):
    name, target = "surrogate-surrogate-N60", 12
    first, argv, storage, _ = _driver_mid_search(tmp_path, sqlite_uri, ray_cluster, "first.log", 2)
    first.send_signal(signal.SIGKILL)
    assert first.wait(timeout=30) == -signal.SIGKILL
    at_kill = optuna.load_study(study_name=name, storage=storage).get_trials()  # as it was left
    running = {t.number: t for t in at_kill if t.state == TrialState.RUNNING}
    done = {t.number: t.value for t in at_kill if t.state == TrialState.COMPLETE}
    assert running and len(done) >= 2

    # The restart: the same command (in this process, whose Ray workers are warm).
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert f"study '{name}' in {storage}: {len(done)} of {target} trials finished" in out
    assert f"{len(running)} lost trials re-enqueued" in out
    study = optuna.load_study(study_name=name, storage=storage)
    trials = study.get_trials()
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    assert len(complete) == target  # exactly: no extra trial was run
    assert {n: trials[n].value for n in done} == done  # nothing finished was lost or redone
    assert {t.number for t in trials if t.state == TrialState.FAIL} == set(running)
    assert not [t for t in trials if t.state in (TrialState.RUNNING, TrialState.WAITING)]
    retries = Counter(
        t.user_attrs[ATTR_RETRY_OF] for t in complete if ATTR_RETRY_OF in t.user_attrs
    )
    assert set(retries) == set(running) and set(retries.values()) == {1}
    for t in complete:  # every lost trial reran with the parameters it had been given
        if ATTR_RETRY_OF in t.user_attrs:
            lost = running[t.user_attrs[ATTR_RETRY_OF]]
            assert lost.params.items() <= t.params.items()
            assert t.user_attrs[ATTR_DRIVER] != lost.user_attrs.get(ATTR_DRIVER)
    for t in complete:  # the split was feasible all along
        a = t.user_attrs
        assert a["N_A"] + a["N_probe"] + a["N_bd"] == 60
        assert t.params["K"] <= a["N_A"] and 1 <= a["k"] <= a["N_probe"]
    parents = assert_mlflow_mirrors_study(sqlite_uri, study)
    assert sorted(p.info.status for p in parents) == ["FAILED", "FINISHED"]
    lost_runs = [
        r
        for r in _mlflow_runs(sqlite_uri, name)
        if r.data.tags.get("optuna.trial_number") in {str(n) for n in running}
    ]
    assert {r.info.status for r in lost_runs} <= {"FAILED"}


def test_a_stop_signal_stops_the_search_in_order(ray_cluster, sqlite_uri, tmp_path, monkeypatch):
    """What a scheduler or `docker stop` does mid-search (SIGTERM; Ctrl-C's SIGINT takes the
    same handler, test_orchestrator_units): exit 130, no trial left RUNNING in the study
    (failed, their parameters re-enqueued) nor in MLflow, the parent run KILLED; the study
    names its objective; a rerun finishes it."""
    name, target = "surrogate-surrogate-N60", 12
    proc, argv, storage, before = _driver_mid_search(tmp_path, sqlite_uri, ray_cluster, "d.log", 1)
    proc.send_signal(signal.SIGTERM)
    # Running just before the signal or still running just after it: on a slow machine the
    # driver's handler can fail them all before a read after the signal returns, and a read
    # before it can miss a trial started in between.
    after = optuna.load_study(study_name=name, storage=storage).get_trials()
    at_signal = {t.number for t in [*before, *after] if t.state == TrialState.RUNNING}
    rc = proc.wait(timeout=120)
    log = (tmp_path / "d.log").read_text()
    assert rc == 130, log[-3000:]
    assert "rerun the same command to resume" in log
    study = optuna.load_study(study_name=name, storage=storage)
    trials = study.get_trials()
    assert [t.number for t in trials if t.state == TrialState.RUNNING] == []
    failed = {t.number for t in trials if t.state == TrialState.FAIL}
    complete = {t.number for t in trials if t.state == TrialState.COMPLETE}
    retries = {t.user_attrs.get(ATTR_RETRY_OF) for t in trials if t.state == TrialState.WAITING}
    # A trial whose cohort ended within the stop's grace (LOG_GRACE_S) is logged and kept;
    # every other one running at the signal is failed and its parameters re-enqueued.
    assert at_signal and at_signal <= failed | complete and retries == failed
    assert study.metric_names == ["S_mean (the mean of S@1..S@3)"]
    parents = assert_mlflow_mirrors_study(sqlite_uri, study)
    assert [p.info.status for p in parents] == ["KILLED"]

    monkeypatch.chdir(tmp_path)
    assert main(argv) == 0
    study = optuna.load_study(study_name=name, storage=storage)
    assert len(study.get_trials(states=COMPLETE)) == target
    assert len(assert_mlflow_mirrors_study(sqlite_uri, study)) == 2


def _admin(sql: str) -> None:
    import psycopg2

    conn = psycopg2.connect(host="127.0.0.1", port=5432, user="postgres", dbname="test")
    conn.autocommit = True  # CREATE / DROP DATABASE cannot run in a transaction
    try:
        conn.cursor().execute(sql)
    finally:
        conn.close()


@pytest.fixture(scope="session")
def optuna_postgres():
    """A fresh PostgreSQL database for Optuna studies, dropped when the session ends."""
    db = f"anchorsweep_search_{secrets.token_hex(4)}"
    _admin(f"CREATE DATABASE {db}")
    try:
        yield f"postgresql+psycopg2://postgres@127.0.0.1:5432/{db}"
    finally:
        _admin(f"DROP DATABASE IF EXISTS {db} WITH (FORCE)")


def _resume_when(storage: str, name: str, proc: subprocess.Popen, ready) -> threading.Thread:
    """A thread that sends SIGCONT to a stopped driver once `ready(trials)` (or after 120 s)."""

    def watch() -> None:
        try:
            _wait_for_study(storage, name, ready, timeout=120)
        finally:
            proc.send_signal(signal.SIGCONT)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


def test_two_drivers_share_a_postgresql_study_and_another_space_is_refused(
    ray_cluster, optuna_postgres, postgres_mlflow, tmp_path, monkeypatch, capsys
):
    """Driver A (a subprocess) starts the study; while it is paused with trials RUNNING,
    driver B (this process) must leave those alone and run the rest; A then finishes its own."""
    name, target, batch = "surrogate-surrogate-N60", 12, 2
    argv = _slow_aca_argv(optuna_postgres, postgres_mlflow, tmp_path, target)
    a = _driver(tmp_path, argv, ray_cluster, "a.log")
    host = socket.gethostname()

    def by(trials, pid_is_a: bool) -> list:
        def is_a(t) -> bool:
            return t.user_attrs.get(ATTR_DRIVER, "").startswith(f"{host}:{a.pid}:")

        return [t for t in trials if t.state == TrialState.COMPLETE and is_a(t) == pid_is_a]

    _wait_for_study(
        optuna_postgres,
        name,
        lambda ts: len(by(ts, True)) >= 1 and _count(ts, TrialState.RUNNING) >= 1,
    )
    a.send_signal(signal.SIGSTOP)
    held_by_a = {
        t.number
        for t in optuna.load_study(study_name=name, storage=optuna_postgres).get_trials()
        if t.state == TrialState.RUNNING
    }
    resume = _resume_when(optuna_postgres, name, a, lambda ts: len(by(ts, False)) >= 2)
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 0  # driver B
    resume.join(timeout=10)
    _finish(a, tmp_path, "a.log")

    study = optuna.load_study(study_name=name, storage=optuna_postgres)
    trials = study.get_trials()
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    # Each driver stops asking once finished + running trials reach the target; two drivers
    # asking in the same instant may overshoot by at most one batch.
    assert target <= len(complete) <= target + batch
    assert len(complete) == len(trials)  # B failed none of A's trials: A was alive, only paused
    assert held_by_a <= {t.number for t in by(trials, True)}  # A finished what it held
    assert len(by(trials, False)) >= 2
    parents = assert_mlflow_mirrors_study(postgres_mlflow, study)
    assert [p.info.status for p in parents] == ["FINISHED", "FINISHED"]

    capsys.readouterr()
    assert main([*argv, "--seeds", "3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("error: --study: study 'surrogate-surrogate-N60' in postgresql+psycopg2:")
    assert "different search space (seeds: [0, 1] -> [0, 1, 2])" in err
    assert len(optuna.load_study(study_name=name, storage=optuna_postgres).trials) == len(trials)
    assert len(_mlflow_runs(postgres_mlflow, name)) == len(parents) + len(complete)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listen_addresses(port: int) -> set[str]:
    """Local addresses of the sockets listening on `port` (hex, from /proc/net/tcp*)."""
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            address, hex_port = local.rsplit(":", 1)
            if state == "0A" and int(hex_port, 16) == port:
                out.add(address)
    return out


def test_optuna_ui_serves_the_storage_on_loopback_only(tmp_path):
    storage = f"sqlite:///{tmp_path}/optuna.db"
    optuna.create_study(storage=storage, study_name="ui-check")
    port = _free_port()
    cmd = [sys.executable, "-m", "orchestrator", "optuna-ui", "--storage", storage]
    proc = subprocess.Popen(
        [*cmd, "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    try:
        assert proc.stdout.readline().startswith(f"Optuna dashboard: http://127.0.0.1:{port} ")
        deadline, body = time.time() + 60, None
        while body is None and time.time() < deadline:
            try:
                url = f"http://127.0.0.1:{port}/api/studies"
                body = json.loads(urllib.request.urlopen(url, timeout=2).read())
            except OSError:
                time.sleep(0.3)
        assert body is not None, "optuna-dashboard did not answer"
        assert [s["study_name"] for s in body["study_summaries"]] == ["ui-check"]
        assert _listen_addresses(port) == {"0100007F"}  # 127.0.0.1, nothing else
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_a_full_disk_mid_search_ends_it_in_one_line_exit_3_keeping_what_finished(
    ray_cluster, sqlite_uri, tmp_path, monkeypatch, capsys, fill_disk_after
):
    """The MLflow store fails (database or disk full) on the third trial it would finish:
    exit 3 with one line saying how many trials the study keeps, none left RUNNING in the
    study, and the same command finishes the rest once the disk has room."""
    from orchestrator.search import loop

    name, target = "surrogate-surrogate-N60", 6
    storage = f"sqlite:///{tmp_path}/optuna.db"
    argv = _slow_aca_argv(storage, sqlite_uri, tmp_path, target)
    fill_disk_after(loop, 2)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the fault's log goes here
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    assert main(argv) == 3
    line = capsys.readouterr().err.strip().splitlines()[-1]  # after the progress line
    assert line.startswith("error: the store failed: the disk is full ((sqlite3.OperationalError)")
    study = optuna.load_study(study_name=name, storage=storage)
    complete = len(study.get_trials(states=COMPLETE))
    assert f"; {complete} trials COMPLETE in the study and kept; rerun to resume" in line
    assert complete >= 2 and "(traceback in " in line and list(tmp_path.glob("anchorsweep-fault-*"))
    assert [t for t in study.get_trials() if t.state == TrialState.RUNNING] == []
    monkeypatch.undo()  # room on the disk again
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 0
    study = optuna.load_study(study_name=name, storage=storage)
    assert len(study.get_trials(states=COMPLETE)) == target
