"""Faults of the store told apart by type and ridden out while they last less than the retry
window, and no password on a console, in a log, in the store or on a process list."""

from __future__ import annotations

import os
import secrets
import signal
import sqlite3
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import psycopg2
import psycopg2.errors
import pytest
from conftest import _free_port  # tests/ is on sys.path (pytest rootdir-relative imports)
from mlflow.exceptions import MlflowException
from sqlalchemy import exc

from orchestrator.cli import main
from orchestrator.engine import faults
from orchestrator.engine.faults import Outage, passes, store_fault
from orchestrator.engine.redaction import redact
from tests.test_orchestrator_units import _raised

SECRET = "s3cr3t-" + secrets.token_hex(4)


@pytest.mark.parametrize(
    ("uri", "shown"),
    [
        (f"postgresql+psycopg2://postgres:{SECRET}@127.0.0.1:5433/x", "postgresql+psycopg2://postgres:***@127.0.0.1:5433/x"),
        (f"mysql+pymysql://root:{SECRET}@db.example.com:3306/mlflow", "mysql+pymysql://root:***@db.example.com:3306/mlflow"),
        (f"mysql://root:p@ss{SECRET}@db/mlflow", "mysql://root:***@db/mlflow"),
        (f"https://alice:{SECRET}@mlflow.example.com/", "https://alice:***@mlflow.example.com/"),
        (f"http://alice:{SECRET}@127.0.0.1:5000", "http://alice:***@127.0.0.1:5000"),
        (f"postgresql://u@h/db?password={SECRET}&sslmode=require", "postgresql://u@h/db?password=***&sslmode=require"),
        (f"postgresql://h/db?sslmode=require&PASSWORD={SECRET}", "postgresql://h/db?sslmode=require&PASSWORD=***"),
        (f"cannot connect to postgresql://a:{SECRET}@h:1/x (host=h password={SECRET})", "cannot connect to postgresql://a:***@h:1/x (host=h password=***)"),
        ("postgresql+psycopg2://postgres@127.0.0.1:5432/x", "postgresql+psycopg2://postgres@127.0.0.1:5432/x"),
        ("sqlite:///mlflow.db", "sqlite:///mlflow.db"),
        ("http://127.0.0.1:5000/health", "http://127.0.0.1:5000/health"),
    ],
)  # fmt: skip
def test_redact_masks_every_password_and_leaves_the_rest(uri, shown):
    assert redact(uri) == shown
    assert SECRET not in redact(uri)


SHUTTING_DOWN = (
    '(psycopg2.OperationalError) connection to server at "127.0.0.1", port 5433 failed: '
    "FATAL:  the database system is shutting down"
)


@pytest.mark.parametrize(
    ("error", "passing"),
    [
        (MlflowException(SHUTTING_DOWN), True),  # a message that kept no cause
        (MlflowException("FATAL:  the database system is starting up"), True),
        (_raised(MlflowException("wrapped"), psycopg2.errors.AdminShutdown("terminating connection due to administrator command")), True),
        (_raised(MlflowException("wrapped"), exc.OperationalError("SELECT 1", {}, psycopg2.OperationalError("server closed the connection unexpectedly"))), True),
        (_raised(MlflowException("wrapped"), exc.InterfaceError("SELECT 1", {}, psycopg2.InterfaceError("connection already closed"))), True),
        (exc.DisconnectionError("the pool's connection was invalidated"), True),
        (_raised(MlflowException("wrapped"), exc.OperationalError("SELECT 1", {}, sqlite3.OperationalError("database is locked"))), True),
        (_raised(MlflowException("wrapped"), sqlite3.OperationalError("database or disk is full")), False),
        (exc.OperationalError("SELECT x", {}, sqlite3.OperationalError("no such column: x")), None),
        (MlflowException("(sqlite3.OperationalError) near 'SELEC': syntax error"), None),
        (ValueError("a bug"), None),
    ],
)  # fmt: skip
def test_a_store_away_for_now_is_told_by_its_type_from_a_lasting_fault_and_a_bug(error, passing):
    """passing True: retried (the store is unreachable); False: a lasting fault, ended at once;
    None: no fault of the store at all (a bug keeps its traceback)."""
    found = store_fault(error)
    assert (found is None) == (passing is None)
    assert passes(error) is bool(passing)
    if passing:
        assert found.startswith("the store is unreachable (")


def _failing(n: int, error: Exception):
    """A call that raises `error` its first n times, then answers."""
    calls = []

    def call():
        calls.append(time.monotonic())
        if len(calls) <= n:
            raise error
        return "answered"

    return call, calls


def test_an_outage_shorter_than_the_window_is_ridden_out_and_a_longer_one_raises(monkeypatch):
    monkeypatch.setattr(faults, "BACKOFF_S", (0.01,))
    monkeypatch.setattr(faults, "RETRY_S", 0.3)
    outage = Outage()
    call, calls = _failing(5, MlflowException(SHUTTING_DOWN))
    assert outage.call(call) == "answered" and len(calls) == 6 and outage.since is None

    call, calls = _failing(10**6, MlflowException(SHUTTING_DOWN))
    start = time.monotonic()
    with pytest.raises(MlflowException):
        outage.call(call)
    assert 0.3 <= time.monotonic() - start < 1.5
    # The window is spent: the next call on the same store tries once, so a run's end is quick.
    before = len(calls)
    with pytest.raises(MlflowException):
        outage.call(call)
    assert len(calls) == before + 1
    # A lasting fault and a bug are never retried.
    for error in (sqlite3.OperationalError("database or disk is full"), ValueError("a bug")):
        call, calls = _failing(1, error)
        with pytest.raises(type(error)):
            Outage().call(call)
        assert len(calls) == 1


