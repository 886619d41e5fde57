"""The workspace P: where a condition p (the object's initial pose) may lie, in metres.

Layouts and regions work in unit coordinates u in [0, 1]^d; `to_world` maps them onto P.
d = 2: p = (x, y); d = 3 adds the object's yaw.
"""

from __future__ import annotations

import numpy as np

X_RANGE = (0.45, 0.65)
"""Object x (m): the expert reaches every point of this band (tested)."""
Y_RANGE = (-0.15, 0.15)
YAW_RANGE = (-np.pi / 4, np.pi / 4)
"""Object yaw (rad) for d = 3; a square object repeats every pi/2."""

_LOW = np.array([X_RANGE[0], Y_RANGE[0], YAW_RANGE[0]])
_HIGH = np.array([X_RANGE[1], Y_RANGE[1], YAW_RANGE[1]])


def extent(d: int) -> np.ndarray:
    """(2, d): the lower and upper corner of P."""
    return np.stack([_LOW[:d], _HIGH[:d]])


def to_world(u: np.ndarray) -> np.ndarray:
    """(M, d) unit coordinates -> (M, d) conditions in metres (and radians)."""
    u = np.asarray(u, dtype=np.float64)
    d = u.shape[-1]
    return _LOW[:d] + u * (_HIGH[:d] - _LOW[:d])


def to_unit(p: np.ndarray) -> np.ndarray:
    """(M, d) conditions in metres -> (M, d) unit coordinates."""
    p = np.asarray(p, dtype=np.float64)
    d = p.shape[-1]
    return (p - _LOW[:d]) / (_HIGH[:d] - _LOW[:d])


def check_conditions(p: np.ndarray, d: int | None = None, name: str = "conditions") -> np.ndarray:
    """Validates (M, d) conditions in metres: finite, inside P; returns them as float64."""
    p = np.asarray(p)
    if p.ndim != 2 or p.shape[1] not in (2, 3) or (d is not None and p.shape[1] != d):
        want = f"(M, {d})" if d else "(M, 2) or (M, 3)"
        raise ValueError(f"{name}: shape {p.shape} is not {want}")
    if not np.issubdtype(p.dtype, np.floating):
        raise ValueError(f"{name}: dtype {p.dtype} is not floating point")
    if not np.isfinite(p).all():
        raise ValueError(f"{name}: contains NaN or inf")
    u = to_unit(p)
    bad = ~((u >= -1e-9) & (u <= 1 + 1e-9)).all(axis=1)
    if bad.any():
        lo, hi = extent(p.shape[1])
        raise ValueError(
            f"{name}: {int(bad.sum())} condition(s) outside P, e.g. {p[bad][0].tolist()}; "
            f"P is {lo.tolist()} .. {hi.tolist()}"
        )
    return p.astype(np.float64)
