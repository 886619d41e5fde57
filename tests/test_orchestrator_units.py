"""Orchestrator parts without Ray: cohort planning, the ledger and its claims, run contents,
report tables, and the CLI's bad-input contract."""

from __future__ import annotations

import getpass
import io
import json
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import mlflow
import numpy as np
import pytest
from rich.console import Console

from orchestrator import cli
from orchestrator.cli import main
from orchestrator.engine import progress
from orchestrator.engine.cluster import Cluster
from orchestrator.engine.cohorts import plan_cohorts
from orchestrator.engine.driver import (
    TAG_ENDED,
    WAIT_S,
    checkpoint,
    orderly_stop,
    pause,
    with_installed_driver,
)
from orchestrator.engine.errors import BadInput
from orchestrator.engine.faults import store_fault, store_faults
from orchestrator.engine.ledger import (
    TAG_BEAT,
    TAG_HOST,
    TAG_PID,
    Invocation,
    claim,
    clean,
    end_lost_parents,
    invocation,
    read_ledger,
)
from orchestrator.engine.preflight import preflight
from orchestrator.engine.report import SLUG_FILE_CHARS, _file_slug, record, write_report
from orchestrator.engine.sweep import sweep_view
from orchestrator.engine.sweepfile import load_sweep
from orchestrator.engine.tracking import (
    COMPUTE_S,
    DEFAULT_URI,
    TAG_ERROR,
    TAG_KIND,
    TAG_NOTE,
    TAG_ROLE,
    TAG_VIEW,
    check_uri,
    create_trial_run,
    fail_trial_run,
    finish_trial_run,
    open_store,
    resolve_uri,
    trial_metrics,
    trial_run_name,
    trial_runs,
    view_url,
)
from workers.cost import logs_model
from workers.spec import TrialResult, TrialSpec


def _spec(**kw) -> TrialSpec:
    kw = {"kind": "surrogate", "task": "surrogate", "method": "anchor", "N": 40, "K": 4} | kw
    return TrialSpec(**kw)


def _fixed(n: int):
    return lambda kind, device: n


def test_trial_ids_survive_options_added_later_at_their_default():
    """The id of this spec is pinned: it changes only when a default of the recipe changes (the
    epoch-sized training did, and Stage 2's replay of the anchors), or resumed sweeps would
    rerun every finished trial; train.matmul and the difficulty and pretraining groups, options
    of LATER_FIELDS, enter the hash only when set away from their defaults."""
    old = TrialSpec(kind="surrogate", task="surrogate", method="anchor", N=100, K=10)
    assert old.trial_id == "c7efc8c374ee"
    noisy = old.model_copy(
        update={"difficulty": old.difficulty.model_copy(update={"obs_noise": 0.01})}
    )
    assert noisy.trial_id != old.trial_id
    same = old.model_copy(update={"train": old.train.model_copy(update={"matmul": "fp32"})})
    assert same.trial_id == old.trial_id
    tf32 = TrialSpec(**{**old.model_dump(), "train": {**old.train.model_dump(), "matmul": "tf32"}})
    assert tf32.trial_id != old.trial_id


@pytest.mark.parametrize(
    "gpus, per_gpu, slots, share", [(0, 1, 2, None), (2, 1, 2, 1.0), (2, 3, 6, 1 / 3)]
)
def test_cluster_slots_and_gpu_shares(gpus, per_gpu, slots, share):
    c = Cluster("local", 2, gpus, per_gpu)
    assert c.slots == slots
    assert c.task_options() == ({"num_gpus": share} if gpus else {"num_cpus": 1})
    with pytest.raises(ValueError, match="cohorts_per_gpu"):
        Cluster("local", 2, gpus, 0)


def test_cohorts_respect_capacity_and_keep_every_trial_once_in_order():
    specs = [_spec(seed=s) for s in range(10)]
    cohorts = plan_cohorts(specs, "cpu", slots=1, capacity=_fixed(4))
    assert [len(c) for c in cohorts] == [4, 3, 3]
    assert [s for c in cohorts for s in c] == specs


def test_cohorts_split_to_fill_device_slots():
    specs = [_spec(seed=s) for s in range(8)]
    cohorts = plan_cohorts(specs, "cuda", slots=4, capacity=_fixed(64))
    assert sorted(len(c) for c in cohorts) == [2, 2, 2, 2]
    assert sorted(s.seed for c in cohorts for s in c) == list(range(8))


def test_cohorts_group_trials_of_one_length_and_start_with_the_longest():
    """Budgets interleaved in expansion order: each cohort holds one budget, so none trains
    on for a longer member's steps, and the longest cohorts are dispatched first."""
    specs = [_spec(N=n, seed=s) for s in range(4) for n in (20, 80)]
    cohorts = plan_cohorts(specs, "cpu", slots=1, capacity=_fixed(2))
    assert [[s.N for s in c] for c in cohorts] == [[80, 80]] * 2 + [[20, 20]] * 2
    assert sorted(s.seed for c in cohorts for s in c) == sorted(s.seed for s in specs)
    # Expansion order within a length.
    assert [s.seed for c in cohorts[:2] for s in c] == [0, 1, 2, 3]


