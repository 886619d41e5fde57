"""The trade-off's closed forms against hand-derived values and numeric minimisers (scipy)."""

import numpy as np
import pytest
from scipy.optimize import minimize, minimize_scalar

from analysis import theory
from analysis.fit import loglog_slope, theory_slope


def test_error_bound_hand_values():
    # sqrt(4/100) + 4^(-1/2) = 0.2 + 0.5; with C = 2, c = 3, L = 0.5, sigma = 0.1:
    # 2 * 0.1 * 0.2 + 0.5 * 3 * 0.5 = 0.04 + 0.75
    assert theory.error_bound(4, 100, L=1, sigma=1, d=2) == pytest.approx(0.7)
    assert theory.error_bound(4, 100, L=0.5, sigma=0.1, d=2, C=2, c=3) == pytest.approx(0.79)
    # beta = 2, d = 1: K^(-2) = 1/16
    assert theory.error_bound(4, 100, L=1, sigma=0, d=1, beta=2) == pytest.approx(1 / 16)


def test_k_star_hand_values():
    # d = 2, unit constants: K* = (4 N / 4)^(1/2) = sqrt(N).
    assert theory.k_star(100, L=1, sigma=1, d=2) == pytest.approx(10.0)
    # d = 1: K* = (4 N)^(1/3); N = 2 gives 2.
    assert theory.k_star(2, L=1, sigma=1, d=1) == pytest.approx(2.0)
    # Doubling L/sigma at d = 2 doubles K* (exponent 2d/(d+2) = 1).
    assert theory.k_star(100, L=2, sigma=1, d=2) == pytest.approx(20.0)
    assert np.isinf(theory.k_star(100, L=1, sigma=0, d=2))


