"""K* per budget, the search's beside the grid's and the theory's: fit_kstar on a study's
trials, grid_kstar from a matching sweep's results.jsonl, a BudgetRow per budget N of the
study's family, and write_search_report, which writes reports/search_<study>/ (summary.md,
kstar.png, trials.csv)."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from analysis.kstar import k_star_for_budget, smooth_peak
from analysis.theory import k_star
from orchestrator.search.options import SearchOptions
from orchestrator.search.space import SEARCHED, SearchPlan
from orchestrator.search.storage import ATTR_FAMILY, ATTR_N, METRIC_KEYS, count_trials


@dataclass(frozen=True)
class BudgetRow:
    """K* evidence of one budget N (one study of the family)."""

    N: int
    study: str
    trials: int
    best_value: float
    best_K: int
    k_fit: float
    k_fit_ci: tuple[float, float]
    grid: Any = None
    """analysis.kstar.KStar of a sweep at this N with the same fixed settings, if any."""
    grid_name: str = ""
    theory: float = float("nan")
    K: np.ndarray = field(default_factory=lambda: np.zeros(0))
    values: np.ndarray = field(default_factory=lambda: np.zeros(0))


def fit_kstar(K, values, n_boot: int = 500, seed: int = 0) -> tuple[float, tuple[float, float]]:
    """K* from the trials: the vertex of a quadratic in log K fitted to the profile (the best
    value found at each K, the other parameters at their best) around its peak, as the grid's
    smoothed K* (analysis.kstar.smooth_peak); a 95 % interval from resampling the trials."""
    K, values = np.asarray(K, dtype=np.int64), np.asarray(values, dtype=np.float64)

    def peak(idx: np.ndarray) -> float:
        ks, inverse = np.unique(K[idx], return_inverse=True)
        profile = np.full(len(ks), -np.inf)
        np.maximum.at(profile, inverse, values[idx])
        return smooth_peak(ks.astype(np.float64), profile)

    rng = np.random.default_rng(seed)
    boot = [peak(rng.integers(0, len(K), len(K))) for _ in range(n_boot)]
    lo, hi = np.nanpercentile(boot, [2.5, 97.5])
    return peak(np.arange(len(K))), (float(lo), float(hi))


def _comparable_fields(plan: SearchPlan) -> dict[str, Any]:
    """The spec fields a grid trial must share with the search to be comparable: all but the
    ones the search sets or searches."""
    flat = plan.example().flat_params()
    searched = set(SEARCHED)
    searched |= {"layout"} if plan.space.layouts else set()
    searched |= {"radius"} if plan.space.radius else set()
    searched |= {"lora.rank"} if plan.space.ranks else set()
    return {k: v for k, v in flat.items() if k not in searched}


def grid_kstar(reports_dir: Path, plan: SearchPlan, N: int):
    """(sweep name, KStar) of the first sweep report holding >= 3 K values at N with the search's
    fixed settings, on the search's objective; None if there is none."""
    fixed = _comparable_fields(plan)
    for path in sorted(Path(reports_dir).glob("*/results.jsonl")):
        if path.parent.name.startswith("search_"):
            continue
        records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        match = [
            r
            for r in records
            if int(r.get("N", -1)) == N
            and all(r.get(k) == v for k, v in fixed.items())
            and all(k in r for k in ("S_1", "S_2", "S_3"))
        ]
        if len({int(r["K"]) for r in match if int(r["K"]) > 0}) >= 3:
            for r in match:
                r["objective"] = plan.objective.value(r)
            return path.parent.name, k_star_for_budget(match, N, "objective")
    return None


def _theory(plan: SearchPlan) -> float:
    """The bound's K* (analysis.theory, C = c = 1) for the surrogate, whose L and sigma are
    known; NaN for sim trials, whose L is not."""
    f = plan.fixed
    if f.get("kind") != "surrogate":
        return float("nan")
    L = float(f.get("surrogate", {}).get("L", 1.0))
    return float(k_star(plan.space.N, L, float(f.get("sigma", 0.5)), int(f.get("d", 2))))


def budget_row(study, plan: SearchPlan, reports_dir: Path) -> BudgetRow | None:
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not trials:
        return None
    K = np.array([t.params["K"] for t in trials])
    values = np.array([t.value for t in trials])
    best = max(trials, key=lambda t: t.value)
    k_fit, ci = fit_kstar(K, values)
    grid = grid_kstar(reports_dir, plan, plan.space.N)
    name, ks = grid if grid else ("", None)
    return BudgetRow(
        N=plan.space.N,
        study=study.study_name,
        trials=len(trials),
        best_value=best.value,
        best_K=best.params["K"],
        k_fit=k_fit,
        k_fit_ci=ci,
        grid=ks,
        grid_name=name,
        theory=_theory(plan),
        K=K,
        values=values,
    )


def _family_rows(study, opts: SearchOptions, storage) -> list[BudgetRow]:
    """A row per budget N searched with this study's settings in this storage."""
    import optuna

    family = opts.plan.family()
    rows = []
    for summary in optuna.get_all_study_summaries(storage, include_best_trial=False):
        if summary.user_attrs.get(ATTR_FAMILY) != family:
            continue
        other = (
            study
            if summary.study_name == study.study_name
            else optuna.load_study(study_name=summary.study_name, storage=storage)
        )
        N = int(summary.user_attrs[ATTR_N])
        plan = replace(opts.plan, space=replace(opts.plan.space, N=N))
        row = budget_row(other, plan, opts.reports_dir)
        if row is not None:
            rows.append(row)
    return sorted(rows, key=lambda r: r.N)