def test_cohorts_fill_whole_rounds_of_the_slots():
    """Three cohorts' worth on two cores would end on one cohort beside an idle core: the
    costliest is halved instead, so the last round runs two half cohorts."""
    specs = [_spec(seed=s) for s in range(12)]
    cohorts = plan_cohorts(specs, "cpu", slots=2, capacity=_fixed(4))
    assert [len(c) for c in cohorts] == [4, 4, 2, 2]
    assert sorted(s.seed for c in cohorts for s in c) == list(range(12))
    assert len(plan_cohorts(specs, "cpu", slots=3, capacity=_fixed(4))) == 3
    assert len(plan_cohorts(specs[:1], "cpu", slots=2, capacity=_fixed(4))) == 1


def test_cohorts_never_mix_incompatible_trials_and_cohort_size_overrides():
    a = [_spec(seed=s) for s in range(3)]
    b = [_spec(seed=s, surrogate={"n_eval": 64}) for s in range(3)]
    c = [_spec(seed=s, d=3) for s in range(3)]
    cohorts = plan_cohorts(a + b + c, "cpu", slots=1, cohort_size=2, capacity=_fixed(64))
    for cohort in cohorts:
        assert len(cohort) <= 2
        assert len({(s.d, s.surrogate.n_eval) for s in cohort}) == 1
    assert sum(map(len, cohorts)) == 9


def _result(spec: TrialSpec, curves=None) -> TrialResult:
    metrics = {"S_1": 0.5, "S_2": 0.4, "S_3": 0.3, "S_mean": 0.4}
    metrics |= {f"{k}_lo": v - 0.1 for k, v in list(metrics.items())}
    arrays = {"anchors": np.full((spec.K, spec.d), 0.5), "repeats": np.full(spec.K, 2)}
    arrays |= {
        "probe_points": np.random.default_rng(0).random((6, spec.d)),
        "deviation": np.arange(6.0),
    }
    return TrialResult(spec, metrics, "cpu", 16, curves or {}, {"total_s": 0.1}, arrays)


def assert_source_tags(tags) -> None:
    """MLflow's own source fields, as git and the system give them for this checkout."""
    from mlflow.utils import mlflow_tags as m

    def git(*args):
        return subprocess.run(["git", *args], capture_output=True, text=True, check=True).stdout

    assert tags[m.MLFLOW_GIT_COMMIT] == git("rev-parse", "HEAD").strip()
    assert tags[m.MLFLOW_GIT_BRANCH] == git("rev-parse", "--abbrev-ref", "HEAD").strip()
    dirty = bool(git("status", "--porcelain", "--untracked-files=no").strip())
    assert tags[m.MLFLOW_GIT_DIRTY] == str(dirty).lower()
    assert tags[m.MLFLOW_SOURCE_NAME] == "anchorsweep" and tags[m.MLFLOW_USER] == getpass.getuser()


def _children(store):
    return {r.trial_id: r for r in trial_runs(store)}


def test_a_trial_run_holds_params_metrics_curves_tags_and_artifacts(tracking_uri):
    store = open_store(tracking_uri, f"units_run_{os.getpid()}_{time.time_ns()}")
    inv = Invocation.start(store, "parent", {})
    spec = _spec(method="aca", N=40, K=4)
    run_id = create_trial_run(store, spec, inv.run_id)
    finish_trial_run(store, run_id, _result(spec, {"stage1_loss": [3.0, 2.0, 1.0]}))
    run = store.client.get_run(run_id)
    assert run.info.status == "FINISHED" and run.info.run_name == "N40-K4-aca-s0"
    assert run.data.params == {k: str(v) for k, v in spec.flat_params().items()}
    assert run.data.metrics["S_mean"] == 0.4 and run.data.metrics["S_1_lo"] == pytest.approx(0.4)
    history = store.client.get_metric_history(run_id, "stage1_loss")
    assert [(m.step, m.value) for m in history] == [(0, 3.0), (1, 2.0), (2, 1.0)]
    tags = run.data.tags
    assert tags[TAG_NOTE] == "aca on surrogate, N = 40: N_A 28, N_probe 8, N_bd 4; K = 4 " + (
        "(center_rect), k = 2, seed 0"
    )
    assert tags["trial_id"] == spec.trial_id and tags["method"] == "aca"
    assert tags["task"] == "surrogate" and tags["mlflow.parentRunId"] == inv.run_id
    assert_source_tags(tags)
    parent = store.client.get_run(inv.run_id).data.tags
    assert_source_tags(parent)
    assert parent["version.mlflow"] == mlflow.__version__ and "version.ray" in parent
    assert "version.anchorsweep" in parent and "version.mlflow" not in tags  # the parent's only
    names = {a.path for a in store.client.list_artifacts(run_id)}
    assert {"spec.json", "arrays.npz", "anchor_map.png", "deviation_map.png"} <= names

    failed = create_trial_run(store, _spec(seed=1), inv.run_id)
    fail_trial_run(store, failed, "ValueError: boom", "Traceback ...\nValueError: boom")
    run = store.client.get_run(failed)
    assert run.info.status == "FAILED" and run.data.tags[TAG_ERROR] == "ValueError: boom"
    assert "error.txt" in {a.path for a in store.client.list_artifacts(failed)}
    inv.end("FINISHED")


