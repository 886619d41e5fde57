"""The sim beside the paper: estimates with 95 % intervals from trial records, the paper's
claims as regions of a quantity, and the verdict rule.

An estimate's interval is the hull of every interval that can speak, as in analysis.regimes: a
percentile interval from resampling seeds (with two or more seeds; a seed's trials move together,
and are paired across the two sides of a difference) and the Wilson interval of the pooled
evaluation episodes (Newcombe's interval for a difference) where the records give the episode
count. The seed interval carries the training seed's variation, the episode interval the
evaluation draw's; taking the hull lets neither be ignored.

The rule is RULE, in the words the study's index prints: a claim is a region of a quantity's
values (a sign or a band around a predicted value), and a Check is one claim of the paper against
the sim's estimate, with its verdict.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from analysis.kstar import bootstrap_means
from analysis.regimes import pooled
from core.stats import newcombe_interval

AGREES, DISAGREES, INCONCLUSIVE = "agrees", "disagrees", "inconclusive"
VERDICTS = (AGREES, DISAGREES, INCONCLUSIVE)
Interval = tuple[float, float]
NO_INTERVAL = (float("nan"), float("nan"))
RULE = (
    "Each claim is a region of a quantity's values: a sign (the direction of the paper's "
    "difference between two of its numbers, or of a statement in its text) or a band around a "
    "predicted value. The sim **agrees** when its whole 95 % interval lies inside the region, "
    "**disagrees** when its whole interval lies outside it, and is **inconclusive** when the "
    "interval straddles an edge of the region (or there is none). A sim interval is the hull of "
    "a percentile interval from resampling seeds (with two or more seeds; a seed's trials move "
    "together and pair across the two sides of a difference) and the Wilson interval of the "
    "pooled evaluation episodes (Newcombe's, for a difference). An experiment's headline claim "
    "holds at every budget, layout or dimension it names: its verdict agrees when every one of "
    "its checks agrees, disagrees when any disagrees, and is inconclusive otherwise. The paper "
    "measured a real robot with a pretrained VLA policy: its absolute numbers stand beside the "
    "sim's for reading, while the verdicts judge directions, orderings and predicted values."
)
"""The verdict rule (verdict, conjunction), as the study's index states it."""


@dataclass(frozen=True)
class Estimate:
    """A quantity the sim measured, with its 95 % interval (NaN where none can be given)."""

    value: float
    lo: float
    hi: float

    @property
    def interval(self) -> Interval:
        return self.lo, self.hi


@dataclass(frozen=True)
class Claim:
    """What the paper says of a quantity: its values lie in the open region (lo, hi)."""

    text: str
    lo: float = -np.inf
    hi: float = np.inf

    @classmethod
    def positive(cls, text: str) -> Claim:
        return cls(text, lo=0.0)

    @classmethod
    def band(cls, text: str, centre: float, tolerance: float) -> Claim:
        return cls(text, centre - tolerance, centre + tolerance)


def verdict(estimate: Estimate, claim: Claim) -> str:
    """RULE's verdict on one claim."""
    lo, hi = estimate.interval
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return INCONCLUSIVE
    if claim.lo < lo and hi < claim.hi:
        return AGREES
    if hi <= claim.lo or lo >= claim.hi:
        return DISAGREES
    return INCONCLUSIVE


def conjunction(verdicts: Sequence[str]) -> str:
    """The verdict on a claim made of parts that must all hold (at every budget, in every
    region): one part that disagrees refutes it, and it holds only where every part agrees."""
    if DISAGREES in verdicts:
        return DISAGREES
    return AGREES if verdicts and all(v == AGREES for v in verdicts) else INCONCLUSIVE


@dataclass(frozen=True)
class Check:
    """One claim of the paper against the sim, with its verdict."""

    experiment: str
    claim: Claim
    sim: Estimate
    paper: str
    """The paper's side, as the index shows it."""
    headline: bool = False
    """Part of the experiment's headline claim, whose verdict is the conjunction of its parts."""
    rate: bool = True
    """A success rate or a difference of rates (shown in % or pts); else a number as it is."""

    @property
    def verdict(self) -> str:
        return verdict(self.sim, self.claim)


def hull(value: float, *intervals: Interval | None) -> Estimate:
    """`value` with the smallest interval holding every finite one given."""
    finite = [i for i in intervals if i is not None and np.isfinite(i).all()]
    if not finite:
        return Estimate(value, *NO_INTERVAL)
    return Estimate(value, min(i[0] for i in finite), max(i[1] for i in finite))


def _seed_rows(sides: Sequence[Sequence[Mapping]], metric: str) -> np.ndarray:
    """(len(sides), S) mean of each side's trials per seed, NaN where a side has none of a seed."""
    seeds = sorted({int(r["seed"]) for rs in sides for r in rs if metric in r})
    out = np.full((len(sides), len(seeds)), np.nan)
    for i, rs in enumerate(sides):
        for j, s in enumerate(seeds):
            vals = [float(r[metric]) for r in rs if int(r["seed"]) == s and metric in r]
            if vals:
                out[i, j] = np.mean(vals)
    return out


def _boot(values: np.ndarray, n_boot: int, seed: int) -> np.ndarray:
    """(n_boot, sides) resampled per-side means, seeds drawn together for every side."""
    return bootstrap_means(values, n_boot, np.random.default_rng(seed))


def _percentile(draws: np.ndarray) -> Interval:
    lo, hi = np.nanpercentile(draws, [2.5, 97.5])
    return float(lo), float(hi)


def estimate(rs: Sequence[Mapping], metric: str, n_boot: int = 1000, seed: int = 0) -> Estimate:
    """The mean over seeds of `metric` (each seed's trials averaged first), with the module
    docstring's interval; NaN without trials."""
    values = _seed_rows([rs], metric)
    if values.size == 0:
        return Estimate(float("nan"), *NO_INTERVAL)
    by_seed = values[0][np.isfinite(values[0])]
    boot = _percentile(_boot(values, n_boot, seed)[:, 0]) if len(by_seed) >= 2 else None
    episodes = pooled(rs, metric)
    return hull(float(by_seed.mean()), boot, episodes[1] if episodes else None)


def difference(
    a: Sequence[Mapping], b: Sequence[Mapping], metric: str, n_boot: int = 1000, seed: int = 0
) -> Estimate:
    """mean(a) - mean(b) over seeds, with the module docstring's interval (seeds that ran both
    sides are paired); NaN where a side has no trials."""
    values = _seed_rows([a, b], metric)
    seeds_a, seeds_b = np.isfinite(values).sum(axis=1) if values.size else (0, 0)
    if not (seeds_a and seeds_b):
        return Estimate(float("nan"), *NO_INTERVAL)
    value = float(np.nanmean(values[0]) - np.nanmean(values[1]))
    boot = None
    if min(seeds_a, seeds_b) >= 2:
        draws = _boot(values, n_boot, seed)
        boot = _percentile(draws[:, 0] - draws[:, 1])
    pa, pb = pooled(a, metric), pooled(b, metric)
    episodes = newcombe_interval(pa[0], pa[1], pb[0], pb[1]) if pa and pb else None
    return hull(value, boot, episodes)
