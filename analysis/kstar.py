"""K* per budget from a table of trial results, with bootstrap evidence over seeds.

A record is a plain mapping with at least N, K, seed and the metric (S_1, S_2, S_3, S_mean, or an
error such as err_max). K = 0 records are the diverse baseline, the coverage extreme rather than
a point on the K axis, so they are reported beside K* (`baseline`) and never enter the argmax.

For each N:
- k_best: the argmax over K of the mean metric over seeds (argmin for errors);
- ci: a 95 % percentile interval of that argmax, resampling seeds with replacement (every K of a
  seed moves together, so the common random numbers of one seed are kept);
- k_smooth: the vertex of a quadratic in log K fitted to the means around the peak (K factor
  `window` each side, and at least two grid neighbours each side), which interpolates between grid
  points and damps seed noise; it falls back to k_best when the fit is not concave there;
- the inverted-U test: p_interior, the bootstrap share of resamples whose argmax is neither the
  smallest nor the largest K of the grid; `interior` when p_interior >= 0.95. drop_low / drop_high
  are the mean advantage of k_best over the two ends, each with a paired standard error over seeds.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from analysis.fit import loglog_slope
from core.stats import bootstrap_indices


@dataclass(frozen=True)
class KStar:
    """The K* evidence of one budget N; K_values (m,), mean and stderr (m,) over seeds."""

    N: int
    metric: str
    K_values: np.ndarray
    mean: np.ndarray
    stderr: np.ndarray
    n_seeds: int
    k_best: int
    ci: tuple[float, float]
    k_smooth: float
    ci_smooth: tuple[float, float]
    p_interior: float
    drop_low: tuple[float, float]
    drop_high: tuple[float, float]
    baseline: float

    @property
    def interior(self) -> bool:
        """Inverted-U test: the optimum is strictly inside the K grid in >= 95 % of resamples."""
        return self.p_interior >= 0.95

    def row(self) -> dict[str, float | int | str | bool]:
        """One flat table row (for reports and JSON)."""
        return {
            "N": self.N,
            "metric": self.metric,
            "K_best": self.k_best,
            "K_best_lo": self.ci[0],
            "K_best_hi": self.ci[1],
            "K_smooth": round(self.k_smooth, 2),
            "K_smooth_lo": round(self.ci_smooth[0], 2),
            "K_smooth_hi": round(self.ci_smooth[1], 2),
            "best": float(self.mean[self.K_values == self.k_best][0]),
            "p_interior": round(self.p_interior, 3),
            "interior": self.interior,
            "seeds": self.n_seeds,
        }


def seed_matrix(records: list[Mapping], N: int, metric: str, k_min: int = 1):
    """(K_values (m,), seeds (S,), values (m, S) with NaN where a (K, seed) trial is missing),
    over K >= k_min (k_min = 0 puts the diverse baseline in row 0 where it was run)."""
    rows = [r for r in records if int(r["N"]) == N and int(r["K"]) >= k_min and metric in r]
    K_values = np.array(sorted({int(r["K"]) for r in rows}))
    seeds = sorted({int(r["seed"]) for r in rows})
    values = np.full((len(K_values), len(seeds)), np.nan)
    k_index = {k: i for i, k in enumerate(K_values)}
    s_index = {s: j for j, s in enumerate(seeds)}
    for r in rows:
        values[k_index[int(r["K"])], s_index[int(r["seed"])]] = float(r[metric])
    return K_values, seeds, values


def _weighted_means(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(B, m) per-K means over seeds under (B, S) seed multiplicities (missing trials skipped)."""
    present = ~np.isnan(values)
    total = np.where(present, values, 0.0) @ weights.T
    count = present.astype(np.float64) @ weights.T
    with np.errstate(invalid="ignore", divide="ignore"):
        return (total / count).T


def smooth_peak(K_values: np.ndarray, score: np.ndarray, window: float = 2.0) -> float:
    """The vertex of a quadratic in log K fitted to `score` (higher is better) around its argmax."""
    logk = np.log(K_values)
    finite = np.isfinite(score)
    if finite.sum() < 3:
        return float(K_values[np.nanargmax(score)]) if finite.any() else float("nan")
    j = int(np.nanargmax(score))
    idx = np.arange(len(K_values))
    near = (np.abs(logk - logk[j]) <= np.log(window)) | (np.abs(idx - j) <= 2)
    near &= finite
    if near.sum() < 3:
        return float(K_values[j])
    c2, c1, _ = np.polyfit(logk[near], score[near], 2)
    if c2 >= 0:
        return float(K_values[j])
    vertex = -c1 / (2 * c2)
    # Outside the fitted window the parabola extrapolates; trust the grid there instead.
    if not logk[near].min() <= vertex <= logk[near].max():
        return float(K_values[j])
    return float(np.exp(vertex))


def _stderr(values: np.ndarray) -> np.ndarray:
    """(m,) standard error of each K's mean over its seeds (NaN with fewer than two)."""
    out = np.full(len(values), np.nan)
    for i, row in enumerate(values):
        row = row[~np.isnan(row)]
        if len(row) > 1:
            out[i] = row.std(ddof=1) / np.sqrt(len(row))
    return out


