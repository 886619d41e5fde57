"""Studies: a study file expands to its sweeps' trials, each once; the verdict rule on
synthetic intervals; the paper's numbers load and render; the index sets the sim beside the
paper; bad study files are refused in one line; and, end to end with real Ray and MLflow on
SQLite, a trial shared by two sweeps runs once and an interrupted study resumes where it
stopped. Surrogate trials keep the end-to-end tests to seconds."""

from __future__ import annotations

import io
import os
import re
import secrets
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from analysis import paper
from analysis.agreement import (
    AGREES,
    DISAGREES,
    INCONCLUSIVE,
    Claim,
    Estimate,
    conjunction,
    difference,
    estimate,
    verdict,
)
from orchestrator.cli import main
from orchestrator.engine import progress
from orchestrator.engine.driver import TAG_ENDED
from orchestrator.engine.report import record, write_report
from orchestrator.engine.sweep import SweepOptions, SweepSummary, run_sweep
from orchestrator.study import run as run_module
from orchestrator.study.file import load_study
from orchestrator.study.report import paper_table, write_index
from orchestrator.study.run import TAG_EXPERIMENT, TAG_RUN, run_study
from workers.surrogate import run_surrogate_trial

ROOT = Path(__file__).resolve().parents[1]
STUDIES = sorted((ROOT / "studies").glob("*.yaml"))


# --- expansion -------------------------------------------------------------------------------


@pytest.mark.parametrize("path", STUDIES, ids=lambda p: p.stem)
def test_a_shipped_study_expands_to_its_sweeps_trials_each_once(path):
    study = load_study(path)
    trials = study.trials()
    listed = [s.trial_id for _, sweep in study.sweeps for s in sweep.specs]
    assert list(trials) == list(dict.fromkeys(listed))  # each once, in run order
    ids = {sweep.name: {s.trial_id for s in sweep.specs} for _, sweep in study.sweeps}
    for tid, t in trials.items():  # the first sweep listing a trial runs it
        assert t.sweeps == tuple(name for name, own in ids.items() if tid in own)
    assert len(trials) < len(listed)  # the shipped studies share trials between sweeps


def test_the_shipped_studies_counts_as_the_docs_give_them():
    counts = {p.stem: (len(load_study(p).trials()), Counter(
        t.trial.spec.kind for t in load_study(p).trials().values())) for p in STUDIES}  # fmt: skip
    assert counts["paper"] == (1404, Counter(sim=876, surrogate=528))
    assert counts["paper_cpu"] == (628, Counter(sim=100, surrogate=528))
    cpu = load_study(ROOT / "studies" / "paper_cpu.yaml")
    assert cpu.low_power and not load_study(ROOT / "studies" / "paper.yaml").low_power
    sim = [t.trial.spec for t in cpu.trials().values() if t.trial.spec.kind == "sim"]
    assert {s.task for s in sim} == {"stack"} and max(s.N for s in sim) <= 50
    assert {s.seed for s in sim} == {0, 1}
    assert {s.eval.episodes_per_region for s in sim} == {16}


def _surrogate_study(tmp_path: Path, slow: bool = False) -> Path:
    """Three surrogate sweeps that share trials: a main table (diverse vs aca at K = 4), an
    anchor count over K in {2, 4, 8} and a theory check over K in {4, 8, 16}: 32 trials listed,
    20 distinct. slow: the last two sweeps' trials take about a second each (and share none
    with the main table's, whose evaluation is another size: 24 distinct)."""
    tag = secrets.token_hex(3)
    n_eval = 100_000 if slow else 256
    files = {
        "main_table": (
            f"name: mt_{tag}\nbase: surrogate\nset: {{surrogate.n_eval: 256}}\n"
            "axes: {N: [40, 80]}\nzip: [{method: [diverse, aca], K: [0, 4]}]\nseeds: 2\n"
        ),
        "anchor_count": (
            f"name: ac_{tag}\nbase: surrogate\nset: {{method: aca, surrogate.n_eval: {n_eval}}}\n"
            "axes: {N: [40, 80], K: [2, 4, 8]}\nseeds: 2\n"
        ),
        "theory_check": (
            f"name: tc_{tag}\nbase: surrogate\nset: {{method: aca, surrogate.n_eval: {n_eval}}}\n"
            "axes: {N: [40, 80], K: [4, 8, 16]}\nseeds: 2\n"
        ),
    }
    for experiment, text in files.items():
        (tmp_path / f"{experiment}.yaml").write_text(text)
    sweeps = "".join(f"  {e}: {e}.yaml\n" for e in files)
    path = tmp_path / f"s_{tag}.yaml"
    path.write_text(f"description: three surrogate sweeps\nlow_power: true\nsweeps:\n{sweeps}")
    return path


