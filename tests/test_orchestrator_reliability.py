"""The sweep engine end to end with real Ray and real MLflow (SQLite, and an MLflow server on
PostgreSQL): resume, exactly-once under worker and driver SIGKILL, concurrent invocations, stale
RUNNING runs, and bad input that writes nothing. Surrogate trials keep it to seconds; one 2-CPU
Ray cluster serves the session, and drivers in subprocesses join it through RAY_ADDRESS."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest

from orchestrator.cli import main as cli_main
from orchestrator.engine import sweep as sweep_module
from orchestrator.engine.dispatch import TrialFailure, run_cohorts
from orchestrator.engine.driver import orderly_stop
from orchestrator.engine.faults import StoreFault
from orchestrator.engine.ledger import TAG_BEAT, TAG_HOST, TAG_PID
from orchestrator.engine.sweep import SweepOptions, run_sweep
from orchestrator.engine.sweepfile import load_sweep
from orchestrator.engine.tracking import TAG_ROLE, create_trial_run, open_store, trial_run_name
from workers.spec import TrialResult, TrialSpec

TRIALS = "tags.`anchorsweep.role` = 'trial'"


def _sweep(tmp_path: Path, trials: int, n_eval: int = 256, K_axis: bool = False) -> Path:
    """A surrogate ACA sweep with a unique name (its experiment): `trials` seeds, or a K axis
    of 3 values x trials / 3 seeds (which adds K* to the report); n_eval sets how long a trial
    takes (about 1 s at 100 000 on this machine)."""
    name = f"t_{secrets.token_hex(4)}"
    axes = f"axes: {{K: [2, 3, 4]}}\nseeds: {trials // 3}\n" if K_axis else f"seeds: {trials}\n"
    text = f"name: {name}\nbase: surrogate\nset:\n  method: aca\n  surrogate.n_eval: {n_eval}\n"
    path = tmp_path / f"{name}.yaml"
    path.write_text(text + axes)
    return path


def _client(uri: str):
    from mlflow import MlflowClient

    return MlflowClient(uri)


def _runs(uri: str, sweep: Path, deleted: bool = False, role: str = "trial"):
    from mlflow.entities import ViewType

    exp = _client(uri).get_experiment_by_name(load_sweep(sweep).name)
    if exp is None:
        return []
    view = ViewType.ALL if deleted else ViewType.ACTIVE_ONLY
    query = f"tags.`anchorsweep.role` = '{role}'"
    return _client(uri).search_runs(
        [exp.experiment_id], query, run_view_type=view, max_results=5000
    )


def assert_each_trial_exactly_once(uri: str, sweep: Path) -> list:
    """Every trial of the sweep has one active run, FINISHED, and there are no others."""
    runs = _runs(uri, sweep)
    ids = Counter(r.data.tags["trial_id"] for r in runs)
    assert set(ids) == {s.trial_id for s in load_sweep(sweep).specs}
    assert set(ids.values()) == {1}, f"duplicated trials: {[t for t, n in ids.items() if n > 1]}"
    assert {r.info.status for r in runs} == {"FINISHED"}
    return runs


def _sigint_as_at_a_terminal() -> None:
    # A test run started in the background inherits SIGINT ignored (POSIX shells ignore it for
    # background jobs); the driver under test must get Ctrl-C as a user at a terminal does.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _driver(tmp_path, sweep, uri, cluster, *flags, log="driver.log") -> subprocess.Popen:
    env = {**os.environ, "RAY_ADDRESS": cluster.address}
    cmd = [sys.executable, "-m", "orchestrator", "sweep", str(sweep), "--tracking-uri", uri, *flags]
    out = open(tmp_path / log, "w")  # noqa: SIM115 - closed when the process is reaped
    return subprocess.Popen(
        cmd, cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT,
        preexec_fn=_sigint_as_at_a_terminal,
    )  # fmt: skip


def _finish(proc: subprocess.Popen, tmp_path: Path, log="driver.log", timeout=240) -> None:
    rc = proc.wait(timeout=timeout)
    assert rc == 0, (tmp_path / log).read_text()[-3000:]


def _parent_metric(uri: str, sweep: Path, key: str) -> list[float]:
    return [r.data.metrics.get(key) for r in _runs(uri, sweep, role="sweep")]


def test_run_cohorts_yields_every_outcome_and_a_raising_cohort_fails_only_its_trials(ray_cluster):
    specs = [
        TrialSpec(kind="surrogate", task="surrogate", method="anchor", N=40, K=k) for k in (2, 3, 4)
    ]
    results = list(run_cohorts([[s] for s in specs], ray_cluster))
    assert sorted(r.trial_id for r in results) == sorted(s.trial_id for s in specs)
    assert all(isinstance(r, TrialResult) for r in results)
    mixed = [specs[0], TrialSpec(task="stack", method="anchor", N=40, K=2)]  # two kinds: it raises
    outcomes = list(run_cohorts([mixed, specs[1:2]], ray_cluster))
    failed = [o for o in outcomes if isinstance(o, TrialFailure)]
    assert {o.trial_id for o in failed} == {s.trial_id for s in mixed}
    assert all("kind" in o.error and "\n" not in o.error for o in failed)
    assert [o.trial_id for o in outcomes if isinstance(o, TrialResult)] == [specs[1].trial_id]


@pytest.mark.parametrize("grace", [True, False], ids=["within_grace", "past_grace"])
def test_a_stop_submits_no_cohort_and_yields_finished_results_only_within_the_grace(
    ray_cluster, monkeypatch, grace
):
    """A stop while the first result of a cohort is logged: the cohort's other result is
    yielded while the grace lasts, never once it is over, and no further cohort is pulled."""
    if not grace:
        monkeypatch.setattr("orchestrator.engine.dispatch.LOG_GRACE_S", 0.0)
    specs = [
        TrialSpec(kind="surrogate", task="surrogate", method="anchor", N=40, K=k) for k in range(6)
    ]
    pulled, got = [], []

    def cohorts():
        for i in range(0, 6, 2):
            pulled.append(i)
            yield specs[i : i + 2]

    with orderly_stop(), pytest.raises(KeyboardInterrupt):
        for outcome in run_cohorts(cohorts(), ray_cluster, max_in_flight=1):
            if not got:  # once: a second signal stops at once
                os.kill(os.getpid(), signal.SIGTERM)
            got.append(outcome)
    assert pulled == [0] and len(got) == (2 if grace else 1)


def test_a_sweep_logs_every_trial_reports_and_a_rerun_does_nothing(
    tmp_path, tracking_uri, ray_cluster
):
    sweep = _sweep(tmp_path, 6, K_axis=True)
    opts = SweepOptions(tracking_uri, cohort_size=2, reports_dir=tmp_path / "reports")
    summary = run_sweep(load_sweep(sweep), opts)
    assert (summary.ran, summary.failures) == (6, ())
    runs = assert_each_trial_exactly_once(tracking_uri, sweep)
    parent = summary.parent_run_id
    assert {r.data.tags["mlflow.parentRunId"] for r in runs} == {parent}
    by_id = {s.trial_id: s for s in load_sweep(sweep).specs}
    assert {r.info.run_name: r.data.tags["trial_id"] for r in runs} == {
        trial_run_name(s): tid for tid, s in by_id.items()
    }
    client = _client(tracking_uri)
    parent_files = {a.path for a in client.list_artifacts(parent)}
    assert {"sweep.yaml", "trials.jsonl", "report"} <= parent_files
    assert "report/summary.md" in {a.path for a in client.list_artifacts(parent, "report")}
    assert (tmp_path / "reports" / load_sweep(sweep).name / "kstar.csv").is_file()

    again = run_sweep(load_sweep(sweep), opts)
    assert again.ran == 0 and "6 finished trials (0 missing" in again.report.markdown
    after = assert_each_trial_exactly_once(tracking_uri, sweep)
    assert {r.info.run_id for r in after} == {r.info.run_id for r in runs}


def test_report_writes_what_the_store_holds_of_a_sweep_and_runs_nothing(
    tmp_path, sqlite_uri, ray_cluster, capsys
):
    """`report` on a sweep half of whose trials finished (its file grown since, as after an
    interrupt): those trials' tables with the rest counted missing, and no run created; a store
    that never ran the sweep is one line and exit 2."""
    sweep = _sweep(tmp_path, 2)
    run_sweep(load_sweep(sweep), SweepOptions(sqlite_uri, reports_dir=tmp_path / "first"))
    before = _runs(sqlite_uri, sweep, role="sweep") + _runs(sqlite_uri, sweep)
    sweep.write_text(sweep.read_text().replace("seeds: 2", "seeds: 4"))
    argv = ["report", str(sweep), "--tracking-uri", sqlite_uri, "--reports-dir", str(tmp_path)]
    assert cli_main(argv) == 0
    summary = (tmp_path / load_sweep(sweep).name / "summary.md").read_text()
    assert "2 finished trials (2 missing or failed)" in summary
    after = _runs(sqlite_uri, sweep, role="sweep") + _runs(sqlite_uri, sweep)
    assert {r.info.run_id for r in after} == {r.info.run_id for r in before}
    capsys.readouterr()
    other = _sweep(tmp_path, 1)
    assert cli_main(["report", str(other), "--tracking-uri", sqlite_uri]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no experiment" in err[0] and "--tracking-uri" in err[0]


def test_runs_left_running_by_lost_drivers_are_cleaned_up_and_redone(
    tmp_path, tracking_uri, ray_cluster
):
    sweep = _sweep(tmp_path, 2)
    store = open_store(tracking_uri, load_sweep(sweep).name)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    lost = {
        # killed on this host (its pid is gone), and silent for an hour on another host
        "here": {
            TAG_HOST: socket.gethostname(),
            TAG_PID: str(dead.pid),
            TAG_BEAT: str(time.time()),
        },
        "elsewhere": {TAG_HOST: "elsewhere", TAG_PID: "1", TAG_BEAT: str(time.time() - 3600)},
    }
    specs = load_sweep(sweep).specs
    left = []
    for spec, tags in zip(specs, lost.values(), strict=True):
        owner = store.client.create_run(store.experiment_id, tags={TAG_ROLE: "sweep", **tags})
        left.append((owner.info.run_id, create_trial_run(store, spec, owner.info.run_id)))
    # Killed after it released its claims: a RUNNING parent that no trial run names.
    orphan = store.client.create_run(store.experiment_id, tags={TAG_ROLE: "sweep", **lost["here"]})
    summary = run_sweep(load_sweep(sweep), SweepOptions(tracking_uri, reports_dir=tmp_path))
    assert summary.ran == 2
    assert_each_trial_exactly_once(tracking_uri, sweep)
    for owner, run_id in left:
        info = store.client.get_run(run_id).info
        assert (info.status, info.lifecycle_stage) == ("FAILED", "deleted")
        assert store.client.get_run(owner).info.status == "FAILED"
    assert store.client.get_run(orphan.info.run_id).info.status == "FAILED"


def _ray_workers_running_trials(cluster_raylet: int) -> list[int]:
    """Worker processes of this session's Ray cluster that are executing a cohort right now."""
    pids = []
    for entry in os.listdir("/proc"):
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes()
            ppid = int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if cmd.startswith(b"ray::anchorsweep_cohort") and ppid == cluster_raylet:
            pids.append(int(entry))
    return pids


