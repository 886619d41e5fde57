"""The `knn` policy kind's Stage 1 (policies.knn): each trial's retrieval policy over its own
demonstrations, its bandwidth the spec's or, for `auto`, the leave-one-out choice."""

from __future__ import annotations

import math
from collections.abc import Sequence

from core.workspace import extent
from policies import PolicyConfig
from policies.knn import RetrievalLayout, RetrievalPolicy, build_memory, fit_bandwidth
from sim.tasks import get_task
from workers.observation import columns
from workers.spec import TrialSpec


def retrieval_layout(spec: TrialSpec) -> RetrievalLayout:
    """Where the state observation (sim.env.OBS_LAYOUT) holds what retrieval reads, for the
    trial's task and condition space."""
    low, high = extent(spec.d)
    return RetrievalLayout(
        object_pos=columns("object_pos"), object_rot6d=columns("object_rot6d"),
        target_pos=columns("target_pos"), tcp_pos=columns("tcp_pos"),
        tcp_cmd=columns("tcp_pos_cmd"), finger=columns("finger_opening")[0],
        gripper=columns("gripper_cmd")[0], rest_z=get_task(spec.task).object_half[2],
        low=tuple(low.tolist()), high=tuple(high.tolist()),
    )  # fmt: skip


def bandwidth_of(spec: TrialSpec) -> float | None:
    """The spec's bandwidth as a number; None for `auto`."""
    b = spec.policy.bandwidth
    return None if b == "auto" else math.inf if b == "inf" else float(b)


def fit_retrieval(
    spec: TrialSpec, cfg: PolicyConfig, episodes: Sequence, device: str = "cpu"
) -> tuple[RetrievalPolicy, float]:
    """The trial's one-member retrieval policy over its demonstrations [(obs, actions)] and the
    bandwidth it uses, its memory on `device` (built on the host: a loop over episodes)."""
    layout = retrieval_layout(spec)
    memory = build_memory(episodes, layout, cfg.horizon).to(device)
    b = bandwidth_of(spec)
    if b is None:
        b = fit_bandwidth(memory, layout, episodes)
    return RetrievalPolicy(cfg, layout, [memory], [b]), b