def test_a_study_of_sweeps_sharing_trials_lists_each_once(tmp_path, capsys, monkeypatch):
    path = _surrogate_study(tmp_path)
    study = load_study(path)
    assert sum(len(s.trials) for _, s in study.sweeps) == 32 and len(study.trials()) == 20
    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["study", str(path), "--dry-run"]) == 0
    out, err = capsys.readouterr()
    lines = out.strip().splitlines()
    assert len(lines) == 20 and len({line.split()[0] for line in lines}) == 20
    assert sum("reused by" in line for line in lines) == 8  # K = 4 thrice, K = 8 twice, by N, seed
    assert "32 trials listed, 20 distinct to run (20 surrogate)" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # writes nothing


# --- the verdict rule ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "interval, claim, expected",
    [
        ((0.05, 0.30), Claim.positive("gap > 0"), AGREES),
        ((-0.30, -0.05), Claim.positive("gap > 0"), DISAGREES),
        ((-0.05, 0.30), Claim.positive("gap > 0"), INCONCLUSIVE),
        ((0.0, 0.30), Claim.positive("gap > 0"), INCONCLUSIVE),  # touches the edge
        ((-0.30, 0.0), Claim.positive("gap > 0"), DISAGREES),  # never above 0
        ((float("nan"), float("nan")), Claim.positive("gap > 0"), INCONCLUSIVE),
        ((0.45, 0.55), Claim.band("slope", 0.5, 0.1), AGREES),
        ((0.61, 0.90), Claim.band("slope", 0.5, 0.1), DISAGREES),
        ((0.05, 0.39), Claim.band("slope", 0.5, 0.1), DISAGREES),
        ((0.30, 0.70), Claim.band("slope", 0.5, 0.1), INCONCLUSIVE),
        ((2.0, 6.0), Claim("K* inside 1..12", 1, 12), AGREES),
        ((1.0, 1.0), Claim("K* inside 1..12", 1, 12), DISAGREES),  # at the grid's end
        ((6.0, 12.0), Claim("K* inside 1..12", 1, 12), INCONCLUSIVE),
    ],
)
def test_the_verdict_rule_on_synthetic_intervals(interval, claim, expected):
    value = float(np.mean(interval)) if np.isfinite(interval).all() else float("nan")
    assert verdict(Estimate(value, *interval), claim) == expected


def test_a_claim_of_parts_needs_every_part():
    assert conjunction([AGREES, AGREES]) == AGREES
    assert conjunction([AGREES, INCONCLUSIVE]) == INCONCLUSIVE
    assert conjunction([AGREES, INCONCLUSIVE, DISAGREES]) == DISAGREES
    assert conjunction([]) == INCONCLUSIVE


def _records(rates: dict[int, float], episodes: int = 100, method: str = "aca") -> list[dict]:
    return [
        {"seed": s, "method": method, "S_mean": p, "S_1": p, "episodes_per_region": episodes}
        for s, p in rates.items()
    ]