def test_a_record_from_a_fresh_result_is_the_one_read_back_and_artifacts_sit_by_the_store(
    sqlite_template, tmp_path, monkeypatch
):
    """Whichever path a trial took into the report (its result now, or its run read back on a
    resume), its record has the same keys and values; its artifacts go beside the SQLite file,
    not into the working directory."""
    (tmp_path / "db").mkdir()
    (tmp_path / "cwd").mkdir()
    db = tmp_path / "db" / "mlflow.db"
    db.write_bytes(sqlite_template.read_bytes())
    monkeypatch.chdir(tmp_path / "cwd")
    store = open_store(f"sqlite:///{db}", "schema")
    inv = Invocation.start(store, "parent", {})
    spec = _spec(method="aca", N=40, K=4)
    result = _result(spec, {"stage1_loss": [3.0, 2.0, 1.5], "stage2_loss": [0.5, 0.25]})
    result = replace(result, placement={"start": 100.0, "end": 102.5})
    run_id = create_trial_run(store, spec, inv.run_id)
    finish_trial_run(store, run_id, result)
    fresh = trial_metrics(result)
    assert fresh[COMPUTE_S] == 2.5 and fresh["time.total_s"] == 0.1
    assert fresh["stage1_loss"] == 1.5 and fresh["episodes_per_region"] == 16.0
    (back,) = trial_runs(store)
    assert back.metrics == fresh
    assert json.dumps(record(spec, back.metrics)) == json.dumps(record(spec, fresh))
    assert (tmp_path / "db" / "mlartifacts" / "schema").is_dir()
    assert list((tmp_path / "cwd").iterdir()) == []
    inv.end("FINISHED")


def test_the_experiment_carries_its_description_and_opens_in_its_view(
    sqlite_uri, tmp_path, monkeypatch, capsys
):
    """MLflow's own means: the experiment's description, its kind (the runs table rather than
    the GenAI pages), a saved view of the trials with the study's columns, best first, and the
    address that opens it, which `ui` prints once the store's server answers."""
    path = tmp_path / "view_demo.yaml"
    path.write_text(
        "description: K against N.\nbase: surrogate\naxes:\n  N: [40, 80]\n  K: [2, 4]\n"
    )
    sweep = load_sweep(path)
    store = open_store(sqlite_uri, sweep.name, sweep_view(sweep).tags())
    tags = store.client.get_experiment(store.experiment_id).tags
    note = tags[TAG_NOTE]
    assert note.startswith("**Sweep `view_demo`** (4 trials, base `surrogate`")
    assert "K against N." in note
    assert "S@1" in note and COMPUTE_S in note and "Duration" in note
    assert tags[TAG_KIND] == "custom_model_development"
    view = json.loads(tags[TAG_VIEW])
    state = json.loads(view["state"])
    assert state["searchFilter"] == "tags.`anchorsweep.role` = 'trial'"
    assert state["orderByKey"] == "metrics.`S_mean`" and state["orderByAsc"] is False
    params = ["params.`N`", "params.`K`", "params.`method`", "params.`seed`"]
    metrics = [f"metrics.`{m}`" for m in ("S_1", "S_2", "S_3", "S_mean", COMPUTE_S)]
    assert state["selectedColumns"] == params + metrics

    # A sweep file edited since: the next invocation says so.
    path.write_text(path.read_text().replace("K against N.", "K against N, again."))
    open_store(sqlite_uri, sweep.name, sweep_view(load_sweep(path)).tags())
    assert "K against N, again." in store.client.get_experiment(store.experiment_id).tags[TAG_NOTE]

    Invocation.start(store, "parent", {}).end("FINISHED")  # the experiment that ran last
    served = []
    monkeypatch.setattr(
        cli, "serve", lambda argv, port, ready, env: served.append((argv, ready, env)) or 0
    )
    monkeypatch.chdir(tmp_path)
    assert main(["ui", "--tracking-uri", sqlite_uri, "--port", "5123"]) == 0
    url = view_url("http://127.0.0.1:5123", store.experiment_id)
    assert url.endswith(
        f"/#/experiments/{store.experiment_id}/runs?viewStateShareKey=anchorsweep"
        "&workflowType=machine_learning"
    )
    ((argv, ready, env),) = served
    assert ready.startswith(f"MLflow dashboard: {url}  (experiment 'view_demo'")
    assert sqlite_uri not in argv and env["MLFLOW_BACKEND_STORE_URI"] == sqlite_uri
    root = Path(sqlite_uri.removeprefix("sqlite:///")).parent / "mlartifacts"
    assert argv[argv.index("--default-artifact-root") + 1] == root.as_uri()
    assert argv[argv.index("--port") + 1] == "5123"
    assert main(["ui", "--tracking-uri", sqlite_uri, "--experiment", "nope"]) == 2
    assert "error: --experiment: no experiment 'nope'" in capsys.readouterr().err


