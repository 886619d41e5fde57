"""The command line's habits: --set on sweep and study, sweep --dry-run, --json, --version,
report creating nothing, and errors named by the command or flag that raised them."""

from __future__ import annotations

import importlib.metadata
import json
import os
import signal
import socket
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.engine import serving
from orchestrator.engine.cluster import check_ray_address
from orchestrator.engine.errors import BadInput
from orchestrator.engine.ledger import Invocation
from orchestrator.engine.sweepfile import load_sweep
from orchestrator.engine.tracking import create_trial_run, finish_trial_run, open_store
from workers.spec import TrialResult

SWEEP = "base: surrogate\nset: {method: anchor, surrogate.n_eval: 256}\naxes: {N: [40, 80], K: [2, 4, 8]}\n"  # fmt: skip


def _ids(out: str) -> list[str]:
    return [line.split()[0] for line in out.strip().splitlines()]


def _files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def _one_line_error(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err, err
    return err


@pytest.fixture
def files(tmp_path, monkeypatch):
    """A sweep file, the same file with sigma = 0.2 written in its set, and a study of each."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a.yaml").write_text(SWEEP)
    (tmp_path / "b.yaml").write_text(SWEEP.replace("{method", "{sigma: 0.2, method"))
    for name in ("a", "b"):
        (tmp_path / f"study_{name}.yaml").write_text(f"sweeps:\n  theory_check: {name}.yaml\n")
    return tmp_path


def test_set_enters_trial_ids_as_the_files_values_do_and_dry_run_writes_nothing(files, capsys):
    assert main(["expand", "a.yaml"]) == 0
    plain = _ids(capsys.readouterr().out)
    assert main(["sweep", "a.yaml", "--dry-run"]) == 0  # no --set: the same trials
    assert _ids(capsys.readouterr().out) == plain
    assert main(["expand", "b.yaml"]) == 0
    written = _ids(capsys.readouterr().out)
    assert main(["sweep", "a.yaml", "--dry-run", "--set", "sigma=0.2"]) == 0
    assert _ids(capsys.readouterr().out) == written and set(written).isdisjoint(plain)
    assert main(["study", "study_b.yaml", "--dry-run"]) == 0
    studied = _ids(capsys.readouterr().out)
    assert main(["study", "study_a.yaml", "--dry-run", "--set", "sigma=0.2"]) == 0
    assert _ids(capsys.readouterr().out) == studied == written
    assert load_sweep(files / "a.yaml", {"sigma": 0.2}).sets == {"sigma": 0.2}
    assert _files(files) == ["a.yaml", "b.yaml", "study_a.yaml", "study_b.yaml"]


@pytest.mark.parametrize(
    "item, shown",
    [
        ("sigma", "'sigma' is not KEY=VALUE"),
        ("sigmaa=0.2", "key 'sigmaa': not a TrialSpec field; did you mean 'sigma'?"),
        ("K=4", "key 'K': the sweep file a.yaml varies it"),
        ("sigma=-1", "key 'sigma'"),
        ("sigma=true", "key 'sigma': true is a boolean"),
        ("surrogate.n_eval=[", "is no YAML value"),
    ],
)
@pytest.mark.parametrize("command", ["sweep", "study"])
def test_a_bad_set_is_one_line_naming_the_flag_before_any_store(
    files, capsys, item, shown, command
):
    target = "a.yaml" if command == "sweep" else "study_a.yaml"
    err = _one_line_error(capsys, [command, target, "--set", item])
    assert err.startswith("error: --set: ") and shown in err, err
    assert _files(files) == ["a.yaml", "b.yaml", "study_a.yaml", "study_b.yaml"]  # no mlflow.db


def test_the_same_set_twice_is_refused(files, capsys):
    err = _one_line_error(capsys, ["sweep", "a.yaml", "--set", "sigma=0.2", "--set", "sigma=0.3"])
    assert "--set: key 'sigma': given twice" in err


def test_expand_json_is_one_document_of_the_trials(files, capsys):
    assert main(["expand", "a.yaml"]) == 0
    text = _ids(capsys.readouterr().out)
    assert main(["expand", "a.yaml", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [t["trial_id"] for t in doc["trials"]] == text and doc["base"] == "surrogate"
    assert doc["trials"][0]["cell"] == {"N": 40, "K": 2}
    assert doc["trials"][0]["spec"]["surrogate"]["n_eval"] == 256


def test_plan_json_carries_the_plan(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["plan", "--N", "120", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["N"] == 120 and doc["N_A"] + doc["N_probe"] + doc["N_bd"] == 120
    assert (
        len(doc["anchors_m"]) == doc["K"] == len(doc["repeats"])
        and sum(doc["repeats"]) == doc["N_A"]
    )


def test_version_is_the_packages(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.split()[-1] == importlib.metadata.version("anchorsweep")


def _result(spec) -> TrialResult:
    metrics = {"S_1": 0.5, "S_2": 0.4, "S_3": 0.3, "S_mean": 0.4}
    arrays = {"anchors": np.full((spec.K, spec.d), 0.5), "repeats": np.full(spec.K, 2)}
    arrays |= {"probe_points": np.zeros((6, spec.d)), "deviation": np.arange(6.0)}
    return TrialResult(spec, metrics, "cpu", 16, {}, {"total_s": 0.1}, arrays)


def test_report_json_reads_what_the_store_holds(files, sqlite_uri, capsys):
    sweep = load_sweep(files / "a.yaml")
    store = open_store(sqlite_uri, sweep.name)
    inv = Invocation.start(store, "parent", {})
    spec = sweep.specs[0]
    finish_trial_run(store, create_trial_run(store, spec, inv.run_id), _result(spec))
    inv.end("FINISHED")
    argv = ["report", "a.yaml", "--tracking-uri", sqlite_uri, "--reports-dir", "out", "--json"]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc["sweep"], doc["finished"], doc["missing"]) == ("a", 1, len(sweep.specs) - 1)
    assert doc["trials"][0]["trial_id"] == spec.trial_id and doc["trials"][0]["S_mean"] == 0.4
    assert Path(doc["report"]).is_file()


def test_report_refuses_a_missing_store_and_creates_nothing(files, capsys):
    err = _one_line_error(capsys, ["report", "a.yaml"])  # the default store, absent here
    assert err.startswith("error: report: no store sqlite:///mlflow.db"), err
    assert _files(files) == ["a.yaml", "b.yaml", "study_a.yaml", "study_b.yaml"]


def test_report_of_a_sweep_the_store_never_ran_names_the_command(files, sqlite_uri, capsys):
    err = _one_line_error(capsys, ["report", "a.yaml", "--tracking-uri", sqlite_uri])
    assert err.startswith("error: report: no experiment 'a'"), err


SLOW_SERVER = """
import http.server, sys, time
time.sleep(1.5)  # a server that takes a while to come up, as on a busy machine
server = http.server.HTTPServer(("127.0.0.1", int(sys.argv[1])), http.server.SimpleHTTPRequestHandler)
server.handle_request()  # the poll that finds it answering
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_dashboards_address_is_printed_once_its_server_answers(tmp_path, capsys):
    port = _free_port()
    started = time.monotonic()
    code = serving.serve([sys.executable, "-c", SLOW_SERVER, str(port)], port, "READY")
    assert code == 0 and time.monotonic() - started >= 1.5
    out, err = capsys.readouterr()
    assert out == "READY\n" and f"127.0.0.1:{port}" in err


def test_a_dashboard_whose_server_dies_prints_no_address(capsys):
    port = _free_port()
    assert serving.serve([sys.executable, "-c", "raise SystemExit(4)"], port, "READY") == 4
    assert capsys.readouterr().out == ""


def test_a_busy_port_is_one_line_naming_the_flag_and_starts_nothing(sqlite_uri, capsys):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        for argv in (["ui", "--tracking-uri", sqlite_uri], ["optuna-ui"]):
            err = _one_line_error(capsys, [*argv, "--port", str(port)])
            assert err.startswith(f"error: --port: port {port} on 127.0.0.1 is in use"), err


SMOKE = str(Path(__file__).resolve().parents[1] / "sweeps" / "smoke.yaml")


@pytest.mark.parametrize(
    "argv",
    [
        ["sweep", SMOKE],
        ["study", "study_a.yaml"],
        [
            "search",
            "--N",
            "40",
            "--task",
            "surrogate",
            "--trials",
            "2",
            "--storage",
            "sqlite:///o.db",
        ],
    ],
    ids=["sweep", "study", "search"],
)
@pytest.mark.parametrize("via", ["RAY_ADDRESS", "--address"])
def test_an_unreachable_ray_cluster_is_one_line_and_exit_2_before_any_store(
    files, capsys, monkeypatch, argv, via
):
    address = f"127.0.0.1:{_free_port()}"  # nothing listens there
    if via == "RAY_ADDRESS":
        monkeypatch.setenv("RAY_ADDRESS", address)
    else:
        monkeypatch.delenv("RAY_ADDRESS", raising=False)
        argv = [*argv, "--address", address]
    started = time.monotonic()
    err = _one_line_error(capsys, argv)
    assert time.monotonic() - started < 10
    assert err.startswith(f"error: {via}: no Ray cluster answers at {address}"), err
    assert _files(files) == ["a.yaml", "b.yaml", "study_a.yaml", "study_b.yaml"]  # no store


def test_the_ray_address_is_probed_flag_first_and_refused_when_malformed(monkeypatch):
    with socket.socket() as head:
        head.bind(("127.0.0.1", 0))
        head.listen()
        up = f"127.0.0.1:{head.getsockname()[1]}"
        monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{_free_port()}")
        assert check_ray_address(up) == up  # the flag wins over the environment
        assert check_ray_address(f"ray://{up}") == f"ray://{up}"
        monkeypatch.setenv("RAY_ADDRESS", up)
        assert check_ray_address(None) == up
    monkeypatch.delenv("RAY_ADDRESS")
    assert check_ray_address(None) is None  # a local cluster
    assert check_ray_address("auto") == "auto"
    for bad, shown in (("", "is empty"), ("headnode", "is not host:port")):
        with pytest.raises(BadInput, match=shown):
            check_ray_address(bad)


def test_a_sweep_run_with_set_logs_its_values_and_its_trials(
    files, sqlite_uri, ray_cluster, capsys
):
    argv = ["sweep", "a.yaml", "--set", "sigma=0.2", "--tracking-uri", sqlite_uri]
    assert main([*argv, "--reports-dir", "out"]) == 0
    from mlflow import MlflowClient

    client = MlflowClient(sqlite_uri)
    exp = client.get_experiment_by_name("a").experiment_id
    runs = client.search_runs([exp])
    (parent,) = [r for r in runs if r.data.tags.get("anchorsweep.role") == "sweep"]
    assert json.loads(parent.data.tags["sweep_set"]) == {"sigma": 0.2}
    trials = [r for r in runs if r.data.tags.get("anchorsweep.role") == "trial"]
    expected = load_sweep(files / "a.yaml", {"sigma": 0.2}).specs
    assert {r.data.tags["trial_id"] for r in trials} == {s.trial_id for s in expected}
    assert {r.data.params["sigma"] for r in trials} == {"0.2"}
    assert "anchorsweep ui --tracking-uri" in capsys.readouterr().out.strip().splitlines()[-1]


def test_a_stop_while_ray_starts_stops_at_once(monkeypatch):
    """ray.init may take minutes (a local cluster on a busy machine) and holds nothing to end
    in order: a SIGTERM then stops at once, and what had started of the cluster is shut down."""
    import ray

    from orchestrator.engine.cluster import ray_cluster
    from orchestrator.engine.driver import orderly_stop

    def slow_init(**_):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(30)

    shut = []
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", slow_init)
    monkeypatch.setattr(ray, "shutdown", lambda: shut.append(True))
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    before = signal.getsignal(signal.SIGTERM)
    started = time.monotonic()
    with pytest.raises(KeyboardInterrupt), orderly_stop(), ray_cluster(num_cpus=1):
        pass
    assert time.monotonic() - started < 5 and shut == [True]
    assert signal.getsignal(signal.SIGTERM) is before