def test_an_interval_is_the_hull_of_the_seed_and_the_episode_intervals():
    # Seeds that disagree widely: the seed bootstrap is the wider interval.
    spread = estimate(_records({0: 0.2, 1: 0.8, 2: 0.5}), "S_mean")
    assert spread.value == pytest.approx(0.5) and spread.lo <= 0.25 and spread.hi >= 0.75
    # Seeds that agree on few episodes: the Wilson interval of 3 x 3 x 4 episodes is wider.
    few = estimate(_records({0: 0.5, 1: 0.5, 2: 0.5}, episodes=4), "S_mean")
    assert few.lo < 0.4 and few.hi > 0.6
    # One seed: only the episodes speak.
    one = estimate(_records({0: 0.5}), "S_mean")
    assert 0.4 < one.lo < 0.5 < one.hi < 0.6
    # A difference paired by seed: a constant +0.3 shift on every seed separates clearly.
    aca = _records({0: 0.5, 1: 0.6, 2: 0.7}, episodes=400)
    div = _records({0: 0.2, 1: 0.3, 2: 0.4}, episodes=400, method="diverse")
    gap = difference(aca, div, "S_mean")
    assert gap.value == pytest.approx(0.3) and 0.2 < gap.lo < 0.3 < gap.hi < 0.4
    assert verdict(gap, Claim.positive("aca - diverse > 0")) == AGREES
    assert np.isnan(difference(aca, [], "S_mean").value)


# --- the paper's numbers ---------------------------------------------------------------------


def test_the_papers_numbers_load_and_render():
    table1 = paper.numbers(source=paper.TABLE1)
    cells = [n for n in table1 if n.quantity != "S_mean"]
    assert len(cells) == 3 * 2 * 4 * 3 and {n.unit for n in cells} == {"of 20"}
    for N in (50, 100, 150):
        for m, mean in zip(("diverse", "aca"), paper_means[N], strict=True):
            row = [n.percent for n in cells if (n.N, n.method) == (N, m)]
            stated = paper.number(source=paper.TABLE1, N=N, method=m, quantity="S_mean")
            assert len(row) == 12 and stated.value == mean
            assert np.mean(row) == pytest.approx(mean, abs=0.0501)  # as printed, to 0.1
    table2 = paper.numbers(source=paper.TABLE2)
    assert len(table2) == 16
    for m in {n.method for n in table2}:
        row = {n.quantity: n.value for n in table2 if n.method == m}
        assert np.mean([row[q] for q in ("S_1", "S_2", "S_3")]) == pytest.approx(
            row["S_mean"], abs=0.05
        )
    assert paper.number(source=paper.TABLE2, method="aca", quantity="S_mean").value == 72.5
    assert paper.number(source=paper.TABLE2, method=None, quantity="S_mean").value == 57.1
    assert paper.number(source=paper.TEXT_LAYOUT, layout="top_left").value == 51.0
    budget = {(n.N_A, n.quantity): n.value for n in paper.numbers(source=paper.TEXT_BUDGET)}
    assert budget == {
        (50, "S_1"): 65.0, (80, "S_1"): 80.0, (80, "S_3"): 65.0, (80, "S_mean"): 72.5,
        (100, "S_1"): 82.5, (100, "S_3"): 55.0,
    }  # fmt: skip
    training = {n.quantity: n.value for n in paper.numbers(source=paper.TRAINING) if n.N is None}
    assert training["LoRA rank"] == 32 and training["Stage 1 steps"] == 20_000
    assert [n.value for n in paper.numbers(source=paper.TRAINING, quantity="k")] == [2, 3, 5]
    sources = {n.source for n in paper.NUMBERS}
    assert sources == {
        paper.TABLE1, paper.TABLE2, paper.TEXT_LAYOUT, paper.TEXT_BUDGET, paper.TEXT_COUNT,
        paper.PROTOCOL, paper.TRAINING,
    }  # fmt: skip
    rendered = paper_table().splitlines()
    assert len(rendered) == 2 + len(paper.NUMBERS)
    assert rendered[2].startswith("| Table 1 | S_1 | 5 | of 20 | 50 | diverse | 0 | block stacking")
    assert any(line.startswith("| text: layout | S_3 | 51 | % | 100 | aca") for line in rendered)


paper_means = {50: (13.8, 46.3), 100: (31.7, 72.5), 150: (52.9, 83.8)}


# --- the index -------------------------------------------------------------------------------


def _summary(sweep, records, folder: Path) -> SweepSummary:
    report = write_report(sweep, records, folder / sweep.name)
    return SweepSummary(sweep.name, len(sweep.trials), 0, (), report, "r", 0.0, "e", 0)