def test_optuna_storage_calls_ride_out_a_dropped_connection(monkeypatch, tmp_path):
    """The search's study storage retries as MLflow's client does (the restart test drives the
    latter against a real PostgreSQL)."""
    from optuna.storages import RDBStorage

    from orchestrator.search.storage import open_storage

    monkeypatch.setattr(faults, "BACKOFF_S", (0.01,))
    dropped = exc.OperationalError(
        "SELECT", {}, psycopg2.OperationalError("server closed the connection")
    )
    real, calls = RDBStorage.get_all_studies, []

    def flaky(self):
        calls.append(1)
        if len(calls) < 3:
            raise dropped
        return real(self)

    monkeypatch.setattr(RDBStorage, "get_all_studies", flaky)
    assert open_storage(f"sqlite:///{tmp_path}/optuna.db").get_all_studies() == []
    assert len(calls) == 3


CLOSED = f"postgresql+psycopg2://postgres:{SECRET}@127.0.0.1:{_free_port()}/x"


@pytest.mark.parametrize("command", ["sweep", "report"])
def test_an_unreachable_store_with_a_password_is_refused_without_it(command, capsys, tmp_path):
    sweep = tmp_path / "s.yaml"
    sweep.write_text("base: surrogate\nset: {method: anchor, K: 2}\n")
    assert main([command, str(sweep), "--tracking-uri", CLOSED]) == 2
    out, err = capsys.readouterr()
    assert "cannot connect to postgresql+psycopg2://postgres:***@127.0.0.1:" in err
    assert SECRET not in out + err


def test_the_fault_log_is_redacted(tmp_path, monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr("tempfile.tempdir", None)
    try:
        raise RuntimeError(f"cannot reach {CLOSED}")
    except RuntimeError as e:
        where = faults.write_log(e)
    (log,) = tmp_path.glob("anchorsweep-fault-*.log")
    assert str(log) in where and "postgres:***@" in log.read_text()
    assert SECRET not in log.read_text()


def _cmdlines() -> list[str]:
    out = []
    for entry in Path("/proc").iterdir():
        try:
            out.append((entry / "cmdline").read_bytes().replace(b"\0", b" ").decode())
        except (OSError, UnicodeDecodeError):
            continue  # not a process, or one that ended meanwhile
    return out


@pytest.mark.slow
def test_a_sweep_and_the_dashboard_on_a_password_uri_leave_it_nowhere(
    tmp_path, fresh_postgres, ray_cluster, capsys, monkeypatch
):
    """The machine's PostgreSQL takes any password (trust auth), so the URI carries one and
    works: the console, the report, the store's params and tags, and the process list of `ui`
    and the server it starts are searched for it."""
    uri = fresh_postgres.replace("postgres@", f"postgres:{SECRET}@")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("RAY_ADDRESS", ray_cluster.address)
    sweep = tmp_path / "secretive.yaml"
    sweep.write_text("base: surrogate\nset: {method: anchor, K: 2, surrogate.n_eval: 256}\n")
    argv = [str(sweep), "--tracking-uri", uri, "--reports-dir", str(tmp_path / "reports")]
    assert main(["sweep", *argv]) == 0
    assert main(["report", *argv]) == 0
    out, err = capsys.readouterr()
    assert "postgres:***@" in out and SECRET not in out + err
    for f in (tmp_path / "reports").rglob("*"):
        assert not f.is_file() or SECRET.encode() not in f.read_bytes(), f
    conn = psycopg2.connect(fresh_postgres.replace("postgresql+psycopg2", "postgresql"))
    try:
        cur = conn.cursor()
        for table in ("params", "tags", "experiment_tags", "experiments", "runs"):
            cur.execute(f"SELECT * FROM {table}")  # noqa: S608 - fixed table names
            assert SECRET not in repr(cur.fetchall()), table
    finally:
        conn.close()

    port = _free_port()
    ui = subprocess.Popen(
        [sys.executable, "-m", "orchestrator", "ui", "--port", str(port)],
        env={**os.environ, "MLFLOW_TRACKING_URI": uri}, cwd=tmp_path,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        seen = []  # what it says before the address: it prints that once the server answers
        while not seen or not seen[-1].startswith("MLflow dashboard:"):
            seen.append(ui.stdout.readline())
            assert seen[-1], f"ui ended without saying where the dashboard is: {seen}"
        assert seen[-1].startswith(f"MLflow dashboard: http://127.0.0.1:{port}/")
        assert all(SECRET not in line for line in seen)
        deadline = time.time() + 120
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2).close()
                break
            except OSError:
                assert time.time() < deadline and ui.poll() is None, "the dashboard never answered"
                time.sleep(0.5)
        served = [c for c in _cmdlines() if "mlflow" in c and str(port) in c]
        assert served, "found no process of the dashboard"
        assert all(SECRET not in c for c in _cmdlines())
    finally:
        os.killpg(ui.pid, signal.SIGTERM)
        ui.wait(timeout=30)
