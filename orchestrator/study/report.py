"""The study's index: every experiment of the paper that the study ran, the sim's result with
95 % intervals beside the paper's numbers, a verdict on each of the paper's claims by
analysis.agreement's rule, and one line per experiment with the verdict on its headline claim.
Written to reports/study_<name>/index.md with its figures under figures/ (its own, and each
sweep's report figures copied there), and logged by the study's parent run.

The sim's side comes from each sweep's report (its records, K* rows and regime rows), the
paper's from analysis.paper. Success rates read in %, differences in percentage points (pts).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import numpy as np

from analysis import paper
from analysis.agreement import (
    RULE,
    VERDICTS,
    Check,
    Claim,
    Estimate,
    conjunction,
    difference,
    estimate,
    hull,
)
from analysis.fit import theory_slope
from analysis.kstar import slope_interval
from analysis.plots import plot_beside_paper
from analysis.regimes import MIN_GAP, regime_cells
from core.stats import newcombe_interval
from orchestrator.engine.report import LABELS, NO_VALUE, Record, group_by, md_table
from orchestrator.engine.sweep import SweepSummary
from orchestrator.engine.sweepfile import REGIME_DEFAULTS
from orchestrator.study.file import Study

SLOPE_TOLERANCE = 0.1
"""How far the log-log slope of K* may sit from d/(d+2) and still agree with the theory."""
REGIONS = ("S_1", "S_2", "S_3")
LOW_POWER = (
    "**Low power.** This study runs few seeds, small budgets and few evaluation episodes (the "
    "description above says how), so its intervals are wide and every verdict is marked "
    "low-power: an agreement or a disagreement still follows the rule, but an inconclusive "
    "verdict here says little either way. The GPU-sized study (`make study STUDY=paper`) is the "
    "one to quote."
)


@dataclass(frozen=True)
class Section:
    title: str
    said: str
    """The paper's headline claim, in the overview's words."""
    body: str
    checks: tuple[Check, ...] = ()
    summary: str = ""
    """The overview's sim column where the section has no headline checks."""

    @property
    def headline(self) -> list[Check]:
        return [c for c in self.checks if c.headline]


@dataclass(frozen=True)
class StudyIndex:
    path: Path
    markdown: str
    checks: tuple[Check, ...]
    overview: str
    """One line per experiment: the paper's claim, the sim's checks, the verdict."""


@dataclass(frozen=True)
class _Context:
    study: Study
    results: Mapping[str, SweepSummary]
    """experiment -> the summary of its sweep."""
    folder: Path

    def records(self, experiment: str) -> list[Record]:
        summary = self.results.get(experiment)
        return list(summary.report.records) if summary else []

    def figure(self, name: str) -> Path:
        return self.folder / "figures" / name


def _shown(e: Estimate, scale: float, spec: str, unit: str) -> str:
    """'53.1 [40.2, 66.0] %': an estimate and its interval, the value alone without one."""
    if not np.isfinite(e.value):
        return NO_VALUE
    if not np.isfinite(e.interval).all():
        return f"{scale * e.value:{spec}}{unit}"
    return f"{scale * e.value:{spec}} [{scale * e.lo:{spec}}, {scale * e.hi:{spec}}]{unit}"


def _pct(e: Estimate) -> str:
    return _shown(e, 100, ".1f", " %")


def _pts(e: Estimate) -> str:
    return _shown(e, 100, "+.1f", " pts")


def _plain(e: Estimate) -> str:
    return _shown(e, 1, ".2f", "")


def _paper_pct(n: paper.Number | None) -> str:
    return NO_VALUE if n is None else f"{n.percent:.1f} %"


def _where(rs: Sequence[Record], **match: object) -> list[Record]:
    return [r for r in rs if all(r.get(k) == v for k, v in match.items())]


def _marked(text: str, low_power: bool) -> str:
    return text + (" (low power)" if low_power else "")


