"""The surrogate trial: determinism, metrics, the target's Lipschitz constant, the bound."""

import numpy as np
import pytest

from core.layouts import fill_distance
from core.regions import REGION_KEYS
from workers.cohort import run_cohort
from workers.spec import TrialSpec
from workers.surrogate import make_target, run_surrogate_cohort

METHODS = ["diverse", "anchor", "aca", "aca_random", "aca_fullft"]


def _spec(method="aca", **kw) -> TrialSpec:
    kw.setdefault("K", 0 if method == "diverse" else 6)
    kw.setdefault("N", 60)
    kw.setdefault("surrogate", {"n_eval": 256})
    return TrialSpec(kind="surrogate", task="surrogate", method=method, **kw)


@pytest.mark.parametrize("estimator", ["nearest", "kernel"])
@pytest.mark.parametrize("method", METHODS)
def test_every_method_reports_metrics_and_artifacts(method, estimator):
    spec = _spec(method, d=2, sigma=0.3, surrogate={"n_eval": 256, "estimator": estimator})
    (result,) = run_surrogate_cohort([spec])
    m = result.metrics
    for key in (*REGION_KEYS, "S_mean"):
        assert 0 <= m[f"{key}_lo"] <= m[key] <= m[f"{key}_hi"] <= 1
    assert 0 <= m["err_mean"] <= m["err_max"]
    assert result.episodes_per_region == 256
    art = result.artifacts
    assert art["anchors"].shape == (spec.K, 2)
    assert art["probe_points"].shape == (spec.N_probe, 2)
    assert art["deviation"].shape == (spec.N_probe,)
    assert art["boundary"].shape == (spec.k, 2)
    assert art["expansion_points"].shape == (spec.N_bd, 2)


def test_deterministic_by_seed_and_through_run_cohort():
    specs = [_spec("aca", seed=s, sigma=0.5) for s in (0, 0, 1)]
    a, b, c = run_cohort(specs)
    assert a.metrics == b.metrics
    assert a.metrics != c.metrics
    np.testing.assert_array_equal(a.artifacts["deviation"], b.artifacts["deviation"])


def test_mining_takes_the_top_k_deviation_and_random_does_not_need_to():
    mined = run_surrogate_cohort([_spec("aca", sigma=0.2, seed=3)])[0].artifacts
    order = np.argsort(-mined["deviation"], kind="stable")[: len(mined["boundary"])]
    np.testing.assert_array_equal(mined["boundary"], mined["probe_points"][order])
    rand = run_surrogate_cohort([_spec("aca_random", sigma=0.2, seed=3)])[0].artifacts
    top = {tuple(p) for p in mined["boundary"]}
    assert {tuple(p) for p in rand["boundary"]} != top


@pytest.mark.parametrize("d", [1, 2, 3])
def test_target_is_L_lipschitz(d):
    f = make_target(seed=5, d=d, L=2.5)
    rng = np.random.default_rng(0)
    # The steepest slope is L: never exceeded, and nearly reached somewhere on a fine sample.
    slopes = f.grad_norm(rng.random((100_000, d)))
    assert 0.95 * 2.5 < slopes.max() <= 2.5 * (1 + 1e-6)
    p, q = rng.random((2000, d)), rng.random((2000, d))
    slope = np.abs(f(p) - f(q)) / np.linalg.norm(p - q, axis=1)
    assert slope.max() <= 2.5 * 1.01


@pytest.mark.parametrize("d", [1, 2])
def test_noise_free_nearest_error_is_within_L_times_fill_distance(d):
    # With sigma = 0 only the bound's extrapolation term is left: |f* - f*(nearest)| <= L h.
    L = 3.0
    spec = _spec(
        "anchor", N=40, K=40, d=d, layout="spread", sigma=0.0, surrogate={"n_eval": 1024, "L": L}
    )
    (result,) = run_surrogate_cohort([spec])
    h = fill_distance(result.artifacts["anchors"])
    assert result.metrics["err_max"] <= L * h * 1.05
    assert result.metrics["err_max"] > 0.2 * L * h


def test_more_noise_lowers_success():
    low, high = run_surrogate_cohort([_spec("anchor", sigma=s, seed=2) for s in (0.05, 1.0)])
    assert low.metrics["S_mean"] > high.metrics["S_mean"]
    assert low.metrics["err_max"] < high.metrics["err_max"]


def test_rejects_sim_specs():
    with pytest.raises(ValueError, match="kind"):
        run_surrogate_cohort([TrialSpec(method="anchor", N=10, K=2)])