def _parent(store, host: str, pid: int, beat: float) -> str:
    tags = {TAG_ROLE: "sweep", TAG_HOST: host, TAG_PID: str(pid), TAG_BEAT: str(beat)}
    return store.client.create_run(store.experiment_id, run_name="fake", tags=tags).info.run_id


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_the_ledger_tells_finished_busy_and_stale_apart(sqlite_uri):
    store = open_store(sqlite_uri, "ledger")
    me = Invocation.start(store, "me", {})
    here, now = socket.gethostname(), time.time()
    owners = {
        "live_elsewhere": _parent(store, "elsewhere", 1, now),
        "dead_pid_here": _parent(store, here, _dead_pid(), now),
        "silent_elsewhere": _parent(store, "elsewhere", 1, now - 3600),
    }
    specs = {name: _spec(seed=i) for i, name in enumerate([*owners, "done", "failed"])}
    runs = {name: create_trial_run(store, specs[name], owners[name]) for name in owners}
    done = create_trial_run(store, specs["done"], owners["live_elsewhere"])
    finish_trial_run(store, done, _result(specs["done"]))
    failed = create_trial_run(store, specs["failed"], owners["live_elsewhere"])
    store.client.set_terminated(failed, "FAILED")

    ledger = read_ledger(store, me.run_id)
    assert set(ledger.finished) == {specs["done"].trial_id}
    assert ledger.busy == {specs["live_elsewhere"].trial_id}
    stale = {r.run_id for r in ledger.stale}
    assert stale == {runs["dead_pid_here"], runs["silent_elsewhere"], failed}
    assert ledger.dead_owners == {owners["dead_pid_here"], owners["silent_elsewhere"]}

    clean(store, ledger)  # lost claims go; the failed attempt stays until its trial reruns
    for run_id in stale - {failed}:
        info = store.client.get_run(run_id).info
        assert info.lifecycle_stage == "deleted" and info.status == "FAILED"
    assert store.client.get_run(failed).info.lifecycle_stage == "active"
    clean(store, read_ledger(store, me.run_id), rerun=[specs["failed"].trial_id])
    assert store.client.get_run(failed).info.lifecycle_stage == "deleted"
    assert store.client.get_run(owners["dead_pid_here"]).info.status == "FAILED"
    assert store.client.get_run(owners["live_elsewhere"]).info.status == "RUNNING"
    me.end("FINISHED")


def test_a_lost_drivers_parent_run_ends_with_no_trial_runs_left(sqlite_uri):
    """A driver killed after it released its claims (or before its first) leaves a RUNNING
    parent that no trial run names: it ends FAILED all the same, a live one runs on."""
    store = open_store(sqlite_uri, "orphans")
    here, now = socket.gethostname(), time.time()
    lost = [_parent(store, here, _dead_pid(), now), _parent(store, "elsewhere", 1, now - 3600)]
    live = [_parent(store, "elsewhere", 1, now), _parent(store, here, os.getpid(), now)]
    done = _parent(store, here, _dead_pid(), now)
    store.client.set_terminated(done, "FINISHED")
    study = _parent(store, here, _dead_pid(), now)
    store.client.set_tag(study, TAG_ROLE, "study")  # a study's parent: not a sweep's to end
    end_lost_parents(store, "sweep")
    assert store.client.get_run(study).info.status == "RUNNING"
    for run_id in lost:
        run = store.client.get_run(run_id)
        assert (run.info.status, run.data.tags[TAG_ENDED]) == ("FAILED", "driver lost")
    assert [store.client.get_run(r).info.status for r in live] == ["RUNNING", "RUNNING"]
    assert store.client.get_run(done).info.status == "FINISHED"


def test_claims_never_let_two_invocations_hold_one_trial(sqlite_uri):
    store = open_store(sqlite_uri, "claims")
    a, b = Invocation.start(store, "a", {}), Invocation.start(store, "b", {})
    specs = [_spec(seed=s) for s in range(4)]
    assert claim(a, specs[:2]) == specs[:2]
    assert claim(b, specs) == specs[2:]  # a holds the first two
    # A race: b created its claim on a new trial just before a looks; a must back off.
    race = _spec(seed=9)
    create_trial_run(store, race, b.run_id)
    assert claim(a, [race]) == []
    held = [set(a.claims), set(b.claims)]
    assert not held[0] & held[1]
    active = [r.trial_id for r in trial_runs(store)]
    assert sorted(active) == sorted([s.trial_id for s in specs] + [race.trial_id])
    a.end("KILLED")  # an interrupted invocation's open claims are discarded
    assert {r.trial_id for r in trial_runs(store)} == {s.trial_id for s in specs[2:]} | {
        race.trial_id
    }
    b.end("KILLED")


def test_a_stop_makes_no_claim_and_the_end_releases_every_claim_in_one_statement(sqlite_uri):
    from mlflow.entities import ViewType
    from sqlalchemy import event
    from sqlalchemy.engine import Engine

    store = open_store(sqlite_uri, "release")
    a, b = Invocation.start(store, "a", {}), Invocation.start(store, "b", {})
    specs = [_spec(seed=s) for s in range(6)]
    claim(a, specs[:4])
    finish_trial_run(store, a.claims.pop(specs[0].trial_id), _result(specs[0]))
    claim(b, specs[4:5])
    with orderly_stop(), pytest.raises(KeyboardInterrupt):
        os.kill(os.getpid(), signal.SIGTERM)
        claim(a, specs[5:])
    updates = []

    def count(conn, cursor, statement, *args):
        updates.extend([statement] if statement.startswith("UPDATE runs") else [])

    event.listen(Engine, "after_cursor_execute", count)
    try:
        a.end("KILLED")
    finally:
        event.remove(Engine, "after_cursor_execute", count)
    assert len(updates) == 2, updates  # the three open claims at once, then the parent run
    runs = store.client.search_runs([store.experiment_id], "", run_view_type=ViewType.ALL)
    killed = ("KILLED", "deleted")
    assert {r.info.run_name: (r.info.status, r.info.lifecycle_stage) for r in runs} == {
        trial_run_name(specs[0]): ("FINISHED", "active"),
        **{trial_run_name(s): killed for s in specs[1:4]},
        trial_run_name(specs[4]): ("RUNNING", "active"),  # another invocation's claim
        "a": ("KILLED", "active"),
        "b": ("RUNNING", "active"),
    }  # and none for specs[5], asked after the stop
    b.end("KILLED")


