"""Committed documentation figures: `python -m analysis.figures` rewrites docs/layouts.png."""

from __future__ import annotations

from pathlib import Path

from analysis.plots import plot_layouts
from core.layouts import LAYOUTS, layout
from core.regions import region_bounds


def layouts_figure(
    path: str | Path = "docs/layouts.png", K: int = 6, d: int = 2, few: tuple[int, ...] = (2, 3)
) -> Path:
    """Every layout at K anchors over the three regions S@1..S@3, then center_rect at the
    `few` small K (a diagonal, a triangle: both axes covered)."""
    points = {name: layout(name, K, d) for name in LAYOUTS}
    points |= {f"center_rect, K = {k}": layout("center_rect", k, d) for k in few}
    regions = [region_bounds(i, d) for i in (1, 2, 3)]
    return plot_layouts(points, regions, path, title=f"anchor layouts, d = {d}")


if __name__ == "__main__":
    print(layouts_figure())
