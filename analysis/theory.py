"""The coverage–density trade-off as pure functions (docs/architecture.md).

With K anchors, n_i = N / K noisy demonstrations each (noise sigma) and an L-Lipschitz target,
the worst-case field error of an order-beta interpolator obeys

    E(K) = C sigma sqrt(K / N) + L c K^(-beta / d)                                  (1)

(estimation: the anchor means' noise; extrapolation: the fill distance h ~ c K^(-1/d), raised
to beta for an interpolator exact on polynomials of degree < beta; beta = 1 is the nearest-anchor
surrogate). dE/dK = 0 gives

    K* = (2 beta L c sqrt(N) / (d C sigma))^(2d / (d + 2 beta))                     (2)

which for beta = 1 is (4 L^2 c^2 N / (d^2 C^2 sigma^2))^(d / (d + 2)) ~ (L^2 N / sigma^2)^(d/(d+2)),
and the optimised rate

    E(K*) = (1 + 2 beta / d) L c K*^(-beta / d) ~ N^(-beta / (d + 2 beta)).          (3)

C and c are the bound's constants: c is the fill-distance constant of the layout (1/2 for K
evenly spaced cell centres on [0, 1]), C the noise quantile (about sqrt(2 log K) for a max over K
anchors, which the closed form treats as a constant).
"""

from __future__ import annotations

import numpy as np


def error_bound(K, N, L, sigma, d, C=1.0, c=1.0, beta=1.0):
    """Eq. (1): E(K) = C sigma sqrt(K/N) + L c K^(-beta/d); broadcasts over K and N."""
    K = np.asarray(K, dtype=np.float64)
    return C * sigma * np.sqrt(K / N) + L * c * K ** (-beta / d)


def k_star(N, L, sigma, d, C=1.0, c=1.0, beta=1.0):
    """Eq. (2): the continuous minimiser of E(K); inf when sigma = 0 (no estimation cost)."""
    N = np.asarray(N, dtype=np.float64)
    with np.errstate(divide="ignore"):
        base = 2.0 * beta * L * c * np.sqrt(N) / (d * C * np.asarray(sigma, dtype=np.float64))
    return base ** (2.0 * d / (d + 2.0 * beta))


def best_integer_k(N, L, sigma, d, C=1.0, c=1.0, beta=1.0, K_max=None) -> int:
    """The integer K in [1, K_max] (K_max defaults to N) with the smallest E(K).

    E is unimodal in K (convex in log K), so the best integer is the floor or ceiling of K*
    after clipping to [1, K_max].
    """
    K_max = int(N if K_max is None else K_max)
    k = float(np.clip(k_star(N, L, sigma, d, C, c, beta), 1.0, K_max))
    candidates = np.unique(np.clip([np.floor(k), np.ceil(k)], 1, K_max)).astype(int)
    errors = error_bound(candidates, N, L, sigma, d, C, c, beta)
    return int(candidates[np.argmin(errors)])


def optimal_rate(N, L, sigma, d, C=1.0, c=1.0, beta=1.0):
    """Eq. (3): E(K*), the error bound at the continuous optimum; ~ N^(-beta / (d + 2 beta))."""
    return (1.0 + 2.0 * beta / d) * L * c * k_star(N, L, sigma, d, C, c, beta) ** (-beta / d)


def uniform_allocation(N: int, K: int) -> np.ndarray:
    """(K,) repeats: N // K each, the remainder one apiece to the first N % K anchors."""
    if K < 1 or N < K:
        raise ValueError(f"K: uniform allocation needs 1 <= K <= N, got K = {K}, N = {N}")
    return N // K + (np.arange(K) < N % K).astype(np.int64)


def noise_aware_allocation(sigma_i, N: int) -> np.ndarray:
    """(K,) integer repeats n_i ~ N sigma_i^2 / sum_j sigma_j^2 with sum n_i = N and n_i >= 1.

    The continuous optimum equalises every anchor's mean variance sigma_i^2 / n_i, which minimises
    the worst-anchor error max_i sigma_i / sqrt(n_i). Rounding: floor (but at least 1), then hand
    out missing units by largest remainder, or take surplus units (created by the n_i >= 1 floor)
    from the most over-served anchors with n_i > 1. Ties go to the lower index (deterministic).
    All-zero sigma_i carries no information, so it falls back to the uniform split.
    """
    sigma_i = np.asarray(sigma_i, dtype=np.float64)
    K = sigma_i.shape[0]
    if sigma_i.ndim != 1 or K < 1 or N < K:
        raise ValueError(f"sigma_i: need a (K,) array with 1 <= K <= N = {N}, got {sigma_i.shape}")
    if (sigma_i < 0).any() or not np.isfinite(sigma_i).all():
        raise ValueError("sigma_i: noise scales must be finite and >= 0")
    weight = sigma_i**2
    if weight.sum() == 0:
        return uniform_allocation(N, K)
    target = N * weight / weight.sum()
    n = np.maximum(1, np.floor(target)).astype(np.int64)
    while n.sum() < N:
        n[np.argmax(target - n)] += 1
    while n.sum() > N:
        surplus = np.where(n > 1, n - target, -np.inf)
        n[np.argmax(surplus)] -= 1
    return n


def worst_anchor_error(sigma_i, n_i):
    """max_i sigma_i / sqrt(n_i): the largest standard deviation of an anchor's mean."""
    return float(np.max(np.asarray(sigma_i) / np.sqrt(np.asarray(n_i, dtype=np.float64))))
