"""What a trial's policy sees: its observation mode turned into the env's cameras, the policy's
VisionSpec and the rows of its datasets and rollouts (workers.settings.ObservationSettings)."""

from __future__ import annotations

import numpy as np
import torch

from policies import VisionSpec
from sim.dataset import Demos
from sim.env import OBS_LAYOUT, OBS_UNITS
from sim.evaluate import with_pixels
from workers.settings import ObservationSettings

_STARTS = dict(
    zip((name for name, _ in OBS_LAYOUT), np.cumsum([0, *(n for _, n in OBS_LAYOUT)]).tolist())
)


def columns(name: str) -> tuple[int, ...]:
    """The columns of field `name` in the env's observation (OBS_LAYOUT)."""
    return tuple(range(_STARTS[name], _STARTS[name] + dict(OBS_LAYOUT)[name]))


def state_dims(obs: ObservationSettings) -> np.ndarray:
    """Indices into the env's observation (OBS_LAYOUT) of the state the policy takes."""
    keep = [name for name, _ in OBS_LAYOUT if obs.mode_record.sees(name)]
    return np.array([c for name in keep for c in columns(name)])


def state_units(obs: ObservationSettings) -> tuple[str, ...]:
    return tuple(OBS_UNITS[i] for i in state_dims(obs))


def vision_spec(obs: ObservationSettings) -> VisionSpec | None:
    if not obs.pixels:
        return None
    return VisionSpec(cameras=len(obs.cameras), size=obs.image_size, crop=obs.crop)


def cameras(obs: ObservationSettings) -> dict:
    """TabletopEnv's and sim.dataset.collect's camera options: none for a state policy."""
    return {"cameras": tuple(obs.cameras), "image_size": obs.image_size} if obs.pixels else {}


def episode_inputs(demos: Demos, obs: ObservationSettings) -> list[torch.Tensor]:
    """Each episode's policy inputs (T_i, D): its state rows, then its frames flattened as
    float32 (raw 0..255), which is what sim.evaluate hands a policy at every step."""
    dims = state_dims(obs)
    out = []
    for i, (o, _) in enumerate(demos.episodes()):
        rows = torch.from_numpy(np.ascontiguousarray(o[:, dims]))
        if obs.pixels:
            rows = with_pixels(rows, torch.from_numpy(demos.images[i, : len(o)]))
        out.append(rows)
    return out


def input_columns(obs: ObservationSettings, obs_dim: int, pixels: int) -> torch.Tensor:
    """Columns of a rollout's observation (W, obs_dim + pixels) that make the policy's input:
    the kept state dims, then every pixel."""
    dims = torch.as_tensor(state_dims(obs))
    return torch.cat([dims, obs_dim + torch.arange(pixels)]) if obs.pixels else dims
