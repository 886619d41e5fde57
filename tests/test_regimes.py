"""The regime map (analysis.regimes), the pilot locality fit (analysis.locality), and where they
show: the report's Regime map section and the planner's K. Synthetic records only."""

import csv
import json

import numpy as np
import pytest
from matplotlib.image import imread
from scipy import stats

from analysis import theory
from analysis.kstar import k_star_for_budget, seed_matrix
from analysis.locality import fill_constant, fit_locality, pilot_trials, predicted_k_star
from analysis.mechanisms import MECHANISM_FIELDS, mechanisms_in
from analysis.plots import plot_regime_map
from analysis.regimes import PLAIN, REGIME_FIELDS, regime_cells, regime_label
from core.stats import wilson_interval
from orchestrator.cli import main as cli_main
from orchestrator.engine.plan import make_plan
from orchestrator.engine.report import record, write_report
from orchestrator.engine.sweepfile import REGIME_DEFAULTS, load_sweep
from workers.spec import TrialSpec


def _label(**fields) -> str:
    return regime_label({**REGIME_DEFAULTS, **fields}, REGIME_DEFAULTS)


def test_regime_label_names_what_is_away_from_the_defaults():
    assert regime_label(REGIME_DEFAULTS, REGIME_DEFAULTS) == PLAIN
    assert regime_label({"N": 100, "K": 6}, REGIME_DEFAULTS) == PLAIN  # a missing field: default
    spec = TrialSpec(N=100, K=6, difficulty={"obs_noise": 0.02})
    assert regime_label(spec.flat_params(), REGIME_DEFAULTS) == "obs_noise=0.02"
    two = {"difficulty.modes": 2, "difficulty.mode_separation": 0.08}
    assert _label(**two) == "modes=2,mode_separation=0.08"
    # One strategy has no others to spread; no source demonstrations, no base to offset.
    assert _label(**{"difficulty.mode_separation": 0.08}) == PLAIN
    assert _label(**{"pretrain.tcp_offset": 0.04}) == PLAIN
    assert _label(**{"pretrain.demos": 200}) == "base(demos=200)"
    base = {"pretrain.demos": 200, "pretrain.tcp_offset": 0.04, "difficulty.obs_jitter": 0.01}
    assert _label(**base, sigma=0.3) == "sigma=0.3,obs_jitter=0.01,base(demos=200,tcp_offset=0.04)"


def _records(diverse: float, anchors: dict, seeds=range(6), noise=0.02, N=100, rng=None, **fields):
    """Success per seed around the true means (diverse at K = 0, anchors[K] at K), 100 episodes a
    region, every trial of one seed sharing its seed offset (paired, as common random numbers)."""
    rng = rng or np.random.default_rng(0)
    out = []
    for s in seeds:
        shared = noise * rng.standard_normal()
        for K, mean in {0: diverse, **anchors}.items():
            value = float(np.clip(mean + shared + 0.3 * noise * rng.standard_normal(), 0, 1))
            out.append(
                {**REGIME_DEFAULTS, **fields, "N": N, "N_A": N, "K": K, "seed": s, "d": 2,
                 "method": "diverse" if K == 0 else "anchor", "layout": "center_rect",
                 "S_mean": value, "episodes_per_region": 100, "under_trained": 0.0}
            )  # fmt: skip
    return out


