"""PNG figures: success vs K per budget, K* vs N, layout maps over the regions, each trial's
anchor and e(p) maps, and the regime map's heatmaps.

Figures are built with matplotlib's object API on the Agg canvas, so importing this module never
touches the global pyplot backend of the process that imports it. Inputs are plain arrays and the
records of analysis.kstar / analysis.fit; every plot_* function writes `path` and returns it, and
the report's figures have a *_figure builder that returns the Figure (what the tests read).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.ticker import MaxNLocator, NullFormatter

from analysis.fit import TradeoffFit, loglog_slope, slope_text, theory_slope
from analysis.kstar import KStar
from core.stats import Z_95

Box = tuple[np.ndarray, np.ndarray]
"""A region's lower and upper corner, each (d,), in unit coordinates."""
NO_VALUE_TEXT = "-"
"""A heatmap cell with nothing to show."""
DPI = 120
"""Every figure's resolution, the trial maps' included."""
GAP_SCALE = 0.25
"""The gap heatmap's least colour limit (± success): a scale fitted to small gaps would paint a
tie of -0.03 as deeply as a loss of 0.3."""
NICE_STEPS = (1, 2, 3, 5)
"""Tick values per decade on a log axis of counts (K, N): 1, 2, 3, 5, 10, 20, ..."""


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    return path


def integer_log_ticks(lo: float, hi: float, most: int = 10) -> list[int]:
    """Integer ticks for a log axis spanning [lo, hi]: the 1-2-3-5 values inside, thinned to
    1-2-5 and then to powers of ten while more than `most`; a span too short for three of them
    (10 to 23 holds only 10 and 20) takes evenly spaced integers instead, the outer ones just
    past the span where it holds fewer (the axis then widens to them)."""
    lo, hi = max(1.0, float(lo)), max(1.0, float(hi))
    decades = range(int(np.floor(np.log10(lo))), int(np.ceil(np.log10(hi))) + 1)
    for steps in (NICE_STEPS, (1, 2, 5), (1,)):
        ticks = [s * 10**e for e in decades for s in steps if lo <= s * 10**e <= hi]
        if len(ticks) <= most:
            break
    if len(ticks) < 3:
        even = MaxNLocator(nbins=4, integer=True).tick_values(lo, hi)
        ticks = sorted({int(round(t)) for t in even if t >= 1})
    return ticks


def _integer_axis(axis, lo: float, hi: float) -> None:
    """Integer tick labels from integer_log_ticks on a log axis, no minor labels."""
    ticks = integer_log_ticks(lo, hi)
    axis.set_ticks(ticks, [str(t) for t in ticks])
    axis.set_minor_formatter(NullFormatter())


def success_vs_k_figure(kstars: Sequence[KStar], title: str = "") -> Figure:
    """One curve per N: mean metric vs K (log axis, integer ticks) with 95 % intervals over seeds,
    K* (argmax) as a star, the smoothed K* as a dashed line and the K = 0 diverse baseline as a
    dotted one, every line named in the legend with its value."""
    fig = Figure(figsize=(7, 4.5), dpi=DPI)
    ax = fig.add_subplot()
    for i, ks in enumerate(kstars):
        color = f"C{i % 10}"
        half = Z_95 * np.nan_to_num(ks.stderr)
        ax.errorbar(
            ks.K_values,
            ks.mean,
            yerr=half,
            color=color,
            marker="o",
            ms=3,
            capsize=2,
            label=f"N = {ks.N}: K* (best K >= 1, star) = {ks.k_best} [{ks.ci[0]:g}, {ks.ci[1]:g}]",
        )
        best = ks.mean[ks.K_values == ks.k_best][0]
        ax.plot([ks.k_best], [best], marker="*", ms=14, color=color, mec="black")
        ax.axvline(
            ks.k_smooth, color=color, ls="--", lw=0.8,
            label=f"N = {ks.N}: smoothed K* = {ks.k_smooth:.3g}",
        )  # fmt: skip
        if np.isfinite(ks.baseline):
            ax.axhline(
                ks.baseline, color=color, ls=":", lw=1,
                label=f"N = {ks.N}: diverse (K = 0) = {ks.baseline:.3f}",
            )  # fmt: skip
    ax.set_xscale("log")
    if kstars:
        ks_all = np.concatenate([ks.K_values for ks in kstars])
        _integer_axis(ax.xaxis, ks_all.min(), ks_all.max())
    ax.set_xlabel("K (distinct anchor conditions)")
    ax.set_ylabel(kstars[0].metric if kstars else "")
    metric = kstars[0].metric if kstars else "success"
    ax.set_title(title or f"{metric} vs K (dotted: diverse baseline, dashed: smoothed K*)")
    ax.legend(fontsize=7)
    return fig