def _checks_table(checks: Sequence[Check], low_power: bool) -> str:
    rows = [
        [c.claim.text, _pts(c.sim) if c.rate else _plain(c.sim), c.paper,
         _marked(c.verdict, low_power)]
        for c in checks
    ]  # fmt: skip
    return md_table(["claim", "sim [95 % CI]", "paper", "verdict"], rows)


def _copy_figures(ctx: _Context, experiment: str, pattern: str) -> list[str]:
    """The sweep's report figures matching `pattern`, copied under figures/<sweep>/, as
    Markdown images."""
    summary = ctx.results[experiment]
    out = []
    for png in sorted(summary.report.folder.glob(pattern)):
        target = ctx.figure(f"{summary.name}/{png.name}")
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(png, target)
        out.append(f"![{png.stem}](figures/{summary.name}/{png.name})")
    return out


def _bars(ctx: _Context, name: str, bars: Sequence[tuple[str, Estimate, float]], title: str):
    """A figure of (label, the sim's estimate, the paper's % or NaN) bars, as a Markdown image."""
    labels = [b[0] for b in bars]
    sim = tuple(np.array([getattr(b[1], k) for b in bars]) * 100 for k in ("value", "lo", "hi"))
    plot_beside_paper(labels, sim, np.array([b[2] for b in bars]), ctx.figure(name), title)
    return f"![{title}](figures/{name})"


def _paired_budgets(sim: Sequence[int], reported: Sequence[int]) -> dict[int, int | None]:
    """The sim's budgets beside the paper's by rank (smallest with smallest): a CPU-sized study
    runs smaller budgets than the paper's."""
    return {N: (reported[i] if i < len(reported) else None) for i, N in enumerate(sorted(sim))}


def _table1(pN: int | None, method: str, quantity: str, task: str | None = None):
    if pN is None:
        return None
    return paper.number(source=paper.TABLE1, N=pN, method=method, task=task, quantity=quantity)


def _task_mean(pN: int | None, method: str, task: str) -> float:
    """The paper's mean of one task's three regions, in % (Table 1 gives the regions)."""
    if pN is None:
        return float("nan")
    return float(np.mean([_table1(pN, method, q, task).percent for q in REGIONS]))