def test_regime_cells_give_anchors_diverse_and_ties():
    rng = np.random.default_rng(1)
    wins = _records(0.3, {1: 0.45, 2: 0.65, 4: 0.55}, rng=rng)
    loses = _records(0.7, {1: 0.35, 2: 0.45, 4: 0.5}, rng=rng, **{"difficulty.obs_noise": 0.02})
    level = _records(0.5, {1: 0.5, 2: 0.48, 4: 0.46}, rng=rng, **{"difficulty.obs_noise": 0.04})
    # A gap past MIN_GAP that the seeds cannot tell from none (their differences 0.7, -0.5,
    # 0.2), though 900 pooled episodes a side would: still a tie.
    noisy = _records(0.4, {2: 0.55}, seeds=range(3), rng=rng, **{"difficulty.pause_prob": 0.5})
    for r, value in zip(noisy, (0.1, 0.8, 0.7, 0.2, 0.4, 0.6), strict=True):
        r["S_mean"] = value
    noisy[0]["under_trained"] = 1.0
    cells = {c.regime: c for c in regime_cells(wins + loses + level + noisy, REGIME_DEFAULTS)}
    assert list(cells) == [PLAIN, "obs_noise=0.02", "obs_noise=0.04", "pause_prob=0.5"]
    truth = {PLAIN: 0.35, "obs_noise=0.02": -0.2, "obs_noise=0.04": 0.0}
    for regime, gap in truth.items():
        cell = cells[regime]
        assert cell.gap_ci[0] <= gap <= cell.gap_ci[1], regime
        assert cell.diverse_seeds == cell.best_seeds == 6 and cell.trials == 24
    assert cells[PLAIN].verdict == "anchors win" and cells[PLAIN].best_K == 2
    assert cells[PLAIN].k_star_fraction[0] == pytest.approx(0.02)
    assert cells[PLAIN].diverse_interval[1] < cells[PLAIN].best_interval[0]
    assert cells["obs_noise=0.02"].verdict == "diverse wins"
    assert cells["obs_noise=0.02"].best_K == 4
    assert cells["obs_noise=0.04"].verdict == "tie" and not cells["obs_noise=0.04"].separated
    noisy = cells["pause_prob=0.5"]
    assert noisy.gap == pytest.approx(0.4 / 3) and noisy.gap_ci[0] < 0 < noisy.gap_ci[1]
    assert noisy.diverse_interval[1] < noisy.best_interval[0]
    assert noisy.verdict == "tie" and noisy.under_trained == 1
    assert all(c.fit is None and c.predicted_K is None for c in cells.values())


def _scipy_gap(values: np.ndarray):
    """scipy.stats.bootstrap's percentile interval of the regime map's gap statistic (the best
    K >= 1's mean minus K = 0's, row 0) over the (m, S) seed matrix, seeds resampled together."""

    def gap(x, axis=-1):
        means = np.nanmean(x, axis=axis)
        return means[1:].max(axis=0) - means[0]

    return stats.bootstrap((values,), gap, axis=-1, vectorized=True, n_resamples=1000,
                           method="percentile", rng=np.random.default_rng(0))  # fmt: skip


def test_the_intervals_are_scipys_where_scipy_can_give_them_and_why_not_elsewhere():
    """Why the seed bootstrap stays hand-written (issue 48, goal 7): where every seed ran every
    K, it is scipy.stats.bootstrap's percentile interval to the last bit (the same draws), but
    scipy refuses a single seed and turns a resample that lacks a side into a NaN interval, while
    the regime map and K* need both (one-seed sweeps; seeds that ran anchors but no baseline).
    The Wilson interval (core.stats, which analysis may use but this change may not edit) is
    scipy's for whole counts, but regimes.pooled passes fractional hits (S_mean x episodes),
    which scipy.stats.binomtest refuses."""
    full = _records(0.3, {1: 0.45, 2: 0.65, 4: 0.55}, rng=np.random.default_rng(3))
    (cell,) = regime_cells(full, REGIME_DEFAULTS)
    _, _, values = seed_matrix(full, 100, "S_mean", k_min=0)
    ours = _scipy_gap(values).confidence_interval
    assert cell.gap_ci == pytest.approx((ours.low, ours.high), abs=1e-12)

    one_seed = [r for r in full if r["seed"] == 0]
    assert k_star_for_budget(one_seed, 100).k_best == 2
    with pytest.raises(ValueError, match="two or more observations"):
        _scipy_gap(seed_matrix(one_seed, 100, "S_mean", k_min=0)[2])

    partial = [r for r in full if r["K"] > 0 or r["seed"] >= 3]  # baseline on seeds 3..5 only
    (cell,) = regime_cells(partial, REGIME_DEFAULTS)
    with np.errstate(invalid="ignore"), pytest.warns(RuntimeWarning):
        theirs = _scipy_gap(seed_matrix(partial, 100, "S_mean", k_min=0)[2]).confidence_interval
    assert np.isnan(theirs.low) and np.isfinite(cell.gap_ci).all()

    for k, n in ((0, 3), (5, 10), (299, 300), (300, 300)):
        ci = stats.binomtest(k, n).proportion_ci(method="wilson")
        assert wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)
    with pytest.raises(TypeError, match="integer"):
        stats.binomtest(0.46 * 300, 300)