@pytest.mark.parametrize("d", [1, 2, 3])
@pytest.mark.parametrize("beta", [1.0, 2.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_k_star_is_the_numeric_minimiser(d, beta, seed):
    rng = np.random.default_rng(seed)
    N, L, sigma, C, c = rng.uniform(20, 2000), *rng.uniform(0.2, 3, 4)
    res = minimize_scalar(
        lambda logk: theory.error_bound(np.exp(logk), N, L, sigma, d, C, c, beta),
        bounds=(-5, 15),
        method="bounded",
        options={"xatol": 1e-10},
    )
    assert theory.k_star(N, L, sigma, d, C, c, beta) == pytest.approx(np.exp(res.x), rel=1e-4)
    assert theory.optimal_rate(N, L, sigma, d, C, c, beta) == pytest.approx(res.fun, rel=1e-8)


@pytest.mark.parametrize(
    "N,L,sigma,d", [(50, 1, 1, 2), (300, 2, 0.3, 1), (80, 0.5, 2, 3), (40, 5, 0.01, 2)]
)
def test_best_integer_k_matches_brute_force(N, L, sigma, d):
    K = np.arange(1, N + 1)
    brute = int(K[np.argmin(theory.error_bound(K, N, L, sigma, d))])
    assert theory.best_integer_k(N, L, sigma, d) == brute


def test_best_integer_k_limits():
    # No noise: coverage is free, so every demonstration gets its own condition.
    assert theory.best_integer_k(60, L=1, sigma=0.0, d=2) == 60
    # Overwhelming noise: one anchor.
    assert theory.best_integer_k(60, L=1, sigma=1e6, d=2) == 1
    assert theory.best_integer_k(60, L=1, sigma=0.0, d=2, K_max=25) == 25


@pytest.mark.parametrize("d", [1, 2, 3])
def test_k_star_interior_exactly_above_the_noise_floor(d):
    # By hand from eq. (2): K* < N iff sigma > 2 L c / (d C) * N^(-1/d), and K* > 1 iff
    # sigma < 2 L c sqrt(N) / (d C). So for any sigma > 0, K* is interior once N is large enough,
    # and K* -> N (the best integer is N) as sigma -> 0 at fixed N.
    L, C, c, N = 1.5, 2.0, 0.5, 300
    floor = 2 * L * c / (d * C) * N ** (-1 / d)
    ceiling = 2 * L * c * np.sqrt(N) / (d * C)
    assert theory.k_star(N, L, floor, d, C, c) == pytest.approx(N)
    assert theory.k_star(N, L, ceiling, d, C, c) == pytest.approx(1.0)
    assert 1 < theory.k_star(N, L, 1.01 * floor, d, C, c) < N
    assert 1 < theory.k_star(N, L, 0.99 * ceiling, d, C, c) < N
    assert 1 < theory.best_integer_k(N, L, 2 * floor, d, C, c) < N
    assert theory.best_integer_k(N, L, 0.5 * floor, d, C, c) == N
    for sigma in (1.0, 0.1, 0.01):
        ratio = 2 * L * c / (d * C * sigma)
        big_N = int(10 * max(ratio**d, ratio**-2)) + 10
        assert 1 < theory.best_integer_k(big_N, L, sigma, d, C, c) < big_N


@pytest.mark.parametrize("d,beta", [(1, 1), (2, 1), (3, 1), (2, 2)])
def test_scaling_exponents(d, beta):
    N = np.array([50, 100, 200, 400, 800])
    slope, _ = loglog_slope(N, theory.k_star(N, 1.0, 0.3, d, beta=beta))
    assert slope == pytest.approx(d / (d + 2 * beta))
    assert theory_slope(d, beta) == pytest.approx(d / (d + 2 * beta))
    rate = theory.optimal_rate(N, 1.0, 0.3, d, beta=beta)
    assert np.log(rate[-1] / rate[0]) / np.log(16) == pytest.approx(-beta / (d + 2 * beta))


def test_uniform_allocation():
    np.testing.assert_array_equal(theory.uniform_allocation(10, 4), [3, 3, 2, 2])
    np.testing.assert_array_equal(theory.uniform_allocation(12, 4), [3, 3, 3, 3])
    with pytest.raises(ValueError, match="K"):
        theory.uniform_allocation(3, 4)


@pytest.mark.parametrize("seed", range(6))
def test_noise_aware_rounding_keeps_budget_and_floor(seed):
    rng = np.random.default_rng(seed)
    K = int(rng.integers(2, 12))
    N = int(rng.integers(K, 200))
    sigma_i = rng.uniform(0.01, 3, K)
    n = theory.noise_aware_allocation(sigma_i, N)
    assert n.sum() == N and n.min() >= 1 and n.dtype.kind == "i"
    target = N * sigma_i**2 / (sigma_i**2).sum()
    # Anchors not lifted by the n_i >= 1 floor stay within one unit of the continuous optimum.
    free = target >= 1
    assert np.all(np.abs(n[free] - target[free]) < 1 + (~free).sum())


def test_noise_aware_hand_values_and_fallbacks():
    np.testing.assert_array_equal(theory.noise_aware_allocation([1, 1, 2], 12), [2, 2, 8])
    np.testing.assert_array_equal(theory.noise_aware_allocation([1, 1, 1], 10), [4, 3, 3])
    np.testing.assert_array_equal(theory.noise_aware_allocation([0, 0], 5), [3, 2])
    # A tiny sigma would get 0 demonstrations: the floor lifts it to 1 and the budget still holds.
    np.testing.assert_array_equal(theory.noise_aware_allocation([1e-3, 1, 1], 10), [1, 5, 4])
    with pytest.raises(ValueError, match="sigma_i"):
        theory.noise_aware_allocation([1, -1], 10)
    with pytest.raises(ValueError, match="sigma_i"):
        theory.noise_aware_allocation([1, 1, 1], 2)


def test_noise_aware_is_the_numeric_minimax_optimum():
    # minimise max_i sigma_i^2 / n_i subject to sum n_i = N (continuous), by SLSQP on (n, t).
    sigma_i, N = np.array([0.5, 1.0, 2.0, 3.0]), 120.0
    K = len(sigma_i)
    res = minimize(
        lambda x: x[-1],
        np.r_[np.full(K, N / K), 10.0],
        constraints=[
            {"type": "eq", "fun": lambda x: x[:K].sum() - N},
            {"type": "ineq", "fun": lambda x: x[-1] - sigma_i**2 / x[:K]},
        ],
        bounds=[(1e-3, N)] * K + [(0, None)],
        method="SLSQP",
    )
    target = N * sigma_i**2 / (sigma_i**2).sum()
    np.testing.assert_allclose(res.x[:K], target, rtol=1e-3)
    np.testing.assert_allclose(theory.noise_aware_allocation(sigma_i, int(N)), target, atol=1)


def test_noise_aware_beats_uniform_on_worst_anchor_error():
    sigma_i, N = np.array([0.1, 0.2, 0.5, 1.0, 2.0]), 100
    uniform = theory.uniform_allocation(N, 5)
    aware = theory.noise_aware_allocation(sigma_i, N)
    # By hand: targets (0.19, 0.75, 4.72, 18.87, 75.47) round to (1, 1, 4, 19, 75); the worst
    # anchor std drops from 2 / sqrt(20) = 0.447 to 0.5 / sqrt(4) = 0.25.
    np.testing.assert_array_equal(aware, [1, 1, 4, 19, 75])
    assert theory.worst_anchor_error(sigma_i, uniform) == pytest.approx(2 / np.sqrt(20))
    assert theory.worst_anchor_error(sigma_i, aware) == pytest.approx(0.25)
    # Monte Carlo of the anchor means' worst absolute error (4000 repetitions, seed 0; its
    # standard error is about 0.003, the gap about 0.06).
    rng = np.random.default_rng(0)
    worst = [
        np.abs(rng.standard_normal((4000, 5)) * sigma_i / np.sqrt(n)).max(1).mean()
        for n in (uniform, aware)
    ]
    assert worst[1] < 0.9 * worst[0]
