"""The methods a trial may run, each a record of what it does; every site asks the record.

Stage 1 trains on anchor (or, for `diverse`, fresh uniform) demonstrations. A method with a
Stage 2 then spends probes and boundary demonstrations: it mines k probes (the top-k teacher-
forced deviation, or k at random) and trains on them and their expansion, as a LoRA residual on
the frozen Stage-1 policy or as a full fine-tune.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

MethodName = Literal["diverse", "anchor", "aca", "aca_random", "aca_fullft"]
Mining = Literal["none", "top_k", "random"]
Stage2 = Literal["none", "lora", "full"]


@dataclass(frozen=True)
class Method:
    name: str
    mining: Mining
    stage2: Stage2
    anchors: bool = True
    """Whether Stage 1 repeats demonstrations at K anchor conditions (False: K = 0)."""

    def __post_init__(self) -> None:
        if (self.mining == "none") != (self.stage2 == "none"):
            raise ValueError(
                f"method {self.name!r}: mining and Stage 2 come together or not at all"
            )

    @property
    def has_stage2(self) -> bool:
        """Spends probes and boundary demonstrations (N_probe, N_bd, k) after Stage 1."""
        return self.stage2 != "none"


METHODS: dict[str, Method] = {
    "diverse": Method("diverse", "none", "none", anchors=False),
    "anchor": Method("anchor", "none", "none"),
    "aca": Method("aca", "top_k", "lora"),
    "aca_random": Method("aca_random", "random", "lora"),
    "aca_fullft": Method("aca_fullft", "top_k", "full"),
}


def method(name: str) -> Method:
    """The record of method `name`."""
    if name not in METHODS:
        raise ValueError(f"method: unknown method {name!r}; use one of {', '.join(METHODS)}")
    return METHODS[name]