def test_a_cell_without_a_diverse_baseline_has_no_verdict():
    recs = [r for r in _records(0.3, {1: 0.4, 2: 0.6}) if r["K"] > 0]
    (cell,) = regime_cells(recs, REGIME_DEFAULTS)
    assert np.isnan(cell.gap) and cell.verdict == "no diverse baseline" and not cell.separated


TRUE = {"a": 0.3, "floor": 0.05, "L": 2.0}


def _pilot(d=1, layout="spread", slope=TRUE["L"], Ks=(2, 4, 8, 16), N_A=70, seeds=range(3)):
    """Locality metrics of ACA trials drawn from the bound's model: e0 = a sqrt(K / N_A) + floor
    and slope L, each with a little noise."""
    rng = np.random.default_rng(2)
    return [
        _line("locality", TRUE["a"] * np.sqrt(K / N_A) + TRUE["floor"], slope, rng,
              {**REGIME_DEFAULTS, "N": 100, "N_A": N_A, "K": K, "seed": s, "d": d,
               "layout": layout, "method": "aca", "S_mean": 0.5})
        for K in Ks
        for s in seeds
    ]  # fmt: skip


def _line(name: str, e0: float, slope: float, rng, record: dict) -> dict:
    """record with the locality metrics `name` of a line e0 + slope * dist, a little noise on
    each, at a mean distance of 0.2."""
    e0 += 0.002 * rng.standard_normal()
    slope += 0.02 * rng.standard_normal()
    return {
        **record, f"{name}_e0": e0, f"{name}_slope": slope, f"{name}_dist_mean": 0.2,
        f"{name}_e_mean": e0 + 0.2 * slope, f"{name}_dist_ss": 0.5,
    }  # fmt: skip


def test_the_pilot_fit_recovers_the_bound_and_its_k_star():
    fit = fit_locality(_pilot())
    assert fit.why == "" and fit.n_trials == 12
    assert fit.a == pytest.approx(TRUE["a"], rel=0.05)
    assert fit.floor == pytest.approx(TRUE["floor"], abs=0.005)
    assert fit.L == pytest.approx(TRUE["L"], rel=0.05) and fit.L_se < 0.02
    # Evenly spread points on [0, 1] leave gaps of 1 / (2K): the cell-centre constant 1/2.
    assert fit.c == pytest.approx(0.5, abs=0.03) and (fit.c, fit.c_se) == fill_constant("spread", 1)
    assert abs(fit.a - TRUE["a"]) < 3 * fit.a_se + 1e-3
    for N_A in (30, 70, 200):
        K = predicted_k_star(N_A, fit)
        assert K == theory.best_integer_k(N_A, L=fit.L, sigma=fit.a, d=1, c=fit.c, K_max=N_A)
        exact = theory.best_integer_k(N_A, L=TRUE["L"], sigma=TRUE["a"], d=1, c=0.5, K_max=N_A)
        assert abs(K - exact) <= 1
        assert abs(K - fit.k_star(N_A)) <= 1


def test_a_pilot_whose_error_does_not_grow_with_distance_predicts_no_k_star():
    fit = fit_locality(_pilot(slope=-0.1))
    assert "does not grow with distance" in fit.why and "would need L >" in fit.why
    assert predicted_k_star(70, fit) is None and np.isnan(fit.k_star(70))
    single = fit_locality(_pilot(Ks=(4,)))
    assert "single K / N_A" in single.why and predicted_k_star(70, single) is None
    no_slope = [{k: v for k, v in r.items() if k != "locality_slope"} for r in _pilot()]
    assert "no trial has a locality slope" in fit_locality(no_slope).why
    with pytest.raises(ValueError, match="layout"):
        fit_locality(_pilot() + _pilot(layout="sobol"))


