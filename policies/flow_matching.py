"""Conditional flow matching as stateless functions (the shape of LeRobot's flow_matching.py).

Convention (openpi pi0): t = 1 is pure noise and t = 0 is data. x_t = t * noise + (1 - t) * x_0,
so the target velocity dx_t/dt = noise - x_0, and sampling integrates from t = 1 down to t = 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor


def sample_time(
    shape: tuple[int, ...], generator: torch.Generator, device: torch.device | str = "cpu"
) -> Tensor:
    """Flow times in [0.001, 1] from Beta(1.5, 1), as openpi does, which weights the noisy end.

    Beta(a, 1) has CDF t^a, so inverse-CDF sampling u^(1/a) needs only a seeded uniform draw
    (torch.distributions takes no generator).
    """
    u = torch.rand(shape, generator=generator, device=device)
    return u.pow(1.0 / 1.5) * 0.999 + 0.001


def interpolate(x0: Tensor, noise: Tensor, t: Tensor) -> Tensor:
    """x_t = t * noise + (1 - t) * x0; `t` has x0's leading dims, e.g. x0 (M, B, H, A), t (M, B)."""
    t = t.reshape(t.shape + (1,) * (x0.dim() - t.dim()))
    return t * noise + (1 - t) * x0


def target_velocity(x0: Tensor, noise: Tensor) -> Tensor:
    """dx_t/dt of the straight path from data x0 (t = 0) to noise (t = 1)."""
    return noise - x0


def euler_integrate(
    velocity: Callable[[Tensor, float], Tensor],
    x: Tensor,
    n_steps: int,
    t_start: float = 1.0,
    t_end: float = 0.0,
) -> Tensor:
    """Integrates dx/dt = velocity(x, t) from t_start to t_end with n_steps explicit Euler steps."""
    dt = (t_end - t_start) / n_steps
    for k in range(n_steps):
        x = x + dt * velocity(x, t_start + k * dt)
    return x


def time_embedding(
    t: Tensor, dim: int, min_period: float = 4e-3, max_period: float = 4.0
) -> Tensor:
    """Sinusoidal embedding (..., dim) of flow times t (...), periods log-spaced as in openpi."""
    fraction = torch.linspace(0.0, 1.0, dim // 2, device=t.device, dtype=t.dtype)
    period = min_period * (max_period / min_period) ** fraction
    phase = t[..., None] / period * (2 * math.pi)
    return torch.cat([torch.sin(phase), torch.cos(phase)], dim=-1)
