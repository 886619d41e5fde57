"""Closed-loop evaluation of a batched policy, per condition or per region S@1..S@3."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from core.regions import sample_region
from core.stats import wilson_interval
from core.workspace import check_conditions, to_world
from sim.env import ControlStep, TabletopEnv

PolicyFn = Callable[[torch.Tensor], torch.Tensor]
"""obs (W, OBS_DIM) -> action chunks (W, H, 7). With the control step's graphs on (CUDA), obs is
the step's static output, overwritten by the next step: a policy that keeps observations copies
them. When the env has cameras the policy gets (W, OBS_DIM + n_cam * S * S * 3) float32 instead:
the observation followed by the frames of the same state (env.images(), (W, n_cam, S, S, 3)
flattened in that order: camera, row from the image top, column, rgb), pixel values 0..255
unscaled, a fresh tensor each call (`with_frames`)."""


@dataclass(frozen=True)
class EvalResult:
    success: np.ndarray
    """(M,) bool per episode."""
    rate: float
    ci: tuple[float, float]
    """Wilson 95 % interval."""


def region_conditions(region: int, n: int, d: int, seed: int) -> np.ndarray:
    """(n, d) conditions in metres drawn uniformly in region S@region."""
    return to_world(sample_region(region, n, d, np.random.default_rng(seed)))


def with_pixels(obs: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
    """obs (N, D) followed by frames (N, n_cam, S, S, 3) flattened as float32, raw 0..255: the
    layout a pixel policy takes, in rollouts and in the datasets it learns from."""
    return torch.cat([obs, frames.flatten(1).float()], 1)


def with_frames(env: TabletopEnv, obs: torch.Tensor) -> torch.Tensor:
    """What the policy sees: obs (W, OBS_DIM), with the env's frames appended when it has
    cameras (W, OBS_DIM + n_cam * S * S * 3), see PolicyFn."""
    return with_pixels(obs, env.images()) if env.cameras else obs


def rollout_policy(
    env: TabletopEnv,
    policy: PolicyFn,
    conditions: np.ndarray,
    actions_per_chunk: int,
    seeds=0,
    graph: bool | None = None,
    obs_noise=0.0,
    obs_jitter=0.0,
    temporal_ensemble: float | None = None,
) -> np.ndarray:
    """Runs every world closed loop from its condition; returns (W,) bool success.
    graph: capture the control step on CUDA (ControlStep; None: core.graphs.CONTROL_GRAPH);
    the policy is called once per chunk, outside the step's graphs. seeds, obs_noise and
    obs_jitter: the perception noise of TabletopEnv.reset, one or (W,) each. With cameras the
    policy also sees the frames (PolicyFn). temporal_ensemble: ACT's temporal ensembling with
    this coefficient k instead of running chunks open loop (`TemporalEnsembler`): the policy is
    called every control step and actions_per_chunk is unused."""
    if actions_per_chunk < 1:
        raise ValueError(f"actions_per_chunk: {actions_per_chunk} must be >= 1")
    if temporal_ensemble is not None and not temporal_ensemble >= 0:
        raise ValueError(f"temporal_ensemble: {temporal_ensemble} must be >= 0 (ACT: 0.01)")
    ensembler = TemporalEnsembler(temporal_ensemble) if temporal_ensemble is not None else None
    every = actions_per_chunk if ensembler is None else 1
    obs = env.reset(conditions, obs_noise=obs_noise, obs_jitter=obs_jitter, seeds=seeds)
    done = torch.zeros(env.nworld, dtype=torch.bool, device=env.device)
    # The chunk's next action goes through one fixed tensor, which a captured step reads.
    action = torch.zeros(env.nworld, 7, device=env.device)
    step = ControlStep(env, lambda: action, graph)
    for t in range(env.max_steps):
        if t % every == 0:
            chunk = policy(with_frames(env, obs))
            if chunk.ndim != 3 or chunk.shape[0] != env.nworld or chunk.shape[2] != 7:
                raise ValueError(
                    f"policy: returned shape {tuple(chunk.shape)}, expected ({env.nworld}, H, 7)"
                )
            if not chunk.is_floating_point():
                raise ValueError(f"policy: returned dtype {chunk.dtype}, expected floating point")
        if ensembler is None:
            action.copy_(chunk[:, t % actions_per_chunk % chunk.shape[1]])
        else:
            action.copy_(ensembler(chunk))
        _, r = step()
        obs, done = r.obs, done | r.done
        if env.finished(done, t):
            break
    env.check()
    return r.success.cpu().numpy()


class TemporalEnsembler:
    """ACT's temporal ensembling (Zhao et al. 2023, Algorithm 2; as LeRobot's
    ACTTemporalEnsembler), fed one chunk per control step: the action for a step is the average
    of what every chunk still covering it predicted for it, weighted exp(-k i) with i = 0 the
    oldest prediction, so the oldest counts most and a new observation enters gradually
    (k = 0: a plain mean; large k: the oldest prediction alone)."""

    def __init__(self, k: float):
        self.k = k
        self.recent: torch.Tensor | None = None
        """(n, W, H, 7): the chunks fed 0..n-1 steps ago, newest first (n <= H)."""

    def __call__(self, chunk: torch.Tensor) -> torch.Tensor:
        """chunk (W, H, 7), decoded at this step -> the action to run now (W, 7)."""
        # A chunk H steps old has no action for now. cat copies: the policy's output may be a
        # captured graph's buffer, overwritten by its next call.
        older = [] if self.recent is None else [self.recent[: chunk.shape[1] - 1]]
        self.recent = torch.cat([chunk[None], *older])
        n = len(self.recent)
        ago = torch.arange(n, device=chunk.device)
        actions = self.recent[ago, :, ago]  # (n, W, 7): the chunk fed j steps ago, its j-th
        # The chunk fed j steps ago is the (n - 1 - j)-th prediction for now, oldest first.
        w = torch.exp(-self.k * (n - 1 - ago).to(chunk.dtype))
        return (w[:, None, None] * actions).sum(0) / w.sum()


def evaluate(
    policy: PolicyFn,
    task: str,
    conditions: np.ndarray | None = None,
    region: int | None = None,
    n_episodes: int | None = None,
    seed: int = 0,
    actions_per_chunk: int = 8,
    d: int = 2,
    device: str = "cpu",
    backend: str | None = None,
    cameras: tuple[str, ...] = (),
    image_size: int = 64,
) -> EvalResult:
    """Closed-loop episodes in one batch, at `conditions` (M, d) or `n_episodes` drawn in `region`.
    cameras, image_size: the policy also sees these cameras' frames (PolicyFn)."""
    if (conditions is None) == (region is None):
        raise ValueError("conditions/region: give exactly one of them")
    if conditions is None:
        if not n_episodes or n_episodes < 1:
            raise ValueError(f"n_episodes: {n_episodes} must be >= 1 with a region")
        conditions = region_conditions(region, n_episodes, d, seed)
    conditions = check_conditions(conditions)
    env = TabletopEnv(
        task, len(conditions), device=device, backend=backend, cameras=cameras,
        image_size=image_size,
    )  # fmt: skip
    success = rollout_policy(env, policy, conditions, actions_per_chunk, seeds=seed)
    return EvalResult(
        success, float(success.mean()), wilson_interval(int(success.sum()), len(success))
    )
