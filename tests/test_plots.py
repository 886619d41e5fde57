"""Figures: every plot writes a readable, non-blank PNG of a plausible shape; the report's
figures and its K* table read right (labels, scales, legends, resolution, rounding)."""

import re
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib import colormaps
from matplotlib.image import imread

from analysis.figures import layouts_figure
from analysis.fit import fit_tradeoff
from analysis.kstar import k_star_per_budget
from analysis.plots import (
    DPI,
    GAP_SCALE,
    integer_log_ticks,
    kstar_vs_n_figure,
    plot_anchor_map,
    plot_deviation_map,
    plot_kstar_vs_n,
    plot_layouts,
    plot_success_vs_k,
    regime_map_figure,
    success_vs_k_figure,
)
from orchestrator.engine.report import KSTAR_HEADERS, record, write_report
from orchestrator.engine.sweepfile import load_sweep

REGIONS_2D = [(np.full(2, 0.5 - h), np.full(2, 0.5 + h)) for h in (0.25, 0.354, 0.474)]


def _png(path) -> np.ndarray:
    image = imread(path)
    assert image.ndim == 3 and min(image.shape[:2]) > 100
    assert image[..., :3].std() > 0.05, "blank figure"
    return image


@pytest.fixture(scope="module")
def records():
    rng = np.random.default_rng(0)
    out = []
    for N in (50, 100, 200, 400):
        peak = 2 * np.sqrt(N)
        for K in (0, 1, 2, 4, 8, 16, 32, 64):
            for s in range(4):
                value = 0.9 - 0.05 * np.log(max(K, 1) / peak) ** 2 - (0.3 if K == 0 else 0)
                out.append(
                    {"N": N, "K": K, "seed": s, "S_mean": value + 0.01 * rng.standard_normal()}
                )
    return out


def test_success_and_k_star_plots(tmp_path, records):
    per_n = k_star_per_budget(records, n_boot=100)
    _png(plot_success_vs_k(per_n, tmp_path / "success.png"))
    fit = fit_tradeoff(records, d=2)
    _png(plot_kstar_vs_n(per_n, tmp_path / "sub" / "kstar.png", d=2, fit=fit))


@pytest.mark.parametrize("d", [1, 2, 3])
def test_layout_map(tmp_path, d):
    rng = np.random.default_rng(d)
    layouts = {"a": rng.random((6, d)), "b": rng.random((3, d))}
    regions = [(np.full(d, 0.5 - h), np.full(d, 0.5 + h)) for h in (0.2, 0.3, 0.45)]
    image = _png(plot_layouts(layouts, regions, tmp_path / "layouts.png"))
    assert image.shape[1] > image.shape[0]


def test_deviation_map(tmp_path):
    rng = np.random.default_rng(0)
    probes = rng.random((40, 2))
    deviation = np.linalg.norm(probes - 0.5, axis=1)
    boundary = probes[np.argsort(-deviation)[:5]]
    path = plot_deviation_map(
        probes,
        deviation,
        tmp_path / "e.png",
        boundary=boundary,
        regions=REGIONS_2D,
    )
    _png(path)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_anchor_map(tmp_path, d):
    rng = np.random.default_rng(d)
    arrays = {
        "anchors": rng.random((4, d)),
        "repeats": np.array([3, 1, 2, 5]),
        "probe_points": rng.random((12, d)),
        "boundary": rng.random((3, d)),
        "expansion_points": rng.random((6, d)),
    }
    image = _png(plot_anchor_map(arrays, tmp_path / "anchors.png", REGIONS_2D, title="a trial"))
    # 3.4 inches at DPI (the report's resolution), not 72 dpi's 244 px.
    assert DPI >= 120 and image.shape[:2] == (round(3.4 * DPI),) * 2
    _png(plot_anchor_map({"anchors": rng.random((4, d))}, tmp_path / "only_anchors.png"))


def test_docs_layouts_figure_has_every_layout(tmp_path):
    image = _png(layouts_figure(tmp_path / "layouts.png"))
    # Five layout panels side by side, then center_rect at K = 2 and 3.
    assert image.shape[1] > 5 * image.shape[0]


def _labels(ticks) -> list[str]:
    return [t.get_text() for t in ticks]


def test_integer_log_ticks_label_short_and_long_spans():
    assert integer_log_ticks(1, 64) == [1, 2, 3, 5, 10, 20, 30, 50]
    assert integer_log_ticks(1, 1000) == [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000]
    # Too short for three 1-2-3-5 values: evenly spaced integers, widening the axis to them.
    assert integer_log_ticks(9.2, 23) == [8, 12, 16, 20, 24]
    assert integer_log_ticks(4, 6) == [4, 5, 6]
    assert integer_log_ticks(11.3, 12.4) == [11, 12, 13]
    assert integer_log_ticks(0.4, 2.5) == [1, 2, 3]  # K never below 1


