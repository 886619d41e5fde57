"""Action-chunk windows cut from demonstration episodes.

For every step t of every episode the dataset holds one window: obs[t] -> actions[t : t + H],
padded past the episode end by repeating the last action (the robot holds its final command).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

ArrayLike = Tensor | np.ndarray


def _as_matrix(x: ArrayLike, field: str) -> Tensor:
    t = torch.as_tensor(x, dtype=torch.float32)
    if t.dim() != 2 or t.shape[0] == 0:
        raise ValueError(
            f"{field}: expected a non-empty (T, width) array, got shape {tuple(t.shape)}"
        )
    if not torch.isfinite(t).all():
        raise ValueError(f"{field}: contains NaN or inf")
    return t


def chunk_windows(actions: Tensor, horizon: int) -> Tensor:
    """(T, A) actions -> (T, H, A) windows actions[t : t + H], the last action repeated at the end."""
    steps = torch.arange(actions.shape[0])[:, None] + torch.arange(horizon)[None, :]
    return actions[steps.clamp(max=actions.shape[0] - 1)]


@dataclass(frozen=True, eq=False)  # eq=False: == on tensors is elementwise, not a bool
class ChunkDataset:
    """Windows of one training set: obs (N, D) and actions (N, H, A), float32 on the CPU."""

    obs: Tensor
    actions: Tensor

    def __post_init__(self) -> None:
        if self.obs.dim() != 2 or self.obs.shape[0] == 0:
            raise ValueError(
                f"obs: expected a non-empty (N, D) tensor, got {tuple(self.obs.shape)}"
            )
        if self.actions.dim() != 3 or self.actions.shape[0] != self.obs.shape[0]:
            raise ValueError(
                f"actions: expected (N={self.obs.shape[0]}, H, A), got {tuple(self.actions.shape)}"
            )
        for field in ("obs", "actions"):
            if not torch.isfinite(getattr(self, field)).all():
                raise ValueError(f"{field}: contains NaN or inf")

    @classmethod
    def from_episodes(
        cls, obs_list: Sequence[ArrayLike], act_list: Sequence[ArrayLike], horizon: int
    ) -> ChunkDataset:
        """Cuts every step of every episode (obs_i (T_i, D), act_i (T_i, A)) into a window."""
        if len(obs_list) == 0:
            raise ValueError("obs_list: no episodes; a dataset needs at least one")
        if len(act_list) != len(obs_list):
            raise ValueError(f"act_list: {len(act_list)} episodes but obs_list has {len(obs_list)}")
        if horizon < 1:
            raise ValueError(f"horizon: must be >= 1, got {horizon}")
        obs, acts = [], []
        for i, (o, a) in enumerate(zip(obs_list, act_list, strict=True)):
            o, a = _as_matrix(o, f"obs_list[{i}]"), _as_matrix(a, f"act_list[{i}]")
            if a.shape[0] != o.shape[0]:
                raise ValueError(
                    f"act_list[{i}]: {a.shape[0]} steps but obs_list[{i}] has {o.shape[0]}"
                )
            for field, x, ref in (("obs_list", o, obs), ("act_list", a, acts)):
                if ref and x.shape[-1] != ref[0].shape[-1]:
                    raise ValueError(
                        f"{field}[{i}]: width {x.shape[-1]}, but episode 0 has {ref[0].shape[-1]}"
                    )
            obs.append(o)
            acts.append(chunk_windows(a, horizon))
        return cls(torch.cat(obs), torch.cat(acts))

    def __len__(self) -> int:
        return self.obs.shape[0]

    @property
    def obs_dim(self) -> int:
        return self.obs.shape[1]

    @property
    def horizon(self) -> int:
        return self.actions.shape[1]

    @property
    def action_dim(self) -> int:
        return self.actions.shape[2]
