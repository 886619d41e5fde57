"""K* per budget, the trade-off fit, and the known-answer checks on the surrogate (issue 4 item 7).

Known-answer settings (documented here, used below): method `anchor`, layout `spread`, the
nearest-anchor estimator, L = 1, sigma = 0.1, N in {50, 100, 200, 400, 800}, K on a geometric grid,
seeds 0..23. K* is the smoothed estimate (analysis.kstar) of the worst-case error err_max (what
the bound speaks about) and of the mean error err_mean; the log-log slope of K* against N must lie
within +-0.1 of d / (d + 2). The max over K anchors adds a sqrt(2 log K) factor to the estimation
term, which alone would bend the slope down (to about 0.28 at d = 1 and 0.41 at d = 2 over this
range); the max over more, smaller cells raises the extrapolation constant with K and bends it back
up, so the measured err_max slopes land near (and slightly above) d / (d + 2).
"""

import json

import numpy as np
import pytest

from analysis.fit import fit_tradeoff, loglog_slope, slope_text, theory_slope
from analysis.kstar import k_star_for_budget, k_star_per_budget, smooth_peak
from analysis.theory import k_star
from core.workspace import check_conditions
from orchestrator.cli import main as cli_main
from orchestrator.engine.plan import load_records, main, make_plan
from workers.spec import TrialSpec
from workers.surrogate import run_surrogate_cohort

BUDGETS = (50, 100, 200, 400, 800)
SEEDS = range(24)
SLOPE_TOLERANCE = 0.1


def _synthetic(peak: float, seeds=range(10), noise=0.01, N=100, Ks=(1, 2, 4, 8, 16, 32, 64)):
    """Success = 0.9 - 0.1 (log K - log peak)^2 plus seeded noise: an inverted U at `peak`."""
    rng = np.random.default_rng(0)
    return [
        {
            "N": N,
            "K": K,
            "seed": s,
            "S_mean": 0.9 - 0.1 * np.log(K / peak) ** 2 + noise * rng.standard_normal(),
        }
        for K in Ks
        for s in seeds
    ]


def test_synthetic_inverted_u_is_recovered():
    ks = k_star_for_budget(_synthetic(peak=10.0), 100, n_boot=300)
    assert ks.k_best == 8
    assert ks.k_smooth == pytest.approx(10.0, rel=0.1)
    assert ks.ci[0] <= 8 <= ks.ci[1]
    assert ks.ci_smooth[0] <= 10.0 <= ks.ci_smooth[1]
    assert ks.interior and ks.p_interior == 1.0
    assert ks.drop_low[0] > 5 * ks.drop_low[1] and ks.drop_high[0] > 5 * ks.drop_high[1]
    assert ks.row()["K_best"] == 8


def test_monotone_curve_is_not_interior():
    recs = [
        {"N": 50, "K": K, "seed": s, "S_mean": 0.1 * np.log(K) + 0.01 * s}
        for K in (1, 2, 4, 8)
        for s in range(5)
    ]
    ks = k_star_for_budget(recs, 50, n_boot=200)
    assert ks.k_best == 8 and not ks.interior and ks.p_interior == 0.0


def test_errors_are_minimised_baseline_kept_apart_and_missing_trials_tolerated():
    recs = [
        {"N": 80, "K": K, "seed": s, "err": abs(K - 4) + 0.1 * s}
        for K in (1, 2, 4, 8, 16)
        for s in range(4)
    ]
    recs = [r for r in recs if not (r["K"] == 2 and r["seed"] == 3)]
    recs.append({"N": 80, "K": 0, "seed": 0, "err": 7.5})
    (ks,) = k_star_per_budget(recs, "err", higher_is_better=False, n_boot=100)
    assert ks.k_best == 4 and 0 not in ks.K_values
    assert ks.baseline == 7.5
    assert ks.mean[ks.K_values == 2][0] == pytest.approx(2.1)


def test_smooth_peak_falls_back_when_not_concave():
    K = np.array([1, 2, 4, 8])
    assert smooth_peak(K, np.array([0.0, 1.0, 2.0, 3.0])) == 8.0
    assert smooth_peak(K, np.array([0.0, 1.0, 1.0, 0.0])) == pytest.approx(np.sqrt(8), rel=1e-6)