def _main_table(ctx: _Context) -> Section:
    rs = ctx.records("main_table")
    pairs = _paired_budgets(
        {int(r["N"]) for r in rs}, sorted({n.N for n in paper.numbers(source=paper.TABLE1)})
    )
    tasks = [t for t in paper.TASKS if t.sim in {r["task"] for r in rs}]
    beside = ", ".join(f"N = {n} beside {p or NO_VALUE}" for n, p in pairs.items())
    text = [
        "Diverse sampling (K = 0) against full ACA per task and budget (the paper's ACA: K = 6 "
        "on center_rect), beside its Table 1 (successes of 20 in %; its per-task mean is the mean of "
        f"the task's three regions). The sim's budgets sit beside the paper's by rank: {beside}."
    ]
    checks = []
    for task in tasks:
        task_rs, rows = _where(rs, task=task.sim), []
        for N, pN in pairs.items():
            for m in ("diverse", "aca"):
                cell, line = _where(task_rs, N=N, method=m), [N, pN or NO_VALUE, m]
                for q in REGIONS:
                    line += [_pct(estimate(cell, q)), _paper_pct(_table1(pN, m, q, task.paper))]
                mean = _task_mean(pN, m, task.paper)
                rows.append(line + [_pct(estimate(cell, "S_mean")), _shown_pct(mean)])
            if len(tasks) > 1:
                gap = difference(
                    _where(task_rs, N=N, method="aca"), _where(task_rs, N=N, method="diverse"),
                    "S_mean",
                )  # fmt: skip
                said = _task_mean(pN, "aca", task.paper) - _task_mean(pN, "diverse", task.paper)
                claim = Claim.positive(f"{task.sim}, N = {N}: ACA - diverse > 0 (mean)")
                checks.append(Check("main_table", claim, gap, _at(said, pN)))
        headers = ["N", "paper N", "method", *(h for q in REGIONS for h in (LABELS[q], "paper"))]
        table = md_table([*headers, "mean", "paper"], rows)
        text.append(f"### {task.sim} ({task.paper})\n\n{table}")
    overall, bars = [], []
    for N, pN in pairs.items():
        sides = {m: _where(rs, N=N, method=m) for m in ("diverse", "aca")}
        said = {m: _table1(pN, m, "S_mean") for m in sides}
        est = {m: estimate(sides[m], "S_mean") for m in sides}
        gap = difference(sides["aca"], sides["diverse"], "S_mean")
        paper_gap = _at(said["aca"].value - said["diverse"].value if pN else np.nan, pN)
        claim = Claim.positive(f"N = {N}: ACA - diverse > 0 (mean over tasks and regions)")
        checks.append(Check("main_table", claim, gap, paper_gap, headline=True))
        overall.append(
            [N, pN or NO_VALUE, _pct(est["diverse"]), _paper_pct(said["diverse"]),
             _pct(est["aca"]), _paper_pct(said["aca"]), _pts(gap), paper_gap]
        )  # fmt: skip
        bars += [(f"N={N} {m}", est[m], said[m].percent if said[m] else np.nan) for m in sides]
    headers = ["N", "paper N", "diverse", "paper", "ACA", "paper", "ACA - diverse", "paper"]
    text += [
        "### Mean over tasks and regions\n\nThe paper's mean is over its four tasks (toy tidying "
        "has no counterpart in the sim) and three regions.\n\n" + md_table(headers, overall),
        _bars(ctx, "table1.png", bars, "Table 1: mean success (sim N beside the paper's by rank)"),
    ]
    means = {
        m: " / ".join(
            f"{n.value:.1f}"
            for n in paper.numbers(source=paper.TABLE1, method=m, quantity="S_mean")
        )
        for m in ("diverse", "aca")
    }
    said = f"ACA beats diverse sampling at every budget ({means['diverse']} % against {means['aca']} %)"
    return Section("Table 1: diverse against ACA", said, "\n\n".join(text), tuple(checks))


def _shown_pct(x: float) -> str:
    return f"{x:.1f} %" if np.isfinite(x) else NO_VALUE


def _at(points: float, pN: int | None) -> str:
    """The paper's difference in pts at its budget."""
    return f"{points:+.1f} pts at N = {pN}" if pN and np.isfinite(points) else NO_VALUE


def _kstar_cells(ctx: _Context, experiment: str, metric: str):
    """(label, records, K* rows of `metric`) per cell of the keys swept besides N and K."""
    keys = [k for k in dict(ctx.study.sweeps)[experiment].swept_keys if k not in ("N", "K")]
    kstar_rows = ctx.results[experiment].report.kstar_rows
    for values, rs in group_by(ctx.records(experiment), keys).items():
        match = dict(zip(keys, values, strict=True))
        rows = [
            r for r in kstar_rows
            if r["metric"] == metric and all(r[k] == v for k, v in match.items())
        ]  # fmt: skip
        yield ", ".join(f"{k} = {v}" for k, v in match.items()), rs, rows


def _peak_gap(cell) -> Estimate:
    """A regime cell's gap (best K - diverse) with the hull of its seed-bootstrap interval and
    Newcombe's over the two sides' pooled Wilson intervals."""
    episodes = None
    if cell.diverse_interval and cell.best_interval:
        episodes = newcombe_interval(
            cell.best, cell.best_interval, cell.diverse, cell.diverse_interval
        )
    return hull(cell.gap, cell.gap_ci, episodes)


