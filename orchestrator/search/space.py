"""The budget-split search space, the objective and a study's fingerprint (pure: no I/O).

Feasible by construction (STYLE §12): every sampled point is a valid split, so no trial is
wasted on a penalty. With K drawn first, the rest of the budget is broken like a stick:

    K       integer in [1, K_max], log scale       K_max = N - 1 with Stage 2, else N
    N_A     = K + round(anchor_frac * (N - 1 - K))  in [K, N - 1]: K <= N_A, one demo left
    N_probe = 1 + round(probe_frac * (N - N_A - 1)) in [1, N - N_A]
    N_bd    = N - N_A - N_probe                     >= 0, so N_A + N_probe + N_bd = N
    k       = 1 + round(mined_frac * (N_probe - 1)) in [1, N_probe]
    layout  categorical; radius log-uniform; lora_rank categorical (optional)

Methods without Stage 2 (`anchor`) search K and the layout only, with N_A = N. The fractions
have fixed [0, 1] ranges, so the distributions never change between trials and multivariate
TPE models every parameter jointly.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from types import MappingProxyType
from typing import Any

from core.layouts import LAYOUTS
from core.regions import REGION_KEYS
from workers.spec import TrialSpec

SPACE_VERSION = 1
"""Bumped whenever the parameterisation changes, so older studies are refused, not mixed."""
RADIUS_RANGE = (0.02, 0.3)
"""Expansion radius bounds, in units of P's side (log-uniform)."""
REGION_AREAS = (0.25, 0.5, 0.9)
"""Shares of P covered by S@1, S@2, S@3: the `weighted` objective's default weights."""
OBJECTIVES = ("mean", "s3", "weighted")
SEARCHED = ("N", "K", "N_A", "N_probe", "N_bd", "k", "seed")
"""Spec fields the search always sets itself (from --N, the space and --seeds)."""


def _part(fraction: float, whole: int) -> int:
    """round(fraction * whole), half up (Python's round() goes to even), in [0, whole]."""
    return min(whole, max(0, math.floor(fraction * whole + 0.5)))


@dataclass(frozen=True)
class Split:
    """One point of the space: the budget split and the searched settings (None: fixed)."""

    K: int
    N_A: int
    N_probe: int
    N_bd: int
    k: int
    layout: str | None = None
    radius: float | None = None
    rank: int | None = None

    def overrides(self) -> dict[str, Any]:
        """The TrialSpec fields this point sets (nested as TrialSpec takes them)."""
        out: dict[str, Any] = {
            "K": self.K,
            "N_A": self.N_A,
            "N_probe": self.N_probe,
            "N_bd": self.N_bd,
            "k": self.k,
        }
        if self.layout is not None:
            out["layout"] = self.layout
        if self.radius is not None:
            out["radius"] = self.radius
        if self.rank is not None:
            out["lora"] = {"rank": self.rank}
        return out


@dataclass(frozen=True)
class SearchSpace:
    """The space for budget N; an empty `layouts` / `ranks` or `radius=None` leaves that
    setting out (fixed by the plan's fields)."""

    N: int
    stage2: bool
    layouts: tuple[str, ...] = tuple(LAYOUTS)
    radius: tuple[float, float] | None = RADIUS_RANGE
    ranks: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        unknown = [name for name in self.layouts if name not in LAYOUTS]
        if unknown:
            raise ValueError(f"layouts: unknown {unknown}; use some of {', '.join(LAYOUTS)}")
        if self.radius is not None and not 0 < self.radius[0] < self.radius[1] <= 1:
            raise ValueError(f"radius: need 0 < low < high <= 1, got {self.radius}")
        if any(r < 1 for r in self.ranks):
            raise ValueError(f"ranks: need ranks >= 1, got {self.ranks}")

    @property
    def min_N(self) -> int:
        """The smallest budget with at least two K values (and, with Stage 2, one probe)."""
        return 3 if self.stage2 else 2

    @property
    def K_max(self) -> int:
        return self.N - 1 if self.stage2 else self.N

    def suggest(self, trial) -> Split:
        """Draws one split from an Optuna trial (a live Trial, or a FixedTrial in tests)."""
        N = self.N
        K = trial.suggest_int("K", 1, self.K_max, log=True)
        layout = trial.suggest_categorical("layout", self.layouts) if self.layouts else None
        if not self.stage2:
            return Split(K, N, 0, 0, 0, layout)
        N_A = K + _part(trial.suggest_float("anchor_frac", 0.0, 1.0), N - 1 - K)
        N_probe = 1 + _part(trial.suggest_float("probe_frac", 0.0, 1.0), N - N_A - 1)
        k = 1 + _part(trial.suggest_float("mined_frac", 0.0, 1.0), N_probe - 1)
        radius = None
        if self.radius is not None:
            radius = trial.suggest_float("radius", *self.radius, log=True)
        rank = trial.suggest_categorical("lora_rank", self.ranks) if self.ranks else None
        return Split(K, N_A, N_probe, N - N_A - N_probe, k, layout, radius, rank)

    def corners(self) -> list[dict[str, Any]]:
        """FixedTrial params at the ends of every range (validates a plan before it runs)."""
        out = []
        for K in (1, self.K_max):
            for frac in (0.0, 1.0):
                p: dict[str, Any] = {"K": K}
                if self.layouts:
                    p["layout"] = self.layouts[0]
                if self.stage2:
                    p |= {"anchor_frac": frac, "probe_frac": 1 - frac, "mined_frac": frac}
                    if self.radius is not None:
                        p["radius"] = self.radius[int(frac)]
                    if self.ranks:
                        p["lora_rank"] = self.ranks[-int(frac)]
                out.append(p)
        return out


