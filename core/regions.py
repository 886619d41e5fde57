"""Evaluation regions S@1, S@2, S@3: nested boxes centred in P covering 25 %, 50 %, 90 % of it.

All in unit coordinates [0, 1]^d; a box covering fraction f of the volume has side f**(1/d).
"""

from __future__ import annotations

import numpy as np

REGION_FRACTIONS = (0.25, 0.5, 0.9)
"""Area (volume) fraction of P covered by S@1, S@2, S@3."""
REGION_KEYS = ("S_1", "S_2", "S_3")
"""Success-rate keys of S@1, S@2, S@3 ('@' is not allowed in MLflow names)."""


def region_bounds(i: int, d: int) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corner (each (d,)) of region S@i, i in {1, 2, 3}."""
    if i not in (1, 2, 3):
        raise ValueError(f"region: {i} is not one of 1, 2, 3")
    half = 0.5 * REGION_FRACTIONS[i - 1] ** (1.0 / d)
    return np.full(d, 0.5 - half), np.full(d, 0.5 + half)


def sample_region(i: int, n: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """(n, d) points uniform in region S@i."""
    lo, hi = region_bounds(i, d)
    return lo + rng.random((n, d)) * (hi - lo)
