"""The files logged with each trial run: spec JSON, its small arrays, anchor map and e(p) map."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from analysis.plots import plot_anchor_map, plot_deviation_map
from core.regions import region_bounds
from workers.spec import TrialResult


def write_trial_artifacts(result: TrialResult, folder: Path) -> None:
    """spec.json always; arrays.npz and anchor_map.png when the worker returned arrays;
    deviation_map.png for trials that probed."""
    (folder / "spec.json").write_text(json.dumps(result.spec.model_dump(mode="json"), indent=2))
    if not result.artifacts:
        return
    spec, a = result.spec, result.artifacts
    np.savez_compressed(folder / "arrays.npz", **a)
    regions = [region_bounds(i, spec.d) for i in (1, 2, 3)]
    title = f"{spec.method} N={spec.N} K={spec.K} {spec.layout}"
    plot_anchor_map(a, folder / "anchor_map.png", regions, title)
    if len(a.get("deviation", ())):
        title = f"e(p) at {len(a['deviation'])} probes, k={spec.k}"
        path = folder / "deviation_map.png"
        plot_deviation_map(
            a["probe_points"], a["deviation"], path, a.get("boundary"), regions, title
        )