def test_the_index_sets_the_sim_beside_the_paper(tmp_path):
    study = load_study(_surrogate_study(tmp_path))
    summaries = []
    for _, sweep in study.sweeps:
        results = [run_surrogate_trial(s) for s in sweep.specs]
        records = [
            record(r.spec, {**r.metrics, "episodes_per_region": r.episodes_per_region})
            for r in results
        ]
        summaries.append(_summary(sweep, records, tmp_path / "reports"))
    index = write_index(study, summaries, tmp_path / "reports" / study.experiment)
    md = index.markdown
    for title in (
        "## Verdicts", "## How a verdict is reached", "## Sweeps and their MLflow runs",
        "## Table 1: diverse against ACA", "## The inverted U: K* per budget",
        "## Theory check on the surrogate", "## The paper's numbers",
    ):  # fmt: skip
        assert title in md
    assert "**Low power.**" in md and "(low power)" in index.overview
    assert "| 40 | 50 | " in md and "| 13.8 % |" in md  # the sim's smallest N beside the paper's
    assert {c.experiment for c in index.checks} == {"main_table", "anchor_count", "theory_check"}
    assert all(c.verdict in (AGREES, DISAGREES, INCONCLUSIVE) for c in index.checks)
    assert len(index.overview.splitlines()) == 2 + 3  # one line per experiment
    figures = {
        p.relative_to(index.path.parent / "figures").as_posix()
        for p in (index.path.parent / "figures").rglob("*.png")
    }
    assert "table1.png" in figures and any(
        f.startswith(f"{study.sweeps[2][1].name}/kstar_vs_N") for f in figures
    )
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert len(images) >= 3 and all((index.path.parent / im).is_file() for im in images)


# --- bad input -------------------------------------------------------------------------------


BAD = {
    "unknown experiment": ("sweeps:\n  main_tabel: a.yaml\n", "sweeps.main_tabel", "did you mean 'main_table'"),
    "unknown top-level key": ("sweep:\n  main_table: a.yaml\n", "'sweep'", "use name, description"),
    "no sweeps": ("sweeps: {}\n", "sweeps", "at least 1"),
    "missing sweep file": ("sweeps:\n  main_table: nope.yaml\n", "nope.yaml", "no such sweep file"),
    "the wrong sweep for the experiment": ("sweeps:\n  ablation: a.yaml\n", "sweeps.ablation", "aca_random"),
    "one sweep twice": ("sweeps:\n  anchor_count: a.yaml\n  theory_check: a.yaml\n", "sweeps.theory_check", "its own 'name:'"),
    "a word for a flag": ("low_power: maybe\nsweeps:\n  anchor_count: a.yaml\n", "low_power", "boolean"),
    "a mapping for a description": ("description: {a: 1}\nsweeps:\n  anchor_count: a.yaml\n", "'description'", "quote it as one string"),
    "an alias bomb": ("a: &a [x, x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a, *a]\nc: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b, *b]\nd: [*c, *c, *c, *c, *c, *c, *c, *c, *c, *c]\n", "aliases expand to", "alias less"),
}  # fmt: skip


@pytest.mark.parametrize("case", BAD, ids=list(BAD))
def test_a_bad_study_file_is_refused_in_one_line_and_writes_nothing(
    tmp_path, capsys, monkeypatch, case
):
    text, key, fix = BAD[case]
    (tmp_path / "a.yaml").write_text("base: surrogate\naxes: {N: [40, 80], K: [2, 4, 8]}\n")
    (tmp_path / "bad.yaml").write_text(text)
    monkeypatch.chdir(tmp_path)
    uri = f"sqlite:///{tmp_path}/never.db"
    assert main(["study", "bad.yaml", "--tracking-uri", uri]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0] and fix in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.yaml", "bad.yaml"]


# --- progress --------------------------------------------------------------------------------


