"""The planner on stored sweep reports: the report folders `write_report` leaves (results.jsonl
beside summary.md, the CSVs and plots), read by default from the one written last. Three cases:
diverse sampling measured ahead, anchors measured ahead (the positive control), and no sweep."""

import json
import os
import re

import numpy as np
import pytest

from orchestrator.cli import main as cli_main
from orchestrator.engine.plan import main, make_plan
from orchestrator.engine.report import record, write_report
from orchestrator.engine.sweepfile import load_sweep

SWEEP = """name: {name}
base: surrogate
set:
  method: anchor
  layout: center_rect
axes:
  N: [24, 96]
  K: [0, 1, 2, 4, 8]
seeds: 4
"""
ANCHORS_AHEAD = {0: 0.4, 1: 0.5, 2: 0.7, 4: 0.85, 8: 0.75}
"""Mean success per K: K = 4 beats the diverse baseline by 0.45."""
DIVERSE_AHEAD = {0: 0.85, 1: 0.3, 2: 0.5, 4: 0.7, 8: 0.6}
"""Mean success per K: the diverse baseline beats the best anchor count (K = 4) by 0.15."""


def _stored(reports, tmp_path, name: str, means: dict[int, float], written_at: float):
    """A finished sweep's report folder under `reports`, its trials' success `means[K]` plus a
    little seeded noise, its results file dated `written_at` (what 'the last report' reads)."""
    path = tmp_path / f"{name}.yaml"
    path.write_text(SWEEP.format(name=name))
    sweep = load_sweep(path)
    records = []
    for spec in sweep.specs:
        rng = np.random.default_rng([spec.seed, spec.K, spec.N])
        s = float(np.clip(means[spec.K] + 0.01 * rng.standard_normal(), 0, 1))
        records.append(record(spec, {"S_1": s, "S_2": s, "S_3": s, "S_mean": s}))
    report = write_report(sweep, records, reports / name)
    os.utime(report.folder / "results.jsonl", (written_at, written_at))
    return report.folder / "results.jsonl"


def _gap(verdict: str) -> float:
    """The measured gap of a verdict line ('...; gap -0.165 [-0.17, -0.16]; ...')."""
    return float(re.search(r"; gap ([+-][0-9.]+) \[", verdict).group(1))


@pytest.fixture
def reports(tmp_path):
    return tmp_path / "reports"


def test_the_last_report_where_diverse_won_gives_a_diverse_plan(reports, tmp_path):
    _stored(reports, tmp_path, "anchors_ahead", ANCHORS_AHEAD, written_at=1_000)
    last = _stored(reports, tmp_path, "diverse_ahead", DIVERSE_AHEAD, written_at=2_000)
    lines = main(100, reports_dir=reports).splitlines()
    assert lines[0].startswith(
        "Measured verdict at N = 96 (the sweep's budget nearest N = 100): diverse wins; "
        "diverse (K = 0) 0.8"
    )
    assert "at K* = 4 [4, 4] (the best K >= 1; anchor); gap -0.1" in lines[0]
    assert _gap(lines[0]) == pytest.approx(-0.15, abs=0.03) and lines[0].endswith("gate ok.")
    assert "# Plan for N = 100: diverse collection" in lines
    why = next(line for line in lines if line.startswith("- why: "))
    assert "at N = 96 the sweep's diverse baseline (K = 0) scored 0.8" in why
    assert f"- evidence: {last} (the last sweep report under {reports}/" in "\n".join(lines)
    assert not any(line.startswith("| anchor |") for line in lines)  # no anchors to place


def test_the_positive_control_where_anchors_won_gets_the_measured_k(reports, tmp_path):
    stored = _stored(reports, tmp_path, "anchors_ahead", ANCHORS_AHEAD, written_at=2_000)
    _stored(reports, tmp_path, "diverse_ahead", DIVERSE_AHEAD, written_at=1_000)
    doc = json.loads(main(100, "anchors_ahead", reports_dir=reports, as_json=True))
    assert doc["verdict"].startswith("Measured verdict at N = 96")
    assert ": anchors win; " in doc["verdict"]
    assert _gap(doc["verdict"]) == pytest.approx(0.45, abs=0.03)
    assert doc["collection"] == "anchors" and doc["evidence"] == str(stored)
    # The sweep's fit puts K* near 30, far outside the K* measured at the nearest budget (4 of
    # the grid 1..8): the plan keeps the measurement and says why.
    assert doc["K"] == 4 and len(doc["anchors_m"]) == 4 and sum(doc["repeats"]) == doc["N_A"]
    assert "lies outside the K* measured there, 4 [4, 4] (grid neighbours 2 to 8)" in doc["source"]
    assert doc["split_source"].startswith("default 70/20/10 split")


def test_without_a_sweep_the_plan_warns_once_and_says_so_first(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli_main(["plan", "--N", "120"]) == 0
    out, err = capsys.readouterr()
    assert err.splitlines() == [
        "warning: plan: no sweep report under reports/, so the plan uses stated defaults "
        "{'L': 1.0, 'sigma': 1.0, 'C': 1.0, 'c': 0.5}; run a sweep or pass --from"
    ]
    first, *_ = out.splitlines()
    assert first == "Measured verdict: none (no sweep); the plan below rests on stated defaults."
    assert "- evidence: none: stated defaults" in out and "# Plan for N = 120: 5 anchors" in out


def test_a_named_sweep_is_read_without_a_warning(reports, tmp_path, capsys):
    _stored(reports, tmp_path, "diverse_ahead", DIVERSE_AHEAD, written_at=1_000)
    args = ["plan", "--N", "30", "--from", "diverse_ahead", "--reports-dir", str(reports)]
    assert cli_main(args) == 0
    out, err = capsys.readouterr()
    assert err == "" and out.startswith("Measured verdict at N = 24 (the sweep's budget nearest")


def test_a_sweep_of_several_regimes_needs_one_named():
    rows = [{"N": 50, "K": K, "seed": 0, "S_mean": 0.5, "sigma": sigma} for K in (0, 2)
            for sigma in (0.05, 0.3)]  # fmt: skip
    with pytest.raises(ValueError, match="^--regime: the sweep spans regimes .*; pass --regime"):
        make_plan(50, rows)
