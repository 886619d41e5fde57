"""bench/: the pure helpers that turn raw samples into the reported numbers."""

import json
from dataclasses import dataclass

import pytest
from torch.autograd import DeviceType

import bench.common
import bench.profile_cohort
from bench.bench_sweep import cohort_vs_naive, earlier_rows, merge_rows
from bench.common import device_info
from bench.profile_cohort import _samples, _union, by_phase, device_time
from core import graphs


@dataclass
class _Event:
    """The part of torch's _KinetoEvent that device_time reads."""

    kind: DeviceType
    label: str
    start: int
    end: int

    def device_type(self):
        return self.kind

    def name(self):
        return self.label

    def start_ns(self):
        return self.start

    def end_ns(self):
        return self.end

    def duration_ns(self):
        return self.end - self.start


def test_union_counts_overlapping_spans_once():
    assert _union([(5, 20), (0, 10), (30, 40), (32, 35)]) == 30
    assert _union([]) == 0


def test_nvidia_smi_samples_parse_and_skip_partial_lines():
    text = (
        "2026/12/14 05:10:11.100, 57, 1234\n"
        "2026/12/14 05:10:11.300, [N/A], 1300\n"
        "2026/12/14 05:10:11.500, 100, 2000\n"
        "2026/12/14 05:10"
    )
    rows = _samples(text)
    assert [(u, m) for _, u, m in rows] == [(57.0, 1234.0), (100.0, 2000.0)]
    assert rows[1][0] - rows[0][0] == pytest.approx(0.4)


def test_samples_go_to_the_phase_running_at_their_time():
    samples = [(0.5, 10.0, 100.0), (1.5, 90.0, 300.0), (2.5, 70.0, 200.0), (9.0, 0.0, 50.0)]
    spans = [("collect", 0.0, 1.0), ("stage1", 1.0, 2.0), ("stage1", 2.0, 3.0)]
    out = by_phase(spans, samples)
    assert out["collect"] == {"gpu_util_pct": 10.0, "memory_mib": 100.0, "samples": 1}
    assert out["stage1"] == {"gpu_util_pct": 80.0, "memory_mib": 300.0, "samples": 2}
    assert set(out) == {"collect", "stage1"}


def test_device_time_splits_kernels_copies_and_busy_time():
    gpu, cpu = DeviceType.CUDA, DeviceType.CPU
    events = [
        _Event(cpu, "aten::mm", 0, 9_000_000_000),
        _Event(gpu, "ampere_sgemm", 1_000_000_000, 3_000_000_000),
        _Event(gpu, "Memcpy HtoD (Pageable -> Device)", 2_000_000_000, 4_000_000_000),
        _Event(gpu, "Memcpy DtoH (Device -> Pageable)", 6_000_000_000, 7_000_000_000),
        _Event(gpu, "Memset (Device)", 7_000_000_000, 7_500_000_000),
    ]
    out = device_time(events)
    assert out["kernel_s"] == 2.0 and out["memset_s"] == 0.5 and out["copies"] == 2
    assert out["copy_HtoD_s"] == 2.0 and out["copy_DtoH_s"] == 1.0
    assert out["busy_s"] == 4.5 and out["span_s"] == 6.5
    assert device_time(events[:1]) is None


def _sweep_row(path, trials_per_hour):
    return {
        "path": path,
        "trials": 1,
        "wall_s": 3600 / trials_per_hour,
        "trials_per_hour": trials_per_hour,
    }


def test_sweep_rows_of_a_second_call_replace_only_their_own_paths():
    rows = [_sweep_row("naive", 10.0), _sweep_row("cohort", 400.0)]
    rows = merge_rows(rows, _sweep_row("engine", 300.0))
    rows = merge_rows(rows, _sweep_row("cohort", 500.0))
    assert [r["path"] for r in rows] == ["naive", "cohort", "engine"]
    assert cohort_vs_naive(rows) == pytest.approx(50.0)
    assert cohort_vs_naive(rows[1:]) is None


