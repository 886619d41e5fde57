"""Study files: the paper's experiments, each a sweep file, to run in one invocation.

    name: paper_cpu       # optional: the MLflow experiment study_<name> and reports/study_<name>/
                          # (default: the file stem)
    description: text     # optional
    low_power: true       # optional: the index says so at its top and marks every verdict
    sweeps:               # required: experiment -> sweep file, relative to this file, in run order
      main_table: ../sweeps/main_table.yaml
      theory_check: ../sweeps/theory_check.yaml

The experiments are EXPERIMENTS; a study runs any of them, each at most once. A trial that two
sweeps list (one trial id) runs once, in the first sweep that lists it; the others reuse its
run (orchestrator.study.run). Every problem is a BadInput naming the file, the key and the fix,
raised before anything is written; a problem in a sweep file names that file.
"""

from __future__ import annotations

import difflib
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from orchestrator.engine.errors import BadInput
from orchestrator.engine.sweepfile import (
    Sweep,
    Trial,
    YamlFile,
    check_description,
    check_name,
    load_sweep,
    read_yaml,
    validation_problem,
)

EXPERIMENTS = (
    "main_table",
    "anchor_count",
    "layout",
    "anchor_budget",
    "ablation",
    "theory_check",
    "regime_map",
)
"""The paper's experiments a study can run (docs/architecture.md), as its index knows them."""
Experiment = Literal[EXPERIMENTS]
STUDY_FILE = YamlFile(
    "study file",
    "studies/",
    "studies/paper_cpu.yaml",
    ("name", "description", "low_power", "sweeps"),
)


class _File(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)

    name: str | None = None
    description: str = ""
    low_power: bool = False
    sweeps: dict[Experiment, str] = Field(min_length=1)


@dataclass(frozen=True)
class StudyTrial:
    """One distinct trial of a study and the sweeps that list it (the first runs it)."""

    trial: Trial
    """As the first sweep expands it (its cell names that sweep's swept keys)."""
    sweeps: tuple[str, ...]


@dataclass(frozen=True)
class Study:
    name: str
    path: Path
    description: str
    low_power: bool
    text: str
    sweeps: tuple[tuple[str, Sweep], ...]
    """(experiment, its sweep), in run order."""

    @property
    def experiment(self) -> str:
        """The MLflow experiment of the study's parent runs (and its reports folder)."""
        return f"study_{self.name}"

    @property
    def sweep_names(self) -> tuple[str, ...]:
        return tuple(s.name for _, s in self.sweeps)

    def trials(self) -> dict[str, StudyTrial]:
        """trial id -> the trial, each once, in the order the sweeps run them."""
        listed: dict[str, tuple[Trial, list[str]]] = {}
        for _, sweep in self.sweeps:
            for t in sweep.trials:
                listed.setdefault(t.spec.trial_id, (t, []))[1].append(sweep.name)
        return {tid: StudyTrial(t, tuple(names)) for tid, (t, names) in listed.items()}


def _methods(s: Sweep) -> set[str]:
    return {t.spec.method for t in s.trials}


def _anchor_counts(s: Sweep) -> int:
    return len({t.spec.K for t in s.trials if t.spec.K > 0}) if "K" in s.swept_keys else 0


_NEEDS = {
    # experiment: (what its index section needs of the sweep, the problem, the fix)
    "main_table": (
        lambda s: {"diverse", "aca"} <= _methods(s),
        "needs trials of both methods diverse and aca",
        "zip them: '- {method: [diverse, aca], K: [0, 6]}'",
    ),
    "anchor_count": (
        lambda s: _anchor_counts(s) >= 3,
        "needs a K axis with three or more values K >= 1 (K* per budget)",
        "add 'K: [0, 1, 2, 4, 6, 12]' under axes",
    ),
    "layout": (
        lambda s: len({t.spec.layout for t in s.trials}) >= 2,
        "needs two or more layouts",
        "add 'layout: [center_rect, center_circle, top_left, spread]' under axes",
    ),
    "anchor_budget": (
        lambda s: len({t.spec.N_A for t in s.trials}) >= 2,
        "needs two or more anchor budgets N_A",
        "zip N_A with the method, as sweeps/anchor_budget.yaml does",
    ),
    "ablation": (
        lambda s: {"aca", "aca_random", "aca_fullft"} <= _methods(s),
        "needs the methods aca, aca_random and aca_fullft",
        "add 'method: [anchor, aca, aca_random, aca_fullft]' under axes",
    ),
    "theory_check": (
        lambda s: (
            {t.spec.kind for t in s.trials} == {"surrogate"}
            and _anchor_counts(s) >= 3
            and len({t.spec.N for t in s.trials}) >= 2
        ),
        "needs surrogate trials over a K axis (three or more K >= 1) and two or more N",
        "start from sweeps/theory_check.yaml",
    ),
    "regime_map": (
        lambda s: any(t.spec.K == 0 for t in s.trials) and any(t.spec.K > 0 for t in s.trials),
        "needs diverse (K = 0) and anchor (K >= 1) trials",
        "start from sweeps/regime_map_cpu.yaml",
    ),
}


def _validated(path: Path, data: dict) -> _File:
    try:
        return _File.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        loc = [str(p) for p in err["loc"]]
        if loc[:1] == ["sweeps"] and len(loc) > 1 and err["type"] == "literal_error":
            near = difflib.get_close_matches(loc[1], EXPERIMENTS, n=1)
            fix = f"did you mean '{near[0]}'?" if near else f"use {', '.join(EXPERIMENTS)}"
            raise BadInput(
                str(path), f"sweeps.{loc[1]}", "not one of the experiments", fix
            ) from None
        key, problem = validation_problem(e)
        raise BadInput(str(path), key, problem) from None


def load_study(path: str | Path, sets: Mapping[str, Any] | None = None) -> Study:
    """Reads and validates a study file and every sweep file it names (the module docstring),
    `sets` (--set, flat) laid over every sweep's `set` (orchestrator.engine.sweepfile.load_sweep)."""
    path = Path(path)
    text, data = read_yaml(path, STUDY_FILE)
    f = _validated(path, data)
    name = f.name or path.stem
    check_name(str(path), name)
    check_description(str(path), f.description)
    sweeps = []
    for experiment, file in f.sweeps.items():
        sweep = load_sweep(os.path.normpath(path.parent / file), sets)
        ok, problem, fix = _NEEDS[experiment]
        if not ok(sweep):
            raise BadInput(str(path), f"sweeps.{experiment}", f"{file}: {problem}", fix)
        sweeps.append((experiment, sweep))
    seen = {f"study_{name}"}
    for experiment, sweep in sweeps:
        if sweep.name in seen:
            raise BadInput(
                str(path), f"sweeps.{experiment}",
                f"the sweep name {sweep.name!r} is another experiment's too",
                "give each sweep file its own 'name:'",
            )  # fmt: skip
        seen.add(sweep.name)
    return Study(name, path, f.description, f.low_power, text, tuple(sweeps))
