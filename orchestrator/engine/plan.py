"""The planner behind `make plan N=120 [FROM=<sweep>] [REGIME=<label>]`: what a team takes to the
real robot.

`main(N, from_sweep, reports_dir, regime)` returns a Markdown plan. Its first line is the
measured verdict at the sweep's budget nearest N (analysis.regimes: diverse against the best
K >= 1, the gap's interval, K* with its interval, the credibility gate); then the collection it
recommends, and for anchors the K, the N_A / N_probe / N_bd split, k, the layout, and every
anchor's coordinates in metres with its repeats, each with the evidence it rests on.

Which records: `--from` names a sweep (or a results file); without it, the sweep whose report
under `reports_dir` was written last (its results.jsonl's modification time). Without any, the
plan uses the stated defaults below and the CLI warns that it does.

What it recommends:
- diverse collection (K = 0, one demonstration per condition) where, at the budget nearest N,
  the diverse baseline scored at least the best anchor count, or where the pilot locality fit
  is degenerate (analysis.locality: repeats buy nothing, or the error does not grow away from
  the data) and the sweep did not measure anchors ahead. No model of the bound outweighs a
  measurement, and a degenerate fit gives no K* to deploy.
- otherwise anchors. K: where the sweep has trials with locality metrics (its anchor trials'
  evaluation failures against distance from the data, else the ACA trials' teacher-forced
  error), the pilot fit (a from their intercepts against sqrt(K / N_A), L from their slopes, c
  from the plan's layout) gives the bound's integer optimum at N_A. Otherwise the sweep's fitted
  trade-off (analysis.fit, eq. 4 on S_mean against the anchor budget N_A, the N of the bound's
  sqrt(K / N) term) gives K*(N_A), and K is the better of floor / ceil under the fitted model;
  when the fit has no interior optimum (a or b <= 0), the sweep's empirical K* at the nearest
  budget. Without a sweep, the bound with stated defaults (L = sigma = C = 1, c = 1/2, d = 2),
  i.e. K* = sqrt(N_A) / 2 at d = 2.
- split: the sweep's best N_A / N fraction among ACA trials when it varied N_A, else the default
  70 / 20 / 10 % (TrialSpec's own default), with k = N_probe // 3.
- layout: the sweep's best layout (mean S_mean) when it compared layouts, else `spread`, the
  quasi-uniform cover that minimises the fill distance in the bound's K^(-1/d) term.

The records are one regime's (analysis.regimes; `regime` picks one of several).

Records: a sweep's results.jsonl (one JSON object a line: the spec's flat fields and the trial's
metrics, i.e. {**spec.flat_params(), **metrics}), read from `<reports_dir>/<sweep name>/`
(`reports/` unless `--reports-dir` says otherwise), or a .json / .jsonl file given directly.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from analysis.fit import TradeoffFit, cell_means, fit_tradeoff
from analysis.locality import LocalityFit, fit_locality, pilot_trials, predicted_k_star
from analysis.regimes import RegimeCell, regime_cells, regime_label
from analysis.theory import best_integer_k, k_star, uniform_allocation
from core.workspace import to_world
from orchestrator.engine.report import with_interval
from orchestrator.engine.sweepfile import REGIME_DEFAULTS, SPEC_KEYS, load_sweep
from workers.allocate import anchor_points

DEFAULT_SPLIT = (0.7, 0.2, 0.1)
"""N_A, N_probe, N_bd fractions of N without evidence (TrialSpec's ACA default)."""
DEFAULT_BOUND = {"L": 1.0, "sigma": 1.0, "C": 1.0, "c": 0.5}
"""Constants of eq. (1) used without a sweep."""
DEFAULT_LAYOUT = "spread"
DEFAULT_D = 2
RESULTS = "results.jsonl"
"""The file of a sweep's report folder that holds its records (engine.report.write_report)."""
ARM_KEYS = ("N", "K", "seed", "method")
"""Keys that make the regime map's cells themselves; any other spec key that varies among the
anchor trials of a budget splits them into separate arms (a layout, an N_A / N fraction)."""
DIVERSE = "diverse"
ANCHORS = "anchors"


@dataclass(frozen=True)
class Plan:
    """A recommended allocation: `collection` DIVERSE (K = 0, no anchors) or ANCHORS.
    anchors_m: (K, d) in metres (and radians); repeats: (K,)."""

    N: int
    collection: str
    K: int
    K_star: float | None
    """The continuous optimum behind K; None for diverse collection."""
    N_A: int
    N_probe: int
    N_bd: int
    k: int
    layout: str
    d: int
    anchors_m: np.ndarray
    repeats: np.ndarray
    verdict: str
    """The measured verdict at the sweep's budget nearest N, one sentence (the plan's first line)."""
    source: str
    """Why this collection and K: the fit or the measurement it rests on."""
    split_source: str
    """What the N_A / N_probe / N_bd split rests on."""
    evidence: str
    """Which records the plan read: the report's results file, or that it used stated defaults."""

    def to_dict(self) -> dict[str, object]:
        """The plan as JSON-ready values: every field, numpy's as Python's (the anchors as
        [K, d] lists)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return {
            k: v.tolist() if isinstance(v, np.ndarray | np.generic) else v
            for k, v in values.items()
        }

    def to_markdown(self) -> str:
        head = [self.verdict, ""]
        if self.collection == DIVERSE:
            return "\n".join([
                *head,
                f"# Plan for N = {self.N}: diverse collection",
                "",
                f"- collect one demonstration at each of {self.N} distinct conditions drawn "
                f"uniformly over the workspace (K = 0, method `diverse`), d = {self.d}",
                f"- why: {self.source}",
                f"- evidence: {self.evidence}",
            ]) + "\n"  # fmt: skip
        axes = ["x (m)", "y (m)", "yaw (rad)"][: self.d]
        lines = [
            *head,
            f"# Plan for N = {self.N}: {self.K} anchors",
            "",
            f"- K = {self.K} anchors (continuous K* = {self.K_star:.2f}), "
            f"layout `{self.layout}`, d = {self.d}",
            f"- K from: {self.source}",
            f"- split: N_A = {self.N_A}, N_probe = {self.N_probe}, N_bd = {self.N_bd}, "
            f"k = {self.k}; from: {self.split_source}",
            f"- evidence: {self.evidence}",
            "",
            "| anchor | " + " | ".join(axes) + " | repeats |",
            "| --- | " + " | ".join("---" for _ in axes) + " | --- |",
        ]
        for i, (p, n) in enumerate(zip(self.anchors_m, self.repeats, strict=True)):
            lines.append(f"| {i} | " + " | ".join(f"{v:.4f}" for v in p) + f" | {n} |")
        return "\n".join(lines) + "\n"


def _read(path: Path) -> list[dict]:
    text = path.read_text()
    if path.suffix == ".json":
        return list(json.loads(text))
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def load_records(from_sweep: str, reports_dir: Path = Path("reports")) -> list[dict]:
    """A finished sweep's records, from a .json/.jsonl file or <reports_dir>/<name>/results.jsonl.

    <name> is the name a sweep file declares (where `sweep` wrote its report), else the
    argument's stem: `anchor_count`, `sweeps/anchor_count.yaml` and a missing file all work.
    """
    return _read(_results_path(from_sweep, reports_dir))


def _results_path(from_sweep: str, reports_dir: Path) -> Path:
    path = Path(from_sweep)
    if path.suffix not in (".json", ".jsonl") or not path.is_file():
        is_sweep_file = path.suffix in (".yaml", ".yml") and path.is_file()
        name = load_sweep(path).name if is_sweep_file else path.stem
        path = reports_dir / name / RESULTS
    if not path.is_file():
        raise ValueError(
            f"--from: no results for {from_sweep!r} at {path}; "
            "run the sweep first or pass a results .jsonl file"
        )
    return path


def last_report(reports_dir: Path) -> Path | None:
    """The results file of the sweep report under `reports_dir` written last; None without one."""
    found = [p for p in Path(reports_dir).glob(f"*/{RESULTS}") if p.is_file()]
    return max(found, key=lambda p: (p.stat().st_mtime_ns, str(p))) if found else None


def find_records(from_sweep: str | None, reports_dir: Path) -> tuple[list[dict], str]:
    """(records, which report they came from): `from_sweep`'s, else the last report's under
    `reports_dir`; ([], "") when there is neither."""
    if from_sweep:
        path = _results_path(from_sweep, reports_dir)
        return _read(path), str(path)
    path = last_report(reports_dir)
    if path is None:
        return [], ""
    return _read(path), f"{path} (the last sweep report under {reports_dir}/; --from picks another)"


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
        means = {}
        for r in aca:
            means.setdefault(r["frac"], []).append(float(r["S_mean"]))
        others = ", ".join(
            f"{np.mean(v):.3f} at {f:g}" for f, v in sorted(means.items()) if f != frac
        )
        note = (
            f"best measured N_A / N = {frac:g} (mean S {np.mean(means[frac]):.3f} over "
            f"{len(means[frac])} ACA trials, against {others})"
        )
        return n_a, rest - rest // 3, rest // 3, note
    n_probe, n_bd = max(1, round(DEFAULT_SPLIT[1] * N)), round(DEFAULT_SPLIT[2] * N)
    why = "no sweep" if not records else "no ACA trials at two or more N_A / N"
    return N - n_probe - n_bd, n_probe, n_bd, f"default 70/20/10 split (TrialSpec's; {why})"


def _against_measured(fit: TradeoffFit, cell: RegimeCell, records: list[Mapping]) -> str:
    """Why the fit's K* contradicts the K* measured in `cell`, or '' when it agrees: at the
    cell's anchor budget it must lie inside the measured interval widened to the neighbouring
    K of the grid (an argmax over a grid resolves no finer than its spacing)."""
    grid = sorted({int(r["K"]) for r in records if int(r["N"]) == cell.N and int(r["K"]) > 0})
    lo, hi = cell.k_star_ci
    below = max([k for k in grid if k < lo], default=lo)
    above = min([k for k in grid if k > hi], default=hi)
    fitted = float(fit.k_star(cell.N_A))
    if below <= fitted <= above:
        return ""
    return (
        f"its K* {fitted:.3g} at N_A = {cell.N_A} lies outside the K* measured there, "
        f"{cell.best_K} [{lo:g}, {hi:g}] (grid neighbours {below:g} to {above:g})"
    )


def _k_from_fit(
    N_A: int, fit: TradeoffFit, records: list[Mapping], cell: RegimeCell
) -> tuple[int, float, str]:
    """K from the fit at the anchor budget N_A where it agrees with the K* measured in `cell`
    (the best anchor arm at the budget nearest N), else that measured K*."""
    a, b = fit.stderr[1:]
    note = f"fitted a = {fit.a:.3g} ± {a:.2g}, b = {fit.b:.3g} ± {b:.2g} (R² {fit.r2:.2f})"
    ks = float(fit.k_star(N_A))
    against = _against_measured(fit, cell, records) if np.isfinite(ks) else "no interior optimum"
    if not against:
        candidates = np.unique(np.clip([np.floor(ks), np.ceil(ks)], 1, N_A)).astype(int)
        scores = fit.predict(N_A, candidates) * (1 if fit.higher_is_better else -1)
        return int(candidates[np.argmax(scores)]), ks, note
    note += f", but {against}; so the measured K* at N = {cell.N}"
    return int(np.clip(cell.best_K, 1, N_A)), float(cell.best_K), note


def _pilot_fit(layout: str, records: list[Mapping]) -> LocalityFit | None:
    """The fit of the records' pilot (analysis.locality.pilot_trials; c for the plan's layout);
    None without one."""
    pilot = pilot_trials(records)
    return fit_locality(pilot, layout) if pilot else None


def _choose_k(
    N_A: int, d: int, pilot: LocalityFit | None, records: list[Mapping], cell: RegimeCell | None
) -> tuple[int, float, str]:
    """(K, continuous K*, where they came from): the pilot's locality fit where the sweep has a
    usable one, else the sweep's fit (checked against the K* measured in `cell`) when it has
    enough (N, K) cells, else the stated defaults."""
    K = predicted_k_star(N_A, pilot) if pilot is not None else None
    if K is not None:
        note = f"{pilot.origin()}: {pilot.text()}"
        return K, pilot.k_star(N_A), f"{note}; the bound's integer optimum at N_A"
    prefix = "" if pilot is None else f"{pilot.origin()} degenerate ({pilot.why}); "
    budget_key = "N_A" if records and "N_A" in records[0] else "N"
    if len(cell_means(records, "S_mean", budget_key)[0]) >= 4:
        fit = fit_tradeoff(records, d, budget_key=budget_key)
        K, ks, note = _k_from_fit(N_A, fit, records, cell)
        return K, ks, f"{prefix}sweep ({len(records)} trials): {note}"
    K = best_integer_k(N_A, d=d, K_max=N_A, **DEFAULT_BOUND)
    ks = float(k_star(N_A, d=d, **DEFAULT_BOUND))
    why = "no sweep" if not records else "too few (N, K) cells in the sweep to fit"
    return K, ks, f"{prefix}{why}: stated defaults {DEFAULT_BOUND} at N_A"


def _arm_key(r: Mapping, keys: list[str]) -> tuple[str, ...]:
    # JSON text: a record's tuple-valued fields come back from results.jsonl as lists.
    return tuple(json.dumps(r.get(k), sort_keys=True) for k in keys)


def measured_cell(N: int, records: list[Mapping]) -> tuple[RegimeCell, dict] | None:
    """The regime-map cell (analysis.regimes) of the best anchor arm at the sweep's budget
    nearest N, with the spec keys that tell its arm from the others there ({} when one arm ran),
    or None without anchor trials. Each arm (a method, and a value of every other spec key that
    varies among the budget's anchor trials) meets the budget's K = 0 trials, whatever theirs."""
    anchored = [r for r in records if int(r["K"]) > 0 and "S_mean" in r]
    if not anchored:
        return None
    n = min({int(r["N"]) for r in anchored}, key=lambda b: (abs(np.log(b / N)), b))
    at = [r for r in anchored if int(r["N"]) == n]
    diverse = [r for r in records if int(r["N"]) == n and int(r["K"]) == 0 and "S_mean" in r]
    keys = [k for k in SPEC_KEYS if k not in ARM_KEYS and len({_arm_key(r, [k]) for r in at}) > 1]
    arms: dict[tuple, list[Mapping]] = {}
    for r in at:
        arms.setdefault(_arm_key(r, keys), []).append(r)
    cells = [
        (cell, {k: arm[0].get(k) for k in keys})
        for arm in arms.values()
        for cell in regime_cells(diverse + arm, REGIME_DEFAULTS)
    ]
    return max(cells, key=lambda found: found[0].best)


def verdict_line(N: int, found: tuple[RegimeCell, dict] | None, has_records: bool) -> str:
    """The plan's first line: what the sweep measured at its budget nearest N."""
    if found is None:
        why = "the sweep ran no anchor trials (K >= 1)" if has_records else "no sweep"
        return f"Measured verdict: none ({why}); the plan below rests on stated defaults."
    c, held = found
    where = f"N = {c.N}" + ("" if c.N == N else f" (the sweep's budget nearest N = {N})")
    arm = ", ".join([c.method, *(f"{k}={v}" for k, v in held.items())])
    lo, hi = c.k_star_ci
    kstar = f"K* = {c.best_K} [{lo:g}, {hi:g}] (the best K >= 1; {arm})"
    best = with_interval(c.best, c.best_interval)
    gate = f"under-trained: {c.under_trained} of {c.trials}" if c.under_trained else "ok"
    if not np.isfinite(c.gap):
        return (
            f"Measured verdict at {where}: no diverse baseline (K = 0) ran there; {kstar} "
            f"scored {best}; "
            f"gate {gate}."
        )
    diverse = with_interval(c.diverse, c.diverse_interval)
    return (
        f"Measured verdict at {where}: {c.verdict}; diverse (K = 0) {diverse} against {best} "
        f"at {kstar}; gap {with_interval(c.gap, c.gap_ci, '+')}; gate {gate}."
    )


def _diverse_reason(found: tuple[RegimeCell, dict] | None, pilot: LocalityFit | None) -> str:
    """Why the plan recommends diverse collection (module docstring), or '' when it does not."""
    cell = found[0] if found is not None else None
    if cell is not None and np.isfinite(cell.gap):
        if cell.gap <= 0:
            return (
                f"at N = {cell.N} the sweep's diverse baseline (K = 0) scored {cell.diverse:.3f}, "
                f"at least the {cell.best:.3f} of its best anchor count ({cell.method}, "
                f"K = {cell.best_K}): one demonstration per condition was the better allocation"
            )
        if cell.verdict == "anchors win":
            return ""
    if pilot is not None and pilot.why:
        return f"{pilot.origin()} is degenerate, so no K* is predicted: {pilot.why}"
    return ""


def _one_regime(records: list[Mapping], regime: str | None) -> list[Mapping]:
    """The records of one regime (analysis.regimes.regime_label): `regime`'s, else all of them
    when they are of one; an error naming those there are otherwise."""
    labels = [regime_label(r, REGIME_DEFAULTS) for r in records]
    there = ", ".join(sorted(set(labels)))
    if regime is None:
        if len(set(labels)) > 1:
            raise ValueError(f"--regime: the sweep spans regimes {there}; pass --regime with one")
        return records
    if regime not in labels:
        raise ValueError(f"--regime: no trials of regime {regime!r}; the sweep has {there}")
    return [r for r, label in zip(records, labels, strict=True) if label == regime]


def make_plan(
    N: int, records: list[Mapping] | None = None, regime: str | None = None, evidence: str = ""
) -> Plan:
    """The plan for budget N from a sweep's records (or the stated defaults when None / empty),
    from the trials of one regime where `regime` names it; `evidence` names where the records
    came from."""
    if N < 3:
        raise ValueError(f"--N: a plan needs N >= 3 (anchors, probes, expansion), got {N}")
    records = _one_regime(list(records or []), regime)
    ds = sorted({int(r["d"]) for r in records if "d" in r})
    if len(ds) > 1:
        raise ValueError(f"--from: the sweep mixes d = {ds}; plan from trials of one d")
    d = ds[0] if ds else DEFAULT_D
    evidence = evidence or (
        f"{len(records)} records given" if records else f"none: stated defaults {DEFAULT_BOUND}"
    )
    found = measured_cell(N, records)
    layout, n_layouts = _best_by(records, "layout")
    layout = layout if n_layouts >= 2 else DEFAULT_LAYOUT
    pilot = _pilot_fit(layout, records)
    verdict = verdict_line(N, found, bool(records))
    why_diverse = _diverse_reason(found, pilot)
    if why_diverse:
        return Plan(
            N=N, collection=DIVERSE, K=0, K_star=None, N_A=N, N_probe=0, N_bd=0, k=0,
            layout="", d=d, anchors_m=np.zeros((0, d)), repeats=np.zeros(0, dtype=int),
            verdict=verdict, source=why_diverse,
            split_source="diverse collection spends all N on distinct conditions",
            evidence=evidence,
        )  # fmt: skip
    N_A, N_probe, N_bd, split_note = _split(N, records)
    cell = found[0] if found is not None else None
    K, ks, source = _choose_k(N_A, d, pilot, records, cell)
    return Plan(
        N=N,
        collection=ANCHORS,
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
        verdict=verdict,
        source=source,
        split_source=split_note,
        evidence=evidence,
    )


def main(
    N: int,
    from_sweep: str | None = None,
    reports_dir: Path = Path("reports"),
    regime: str | None = None,
    as_json: bool = False,
    warn: Callable[[str], None] = lambda _: None,
) -> str:
    """`anchorsweep plan --N 120 [--from SWEEP] [--reports-dir DIR] [--regime LABEL] [--json]`:
    the plan as Markdown, or as one JSON document, from `from_sweep`'s records, else the last
    sweep report's under `reports_dir`, else the stated defaults (saying so through `warn`)."""
    records, where = find_records(from_sweep, reports_dir)
    if not where:
        warn(
            f"plan: no sweep report under {reports_dir}/, so the plan uses stated defaults "
            f"{DEFAULT_BOUND}; run a sweep or pass --from"
        )
    found = make_plan(N, records, regime, where)
    return json.dumps(found.to_dict(), indent=2) if as_json else found.to_markdown()
