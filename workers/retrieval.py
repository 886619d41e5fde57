"""The `knn` policy kind's Stage 1 (policies.knn): each trial's retrieval policy over its own
demonstrations, its bandwidth the spec's or, for `auto`, the leave-one-out choice."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from core.workspace import extent
from policies import PolicyConfig
from policies.knn import RetrievalLayout, RetrievalPolicy, build_memory, fit_bandwidth
from sim.env import OBS_LAYOUT
from sim.tasks import get_task
from workers.spec import TrialSpec

_START = dict(
    zip((name for name, _ in OBS_LAYOUT), np.cumsum([0, *(n for _, n in OBS_LAYOUT)]).tolist())
)


def _columns(name: str, n: int) -> tuple[int, ...]:
    return tuple(range(_START[name], _START[name] + n))


def retrieval_layout(spec: TrialSpec) -> RetrievalLayout:
    """Where the state observation (sim.env.OBS_LAYOUT) holds what retrieval reads, for the
    trial's task and condition space."""
    low, high = extent(spec.d)
    return RetrievalLayout(
        object_pos=_columns("object_pos", 3), object_rot6d=_columns("object_rot6d", 6),
        target_pos=_columns("target_pos", 3), tcp_pos=_columns("tcp_pos", 3),
        tcp_cmd=_columns("tcp_pos_cmd", 3), finger=_START["finger_opening"],
        gripper=_START["gripper_cmd"], rest_z=get_task(spec.task).object_half[2],
        low=tuple(low.tolist()), high=tuple(high.tolist()),
    )  # fmt: skip


def bandwidth_of(spec: TrialSpec) -> float | None:
    """The spec's bandwidth as a number; None for `auto`."""
    b = spec.policy.bandwidth
    return None if b == "auto" else math.inf if b == "inf" else float(b)


def fit_retrieval(
    spec: TrialSpec, cfg: PolicyConfig, episodes: Sequence
) -> tuple[RetrievalPolicy, float]:
    """The trial's one-member retrieval policy over its demonstrations [(obs, actions)] and the
    bandwidth it uses."""
    layout = retrieval_layout(spec)
    memory = build_memory(episodes, layout, cfg.horizon)
    b = bandwidth_of(spec)
    if b is None:
        b = fit_bandwidth(memory, layout, episodes)
    return RetrievalPolicy(cfg, layout, [memory], [b]), b