def _slope_check(
    experiment: str, prefix: str, rs, metric: str, higher: bool, headline: bool
) -> Check:
    slope, interval = slope_interval(rs, metric, higher)
    target = theory_slope(int(rs[0]["d"]))
    text = f"{prefix}log-log slope of the smoothed K* ({metric}) within ±{SLOPE_TOLERANCE} of "
    claim = Claim.band(text + f"d/(d+2) = {target:.2f}", target, SLOPE_TOLERANCE)
    estimate_ = Estimate(slope, *interval)
    return Check(experiment, claim, estimate_, "- (the bound's prediction)", headline, rate=False)


def _ci(r: Mapping, key: str) -> str:
    return f"{r[key]:g} [{r[key + '_lo']:g}, {r[key + '_hi']:g}]"


def _anchor_count(ctx: _Context) -> Section:
    text = [
        f"The paper: {paper.STATEMENTS['anchor_count']}. The sim: S mean against K per budget "
        "(Stage 1 only, K = 0 the diverse baseline), K* with its bootstrap interval over seeds, "
        "the best K against diverse, and the slope of K* against N beside the bound's d/(d+2)."
    ]
    checks = []
    for label, rs, rows in _kstar_cells(ctx, "anchor_count", "S_mean"):
        prefix = f"{label}, " if label else ""
        gaps = {c.N: c for c in regime_cells(rs, REGIME_DEFAULTS)}
        table = []
        for row in rows:
            N = int(row["N"])
            grid = sorted({int(r["K"]) for r in _where(rs, N=N) if int(r["K"]) > 0})
            kstar = Estimate(row["K_best"], row["K_best_lo"], row["K_best_hi"])
            text_ = f"{prefix}N = {N}: K* inside the grid K = {grid[0]}..{grid[-1]}"
            claim = Claim(text_, grid[0], grid[-1])
            checks.append(Check("anchor_count", claim, kstar, "inverted U", True, rate=False))
            cell = gaps.get(N)
            if cell is not None and np.isfinite(cell.gap):
                claim = Claim.positive(f"{prefix}N = {N}: best K ({cell.best_K}) - diverse > 0")
                checks.append(Check("anchor_count", claim, _peak_gap(cell), "peak above K = 0"))
            flagged = row["under_trained"]
            table.append(
                [N, _ci(row, "K_best"), _ci(row, "K_smooth"), f"{100 * row['best']:.1f} %",
                 _shown_pct(100 * row["baseline_K0"]), row["p_interior"],
                 f"built on {flagged} under-trained trials" if flagged else "ok"]
            )  # fmt: skip
        if len(rows) >= 2:
            checks.append(_slope_check("anchor_count", prefix, rs, "S_mean", True, False))
        headers = [
            "N",
            "K* = best K >= 1 [95% CI]",
            "K* smoothed [CI]",
            "best S",
            "K = 0 S",
            "P(interior)",
        ]
        table_md = md_table([*headers, "gate"], table)
        text.append(f"### {label}\n\n{table_md}" if label else table_md)
    text += _copy_figures(ctx, "anchor_count", "success_vs_K_S_mean_*.png")
    text += _copy_figures(ctx, "anchor_count", "kstar_vs_N_S_mean_*.png")
    said = "an inverted U in K at every budget: K* inside the K grid"
    return Section("The inverted U: K* per budget", said, "\n\n".join(text), tuple(checks))


def _diverse_baseline(ctx: _Context, N: int, task: str) -> tuple[list[Record], str]:
    """The study's diverse trials at (N, task): the main table's, else the anchor count's K = 0."""
    rs = _where(ctx.records("main_table"), N=N, task=task, method="diverse")
    if rs:
        return rs, "main_table"
    rs = [r for r in _where(ctx.records("anchor_count"), N=N, task=task) if int(r["K"]) == 0]
    return rs, "anchor_count"