def test_report_tables_cover_regions_methods_ablations_and_k_star(tmp_path):
    path = tmp_path / "r.yaml"
    path.write_text(
        "base: surrogate\naxes:\n  N: [40, 80]\n  K: [2, 4, 8]\n  method: [anchor, aca, aca_random]\nseeds: 2\n"
    )
    sweep = load_sweep(path)
    rng = np.random.default_rng(0)
    rows = []
    for spec in sweep.specs:
        peak = 1 - abs(np.log2(spec.K) - 2) * 0.2  # best at K = 4
        m = {
            k: float(np.clip(peak + 0.01 * rng.standard_normal(), 0, 1))
            for k in ("S_1", "S_2", "S_3")
        }
        rows.append(record(spec, m | {"S_mean": float(np.mean(list(m.values())))}))
    report = write_report(sweep, rows, tmp_path / "out")
    md = report.markdown
    for title in (
        "Success by region and budget",
        "Methods side by side",
        "Ablations",
        "K* per budget",
    ):
        assert f"## {title}" in md
    assert "| 40 | 2 | anchor | 2 |" in md
    assert "random probes" in md and "full fine-tune" not in md
    # Two budgets: a slope through two points, said so instead of "± nan".
    assert "log K* / log N slope of the smoothed K*" in md
    assert "(two budgets, no standard error)" in md
    assert "nan" not in md.split("## K* per budget")[1]
    best = {
        (r["method"], r["N"]): r["K_best"] for r in report.kstar_rows if r["metric"] == "S_mean"
    }
    assert set(best.values()) == {4} and len(best) == 6
    files = {p.name for p in (tmp_path / "out").iterdir()}
    assert {"summary.md", "results.csv", "kstar.csv"} <= files
    assert any(f.startswith("success_vs_K_") for f in files)


def test_plot_file_names_stay_short_and_distinct_for_cells_of_many_fields():
    """The mechanism map crosses enough fields that a cell's slug passes a file name's 255
    bytes; its plot names keep a prefix and a hash, so two cells differing only at the end
    still get two files, while a short cell keeps its readable slug."""
    fields = {
        "method": "anchor", "policy.bandwidth": 0.06, "difficulty.calibration_yaw": 0.05,
        "difficulty.grasp_offset": 0.012, "policy.kind": "knn", "difficulty.practice": 0.0,
        "policy.fourier_scale": 0.0, "train.stage1_steps": None, "train.batch_size": 256,
        "task": "stack",
    }  # fmt: skip
    a, b = (_file_slug({**fields, "eval.success_radius": r}) for r in (0.01, 0.02))
    assert a != b and len(a) == len(b) == SLUG_FILE_CHARS
    assert a.startswith("method-anchor_policy.bandwidth-0.06")
    assert _file_slug({"N": 12}) == "N-12" and _file_slug({}) == "all"


def test_k_star_per_budget_reads_k_from_a_zip_group_and_mechanism_rows_get_their_section(tmp_path):
    """K zipped with N (a K grid per budget, as grids and mechanism sweeps write it) still gives
    K* per budget; a sweep setting mechanism fields gets the Mechanisms section with a line on
    each field it sets."""
    path = tmp_path / "z.yaml"
    path.write_text(
        "base: franka_debug\nset: {method: anchor, policy.kind: knn}\n"
        "grids:\n  - zip: [{N: [12, 12, 12, 12, 24, 24, 24, 24], K: [0, 1, 2, 4, 0, 1, 2, 4]}]\n"
        "  - set: {policy.bandwidth: 0.0}\n    zip: [{N: [12, 12, 24, 24], K: [0, 2, 0, 2]}]\n"
        "seeds: 2\n"
    )
    sweep = load_sweep(path)
    rows = []
    for spec in sweep.specs:
        s = 0.9 - 0.1 * abs(spec.K - 2) if spec.K else 0.5
        rows.append(record(spec, {"S_1": s, "S_2": s, "S_3": s, "S_mean": s}))
    md = write_report(sweep, rows, tmp_path / "out").markdown
    assert "## K* per budget" in md and "## Mechanisms" in md and "## Regime map" not in md
    mech = md.split("## Mechanisms")[1]
    assert "- `policy.kind`:" in mech and "- `policy.bandwidth`:" in mech
    assert "- `difficulty.grasp_offset`" not in mech  # a field no record sets has no line
    assert "| kind=knn | 12 | anchor |" in mech and "anchors win" in mech


