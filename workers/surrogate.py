"""The analytic surrogate trial: the coverage–density trade-off with no physics, in milliseconds.

A seeded L-Lipschitz target f*: [0, 1]^d -> R stands in for the expert's behaviour field; a
"demonstration" at condition p is one observation f*(p) + sigma * eps (Gaussian, so sigma-sub-
Gaussian); the "policy" is an estimator of f* fitted to the observations:

- nearest: each site's mean observation, extended to every p by its nearest site (the estimator
  the bound of docs/architecture.md is written for: extrapolation error <= L * fill distance);
- kernel: a Nadaraya–Watson smoother over the sites, weighted by their counts (a stable
  interpolator; bandwidth half the median nearest-site spacing).

Methods: `diverse` and `anchor` fit on Stage-1 data only. The ACA methods observe each probe once,
score e(p) = |estimate(p) - observation(p)| (the surrogate's teacher-forced deviation), take the
top-k probes (`aca_random`: k random probes), spend N_bd observations in the radius ball around
them, and then
- `aca`: keep Stage 1 frozen and add a local residual: the mean Stage-2 residual within `radius`,
  shrunk towards zero and exactly zero elsewhere (the analogue of the zero-initialised residual);
- `aca_fullft`: refit the estimator on all Stage-1 and Stage-2 data (the full fine-tune).

Success proxy: an evaluation point succeeds when |estimate - f*| < threshold; S_i is the success
rate over n_eval uniform points of region S@i. err_max / err_mean are the worst-case and mean
error over a dense grid of the whole workspace (what the bound speaks about).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.optimize import minimize
from scipy.spatial import cKDTree

from core.methods import choose_boundary
from core.regions import REGION_KEYS, sample_region
from core.stats import wilson_interval
from policies import expansion_sampler
from workers.allocate import Allocation, allocate
from workers.spec import TrialResult, TrialSpec

N_COMPONENTS = 8
"""Random Fourier components of the target f*."""
FREQUENCY_SCALE = 0.5
"""Std of the target's spatial frequencies (cycles per unit side). Low, so that f* varies on scales
longer than the anchors' fill distance at every K that matters: the bound's L * h extrapolation term
is then the real one, rather than f*'s amplitude, which caps it once h exceeds a wavelength."""
_CHUNK = 4096
"""Evaluation points per distance block (bounds memory at many sites)."""


@dataclass(frozen=True)
class Target:
    """f*(p) = scale * sum_m amp_m cos(2 pi omega_m . p + phase_m), scaled so max |grad f*| = L.

    omega: (M, d); phase, amp: (M,). The gradient's maximum is found numerically (`steepest_slope`),
    so f* is L-Lipschitz up to that optimiser's tolerance.
    """

    omega: np.ndarray
    phase: np.ndarray
    amp: np.ndarray
    scale: float

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """(M_p, d) points -> (M_p,) values."""
        return self.scale * np.cos(2 * np.pi * p @ self.omega.T + self.phase) @ self.amp

    def grad_norm(self, p: np.ndarray) -> np.ndarray:
        """(M_p, d) points -> (M_p,) |grad f*(p)|."""
        sin = np.sin(2 * np.pi * p @ self.omega.T + self.phase) * self.amp
        return self.scale * 2 * np.pi * np.linalg.norm(sin @ self.omega, axis=1)


def dense_grid(n: int, d: int) -> np.ndarray:
    """(m^d, d) cell centres of a regular grid over [0, 1]^d with m = max(2, round(n^(1/d)))."""
    m = max(2, round(n ** (1.0 / d)))
    axes = [(np.arange(m) + 0.5) / m] * d
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)


@lru_cache(maxsize=64)
def make_target(seed: int, d: int, L: float) -> Target:
    """The seeded target: the same seed gives the same f* for every K, N and method."""
    rng = np.random.default_rng([seed, 0])
    unit = Target(
        omega=rng.normal(scale=FREQUENCY_SCALE, size=(N_COMPONENTS, d)),
        phase=rng.uniform(0, 2 * np.pi, N_COMPONENTS),
        amp=rng.normal(size=N_COMPONENTS) / np.sqrt(N_COMPONENTS),
        scale=1.0,
    )
    return Target(unit.omega, unit.phase, unit.amp, L / steepest_slope(unit))


def steepest_slope(f: Target) -> float:
    """max over [0, 1]^d of |grad f|: the best of a dense grid, polished by L-BFGS-B from the
    four steepest grid points (a grid alone undershoots by a few percent at d = 3)."""
    grid = dense_grid(8192, f.omega.shape[1])
    slopes = f.grad_norm(grid)
    best = float(slopes.max())
    for start in grid[np.argsort(-slopes)[:4]]:
        res = minimize(lambda u: -f.grad_norm(u[None])[0], start, bounds=[(0, 1)] * len(start))
        best = max(best, -float(res.fun))
    return best