def _raylet_pid() -> int:
    import ray

    return ray._private.worker._global_node.all_processes["raylet"][0].process.pid


def _kill_workers_mid_task(stop: threading.Event, killed: list[int], most: int) -> None:
    raylet = _raylet_pid()
    while not stop.is_set() and len(killed) < most:
        for pid in set(_ray_workers_running_trials(raylet)) - set(killed):
            os.kill(pid, signal.SIGKILL)  # a worker of this session's own cluster, mid-task
            killed.append(pid)
            break
        time.sleep(0.05)


@pytest.mark.slow
def test_sigkill_of_a_ray_worker_mid_sweep_loses_and_duplicates_nothing(
    tmp_path, tracking_uri, ray_cluster
):
    sweep = _sweep(tmp_path, 8, n_eval=60_000)
    stop, killed = threading.Event(), []
    killer = threading.Thread(target=_kill_workers_mid_task, args=(stop, killed, 2))
    killer.start()
    try:
        summary = run_sweep(
            load_sweep(sweep), SweepOptions(tracking_uri, cohort_size=2, reports_dir=tmp_path)
        )
    finally:
        stop.set()
        killer.join()
    assert killed, "no worker was caught mid-task: the test exercised nothing"
    assert (summary.ran, summary.failures) == (8, ())
    assert_each_trial_exactly_once(tracking_uri, sweep)