def test_report_shows_the_gate_and_marks_k_star_built_on_flagged_trials(tmp_path):
    path = tmp_path / "g.yaml"
    path.write_text("base: surrogate\naxes:\n  N: [40, 80]\n  K: [2, 4, 8]\nseeds: 2\n")
    sweep = load_sweep(path)
    rows = []
    for spec in sweep.specs:
        # One trial at N = 80 (K = 8, seed 1) trails the expert on its own conditions.
        bad = (spec.N, spec.K, spec.seed) == (80, 8, 1)
        m = {"S_1": 0.8, "S_2": 0.7, "S_3": 0.6, "S_mean": 0.7, "S_train": 0.5 if bad else 0.97}
        rows.append(record(spec, m | {"expert_train": 1.0, "under_trained": float(bad)}))
    md = write_report(sweep, rows, tmp_path / "out").markdown
    gate = md.split("## Credibility gate")[1].split("##")[0]
    assert (
        "| 80 | 8 | 0.700 ± 0.000 | 0.735 ± 0.461 | 1.000 ± 0.000 | under-trained: 1 of 2 |" in gate
    )
    assert gate.count("| ok |") == 5
    kstar = md.split("## K* per budget")[1]
    assert "credibility gate" in kstar
    lines = [
        line for line in kstar.splitlines() if line.startswith("| 40 ") or line.startswith("| 80 ")
    ]
    assert lines[0].endswith("| ok |") and lines[1].endswith("| built on 1 under-trained trials |")


def _one_line_error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err
    return err


def test_bad_flags_and_uris_are_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    smoke = str(Path(__file__).resolve().parents[1] / "sweeps" / "smoke.yaml")
    for flag in ("--cohort-size", "--cohorts-per-gpu"):
        with pytest.raises(SystemExit) as exit_:
            main(["sweep", smoke, flag, "0"])
        assert exit_.value.code == 2
        assert flag in capsys.readouterr().err
    assert "--tracking-uri" in _one_line_error(
        capsys, ["sweep", smoke, "--tracking-uri", "ftp://x"]
    )
    err = _one_line_error(capsys, ["sweep", smoke, "--tracking-uri", "http://127.0.0.1:9"])
    assert "no MLflow server" in err
    assert "does not exist" in _one_line_error(
        capsys, ["sweep", smoke, "--tracking-uri", "sqlite:///no/such/dir/m.db"]
    )
    assert list(tmp_path.iterdir()) == []


def test_a_plain_postgresql_url_gets_the_installed_driver(monkeypatch):
    assert with_installed_driver("postgresql://u@h:5432/db") == "postgresql+psycopg2://u@h:5432/db"
    for url in ("postgresql+psycopg2://u@h/db", "sqlite:///m.db", "http://127.0.0.1:5000"):
        assert with_installed_driver(url) == url
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "postgresql://postgres@127.0.0.1:5432/test")
    uri = resolve_uri(None)
    assert uri.startswith("postgresql+psycopg2://")
    check_uri(uri)  # the local PostgreSQL: connects, so no error


def test_expand_lists_trials_and_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "e.yaml"
    path.write_text("base: surrogate\naxes: {K: [2, 4]}\nseeds: 2\n")
    assert main(["expand", str(path)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 4 and all(len(line.split()[0]) == 12 for line in lines)
    assert [p.name for p in tmp_path.iterdir()] == ["e.yaml"]


def _report_of(tmp_path, text: str) -> str:
    path = tmp_path / "m.yaml"
    path.write_text(text)
    sweep = load_sweep(path)
    metrics = {"S_1": 0.5, "S_2": 0.5, "S_3": 0.5, "S_mean": 0.5}
    return write_report(sweep, [record(s, metrics) for s in sweep.specs], tmp_path / "out").markdown


def test_methods_sit_side_by_side_without_what_the_method_decides(tmp_path):
    zipped_k = "base: surrogate\naxes: {N: [40, 80]}\nzip: [{method: [diverse, aca], K: [0, 6]}]\n"
    md = _report_of(tmp_path, zipped_k)
    assert "| N | diverse | aca |" in md  # K follows the method, so it is no row key
    zipped_budget = "base: surrogate\nset: {N: 100, K: 6}\nzip: [{N_A: [60, 80, 100], method: [aca, aca, anchor]}]\n"
    md = _report_of(tmp_path, zipped_budget)
    assert "| N_A | aca | anchor |" in md and "| 60 | 0.500 | - |" in md


def test_progress_prints_plain_lines_where_stderr_is_no_terminal(monkeypatch):
    """A log file gets a line every LOG_EVERY_S seconds and the last one once, not a silent bar."""
    out = io.StringIO()
    console = Console(file=out, force_terminal=False, width=200)
    monkeypatch.setattr(progress, "LOG_EVERY_S", 0.0)
    with progress.SweepProgress("demo", 3, console=console) as bar:
        bar.set(1, 0, note="1 resumed")
        bar.advance(failed=False)
        bar.advance(failed=True)
        bar.set(2, 1)  # the next round's recount of the same trials
    lines = out.getvalue().strip().splitlines()
    assert lines[0] == "demo: 1 of 3 trials (0 failed), 0 s, 1 resumed"
    assert lines[-1].startswith("demo: 3 of 3 trials (1 failed)") and len(lines) == 3


def test_the_last_line_opens_the_store_the_sweep_used(capsys, tmp_path):
    from types import SimpleNamespace

    from orchestrator.cli import _print_summary

    report = SimpleNamespace(markdown="", folder=tmp_path)
    summary = SimpleNamespace(
        name="s", ran=1, failures=[], total=1, wall_s=1.0, report=report, experiment_id="7"
    )
    local = view_url("http://127.0.0.1:5000", "7")
    for uri, shown in (
        ("sqlite:///mlflow.db", f"make ui EXPERIMENT=s, then {local}"),
        ("sqlite:///other/m.db", "anchorsweep ui --tracking-uri 'sqlite:///other/m.db'"),
        (
            "postgresql+psycopg2://u:secret@h/db",
            "--tracking-uri 'postgresql+psycopg2://u:***@h/db' --experiment s",
        ),
        ("http://127.0.0.1:5001", f"Dashboard: {view_url('http://127.0.0.1:5001', '7')}"),
    ):
        _print_summary(summary, uri)
        last = capsys.readouterr().out.strip().splitlines()[-1]
        assert shown in last and "secret" not in last, last


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stop_signal_waits_for_the_next_checkpoint_and_a_second_stops_at_once(sig):
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with orderly_stop():
        os.kill(os.getpid(), sig)
        written = [i * i for i in range(100_000)]  # a store write, say: never cut
        assert len(written) == 100_000
        with pytest.raises(KeyboardInterrupt):
            checkpoint()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), sig)
            time.sleep(5)
    checkpoint()  # the stop ends with the block that asked for it
    assert {s: signal.getsignal(s) for s in before} == before