def _field_pilot(N=24, Ks=(0, 1, 2, 4, 8, 24), seeds=range(3), K_star=None):
    """Field metrics of anchor trials drawn from the bound's model in failure units (d = 2,
    spread): e0 = a sqrt(K / N) + floor (a diverse trial, K = 0, at K / N = 1) and slope L."""
    rng = np.random.default_rng(4)
    return [
        _line("field", TRUE["a"] * np.sqrt((K or N) / N) + TRUE["floor"], TRUE["L"], rng,
              {**REGIME_DEFAULTS, "N": N, "N_A": N, "K": K, "seed": s, "d": 2,
               "layout": "spread", "method": "anchor", "S_mean": 0.5})
        for K in Ks
        for s in seeds
    ]  # fmt: skip


def test_a_pilot_prefers_the_fields_failures_and_runs_at_the_smallest_budget():
    field = _field_pilot()
    # ACA trials' teacher-forced metrics beside them are not fitted; nor their field metrics.
    aca = [dict(r, field_e0=0.9, field_slope=-5.0) for r in _pilot(d=2)]
    assert pilot_trials(field + aca) == field
    fit = fit_locality(field + aca)
    assert (fit.source, fit.n_trials, fit.budgets) == ("field", 18, (24,)) and fit.why == ""
    # K = 0 sits at K / N = 1: the intercept's line is the bound's, not shifted by diverse.
    assert fit.a == pytest.approx(TRUE["a"], rel=0.05) and fit.L == pytest.approx(
        TRUE["L"], rel=0.05
    )
    # The field's distance is a mean over S@1..S@3, below the worst case of the fill distance.
    (c_mean, _), (c_fill, _) = fill_constant("spread", 2, "field"), fill_constant("spread", 2)
    assert fit.c == c_mean and 0.2 * c_fill < c_mean < 0.8 * c_fill
    # A trial whose points sit at one distance (many anchors) has a slope of noise: it weighs
    # by its distances' spread, so it barely moves L.
    wild = dict(field[0], field_slope=50.0, field_dist_ss=1e-6)
    assert fit_locality(field + [wild]).L == pytest.approx(fit.L, rel=1e-4)
    assert pilot_trials(field + _field_pilot(N=48)) == field  # the smallest budget's
    assert pilot_trials(aca) == aca and fit_locality(aca).source == "locality"
    assert pilot_trials([{k: v for k, v in r.items() if k != "field_e0"} for r in field]) == []


def _png(path) -> None:
    image = imread(path)
    assert image.ndim == 3 and min(image.shape[:2]) > 100
    assert image[..., :3].std() > 0.05, "blank figure"


