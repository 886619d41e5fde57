"""The paper's numbers, entered once as data for the study's index to set beside the sim's.

The paper ("Escaping the Diversity Trap in Robotic Manipulation via Anchor-Centric Adaptation")
measured a real Franka Panda with teleoperated demonstrations and flow-matching VLA policies
(pi0.5 as the main backbone), each cell on 20 trajectories per task and region, object
placements uniform within the region; its S@1 / S@2 / S@3 regions are nested and central, 25 /
50 / 90 % of the workspace area, as this project's are. Every number carries its source: the
table, or the passage of the text, that reports it. Table 1 gives successes out of 20; the rest
are percentages as printed (means over the paper's four tasks).
"""

from __future__ import annotations

from dataclasses import dataclass

TRAJECTORIES = 20
"""Evaluation trajectories per task and region behind every cell."""
TABLE1, TABLE2 = "Table 1", "Table 2"
TEXT_LAYOUT, TEXT_BUDGET = "text: layout", "text: anchor budget"
TEXT_COUNT = "text: anchor count"
PROTOCOL, TRAINING = "evaluation protocol", "training settings"


@dataclass(frozen=True)
class Task:
    paper: str
    sim: str | None
    """This project's task, None where the sim has no counterpart yet."""


TASKS = (
    Task("block stacking", "stack"),
    Task("cup placement", "place"),
    Task("table cleaning", "push"),
    Task("toy tidying", None),
)


@dataclass(frozen=True)
class Number:
    """One number the paper reports."""

    source: str
    quantity: str
    """A metric (S_1, S_2, S_3, S_mean) or a setting's name."""
    value: float
    unit: str
    """'of 20' (successes out of TRAJECTORIES), '%', or the setting's own."""
    N: int | None = None
    method: str | None = None
    """The sim's method for the row (Table 2's corner without one: None)."""
    K: int | None = None
    task: str | None = None
    """The paper's task name, for per-task cells."""
    N_A: int | None = None
    layout: str | None = None
    condition: str = ""
    """What else fixes the cell, in words (Table 2's 'mining=no, residual=yes')."""

    @property
    def percent(self) -> float:
        """The value in %, for success rates."""
        return 100.0 * self.value / TRAJECTORIES if self.unit == "of 20" else self.value


_TABLE1 = (
    # N, method: successes of 20 at (S@1, S@2, S@3) for each task of TASKS, then the row's mean
    # in % over its 12 cells. K = 6, center_rect for ACA; diverse: every demo its own condition.
    (50, "diverse", ((5, 2, 0), (6, 4, 0), (2, 0, 0), (8, 4, 2)), 13.8),
    (50, "aca", ((10, 12, 9), (14, 10, 10), (7, 6, 5), (12, 10, 6)), 46.3),
    (100, "diverse", ((8, 2, 0), (14, 6, 3), (10, 2, 1), (14, 10, 6)), 31.7),
    (100, "aca", ((16, 14, 13), (18, 17, 14), (12, 11, 8), (18, 16, 17)), 72.5),
    (150, "diverse", ((14, 8, 4), (18, 13, 8), (9, 7, 4), (18, 14, 10)), 52.9),
    (150, "aca", ((17, 18, 16), (20, 20, 18), (14, 11, 9), (20, 19, 19)), 83.8),
)
_TABLE2 = (
    # mining, residual, the sim's method (None: no method of its own), S@1, S@2, S@3, mean in %
    # at N = 100, K = 6. No mining: random probes of equal size; no residual: full fine-tune.
    ("no", "no", None, 67.5, 58.8, 45.0, 57.1),
    ("no", "yes", "aca_random", 73.8, 62.5, 40.0, 58.8),
    ("yes", "no", "aca_fullft", 68.8, 66.3, 57.5, 64.2),
    ("yes", "yes", "aca", 80.0, 72.5, 65.0, 72.5),
)
_REGIONS = ("S_1", "S_2", "S_3")
_K = {"diverse": 0, "aca": 6}


def _table1() -> list[Number]:
    out = []
    for N, name, cells, mean in _TABLE1:
        for task, successes in zip(TASKS, cells, strict=True):
            out += [
                Number(TABLE1, q, v, "of 20", N, name, _K[name], task.paper)
                for q, v in zip(_REGIONS, successes, strict=True)
            ]
        out.append(Number(TABLE1, "S_mean", mean, "%", N, name, _K[name]))
    return out


