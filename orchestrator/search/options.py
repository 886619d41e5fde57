"""What a search is asked to do: SearchOptions, the study's default name, and build_plan,
which turns the base, the task and the --set, --objective, --weights, --seeds and --ranks
values into a validated SearchPlan, or raises a BadInput naming the flag before anything is
written or started."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from core.layouts import LAYOUTS
from core.methods import method as method_record
from orchestrator.engine.bases import BASES, get_base
from orchestrator.engine.errors import BadInput
from orchestrator.engine.sweepfile import parse_set, validation_problem
from orchestrator.search.space import (
    OBJECTIVES,
    RADIUS_RANGE,
    SEARCHED,
    Objective,
    SearchPlan,
    SearchSpace,
    merge,
)
from workers.settings import task_names


@dataclass(frozen=True)
class SearchOptions:
    plan: SearchPlan
    study: str
    base: str
    task: str
    trials: int
    """Finished trials the study should hold."""
    storage: str
    tracking_uri: str
    sampler: str = "tpe"
    seed: int = 0
    batch: int | None = None
    """Trials asked together (one cohort); default: cohort capacity // seeds."""
    num_cpus: int | None = None
    reports_dir: Path = Path("reports")
    ray_address: str | None = None
    """The Ray cluster to join (orchestrator.engine.cluster.check_ray_address)."""


def study_name(base: str, task: str, N: int) -> str:
    return f"{base}-{task}-N{N}"


def base_name(task: str, base: str | None) -> str:
    """The named base a search runs (--base, else the task's default); BadInput if it cannot
    run the task."""
    tasks = (*task_names("sim"), *task_names("surrogate"))
    if task not in tasks:
        raise BadInput("--task", "", f"unknown task {task!r}", f"use one of {', '.join(tasks)}")
    name = base or ("surrogate" if task == "surrogate" else "franka_stack")
    if name not in BASES:
        raise BadInput("--base", "", f"unknown base {name!r}", f"use one of {', '.join(BASES)}")
    if (get_base(name)["kind"] == "surrogate") != (task == "surrogate"):
        fix = "use --base surrogate" if task == "surrogate" else "use a sim base (franka_stack)"
        raise BadInput("--base", "", f"base {name!r} does not run task {task!r}", fix)
    return name


def _parse_set(item: str) -> tuple[str, Any]:
    key = item.partition("=")[0].strip()
    if key in SEARCHED:
        raise BadInput("--set", key, "is set by the search itself", "use --N, --seeds or the space")
    return parse_set(item)


def _nested(key: str, value: Any) -> dict[str, Any]:
    head, _, sub = key.partition(".")
    return {head: {sub: value}} if sub else {head: value}


def _ranks(text: str | None, fixed_keys: set[str], kind: str, stage2: bool) -> tuple[int, ...]:
    if text is None:
        return ()
    try:
        ranks = tuple(sorted({int(r) for r in text.split(",")}))
    except ValueError:
        ranks = ()
    if not ranks or ranks[0] < 1:
        raise BadInput("--ranks", "", f"{text!r} is not a list of ranks >= 1", "write 4,8,16,32")
    if kind != "sim" or not stage2:
        raise BadInput("--ranks", "", "only sim trials of an ACA method have a Stage-2 rank")
    if "lora.rank" in fixed_keys:
        raise BadInput("--ranks", "", "lora.rank is also fixed by --set", "drop one of the two")
    return ranks


def _spec_error(e: Exception) -> str:
    if not isinstance(e, ValidationError):
        return str(e)
    key, problem = validation_problem(e)
    return f"{key}: {problem}" if key else problem


def build_plan(
    N: int,
    base: str,
    task: str,
    sets: Sequence[str] = (),
    objective: str = "mean",
    weights: str | None = None,
    seeds: int = 2,
    ranks: str | None = None,
) -> SearchPlan:
    """The plan a study searches: the base's fields, the task and --set values held fixed."""
    from optuna.trial import FixedTrial

    fields = {k: v for k, v in get_base(base).items() if k not in SEARCHED}
    fields["task"] = task
    fixed_keys = set()
    for item in sets:
        key, value = _parse_set(item)
        fields = merge(fields, _nested(key, value))
        fixed_keys.add(key)
    method = fields.get("method", "aca")
    try:
        record = method_record(str(method))
    except ValueError as e:
        raise BadInput("--set", "method", str(e).removeprefix("method: ")) from None
    if not record.anchors:
        raise BadInput(
            "--set", "method", f"{method!r} has no anchors (K = 0) to search", "use anchor or aca"
        )
    stage2 = record.has_stage2
    space = SearchSpace(
        N,
        stage2,
        layouts=() if "layout" in fixed_keys else tuple(LAYOUTS),
        radius=RADIUS_RANGE if stage2 and "radius" not in fixed_keys else None,
        ranks=_ranks(ranks, fixed_keys, str(fields.get("kind")), stage2),
    )
    if N < space.min_N:
        what = "two K values and one probe" if stage2 else "two K values"
        raise BadInput(
            "--N",
            "",
            f"N = {N} is too small for the search space of method {method!r}",
            f"use N >= {space.min_N} ({what})",
        )
    try:
        parsed = None if weights is None else [float(w) for w in weights.split(",")]
        obj = Objective.make(objective, parsed)
    except ValueError as e:
        flag = "--weights" if weights is not None and objective in OBJECTIVES else "--objective"
        raise BadInput(flag, "", str(e)) from None
    plan = SearchPlan(fields, space, obj, tuple(range(seeds)))
    try:
        for params in space.corners():
            plan.specs(space.suggest(FixedTrial(params)))
    except (ValidationError, TypeError, ValueError) as e:
        raise BadInput("--set" if sets else "--base", "", _spec_error(e)) from None
    return plan