def test_fit_recovers_known_constants_and_k_star():
    s0, a, b, d = 0.95, 0.4, 0.3, 2
    recs = [
        {"N": N, "K": K, "seed": 0, "S_mean": s0 - a * np.sqrt(K / N) - b * K ** (-1 / d)}
        for N in BUDGETS
        for K in (1, 2, 4, 8, 16, 32)
    ]
    fit = fit_tradeoff(recs, d)
    assert (fit.s0, fit.a, fit.b) == pytest.approx((s0, a, b), abs=1e-9)
    assert fit.r2 == pytest.approx(1.0)
    np.testing.assert_allclose(
        fit.k_star(np.array(BUDGETS)), k_star(np.array(BUDGETS), L=b, sigma=a, d=d)
    )
    err_fit = fit_tradeoff(
        [dict(r, err=1 - r["S_mean"]) for r in recs], d, "err", higher_is_better=False
    )
    assert (err_fit.a, err_fit.b) == pytest.approx((a, b), abs=1e-9)


def test_fit_uncertainty_covers_the_truth_under_noise():
    rng = np.random.default_rng(1)
    recs = [
        {
            "N": N,
            "K": K,
            "seed": s,
            "S_mean": 0.9 - 0.5 * np.sqrt(K / N) - 0.3 / K + 0.01 * rng.standard_normal(),
        }
        for N in BUDGETS
        for K in (1, 2, 3, 5, 8, 13, 20, 32)
        for s in range(3)
    ]
    fit = fit_tradeoff(recs, d=1)
    for est, se, true in zip((fit.s0, fit.a, fit.b), fit.stderr, (0.9, 0.5, 0.3), strict=True):
        assert abs(est - true) < 4 * se
    lo, hi = fit.k_star_interval(np.array([100.0]))
    assert lo[0] < k_star(100.0, L=0.3, sigma=0.5, d=1) < hi[0]


def _surrogate_records(budgets, K_grid, seeds, *, d, sigma, layouts=("spread",), **surrogate):
    """Records of method-`anchor` surrogate trials at every (N, K <= N, layout, seed), as a
    sweep's results.jsonl holds them (flat spec fields and metrics); `surrogate` sets the
    surrogate's own fields."""
    specs = [
        TrialSpec(
            kind="surrogate",
            task="surrogate",
            method="anchor",
            N=N,
            K=K,
            d=d,
            layout=lay,
            sigma=sigma,
            seed=s,
            surrogate=surrogate,
        )
        for N in budgets
        for K in K_grid
        if K <= N
        for lay in layouts
        for s in seeds
    ]
    return [{**r.spec.flat_params(), **r.metrics} for r in run_surrogate_cohort(specs)]


NEAREST = {"L": 1.0, "estimator": "nearest"}
"""The known-answer surrogate: L = 1 and the nearest-anchor estimator."""


def _geometric_grid(k_max: int, n: int) -> list[int]:
    return sorted({int(round(x)) for x in np.geomspace(1, k_max, n)})


def test_slope_text_says_when_there_is_no_standard_error():
    # Three budgets off a line: a finite standard error, shown beside the slope.
    slope, se = loglog_slope([16, 64, 256], [4, 8, 20])
    assert np.isfinite(se) and slope_text(slope, se) == f"{slope:.2f} ± {se:.2f}"
    assert slope_text(*loglog_slope([16, 64], [4, 8])) == "0.50 (two budgets, no standard error)"
    # A budget whose K* is not finite drops out of the fit, leaving two.
    two_left = loglog_slope([16, 64, 256], [4, 8, float("nan")])
    assert slope_text(*two_left) == "0.50 (two budgets, no standard error)"
    # One finite K* left (or one budget) gives no slope, and the report says so instead of stopping.
    assert slope_text(*loglog_slope([16, 64], [4, float("nan")])).startswith("n/a")
    assert slope_text(*loglog_slope([16], [4])).startswith("n/a")