@dataclass(frozen=True)
class Objective:
    """What a trial maximises: sum_i w_i S@i / sum_i w_i, each S@i averaged over the seeds.

    Weights stay unnormalised (mean: 1, 1, 1), so equal success counts give bit-equal values
    and ties between trials stay ties rather than rounding noise."""

    name: str
    weights: tuple[float, float, float]

    @classmethod
    def make(cls, name: str, weights: Sequence[float] | None = None) -> Objective:
        if name not in OBJECTIVES:
            raise ValueError(f"unknown objective {name!r}; use one of {', '.join(OBJECTIVES)}")
        if weights is not None and name != "weighted":
            raise ValueError("weights apply to the 'weighted' objective only")
        if name == "mean":
            return cls(name, (1.0, 1.0, 1.0))
        if name == "s3":
            return cls(name, (0.0, 0.0, 1.0))
        w = tuple(float(x) for x in (weights if weights is not None else REGION_AREAS))
        if len(w) != 3 or min(w) < 0 or sum(w) <= 0:
            raise ValueError(f"weights: need three values >= 0 with a positive sum, got {w}")
        return cls(name, w)

    def value(self, metrics: Mapping[str, float]) -> float:
        total = sum(w * float(metrics[key]) for w, key in zip(self.weights, REGION_KEYS))
        return float(total / sum(self.weights))

    @property
    def label(self) -> str:
        """The value's name where a dashboard shows it (MLflow metric names spell S@i S_i)."""
        if self.name == "mean":
            return "S_mean (the mean of S@1..S@3)"
        if self.name == "s3":
            return "S_3 (S@3)"
        return "S@1..S@3 weighted " + ", ".join(f"{w:g}" for w in self.weights)


def merge(base: Mapping[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """base with extra laid over it, nested mappings merged key by key."""
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def _digest(value: Any) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:12]


@dataclass(frozen=True)
class SearchPlan:
    """What one study searches: fixed spec fields, the space, the objective and its seeds."""

    fixed: Mapping[str, Any]
    """TrialSpec fields held constant (base, task, --set), without the SEARCHED ones."""
    space: SearchSpace
    objective: Objective
    seeds: tuple[int, ...]

    def __post_init__(self) -> None:
        # A read-only view keeps the fixed fields from being changed behind the fingerprint.
        object.__setattr__(self, "fixed", MappingProxyType(dict(self.fixed)))

    def specs(self, split: Split) -> list[TrialSpec]:
        """One TrialSpec per seed (common random numbers: every trial sees the same seeds)."""
        fields = merge(self.fixed, {"N": self.space.N, **split.overrides()})
        return [TrialSpec(**fields, seed=s) for s in self.seeds]

    def example(self) -> TrialSpec:
        """The first seed's trial at the space's first corner: what every trial of the search
        shares, the searched fields apart."""
        from optuna.trial import FixedTrial

        return self.specs(self.space.suggest(FixedTrial(self.space.corners()[0])))[0]

    def describe(self) -> dict[str, Any]:
        """Everything that gives a trial's value its meaning, as the JSON a study stores (tuples
        become lists, so a stored copy compares equal to a fresh one)."""
        plain = {
            "version": SPACE_VERSION,
            "space": asdict(self.space),
            "fixed": dict(self.fixed),
            "objective": asdict(self.objective),
            "seeds": self.seeds,
        }
        return json.loads(json.dumps(plain))

    def fingerprint(self) -> str:
        return _digest(self.describe())

    def family(self) -> str:
        """The fingerprint without the budget: studies of one family differ in N only."""
        d = self.describe()
        d["space"] = {k: v for k, v in d["space"].items() if k != "N"}
        return _digest(d)


def differences(old: Mapping[str, Any], new: Mapping[str, Any], limit: int = 3) -> str:
    """'key: old -> new' for the first `limit` differing leaves of two describe() dicts."""

    def leaves(d: Any, prefix: str = "") -> dict[str, Any]:
        if not isinstance(d, Mapping):
            return {prefix: d}
        out: dict[str, Any] = {}
        for k, v in d.items():
            out |= leaves(v, f"{prefix}.{k}" if prefix else str(k))
        return out

    a, b = leaves(old), leaves(new)
    keys = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    text = [f"{k}: {a.get(k, '-')} -> {b.get(k, '-')}" for k in keys[:limit]]
    more = f" and {len(keys) - limit} more" if len(keys) > limit else ""
    return ", ".join(text) + more