def _wait_started(uri: str, sweep: Path, proc: subprocess.Popen, timeout=120) -> None:
    """Until the driver has claimed its first trials (its start-up takes seconds)."""
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None and not _runs(uri, sweep):
        time.sleep(0.1)


def _wait_finished(uri: str, sweep: Path, n: int, proc: subprocess.Popen, timeout=180) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if sum(r.info.status == "FINISHED" for r in _runs(uri, sweep)) >= n:
            return
        time.sleep(0.2)
    raise AssertionError(f"fewer than {n} trials finished before the driver ended or timed out")


@pytest.mark.slow
def test_sigkill_of_the_driver_then_rerun_runs_only_the_missing_trials(
    tmp_path, tracking_uri, ray_cluster
):
    sweep = _sweep(tmp_path, 12, n_eval=20_000)
    first = _driver(tmp_path, sweep, tracking_uri, ray_cluster, "--cohort-size", "1")
    _wait_finished(tracking_uri, sweep, 3, first)
    first.kill()
    first.wait()
    before = {r.info.run_id: r for r in _runs(tracking_uri, sweep) if r.info.status == "FINISHED"}
    left_running = [r.info.run_id for r in _runs(tracking_uri, sweep) if r.info.status == "RUNNING"]
    assert 3 <= len(before) < 12 and left_running

    second = run_sweep(load_sweep(sweep), SweepOptions(tracking_uri, reports_dir=tmp_path))
    assert second.ran == 12 - len(before)
    runs = assert_each_trial_exactly_once(tracking_uri, sweep)
    now = {r.info.run_id: r for r in runs}
    for run_id, old in before.items():  # finished runs untouched
        assert now[run_id].info.end_time == old.info.end_time
        assert now[run_id].data.metrics == old.data.metrics
    assert sorted(r.info.status for r in _runs(tracking_uri, sweep, role="sweep")) == [
        "FAILED",
        "FINISHED",
    ]
    client = _client(tracking_uri)
    for run_id in left_running:
        assert client.get_run(run_id).info.lifecycle_stage == "deleted"