def _layout(ctx: _Context) -> Section:
    text = [f"The paper (N = 100, K = 6): {paper.STATEMENTS['layout']}."]
    top_left = paper.number(source=paper.TEXT_LAYOUT, layout="top_left")
    diverse_s3 = paper.number(source=paper.TEXT_LAYOUT, method="diverse")
    checks = []
    for (N, task), cell_rs in group_by(ctx.records("layout"), ("N", "task")).items():
        sides = {
            lay: _where(cell_rs, layout=lay) for lay in dict.fromkeys(r["layout"] for r in cell_rs)
        }
        layouts = list(sides)
        base, source = _diverse_baseline(ctx, N, task)
        if base:
            sides[f"diverse (from {source})"] = base
        rows, bars = [], []
        for name, side in sides.items():
            said = top_left if name == "top_left" else diverse_s3 if side is base else None
            metrics = [_pct(estimate(side, q)) for q in (*REGIONS, "S_mean")]
            rows.append([name, *metrics, f"S@3 {_paper_pct(said)}" if said else NO_VALUE])
            bars.append(
                (name.split(" ")[0], estimate(side, "S_3"), said.percent if said else np.nan)
            )
        headers = ["layout", *(LABELS[q] for q in (*REGIONS, "S_mean")), "paper"]
        text.append(f"### N = {N}, {task}\n\n" + md_table(headers, rows))
        if not base:
            text.append(f"No diverse trials at N = {N} ({task}) in this study: no comparison.")
        for lay in layouts if base else ():
            for q in REGIONS:
                said = "every layout beats diverse"
                if (lay, q) == ("top_left", "S_3"):
                    gap = top_left.percent - diverse_s3.percent
                    said = f"{gap:+.1f} pts ({top_left.percent:.1f} vs {diverse_s3.percent:.1f} %)"
                claim = Claim.positive(f"N = {N}: {lay} - diverse > 0 ({LABELS[q]})")
                checks.append(Check("layout", claim, difference(sides[lay], base, q), said, True))
        for central in ("center_rect", "center_circle"):
            for other in ("top_left", "spread"):
                if central in sides and other in sides:
                    claim = Claim.positive(f"N = {N}: {central} - {other} > 0 (mean)")
                    gap = difference(sides[central], sides[other], "S_mean")
                    checks.append(Check("layout", claim, gap, "centralised layouts best"))
        if {"center_rect", "center_circle"} <= sides.keys():
            text_ = f"N = {N}: center_rect - center_circle within ±{100 * MIN_GAP:.0f} pts (mean)"
            gap = difference(sides["center_rect"], sides["center_circle"], "S_mean")
            checks.append(Check("layout", Claim.band(text_, 0.0, MIN_GAP), gap, "marginal"))
        text.append(_bars(ctx, f"layout_N{N}_{task}.png", bars, f"Layout: S@3 at N = {N}"))
    said = "every layout beats the diverse baseline in every region"
    return Section("Anchor layout", said, "\n\n".join(text), tuple(checks))


def _nearest(values: Sequence[int], target: float, N: int) -> int | None:
    """The value nearest `target`, None where none lies within 5 % of N of it."""
    best = min(values, key=lambda v: abs(v - target))
    return best if abs(best - target) <= 0.05 * N else None


def _ordered(points: Mapping[float, paper.Number]):
    """(higher, lower) share of the budget for every pair of the paper's points that differ."""
    for a, b in combinations(sorted(points), 2):
        if points[a].value != points[b].value:
            yield (a, b) if points[a].value > points[b].value else (b, a)


def _budget_check(rs, pair: tuple[int, int], q: str, said: str, headline: bool) -> Check:
    """The claim that the anchor budget pair[0] beats pair[1] on q."""
    (hi, lo), N = pair, rs[0]["N"]
    claim = Claim.positive(f"N = {N}: N_A = {hi} - N_A = {lo} > 0 ({LABELS[q]})")
    gap = difference(_where(rs, N_A=hi), _where(rs, N_A=lo), q)
    return Check("anchor_budget", claim, gap, said, headline)


