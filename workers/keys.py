"""The keys that group trials without entering their ids: which trials may share a cohort
(cohort_key) and which share a pretrained base (base_key). Torch-free, like workers.spec: the
driver groups trials by them before any worker starts."""

from __future__ import annotations

import hashlib
import json
from typing import Any

from workers.spec import TrialSpec, flatten, without_later_defaults

PER_MEMBER_TRAIN = frozenset(
    {
        "stage1_epochs",
        "stage2_epochs",
        "stage1_steps",
        "stage2_steps",
        "stage1_lr",
        "stage2_lr",
        "stage2_replay",
        "warmup_steps",
        "min_steps",
        "ema_decay",
    }
)
"""Training settings each member of a stacked ensemble follows on its own schedule."""


COHORT_SHARED = (
    "train",
    "decode",
    "lora",
    "eval",
    "pretrain",
    "observation",
    "policy",
    "surrogate",
)
"""Settings groups a cohort's trials share whole (less PER_MEMBER_TRAIN and the bandwidth)."""


def cohort_key(spec: TrialSpec) -> tuple:
    """Trials that may share a cohort: same kind, task and condition dimension, and the same
    network shape, batch size, weight decay, matmul precision, decoding, LoRA, evaluation and
    pretraining settings and the same robot (difficulty.calibration_yaw), so that one MuJoCo
    batch and one stacked ensemble can hold them all. Budgets, K, layout, method, noise, the
    other difficulty fields, seed and each stage's length, learning rate and averaging may differ: members train in lockstep, each on its own schedule, and every
    episode carries its own noise and difficulty."""
    shared = spec.model_dump(
        mode="json",
        include={
            **dict.fromkeys(COHORT_SHARED, True),
            "difficulty": {"calibration_yaw"},  # a property of the robot the batch simulates
        },
        exclude={"train": set(PER_MEMBER_TRAIN), "policy": {"bandwidth"}},
    )
    return spec.kind, spec.task, spec.d, json.dumps(shared, sort_keys=True)


BASE_TRAIN = frozenset(
    {
        "horizon",
        "hidden",
        "depth",
        "batch_size",
        "weight_decay",
        "ema_decay",
        "stage1_lr",
        "warmup_steps",
        "min_steps",
        "matmul",
    }
)
"""Training settings that shape a pretrained base's weights (it trains on Stage 1's recipe)."""


def needs_base(spec: TrialSpec) -> bool:
    """Whether the trial's Stage 1 fine-tunes a pretrained base (workers.pretrain)."""
    return spec.kind == "sim" and spec.pretrain.demos > 0


def base_fields(spec: TrialSpec) -> dict[str, Any]:
    """Exactly what determines a trial's pretrained base, as JSON fields: task, condition
    dimension, expert noise, difficulty, the pretrain settings and the training and network
    settings in BASE_TRAIN, and what the policy sees where that is not the state (which keeps
    the keys of state bases as they were). Budgets, K, layout, method, seed, decoding and
    evaluation do not enter, so every trial of a sweep that differs only in those shares one
    base."""
    fields = spec.model_dump(
        mode="json",
        include={
            **dict.fromkeys(("task", "d", "sigma", "difficulty", "pretrain"), True),
            "train": set(BASE_TRAIN),
        },
    )
    # Bases were keyed before the difficulty's offsets, jitter and practice existed.
    fields = without_later_defaults(spec, fields, groups=("difficulty",))
    if spec.observation.pixels:
        fields["observation"] = spec.observation.model_dump(mode="json")
    return fields


def base_params(spec: TrialSpec) -> dict[str, Any]:
    """base_fields as one flat mapping (the base run's MLflow params)."""
    return flatten(base_fields(spec))


def base_key(spec: TrialSpec) -> str:
    """Stable 12-hex content hash of base_fields: the base's cache entry and MLflow run name.
    Here, beside cohort_key, because the torch-free driver groups trials by it."""
    blob = json.dumps(base_fields(spec), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]