def test_the_study_progress_counts_a_shared_trial_once(monkeypatch):
    out = io.StringIO()
    console = Console(file=out, force_terminal=False, width=200)
    monkeypatch.setattr(progress, "LOG_EVERY_S", 0.0)
    with progress.StudyProgress("demo", 5, 2, console=console) as study:
        study.begin(0, "first", done_elsewhere=0)
        with progress.SweepProgress("first", 3, study=study) as bar:
            bar.set(0, 0)
            for _ in range(3):
                bar.advance(failed=False)
        study.begin(1, "second", done_elsewhere=2)  # one of its 3 trials is the first's
        with progress.SweepProgress("second", 3, study=study) as bar:
            bar.set(1, 0)  # the shared trial, finished by the first sweep
            bar.advance(failed=False)
            bar.advance(failed=True)
    lines = out.getvalue().strip().splitlines()
    assert lines[0].startswith("study demo: 0 of 5 trials (0 failed)")
    assert lines[0].endswith("; sweep 1 of 2: first, 0 of 3 trials (0 failed)")
    assert "study demo: 3 of 5 trials (0 failed)" in lines[3]
    assert lines[-1].startswith("study demo: 5 of 5 trials (1 failed)")
    assert lines[-1].endswith("; sweep 2 of 2: second, 3 of 3 trials (1 failed)")


# --- end to end ------------------------------------------------------------------------------


def _client(uri: str):
    from mlflow import MlflowClient

    return MlflowClient(uri)


def _trial_runs(uri: str, study) -> list:
    client = _client(uri)
    ids = [client.get_experiment_by_name(s.name).experiment_id for _, s in study.sweeps]
    return client.search_runs(ids, "tags.`anchorsweep.role` = 'trial'", max_results=5000)


def _study_runs(uri: str, study) -> list:
    client = _client(uri)
    exp = client.get_experiment_by_name(study.experiment)
    return client.search_runs(
        [exp.experiment_id],
        "tags.`anchorsweep.role` = 'study'",
        order_by=["attributes.start_time ASC"],
    )


def assert_each_study_trial_exactly_once(uri: str, study) -> list:
    """Every distinct trial of the study has one active run in one of its experiments, FINISHED,
    and there are no others."""
    runs = _trial_runs(uri, study)
    ids = Counter(r.data.tags["trial_id"] for r in runs)
    assert set(ids) == set(study.trials())
    assert set(ids.values()) == {1}, f"run twice: {[t for t, n in ids.items() if n > 1]}"
    assert {r.info.status for r in runs} == {"FINISHED"}
    return runs


def test_a_trial_two_sweeps_share_runs_once_and_the_study_links_every_sweep(
    tmp_path, sqlite_uri, ray_cluster
):
    study = load_study(_surrogate_study(tmp_path))
    opts = SweepOptions(sqlite_uri, reports_dir=tmp_path / "reports")
    summary = run_study(study, opts)
    assert summary.failures == () and summary.ran == 20 == summary.total
    runs = assert_each_study_trial_exactly_once(sqlite_uri, study)
    assert [s.ran for s in summary.sweeps] == [8, 8, 4]
    assert [s.reused for s in summary.sweeps] == [0, 4, 8]
    for s, (_, sweep) in zip(summary.sweeps, study.sweeps, strict=True):
        assert len(s.report.records) == len(sweep.trials)  # reused trials are in its report
    client = _client(sqlite_uri)
    (parent,) = _study_runs(sqlite_uri, study)
    assert parent.info.status == "FINISHED" and parent.info.run_id == summary.parent_run_id
    for s in summary.sweeps:
        assert parent.data.tags[TAG_EXPERIMENT.format(s.name)] == s.experiment_id
        assert parent.data.tags[TAG_RUN.format(s.name)] == s.parent_run_id
    reused = client.download_artifacts(
        summary.sweeps[2].parent_run_id, "reused.jsonl", str(tmp_path)
    )
    linked = Path(reused).read_text().splitlines()
    assert len(linked) == 8 and all(any(r.info.run_id in line for r in runs) for line in linked)
    files = {a.path for a in client.list_artifacts(parent.info.run_id, "index")}
    assert "index/index.md" in files and "index/figures" in files

    again = run_study(study, opts)
    assert again.ran == 0 and [s.reused for s in again.sweeps] == [0, 4, 8]
    assert {r.info.run_id for r in assert_each_study_trial_exactly_once(sqlite_uri, study)} == {
        r.info.run_id for r in runs
    }