@pytest.fixture(scope="module", params=[1, 2], ids=["d1", "d2"])
def known_answer(request):
    d = request.param
    grid = _geometric_grid(200, 18) if d == 1 else _geometric_grid(120, 16)
    n_eval = 256 if d == 1 else 512
    return d, _surrogate_records(BUDGETS, grid, SEEDS, d=d, sigma=0.1, n_eval=n_eval, **NEAREST)


@pytest.mark.parametrize("metric", ["err_max", "err_mean"])
def test_empirical_k_star_slope_matches_theory(known_answer, metric):
    d, recs = known_answer
    per_n = k_star_per_budget(recs, metric, higher_is_better=False, n_boot=200)
    K = [ks.k_smooth for ks in per_n]
    assert all(ks.interior for ks in per_n), [ks.row() for ks in per_n]
    slope, _ = loglog_slope(BUDGETS, K)
    assert abs(slope - theory_slope(d)) <= SLOPE_TOLERANCE, (slope, K)
    # The fitted trade-off's K*(N) agrees with the empirical one within a factor of 2.
    fit = fit_tradeoff(recs, d, metric, higher_is_better=False)
    ratio = fit.k_star(np.array(BUDGETS)) / np.array(K)
    assert np.all((ratio > 0.5) & (ratio < 2)), ratio


def test_k_star_interior_with_noise_and_tends_to_N_without():
    # d = 1, N = 24, every K in 1..24, seeds 0..15, mean error: interior for sigma in
    # {0.3, 0.1, 0.03}, growing as sigma shrinks, and at N once sigma = 0.
    N, Ks = 24, range(1, 25)
    k_by_sigma = {}
    for sigma in (0.3, 0.1, 0.03, 0.0):
        recs = _surrogate_records([N], Ks, range(16), d=1, sigma=sigma, n_eval=256, **NEAREST)
        ks = k_star_for_budget(recs, N, "err_mean", higher_is_better=False, n_boot=200)
        k_by_sigma[sigma] = ks.k_best
        if sigma > 0:
            assert 1 < ks.k_best < N and ks.interior, (sigma, ks.row())
    values = list(k_by_sigma.values())
    assert values == sorted(values), k_by_sigma
    assert k_by_sigma[0.0] == N, k_by_sigma


def test_small_noise_is_interior_once_the_budget_is_large_enough():
    # "Interior whenever sigma > 0" holds for N above a floor: the closed form reaches N below
    # sigma_min(N) ~ N^(-1/d). At sigma = 0.01 the surrogate's K* is N at N = 24 but interior at
    # N = 400 (seeds 0..11, geometric K grid).
    small = _surrogate_records(
        [24], range(1, 25), range(12), d=1, sigma=0.01, n_eval=256, **NEAREST
    )
    assert k_star_for_budget(small, 24, "err_mean", False, n_boot=100).k_best == 24
    large = _surrogate_records(
        [400], _geometric_grid(400, 16), range(12), d=1, sigma=0.01, n_eval=256, **NEAREST
    )
    ks = k_star_for_budget(large, 400, "err_mean", False, n_boot=200)
    assert 24 < ks.k_best < 400 and ks.interior, ks.row()


# The planner (orchestrator/engine/plan.py) turns these estimates into a plan for a real budget.


def test_plan_from_stated_defaults(tmp_path):
    plan = make_plan(120)
    assert (plan.N_A, plan.N_probe, plan.N_bd, plan.k) == (84, 24, 12, 8)
    # Defaults L = sigma = C = 1, c = 1/2, d = 2: K* = sqrt(N_A) / 2 = 4.58.
    assert plan.K_star == pytest.approx(np.sqrt(84) / 2)
    assert plan.K == 5 and plan.layout == "spread"
    assert plan.repeats.sum() == 84 and len(plan.repeats) == plan.K
    check_conditions(plan.anchors_m, d=2)
    text = main(120, reports_dir=tmp_path)  # no report there: the stated defaults
    assert "K = 5" in text and text.count("\n| ") == 2 + plan.K


def _sweep_records(layouts=("spread",)):
    return _surrogate_records(
        (50, 100, 200),
        (1, 2, 4, 6, 9, 13, 19, 27, 40),
        range(4),
        d=2,
        sigma=0.1,
        layouts=layouts,
        threshold=0.05,
        n_eval=256,
    )


