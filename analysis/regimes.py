"""Regimes: the difficulty a trial ran under, and per (regime, N) whether anchors or diverse
sampling won.

A regime is named by the fields of REGIME_FIELDS (the expert's noise, the difficulty settings and
the pretrained base) that a record sets away from their defaults. The defaults are TrialSpec's,
which analysis may not import: the caller passes them
(orchestrator.engine.sweepfile.REGIME_DEFAULTS).

A cell is one (regime, other held keys, N, anchor method). Its diverse side is the mean over seeds
of the K = 0 trials of (regime, other keys, N), whatever their method; its anchor side is the
K >= 1 trials of the method, the best K the argmax of their mean over seeds (analysis.kstar, so
the metric is a success rate: higher is better). The gap best - diverse has a 95 % percentile
interval from resampling seeds with replacement, every K and the baseline of one seed moving
together (paired where a seed ran both), the best K chosen again in every resample so that the
interval carries the choice. The two sides separate when every interval that can speak agrees:
the gap's bootstrap interval excludes 0 (with two or more seeds on each side) and the Wilson
intervals of the pooled evaluation episodes are disjoint (where the records say how many episodes
there were, or a side is one trial with its own Wilson bounds). The verdict: "anchors win" when
gap >= MIN_GAP and the sides separate, "diverse wins" when gap <= -MIN_GAP likewise, else "tie".
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from analysis.kstar import bootstrap_means, k_star_for_budget, seed_matrix
from analysis.locality import LocalityFit, fit_locality, pilot_trials, predicted_k_star
from analysis.mechanisms import MECHANISM_FIELDS
from core.regions import REGION_KEYS
from core.stats import wilson_interval

REGIME_FIELDS = (
    "sigma",
    "difficulty.modes",
    "difficulty.mode_prob",
    "difficulty.mode_separation",
    "difficulty.operator_noise",
    "difficulty.operators",
    "difficulty.pause_prob",
    "difficulty.obs_noise",
    "difficulty.obs_jitter",
    "pretrain.demos",
    "pretrain.epochs",
    "pretrain.tcp_offset",
    "pretrain.action_gain",
    *MECHANISM_FIELDS,
)
"""Record keys that name a regime, in the order a label lists them."""
INERT_UNLESS = {
    "difficulty.mode_prob": "difficulty.modes",
    "difficulty.mode_separation": "difficulty.modes",
    "pretrain.epochs": "pretrain.demos",
    "pretrain.tcp_offset": "pretrain.demos",
    "pretrain.action_gain": "pretrain.demos",
}
"""Fields that change nothing while another is at its default (one strategy has no others to
pick or spread; without source demonstrations there is no base to pretrain), so they name no
regime then."""
PLAIN = "plain"
"""The label of a record with every regime field at its default."""
BASE_PREFIX = "pretrain."
MIN_GAP = 0.10
"""The smallest gap in success rate that a verdict calls a win."""
NO_BASELINE = "no diverse baseline"
EPISODES_PER_TRIAL = {**{k: 1 for k in REGION_KEYS}, "S_mean": len(REGION_KEYS)}
"""Evaluation episodes behind a metric, in episodes per region: S_mean pools the three regions."""


def _shown(value: object) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def regime_label(record: Mapping, defaults: Mapping[str, object]) -> str:
    """A short stable name of the regime fields `record` sets away from `defaults` (field ->
    default, in label order), e.g. 'obs_noise=0.02', 'modes=2,mode_separation=0.08',
    'base(demos=200,tcp_offset=0.04)', or PLAIN. A field the record lacks is at its default."""

    def away(key: str) -> bool:
        return key in record and record[key] != defaults[key]

    changed = [k for k in defaults if away(k) and (k not in INERT_UNLESS or away(INERT_UNLESS[k]))]
    parts = [f"{k.rpartition('.')[2]}={_shown(record[k])}" for k in changed]
    plain = [p for k, p in zip(changed, parts, strict=True) if not k.startswith(BASE_PREFIX)]
    base = [p for k, p in zip(changed, parts, strict=True) if k.startswith(BASE_PREFIX)]
    return ",".join(plain + ([f"base({','.join(base)})"] if base else [])) or PLAIN


def verdict(gap: float, separated: bool) -> str:
    """The module docstring's rule; NO_BASELINE when there is no gap to judge."""
    if not np.isfinite(gap):
        return NO_BASELINE
    if separated and gap >= MIN_GAP:
        return "anchors win"
    if separated and gap <= -MIN_GAP:
        return "diverse wins"
    return "tie"


