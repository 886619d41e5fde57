"""The pilot fit: the bound's constants from a few trials' locality metrics, and the K* they predict.

A trial's locality metrics are the least-squares line e(p) = e0 + slope * dist(p), dist the
distance (unit coordinates) from a point p to the nearest distinct training condition
(workers.sim_cohort.locality). Two kinds of trial record one, each a `PilotSource`:

- `field` (every anchor-method trial, the one used where a pilot has it): e is the final
  policy's failure (1 - success) at each evaluation episode S@1..S@3 counts, the quantity the
  sweep ranks allocations by, measured where it is decided;
- `locality` (ACA trials): e is the Stage-1 policy's teacher-forced error at each probe. It is
  cheaper (no rollouts), but it measures every frame of the action chunk against one noisy
  demonstration, so the probe's own per-demonstration error sits in e0 whatever the repeats,
  which hides the estimation term the anchors buy down.

A pilot of a few such trials at several K fixes the constants of eq. (1) with C sigma folded
into one a,

    E(K) = a sqrt(K / N_A) + L c K^(-1/d),

and so the K* to spend a real budget on, before any full sweep:

- L, the error's growth per unit distance: the trials' slopes pooled, each weighted by the
  spread of its points' distances (the slope of one line with an intercept per trial), with its
  standard error over trials;
- a, the estimation term: e0 is the error at the training conditions themselves (each trial's
  mean error less L times its mean distance), which the anchors' repeats n_i = N_A / K average
  down (a diverse trial, K = 0, has N_A conditions once each: K / N_A = 1); least squares of
  e0 = a sqrt(K / N_A) + floor over the pilot's trials, the floor being what no number of
  repeats removes (capacity, decoding noise) and what leaves K* unchanged;
- c, the layout's distance constant: h(K) = c K^(-1/d), fitted by least squares through the
  origin over FILL_K. For `locality`, h is the fill distance (the largest distance from the
  unit workspace to the nearest of K anchors, core.layouts.fill_distance), the bound's worst
  case; for `field`, h is the mean distance from the evaluation episodes' field (S@1, S@2, S@3
  alike) to the nearest anchor, since under e = e0 + L dist the mean failure there, 1 - S_mean,
  is e0 + L times that mean.

What the fit assumes: the error grows linearly with the distance to the data, at one rate L for
every K of the pilot (a property of the task and the regime, not of the allocation); the
intercept's growth with K / N_A is the anchors' noise alone; and the deployed layout's distances
follow c K^(-1/d) over the K that matter, which holds for the covering layouts (`spread`,
`sobol`) and not for those confined to a corner or the centre, whose distances stop shrinking
(their c carries a large standard error).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from analysis.theory import best_integer_k, k_star
from core.layouts import fill_distance
from core.layouts import layout as layout_points
from core.regions import sample_region

FILL_K = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32)
"""Anchor counts the distance constant is fitted over: about the range the shipped sweeps run."""
FIELD_POINTS = 2048
"""Points per evaluation region in the field's mean-distance estimate."""


@lru_cache(maxsize=3)
def _field(d: int) -> np.ndarray:
    """(3 * FIELD_POINTS, d) a fixed sample of the evaluation field: S@1, S@2, S@3 alike."""
    rng = np.random.default_rng(0)
    return np.concatenate([sample_region(r, FIELD_POINTS, d, rng) for r in (1, 2, 3)])


def field_distance(points: np.ndarray) -> float:
    """The mean distance from the evaluation field (S@1..S@3 alike) to the nearest of points
    (K, d), unit coordinates."""
    points = np.asarray(points, dtype=np.float64)
    field = _field(points.shape[1])
    return float(np.sqrt(((field[:, None, :] - points[None]) ** 2).sum(-1)).min(1).mean())


@dataclass(frozen=True)
class PilotSource:
    """One kind of locality metric a pilot is fitted from (module docstring)."""

    name: str
    """The metrics' prefix: {name}_e0, {name}_slope."""
    methods: tuple[str, ...] | None
    """The methods whose trials it fits (None: any trial holding the metrics)."""
    distance: Callable[[np.ndarray], float]
    """(K, d) anchors -> the distance statistic h of the c K^(-1/d) term."""

    def trials(self, records: Sequence[Mapping]) -> list[Mapping]:
        """The records this source fits."""
        return [
            r
            for r in records
            if f"{self.name}_e0" in r and (self.methods is None or r.get("method") in self.methods)
        ]