def _anchor_budget(ctx: _Context) -> Section:
    text = [
        f"The paper (N = 100, K = 6): {paper.STATEMENTS['anchor_budget']}. The sim's N_A sit "
        "beside the paper's at the same share of the budget (within 5 % of N)."
    ]
    reported = paper.numbers(source=paper.TEXT_BUDGET)
    best = paper.number(source=paper.TEXT_BUDGET, quantity="S_mean")
    shares = sorted({n.N_A / n.N for n in reported})
    checks = []
    for (N,), cell_rs in group_by(ctx.records("anchor_budget"), ("N",)).items():
        values = sorted({int(r["N_A"]) for r in cell_rs})
        at = {f: v for f in shares if (v := _nearest(values, f * N, N)) is not None}
        rows, bars = [], []
        for v in values:
            side = _where(cell_rs, N_A=v)
            said = [n for n in reported if at.get(n.N_A / n.N) == v]
            words = ", ".join(
                f"{LABELS[n.quantity]} {n.percent:.1f} % (N_A = {n.N_A})" for n in said
            )
            metrics = [_pct(estimate(side, q)) for q in ("S_1", "S_3", "S_mean")]
            rows.append([v, f"{v / N:.2f}", side[0]["method"], *metrics, words or NO_VALUE])
            for q in ("S_1", "S_3"):
                n = next((n for n in said if n.quantity == q), None)
                bars.append((f"N_A={v} {LABELS[q]}", estimate(side, q), n.percent if n else np.nan))
        headers = ["N_A", "N_A / N", "method", "S@1", "S@3", "mean", "paper"]
        text.append(f"### N = {N}\n\n" + md_table(headers, rows))
        f_best = best.N_A / best.N
        for f in shares:
            if f != f_best and {f, f_best} <= at.keys():
                said = f"N_A = {best.N_A} has the best mean ({best.value:.1f} %)"
                checks.append(_budget_check(cell_rs, (at[f_best], at[f]), "S_mean", said, True))
        for q in ("S_1", "S_3"):
            points = {n.N_A / n.N: n for n in reported if n.quantity == q and n.N_A / n.N in at}
            for hi, lo in _ordered(points):
                said = f"{points[hi].value:.1f} vs {points[lo].value:.1f} % (N_A = {points[hi].N_A}, {points[lo].N_A})"
                checks.append(_budget_check(cell_rs, (at[hi], at[lo]), q, said, False))
        text.append(_bars(ctx, f"anchor_budget_N{N}.png", bars, f"Anchor budget at N = {N}"))
    said = "N_A = 80 of 100 gives the best mean"
    return Section("Anchor budget N_A", said, "\n\n".join(text), tuple(checks))


def _ablation(ctx: _Context) -> Section:
    rs = ctx.records("ablation")
    table2 = paper.numbers(source=paper.TABLE2)
    neither, both = (
        paper.number(source=paper.TABLE2, method=m, quantity="S_mean") for m in (None, "aca")
    )
    text = [
        f"The paper (Table 2, N = 100, K = 6): {paper.STATEMENTS['ablation']}, "
        f"{neither.value:.1f} -> {both.value:.1f} % from neither to both. Its no-mining, "
        "no-residual corner (random probes with a full fine-tune) has no method of its own in "
        "the sim; `anchor` (Stage 1 alone) is the sim's reference row, with no paper counterpart."
    ]
    rows, bars = [], []
    for name in dict.fromkeys([*(n.method for n in table2), *(r["method"] for r in rs)]):
        side = _where(rs, method=name) if name else []
        said = {n.quantity: n for n in table2 if n.method == name}
        line = [name or NO_VALUE, next(iter(said.values())).condition if said else "Stage 1 only"]
        for q in (*REGIONS, "S_mean"):
            line += [_pct(estimate(side, q)), _paper_pct(said.get(q))]
        rows.append(line)
        mean = said["S_mean"].value if "S_mean" in said else np.nan
        bars.append((name or "neither", estimate(side, "S_mean"), mean))
    headers = [
        "method",
        "paper row",
        *(h for q in (*REGIONS, "S_mean") for h in (LABELS[q], "paper")),
    ]
    text += [md_table(headers, rows), _bars(ctx, "ablation.png", bars, "Ablation: mean success")]
    ran = {r["method"] for r in rs}
    means = {n.method: n for n in table2 if n.quantity == "S_mean" and n.method in ran}
    checks = []
    for a, b in combinations(means, 2):
        hi, lo = (a, b) if means[a].value > means[b].value else (b, a)
        gap = difference(_where(rs, method=hi), _where(rs, method=lo), "S_mean")
        said = f"{means[hi].value:.1f} vs {means[lo].value:.1f} %"
        claim = Claim.positive(f"{hi} - {lo} > 0 (mean)")
        checks.append(Check("ablation", claim, gap, said, headline=hi == "aca"))
    said = "the full method (mining and residual) beats either ablation"
    return Section("Table 2: mining x residual", said, "\n\n".join(text), tuple(checks))


