"""Allocation: a TrialSpec becomes anchor points, repeats per anchor and probe points.

Everything is in unit coordinates [0, 1]^d (core.workspace.to_world maps to metres). Boundary
expansion points depend on the mined boundary, so they are drawn after Stage 1 by the worker
with `policies.expansion_sampler`, shared by the sim and surrogate trials.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from analysis.theory import noise_aware_allocation, uniform_allocation
from core.layouts import layout
from workers.spec import TrialSpec


@dataclass(frozen=True)
class Allocation:
    """One trial's Stage-1 and probe conditions.

    anchors: (K, d) layout points; (0, d) when K = 0.
    repeats: (K,) n_i, summing to N_A; (0,) when K = 0.
    anchor_conditions: (N_A, d) nominal condition of every Stage-1 demonstration, anchor by anchor
        (anchor i repeated n_i times); for K = 0, N_A fresh uniform points (the diverse baseline).
    probe_conditions: (N_probe, d) uniform over P; (0, d) for methods without Stage 2.
    """

    anchors: np.ndarray
    repeats: np.ndarray
    anchor_conditions: np.ndarray
    probe_conditions: np.ndarray


@lru_cache(maxsize=512)
def _layout_cached(name: str, K: int, d: int) -> np.ndarray:
    # `spread` runs Lloyd iterations (~0.5 s at K = 100); sweeps ask for one (name, K, d) often.
    points = layout(name, K, d)
    points.setflags(write=False)
    return points


def anchor_points(name: str, K: int, d: int) -> np.ndarray:
    """(K, d) layout points ((0, d) for K = 0), cached and read-only."""
    return np.zeros((0, d)) if K == 0 else _layout_cached(name, K, d)


def repeats(spec: TrialSpec, sigma_i: np.ndarray | None = None) -> np.ndarray:
    """(K,) n_i: uniform N_A / K, or noise-aware n_i ~ N_A sigma_i^2 / sum sigma_j^2 when the spec
    asks for it and sigma_i is known (before a pilot estimates sigma_i the split stays uniform)."""
    if spec.K == 0:
        return np.zeros(0, dtype=np.int64)
    if spec.allocation == "noise_aware" and sigma_i is not None:
        sigma_i = np.asarray(sigma_i, dtype=np.float64)
        if sigma_i.shape != (spec.K,):
            raise ValueError(f"sigma_i: shape {sigma_i.shape} is not (K,) = ({spec.K},)")
        return noise_aware_allocation(sigma_i, spec.N_A)
    return uniform_allocation(spec.N_A, spec.K)


def allocate(
    spec: TrialSpec, rng: np.random.Generator, sigma_i: np.ndarray | None = None
) -> Allocation:
    """Anchors, repeats, Stage-1 and probe conditions of one trial.

    rng draws, in order: the K = 0 baseline's N_A conditions, then the N_probe probe conditions,
    so a given (spec, rng state) always yields the same allocation.
    """
    anchors = anchor_points(spec.layout, spec.K, spec.d)
    n_i = repeats(spec, sigma_i)
    if spec.K == 0:
        conditions = rng.random((spec.N_A, spec.d))
    else:
        conditions = np.repeat(anchors, n_i, axis=0)
    probes = rng.random((spec.N_probe, spec.d))
    return Allocation(anchors, n_i, conditions, probes)
