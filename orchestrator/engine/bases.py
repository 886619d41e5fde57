"""Named base configs: the values a sweep file overrides (`base: franka_stack`).

Each base is a plain nested mapping of TrialSpec fields, kept in one registry (BASES), checked
for a unique name as it is registered and handed out as deep copies, so no sweep can change
another's base. Budget splits (N_A, N_probe, N_bd, k) are left out on purpose: TrialSpec
derives them from N and the method, so a sweep that changes N or the method never inherits a
split that no longer adds up.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any


@dataclass(frozen=True)
class Base:
    name: str
    doc: str
    fields: MappingProxyType


BASES: dict[str, Base] = {}
"""Every base by name. Sites read it when they check a name, never a copy made at import, so a
base registered from anywhere before a sweep file is read is accepted everywhere."""


def register(name: str, doc: str, **fields: Any) -> Base:
    """Adds base `name`, described by `doc`, setting `fields` (TrialSpec fields, each settings
    group a mapping of its own)."""
    if name in BASES:
        raise ValueError(f"base: {name!r} is registered twice")
    BASES[name] = Base(name, doc, MappingProxyType(fields))
    return BASES[name]


def get_base(name: str) -> dict[str, Any]:
    """A deep copy of base `name`'s fields; KeyError names the known bases."""
    if name not in BASES:
        raise KeyError(f"unknown base {name!r}; use one of {', '.join(BASES)}")
    return copy.deepcopy(dict(BASES[name].fields))


_STACK = {
    "kind": "sim",
    "task": "stack",
    "method": "aca",
    "N": 100,
    "K": 6,
    "layout": "center_rect",
}
"""The Panda stack trial every sim base starts from."""

register(
    "surrogate",
    "The analytic surrogate trial (theory check and engine tests): milliseconds per trial.",
    kind="surrogate",
    task="surrogate",
    method="anchor",
    N=100,
    K=10,
    layout="spread",
    d=2,
)
register(
    "franka_stack",
    "Panda stack task at the default settings (GPU-sized training and evaluation).",
    **_STACK,
)
register(
    "franka_stack_cpu",
    "Panda stack sized for the 2-core CPU machine (what `make sweep` runs): the default "
    "training with its matmuls in bf16 where the CPU computes bf16 natively (train.matmul "
    "auto), fewer evaluation episodes.",
    **_STACK,
    train={"matmul": "auto"},
    eval={"episodes_per_region": 16},
)
register(
    "knn_positive_cpu",
    "The positive control at CPU size (docs/mechanisms.md): condition-local retrieval "
    "(knn, bandwidth 0.06 in unit coordinates) on demonstrations with an uncorrected 12 mm "
    "grasp offset, accepted at the task's 2 cm and scored at 1 cm; Stage-1 anchors on the "
    "covering `spread` layout, 32 evaluation episodes per region.",
    **{**_STACK, "method": "anchor", "N": 24, "K": 2, "layout": "spread"},
    policy={"kind": "knn", "bandwidth": 0.06},
    difficulty={"grasp_offset": 0.012},
    eval={"success_radius": 0.01, "episodes_per_region": 32},
)
register(
    "franka_debug",
    "The smallest sim trial that still runs every stage (smoke tests, not science).",
    **{**_STACK, "N": 20, "K": 2},
    train={
        "hidden": 32,
        "depth": 1,
        "stage1_epochs": 0.1,
        "stage2_epochs": 0.1,
        "min_steps": 10,
        "warmup_steps": 0,
        "batch_size": 64,
    },  # fmt: skip
    eval={"episodes_per_region": 8},
)