FIELD = PilotSource("field", ("anchor",), field_distance)
"""The final policy's failures over its evaluation episodes, in anchor-method trials."""
TEACHER_FORCED = PilotSource("locality", None, fill_distance)
"""The Stage-1 policy's teacher-forced error at the probes, in ACA trials."""
SOURCES = (FIELD, TEACHER_FORCED)
"""In order of preference: a pilot is fitted from the first one its records hold."""


def pilot_trials(records: Sequence[Mapping]) -> list[Mapping]:
    """A pilot within records: the trials of the first of SOURCES they hold, at the smallest
    budget those ran (what a user runs first, so every larger budget's K* is predicted out of
    sample); empty without any."""
    source = _source(records)
    if source is None:
        return []
    found = source.trials(records)
    smallest = min(int(r["N"]) for r in found)
    return [r for r in found if int(r["N"]) == smallest]


def _source(records: Sequence[Mapping]) -> PilotSource | None:
    """The first of SOURCES the records hold trials for."""
    return next((s for s in SOURCES if s.trials(records)), None)


@dataclass(frozen=True)
class LocalityFit:
    """The pilot's constants of E(K) = a sqrt(K / N_A) + L c K^(-1/d) and their standard errors;
    `why` says what makes the fit degenerate (no K* then), empty when it is not."""

    d: int
    layout: str
    source: str
    """The PilotSource's name."""
    a: float
    a_se: float
    floor: float
    floor_se: float
    L: float
    L_se: float
    c: float
    c_se: float
    n_trials: int
    budgets: tuple[int, ...]
    """The budgets N the pilot's trials ran."""
    why: str

    def k_star(self, N_A) -> float:
        """The continuous optimum of the fitted bound at anchor budget N_A (eq. 2); NaN when
        degenerate."""
        if self.why:
            return float("nan")
        return float(k_star(N_A, L=self.L, sigma=self.a, d=self.d, c=self.c))

    def origin(self) -> str:
        """'pilot field fit of 28 trials at N = 12' for plans and reports."""
        budgets = ", ".join(map(str, self.budgets))
        return f"pilot {self.source} fit of {self.n_trials} trials at N = {budgets}"

    def text(self) -> str:
        """'a = 0.21 ± 0.03, L = 0.8 ± 0.1, c = 0.52 ± 0.01 (spread, d = 2)' for plans and
        reports."""
        return (
            f"a = {self.a:.3g} ± {self.a_se:.2g}, L = {self.L:.3g} ± {self.L_se:.2g}, "
            f"c = {self.c:.3g} ± {self.c_se:.2g} ({self.layout}, d = {self.d})"
        )

    def row(self) -> dict[str, float | int | str]:
        return {
            "fit_a": self.a, "fit_a_se": self.a_se, "fit_floor": self.floor,
            "fit_floor_se": self.floor_se,
            "fit_L": self.L, "fit_L_se": self.L_se, "fit_c": self.c, "fit_c_se": self.c_se,
            "fit_trials": self.n_trials, "fit_source": self.source, "fit_why": self.why,
        }  # fmt: skip


@lru_cache(maxsize=64)
def fill_constant(
    name: str, d: int, source: str = TEACHER_FORCED.name, Ks: tuple[int, ...] = FILL_K
) -> tuple[float, float]:
    """(c, standard error): least squares of h(K) = c K^(-1/d) through the origin, h the
    distance statistic of pilot source `source` (PilotSource.distance) for layout `name` with K
    anchors, over Ks."""
    distance = next(s.distance for s in SOURCES if s.name == source)
    x = np.array(Ks, dtype=np.float64) ** (-1.0 / d)
    h = np.array([distance(layout_points(name, K, d)) for K in Ks])
    c = float(h @ x / (x @ x))
    resid = h - c * x
    return c, float(np.sqrt(resid @ resid / max(1, len(x) - 1) / (x @ x)))


def _estimation(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float, float]:
    """(a, a_se, floor, floor_se): least squares of y = a x + floor; NaN with one distinct x."""
    if len(np.unique(x)) < 2:
        return (float("nan"),) * 4
    X = np.column_stack([x, np.ones_like(x)])
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ coef
    cov = (resid @ resid / max(1, len(y) - 2)) * np.linalg.pinv(X.T @ X)
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    return float(coef[0]), float(se[0]), float(coef[1]), float(se[1])