def _theory_check(ctx: _Context) -> Section:
    text = [
        "The bound predicts K* ~ N^(d/(d+2)): on the analytic surrogate the log-log slope of "
        "the smoothed K* (on err_max, the worst-case error the bound speaks about) should sit "
        f"within ±{SLOPE_TOLERANCE} of d/(d+2). The paper states the bound and reports no "
        "slope of its own. The last column is the bound's scale (L^2 N / sigma^2)^(d/(d+2)), "
        "constants left out."
    ]
    checks = []
    for label, rs, rows in _kstar_cells(ctx, "theory_check", "err_max"):
        label = label or f"d = {rs[0]['d']}"
        checks.append(_slope_check("theory_check", f"{label}: ", rs, "err_max", False, True))
        table = [
            [r["N"], _ci(r, "K_best"), _ci(r, "K_smooth"), r.get("theory_scale", NO_VALUE)]
            for r in rows
        ]
        headers = ["N", "K* = best K >= 1 [95% CI]", "K* smoothed [CI]", "theory scale"]
        text.append(f"### {label}\n\n" + md_table(headers, table))
    text += _copy_figures(ctx, "theory_check", "kstar_vs_N_err_max_*.png")
    said = "(the bound) K* ~ N^(d/(d+2)) for every d"
    return Section("Theory check on the surrogate", said, "\n\n".join(text), tuple(checks))


def _regime_map(ctx: _Context) -> Section:
    rows = ctx.results["regime_map"].report.regime_rows
    text = [
        "Where the coverage-density trade-off flips: the regime sweep's regime map (its "
        "report's Regime map section and regimes.csv: diverse sampling against the best anchor "
        "count per regime, budget and anchor method, by that section's own rule). The paper "
        "measured one regime, its own robot and operators, and has no counterpart."
    ]
    by_verdict: dict[str, list[str]] = {}
    for r in rows:
        gap = _pts(Estimate(r["gap"], r["gap_lo"], r["gap_hi"]))
        cell = f"{r['regime']}, N = {r['N']} ({r['method']}, best K = {r['K_best']}): gap {gap}"
        by_verdict.setdefault(r["verdict"], []).append(cell)
    for name, cells in by_verdict.items():
        text.append(
            f"**{name}** in {len(cells)} of {len(rows)} cells:\n\n"
            + "\n".join(f"- {c}" for c in cells)
        )
    flagged = sum(int(r["under_trained"]) > 0 for r in rows)
    text.append(
        f"Credibility gate: {flagged} of {len(rows)} cells hold under-trained trials (a verdict "
        "there speaks of the training recipe)."
    )
    text += _copy_figures(ctx, "regime_map", "regime_map_*.png")
    counts = ", ".join(f"{name} in {len(c)}" for name, c in by_verdict.items())
    summary = f"{counts} of {len(rows)} cells" if rows else "no cells"
    return Section("Regime map", "- (no counterpart)", "\n\n".join(text), summary=summary)