@pytest.mark.slow
@pytest.mark.parametrize(
    "sig, store",
    [(signal.SIGTERM, "postgres_mlflow"), (signal.SIGINT, "sqlite_uri")],
    ids=["SIGTERM-postgres", "SIGINT-sqlite"],
)
def test_sigterm_and_sigint_stop_the_driver_in_order(tmp_path, request, ray_cluster, sig, store):
    """What a cluster scheduler or `docker stop` (SIGTERM) and Ctrl-C (SIGINT) do mid-sweep:
    exit 130, the parent run KILLED, no run left RUNNING; a rerun completes each trial once.
    Each signal on one store: both signals take the same handler (test_orchestrator_units), and
    each store is stopped once."""
    tracking_uri = request.getfixturevalue(store)
    sweep = _sweep(tmp_path, 12, n_eval=20_000)
    first = _driver(tmp_path, sweep, tracking_uri, ray_cluster, "--cohort-size", "1")
    _wait_finished(tracking_uri, sweep, 2, first)
    first.send_signal(sig)
    rc = first.wait(timeout=120)
    log = (tmp_path / "driver.log").read_text()
    assert rc == 130, log[-3000:]
    assert "rerun the same command to resume" in log
    assert [r.info.status for r in _runs(tracking_uri, sweep, role="sweep")] == ["KILLED"]
    assert [r for r in _runs(tracking_uri, sweep) if r.info.status == "RUNNING"] == []
    second = run_sweep(load_sweep(sweep), SweepOptions(tracking_uri, reports_dir=tmp_path))
    assert second.failures == ()
    assert_each_trial_exactly_once(tracking_uri, sweep)


