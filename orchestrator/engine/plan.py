"""The planner behind `make plan N=120 [FROM=<sweep>] [REGIME=<label>]`: what a team takes to the
real robot.

`main(N, from_sweep, reports_dir, regime)` returns a Markdown plan: the recommended K, the
N_A / N_probe / N_bd split, k, the layout, and every anchor's coordinates in metres with its
repeats.

Where the numbers come from:
- K: where the sweep has trials with locality metrics (its anchor trials' evaluation failures
  against distance from the data, else the ACA trials' teacher-forced error), the pilot fit
  (analysis.locality: a from their intercepts against sqrt(K / N_A), L from their slopes, c from
  the plan's layout) gives the bound's integer optimum at N_A; those trials must be of one regime
  (analysis.regimes; `regime` picks one of several). Otherwise, or where that fit is degenerate,
  the sweep's fitted trade-off (analysis.fit, eq. 4 on S_mean against the anchor budget N_A, the
  N of the bound's sqrt(K / N) term) gives K*(N_A), and K is the better of floor / ceil under the
  fitted model; when the fit has no interior optimum (a or b <= 0), the sweep's empirical K* at
  the nearest budget. Without a sweep, the bound with stated defaults (L = sigma = C = 1,
  c = 1/2, d = 2), i.e. K* = sqrt(N_A) / 2 at d = 2.
- split: the sweep's best N_A / N fraction among ACA trials when it varied N_A, else the default
  70 / 20 / 10 % (TrialSpec's own default), with k = N_probe // 3.
- layout: the sweep's best layout (mean S_mean) when it compared layouts, else `spread`, the
  quasi-uniform cover that minimises the fill distance in the bound's K^(-1/d) term.

Records: a sweep's results.jsonl (one JSON object a line: the spec's flat fields and the trial's
metrics, i.e. {**spec.flat_params(), **metrics}), read from `<reports_dir>/<sweep name>/`
(`reports/` unless `--reports-dir` says otherwise), or a .json / .jsonl file given directly.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from analysis.fit import TradeoffFit, cell_means, fit_tradeoff
from analysis.kstar import k_star_per_budget
from analysis.locality import LocalityFit, fit_locality, pilot_trials, predicted_k_star
from analysis.regimes import regime_label
from analysis.theory import best_integer_k, k_star, uniform_allocation
from core.workspace import to_world
from orchestrator.engine.sweepfile import REGIME_DEFAULTS, load_sweep
from workers.allocate import anchor_points

DEFAULT_SPLIT = (0.7, 0.2, 0.1)
"""N_A, N_probe, N_bd fractions of N without evidence (TrialSpec's ACA default)."""
DEFAULT_BOUND = {"L": 1.0, "sigma": 1.0, "C": 1.0, "c": 0.5}
"""Constants of eq. (1) used without a sweep."""
DEFAULT_LAYOUT = "spread"
DEFAULT_D = 2


@dataclass(frozen=True)
class Plan:
    """A recommended allocation. anchors_m: (K, d) in metres (and radians); repeats: (K,)."""

    N: int
    K: int
    K_star: float
    N_A: int
    N_probe: int
    N_bd: int
    k: int
    layout: str
    d: int
    anchors_m: np.ndarray
    repeats: np.ndarray
    source: str
    measured: str = ""
    """What the sweep measured against the recommendation (diverse sampling ahead), if anything."""

    def to_dict(self) -> dict[str, object]:
        """The plan as JSON-ready values: every field, numpy's as Python's (the anchors as
        [K, d] lists)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return {
            k: v.tolist() if isinstance(v, np.ndarray | np.generic) else v
            for k, v in values.items()
        }

    def to_markdown(self) -> str:
        axes = ["x (m)", "y (m)", "yaw (rad)"][: self.d]
        lines = [
            f"# Plan for N = {self.N}",
            "",
            f"- K = {self.K} anchors (continuous K* = {self.K_star:.2f}), "
            f"layout `{self.layout}`, d = {self.d}",
            f"- split: N_A = {self.N_A}, N_probe = {self.N_probe}, N_bd = {self.N_bd}, "
            f"k = {self.k}",
            f"- source: {self.source}",
            *([f"- measured: {self.measured}"] if self.measured else []),
            "",
            "| anchor | " + " | ".join(axes) + " | repeats |",
            "| --- | " + " | ".join("---" for _ in axes) + " | --- |",
        ]
        for i, (p, n) in enumerate(zip(self.anchors_m, self.repeats, strict=True)):
            lines.append(f"| {i} | " + " | ".join(f"{v:.4f}" for v in p) + f" | {n} |")
        return "\n".join(lines) + "\n"


def load_records(from_sweep: str, reports_dir: Path = Path("reports")) -> list[dict]:
    """A finished sweep's records, from a .json/.jsonl file or <reports_dir>/<name>/results.jsonl.

    <name> is the name a sweep file declares (where `sweep` wrote its report), else the
    argument's stem: `anchor_count`, `sweeps/anchor_count.yaml` and a missing file all work.
    """
    path = Path(from_sweep)
    if path.suffix not in (".json", ".jsonl") or not path.is_file():
        is_sweep_file = path.suffix in (".yaml", ".yml") and path.is_file()
        name = load_sweep(path).name if is_sweep_file else path.stem
        path = reports_dir / name / "results.jsonl"
    if not path.is_file():
        raise ValueError(
            f"--from: no results for {from_sweep!r} at {path}; "
            "run the sweep first or pass a results .jsonl file"
        )
    text = path.read_text()
    if path.suffix == ".json":
        return list(json.loads(text))
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def _best_by(records: list[Mapping], key: str, metric: str = "S_mean") -> tuple[object, int]:
    """(value of `key` with the best mean metric, number of distinct values of `key`)."""
    groups: dict[object, list[float]] = {}
    for r in records:
        if key in r and metric in r:
            groups.setdefault(r[key], []).append(float(r[metric]))
    if not groups:
        return None, 0
    return max(groups, key=lambda v: np.mean(groups[v])), len(groups)


def _split(N: int, records: list[Mapping]) -> tuple[int, int, int, str]:
    aca = [dict(r, frac=round(r["N_A"] / r["N"], 2)) for r in records if r.get("method") == "aca"]
    frac, count = _best_by(aca, "frac")
    if count >= 2:
        n_a = round(frac * N)
        rest = N - n_a
        return n_a, rest - rest // 3, rest // 3, f"best measured N_A / N = {frac}"
    n_probe, n_bd = max(1, round(DEFAULT_SPLIT[1] * N)), round(DEFAULT_SPLIT[2] * N)
    return N - n_probe - n_bd, n_probe, n_bd, "default 70/20/10 split"


def _k_from_fit(
    N: int, N_A: int, fit: TradeoffFit, records: list[Mapping]
) -> tuple[int, float, str]:
    """K from the fit at the anchor budget N_A, else the empirical K* at the budget nearest N."""
    ks = float(fit.k_star(N_A))
    if np.isfinite(ks):
        candidates = np.unique(np.clip([np.floor(ks), np.ceil(ks)], 1, N_A)).astype(int)
        scores = fit.predict(N_A, candidates) * (1 if fit.higher_is_better else -1)
        a, b = fit.stderr[1:]
        note = f"fitted a = {fit.a:.3g} ± {a:.2g}, b = {fit.b:.3g} ± {b:.2g} (R² {fit.r2:.2f})"
        return int(candidates[np.argmax(scores)]), ks, note
    per_n = k_star_per_budget(records)
    nearest = min(per_n, key=lambda k: abs(np.log(k.N / N)))
    note = f"fit has no interior optimum; empirical K* at N = {nearest.N}"
    return int(np.clip(round(nearest.k_smooth), 1, N_A)), nearest.k_smooth, note


def _pilot_fit(layout: str, records: list[Mapping]) -> LocalityFit | None:
    """The fit of the records' pilot (analysis.locality.pilot_trials; c for the plan's layout);
    None without one."""
    pilot = pilot_trials(records)
    if not pilot:
        return None
    labels = sorted({regime_label(r, REGIME_DEFAULTS) for r in pilot})
    if len(labels) > 1:
        raise ValueError(
            f"--from: the trials with locality metrics span regimes {', '.join(labels)}; "
            "pass --regime with one of them"
        )
    return fit_locality(pilot, layout)


def _choose_k(
    N: int, N_A: int, d: int, layout: str, records: list[Mapping]
) -> tuple[int, float, str]:
    """(K, continuous K*, where they came from): the pilot's locality fit where the sweep has a
    usable one, else the sweep's fit when it has enough (N, K) cells, else the stated defaults."""
    pilot = _pilot_fit(layout, records)
    K = predicted_k_star(N_A, pilot) if pilot is not None else None
    if K is not None:
        note = f"{pilot.origin()}: {pilot.text()}"
        return K, pilot.k_star(N_A), f"{note}; the bound's integer optimum at N_A"
    prefix = "" if pilot is None else f"{pilot.origin()} degenerate ({pilot.why}); "
    budget_key = "N_A" if records and "N_A" in records[0] else "N"
    if len(cell_means(records, "S_mean", budget_key)[0]) >= 4:
        fit = fit_tradeoff(records, d, budget_key=budget_key)
        K, ks, note = _k_from_fit(N, N_A, fit, records)
        return K, ks, f"{prefix}sweep ({len(records)} trials): {note}"
    K = best_integer_k(N_A, d=d, K_max=N_A, **DEFAULT_BOUND)
    ks = float(k_star(N_A, d=d, **DEFAULT_BOUND))
    why = "no sweep" if not records else "too few (N, K) cells in the sweep to fit"
    return K, ks, f"{prefix}{why}: stated defaults {DEFAULT_BOUND} at N_A"