def plot_success_vs_k(kstars: Sequence[KStar], path: str | Path, title: str = "") -> Path:
    """success_vs_k_figure, written to `path`."""
    return _save(success_vs_k_figure(kstars, title), path)


def kstar_vs_n_figure(
    kstars: Sequence[KStar], d: int, fit: TradeoffFit | None = None, title: str = ""
) -> Figure:
    """Empirical K*(N) (smoothed, with bootstrap intervals) on log-log axes with integer ticks,
    the fitted trade-off's predicted K*(N) capped at N (no more anchors than demonstrations), and
    the theory's slope d/(d+2) drawn through the empirical points' centre."""
    N = np.array([k.N for k in kstars], float)
    K = np.array([k.k_smooth for k in kstars])
    lo = np.array([k.ci_smooth[0] for k in kstars])
    hi = np.array([k.ci_smooth[1] for k in kstars])
    fig = Figure(figsize=(6, 4.5), dpi=DPI)
    ax = fig.add_subplot()
    slope, se = loglog_slope(N, K)
    ax.errorbar(
        N,
        K,
        yerr=[np.clip(K - lo, 0, None), np.clip(hi - K, 0, None)],
        fmt="o",
        color="C0",
        capsize=3,
        label=f"empirical K*, slope {slope_text(slope, se)}",
    )
    ax.plot(N, [k.k_best for k in kstars], "x", color="C0", alpha=0.6, label="argmax K")
    grid = np.geomspace(N.min(), N.max(), 50)
    if fit is not None and np.isfinite(fit.k_star(grid)).all():
        fitted = fit.k_star(grid)
        capped = " capped at N" if (fitted > grid).any() else ""
        ax.plot(
            grid, np.minimum(fitted, grid), color="C1",
            label=f"fitted trade-off (R² {fit.r2:.2f}){capped}",
        )  # fmt: skip
    centre = np.exp(np.mean(np.log(K)))
    ref = theory_slope(d)
    ax.plot(
        grid,
        centre * (grid / np.exp(np.mean(np.log(N)))) ** ref,
        "k--",
        label=f"theory slope d/(d+2) = {ref:.2f}",
    )
    ax.set_xscale("log")
    ax.set_yscale("log")
    # Plain numbers at the budgets themselves read better than 10^x ticks over one decade.
    ax.set_xticks(N, [f"{n:g}" for n in N])
    ax.xaxis.set_minor_formatter(NullFormatter())
    _integer_axis(ax.yaxis, *ax.get_ylim())
    ax.set_xlabel("N (budget)")
    ax.set_ylabel("K*")
    ax.set_title(title or f"K* vs N (d = {d})")
    ax.legend(fontsize=8)
    return fig


def plot_kstar_vs_n(
    kstars: Sequence[KStar],
    path: str | Path,
    d: int,
    fit: TradeoffFit | None = None,
    title: str = "",
) -> Path:
    """kstar_vs_n_figure, written to `path`."""
    return _save(kstar_vs_n_figure(kstars, d, fit, title), path)


def _draw_regions(ax, regions: Sequence[Box]) -> None:
    for i, (lo, hi) in enumerate(regions, start=1):
        width = hi[0] - lo[0]
        height = (hi[1] - lo[1]) if len(lo) > 1 else 1.0
        y0 = lo[1] if len(lo) > 1 else 0.0
        ax.add_patch(Rectangle((lo[0], y0), width, height, fill=False, ls="--", lw=0.8, ec="gray"))
        ax.annotate(f"S@{i}", (lo[0] + 0.01, y0 + height - 0.05), fontsize=7, color="gray")


