"""Small statistics shared by workers (success intervals) and analysis (bootstrap over seeds)."""

from __future__ import annotations

import numpy as np

# One Wilson interval for the whole project; sim.stats imports no physics.
from sim.stats import Z_95, wilson_interval  # noqa: E402, F401


def bootstrap_indices(n: int, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """(n_boot, n) resampling indices with replacement (seeds are resampled, not trials)."""
    return rng.integers(0, n, size=(n_boot, n))