def test_a_pause_ends_within_a_wait_of_a_stop():
    with orderly_stop():
        start = time.monotonic()
        signal.setitimer(signal.ITIMER_REAL, 0.2)
        previous = signal.signal(signal.SIGALRM, lambda *_: os.kill(os.getpid(), signal.SIGTERM))
        try:
            with pytest.raises(KeyboardInterrupt):
                pause(30)
        finally:
            signal.signal(signal.SIGALRM, previous)
        assert time.monotonic() - start < 0.2 + 2 * WAIT_S


def test_a_stop_at_any_store_statement_of_a_claim_leaves_nothing_running(sqlite_template, tmp_path):
    """Ctrl-C lands after the n-th SQL statement of an invocation that claims a trial, for
    every n from its start to its end: each time the invocation ends KILLED or FINISHED with no
    trial run left RUNNING, and nothing but the interrupt is raised."""
    from mlflow import MlflowClient
    from sqlalchemy import event
    from sqlalchemy.engine import Engine

    specs = [_spec(K=2)]
    n, fired = 0, True
    while fired:
        n += 1
        uri = f"sqlite:///{tmp_path}/{n}.db"
        shutil.copy(sqlite_template, tmp_path / f"{n}.db")
        store = open_store(uri, "stops")
        seen = []

        def stop_at_n(conn, cursor, statement, *args, seen=seen, n=n):
            seen.append(statement)
            if len(seen) == n:
                os.kill(os.getpid(), signal.SIGINT)

        event.listen(Engine, "after_cursor_execute", stop_at_n)
        interrupted, claimed = False, None
        try:
            with orderly_stop(), invocation(store, "claims", {}) as inv:
                claim(inv, specs)
                claimed = len(seen)
                checkpoint()
        except KeyboardInterrupt:
            interrupted = True
        finally:
            event.remove(Engine, "after_cursor_execute", stop_at_n)
        fired = len(seen) >= n
        assert interrupted == (claimed is None or n <= claimed), n  # in the claim, or after
        left = [r for r in trial_runs(open_store(uri, "stops")) if r.status == "RUNNING"]
        assert left == [], f"a stop after statement {n} ({seen[n - 1][:60]}) left {left}"
        parent = MlflowClient(uri).get_run(inv.run_id).info.status
        assert parent == ("KILLED" if interrupted else "FINISHED"), n
    assert n > 10  # the claim's statements were all visited


# --- preflight: every place a run writes, checked before anything is --------------------------


def _read_only(monkeypatch, folder: Path) -> None:
    """Makes `folder` read-only as a read-only mount would: by its mode and, where the tests run
    as root (whom modes do not bind), as os.access reports such a mount."""
    folder.chmod(0o555)
    if os.geteuid() == 0:
        real = os.access

        def access(path, mode, **kw):
            inside = Path(path).absolute().is_relative_to(folder)
            return False if inside and mode & os.W_OK else real(path, mode, **kw)

        monkeypatch.setattr(os, "access", access)


def _full_disk(monkeypatch, _tmp: Path) -> None:
    """1 MiB free on every disk."""
    real = shutil.disk_usage
    monkeypatch.setattr(shutil, "disk_usage", lambda p: real(p)._replace(free=2**20))


PREFLIGHT = {
    # case: (flags, with {tmp} for the test's folder, what to set up, what the error says)
    "an empty tracking URI": (["--tracking-uri", ""], None, "--tracking-uri: is empty; give"),
    "a reports dir that is a file": (
        ["--reports-dir", "{tmp}/taken"], lambda mp, t: (t / "taken").write_text(""),
        "'{tmp}/taken' is a file; point it at a folder",
    ),
    "a reports dir under a file": (
        ["--reports-dir", "{tmp}/taken/reports"], lambda mp, t: (t / "taken").write_text(""),
        "'{tmp}/taken' is a file",
    ),
    "a read-only reports dir": (
        ["--reports-dir", "{tmp}/ro/reports"],
        lambda mp, t: (t / "ro").mkdir() or _read_only(mp, t / "ro"),
        "--reports-dir: the reports folder '{tmp}/ro/reports/pf' cannot be written: '{tmp}/ro' is read-only",
    ),
    "a store in a read-only folder": (
        ["--tracking-uri", "sqlite:///{tmp}/ro/m.db"],
        lambda mp, t: (t / "ro").mkdir() or _read_only(mp, t / "ro"),
        "--tracking-uri: the store's folder '{tmp}/ro' cannot be written",
    ),
    "a read-only store": (
        ["--tracking-uri", "sqlite:///{tmp}/m.db"],
        lambda mp, t: (t / "m.db").write_bytes(b"") or _read_only(mp, t / "m.db"),
        "the store '{tmp}/m.db' is read-only",
    ),
    "a folder for a store": (
        ["--tracking-uri", "sqlite:///{tmp}/m.db"], lambda mp, t: (t / "m.db").mkdir(),
        "'{tmp}/m.db' is a folder, not a SQLite file",
    ),
    "a full disk": (
        [], _full_disk, "1 MiB free at '{tmp}/work', and the artifacts of 3 trials need about 65 MiB",
    ),
}  # fmt: skip


