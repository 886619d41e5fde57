"""The pilot fit: the bound's constants from a few ACA trials' teacher-forced locality metrics.

Every ACA trial scores its probe demonstrations under its Stage-1 policy and records the
least-squares line e(p) = locality_e0 + locality_slope * dist(p), dist the distance (unit
coordinates) from probe p to the nearest distinct training condition. A pilot of a few such
trials at several K fixes the constants of eq. (1) with C sigma folded into one a,

    E(K) = a sqrt(K / N_A) + L c K^(-1/d),

and so the K* to spend a real budget on, before any full sweep:

- a, the estimation term: locality_e0 is the error at the training conditions themselves, which
  the anchors' repeats n_i = N_A / K average down; least squares of e0 = a sqrt(K / N_A) + floor
  over the pilot's trials, the floor being what no number of repeats removes (capacity, decoding
  noise) and what leaves K* unchanged;
- L, the error's growth per unit distance: the mean of the trials' locality_slope, with its
  standard error over trials;
- c, the layout's fill constant: h(K) = c K^(-1/d), h the largest distance from a dense grid of
  the unit workspace to the nearest of the layout's K anchors (core.layouts.fill_distance),
  fitted by least squares through the origin over FILL_K.

What the fit assumes: the teacher-forced error stands in for the field error the bound speaks
of, and a policy's worst-case error for its failures; the error grows linearly with the distance
to the data, at one rate L for every K of the pilot (a property of the task and the regime, not
of the allocation); the intercept's growth with K / N_A is the anchors' noise alone; and the
deployed layout's fill distance follows c K^(-1/d) over the K that matter, which holds for the
covering layouts (`spread`, `sobol`) and not for those confined to a corner or the centre, whose
fill distance stops shrinking (their c carries a large standard error).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from analysis.theory import best_integer_k, k_star
from core.layouts import fill_distance
from core.layouts import layout as layout_points

FILL_K = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32)
"""Anchor counts the fill constant is fitted over: about the range the shipped sweeps run."""


@dataclass(frozen=True)
class LocalityFit:
    """The pilot's constants of E(K) = a sqrt(K / N_A) + L c K^(-1/d) and their standard errors;
    `why` says what makes the fit degenerate (no K* then), empty when it is not."""

    d: int
    layout: str
    a: float
    a_se: float
    floor: float
    floor_se: float
    L: float
    L_se: float
    c: float
    c_se: float
    n_trials: int
    why: str

    def k_star(self, N_A) -> float:
        """The continuous optimum of the fitted bound at anchor budget N_A (eq. 2); NaN when
        degenerate."""
        if self.why:
            return float("nan")
        return float(k_star(N_A, L=self.L, sigma=self.a, d=self.d, c=self.c))

    def text(self) -> str:
        """'a = 0.21 ± 0.03, L = 0.8 ± 0.1, c = 0.52 ± 0.01 (spread, d = 2)' for plans and reports."""
        return (
            f"a = {self.a:.3g} ± {self.a_se:.2g}, L = {self.L:.3g} ± {self.L_se:.2g}, "
            f"c = {self.c:.3g} ± {self.c_se:.2g} ({self.layout}, d = {self.d})"
        )

    def row(self) -> dict[str, float | int | str]:
        return {
            "fit_a": self.a, "fit_a_se": self.a_se, "fit_floor": self.floor,
            "fit_floor_se": self.floor_se,
            "fit_L": self.L, "fit_L_se": self.L_se, "fit_c": self.c, "fit_c_se": self.c_se,
            "fit_trials": self.n_trials, "fit_why": self.why,
        }  # fmt: skip


@lru_cache(maxsize=64)
def fill_constant(name: str, d: int, Ks: tuple[int, ...] = FILL_K) -> tuple[float, float]:
    """(c, standard error): least squares of h(K) = c K^(-1/d) through the origin, h the fill
    distance of layout `name` with K anchors, over Ks."""
    x = np.array(Ks, dtype=np.float64) ** (-1.0 / d)
    h = np.array([fill_distance(layout_points(name, K, d)) for K in Ks])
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


def fit_locality(records: Sequence[Mapping], layout: str | None = None) -> LocalityFit:
    """The pilot fit (module docstring) over the records holding locality metrics; `layout` is the
    one whose fill constant enters (default: the pilot's own, when it ran one)."""
    pilot = [r for r in records if "locality_e0" in r]
    if not pilot:
        raise ValueError("records: no trials with locality metrics (the ACA trials of a pilot)")
    ds = sorted({int(r["d"]) for r in pilot})
    if len(ds) > 1:
        raise ValueError(f"records: the pilot mixes d = {ds}; fit trials of one d")
    layouts = sorted({str(r["layout"]) for r in pilot})
    if layout is None and len(layouts) > 1:
        raise ValueError(f"layout: the pilot ran layouts {layouts}; name the one to fit c for")
    name, d = layout or layouts[0], ds[0]
    x = np.array([np.sqrt(int(r["K"]) / int(r["N_A"])) for r in pilot])
    y = np.array([float(r["locality_e0"]) for r in pilot])
    a, a_se, floor, floor_se = _estimation(x, y)
    slopes = np.array([float(r["locality_slope"]) for r in pilot if "locality_slope" in r])
    slopes = slopes[np.isfinite(slopes)]
    L = float(slopes.mean()) if len(slopes) else float("nan")
    L_se = float(slopes.std(ddof=1) / np.sqrt(len(slopes))) if len(slopes) > 1 else float("nan")
    c, c_se = fill_constant(name, d)
    why = _why(a, a_se, L, L_se, c, d)
    return LocalityFit(d, name, a, a_se, floor, floor_se, L, L_se, c, c_se, len(pilot), why)


def predicted_k_star(N_A: int, fit: LocalityFit) -> int | None:
    """The integer K in 1..N_A minimising a sqrt(K / N_A) + L c K^(-1/d) under the fitted
    constants (analysis.theory.best_integer_k); None when the fit is degenerate (fit.why)."""
    if fit.why:
        return None
    return best_integer_k(N_A, L=fit.L, sigma=fit.a, d=fit.d, c=fit.c, K_max=N_A)
