"""The sweep report: aggregate over seeds, K* per budget, plots, and the study's Markdown tables.

Written to reports/<sweep>/ (summary.md, results.csv and .jsonl, kstar.csv, regimes.csv, PNGs)
and logged by the driver as artifacts of its parent run. Input records are flat mappings: every
spec field (dotted keys for nested settings, as in TrialSpec.flat_params) plus the trial's
metrics.
"""

from __future__ import annotations

import csv
import hashlib
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analysis.fit import fit_tradeoff, loglog_slope, slope_text, theory_slope
from analysis.kstar import KStar, k_star_per_budget
from analysis.mechanisms import MECHANISMS, mechanisms_in
from analysis.plots import plot_kstar_vs_n, plot_regime_map, plot_success_vs_k
from analysis.regimes import MIN_GAP, REGIME_FIELDS, RegimeCell, regime_cells, regime_label
from core.methods import MINING_RULES, NO_MINING, method
from core.regions import REGION_KEYS
from core.stats import Z_95
from orchestrator.engine.sweepfile import REGIME_DEFAULTS, Sweep
from workers.spec import TrialSpec

NO_VALUE = "-"
"""A table cell with nothing to show: no mining, no trials for a metric, no K = 0 baseline, no fit."""
METRICS = (*REGION_KEYS, "S_mean")
LABELS = {"S_1": "S@1", "S_2": "S@2", "S_3": "S@3", "S_mean": "mean"}
STAGE2_LABELS = {"none": "none (Stage 1 only)", "lora": "residual", "full": "full fine-tune"}
"""Stage 2, one of a method's two ablation factors, as the tables spell it (the other, its
mining rule, is spelled by the rule's record)."""

Record = Mapping[str, object]
GATE_NOTE = (
    "A K* counts only where its budget's trials pass the credibility gate: a trial whose "
    "success on its own training conditions (S_train) trails the expert's on the same "
    "conditions by more than eval.gate_tolerance is under-trained, and its K* says more about "
    "the training recipe than about coverage and density."
)
REGIME_NOTE = (
    "One row per regime (the noise, difficulty and pretraining fields set away from their "
    "defaults), budget and anchor method: the diverse baseline (K = 0) against the best anchor "
    "count, each with the Wilson interval of its pooled episodes where the records give one; "
    "their gap with a 95 % seed-bootstrap interval (the best K chosen again in every resample); "
    "K*/N with its bootstrap interval; and the K* the regime's pilot fit predicts at the "
    "cell's N_A (from its anchor trials' evaluation failures against distance from the data at "
    "the smallest budget, else from its ACA trials' teacher-forced error; analysis.locality). "
    f"A verdict needs |gap| >= {MIN_GAP:.2f} and intervals that separate; the "
    "gate counts the cell's under-trained trials."
)


MECHANISM_NOTE = (
    "Anchors can beat diverse sampling only where the error that decides success is comparable "
    "to the tolerance (C1), the learner averages repeats but not neighbouring conditions (C2) "
    "and its error grows slowly away from the data (C3). Each row below is one setting of the "
    "mechanism fields, named by those it sets away from their defaults; what each stands for "
    "in a real collection:"
)


@dataclass(frozen=True)
class Report:
    folder: Path
    markdown: str
    kstar_rows: tuple[dict, ...]
    regime_rows: tuple[dict, ...]
    records: tuple[Record, ...]
    """Every finished trial the report was written from (results.jsonl's records)."""


def record(spec: TrialSpec, metrics: Mapping[str, float]) -> dict[str, object]:
    return {"trial_id": spec.trial_id, **spec.flat_params(), **metrics}