def bootstrap_means(values: np.ndarray, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """(n_boot, m) per-K means over seeds resampled with replacement."""
    n_seeds = values.shape[1]
    draws = bootstrap_indices(n_seeds, n_boot, rng)
    weights = np.stack([np.bincount(b, minlength=n_seeds) for b in draws]).astype(np.float64)
    return _weighted_means(values, weights)


def _paired_drop(values: np.ndarray, best: int, end: int) -> tuple[float, float]:
    """Mean over seeds of values[best] - values[end] and its standard error (seeds with both)."""
    diff = values[best] - values[end]
    diff = diff[~np.isnan(diff)]
    if len(diff) == 0:
        return float("nan"), float("nan")
    se = float(diff.std(ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else float("nan")
    return float(diff.mean()), se


def _baseline(records: list[Mapping], N: int, metric: str) -> float:
    vals = [
        float(r[metric]) for r in records if int(r["N"]) == N and int(r["K"]) == 0 and metric in r
    ]
    return float(np.mean(vals)) if vals else float("nan")


def k_star_for_budget(
    records: list[Mapping],
    N: int,
    metric: str = "S_mean",
    higher_is_better: bool = True,
    n_boot: int = 1000,
    window: float = 2.0,
    seed: int = 0,
) -> KStar:
    """K* of budget N (see the module docstring); needs at least one record with K > 0 at N."""
    K_values, seeds, values = seed_matrix(records, N, metric)
    if len(K_values) == 0:
        raise ValueError(f"records: no trials with K > 0 and metric {metric!r} at N = {N}")
    sign = 1.0 if higher_is_better else -1.0
    score = sign * np.nanmean(values, axis=1)
    j = int(np.nanargmax(score))
    boot = sign * bootstrap_means(values, n_boot, np.random.default_rng(seed))
    boot_best = np.argmax(np.where(np.isnan(boot), -np.inf, boot), axis=1)
    boot_smooth = np.array([smooth_peak(K_values, b, window) for b in boot])
    return KStar(
        N=N,
        metric=metric,
        K_values=K_values,
        mean=sign * score,
        stderr=_stderr(values),
        n_seeds=len(seeds),
        k_best=int(K_values[j]),
        ci=tuple(float(q) for q in np.percentile(K_values[boot_best], [2.5, 97.5])),
        k_smooth=smooth_peak(K_values, score, window),
        ci_smooth=tuple(float(q) for q in np.nanpercentile(boot_smooth, [2.5, 97.5])),
        p_interior=float(((boot_best > 0) & (boot_best < len(K_values) - 1)).mean()),
        drop_low=_paired_drop(sign * values, j, 0),
        drop_high=_paired_drop(sign * values, j, len(K_values) - 1),
        baseline=_baseline(records, N, metric),
    )


def k_star_per_budget(
    records: Iterable[Mapping], metric: str = "S_mean", higher_is_better: bool = True, **kw
) -> list[KStar]:
    """K* for every budget N present in the records (K > 0), in increasing N."""
    records = list(records)
    budgets = sorted({int(r["N"]) for r in records if int(r["K"]) > 0})
    return [k_star_for_budget(records, N, metric, higher_is_better, **kw) for N in budgets]


def slope_interval(
    records: Iterable[Mapping],
    metric: str = "S_mean",
    higher_is_better: bool = True,
    n_boot: int = 1000,
    window: float = 2.0,
    seed: int = 0,
) -> tuple[float, tuple[float, float]]:
    """The log-log slope of the smoothed K* over the budgets (analysis.fit.loglog_slope), and
    a 95 % percentile interval from resampling seeds: one draw of seeds serves every budget, so
    a seed's trials move together across budgets as within one."""
    records = list(records)
    budgets = sorted({int(r["N"]) for r in records if int(r["K"]) > 0 and metric in r})
    seeds = sorted({int(r["seed"]) for r in records})
    sign = 1.0 if higher_is_better else -1.0
    grids = []
    for N in budgets:
        K_values, own, values = seed_matrix(records, N, metric)
        full = np.full((len(K_values), len(seeds)), np.nan)
        full[:, [seeds.index(s) for s in own]] = values
        grids.append((K_values, sign * full))
    rng = np.random.default_rng(seed)
    draws = bootstrap_indices(len(seeds), n_boot, rng)
    weights = np.stack([np.bincount(b, minlength=len(seeds)) for b in draws]).astype(np.float64)
    means = [(K, _weighted_means(v, weights)) for K, v in grids]
    point = [smooth_peak(K, np.nanmean(v, axis=1), window) for K, v in grids]
    boot = np.array(
        [[smooth_peak(K, m[i], window) for K, m in means] for i in range(n_boot)]
    ).reshape(n_boot, len(budgets))
    slopes = np.array([loglog_slope(budgets, ks)[0] for ks in boot])
    lo, hi = np.nanpercentile(slopes, [2.5, 97.5]) if np.isfinite(slopes).any() else (np.nan,) * 2
    return loglog_slope(budgets, point)[0], (float(lo), float(hi))