def test_earlier_sweep_rows_are_kept_only_for_the_same_commit_device_and_sweep(tmp_path):
    here = device_info("cpu")
    path = tmp_path / "sweep_cpu.json"
    rows = [_sweep_row("naive", 10.0)]
    path.write_text(json.dumps({**here, "sweep": "sweeps/a.yaml", "rows": rows}))
    assert earlier_rows(path, "cpu", "sweeps/a.yaml") == rows
    assert earlier_rows(path, "cpu", "sweeps/b.yaml") == []
    path.write_text(json.dumps({**here, "commit": "other", "sweep": "sweeps/a.yaml", "rows": rows}))
    assert earlier_rows(path, "cpu", "sweeps/a.yaml") == []
    path.write_text("{not json")
    assert earlier_rows(path, "cpu", "sweeps/a.yaml") == []
    assert earlier_rows(tmp_path / "missing.json", "cpu", "sweeps/a.yaml") == []


@dataclass
class _Result:
    timings: dict


def test_profile_pair_lands_in_its_two_named_files(tmp_path, monkeypatch):
    """The before/after pair of bench.profile_cohort: one file each, named by the switch."""
    timings = {"collect_s": 1.0, "stage1_s": 2.0, "stage2_s": 0.5}
    monkeypatch.setattr(bench.common, "RESULTS", tmp_path)
    monkeypatch.setattr(bench.profile_cohort, "pick_device", lambda: "cpu")
    monkeypatch.setattr(
        bench.profile_cohort, "run_cohort", lambda specs, device: [_Result(timings)]
    )
    monkeypatch.setattr(graphs, "CONTROL_GRAPH", True)  # main clears it; restored afterwards
    bench.profile_cohort.main(["--trials", "1"])
    bench.profile_cohort.main(["--trials", "1", "--no-control-graph"])
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "profile_cpu.json",
        "profile_no_control_graph_cpu.json",
    ]
    after = json.loads((tmp_path / "profile_cpu.json").read_text())
    before = json.loads((tmp_path / "profile_no_control_graph_cpu.json").read_text())
    assert (after["control_graph"], before["control_graph"]) == (True, False)
    assert before["phases_s"] == timings


def _smoke_runs(specs, tag="on", shift=0.0):
    metrics = {"S_1": 0.5, "S_2": 0.75, "S_3": 0.25, "S_train": 1.0}
    return {
        s.trial_id: ("FINISHED", {"cuda_graph": tag}, {k: v + shift for k, v in metrics.items()})
        for s in specs
    }


def test_the_gpu_smoke_runs_every_row_alone_and_in_two_trial_cohorts(tmp_path):
    from bench.gpu_smoke import PARTS, SWEEP, parts, row_name
    from orchestrator.engine.cohorts import plan_cohorts
    from orchestrator.engine.sweepfile import load_sweep
    from policies.kinds import POLICY_KINDS

    specs = load_sweep(SWEEP).specs
    rows = {row_name(s) for s in specs}
    # Every policy kind and mode the sweeps use, every method, the base, every task.
    assert len(rows) == 14 and len(specs) == 2 * len(rows)
    assert {s.policy.kind for s in specs} == set(POLICY_KINDS)
    assert {s.observation.mode for s in specs} == {"state", "rgb", "rgb+state"}
    assert {s.task for s in specs} == {"stack", "place", "push", "stack_wall"}
    assert {s.method for s in specs} >= {"anchor", "aca", "aca_random", "aca_fullft"}
    sizes: dict[str, set[int]] = {}
    files = parts(tmp_path)
    for part, (_, size) in PARTS.items():
        for cohort in plan_cohorts(load_sweep(files[part]).specs, "cuda", 1, size):
            for s in cohort:
                sizes.setdefault(row_name(s), set()).add(len(cohort))
    # The parts hold the smoke sweep's trials, each row alone and in a pair.
    both = {s.trial_id for p in files.values() for s in load_sweep(p).specs}
    assert both == {s.trial_id for s in specs}
    assert sizes == dict.fromkeys(rows, {1, 2})