def _diverse_ahead(N: int, records: list[Mapping]) -> str:
    """At the sweep's budget nearest N, the diverse baseline (K = 0) against the best anchor
    count by mean S_mean: a sentence when diverse sampling did at least as well, which no
    model of the bound can show, else empty."""
    budgets = sorted({int(r["N"]) for r in records if int(r["K"]) == 0})
    if not budgets or not any(int(r["K"]) > 0 for r in records):
        return ""
    n = min(budgets, key=lambda b: abs(np.log(b / N)))
    at = [r for r in records if int(r["N"]) == n and "S_mean" in r]
    diverse = float(np.mean([r["S_mean"] for r in at if int(r["K"]) == 0]))
    anchored = [dict(r, arm=(r.get("method", ""), int(r["K"]))) for r in at if int(r["K"]) > 0]
    arm, _ = _best_by(anchored, "arm")
    best = float(np.mean([r["S_mean"] for r in anchored if r["arm"] == arm]))
    if diverse < best:
        return ""
    return (
        f"at N = {n} the sweep's diverse baseline (K = 0) scored {diverse:.3f} against "
        f"{best:.3f} for its best anchor count ({arm[0]}, K = {arm[1]}): there, one "
        "demonstration per condition was the better allocation"
    )


def _of_regime(records: list[Mapping], regime: str) -> list[Mapping]:
    """The records of one regime (analysis.regimes.regime_label); an error naming those there are."""
    labels = [regime_label(r, REGIME_DEFAULTS) for r in records]
    if regime not in labels:
        raise ValueError(
            f"--regime: no trials of regime {regime!r}; the sweep has {', '.join(sorted(set(labels)))}"
        )
    return [r for r, label in zip(records, labels, strict=True) if label == regime]