@pytest.mark.slow
def test_a_containers_stop_under_load_leaves_nothing_running(tmp_path, sqlite_uri, ray_cluster):
    """`docker stop` mid-sweep on a busy machine: SIGTERM, then SIGKILL 10 s later. Cohorts
    of 4, so that a stop meets a cohort's results to log and three cohorts' claims to release;
    a busy process per core from the first results on (not before: the driver's start-up under
    load would take minutes)."""
    sweep = _sweep(tmp_path, 16, n_eval=20_000)
    first = _driver(tmp_path, sweep, sqlite_uri, ray_cluster, "--cohort-size", "4")
    busy = []
    try:
        _wait_finished(sqlite_uri, sweep, 1, first)
        busy = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(2)]
        _wait_finished(sqlite_uri, sweep, 4, first)
        first.terminate()
        try:
            first.wait(timeout=10)
        except subprocess.TimeoutExpired:
            first.kill()
            first.wait()
    finally:
        first.kill()
        for proc in busy:
            proc.kill()
            proc.wait()
    experiment = _client(sqlite_uri).get_experiment_by_name(load_sweep(sweep).name).experiment_id
    running = _client(sqlite_uri).search_runs([experiment], "attributes.status = 'RUNNING'")
    assert running == [], (tmp_path / "driver.log").read_text()[-3000:]
    assert [r.info.status for r in _runs(sqlite_uri, sweep, role="sweep")] == ["KILLED"]
    second = run_sweep(load_sweep(sweep), SweepOptions(sqlite_uri, reports_dir=tmp_path))
    assert second.failures == ()
    assert_each_trial_exactly_once(sqlite_uri, sweep)


@pytest.mark.slow
def test_two_concurrent_invocations_never_duplicate_a_trial(tmp_path, tracking_uri, ray_cluster):
    sweep = _sweep(tmp_path, 12, n_eval=5_000)
    open_store(tracking_uri, load_sweep(sweep).name)  # the store exists, as on any second run
    other = _driver(tmp_path, sweep, tracking_uri, ray_cluster, "--cohort-size", "2")
    _wait_started(tracking_uri, sweep, other)
    here = run_sweep(
        load_sweep(sweep), SweepOptions(tracking_uri, cohort_size=2, reports_dir=tmp_path)
    )
    _finish(other, tmp_path)
    assert "12 finished trials (0 missing" in here.report.markdown
    assert_each_trial_exactly_once(tracking_uri, sweep)
    assert sum(_parent_metric(tracking_uri, sweep, "ran")) == 12


@pytest.mark.slow
def test_two_drivers_starting_together_on_a_fresh_postgresql_database_share_the_work(
    tmp_path, fresh_postgres, ray_cluster
):
    """Both find no MLflow schema and create it at once: the one whose CREATE loses waits for
    the other's and opens the store; then they share the trials as on any store."""
    sweep = _sweep(tmp_path, 8, n_eval=5_000)
    flags = ("--cohort-size", "2")
    a = _driver(tmp_path, sweep, fresh_postgres, ray_cluster, *flags, log="a.log")
    b = _driver(tmp_path, sweep, fresh_postgres, ray_cluster, *flags, log="b.log")
    _finish(a, tmp_path, "a.log")
    _finish(b, tmp_path, "b.log")
    assert_each_trial_exactly_once(fresh_postgres, sweep)
    assert sum(_parent_metric(fresh_postgres, sweep, "ran")) == 8


