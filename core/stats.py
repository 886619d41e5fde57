"""Success-rate intervals and the seed bootstrap: pure numpy, for workers and analysis alike."""

from __future__ import annotations

import numpy as np

Z_95 = 1.959963984540054
"""Two-sided 95 % standard-normal quantile."""


def wilson_interval(successes: float, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval for a binomial rate successes / n; (0, 1) when n = 0.

    Unlike the normal interval it stays inside [0, 1] and is not degenerate at 0 or n successes,
    which matters for success rates near 1 measured on a few hundred episodes.
    """
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    # At 0 or n successes the bound is exactly 0 or 1; rounding must not move it off.
    lo = 0.0 if successes <= 0 else float(max(0.0, centre - half))
    hi = 1.0 if successes >= n else float(min(1.0, centre + half))
    return lo, hi


def newcombe_interval(
    p1: float, ci1: tuple[float, float], p2: float, ci2: tuple[float, float]
) -> tuple[float, float]:
    """Newcombe's hybrid score interval of p1 - p2 from each rate's own interval (with Wilson's,
    his method 10): it inherits their staying sensible at rates near 0 or 1."""
    (l1, u1), (l2, u2), d = ci1, ci2, p1 - p2
    return d - float(np.hypot(p1 - l1, u2 - p2)), d + float(np.hypot(u1 - p1, p2 - l2))


def bootstrap_indices(n: int, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """(n_boot, n) resampling indices with replacement (seeds are resampled, not trials)."""
    return rng.integers(0, n, size=(n_boot, n))