def make_plan(N: int, records: list[Mapping] | None = None, regime: str | None = None) -> Plan:
    """The plan for budget N from a sweep's records (or the stated defaults when None / empty),
    from the trials of one regime where `regime` names it."""
    records = list(records or [])
    if regime is not None:
        records = _of_regime(records, regime)
    if N < 3:
        raise ValueError(f"--N: a plan needs N >= 3 (anchors, probes, expansion), got {N}")
    ds = sorted({int(r["d"]) for r in records if "d" in r})
    if len(ds) > 1:
        raise ValueError(f"--from: the sweep mixes d = {ds}; plan from trials of one d")
    d = ds[0] if ds else DEFAULT_D
    N_A, N_probe, N_bd, split_note = _split(N, records)
    layout, n_layouts = _best_by(records, "layout")
    layout = layout if n_layouts >= 2 else DEFAULT_LAYOUT
    K, ks, source = _choose_k(N, N_A, d, layout, records)
    return Plan(
        N=N,
        K=K,
        K_star=ks,
        N_A=N_A,
        N_probe=N_probe,
        N_bd=N_bd,
        k=max(1, N_probe // 3),
        layout=layout,
        d=d,
        anchors_m=to_world(anchor_points(layout, K, d)),
        repeats=uniform_allocation(N_A, K),
        source=f"{source}; {split_note}",
        measured=_diverse_ahead(N, records),
    )


def main(
    N: int,
    from_sweep: str | None = None,
    reports_dir: Path = Path("reports"),
    regime: str | None = None,
    as_json: bool = False,
) -> str:
    """`anchorsweep plan --N 120 [--from SWEEP] [--reports-dir DIR] [--regime LABEL] [--json]`:
    the plan as Markdown, or as one JSON document."""
    records = load_records(from_sweep, reports_dir) if from_sweep else None
    found = make_plan(N, records, regime)
    return json.dumps(found.to_dict(), indent=2) if as_json else found.to_markdown()