SECTIONS: dict[str, Callable[[_Context], Section]] = {
    "main_table": _main_table,
    "anchor_count": _anchor_count,
    "layout": _layout,
    "anchor_budget": _anchor_budget,
    "ablation": _ablation,
    "theory_check": _theory_check,
    "regime_map": _regime_map,
}
"""Each experiment's section of the index, in the paper's order."""


_PLURAL = {"agrees": "agree", "disagrees": "disagree", "inconclusive": "inconclusive"}


def _overview(sections: Sequence[Section], low_power: bool) -> str:
    rows = []
    for s in sections:
        found = [c.verdict for c in s.headline]
        counts = ", ".join(f"{found.count(v)} {_PLURAL[v]}" for v in VERDICTS if found.count(v))
        sim = f"{counts} of {len(found)} checks" if found else s.summary
        rows.append(
            [s.title, s.said, sim, _marked(conjunction(found), low_power) if found else NO_VALUE]
        )
    return md_table(["experiment", "the paper's claim", "sim", "verdict"], rows)


def _sweeps_table(ctx: _Context) -> str:
    rows = []
    for experiment, sweep in ctx.study.sweeps:
        s = ctx.results[experiment]
        flagged = sum(float(r.get("under_trained", 0.0)) > 0 for r in s.report.records)
        rows.append(
            [experiment, f"`{sweep.name}`", f"`{sweep.path}`", s.total, len(s.report.records),
             s.ran, s.reused, len(s.failures), flagged, s.experiment_id, s.parent_run_id]
        )  # fmt: skip
    headers = ["experiment", "sweep", "file", "trials", "finished", "ran now", "reused"]
    headers += ["failed", "under-trained", "MLflow experiment", "sweep run"]
    return md_table(headers, rows)


def paper_table() -> str:
    """Every number of analysis.paper, with its source, as a Markdown table."""
    fields = ("source", "quantity", "value", "unit", "N", "method", "K", "task", "N_A", "layout")
    fields += ("condition",)

    def shown(x: object) -> object:
        return NO_VALUE if x in (None, "") else f"{x:g}" if isinstance(x, float) else x

    return md_table(fields, [[shown(getattr(n, f)) for f in fields] for n in paper.NUMBERS])


def write_index(study: Study, summaries: Sequence[SweepSummary], folder: Path) -> StudyIndex:
    """Writes folder/index.md and its figures from the summaries of the study's sweeps."""
    shutil.rmtree(folder / "figures", ignore_errors=True)  # an earlier run's figures go
    (folder / "figures").mkdir(parents=True)
    results = {experiment: s for (experiment, _), s in zip(study.sweeps, summaries, strict=True)}
    ctx = _Context(study, results, folder)
    sections = [section(ctx) for experiment, section in SECTIONS.items() if experiment in results]
    overview = _overview(sections, study.low_power)
    head = [f"# Study `{study.name}`", study.description, LOW_POWER if study.low_power else ""]
    head += [
        f"File `{study.path}`: {len(study.trials())} distinct trials over {len(summaries)} sweeps "
        "(a trial two sweeps share runs once, and the other reuses its run).",
        f"## Verdicts\n\n{overview}",
        f"## How a verdict is reached\n\n{RULE}",
        f"## Sweeps and their MLflow runs\n\n{_sweeps_table(ctx)}",
    ]
    body = [
        f"## {s.title}\n\n{s.body}"
        + (f"\n\n{_checks_table(s.checks, study.low_power)}" if s.checks else "")
        for s in sections
    ]
    tail = (
        "## The paper's numbers\n\nEvery number the paper reports, as `analysis/paper.py` "
        "holds it (successes of 20 trajectories, or % as printed), with its source.\n\n"
        + paper_table()
    )
    markdown = "\n\n".join([*filter(None, head), *body, tail]) + "\n"
    path = folder / "index.md"
    path.write_text(markdown)
    checks = tuple(c for s in sections for c in s.checks)
    return StudyIndex(path, markdown, checks, overview)