@dataclass(frozen=True)
class Sites:
    """Where the observations were made and their per-site means.

    points: (M, d); means: (M,) mean observation; counts: (M,) observations averaged.
    """

    points: np.ndarray
    means: np.ndarray
    counts: np.ndarray

    def union(self, other: Sites) -> Sites:
        return Sites(
            np.concatenate([self.points, other.points]),
            np.concatenate([self.means, other.means]),
            np.concatenate([self.counts, other.counts]),
        )


def _sq_dist(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(M_p, M_q) squared distances, via |p|^2 + |q|^2 - 2 p.q (one matrix product)."""
    sq = (p**2).sum(1)[:, None] + (q**2).sum(1)[None] - 2 * p @ q.T
    return np.maximum(sq, 0.0)


def bandwidth(points: np.ndarray) -> float:
    """Half the median distance from a site to its nearest other site (1 for a single site)."""
    if len(points) < 2:
        return 1.0
    gap, _ = cKDTree(points).query(points, k=2)
    return 0.5 * float(np.median(gap[:, 1]))


def predict(sites: Sites, p: np.ndarray, estimator: str) -> np.ndarray:
    """(M_p, d) points -> (M_p,) estimate of f* from `sites` ('nearest' or 'kernel')."""
    if estimator == "nearest":
        return sites.means[cKDTree(sites.points).query(p)[1]]
    h = bandwidth(sites.points)
    out = np.empty(len(p))
    for start in range(0, len(p), _CHUNK):
        sq = _sq_dist(p[start : start + _CHUNK], sites.points)
        # Subtracting each row's minimum keeps exp() finite far from every site, where the
        # smoother then falls back to the nearest sites rather than to 0 / 0.
        w = sites.counts * np.exp(-(sq - sq.min(1, keepdims=True)) / (2 * h**2))
        out[start : start + _CHUNK] = (w @ sites.means) / w.sum(1)
    return out


def local_residual(data: Sites, residual: np.ndarray, p: np.ndarray, radius: float) -> np.ndarray:
    """(M_p,) Stage-2 correction: the mean residual of the Stage-2 points within `radius` of p,
    shrunk by one pseudo-observation of zero (the zero-initialised residual's pull towards
    Stage 1), and exactly zero farther than `radius` from every Stage-2 point."""
    near = _sq_dist(p, data.points) <= radius**2
    return (near @ residual) / (1.0 + near.sum(1))


def observe(f: Target, p: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """(M_p,) one noisy demonstration per condition: f*(p) + sigma * eps."""
    return f(p) + sigma * rng.standard_normal(len(p))


def stage1_sites(spec: TrialSpec, alloc: Allocation, y: np.ndarray) -> Sites:
    """Per-anchor means (K > 0), or one site per fresh condition (K = 0, the diverse baseline)."""
    if spec.K == 0:
        return Sites(alloc.anchor_conditions, y, np.ones(len(y)))
    starts = np.concatenate([[0], np.cumsum(alloc.repeats)[:-1]])
    means = np.add.reduceat(y, starts) / alloc.repeats
    return Sites(alloc.anchors, means, alloc.repeats.astype(np.float64))


@dataclass(frozen=True)
class Stage2:
    """What mining and boundary expansion produced.

    deviation: (N_probe,) e(p); boundary: (k, d) mined probes; data: the k boundary probes' and
    N_bd expansion observations (counts 1).
    """

    deviation: np.ndarray
    boundary: np.ndarray
    expansion: np.ndarray
    data: Sites


def mine_and_expand(
    spec: TrialSpec,
    f: Target,
    stage1: Sites,
    probes: np.ndarray,
    noise_rng: np.random.Generator,
    mining_rng: np.random.Generator,
) -> Stage2:
    """Probe once each, score e(p), pick k boundary probes, observe N_bd points around them."""
    y_probe = observe(f, probes, spec.sigma, noise_rng)
    deviation = np.abs(predict(stage1, probes, spec.surrogate.estimator) - y_probe)
    chosen = choose_boundary(spec.method_record.mining, deviation, probes, spec.k, mining_rng)
    expansion = (
        expansion_sampler(
            probes[chosen],
            spec.N_bd,
            spec.radius,
            np.zeros(spec.d),
            np.ones(spec.d),
            int(mining_rng.integers(2**31)),
        )
        if spec.N_bd
        else np.zeros((0, spec.d))
    )
    y_expansion = observe(f, expansion, spec.sigma, noise_rng)
    points = np.concatenate([probes[chosen], expansion])
    data = Sites(points, np.concatenate([y_probe[chosen], y_expansion]), np.ones(len(points)))
    return Stage2(deviation, probes[chosen], expansion, data)


def make_estimate(spec: TrialSpec, stage1: Sites, stage2: Stage2 | None):
    """The final policy p -> estimate, per method (see the module docstring)."""
    estimator = spec.surrogate.estimator
    if stage2 is None:
        return lambda p: predict(stage1, p, estimator)
    if spec.method_record.stage2 == "full":
        both = stage1.union(stage2.data)
        return lambda p: predict(both, p, estimator)
    data = stage2.data
    residual = data.means - predict(stage1, data.points, estimator)

    def estimate(p: np.ndarray) -> np.ndarray:
        return predict(stage1, p, estimator) + local_residual(data, residual, p, spec.radius)

    return estimate


@dataclass(frozen=True)
class EvalSet:
    """The dense evaluation set of one (seed, d, L, n_eval), shared by every trial with that seed.

    points: (3 n_eval + G, d): n_eval uniform points in each region S@1..S@3, then a G-point grid
    over all of P; truth: f* there; n: n_eval.
    """

    points: np.ndarray
    truth: np.ndarray
    n: int


@lru_cache(maxsize=64)
def eval_set(seed: int, d: int, L: float, n_eval: int) -> EvalSet:
    # Cached: sweeps evaluate many (N, K, method) cells on the same seed's target and points.
    rng = np.random.default_rng([seed, 3])
    regions = [sample_region(i, n_eval, d, rng) for i in range(1, len(REGION_KEYS) + 1)]
    points = np.concatenate([*regions, dense_grid(n_eval, d)])
    return EvalSet(points, make_target(seed, d, L)(points), n_eval)


def evaluate(spec: TrialSpec, estimate) -> dict[str, float]:
    """S_1..S_3, S_mean with Wilson 95 % bounds, and err_max / err_mean over a dense grid of P."""
    ev = eval_set(spec.seed, spec.d, spec.surrogate.L, spec.surrogate.n_eval)
    err = np.abs(estimate(ev.points) - ev.truth)
    n = ev.n
    metrics: dict[str, float] = {}
    hits = 0
    for i, key in enumerate(REGION_KEYS):
        ok = int((err[i * n : (i + 1) * n] < spec.surrogate.threshold).sum())
        hits += ok
        metrics[key] = ok / n
        metrics[f"{key}_lo"], metrics[f"{key}_hi"] = wilson_interval(ok, n)
    # S_mean's interval pools the three regions' episodes (the regions are nested, so this is
    # slightly narrower than an interval for independent samples would be).
    metrics["S_mean"] = hits / (3 * n)
    metrics["S_mean_lo"], metrics["S_mean_hi"] = wilson_interval(hits, 3 * n)
    grid_err = err[len(REGION_KEYS) * n :]
    metrics["err_max"], metrics["err_mean"] = float(grid_err.max()), float(grid_err.mean())
    return metrics


def run_surrogate_trial(spec: TrialSpec) -> TrialResult:
    """One surrogate trial, deterministic in the spec (every random stream comes from its seed)."""
    start = time.perf_counter()
    f = make_target(spec.seed, spec.d, spec.surrogate.L)
    noise_rng = np.random.default_rng([spec.seed, 2])
    # The surrogate's noise is homoscedastic and known, so noise-aware allocation (sigma_i all
    # equal) reduces to the uniform split, as it should.
    alloc = allocate(spec, np.random.default_rng([spec.seed, 1]), np.full(spec.K, spec.sigma))
    stage1 = stage1_sites(spec, alloc, observe(f, alloc.anchor_conditions, spec.sigma, noise_rng))
    stage2 = None
    if spec.has_stage2:
        mining_rng = np.random.default_rng([spec.seed, 4])
        stage2 = mine_and_expand(spec, f, stage1, alloc.probe_conditions, noise_rng, mining_rng)
    metrics = evaluate(spec, make_estimate(spec, stage1, stage2))
    empty = np.zeros((0, spec.d))
    artifacts = {
        "anchors": alloc.anchors,
        "repeats": alloc.repeats,
        "probe_points": alloc.probe_conditions,
        "deviation": np.zeros(0) if stage2 is None else stage2.deviation,
        "boundary": empty if stage2 is None else stage2.boundary,
        "expansion_points": empty if stage2 is None else stage2.expansion,
    }
    return TrialResult(
        spec=spec,
        metrics=metrics,
        device="cpu",
        episodes_per_region=spec.surrogate.n_eval,
        timings={"total_s": time.perf_counter() - start},
        artifacts=artifacts,
    )


def run_surrogate_cohort(specs: list[TrialSpec]) -> list[TrialResult]:
    """Every surrogate spec, in order (milliseconds each, so no batching is needed)."""
    bad = [s.trial_id for s in specs if s.kind != "surrogate"]
    if bad:
        raise ValueError(f"kind: run_surrogate_cohort got non-surrogate trials {bad}")
    return [run_surrogate_trial(s) for s in specs]