def test_success_vs_k_names_every_line_and_labels_k_as_integers(records):
    per_n = k_star_per_budget(records, n_boot=50)
    fig = success_vs_k_figure(per_n)
    (ax,) = fig.axes
    assert fig.dpi >= 120
    # K runs 1..64: eight integer labels, not one 10^1.
    assert _labels(ax.get_xticklabels()) == ["1", "2", "3", "5", "10", "20", "30", "50"]
    assert not any(_labels(ax.get_xticklabels(minor=True)))
    legend = _labels(ax.get_legend().get_texts())
    for ks in per_n:
        assert f"N = {ks.N}: K* (best K >= 1, star) = {ks.k_best} [" in " ".join(legend)
        assert f"N = {ks.N}: smoothed K* = {ks.k_smooth:.3g}" in legend
        assert f"N = {ks.N}: diverse (K = 0) = {ks.baseline:.3f}" in legend


def test_kstar_vs_n_caps_the_fit_at_n_and_labels_its_axes(records):
    per_n = k_star_per_budget(records, n_boot=50)
    # A fit whose K* is twice the budget: drawn at N, and the legend says it is capped.
    fit = SimpleNamespace(k_star=lambda n: 2.0 * np.asarray(n, float), r2=0.5)
    (ax,) = kstar_vs_n_figure(per_n, d=2, fit=fit).axes
    (line,) = [li for li in ax.get_lines() if li.get_label().startswith("fitted trade-off")]
    assert line.get_label() == "fitted trade-off (R² 0.50) capped at N"
    assert np.allclose(line.get_ydata(), line.get_xdata())
    y = _labels(ax.get_yticklabels())
    assert len(y) >= 3 and all(t.isdigit() for t in y), y
    assert _labels(ax.get_xticklabels()) == ["50", "100", "200", "400"]
    legend = _labels(ax.get_legend().get_texts())
    assert "theory slope d/(d+2) = 0.50" in legend and "argmax K" in legend


def test_the_gap_map_has_a_fixed_symmetric_scale_and_paints_ties_neutral():
    value = np.array([[-0.03, 0.12], [np.nan, 0.05]])
    interval = (value - 0.02, value + 0.02)
    tie = np.array([[True, False], [False, True]])
    fig = regime_map_figure(value, interval, ["a", "b"], [12, 24], "gap", True, neutral=tie)
    image = fig.axes[0].get_images()[0]
    assert fig.dpi >= 120 and image.get_clim() == (-GAP_SCALE, GAP_SCALE)
    # The tie of -0.03 takes the scale's centre, the near-white of RdBu, not a deep red.
    shown = image.get_array()
    assert shown[0, 0] == 0 and shown[1, 1] == 0 and shown[0, 1] == pytest.approx(0.12)
    centre = np.array(colormaps["RdBu"](0.5))
    assert np.allclose(image.to_rgba(shown)[0, 0], centre)
    # A gap past GAP_SCALE widens the scale to itself, still symmetric.
    wide = regime_map_figure(value * 5, interval, ["a", "b"], [12, 24], "gap", True)
    assert wide.axes[0].get_images()[0].get_clim() == pytest.approx((-0.6, 0.6))


def test_the_k_star_table_names_k_star_and_the_best_overall_and_caps_the_fit(tmp_path):
    """The shape of `sweeps/default.yaml` (N = 12, 24; K up to 12): success from eq. (4) with a
    fitted K* of 15.7 at N = 12, and a diverse baseline ahead of every anchor count."""
    path = tmp_path / "default_like.yaml"
    path.write_text(
        "base: surrogate\nset:\n  method: anchor\n  layout: center_rect\n"
        "axes:\n  N: [12, 24]\n  K: [0, 1, 2, 4, 6, 12]\nseeds: 3\n"
    )
    sweep = load_sweep(path)
    records = []
    for spec in sweep.specs:
        rng = np.random.default_rng([spec.seed, spec.K, spec.N])
        mean = (
            0.854 if spec.K == 0 else 0.9 - 0.1 * np.sqrt(spec.K / spec.N) - 0.462 / np.sqrt(spec.K)
        )
        s = float(mean + 0.005 * rng.standard_normal())
        records.append(record(spec, {"S_1": s, "S_2": s, "S_3": s, "S_mean": s}))
    report = write_report(sweep, records, tmp_path / "out")
    table = report.markdown.split("## K* per budget")[1].split("\n\n")[2].splitlines()
    header = [c.strip() for c in table[0].strip("|").split("|")]
    assert header[: len(KSTAR_HEADERS)] == list(KSTAR_HEADERS)
    assert "K* = best K >= 1 [95% CI]" in header and "best overall (K=0 counted)" in header
    rows = [
        dict(zip(header, (c.strip() for c in line.strip("|").split("|")))) for line in table[2:]
    ]
    at_12 = next(r for r in rows if r["N"] == "12")
    assert at_12["K* = best K >= 1 [95% CI]"].startswith("12 [")
    assert at_12["best overall (K=0 counted)"] == "K = 0 (diverse)"
    assert at_12["fitted K* (<= N)"].startswith("12 (capped: fit 15.")
    assert float(report.kstar_rows[0]["fitted_K"]) > 12  # kstar.csv keeps the fit's value
    # Every number shown carries at most three decimals; the records keep theirs.
    assert not re.search(r"\d\.\d{4,}", "\n".join(table))
    assert any(len(repr(r["S_mean"])) > 8 for r in report.records)
    assert (tmp_path / "out" / "regime_map_gap.png").is_file()