def _table2() -> list[Number]:
    out = []
    for mining, residual, name, *values in _TABLE2:
        cond = f"mining={mining}, residual={residual}"
        out += [
            Number(TABLE2, q, v, "%", 100, name, 6, condition=cond)
            for q, v in zip((*_REGIONS, "S_mean"), values, strict=True)
        ]
    return out


_TEXT = (
    # Layout, N = 100, K = 6: top-left S@3 against the diverse baseline's.
    Number(TEXT_LAYOUT, "S_3", 51.0, "%", 100, "aca", 6, layout="top_left"),
    Number(TEXT_LAYOUT, "S_3", 12.5, "%", 100, "diverse", 0),
    # Anchor budget, N = 100 (K = 6): N_A = 50 drops S@1 from 80.0 % (N_A = 80) to 65.0 %.
    Number(TEXT_BUDGET, "S_1", 65.0, "%", 100, "aca", 6, N_A=50),
    Number(TEXT_BUDGET, "S_1", 80.0, "%", 100, "aca", 6, N_A=80),
    Number(TEXT_BUDGET, "S_3", 65.0, "%", 100, "aca", 6, N_A=80),
    Number(TEXT_BUDGET, "S_mean", 72.5, "%", 100, "aca", 6, N_A=80),
    Number(TEXT_BUDGET, "S_1", 82.5, "%", 100, "anchor", 6, N_A=100),
    Number(TEXT_BUDGET, "S_3", 55.0, "%", 100, "anchor", 6, N_A=100),
    # Anchor count, center_rect: the grid it ran (it gives no per-K values).
    *(Number(TEXT_COUNT, "budget", N, "demonstrations", N) for N in (50, 100, 150)),
    Number(TEXT_COUNT, "smallest K", 0, "anchors"),
    Number(TEXT_COUNT, "largest K", 12, "anchors"),
)
_SETTINGS = (
    Number(PROTOCOL, "trajectories per task and region", TRAJECTORIES, "trajectories"),
    *(
        Number(PROTOCOL, f"{q} region area", a, "% of the workspace")
        for q, a in zip(_REGIONS, (25, 50, 90), strict=True)
    ),
    Number(TRAINING, "batch size", 64, "samples"),
    Number(TRAINING, "action horizon", 16, "actions"),
    Number(TRAINING, "Stage 1 steps", 20_000, "steps"),
    Number(TRAINING, "Stage 1 warm-up", 1_500, "steps"),
    Number(TRAINING, "Stage 1 peak learning rate", 5e-5, "(Adam, linear warm-up)"),
    Number(TRAINING, "Stage 1 final learning rate", 2.5e-5, "(cosine)"),
    *(Number(TRAINING, "k", k, "mined conditions", N) for N, k in ((50, 2), (100, 3), (150, 5))),
    Number(TRAINING, "e(p) action dimensions", 7, "(L1 deviation, averaged)"),
    Number(TRAINING, "Stage 2 steps", 10_000, "steps (no warm-up)"),
    Number(TRAINING, "Stage 2 learning rate", 2.5e-5, "(cosine)"),
    Number(TRAINING, "LoRA rank", 32, ""),
    Number(TRAINING, "LoRA alpha", 32, ""),
)

NUMBERS: tuple[Number, ...] = (*_table1(), *_table2(), *_TEXT, *_SETTINGS)
"""Every number the paper reports, each once."""

STATEMENTS = {
    "layout": "every layout beats the diverse baseline in every region; the centralised layouts "
    "(center_rect, center_circle) do best, with little between the two",
    "anchor_count": "an inverted U in K at every budget, whose peak broadens as N grows (no "
    "per-K values are given)",
    "anchor_budget": "N_A = 80 of 100 gives the best mean; all 100 on the anchors gives the best "
    "S@1 but a lower S@3",
    "ablation": "mining and the residual each add to the other: the full method is best",
}
"""What the text says without numbers, in this project's words, for the index."""


def numbers(**match: object) -> list[Number]:
    """The numbers whose fields equal every `match` (e.g. source=TABLE1, N=50)."""
    return [n for n in NUMBERS if all(getattr(n, k) == v for k, v in match.items())]


def number(**match: object) -> Number | None:
    """The one number matching, None where the paper reports none."""
    found = numbers(**match)
    if len(found) > 1:
        raise ValueError(f"paper: {len(found)} numbers match {match}; name the one meant")
    return found[0] if found else None
