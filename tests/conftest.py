"""Shared fixtures: one local Ray cluster per session, a real MLflow server on PostgreSQL, and a
private PostgreSQL cluster a test may restart.

The PostgreSQL at 127.0.0.1:5432 (trust auth, user postgres) gets a fresh database per session,
dropped afterwards, so concurrent sessions never collide. The private cluster is the same
installation's binaries (initdb, pg_ctl) on a free port, in the test's own folder.
"""

from __future__ import annotations

import glob
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import pytest

PG = {"host": "127.0.0.1", "port": 5432, "user": "postgres"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _admin(sql: str) -> None:
    import psycopg2

    conn = psycopg2.connect(dbname="test", **PG)
    conn.autocommit = True  # CREATE / DROP DATABASE cannot run in a transaction
    try:
        conn.cursor().execute(sql)
    finally:
        conn.close()


def _wait_healthy(url: str, proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"mlflow server exited with {proc.returncode}")
        try:
            urllib.request.urlopen(f"{url}/health", timeout=2).close()
            return
        except OSError:
            time.sleep(0.5)
    raise RuntimeError(f"mlflow server at {url} not healthy after {timeout_s} s")


@pytest.fixture(scope="session")
def ray_cluster(tmp_path_factory):
    """A 2-CPU local Ray cluster; drivers in subprocesses join it through RAY_ADDRESS. Its
    workers (and this process) cache pretrained bases in a session folder, not the checkout."""
    from orchestrator.engine.cluster import ray_cluster as start

    with pytest.MonkeyPatch.context() as mp:
        # workers.pretrain.CACHE_ENV, named here so that surrogate-only sessions load no torch;
        # set before the cluster starts, whose workers inherit this environment.
        mp.setenv("ANCHORSWEEP_BASE_CACHE", str(tmp_path_factory.mktemp("bases")))
        with start(num_cpus=2) as cluster:
            yield cluster


@pytest.fixture(scope="session")
def postgres_mlflow(tmp_path_factory):
    """URL of an `mlflow server` on 127.0.0.1 backed by a fresh PostgreSQL database."""
    db = f"anchorsweep_test_{secrets.token_hex(4)}"
    _admin(f"CREATE DATABASE {db}")
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    mlflow = str(Path(sys.executable).with_name("mlflow"))
    cmd = [
        mlflow,
        "server",
        "--backend-store-uri",
        f"postgresql+psycopg2://postgres@127.0.0.1:5432/{db}",
    ]
    cmd += ["--artifacts-destination", str(tmp_path_factory.mktemp("pg_artifacts"))]
    cmd += ["--host", "127.0.0.1", "--port", str(port), "--workers", "1"]
    log = open(tmp_path_factory.mktemp("pg_log") / "server.log", "w")  # noqa: SIM115
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    try:
        _wait_healthy(url, proc, timeout_s=120)
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        log.close()
        _admin(f"DROP DATABASE IF EXISTS {db} WITH (FORCE)")


@pytest.fixture
def fresh_postgres():
    """URI of a PostgreSQL database without any schema yet, dropped after the test."""
    db = f"anchorsweep_fresh_{secrets.token_hex(4)}"
    _admin(f"CREATE DATABASE {db}")
    try:
        yield f"postgresql+psycopg2://postgres@127.0.0.1:5432/{db}"
    finally:
        _admin(f"DROP DATABASE IF EXISTS {db} WITH (FORCE)")


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory) -> Path:
    """An MLflow SQLite file with its schema migrated once (seconds each time) and copied per test."""
    from mlflow import MlflowClient

    path = tmp_path_factory.mktemp("sqlite_template") / "mlflow.db"
    MlflowClient(f"sqlite:///{path}").search_experiments()
    return path


@pytest.fixture
def sqlite_uri(sqlite_template, tmp_path) -> str:
    """A fresh SQLite store in the test's own folder."""
    shutil.copy(sqlite_template, tmp_path / "mlflow.db")
    return f"sqlite:///{tmp_path}/mlflow.db"


@pytest.fixture(params=["sqlite", "postgres"])
def tracking_uri(request):
    """Each test twice: a fresh SQLite store, and the shared PostgreSQL-backed MLflow server."""
    return request.getfixturevalue("sqlite_uri" if request.param == "sqlite" else "postgres_mlflow")


@pytest.fixture
def fill_disk_after(monkeypatch):
    """fill_disk_after(module, n): the store's disk fills once n trials are logged: from its
    (n + 1)-th call on, `module.finish_trial_run` (the sweep's or the search's) fails as
    SQLite's write does, wrapped by MLflow."""

    def fill(module, n: int) -> None:
        import sqlite3

        from mlflow.exceptions import MlflowException

        real, calls = module.finish_trial_run, []

        def finish(*args):
            calls.append(args)
            if len(calls) > n:
                try:
                    raise sqlite3.OperationalError("database or disk is full")
                except sqlite3.OperationalError as e:
                    raise MlflowException(f"(sqlite3.OperationalError) {e}") from e
            real(*args)

        monkeypatch.setattr(module, "finish_trial_run", finish)

    return fill


def _pg_bin(name: str) -> str:
    """A PostgreSQL server binary: on PATH, else where Debian's packages put it (CI and this
    machine's kind install the server there, off PATH). Missing is a failure, not a skip."""
    found = shutil.which(name) or next(
        iter(sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))), None
    )
    if found is None:
        raise RuntimeError(f"{name} not found: install the PostgreSQL server (postgresql package)")
    return found


@dataclass(frozen=True)
class PrivatePostgres:
    """A PostgreSQL cluster of the test's own, on a free port: `uri` to its `postgres` database;
    stop, start and restart as an operator does them (pg_ctl -m fast)."""

    data: Path
    port: int
    user: str | None
    """The unprivileged account the server runs as where the tests run as root (initdb
    refuses root)."""

    @property
    def uri(self) -> str:
        return f"postgresql+psycopg2://postgres@127.0.0.1:{self.port}/postgres"

    def ctl(self, *args: str) -> None:
        opts = f"-p {self.port} -k {self.data} -c listen_addresses=127.0.0.1"
        cmd = [_pg_bin("pg_ctl"), "-D", str(self.data), "-l", str(self.data / "server.log")]
        subprocess.run(
            [*cmd, "-o", opts, "-w", *args], check=True, capture_output=True, user=self.user
        )

    def stop(self) -> None:
        self.ctl("-m", "fast", "stop")

    def start(self) -> None:
        self.ctl("start")

    def restart(self) -> None:
        self.ctl("-m", "fast", "restart")


@pytest.fixture
def private_postgres():
    """A fresh PostgreSQL cluster (trust auth, user postgres) on a free port, removed after.
    Its folder is made directly in the temporary folder: the server's account must reach it,
    and pytest's own folders are the test user's alone."""
    user = "postgres" if os.geteuid() == 0 else None
    data = Path(tempfile.mkdtemp(prefix="anchorsweep-pg-"))
    if user is not None:
        shutil.chown(data, user)
    init = [_pg_bin("initdb"), "-D", str(data), "-U", "postgres", "--auth=trust", "-N"]
    subprocess.run(init, check=True, capture_output=True, user=user)
    pg = PrivatePostgres(data, _free_port(), user)
    pg.start()
    try:
        yield pg
    finally:
        subprocess.run(
            [_pg_bin("pg_ctl"), "-D", str(data), "-m", "immediate", "stop"],
            capture_output=True, user=user,
        )  # fmt: skip
        shutil.rmtree(data, ignore_errors=True)