def _results(reports: Path, sweep: Path) -> dict[str, dict]:
    path = reports / load_sweep(sweep).name / "results.jsonl"
    return {r["trial_id"]: r for r in map(json.loads, path.read_text().splitlines())}


def test_results_have_one_schema_whether_a_trial_ran_now_or_was_read_back(
    tmp_path, sqlite_uri, sqlite_template, ray_cluster
):
    """A sweep rerun with one more seed reports its first trials from the store and the new
    ones from their results: every record has the keys of an uninterrupted run's, and a trial
    read back is the record it was when it ran."""
    sweep = _sweep(tmp_path, 2, K_axis=False)
    run_sweep(load_sweep(sweep), SweepOptions(sqlite_uri, reports_dir=tmp_path / "first"))
    sweep.write_text(sweep.read_text().replace("seeds: 2", "seeds: 3"))
    run_sweep(load_sweep(sweep), SweepOptions(sqlite_uri, reports_dir=tmp_path / "rerun"))
    (tmp_path / "other").mkdir()
    other = tmp_path / "other" / "mlflow.db"
    shutil.copy(sqlite_template, other)
    run_sweep(load_sweep(sweep), SweepOptions(f"sqlite:///{other}", reports_dir=tmp_path / "one"))

    first, rerun, one = (_results(tmp_path / d, sweep) for d in ("first", "rerun", "one"))
    assert len(first) == 2 and len(rerun) == len(one) == 3
    keys = {frozenset(r) for r in [*rerun.values(), *one.values()]}
    assert len(keys) == 1, [sorted(k ^ next(iter(keys))) for k in keys]
    assert {"time.total_s", "time.compute_s", "episodes_per_region"} <= next(iter(keys))
    for trial_id, record in first.items():
        assert rerun[trial_id] == record


