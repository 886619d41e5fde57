"""What both sim trial workers share (workers.sim_cohort, the trial; workers.pretrain, the base
it may fine-tune): the streams' seeds, a trial's policy and stage configs, its difficulty as the
expert takes it, the batched collection of its demonstrations and the datasets a policy learns
from."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import torch

from core.workspace import extent, to_world
from policies import (
    STAGE1,
    STAGE2,
    ChunkDataset,
    FourierSpec,
    NetworkSpec,
    PolicyConfig,
    TrainConfig,
    steps_for_epochs,
)
from policies.kinds import policy_kind
from sim.dataset import Demos, collect
from sim.difficulty import Difficulty
from sim.env import ACTION_UNITS, ROTATION_ACTIONS
from workers.observation import (
    cameras,
    columns,
    episode_inputs,
    state_dims,
    state_units,
    vision_spec,
)
from workers.settings import ObservationSettings
from workers.spec import TrialSpec


def seed(*parts) -> int:
    return int.from_bytes(hashlib.sha256(repr(parts).encode()).digest()[:4], "little")


def policy_config(spec: TrialSpec) -> PolicyConfig:
    t, dec, seen = spec.train, spec.decode, spec.observation
    return PolicyConfig(
        obs_dim=len(state_dims(seen)), horizon=t.horizon, hidden=t.hidden, depth=t.depth,
        n_action_steps=min(spec.eval.actions_per_chunk, t.horizon),
        flow_steps=dec.flow_steps, noise_scale=dec.noise_scale,
        obs_units=state_units(seen), action_units=ACTION_UNITS, vision=vision_spec(seen),
        fourier=fourier_spec(spec), network=network_spec(spec),
        # Without yaw among the conditions the expert never turns the hand: its rotation
        # deltas are pure noise, which a policy would only learn to replay.
        held_actions=ROTATION_ACTIONS if spec.d == 2 else (),
    )  # fmt: skip


def network_spec(spec: TrialSpec) -> NetworkSpec | None:
    """The torch module of a kind whose record names one (policies.kinds: module), its Spec
    filled from the kind's own policy settings; None for the flow MLP."""
    record = policy_kind(spec.policy.kind)
    if record.module is None:
        return None
    return record.network(**{f: getattr(spec.policy, s) for s, f in record.settings})


def fourier_spec(spec: TrialSpec) -> FourierSpec | None:
    """The Fourier features of the object's (x, y) in unit workspace coordinates, at the spec's
    scale; None at scale 0."""
    if not spec.policy.fourier_scale:
        return None
    kept = state_dims(spec.observation).tolist()
    dims = [kept.index(c) for c in columns("object_pos")[:2]]
    low, high = extent(2)
    return FourierSpec(
        tuple(dims), tuple(low.tolist()), tuple(high.tolist()), spec.policy.fourier_scale
    )


def stage_config(spec: TrialSpec, stage: int, windows: int) -> TrainConfig:
    """The TrainConfig of one trial's stage 1 or 2 (STAGE1 or STAGE2 with the spec's settings),
    its length sized by its `windows`, or a fixed number of steps whatever the data where the
    spec sets one (the paper's recipe)."""
    t = spec.train
    base, epochs, fixed, lr = (
        (STAGE1, t.stage1_epochs, t.stage1_steps, t.stage1_lr)
        if stage == 1
        else (STAGE2, t.stage2_epochs, t.stage2_steps, t.stage2_lr)
    )
    steps = fixed or steps_for_epochs(epochs, windows, t.batch_size, t.min_steps)
    warmup = t.warmup_steps if stage == 1 else base.warmup_steps
    return replace(
        base, steps=steps, lr=lr, warmup_steps=min(warmup, steps), batch_size=t.batch_size,
        weight_decay=t.weight_decay, ema_decay=t.ema_decay,
    )  # fmt: skip


ENV_DIFFICULTY = ("obs_noise", "obs_jitter", "calibration_yaw")
"""Difficulty fields the env takes (perception and the robot's calibration), not the expert."""


def expert_difficulty(spec: TrialSpec) -> Difficulty:
    """The spec's difficulty as the expert and the collection take it."""
    return Difficulty(**spec.difficulty.model_dump(exclude=set(ENV_DIFFICULTY)))


def perception(specs: Sequence[TrialSpec], counts: Sequence[int]) -> dict[str, np.ndarray]:
    """Per-episode perception noise stds of `counts[i]` episodes of each spec i."""
    return {
        key: np.repeat([getattr(s.difficulty, key) for s in specs], counts)
        for key in ("obs_noise", "obs_jitter")
    }


def collect_demos(
    specs, conditions_unit, tag, device, max_worlds, frames: bool = True, **options
) -> list[Demos | None]:
    """One batched collection of every trial's conditions; returns one Demos per trial, with
    the camera frames a pixel policy needs unless `frames` is false. options: more of
    sim.dataset.collect's (max_attempts, perceives, success_radius: by default the specs'
    acceptance tolerance)."""
    counts = [len(c) for c in conditions_unit]
    if not sum(counts):
        return [None] * len(specs)
    conds = np.concatenate([to_world(c) for c in conditions_unit if len(c)])
    sigma = np.repeat([s.sigma for s in specs], counts)
    seeds = np.repeat([seed(s.data_id, tag) for s in specs], counts)
    difficulty = [
        expert_difficulty(s) for s, n in zip(specs, counts, strict=True) for _ in range(n)
    ]
    options.setdefault("success_radius", specs[0].eval.accept_radius)
    if yaw := specs[0].difficulty.calibration_yaw:  # a cohort shares its robot (cohort_key)
        options.setdefault("embodiment", {"calibration_yaw": yaw})
    demos = collect(
        specs[0].task, conds, sigma, seeds, device=device, max_worlds=max_worlds,
        difficulty=difficulty, **perception(specs, counts),
        **(cameras(specs[0].observation) if frames else {}), **options,
    )  # fmt: skip
    bounds = np.cumsum([0, *counts])
    return [
        demos.subset(np.arange(a, b)) if b > a else None for a, b in zip(bounds[:-1], bounds[1:])
    ]


def episodes(demos: Demos, seen: ObservationSettings) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Each episode as the policy learns from it: its inputs (observation.episode_inputs) and
    its actions."""
    inputs = episode_inputs(demos, seen)
    return [(x, torch.from_numpy(a)) for x, (_, a) in zip(inputs, demos.episodes(), strict=True)]


def all_episodes(
    demos_list: Sequence[Demos | None], seen: ObservationSettings
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """`episodes` of every Demos in the list, None entries skipped."""
    return [p for demos in demos_list if demos is not None for p in episodes(demos, seen)]


def dataset(
    demos_list: Sequence[Demos | None], horizon: int, seen: ObservationSettings
) -> ChunkDataset:
    pairs = all_episodes(demos_list, seen)
    obs, acts = [x for x, _ in pairs], [a for _, a in pairs]
    return ChunkDataset.from_episodes(obs, acts, horizon=horizon)


def success_rate(attempts: np.ndarray) -> float:
    """The expert's success per attempt: demonstrations over the collections they took."""
    return float(len(attempts) / attempts.sum())