def test_the_gpu_smoke_passes_a_row_only_when_graphs_ran_and_agree():
    from bench.gpu_smoke import PARTS, SWEEP, compare
    from orchestrator.engine.sweepfile import load_sweep

    specs = load_sweep(SWEEP).specs
    eager = [s for s in specs if s.seed in PARTS["lone"][0]]
    one_episode = 1 / specs[0].eval.episodes_per_region

    def on(**kw):
        return {part: _smoke_runs(specs, **kw) for part in PARTS}

    rows = compare(specs, on(), _smoke_runs(eager))
    assert all(r["ok"] for r in rows)
    # Each row: seed 0 alone and in its pair against its eager run, seed 1 in its pair.
    assert {(t["part"], t["seed"], "eager" in t) for t in rows[0]["trials"]} == {
        ("lone", 0, True), ("pairs", 0, True), ("pairs", 1, False),
    }  # fmt: skip
    # One episode apart in each region: within tolerance; two: not.
    assert all(r["ok"] for r in compare(specs, on(), _smoke_runs(eager, shift=one_episode)))
    far = compare(specs, on(), _smoke_runs(eager, shift=2 * one_episode))
    assert not any(r["ok"] for r in far)
    # A graph run that fell back to eager, or a trial missing from a run, fails its row.
    assert not any(r["ok"] for r in compare(specs, on(tag="fallback"), _smoke_runs(eager)))
    runs = on()
    del runs["pairs"][specs[0].trial_id]
    rows = compare(specs, runs, _smoke_runs(eager))
    assert [r["ok"] for r in rows].count(False) == 1
    missing = _smoke_runs(eager)
    del missing[specs[0].trial_id]
    rows = compare(specs, on(), missing)
    assert [r["ok"] for r in rows].count(False) == 1
    assert [t["why"] for t in rows[0]["trials"] if not t["ok"]] == [
        "not FINISHED in the eager run"
    ] * 2


def test_recipe_epochs_is_the_first_length_every_curve_holds_its_plateau_from():
    """bench_learn's rule for the CPU recipe: a curve that reaches its plateau at 50 and one
    that needs 100 give 100; a dip back below the plateau later moves the answer past it; a
    curve the gate flags at a length does not qualify there; a curve that never qualifies
    gives the longest length measured."""
    from bench.bench_learn import recipe_epochs

    def rows(data, points):
        return [
            {"task": "stack", "N": 24, "data": data, "noise_scale": 0.0, "epochs": e,
             "S_mean": s, "under_trained": flag}
            for e, (s, flag) in points.items()
        ]  # fmt: skip

    fast = rows("diverse", {25: (0.5, 1), 50: (1.0, 0), 100: (1.0, 0), 200: (1.0, 0)})
    slow = rows("K6", {25: (0.4, 1), 50: (0.7, 0), 100: (0.98, 0), 200: (0.96, 0)})
    assert recipe_epochs(fast) == 50
    assert recipe_epochs(fast + slow) == 100
    dip = rows("K2", {25: (0.9, 0), 50: (0.95, 0), 100: (0.7, 0), 200: (0.95, 0)})
    assert recipe_epochs(dip) == 200
    flagged = rows("K1", {50: (1.0, 1), 100: (1.0, 0), 200: (1.0, 0)})
    assert recipe_epochs(flagged) == 100
    never = rows("K4", {50: (0.5, 1), 100: (0.6, 1), 200: (0.6, 1)})
    assert recipe_epochs(never + fast) == 200
    assert recipe_epochs(slow, tolerance=0.3) == 50  # a looser tolerance, a shorter recipe