Interval = tuple[float, float]


@dataclass(frozen=True)
class RegimeCell:
    """One (regime, held keys, N, method) of the regime map. Intervals are 95 %; a side's
    `*_interval` is its pooled Wilson interval, None where the records cannot give one."""

    regime: str
    held: tuple[tuple[str, object], ...]
    """The other keys held fixed in the cell (the caller's `by`), as (key, value) pairs."""
    N: int
    N_A: int
    method: str
    metric: str
    diverse: float
    diverse_interval: Interval | None
    diverse_seeds: int
    best_K: int
    best: float
    best_interval: Interval | None
    best_seeds: int
    gap: float
    gap_ci: Interval
    separated: bool
    k_star_ci: Interval
    """The bootstrap interval of the argmax K (analysis.kstar); best_K is its point estimate."""
    trials: int
    under_trained: int
    fit: LocalityFit | None
    """The regime's pilot fit (_pilot_fit), if any."""

    @property
    def verdict(self) -> str:
        return verdict(self.gap, self.separated)

    @property
    def k_star_fraction(self) -> tuple[float, Interval]:
        """K* / N and its interval."""
        return self.best_K / self.N, (self.k_star_ci[0] / self.N, self.k_star_ci[1] / self.N)

    @property
    def predicted_K(self) -> int | None:
        """The pilot fit's K* at this cell's anchor budget; None without a usable fit."""
        return predicted_k_star(self.N_A, self.fit) if self.fit is not None else None

    def row(self) -> dict[str, object]:
        """One flat row of regimes.csv (NaN where a side is missing, '' where no fit)."""
        nan2 = (float("nan"), float("nan"))
        d_lo, d_hi = self.diverse_interval or nan2
        b_lo, b_hi = self.best_interval or nan2
        frac, (f_lo, f_hi) = self.k_star_fraction
        return {
            "regime": self.regime, **dict(self.held), "N": self.N, "N_A": self.N_A,
            "method": self.method, "metric": self.metric,
            "diverse": self.diverse, "diverse_lo": d_lo, "diverse_hi": d_hi,
            "diverse_seeds": self.diverse_seeds,
            "K_best": self.best_K, "best": self.best, "best_lo": b_lo, "best_hi": b_hi,
            "best_seeds": self.best_seeds,
            "gap": self.gap, "gap_lo": self.gap_ci[0], "gap_hi": self.gap_ci[1],
            "separated": self.separated, "verdict": self.verdict,
            "K_star_over_N": frac, "K_star_over_N_lo": f_lo, "K_star_over_N_hi": f_hi,
            "predicted_K": "" if self.predicted_K is None else self.predicted_K,
            **(self.fit.row() if self.fit is not None else {}),
            "trials": self.trials, "under_trained": self.under_trained,
        }  # fmt: skip


def _episodes(r: Mapping) -> int | None:
    """Evaluation episodes per region of a trial: the measured count, else the spec's setting."""
    n = r.get("episodes_per_region", r.get("eval.episodes_per_region"))
    return None if n is None else int(n)


def pooled(rs: Sequence[Mapping], metric: str) -> tuple[float, Interval] | None:
    """(rate, Wilson interval) of the trials' episodes pooled; a lone trial's value and its own
    bounds where the episode counts are unknown; None otherwise."""
    per, counts = EPISODES_PER_TRIAL.get(metric), [_episodes(r) for r in rs]
    if per and rs and None not in counts:
        n = [per * c for c in counts]
        hits = sum(float(r[metric]) * k for r, k in zip(rs, n, strict=True))
        return hits / sum(n), wilson_interval(hits, sum(n))
    if len(rs) == 1 and f"{metric}_lo" in rs[0]:
        return float(rs[0][metric]), (float(rs[0][f"{metric}_lo"]), float(rs[0][f"{metric}_hi"]))
    return None


def pooled_wilson(rs: Sequence[Mapping], metric: str) -> Interval | None:
    """The Wilson interval of `pooled`."""
    found = pooled(rs, metric)
    return None if found is None else found[1]


