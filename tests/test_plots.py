"""Figures: every plot writes a readable, non-blank PNG of a plausible shape."""

import numpy as np
import pytest
from matplotlib.image import imread

from analysis.figures import layouts_figure
from analysis.fit import fit_tradeoff
from analysis.kstar import k_star_per_budget
from analysis.plots import (
    plot_anchor_map,
    plot_deviation_map,
    plot_kstar_vs_n,
    plot_layouts,
    plot_success_vs_k,
)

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
    _png(plot_anchor_map(arrays, tmp_path / "anchors.png", REGIONS_2D, title="a trial"))
    _png(plot_anchor_map({"anchors": rng.random((4, d))}, tmp_path / "only_anchors.png"))


def test_docs_layouts_figure_has_every_layout(tmp_path):
    image = _png(layouts_figure(tmp_path / "layouts.png"))
    # Five layout panels side by side, then center_rect at K = 2 and 3.
    assert image.shape[1] > 5 * image.shape[0]