def _why(a: float, a_se: float, L: float, L_se: float, c: float, d: int) -> str:
    """What keeps the fitted bound from an interior optimum, in words; '' when nothing does."""
    if not np.isfinite(a):
        return "the pilot ran a single K / N_A: the estimation term a needs trials at two or more"
    if not np.isfinite(L):
        return (
            "no trial has a locality slope: their probes' distances to the training conditions "
            "had no spread"
        )
    reasons = []
    if a <= 0:
        reasons.append(
            f"the error at the training conditions does not grow with K / N_A "
            f"(a = {a:.3g} ± {a_se:.2g} <= 0): repeats buy nothing, so the bound has no finite "
            "K* and diverse sampling (one demonstration per condition) is optimal under it"
        )
    if L <= 0:
        reasons.append(
            f"the error does not grow with distance from the training conditions "
            f"(L = {L:.3g} ± {L_se:.2g} <= 0): the bound loses its extrapolation term, and its "
            "optimum falls to the corner K = 1 on a slope the pilot did not measure, so no K* "
            "is predicted"
        )
        if a > 0:
            # E(2) < E(1) <=> L c (1 - 2^(-1/d)) > a (sqrt(2) - 1) / sqrt(N_A).
            L_min = a * (np.sqrt(2) - 1) / (c * (1 - 2 ** (-1 / d)))
            reasons[-1] += f"; an optimum at K >= 2 would need L > {L_min:.3g} / sqrt(N_A)"
    return "; ".join(reasons)


def _pooled_slope(pilot: Sequence[Mapping], name: str) -> tuple[float, float]:
    """(L, standard error): the trials' slopes averaged with weights {name}_dist_ss, the spread
    of each trial's distances (1 where a record predates it). It is the slope of one least-squares
    line with an intercept per trial, so a trial whose points sit at nearly one distance (many
    anchors) weighs little, where its own slope is noise."""
    rows = [r for r in pilot if np.isfinite(float(r.get(f"{name}_slope", np.nan)))]
    slopes = np.array([float(r[f"{name}_slope"]) for r in rows])
    w = np.array([float(r.get(f"{name}_dist_ss", 1.0)) for r in rows])
    if not len(rows) or w.sum() <= 0:
        return float("nan"), float("nan")
    L = float(w @ slopes / w.sum())
    if len(rows) < 2:
        return L, float("nan")
    spread = np.sqrt(len(rows) / (len(rows) - 1) * (w**2) @ (slopes - L) ** 2)
    return L, float(spread / w.sum())


def _intercept(r: Mapping, name: str, L: float) -> float:
    """A trial's error at distance 0 under the pilot's common slope L: its mean error less L
    times its mean distance (its own line's intercept, {name}_e0, where L is unknown). Its own
    intercept would carry its own slope's noise, large where its points' distances barely
    spread."""
    if not np.isfinite(L):
        return float(r[f"{name}_e0"])
    return float(r[f"{name}_e_mean"]) - L * float(r[f"{name}_dist_mean"])


def fit_locality(records: Sequence[Mapping], layout: str | None = None) -> LocalityFit:
    """The pilot fit (module docstring) over the records of the first PilotSource they hold;
    `layout` is the one whose distance constant enters (default: the pilot's own, when it ran
    one)."""
    source = _source(records)
    if source is None:
        raise ValueError(
            "records: no trials with locality metrics (anchor trials with field metrics, or "
            "the ACA trials of a pilot)"
        )
    pilot = source.trials(records)
    ds = sorted({int(r["d"]) for r in pilot})
    if len(ds) > 1:
        raise ValueError(f"records: the pilot mixes d = {ds}; fit trials of one d")
    layouts = sorted({str(r["layout"]) for r in pilot})
    if layout is None and len(layouts) > 1:
        raise ValueError(f"layout: the pilot ran layouts {layouts}; name the one to fit c for")
    name, d = layout or layouts[0], ds[0]
    L, L_se = _pooled_slope(pilot, source.name)
    # A diverse trial (K = 0) holds N_A conditions once each: K / N_A = 1.
    x = np.array([np.sqrt((int(r["K"]) or int(r["N_A"])) / int(r["N_A"])) for r in pilot])
    y = np.array([_intercept(r, source.name, L) for r in pilot])
    a, a_se, floor, floor_se = _estimation(x, y)
    c, c_se = fill_constant(name, d, source.name)
    why = _why(a, a_se, L, L_se, c, d)
    return LocalityFit(
        d, name, source.name, a, a_se, floor, floor_se, L, L_se, c, c_se, len(pilot),
        tuple(sorted({int(r["N"]) for r in pilot})), why,
    )  # fmt: skip


def predicted_k_star(N_A: int, fit: LocalityFit) -> int | None:
    """The integer K in 1..N_A minimising a sqrt(K / N_A) + L c K^(-1/d) under the fitted
    constants (analysis.theory.best_integer_k); None when the fit is degenerate (fit.why)."""
    if fit.why:
        return None
    return best_integer_k(N_A, L=fit.L, sigma=fit.a, d=fit.d, c=fit.c, K_max=N_A)