def _fmt(x: float, digits: int = 1) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def kstar_table(rows: Sequence[BudgetRow]) -> str:
    head = "| N | study | trials | best value | best K | K* fit over K [95% CI] | grid K* [95% CI] | grid K* smoothed | theory K* (C = c = 1) |"
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        fit = f"{_fmt(r.k_fit)} [{_fmt(r.k_fit_ci[0])}, {_fmt(r.k_fit_ci[1])}]"
        if r.grid is not None:
            g = r.grid
            grid = f"{g.k_best} [{g.ci[0]:g}, {g.ci[1]:g}] ({r.grid_name})"
            smooth = f"{g.k_smooth:.1f}"
        else:
            grid, smooth = "- (no sweep with these settings)", "-"
        lines.append(
            f"| {r.N} | {r.study} | {r.trials} | {r.best_value:.3f} | {r.best_K} | {fit} | {grid} | {smooth} | {_fmt(r.theory)} |"
        )
    return "\n".join(lines)


def plot_kstar(rows: Sequence[BudgetRow], path: Path, title: str) -> Path:
    """Objective vs K per budget: every trial, the profile, the fitted K* (dashed), the best
    trial (star), the grid's means (dotted) and the theory's K* (grey)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for i, r in enumerate(rows):
        c = f"C{i % 10}"
        ax.scatter(r.K, r.values, s=10, color=c, alpha=0.5, label=f"N = {r.N}: trials")
        ks = np.unique(r.K)
        profile = [r.values[r.K == k].max() for k in ks]
        ax.plot(ks, profile, color=c, lw=1)
        ax.axvline(r.k_fit, color=c, ls="--", lw=1, label=f"K* fit {r.k_fit:.1f}")
        ax.plot([r.best_K], [r.best_value], marker="*", ms=14, color=c, mec="black")
        if r.grid is not None:
            ax.plot(
                r.grid.K_values,
                r.grid.mean,
                color=c,
                ls=":",
                marker=".",
                label=f"grid ({r.grid_name})",
            )
        if np.isfinite(r.theory):
            ax.axvline(r.theory, color="0.5", ls="-.", lw=1, label=f"theory {r.theory:.0f}")
    ax.set_xscale("log")
    ax.set_xlabel("K (distinct anchor conditions)")
    ax.set_ylabel("objective")
    ax.set_title(title)
    ax.legend(fontsize=7)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    return path


def _best_table(study) -> str:
    best = study.best_trial
    rows = {"trial": best.number, "value": best.value, **best.params}
    rows |= {
        k: best.user_attrs[k]
        for k in ("N_A", "N_probe", "N_bd", "k", *METRIC_KEYS)
        if k in best.user_attrs
    }
    # Shown to 3 decimals; trials.csv and the Optuna store keep the full values.
    shown = {k: f"{v:.3f}" if isinstance(v, float) else v for k, v in rows.items()}
    return "| field | value |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in shown.items())


def _write_trials_csv(study, path: Path) -> None:
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    keys = [*dict.fromkeys(k for t in trials for k in t.params)]
    attrs = ["N_A", "N_probe", "N_bd", "k", *METRIC_KEYS]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["number", "value", *keys, *attrs])
        for t in trials:
            w.writerow(
                [
                    t.number,
                    t.value,
                    *(t.params.get(k) for k in keys),
                    *(t.user_attrs.get(a) for a in attrs),
                ]
            )


def report_folder(reports_dir: Path, study: str) -> Path:
    """reports/search_<study>/, the folder of a search's report."""
    return reports_dir / f"search_{study}"


def write_search_report(study, opts: SearchOptions, storage) -> tuple[Path, list[BudgetRow]]:
    """reports/search_<study>/: summary.md (K* per budget, best trial), kstar.png, trials.csv."""
    folder = report_folder(opts.reports_dir, opts.study)
    folder.mkdir(parents=True, exist_ok=True)
    rows = _family_rows(study, opts, storage)
    plan = opts.plan
    text = [
        f"# Search `{opts.study}`",
        f"Objective `{plan.objective.name}` (weights S@1..S@3 = "
        f"{', '.join(f'{w:.3g}' for w in plan.objective.weights)}) over seeds {list(plan.seeds)}; "
        f"space fingerprint `{plan.fingerprint()}`; {count_trials(study, 'COMPLETE')} finished trials.",
        "## K* per budget",
        kstar_table(rows),
        "K* fit over K: the vertex of a quadratic in log K fitted to the best objective found at "
        "each K (the other parameters at their best) around its peak, with a 95 % bootstrap "
        "interval over trials. Grid: analysis.kstar on a sweep's reports/<sweep>/results.jsonl "
        "with the same fixed settings. Theory: analysis.theory.k_star with C = c = 1, a scale "
        "rather than a prediction (the success threshold and constants are not in it).",
    ]
    if rows:
        text.append("![K*](kstar.png)")
    if count_trials(study, "COMPLETE"):
        text += ["## Best trial", _best_table(study)]
        _write_trials_csv(study, folder / "trials.csv")
    if rows:
        plot_kstar(rows, folder / "kstar.png", f"{opts.study}: objective vs K")
    (folder / "summary.md").write_text("\n\n".join(text) + "\n")
    return folder, rows