def test_a_study_interrupted_between_sweeps_resumes_where_it_stopped(
    tmp_path, sqlite_uri, ray_cluster, monkeypatch
):
    """Ctrl-C (or SIGTERM) right after the first sweep: the study's run ends KILLED, the next
    sweep never starts, and a rerun runs only what the first left."""
    study = load_study(_surrogate_study(tmp_path))
    opts = SweepOptions(sqlite_uri, reports_dir=tmp_path / "reports")
    started = []

    def interrupted_after_one(sweep, *args, **kwargs):
        if started:
            raise KeyboardInterrupt
        started.append(sweep.name)
        return run_sweep(sweep, *args, **kwargs)

    monkeypatch.setattr(run_module, "run_sweep", interrupted_after_one)
    with pytest.raises(KeyboardInterrupt):
        run_study(study, opts)
    monkeypatch.undo()
    assert [r.info.status for r in _study_runs(sqlite_uri, study)] == ["KILLED"]
    first = {r.info.run_id for r in assert_each_sweep_finished(sqlite_uri, study.sweeps[0][1])}
    later = _client(sqlite_uri).get_experiment_by_name(study.sweeps[1][1].name)
    assert _client(sqlite_uri).search_runs([later.experiment_id]) == []  # never started

    resumed = run_study(study, opts)
    assert [s.ran for s in resumed.sweeps] == [0, 8, 4]  # the first's trials are not run again
    runs = assert_each_study_trial_exactly_once(sqlite_uri, study)
    assert first <= {r.info.run_id for r in runs}
    assert [r.info.status for r in _study_runs(sqlite_uri, study)] == ["KILLED", "FINISHED"]


def assert_each_sweep_finished(uri: str, sweep) -> list:
    exp = _client(uri).get_experiment_by_name(sweep.name)
    runs = _client(uri).search_runs([exp.experiment_id], "tags.`anchorsweep.role` = 'trial'")
    assert sorted(r.data.tags["trial_id"] for r in runs) == sorted(s.trial_id for s in sweep.specs)
    assert {r.info.status for r in runs} == {"FINISHED"}
    return runs


@pytest.mark.slow
def test_a_killed_study_driver_resumes_where_it_stopped(tmp_path, sqlite_uri, ray_cluster):
    """SIGKILL of the driver once its first sweep has finished (nothing ends in order): a rerun
    ends the lost study run, redoes the lost claims and runs every trial once."""
    path = _surrogate_study(tmp_path, slow=True)
    study = load_study(path)
    first_sweep = study.sweeps[0][1]
    env = {**os.environ, "RAY_ADDRESS": ray_cluster.address}
    cmd = [sys.executable, "-m", "orchestrator", "study", str(path), "--tracking-uri", sqlite_uri]
    cmd += ["--cohort-size", "1", "--reports-dir", str(tmp_path / "reports")]
    with open(tmp_path / "driver.log", "w") as log:
        driver = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT)
        client = _client(sqlite_uri)
        deadline = time.time() + 180
        while time.time() < deadline and driver.poll() is None:  # until the first sweep is done
            exp = client.get_experiment_by_name(first_sweep.name)
            query = "tags.`anchorsweep.role` = 'sweep'"
            parents = client.search_runs([exp.experiment_id], query) if exp else []
            if any(r.info.status == "FINISHED" for r in parents):
                break
            time.sleep(0.2)
        driver.kill()
        driver.wait(timeout=60)
    assert [r.info.status for r in _study_runs(sqlite_uri, study)] == ["RUNNING"]  # left lost
    first = {r.info.run_id for r in assert_each_sweep_finished(sqlite_uri, first_sweep)}
    done_before = sum(r.info.status == "FINISHED" for r in _trial_runs(sqlite_uri, study))
    assert done_before < len(study.trials())

    resumed = run_study(study, SweepOptions(sqlite_uri, reports_dir=tmp_path / "reports"))
    assert resumed.sweeps[0].ran == 0  # the finished sweep runs nothing
    assert resumed.ran == len(study.trials()) - done_before  # and the rest runs once
    runs = assert_each_study_trial_exactly_once(sqlite_uri, study)
    assert first <= {r.info.run_id for r in runs}  # the first sweep's runs untouched
    lost, done = _study_runs(sqlite_uri, study)
    assert (lost.info.status, done.info.status) == ("FAILED", "FINISHED")
    assert lost.data.tags[TAG_ENDED] == "driver lost"
    assert resumed.index.path.is_file()
