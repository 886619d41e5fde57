"""The methods a trial may run and the mining rules they choose boundary probes by, each a
record of what it does; every site asks the record.

Stage 1 trains on anchor (or, for `diverse`, fresh uniform) demonstrations. A method with a
Stage 2 then spends probes and boundary demonstrations: it mines k probes by its rule (the
top-k teacher-forced deviation, or k at random) and trains on them and their expansion, as a
LoRA residual on the frozen Stage-1 policy or as a full fine-tune. The sim worker and the
surrogate both mine through `choose_boundary`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

Stage2 = Literal["none", "lora", "full"]


@dataclass(frozen=True)
class MiningRule:
    name: str
    label: str
    """The rule as the report's tables spell it."""
    choose: Callable[[np.ndarray, np.ndarray, int, np.random.Generator], np.ndarray]
    """(deviation (N_probe,), probe conditions (N_probe, d) in unit coordinates, k, the trial's
    mining stream) -> (k,) distinct probe indices. Draws only what it needs from the stream,
    which the trial goes on using after it."""


def _largest(deviation: np.ndarray, points: np.ndarray, k: int, rng) -> np.ndarray:
    # Largest first, ties to the lower index; a NaN (a policy that diverged there) counts as
    # the largest, as a descending torch.sort ranks it.
    return np.lexsort((-deviation, ~np.isnan(deviation)))[:k]


def _at_random(deviation: np.ndarray, points: np.ndarray, k: int, rng) -> np.ndarray:
    return rng.choice(len(deviation), k, replace=False)


MINING_RULES: dict[str, MiningRule] = {
    "top_k": MiningRule("top_k", "top-k deviation", _largest),
    "random": MiningRule("random", "random probes", _at_random),
}
NO_MINING = "none"
"""The mining of a method without Stage 2."""


def choose_boundary(
    rule: str, deviation: np.ndarray, points: np.ndarray, k: int, rng: np.random.Generator
) -> np.ndarray:
    """Indices (k,) of the boundary probes mining rule `rule` picks (see MiningRule.choose)."""
    deviation = np.asarray(deviation)
    if not 0 <= k <= len(deviation):
        raise ValueError(f"k: k = {k} must be in 0..{len(deviation)} (the number of probes)")
    return MINING_RULES[rule].choose(deviation, np.asarray(points), k, rng)


@dataclass(frozen=True)
class Method:
    name: str
    mining: str
    """A rule of MINING_RULES, or NO_MINING."""
    stage2: Stage2
    anchors: bool = True
    """Whether Stage 1 repeats demonstrations at K anchor conditions (False: K = 0)."""

    def __post_init__(self) -> None:
        if self.mining != NO_MINING and self.mining not in MINING_RULES:
            raise ValueError(
                f"method {self.name!r}: unknown mining rule {self.mining!r}; use one of "
                f"{', '.join([NO_MINING, *MINING_RULES])}"
            )
        if (self.mining == NO_MINING) != (self.stage2 == "none"):
            raise ValueError(
                f"method {self.name!r}: mining and Stage 2 come together or not at all"
            )

    @property
    def has_stage2(self) -> bool:
        """Spends probes and boundary demonstrations (N_probe, N_bd, k) after Stage 1."""
        return self.stage2 != "none"


METHODS: dict[str, Method] = {
    "diverse": Method("diverse", NO_MINING, "none", anchors=False),
    "anchor": Method("anchor", NO_MINING, "none"),
    "aca": Method("aca", "top_k", "lora"),
    "aca_random": Method("aca_random", "random", "lora"),
    "aca_fullft": Method("aca_fullft", "top_k", "full"),
}


def method(name: str) -> Method:
    """The record of method `name`."""
    if name not in METHODS:
        raise ValueError(f"method: unknown method {name!r}; use one of {', '.join(METHODS)}")
    return METHODS[name]