def _write_report(folder, recs):
    """`recs` as the results.jsonl a finished sweep leaves in its report folder."""
    folder.mkdir(parents=True)
    (folder / "results.jsonl").write_text("\n".join(json.dumps(r) for r in recs))


def test_plan_from_a_finished_sweep(tmp_path, monkeypatch):
    recs = _sweep_records()
    _write_report(tmp_path / "reports" / "theory", recs)
    monkeypatch.chdir(tmp_path)
    plan = make_plan(150, load_records("sweeps/theory.yaml"))
    fit = fit_tradeoff(recs, 2, budget_key="N_A")
    assert plan.K_star == pytest.approx(float(fit.k_star(plan.N_A)))
    assert abs(plan.K - plan.K_star) < 1 and 1 < plan.K < plan.N_A
    assert f"sweep ({len(recs)} trials)" in plan.source
    # The empirical success-based K* at N = 100 brackets the plan's (N_A = 105) within a factor of 2.
    emp = k_star_for_budget(recs, 100, n_boot=50).k_smooth
    assert 0.5 < plan.K / emp < 2
    with pytest.raises(ValueError, match="--from"):
        load_records("sweeps/missing.yaml")


def test_plan_reads_a_sweep_by_name_under_reports_dir(tmp_path, monkeypatch, capsys):
    _write_report(tmp_path / "elsewhere" / "theory", _sweep_records())
    monkeypatch.chdir(tmp_path)  # no reports/ here: only --reports-dir can find the records
    assert cli_main(["plan", "--N", "150", "--from", "theory", "--reports-dir", "elsewhere"]) == 0
    assert "sweep (" in capsys.readouterr().out
    with pytest.raises(ValueError, match="--from"):
        load_records("theory")


def test_plan_finds_a_sweep_file_by_the_name_it_declares(tmp_path, monkeypatch, capsys):
    # `sweep` reports under the file's declared name; the stem ("my_grid") has no records.
    sweep = tmp_path / "my_grid.yaml"
    sweep.write_text("name: renamed\nbase: surrogate\naxes:\n  K: [1, 2]\n")
    recs = _sweep_records()
    _write_report(tmp_path / "reports" / "renamed", recs)
    monkeypatch.chdir(tmp_path)
    assert len(load_records(str(sweep))) == len(recs)
    assert cli_main(["plan", "--N", "150", "--from", str(sweep)]) == 0
    assert "sweep (" in capsys.readouterr().out


def test_plan_picks_the_better_layout():
    plan = make_plan(100, _sweep_records(layouts=("spread", "top_left")))
    assert plan.layout == "spread"


def test_plan_takes_the_best_measured_anchor_fraction():
    recs = [
        {
            "N": 100,
            "N_A": n_a,
            "K": K,
            "seed": s,
            "method": "aca",
            "d": 2,
            "S_mean": 0.9 - 0.02 * np.log(K / 6) ** 2 - (0.1 if n_a == 60 else 0) + 0.001 * s,
        }
        for n_a in (60, 80)
        for K in (2, 4, 8, 16)
        for s in range(3)
    ]
    plan = make_plan(200, recs)
    assert (plan.N_A, plan.N_probe, plan.N_bd) == (160, 27, 13)
    # The split names what it rests on: the winning fraction's mean against the other's.
    assert plan.split_source == (
        "best measured N_A / N = 0.8 (mean S 0.889 over 12 ACA trials, against 0.789 at 0.6)"
    )
    assert f"k = {plan.k}; from: best measured N_A / N = 0.8" in plan.to_markdown()


def test_plan_falls_back_without_enough_cells_and_rejects_mixed_d():
    one_cell = [{"N": 100, "N_A": 70, "K": 6, "seed": s, "d": 2, "S_mean": 0.5} for s in range(3)]
    plan = make_plan(120, one_cell)
    assert plan.K == make_plan(120).K and "too few (N, K) cells" in plan.source
    with pytest.raises(ValueError, match="mixes d"):
        make_plan(120, [dict(one_cell[0], d=2), dict(one_cell[1], d=3)])