def test_a_bad_sweep_file_writes_nothing_and_exits_2(tmp_path, tracking_uri):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad_sweep_file\nbase: surrogate\naxes:\n  K: [2, 1000]\n")
    work = tmp_path / "work"
    work.mkdir()
    db = Path(tracking_uri.removeprefix("sqlite:///"))
    db_before = db.read_bytes() if db.is_file() else None
    cmd = [sys.executable, "-m", "orchestrator", "sweep", str(bad), "--tracking-uri", tracking_uri]
    out = subprocess.run(cmd, cwd=work, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert (
        len(lines) == 1 and "bad.yaml" in lines[0] and "'K'" in lines[0] and "K <= N_A" in lines[0]
    )
    assert list(work.iterdir()) == []
    assert (db.read_bytes() if db.is_file() else None) == db_before
    assert _client(tracking_uri).get_experiment_by_name("bad_sweep_file") is None


@pytest.mark.slow
def test_a_full_disk_mid_sweep_ends_it_in_one_line_keeping_what_finished(
    tmp_path, sqlite_uri, ray_cluster, monkeypatch, fill_disk_after
):
    sweep = _sweep(tmp_path, 4)
    opts = SweepOptions(sqlite_uri, cohort_size=1, reports_dir=tmp_path / "reports")
    fill_disk_after(sweep_module, 2)
    with pytest.raises(StoreFault) as e:
        run_sweep(load_sweep(sweep), opts)
    assert str(e.value).startswith("the disk is full ((sqlite3.OperationalError) database or")
    assert str(e.value).endswith("; 2 trials FINISHED and kept; rerun to resume once it is fixed")
    assert sorted(r.info.status for r in _runs(sqlite_uri, sweep)) == ["FINISHED", "FINISHED"]
    assert [r.info.status for r in _runs(sqlite_uri, sweep, role="sweep")] == ["FAILED"]
    monkeypatch.undo()
    assert run_sweep(load_sweep(sweep), opts).ran == 2
    assert_each_trial_exactly_once(sqlite_uri, sweep)


def _nothing_running(uri: str, sweep: Path) -> None:
    """No run of the sweep, trial or invocation, is RUNNING."""
    for role in ("trial", "sweep"):
        assert [
            r.info.run_id for r in _runs(uri, sweep, role=role) if r.info.status == "RUNNING"
        ] == []


@pytest.mark.slow
def test_a_postgresql_restart_mid_sweep_is_ridden_out_and_a_long_outage_ends_it_exit_3(
    tmp_path, private_postgres, ray_cluster
):
    """`pg_ctl -m fast restart` mid-sweep: the driver goes on and finishes every trial once.
    The database stopped for longer than the retry window: exit 3 with the one line, and the
    rerun completes what is missing, each trial once, nothing left RUNNING."""
    from orchestrator.engine.faults import RETRY_S

    uri = private_postgres.uri
    sweep = _sweep(tmp_path, 12, n_eval=20_000)
    first = _driver(tmp_path, sweep, uri, ray_cluster, "--cohort-size", "1")
    _wait_finished(uri, sweep, 3, first)
    down = time.monotonic()
    private_postgres.restart()
    down_s = time.monotonic() - down
    _finish(first, tmp_path)
    assert "the store is unreachable" in (tmp_path / "driver.log").read_text()  # it was hit
    assert_each_trial_exactly_once(uri, sweep)
    _nothing_running(uri, sweep)
    assert down_s < RETRY_S

    sweep = _sweep(tmp_path, 12, n_eval=20_000)
    second = _driver(tmp_path, sweep, uri, ray_cluster, "--cohort-size", "1", log="long.log")
    _wait_finished(uri, sweep, 3, second)
    private_postgres.stop()
    stopped = time.monotonic()
    try:
        rc = second.wait(timeout=RETRY_S + 60)
    finally:
        private_postgres.start()
    # Waited the window out once, not once for each call its end makes.
    assert RETRY_S <= time.monotonic() - stopped < RETRY_S + 20
    log = (tmp_path / "long.log").read_text()
    assert rc == 3, log[-3000:]
    (line,) = [x for x in log.splitlines() if x.startswith("error:")]
    assert line.startswith("error: the store failed: the store is unreachable (")
    assert "trials FINISHED and kept; rerun to resume once it is fixed (traceback in" in line
    assert "Traceback" not in log
    assert run_sweep(load_sweep(sweep), SweepOptions(uri, reports_dir=tmp_path)).failures == ()
    assert_each_trial_exactly_once(uri, sweep)
    _nothing_running(uri, sweep)


@pytest.mark.slow
def test_a_killed_drivers_local_ray_cluster_ends_within_seconds(tmp_path, sqlite_uri):
    """SIGKILL of a driver that started its own Ray cluster: every process it had started
    (the raylet, the GCS, workers, and the agents that would otherwise wait a minute on the
    dead GCS) is gone within a few seconds."""
    from orchestrator.engine.reaper import alive, descendants

    sweep = _sweep(tmp_path, 60, n_eval=100_000)
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    cmd = [sys.executable, "-m", "orchestrator", "sweep", str(sweep), "--tracking-uri", sqlite_uri]
    cmd += ["--num-cpus", "1", "--cohort-size", "1"]
    with open(tmp_path / "driver.log", "w") as out:
        driver = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=out, stderr=out)
    _wait_started(sqlite_uri, sweep, driver)
    left = descendants(driver.pid)
    names = {Path(f"/proc/{p}/cmdline").read_bytes().split(b"\0")[0] for p in left}
    assert any(b"raylet" in n for n in names) and any(b"Agent" in n for n in names), names
    driver.kill()
    driver.wait()
    killed = time.monotonic()
    while (living := [p for p, start in left.items() if alive(p, start)]) and (
        time.monotonic() - killed < 10
    ):
        time.sleep(0.2)
    assert living == [], [Path(f"/proc/{p}/cmdline").read_bytes()[:80] for p in living]