@pytest.mark.parametrize("case", PREFLIGHT, ids=list(PREFLIGHT))
def test_the_preflight_refuses_what_a_run_cannot_write_in_one_line_writing_nothing(
    tmp_path, capsys, monkeypatch, case
):
    flags, setup, expected = PREFLIGHT[case]
    sweep = tmp_path / "pf.yaml"
    sweep.write_text("base: surrogate\naxes: {K: [2, 4, 8]}\n")
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)  # where the default store and reports would land
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    if setup is not None:
        setup(monkeypatch, tmp_path)
    before = sorted(tmp_path.rglob("*"))
    flags = [f.format(tmp=tmp_path) for f in flags]
    try:
        assert expected.format(tmp=tmp_path) in _one_line_error(
            capsys, ["sweep", str(sweep), *flags]
        )
        assert sorted(tmp_path.rglob("*")) == before
    finally:
        for p in tmp_path.rglob("*"):
            p.chmod(0o755)


def test_the_preflight_passes_a_run_it_can_write_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "reports").mkdir()
    for uri in (DEFAULT_URI, f"sqlite:///{tmp_path}/m.db", "http://127.0.0.1:5000"):
        preflight(uri, [tmp_path / "reports" / "a", tmp_path / "new" / "b"], 1000)
    assert [p.name for p in tmp_path.iterdir()] == ["reports"]


def test_the_preflight_wants_room_for_each_trained_policy_a_run_logs(tmp_path, monkeypatch):
    real = shutil.disk_usage
    monkeypatch.setattr(shutil, "disk_usage", lambda p: real(p)._replace(free=100 * 2**20))
    uri = f"sqlite:///{tmp_path}/m.db"
    preflight(uri, [], 100)  # 100 trials of a surrogate or knn: 89 MiB
    with pytest.raises(BadInput, match="the artifacts of 10 trials need about 106 MiB"):
        preflight(uri, [], 10, models=10)
    flow = TrialSpec(N=8, K=2, method="anchor")
    knn = TrialSpec(N=8, K=2, method="anchor", policy={"kind": "knn"})
    assert [logs_model(s) for s in (flow, knn, TrialSpec(kind="surrogate", task="surrogate", N=8, K=2))] == [
        True, False, False,
    ]  # fmt: skip


# --- faults of the store during a run --------------------------------------------------------


def _raised(outer: Exception, cause: BaseException) -> Exception:
    """`outer` raised from `cause`, as MLflow's store wraps a driver's error."""
    try:
        try:
            raise cause
        except BaseException as e:
            raise outer from e
    except Exception as e:
        return e


@pytest.mark.parametrize(
    ("error", "fault"),
    [
        (OSError(28, "No space left on device"), "the disk is full ([Errno 28] No space"),
        (_raised(RuntimeError("log failed"), OSError(30, "Read-only file system")), "read-only"),
        (_raised(ValueError("wrapped"), sqlite3.OperationalError("attempt to write a readonly database")), "the store turned read-only"),
        (sqlite3.OperationalError("unable to open database file"), "the database is gone"),
        (ValueError("a bug"), None),
        (OSError(2, "No such file or directory"), None),
    ],
)  # fmt: skip
def test_a_fault_of_the_store_is_told_apart_from_a_bug(error, fault):
    found = store_fault(error)
    assert found == fault if fault is None else fault in found


def test_a_fault_ends_the_run_in_one_line_exit_3_and_its_traceback_in_a_log(
    tmp_path, capsys, monkeypatch
):
    def run_sweep(sweep, opts):
        with store_faults(lambda: "174 trials FINISHED and kept"):
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(cli, "run_sweep", run_sweep)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    tempfile.tempdir = None  # read TMPDIR again
    sweep = tmp_path / "f.yaml"
    sweep.write_text("base: surrogate\n")
    argv = ["sweep", str(sweep), "--tracking-uri", f"sqlite:///{tmp_path}/m.db"]
    try:
        assert main(argv) == 3
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert line.startswith("error: the store failed: the disk is full ([Errno 28] No space")
        assert (
            "; 174 trials FINISHED and kept; rerun to resume once it is fixed (traceback in" in line
        )
        (log,) = tmp_path.glob("anchorsweep-fault-*.log")
        assert "OSError: [Errno 28]" in log.read_text() and str(log) in line
        assert main([*argv, "--debug"]) == 3
        err = capsys.readouterr().err
        assert "Traceback" in err and err.strip().splitlines()[-1].endswith("it is fixed")
    finally:
        tempfile.tempdir = None
