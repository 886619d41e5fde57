"""The files logged with each trial run: spec JSON, its small arrays, anchor map and e(p) map.

The maps are drawn lean (small figure, fixed axes, no tight bounding box): the driver draws two
per trial, so at ~75 ms a map they stay well below a trial's logging cost, where the report's
figures (analysis.plots) take ~0.3 s each.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from core.regions import region_bounds
from workers.spec import TrialResult


def _xy(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit-workspace points as plot coordinates: the first two axes, or (x, 0.5) for d = 1."""
    points = np.asarray(points, dtype=float).reshape(len(points), -1)
    y = points[:, 1] if points.shape[1] > 1 else np.full(len(points), 0.5)
    return points[:, 0], y


def _axes(title: str, d: int):
    # A bare Figure (no pyplot) keeps no global state in the driver.
    fig = Figure(figsize=(3.4, 3.4), dpi=72)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.12, 0.1, 0.84, 0.8))
    ax.set(xlim=(0, 1), ylim=(0, 1), aspect="equal")
    ax.set_title(title, fontsize=8)
    for i in (1, 2, 3):
        lo, hi = region_bounds(i, d)
        y0, h = (lo[1], hi[1] - lo[1]) if d > 1 else (0.0, 1.0)
        ax.add_patch(Rectangle((lo[0], y0), hi[0] - lo[0], h, fill=False, ls="--", ec="0.7"))
    return fig, ax


def anchor_map(result: TrialResult, path: Path) -> None:
    """Anchors sized by their repeats n_i, probes, mined boundary and expansion points."""
    spec, a = result.spec, result.artifacts
    fig, ax = _axes(f"{spec.method} N={spec.N} K={spec.K} {spec.layout}", spec.d)
    layers = (
        ("probe_points", {"s": 8, "c": "0.55", "label": "probes"}),
        ("expansion_points", {"s": 10, "c": "tab:orange", "marker": "x", "label": "expansion"}),
        ("boundary", {"s": 45, "facecolors": "none", "edgecolors": "tab:red", "label": "boundary"}),
    )
    for key, style in layers:
        if len(a.get(key, ())):
            ax.scatter(*_xy(a[key]), **style)
    if len(a.get("anchors", ())):
        n_i = np.asarray(a.get("repeats", np.ones(len(a["anchors"]))), dtype=float)
        ax.scatter(*_xy(a["anchors"]), s=15 + 4 * n_i, c="tab:blue", label="anchors (size n_i)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6, loc="upper right")
    fig.savefig(path)


def deviation_map(result: TrialResult, path: Path) -> None:
    """e(p) as colour at every probe, mined boundary circled."""
    spec, a = result.spec, result.artifacts
    fig, ax = _axes(f"e(p) at {len(a['deviation'])} probes, k={spec.k}", spec.d)
    dots = ax.scatter(*_xy(a["probe_points"]), c=a["deviation"], cmap="viridis", s=18)
    if len(a.get("boundary", ())):
        ax.scatter(*_xy(a["boundary"]), s=60, facecolors="none", edgecolors="tab:red")
    fig.colorbar(dots, ax=ax, shrink=0.7)
    fig.savefig(path)


def write_trial_artifacts(result: TrialResult, folder: Path) -> None:
    """spec.json always; arrays.npz and anchor_map.png when the worker returned arrays;
    deviation_map.png for trials that probed."""
    (folder / "spec.json").write_text(json.dumps(result.spec.model_dump(mode="json"), indent=2))
    if not result.artifacts:
        return
    np.savez_compressed(folder / "arrays.npz", **result.artifacts)
    anchor_map(result, folder / "anchor_map.png")
    if len(result.artifacts.get("deviation", ())):
        deviation_map(result, folder / "deviation_map.png")
