"""Conditional flow matching as stateless functions (the shape of LeRobot's flow_matching.py),
and as the objective a stacked network trains and decodes by (`FlowMatching`).

Convention (openpi pi0): t = 1 is pure noise and t = 0 is data. x_t = t * noise + (1 - t) * x_0,
so the target velocity dx_t/dt = noise - x_0, and sampling integrates from t = 1 down to t = 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor, nn

from policies.model import MAX_Z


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


class FlowMatching(nn.Module):
    """The flow policy's objective, for any network `ens.network(cond, x_t, t) -> velocity`
    ((M, B, cfg.cond_dim), (M, B, H, A), (M, B) -> (M, B, H, A)): the flow MLP's, or a stacked
    module's whose class names it (policies.stacked). An objective is what
    policies.policy.Ensemble asks for its training draw (`draw`), its loss (`loss`) and its
    decoding (`decode`); a module, so that the buffers one holds move with the ensemble."""

    def __init__(self, cfg: Any = None, spec: Any = None) -> None:
        super().__init__()

    def draw(
        self, shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device
    ) -> Tensor:
        """Flow times `shape` (`sample_time`)."""
        return sample_time(shape, generator, device)

    def loss(self, ens, cond: Tensor, act_n: Tensor, t: Tensor, noise: Tensor) -> Tensor:
        """The mean squared velocity error (M, B, H) over the learned action dimensions."""
        x_t = interpolate(act_n, noise, t)
        err = ens.network(cond, x_t, t) - target_velocity(act_n, noise)
        return ens.learned_mean(err.pow(2))

    def decode(self, ens, cond: Tensor, noise: Tensor) -> Tensor:
        """Normalised chunks (M, B, H, A) integrated from noise in cfg.flow_steps Euler steps."""
        t = torch.empty(cond.shape[:2], device=cond.device)

        def velocity(x: Tensor, s: float) -> Tensor:
            # Each Euler iterate is clipped to the normalised range, as diffusion policies clip
            # samples: far out of distribution the FiLM gains multiply and x would blow up.
            return ens.network(cond, x.clamp(-MAX_Z, MAX_Z), t.fill_(s))

        x = euler_integrate(velocity, noise, ens.cfg.flow_steps)
        # The data span [-1, 1] exactly (min-max), so a sample is clipped to it, as Diffusion
        # Policy clips: no decoded action leaves the range the demonstrations spanned.
        return x.clamp(-1.0, 1.0)
