"""Anchor layouts: K distinct points in the unit workspace [0, 1]^d, deterministic in (name, K, d)."""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy.stats import qmc

from core.regions import region_bounds

GOLDEN = (math.sqrt(5) - 1) / 2


def _spread_yaw(out: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """For d = 3, gives K >= 2 points K evenly spaced yaws over [lo, hi] (cell centres), in the
    golden-ratio order of the points, so that yaw varies across the layout and is not tied to
    the grid's row order. K = 1 keeps the middle yaw."""
    K = len(out)
    if out.shape[1] == 3 and K >= 2:
        rank = np.argsort((np.arange(K) * GOLDEN) % 1.0, kind="stable")
        levels = np.empty(K)
        levels[rank] = (np.arange(K) + 0.5) / K
        out[:, 2] = lo + levels * (hi - lo)
    return out


def _grid_in_box(K: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """K cell centres of a near-square grid over the box's first two axes; for d = 3 their yaws
    spread over the box's yaw range (`_spread_yaw`), else the other axes at the middle.

    Two and three points take two rows (a diagonal, a triangle), so that every K >= 2 spans
    both axes: a single row would leave the policy one y to learn from. Likewise a layout
    whose anchors all shared one yaw would leave it one yaw to learn from.
    """
    d = lo.shape[0]
    if d == 1:
        return (lo + (np.arange(K)[:, None] + 0.5) / K * (hi - lo)).reshape(K, 1)
    if K == 2:
        out = np.full((K, d), 0.5)
        out[:, :2] = lo[:2] + np.array([[0.25, 0.25], [0.75, 0.75]]) * (hi[:2] - lo[:2])
        return _spread_yaw(out, lo[-1], hi[-1])
    rows = 2 if K == 3 else max(1, math.isqrt(K))
    cols = math.ceil(K / rows)
    pts = []
    for r in range(rows):
        n_row = min(cols, K - r * cols)
        # A short last row is centred, so the layout stays symmetric about the box centre.
        offset = (cols - n_row) / 2
        for c in range(n_row):
            pts.append(((c + offset + 0.5) / cols, (r + 0.5) / rows))
    out = np.full((K, d), 0.5)
    out[:, :2] = lo[:2] + np.array(pts) * (hi[:2] - lo[:2])
    return _spread_yaw(out, lo[-1], hi[-1])


def center_rect(K: int, d: int) -> np.ndarray:
    """A grid over the central region S@1 (25 % of P)."""
    return _grid_in_box(K, *region_bounds(1, d))


def center_circle(K: int, d: int) -> np.ndarray:
    """K points evenly on a circle of radius 0.25 around the centre (the centre itself for K = 1)."""
    if K == 1 or d == 1:
        return center_rect(K, d)
    angle = 2 * np.pi * np.arange(K) / K
    out = np.full((K, d), 0.5)
    out[:, 0] += 0.25 * np.cos(angle)
    out[:, 1] += 0.25 * np.sin(angle)
    lo, hi = region_bounds(1, d)
    return _spread_yaw(out, lo[-1], hi[-1])


def top_left(K: int, d: int) -> np.ndarray:
    """A grid over the quarter of P with small x and large y (one corner, far from the rest)."""
    lo, hi = np.zeros(d), np.ones(d)
    hi[0] = 0.5
    if d > 1:
        lo[1] = 0.5
    return _grid_in_box(K, lo, hi)


def _dense_grid(d: int) -> np.ndarray:
    n = {1: 1024, 2: 64, 3: 16}[d]
    axes = [(np.arange(n) + 0.5) / n] * d
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)


def spread(K: int, d: int) -> np.ndarray:
    """Quasi-uniform cover: farthest-point seeding then Lloyd steps on a dense grid, which drives
    the fill distance (largest gap to the nearest anchor) down."""
    grid = _dense_grid(d)
    centre = np.argmin(((grid - 0.5) ** 2).sum(1))
    chosen = [centre]
    dist = ((grid - grid[centre]) ** 2).sum(1)
    for _ in range(K - 1):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, ((grid - grid[nxt]) ** 2).sum(1))
    pts = grid[chosen].copy()
    for _ in range(30):
        owner = ((grid[:, None, :] - pts[None]) ** 2).sum(-1).argmin(1)
        for j in range(K):
            mine = grid[owner == j]
            if len(mine):
                pts[j] = mine.mean(0)
    return pts


def sobol(K: int, d: int) -> np.ndarray:
    """The first K points of a fixed scrambled Sobol sequence."""
    with warnings.catch_warnings():
        # Sobol balance needs K = 2^m; any K prefix is still a low-discrepancy set.
        warnings.simplefilter("ignore", UserWarning)
        return qmc.Sobol(d, scramble=True, seed=0).random(K)


LAYOUTS = {
    "center_rect": center_rect,
    "center_circle": center_circle,
    "top_left": top_left,
    "spread": spread,
    "sobol": sobol,
}


def layout(name: str, K: int, d: int) -> np.ndarray:
    """(K, d) anchor points in unit coordinates for layout `name`."""
    if name not in LAYOUTS:
        raise ValueError(f"layout: unknown layout {name!r}; use one of {', '.join(LAYOUTS)}")
    if not isinstance(K, (int, np.integer)) or K < 1:
        raise ValueError(f"K: a layout needs K >= 1 points, got {K!r}")
    if d not in (1, 2, 3):
        raise ValueError(f"d: {d} is not 1, 2 or 3")
    return LAYOUTS[name](int(K), d)


def fill_distance(points: np.ndarray) -> float:
    """h = max over the unit workspace of the distance to the nearest point (dense-grid estimate)."""
    points = np.asarray(points, dtype=np.float64)
    grid = _dense_grid(points.shape[1])
    nearest = np.sqrt(((grid[:, None, :] - points[None]) ** 2).sum(-1)).min(1)
    return float(nearest.max())