def test_the_report_draws_the_regime_map(tmp_path):
    path = tmp_path / "regimes.yaml"
    path.write_text(
        "base: surrogate\nset: {method: anchor}\n"
        "axes:\n  difficulty.obs_noise: [0.0, 0.02]\n  N: [40, 80]\n  K: [0, 2, 4, 8]\nseeds: 3\n"
    )
    sweep = load_sweep(path)
    rng = np.random.default_rng(3)
    rows = []
    for spec in sweep.specs:
        # Plain: anchors beat diverse at every budget; obs_noise = 0.02: diverse beats anchors.
        plain = spec.difficulty.obs_noise == 0
        mean = (0.3 if plain else 0.7) if spec.K == 0 else (0.7 if plain else 0.3)
        mean -= 0.05 * abs(np.log2(max(spec.K, 1) / 4))
        m = {k: float(mean + 0.01 * rng.standard_normal()) for k in ("S_1", "S_2", "S_3")}
        m |= {"S_mean": float(np.mean(list(m.values()))), "episodes_per_region": 64}
        if plain and spec.K > 0:
            m = _line("locality", TRUE["a"] * np.sqrt(spec.K / spec.N_A) + TRUE["floor"],
                      TRUE["L"], rng, m)  # fmt: skip
        rows.append(record(spec, m))
    report = write_report(sweep, rows, tmp_path / "out")
    md = report.markdown
    assert "## K* per budget" in md
    regime = md.split("## Regime map")[1]
    header = "| regime | N | method | diverse S | best K | best S | gap [95% CI] | K*/N [CI] |"
    assert header in regime
    lines = [line for line in regime.splitlines() if line.startswith(("| plain", "| obs_noise"))]
    assert len(lines) == 4
    assert all("anchors win" in line for line in lines[:2])
    assert all("diverse wins" in line and "| - |" in line for line in lines[2:])
    # The pilot is the smallest budget's: N = 80's K* is predicted from N = 40's trials.
    fit = fit_locality([r for r in rows if "locality_e0" in r and r["N"] == 40])
    assert f"| {predicted_k_star(40, fit)} | anchors win | ok |" in lines[0]
    assert f"| {predicted_k_star(80, fit)} | anchors win | ok |" in lines[1]
    assert "- plain: pilot locality fit of 9 trials at N = 40: a = " in regime
    out = tmp_path / "out"
    for name in ("regime_map_kstar.png", "regime_map_gap.png"):
        _png(out / name)
    with (out / "regimes.csv").open() as f:
        table = list(csv.DictReader(f))
    assert [(r["regime"], r["N"], r["verdict"]) for r in table] == [
        ("plain", "40", "anchors win"),
        ("plain", "80", "anchors win"),
        ("obs_noise=0.02", "40", "diverse wins"),
        ("obs_noise=0.02", "80", "diverse wins"),
    ]
    for got, want in zip(table, report.regime_rows, strict=True):
        assert {k: got[k] for k in want} == {k: str(v) for k, v in want.items()}
    assert table[0]["fit_L"] and not table[2]["fit_L"]  # a pilot in the plain regime only


def test_a_heatmap_cell_without_a_value_is_drawn_blank(tmp_path):
    value = np.array([[0.3, np.nan], [-0.2, 0.004]])
    interval = (value - 0.05, value + 0.05)
    rows, budgets = ["plain", "obs_noise=0.02"], [40, 80]
    _png(plot_regime_map(value, interval, rows, budgets, tmp_path / "gap.png", "gap", True))
    _png(plot_regime_map(np.abs(value), interval, rows, budgets, tmp_path / "k.png", "K*/N"))


def test_a_single_regime_without_a_baseline_has_no_regime_map(tmp_path):
    path = tmp_path / "k.yaml"
    path.write_text("base: surrogate\naxes:\n  N: [40, 80]\n  K: [2, 4, 8]\n")
    sweep = load_sweep(path)
    metrics = {"S_1": 0.5, "S_2": 0.5, "S_3": 0.5, "S_mean": 0.5}
    report = write_report(sweep, [record(s, metrics) for s in sweep.specs], tmp_path / "out")
    assert "## Regime map" not in report.markdown and report.regime_rows == ()
    assert not (tmp_path / "out" / "regimes.csv").exists()


def _plan_pilot(slope=TRUE["L"], **fields):
    return [dict(r, **fields) for r in _pilot(d=2, layout="center_rect", slope=slope)]


def test_the_plan_takes_k_from_the_pilot_fit():
    recs = _plan_pilot()
    plan = make_plan(100, recs)
    fit = fit_locality(recs, plan.layout)
    assert plan.layout == "spread" and fit.layout == "spread"  # c of the layout the plan deploys
    assert plan.K == predicted_k_star(plan.N_A, fit) and plan.K_star == fit.k_star(plan.N_A)
    assert "pilot locality fit of 12 trials at N = 100: a = " in plan.source
    assert ", c = " in plan.source
    # A degenerate fit predicts no K*, and no measurement showed anchors ahead: diverse, and why.
    degenerate = make_plan(100, _plan_pilot(slope=-0.5))
    assert (degenerate.collection, degenerate.K, degenerate.N_A) == ("diverse", 0, 100)
    assert degenerate.anchors_m.shape == (0, 2) and degenerate.K_star is None
    assert degenerate.source.startswith("pilot locality fit of 12 trials at N = 100 is degenerate")
    assert "the error does not grow with distance" in degenerate.source
    text = degenerate.to_markdown()
    assert "# Plan for N = 100: diverse collection" in text and f"why: {degenerate.source}" in text