def _unit_axes(ax, title: str) -> None:
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.set_xticks([0, 0.5, 1])
    ax.set_yticks([0, 0.5, 1])


def _xy(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First two coordinates (d = 1 plots at height 0.5)."""
    points = np.asarray(points, dtype=float).reshape(len(points), -1)
    return points[:, 0], (points[:, 1] if points.shape[1] > 1 else np.full(len(points), 0.5))


def plot_layouts(
    layouts: Mapping[str, np.ndarray], regions: Sequence[Box], path: str | Path, title: str = ""
) -> Path:
    """One panel per layout: its (K, d) anchors over the regions S@1..S@3 (first two axes)."""
    fig = Figure(figsize=(3 * len(layouts), 3.3))
    for j, (name, points) in enumerate(layouts.items()):
        ax = fig.add_subplot(1, len(layouts), j + 1)
        _draw_regions(ax, regions)
        x, y = _xy(points)
        ax.scatter(x, y, s=30, color="C3", zorder=3)
        _unit_axes(ax, name if "K =" in name else f"{name} (K = {len(points)})")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def _trial_axes(title: str, regions: Sequence[Box]):
    """Small fixed axes over the unit workspace, the regions dashed. The driver draws two maps
    per trial, so these skip what costs time in the report's figures: no automatic layout, no
    tight bounding box."""
    fig = Figure(figsize=(3.4, 3.4), dpi=DPI)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.12, 0.1, 0.84, 0.8))
    ax.set(xlim=(0, 1), ylim=(0, 1), aspect="equal")
    ax.set_title(title, fontsize=8)
    for lo, hi in regions:
        y0, h = (lo[1], hi[1] - lo[1]) if len(lo) > 1 else (0.0, 1.0)
        ax.add_patch(Rectangle((lo[0], y0), hi[0] - lo[0], h, fill=False, ls="--", ec="0.7"))
    return fig, ax


def _save_trial_map(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def plot_anchor_map(
    arrays: Mapping[str, np.ndarray], path: str | Path, regions: Sequence[Box] = (), title: str = ""
) -> Path:
    """One trial's anchors sized by their repeats n_i, its probes, mined boundary and expansion
    points, from its arrays (anchors, repeats, probe_points, boundary, expansion_points; each
    optional)."""
    fig, ax = _trial_axes(title, regions)
    layers = (
        ("probe_points", {"s": 8, "c": "0.55", "label": "probes"}),
        ("expansion_points", {"s": 10, "c": "tab:orange", "marker": "x", "label": "expansion"}),
        ("boundary", {"s": 45, "facecolors": "none", "edgecolors": "tab:red", "label": "boundary"}),
    )
    for key, style in layers:
        if len(arrays.get(key, ())):
            ax.scatter(*_xy(arrays[key]), **style)
    if len(arrays.get("anchors", ())):
        n_i = np.asarray(arrays.get("repeats", np.ones(len(arrays["anchors"]))), dtype=float)
        ax.scatter(
            *_xy(arrays["anchors"]), s=15 + 4 * n_i, c="tab:blue", label="anchors (size n_i)"
        )
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6, loc="upper right")
    return _save_trial_map(fig, path)


def plot_deviation_map(
    probe_points: np.ndarray,
    deviation: np.ndarray,
    path: str | Path,
    boundary: np.ndarray | None = None,
    regions: Sequence[Box] = (),
    title: str = "teacher-forced deviation e(p)",
) -> Path:
    """e(p) at the (N_probe, d) probes as colour, the mined boundary circled."""
    fig, ax = _trial_axes(title, regions)
    dots = ax.scatter(*_xy(probe_points), c=deviation, cmap="viridis", s=18)
    if boundary is not None and len(boundary):
        ax.scatter(*_xy(boundary), s=60, facecolors="none", edgecolors="tab:red")
    fig.colorbar(dots, ax=ax, shrink=0.7)
    return _save_trial_map(fig, path)


def regime_map_figure(
    value: np.ndarray,
    interval: tuple[np.ndarray, np.ndarray],
    rows: Sequence[str],
    budgets: Sequence[int],
    title: str,
    diverging: bool = False,
    notes: np.ndarray | None = None,
    neutral: np.ndarray | None = None,
) -> Figure:
    """A heatmap over (regimes, budgets): value (r, c) as colour, each cell annotated with its value
    and its interval (lo, hi), each (r, c), and a line of `notes` (r, c) where it is not empty; NaN
    cells grey and '-'. diverging: a red-blue scale centred on 0 (a gap, blue where anchors win)
    fixed symmetric at ± max(GAP_SCALE, the largest |value|), its `neutral` (r, c) cells (ties)
    painted the centre's colour whatever their value; else viridis from 0 (a fraction)."""
    value = np.asarray(value, dtype=float)
    lo, hi = (np.asarray(x, dtype=float) for x in interval)
    finite = value[np.isfinite(value)]
    top = float(np.abs(finite).max()) if len(finite) else 0.0
    top = max(top, GAP_SCALE) if diverging else (top if top > 0 else 1.0)
    shown = value.copy()
    if neutral is not None:
        shown[np.asarray(neutral, dtype=bool) & np.isfinite(value)] = 0.0
    cmap = colormaps["RdBu" if diverging else "viridis"].with_extremes(bad="0.85")
    fig = Figure(figsize=(2.0 + 1.4 * len(budgets), 1.2 + 0.6 * len(rows)), dpi=DPI)
    ax = fig.add_subplot()
    image = ax.imshow(
        np.ma.masked_invalid(shown),
        cmap=cmap,
        vmin=-top if diverging else 0.0,
        vmax=top,
        aspect="auto",
    )
    # A gap reads in hundredths of success; a fraction K*/N can be well below 0.01.
    spec = "+.2f" if diverging else ".2g"
    for i, j in np.ndindex(value.shape):
        text = NO_VALUE_TEXT
        if np.isfinite(value[i, j]):
            text = f"{value[i, j]:{spec}}\n[{lo[i, j]:{spec}}, {hi[i, j]:{spec}}]"
        if notes is not None and notes[i, j]:
            text += f"\n{notes[i, j]}"
        # A pale box keeps the text readable on the dark ends of either scale.
        ax.text(j, i, text, ha="center", va="center", fontsize=7,
                bbox={"facecolor": "white", "alpha": 0.6, "lw": 0, "pad": 1})  # fmt: skip
    ax.set_xticks(range(len(budgets)), [str(n) for n in budgets])
    ax.set_yticks(range(len(rows)), list(rows), fontsize=7)
    ax.set_xlabel("N (budget)")
    ax.set_title(title, fontsize=9)
    fig.colorbar(image, ax=ax, shrink=0.8)
    return fig


def plot_regime_map(
    value: np.ndarray,
    interval: tuple[np.ndarray, np.ndarray],
    rows: Sequence[str],
    budgets: Sequence[int],
    path: str | Path,
    title: str,
    diverging: bool = False,
    notes: np.ndarray | None = None,
    neutral: np.ndarray | None = None,
) -> Path:
    """regime_map_figure, written to `path`."""
    return _save(
        regime_map_figure(value, interval, rows, budgets, title, diverging, notes, neutral), path
    )


def plot_beside_paper(
    labels: Sequence[str],
    sim: tuple[np.ndarray, np.ndarray, np.ndarray],
    paper: np.ndarray,
    path: str | Path,
    title: str,
) -> Path:
    """Bars of the sim's success in % (value, lo, hi: its 95 % interval as error bars) beside
    the paper's for each label; a NaN draws no bar (no paper number, or no sim trials)."""
    value, lo, hi = (np.asarray(x, dtype=float) for x in sim)
    paper = np.asarray(paper, dtype=float)
    x = np.arange(len(labels))
    fig = Figure(figsize=(1.5 + 0.9 * len(labels), 4.0))
    ax = fig.add_subplot()
    err = np.nan_to_num([np.clip(value - lo, 0, None), np.clip(hi - value, 0, None)])
    ax.bar(x - 0.2, value, 0.4, yerr=err, capsize=3, color="C0", label="sim [95 % CI]")
    ax.bar(x + 0.2, paper, 0.4, color="0.7", hatch="//", label="paper (real robot)")
    ax.set_xticks(x, list(labels), fontsize=7, rotation=30, ha="right")
    ax.set_ylim(0, 100)
    ax.set_ylabel("success (%)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    return _save(fig, path)