def md_table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A Markdown table (the study's index uses it too)."""
    lines = ["| " + " | ".join(map(str, headers)) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return "\n".join(lines)


def _summary(rs: Sequence[Record], metric: str) -> str:
    """Mean over seeds ± a 95 % half-width across seeds; one seed: its own Wilson interval."""
    vals = np.array([float(r[metric]) for r in rs if metric in r])
    if len(vals) == 0:
        return NO_VALUE
    if len(vals) == 1:
        lo, hi = rs[0].get(f"{metric}_lo"), rs[0].get(f"{metric}_hi")
        return f"{vals[0]:.3f}" + (f" [{lo:.2f}, {hi:.2f}]" if lo is not None else "")
    half = Z_95 * vals.std(ddof=1) / np.sqrt(len(vals))
    return f"{vals.mean():.3f} ± {half:.3f}"


def group_by(rs: Sequence[Record], keys: Sequence[str]) -> dict[tuple, list[Record]]:
    """Records by their values of `keys`, in first-appearance (expansion) order (the study's
    index groups so too)."""
    out: dict[tuple, list[Record]] = {}
    for r in rs:
        out.setdefault(tuple(r[k] for k in keys), []).append(r)
    return out


def success_table(sweep: Sweep, rs: Sequence[Record]) -> str:
    keys = list(sweep.swept_keys)
    rows = [
        [*cell, len(group), *(_summary(group, m) for m in METRICS)]
        for cell, group in group_by(rs, keys).items()
    ]
    return md_table([*keys, "seeds", *(LABELS[m] for m in METRICS)], rows)


def _row_keys(sweep: Sweep, rs: Sequence[Record]) -> list[str]:
    """Swept keys that make a row when methods sit side by side: all but the method and what
    the method alone decides (K = 0 for 'diverse' zipped with K = 6 for 'aca')."""
    per_method = group_by(rs, ["method"])

    def decided(key: str) -> bool:
        return all(len({r[key] for r in group}) == 1 for group in per_method.values())

    group = next((g for g in sweep.groups if "method" in g), ())
    return [k for k in sweep.swept_keys if k != "method" and not (k in group and decided(k))]


def methods_table(sweep: Sweep, rs: Sequence[Record]) -> str | None:
    """S mean per method side by side, one row per cell of the other swept keys."""
    methods = list(dict.fromkeys(r["method"] for r in rs))
    if len(methods) < 2:
        return None
    keys = _row_keys(sweep, rs)
    rows = []
    for cell, cell_rs in group_by(rs, keys).items():
        by_method = group_by(cell_rs, ["method"])
        rows.append([*cell, *(_summary(by_method.get((m,), []), "S_mean") for m in methods)])
    return md_table([*keys, *methods], rows)


def ablation_table(sweep: Sweep, rs: Sequence[Record]) -> str | None:
    """Mining x Stage 2 rows for sweeps holding two or more ACA variants."""
    methods = list(dict.fromkeys(r["method"] for r in rs))
    if sum(method(str(m)).has_stage2 for m in methods) < 2:
        return None
    keys = _row_keys(sweep, rs)
    rows = []
    for cell, cell_rs in group_by(rs, keys).items():
        for (name,), group in group_by(cell_rs, ["method"]).items():
            m = method(str(name))
            mining = NO_VALUE if m.mining == NO_MINING else MINING_RULES[m.mining].label
            stage2 = STAGE2_LABELS[m.stage2]
            rows.append([*cell, name, mining, stage2, *(_summary(group, k) for k in METRICS)])
    return md_table([*keys, "method", "boundary", "Stage 2", *(LABELS[m] for m in METRICS)], rows)


def _flagged(rs: Sequence[Record]) -> int:
    return sum(float(r.get("under_trained", 0.0)) > 0 for r in rs)


def gate_table(sweep: Sweep, rs: Sequence[Record]) -> str | None:
    """The credibility gate per cell: held-out and training-condition success side by side
    with the expert's on the same conditions, and how many trials it flags under-trained."""
    if not any("S_train" in r for r in rs):
        return None
    keys = list(sweep.swept_keys)
    rows = []
    for cell, group in group_by(rs, keys).items():
        flagged = _flagged(group)
        verdict = f"under-trained: {flagged} of {len(group)}" if flagged else "ok"
        rows.append(
            [*cell, _summary(group, "S_mean"), _summary(group, "S_train"),
             _summary(group, "expert_train"), verdict]
        )  # fmt: skip
    return md_table(
        [*keys, "held-out S mean", "S_train", "expert on S_train's conditions", "gate"], rows
    )


def _slug(cell: Mapping[str, object]) -> str:
    text = "_".join(f"{k}-{v}" for k, v in cell.items()) or "all"
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text)


SLUG_FILE_CHARS = 120
"""Longest cell slug in a plot's file name. A sweep that crosses many fields (the mechanism
map) spells cells of 250 characters and more, past the 255 bytes a file name may have; those
keep their first characters and a hash of the whole, so distinct cells keep distinct files."""


def _file_slug(cell: Mapping[str, object]) -> str:
    slug = _slug(cell)
    if len(slug) <= SLUG_FILE_CHARS:
        return slug
    digest = hashlib.sha1(slug.encode()).hexdigest()[:10]
    return f"{slug[: SLUG_FILE_CHARS - 11]}-{digest}"


def _kstar_metrics(rs: Sequence[Record]) -> list[tuple[str, bool]]:
    """(metric, higher is better): success always; the worst-case error where trials have it."""
    return [("S_mean", True)] + ([("err_max", False)] if all("err_max" in r for r in rs) else [])


def _theory(r: Record, N: int) -> float:
    """The bound's scaling (L^2 N / sigma^2)^(d/(d+2)) for the surrogate (constants left out)."""
    L, sigma, d = float(r["surrogate.L"]), float(r["sigma"]), int(r["d"])
    return (L**2 * N / sigma**2) ** (d / (d + 2)) if sigma > 0 else float("inf")


def _best_overall(ks: KStar, higher: bool) -> int:
    """The best K of the budget with the diverse baseline counted: 0 where K = 0 did at least
    as well as K*, else K*."""
    best = float(ks.mean[ks.K_values == ks.k_best][0])
    if not np.isfinite(ks.baseline):
        return ks.k_best
    return 0 if (ks.baseline >= best if higher else ks.baseline <= best) else ks.k_best


def _kstar_row(cell: dict, ks: KStar, first: Record, fitted: float, higher: bool) -> dict:
    row = {**cell, **ks.row(), "baseline_K0": round(ks.baseline, 4), "fitted_K": round(fitted, 2)}
    row["K_best_overall"] = _best_overall(ks, higher)
    if first["kind"] == "surrogate":
        row["theory_scale"] = round(_theory(first, ks.N), 2)
    return row


def kstar_section(sweep: Sweep, rs: Sequence[Record], folder: Path) -> tuple[list[dict], str]:
    """K* per budget for every cell of the keys swept besides N and K, with plots."""
    if "K" not in sweep.swept_keys or len({r["K"] for r in rs if int(r["K"]) > 0}) < 3:
        return [], ""
    keys = [k for k in sweep.swept_keys if k not in ("N", "K")]
    rows, text = [], []
    for cell_values, group in group_by(rs, keys).items():
        cell = dict(zip(keys, cell_values, strict=True))
        d = int(group[0]["d"])
        for metric, higher in _kstar_metrics(group):
            kstars = k_star_per_budget(group, metric, higher)
            try:
                fit = fit_tradeoff(group, d, metric, higher)
            except ValueError:  # too few (N, K) cells to fit three constants
                fit = None
            for ks in kstars:
                fitted = float(fit.k_star(ks.N)) if fit is not None else float("nan")
                budget = [r for r in group if int(r["N"]) == ks.N]
                rows.append(
                    {
                        **_kstar_row(cell, ks, group[0], fitted, higher),
                        "under_trained": _flagged(budget),
                    }  # fmt: skip
                )
            name = f"{metric}_{_file_slug(cell)}"
            plot_success_vs_k(
                kstars, folder / f"success_vs_K_{name}.png", f"{metric} vs K, {_slug(cell)}"
            )
            if len(kstars) >= 2:
                plot_kstar_vs_n(kstars, folder / f"kstar_vs_N_{name}.png", d, fit)
                slope, se = loglog_slope([k.N for k in kstars], [k.k_smooth for k in kstars])
                text.append(
                    f"- {_slug(cell)}, {metric}: log K* / log N slope of the smoothed K* {slope_text(slope, se)} "
                    f"against the theory's d/(d+2) = {theory_slope(d):.2f}"
                )
    return rows, "\n".join(text)


KSTAR_HEADERS = (
    "N", "metric", "K* = best K >= 1 [95% CI]", "K* smoothed [CI]", "metric at K*",
    "K=0 (diverse)", "best overall (K=0 counted)", "P(interior)", "fitted K* (<= N)",
)  # fmt: skip
"""The K* table's columns before the theory scale and the gate; K* is the argmax over the anchor
counts, which is not the best allocation where the diverse baseline beats it."""


def _fitted_shown(fitted: float, N: int) -> str:
    """The fitted K* for the table: never past N (no more anchors than demonstrations), where
    the fit extrapolates it is shown as N and marked."""
    if np.isfinite(fitted) and fitted > N:
        return f"{N} (capped: fit {fitted:.3g} extrapolates past N)"
    return _shown(fitted)


def _kstar_table(rows: Sequence[dict], keys: Sequence[str]) -> str:
    """The compact view of kstar.csv: K* with its bootstrap intervals, the metric there, the
    baseline and the best allocation overall, the evidence."""
    headers = [*keys, *KSTAR_HEADERS]
    headers += ["theory scale"] if "theory_scale" in rows[0] else []
    headers += ["gate"]
    body = []
    for r in rows:
        line = [*(r[k] for k in keys), r["N"], r["metric"]]
        line += [f"{r['K_best']} [{r['K_best_lo']:g}, {r['K_best_hi']:g}]"]
        line += [f"{r['K_smooth']:g} [{r['K_smooth_lo']:g}, {r['K_smooth_hi']:g}]"]
        line += [f"{r['best']:.3f}", _shown(r["baseline_K0"], ".3f")]
        overall = r["K_best_overall"]
        line += ["K = 0 (diverse)" if overall == 0 else f"K = {overall}"]
        line += [_shown(r["p_interior"], ".3f"), _fitted_shown(r["fitted_K"], r["N"])]
        line += [_shown(r["theory_scale"])] if "theory_scale" in r else []
        flagged = r["under_trained"]
        body.append(line + [f"built on {flagged} under-trained trials" if flagged else "ok"])
    return md_table(headers, body)


def _shown(x: float, spec: str = "g") -> str:
    """A number for the Markdown table; a value the grid cannot give (no K = 0 trials, no fit, or
    sigma = 0) shows as NO_VALUE, while kstar.csv keeps the nan or inf."""
    return format(x, spec) if np.isfinite(x) else NO_VALUE


def with_interval(x: float, interval: tuple[float, float] | None, sign: str = "") -> str:
    """'0.512 [0.47, 0.55]' (sign '+': '+0.290 [+0.25, +0.33]'), the value alone without an
    interval, NO_VALUE for a NaN value."""
    if not np.isfinite(x):
        return NO_VALUE
    if interval is None or not np.isfinite(interval).all():
        return f"{x:{sign}.3f}"
    lo, hi = interval
    return f"{x:{sign}.3f} [{lo:{sign}.2f}, {hi:{sign}.2f}]"


def _wants_regime_map(rs: Sequence[Record]) -> bool:
    """Several regimes, or one whose diverse and anchor trials span several budgets."""
    if len({regime_label(r, REGIME_DEFAULTS) for r in rs}) > 1:
        return True
    budgets = {r["N"] for r in rs if int(r["K"]) > 0}
    return any(int(r["K"]) == 0 for r in rs) and len(budgets) >= 2


def _regime_name(cell: RegimeCell, methods: int) -> str:
    """A heatmap row: the regime, the other held keys, and the method where several ran."""
    name = ", ".join([cell.regime, *(f"{k}={v}" for k, v in cell.held)])
    return name + (f" · {cell.method}" if methods > 1 else "")


def _regime_heatmaps(cells: Sequence[RegimeCell], folder: Path) -> None:
    """regime_map_kstar.png (K*/N) and regime_map_gap.png over (regime rows x N columns)."""
    methods = len({c.method for c in cells})
    names = list(dict.fromkeys(_regime_name(c, methods) for c in cells))
    budgets = sorted({c.N for c in cells})
    frac = np.full((3, len(names), len(budgets)), np.nan)
    gap = frac.copy()
    verdicts = np.full((len(names), len(budgets)), "", dtype=object)
    for c in cells:
        at = (slice(None), names.index(_regime_name(c, methods)), budgets.index(c.N))
        f, (f_lo, f_hi) = c.k_star_fraction
        frac[at], gap[at] = (f, f_lo, f_hi), (c.gap, *c.gap_ci)
        verdicts[at[1:]] = c.verdict if np.isfinite(c.gap) else ""
    # K*/N is the best of K >= 1; where diverse sampling beats them all, the cell says so.
    beaten = np.where(verdicts == "diverse wins", verdicts, "")
    plot_regime_map(
        frac[0], (frac[1], frac[2]), names, budgets, folder / "regime_map_kstar.png",
        "K*/N: the best anchor count (K >= 1) over the budget [95 % bootstrap CI]", notes=beaten,
    )  # fmt: skip
    # Every gap cell names its verdict; a tie is painted neutral whatever its sign.
    plot_regime_map(
        gap[0], (gap[1], gap[2]), names, budgets, folder / "regime_map_gap.png",
        "gap: best anchor S - diverse S [95 % bootstrap CI]; ties neutral", diverging=True,
        notes=verdicts, neutral=verdicts == "tie",
    )  # fmt: skip


def _fit_notes(cells: Sequence[RegimeCell]) -> list[str]:
    """One line per regime with a pilot: its locality fit's constants, or why it gives no K*."""
    notes = {}
    for c in cells:
        if c.fit is not None:
            what = f"degenerate, {c.fit.why}" if c.fit.why else c.fit.text()
            name = _regime_name(c, methods=1)
            notes[name] = f"- {name}: {c.fit.origin()}: {what}"
    return list(notes.values())


def regime_section(sweep: Sweep, rs: Sequence[Record], folder: Path) -> tuple[list[dict], str]:
    """The regime map (analysis.regimes) where the sweep spans regimes or budgets: its table,
    the pilot fits behind the predicted K*, and the two heatmaps."""
    if not _wants_regime_map(rs):
        return [], ""
    by = [k for k in _row_keys(sweep, rs) if k not in ("N", "K", *REGIME_FIELDS)]
    cells = regime_cells(rs, REGIME_DEFAULTS, by=by)
    if not cells:
        return [], ""
    _regime_heatmaps(cells, folder)
    body = []
    for c in cells:
        frac, interval = c.k_star_fraction
        gate = f"under-trained: {c.under_trained} of {c.trials}" if c.under_trained else "ok"
        body.append(
            [c.regime, *(v for _, v in c.held), c.N, c.method,
             with_interval(c.diverse, c.diverse_interval), c.best_K,
             with_interval(c.best, c.best_interval), with_interval(c.gap, c.gap_ci, "+"),
             with_interval(frac, interval), NO_VALUE if c.predicted_K is None else c.predicted_K,
             c.verdict, gate]
        )  # fmt: skip
    headers = ["regime", *by, "N", "method", "diverse S", "best K", "best S", "gap [95% CI]"]
    headers += ["K*/N [CI]", "predicted K*", "verdict", "gate"]
    notes = _fit_notes(cells)
    text = "\n\n".join(
        [REGIME_NOTE, md_table(headers, body), *(["\n".join(notes)] if notes else [])]
    )
    return [c.row() for c in cells], text


def _write_csv(path: Path, rows: Sequence[Mapping[str, object]]) -> None:
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def _sections(
    sweep: Sweep, rs: Sequence[Record], folder: Path
) -> tuple[list[str], list[dict], list[dict]]:
    """The report's Markdown sections (those that apply to this sweep), its K* and regime rows."""
    parts = ["## Success by region and budget\n\n" + success_table(sweep, rs)]
    for title, table in (
        ("Credibility gate", gate_table(sweep, rs)),
        ("Methods side by side (S mean)", methods_table(sweep, rs)),
        ("Ablations", ablation_table(sweep, rs)),
    ):
        if table:
            parts.append(f"## {title}\n\n{table}")
    rows, slopes = kstar_section(sweep, rs, folder)
    if rows:
        keys = [k for k in sweep.swept_keys if k not in ("N", "K")]
        table = _kstar_table(rows, keys) + ("\n\n" + slopes if slopes else "")
        parts.append("## K* per budget\n\n" + GATE_NOTE + "\n\n" + table)
    regime_rows, regime_text = regime_section(sweep, rs, folder)
    used = mechanisms_in(rs, REGIME_DEFAULTS)
    if regime_rows and used:
        lines = "\n".join(f"- `{key}`: {MECHANISMS[key]}." for key in used)
        parts.append(f"## Mechanisms\n\n{MECHANISM_NOTE}\n\n{lines}\n\n{regime_text}")
    elif regime_rows:
        parts.append("## Regime map\n\n" + regime_text)
    return parts, rows, regime_rows


def write_report(sweep: Sweep, rs: Sequence[Record], folder: Path, missing: int = 0) -> Report:
    """Writes the report of every finished trial of the sweep; `missing` counts the others."""
    folder.mkdir(parents=True, exist_ok=True)
    head = f"# Sweep `{sweep.name}`\n\n{sweep.description}\n\n{len(rs)} finished trials "
    head += f"({missing} missing or failed), base `{sweep.base}`, file `{sweep.path}`."
    parts, rows, regime_rows = _sections(sweep, rs, folder) if rs else ([], [], [])
    if rs:
        _write_csv(folder / "results.csv", rs)
        # One record a line with its types intact: what `orchestrator plan --from` reads.
        (folder / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rs))
    if rows:
        _write_csv(folder / "kstar.csv", rows)
    if regime_rows:
        _write_csv(folder / "regimes.csv", regime_rows)
    markdown = "\n\n".join([head, *parts]) + "\n"
    (folder / "summary.md").write_text(markdown)
    return Report(folder, markdown, tuple(rows), tuple(regime_rows), tuple(rs))