def _gap_interval(values: np.ndarray, n_boot: int, seed: int) -> Interval:
    """Percentile interval of the best K's mean minus the baseline's, from (m, S) values whose
    row 0 is K = 0, resampling seeds (columns) together and choosing the best K in each."""
    boot = bootstrap_means(values, n_boot, np.random.default_rng(seed))
    best = np.where(np.isnan(boot[:, 1:]), -np.inf, boot[:, 1:]).max(axis=1)
    # A resample whose seeds ran no anchor trial, or no baseline, has no gap to give.
    gap = np.where(np.isfinite(best), best, np.nan) - boot[:, 0]
    lo, hi = np.nanpercentile(gap, [2.5, 97.5])
    return float(lo), float(hi)


def _separated(gap_ci: Interval, seeds: tuple[int, int], wilson: tuple) -> bool:
    """Whether every interval that can speak (module docstring) puts the two sides apart; seeds
    and wilson are (diverse, best anchor) pairs."""
    checks = []
    if min(seeds) >= 2:
        checks.append(gap_ci[0] > 0 or gap_ci[1] < 0)
    if None not in wilson:
        (d_lo, d_hi), (b_lo, b_hi) = wilson
        checks.append(d_hi < b_lo or b_hi < d_lo)
    return bool(checks) and all(checks)


def _cell(
    regime: str,
    held: tuple,
    diverse: list[Mapping],
    anchors: list[Mapping],
    metric: str,
    fit: LocalityFit | None,
    n_boot: int,
    seed: int,
) -> RegimeCell:
    rs = diverse + anchors
    N = int(anchors[0]["N"])
    ks = k_star_for_budget(rs, N, metric, n_boot=n_boot, seed=seed)
    _, _, values = seed_matrix(rs, N, metric, k_min=0)
    at_best = [r for r in anchors if int(r["K"]) == ks.k_best]
    div_seeds = len({r["seed"] for r in diverse})
    best_seeds = len({r["seed"] for r in at_best})
    nan2 = (float("nan"), float("nan"))
    gap_ci = _gap_interval(values, n_boot, seed) if div_seeds else nan2
    wilson = (pooled_wilson(diverse, metric), pooled_wilson(at_best, metric))
    best = float(ks.mean[ks.K_values == ks.k_best][0])
    return RegimeCell(
        regime=regime,
        held=held,
        N=N,
        N_A=int(np.median([int(r.get("N_A", N)) for r in anchors])),
        method=str(anchors[0].get("method", "")),
        metric=metric,
        diverse=ks.baseline,
        diverse_interval=wilson[0],
        diverse_seeds=div_seeds,
        best_K=ks.k_best,
        best=best,
        best_interval=wilson[1],
        best_seeds=best_seeds,
        gap=best - ks.baseline,
        gap_ci=gap_ci,
        separated=bool(div_seeds) and _separated(gap_ci, (div_seeds, best_seeds), wilson),
        k_star_ci=ks.ci,
        trials=len(rs),
        under_trained=sum(float(r.get("under_trained", 0.0)) > 0 for r in rs),
        fit=fit,
    )


def _pilot_fit(group: Sequence[Mapping]) -> LocalityFit | None:
    """The fit of a regime's pilot (analysis.locality.pilot_trials); None without one, or when
    it ran several layouts (no one distance constant)."""
    pilot = pilot_trials(group)
    if not pilot or len({r["layout"] for r in pilot}) > 1:
        return None
    return fit_locality(pilot)


def regime_cells(
    records: Sequence[Mapping],
    defaults: Mapping[str, object],
    metric: str = "S_mean",
    by: Sequence[str] = (),
    n_boot: int = 1000,
    seed: int = 0,
) -> list[RegimeCell]:
    """Every (regime, values of `by`, N, anchor method) with K >= 1 trials, in first-appearance
    order of regime and held keys, then N and method; `defaults` as for regime_label."""
    groups: dict[tuple, list[Mapping]] = {}
    for r in records:
        groups.setdefault((regime_label(r, defaults), tuple(r.get(k) for k in by)), []).append(r)
    cells = []
    for (regime, values), group in groups.items():
        held = tuple(zip(by, values, strict=True))
        fit = _pilot_fit(group)
        anchored = [r for r in group if int(r["K"]) > 0 and metric in r]
        for N in sorted({int(r["N"]) for r in anchored}):
            diverse = [r for r in group if int(r["N"]) == N and int(r["K"]) == 0 and metric in r]
            for method in dict.fromkeys(r.get("method") for r in anchored):
                anchors = [r for r in anchored if int(r["N"]) == N and r.get("method") == method]
                if anchors:
                    cells.append(_cell(regime, held, diverse, anchors, metric, fit, n_boot, seed))
    return cells
