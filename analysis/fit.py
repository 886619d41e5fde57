"""Fitting the trade-off's constants to a sweep, and the log-log slope of K* against N.

The model, for a success metric (higher is better), over the (N, K) cell means with K >= 1:

    S(N, K) = s0 - a sqrt(K / N) - b K^(-1/d)                                        (4)

and for an error metric E(N, K) = s0 + a sqrt(K / N) + b K^(-1/d). It is linear in (s0, a, b),
so ordinary least squares gives them and their covariance. a plays C sigma and b plays L c of
eq. (1) in the metric's own units, so the predicted optimum is eq. (2) with those coefficients:
K*(N) = (2 b sqrt(N) / (d a))^(2d / (d + 2)), defined when a > 0 and b > 0.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from analysis.theory import k_star


@dataclass(frozen=True)
class TradeoffFit:
    """Fitted (s0, a, b) of eq. (4); cov (3, 3) is their OLS covariance."""

    d: int
    metric: str
    higher_is_better: bool
    s0: float
    a: float
    b: float
    cov: np.ndarray
    r2: float
    n_cells: int

    @property
    def stderr(self) -> tuple[float, float, float]:
        """Standard errors of (s0, a, b)."""
        return tuple(float(s) for s in np.sqrt(np.clip(np.diag(self.cov), 0, None)))

    def predict(self, N, K) -> np.ndarray:
        """The fitted metric at (N, K); broadcasts."""
        cols = _design_cols(
            np.asarray(N, float), np.asarray(K, float), self.d, self.higher_is_better
        )
        return self.s0 + cols @ np.array([self.a, self.b])

    def k_star(self, N) -> np.ndarray:
        """Predicted continuous K*(N) (eq. 2 with C sigma = a, L c = b); NaN unless a, b > 0."""
        if self.a <= 0 or self.b <= 0:
            return np.full(np.shape(N), np.nan)
        return k_star(N, L=self.b, sigma=self.a, d=self.d)

    def k_star_interval(
        self, N, n_draws: int = 2000, seed: int = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """95 % interval of K*(N) from drawing (a, b) from their fitted Gaussian (draws with a or
        b <= 0 have no interior optimum and are left out)."""
        rng = np.random.default_rng(seed)
        draws = rng.multivariate_normal([self.a, self.b], self.cov[1:, 1:], size=n_draws)
        draws = draws[(draws > 0).all(1)]
        N = np.atleast_1d(np.asarray(N, float))
        ks = k_star(N[None, :], L=draws[:, 1:2], sigma=draws[:, 0:1], d=self.d)
        return np.percentile(ks, 2.5, axis=0), np.percentile(ks, 97.5, axis=0)

    def row(self) -> dict[str, float | int | str]:
        se = self.stderr
        return {
            "metric": self.metric,
            "d": self.d,
            "s0": self.s0,
            "s0_se": se[0],
            "a": self.a,
            "a_se": se[1],
            "b": self.b,
            "b_se": se[2],
            "r2": self.r2,
            "cells": self.n_cells,
        }


def _design_cols(N: np.ndarray, K: np.ndarray, d: int, higher_is_better: bool) -> np.ndarray:
    """(..., 2) columns multiplying (a, b): -sqrt(K/N), -K^(-1/d) (signs flipped for errors)."""
    sign = -1.0 if higher_is_better else 1.0
    return sign * np.stack(np.broadcast_arrays(np.sqrt(K / N), K ** (-1.0 / d)), axis=-1)


def cell_means(
    records: Iterable[Mapping], metric: str, budget_key: str = "N"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N (c,), K (c,), mean (c,)) over seeds for every (N, K >= 1) cell holding the metric; N is
    read from `budget_key` ("N_A" fits against the anchor budget rather than the total)."""
    cells: dict[tuple[int, int], list[float]] = {}
    for r in records:
        if int(r["K"]) > 0 and metric in r:
            cells.setdefault((int(r[budget_key]), int(r["K"])), []).append(float(r[metric]))
    keys = sorted(cells)
    N = np.array([k[0] for k in keys], float)
    K = np.array([k[1] for k in keys], float)
    return N, K, np.array([np.mean(cells[k]) for k in keys])


def fit_tradeoff(
    records: Iterable[Mapping],
    d: int,
    metric: str = "S_mean",
    higher_is_better: bool = True,
    budget_key: str = "N",
) -> TradeoffFit:
    """Least-squares fit of eq. (4) over the sweep's (N, K >= 1) cell means (N from budget_key)."""
    N, K, y = cell_means(records, metric, budget_key)
    if len(y) < 4:
        raise ValueError(f"records: need at least 4 (N, K) cells with K >= 1 to fit, got {len(y)}")
    X = np.column_stack([np.ones_like(y), _design_cols(N, K, d, higher_is_better)])
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ coef
    dof = max(1, len(y) - 3)
    cov = (resid @ resid / dof) * np.linalg.pinv(X.T @ X)
    total = ((y - y.mean()) ** 2).sum()
    r2 = float(1 - (resid @ resid) / total) if total > 0 else float("nan")
    return TradeoffFit(d, metric, higher_is_better, *map(float, coef), cov, r2, len(y))


def loglog_slope(N, K_star) -> tuple[float, float]:
    """(slope, standard error) of log K* against log N by least squares (finite K* only); with
    exactly two budgets the standard error is nan, with fewer both are (slope_text says which),
    so a report or plot short of usable budgets shows n/a instead of stopping."""
    N, K_star = np.asarray(N, float), np.asarray(K_star, float)
    keep = np.isfinite(K_star) & (K_star > 0)
    x, y = np.log(N[keep]), np.log(K_star[keep])
    if len(x) < 2:
        return float("nan"), float("nan")
    if len(x) == 2:
        return float((y[1] - y[0]) / (x[1] - x[0])), float("nan")
    coef, cov = np.polyfit(x, y, 1, cov=True)
    return float(coef[0]), float(np.sqrt(cov[0, 0]))


def slope_text(slope: float, se: float) -> str:
    """'0.41 ± 0.05' for a report or a plot label; a line through two budgets has no standard
    error, and a user reading '± nan' would take it for a failure."""
    if not np.isfinite(slope):
        return "n/a (fewer than two budgets with a finite K*)"
    if not np.isfinite(se):
        return f"{slope:.2f} (two budgets, no standard error)"
    return f"{slope:.2f} ± {se:.2f}"


def theory_slope(d: int, beta: float = 1.0) -> float:
    """d / (d + 2 beta): the log-log slope of K* against N that eq. (2) predicts."""
    return d / (d + 2.0 * beta)