def test_the_plan_needs_one_regime_of_locality_trials(tmp_path, capsys):
    recs = _plan_pilot() + _plan_pilot(**{"difficulty.obs_noise": 0.02})
    with pytest.raises(ValueError, match="pass --regime"):
        make_plan(100, recs)
    assert make_plan(100, recs, regime="obs_noise=0.02").K == make_plan(100, recs[12:]).K
    with pytest.raises(ValueError, match="no trials of regime 'sigma=9'"):
        make_plan(100, recs, regime="sigma=9")
    path = tmp_path / "pilot.json"
    path.write_text(json.dumps(recs))
    assert cli_main(["plan", "--N", "100", "--from", str(path), "--regime", PLAIN]) == 0
    assert "pilot locality fit" in capsys.readouterr().out


def test_the_plan_follows_the_measurement_at_the_nearest_budget():
    """A model can name an interior K* while the sweep itself found one demonstration per
    condition better: the measurement at the budget nearest N decides, and leads the plan."""

    def rec(N, K, s, method="anchor"):
        return {"N": N, "K": K, "N_A": N, "method": method, "d": 2, "layout": "center_rect",
                "S_mean": s, "seed": 0}  # fmt: skip

    ahead = [rec(25, 0, 0.99), rec(25, 6, 0.88), rec(25, 2, 0.3), rec(100, 0, 0.5),
             rec(100, 6, 0.9), rec(25, 6, 0.95, "aca")]  # fmt: skip
    plan = make_plan(30, ahead)
    # One seed a side: no interval separates them, so a tie, but diverse is ahead: diverse.
    assert plan.verdict == (
        "Measured verdict at N = 25 (the sweep's budget nearest N = 30): tie; diverse (K = 0) "
        "0.990 against 0.950 at K* = 6 [6, 6] (the best K >= 1; aca); gap -0.040 [-0.04, -0.04]; "
        "gate ok."
    )
    assert plan.to_markdown().splitlines()[0] == plan.verdict
    assert plan.collection == "diverse" and plan.K == 0
    assert "scored 0.990, at least the 0.950 of its best anchor count (aca, K = 6)" in plan.source
    at_100 = make_plan(90, ahead)  # at N = 100 the anchors were ahead
    assert at_100.collection == "anchors" and at_100.K >= 1
    assert at_100.verdict.startswith("Measured verdict at N = 100 (the sweep's budget nearest")
    no_baseline = make_plan(30, [r for r in ahead if r["K"] > 0])
    assert no_baseline.collection == "anchors"
    assert "no diverse baseline (K = 0) ran there; K* = 6 [6, 6]" in no_baseline.verdict


def test_the_mechanisms_a_sweep_sets_are_named_and_a_task_only_by_its_value():
    plain = {**REGIME_DEFAULTS, "task": "stack"}
    records = [plain, {**plain, "difficulty.grasp_offset": 0.012}, {**plain, "task": "surrogate"}]
    assert mechanisms_in(records, REGIME_DEFAULTS) == ["difficulty.grasp_offset"]
    wall = [*records, {**plain, "task": "stack_wall"}]
    assert mechanisms_in(wall, REGIME_DEFAULTS) == ["task=stack_wall", "difficulty.grasp_offset"]
    # A task names no regime: the obstacle's rows are told apart by the task column instead.
    assert regime_label({**plain, "task": "stack_wall"}, REGIME_DEFAULTS) == PLAIN
    assert "task" not in REGIME_FIELDS and set(MECHANISM_FIELDS) <= set(REGIME_FIELDS)
