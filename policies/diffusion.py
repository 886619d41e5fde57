"""Diffusion Policy (Chi et al. 2023) as a stacked ensemble (policy kind `diffusion`).

The denoiser is the paper's conditional 1-D temporal conv U-Net over the action chunk: levels
of `down_dims` channels, two residual blocks per level, each a Conv1d -> GroupNorm -> Mish
block, FiLM (a per-channel scale and bias) from the condition, and a second such block; the
chunk is halved in time between levels and doubled back on the way up, with skip connections.
The FiLM condition is the diffusion step's sinusoidal embedding (through a small MLP) joined
with the observation's (policies.policy.Ensemble.condition: the normalised state, its Fourier
features, the image encoder's features).

Training is DDPM's (Ho et al. 2020): the network predicts the noise eps of
x_k = sqrt(abar_k) x_0 + sqrt(1 - abar_k) eps at a step k uniform in 0..T-1, on the squared-
cosine schedule (Nichol & Dhariwal 2021, eq. 17). Sampling is DDIM's deterministic update
(Song et al. 2021, eq. 12 with eta = 0) on every (T / S)-th step, S = cfg.flow_steps, with the
predicted x_0 clipped to the data range [-1, 1]: what Diffusion Policy's diffusers
DDIMScheduler does with clip_sample, set_alpha_to_one and 'leading' spacing. The schedule is
these few lines rather than diffusers', which is not among the project's dependencies.

Members are stacked as any module is (policies.stacked.ModuleEnsemble): the U-Net below is one
member's plain torch module, named by the kind's record (policies.kinds), and `DDPM` is its
objective, so M members train and sample as one model through the same training loop and
optimizer (policies.training) as the flow policy.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from policies.config import DiffusionSpec, PolicyConfig

COSINE_OFFSET = 0.008
"""s of the squared-cosine schedule: keeps beta_1 from vanishing (Nichol & Dhariwal 2021)."""
MAX_BETA = 0.999
"""Clip of each beta_k, so the last steps do not end in a singularity (ibid.)."""


def squared_cosine_alpha_bar(steps: int) -> list[float]:
    """abar_k = prod_{j <= k} (1 - beta_j), k = 0..steps-1, with beta_k = min(1 - f((k+1)/T) /
    f(k/T), MAX_BETA) and f(t) = cos(((t + s) / (1 + s)) pi / 2)^2: Nichol & Dhariwal 2021's
    schedule as diffusers' `betas_for_alpha_bar` discretises it (float64, host-side)."""

    def f(t: float) -> float:
        return math.cos((t + COSINE_OFFSET) / (1 + COSINE_OFFSET) * math.pi / 2) ** 2

    out, prod = [], 1.0
    for k in range(steps):
        prod *= 1.0 - min(1.0 - f((k + 1) / steps) / f(k / steps), MAX_BETA)
        out.append(prod)
    return out


def ddim_steps(train_steps: int, inference_steps: int) -> list[tuple[int, int]]:
    """(k, previous k) of each DDIM update, noisiest first: every (T // S)-th training step
    from (S - 1) (T // S) down to 0 ('leading' spacing); previous -1 is the clean end, where
    abar is 1."""
    stride = train_steps // inference_steps
    return [(i * stride, (i - 1) * stride) for i in range(inference_steps - 1, -1, -1)]


def _step_embedding(k: Tensor, dim: int) -> Tensor:
    """Sinusoidal embedding (B, dim) of diffusion steps k (B,), periods log-spaced from 1 to
    10000 steps (Diffusion Policy's SinusoidalPosEmb, after the Transformer's)."""
    half = dim // 2
    freqs = torch.exp(torch.arange(half, device=k.device) * (-math.log(10_000.0) / (half - 1)))
    phase = k.float()[:, None] * freqs[None]
    return torch.cat([phase.sin(), phase.cos()], dim=-1)


def _conv_block(c_in: int, c_out: int, kernel: int, groups: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2), nn.GroupNorm(groups, c_out), nn.Mish()
    )


class _ResidualBlock(nn.Module):
    """Two conv blocks, the first's output FiLM-modulated (scale * h + bias per channel) by the
    condition; a 1x1 convolution matches the skip's channels where they change."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.first = _conv_block(c_in, c_out, kernel, groups)
        self.second = _conv_block(c_out, c_out, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        """x (B, c_in, H), cond (B, cond_dim) -> (B, c_out, H)."""
        scale, bias = self.film(cond)[..., None].chunk(2, dim=1)
        return self.second(scale * self.first(x) + bias) + self.skip(x)


class DDPM(nn.Module):
    """DDPM's objective and DDIM's sampler (the module docstring) for a noise predictor
    `ens.network(cond, x_k, k) -> eps` ((M, B, cfg.cond_dim), (M, B, H, A), (M, B) ->
    (M, B, H, A)) on the squared-cosine schedule of spec.train_steps steps."""

    def __init__(self, cfg: PolicyConfig, spec: DiffusionSpec) -> None:
        super().__init__()
        self.train_steps = spec.train_steps
        abar = squared_cosine_alpha_bar(spec.train_steps)
        self._alpha_bar = abar  # host floats for the sampler's coefficients
        # Not persistent: a fixed function of the config. On the device, so a captured training
        # step gathers each draw's coefficient with no host copy.
        self.register_buffer("alpha_bar", torch.tensor(abar), persistent=False)

    def draw(
        self, shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device
    ) -> Tensor:
        """Diffusion steps `shape`, uniform in 0..T-1 (int64)."""
        return torch.randint(self.train_steps, shape, generator=generator, device=device)

    def loss(self, ens, cond: Tensor, act_n: Tensor, t: Tensor, noise: Tensor) -> Tensor:
        """DDPM's loss (M, B, H): the mean squared error of the predicted noise over the learned
        action dimensions, at steps t (M, B)."""
        abar = self.alpha_bar[t][..., None, None]
        x_k = abar.sqrt() * act_n + (1 - abar).sqrt() * noise
        return ens.learned_mean((ens.network(cond, x_k, t) - noise).pow(2))

    def decode(self, ens, cond: Tensor, noise: Tensor) -> Tensor:
        """Normalised chunks (M, B, H, A) by DDIM from noise, in cfg.flow_steps updates."""
        k = torch.empty(cond.shape[:2], dtype=torch.long, device=cond.device)
        x, abar = noise, self._alpha_bar
        for step, prev in ddim_steps(self.train_steps, ens.cfg.flow_steps):
            a, a_prev = abar[step], abar[prev] if prev >= 0 else 1.0
            eps = ens.network(cond, x, k.fill_(step))
            x0 = ((x - math.sqrt(1 - a) * eps) / math.sqrt(a)).clamp(-1.0, 1.0)
            x = math.sqrt(a_prev) * x0 + math.sqrt(1 - a_prev) * eps
        # The last update lands on the clipped x_0, inside the data's range [-1, 1].
        return x


class ConditionalUnet1D(nn.Module):
    """One member's denoiser: condition (B, cond_dim), noisy chunk (B, H, A), steps k (B,) ->
    predicted noise (B, H, A). The layout of Diffusion Policy's ConditionalUnet1D with FiLM
    scale and bias (cond_predict_scale) and a global condition only."""

    Spec = DiffusionSpec
    objective = DDPM

    def __init__(self, cfg: PolicyConfig, spec: DiffusionSpec) -> None:
        super().__init__()
        action_dim, cond_dim = cfg.action_dim, cfg.cond_dim
        dims, k, g, e = spec.down_dims, spec.kernel_size, spec.n_groups, spec.step_embed_dim
        self.embed_dim = e
        self.step_mlp = nn.Sequential(nn.Linear(e, 4 * e), nn.Mish(), nn.Linear(4 * e, e))
        film = e + cond_dim
        levels = list(zip((action_dim, *dims[:-1]), dims, strict=True))
        self.down = nn.ModuleList(
            nn.ModuleList(
                [
                    _ResidualBlock(c_in, c_out, film, k, g),
                    _ResidualBlock(c_out, c_out, film, k, g),
                    nn.Conv1d(c_out, c_out, 3, stride=2, padding=1)
                    if i < len(levels) - 1
                    else nn.Identity(),
                ]
            )
            for i, (c_in, c_out) in enumerate(levels)
        )
        self.mid = nn.ModuleList(_ResidualBlock(dims[-1], dims[-1], film, k, g) for _ in range(2))
        self.up = nn.ModuleList(
            nn.ModuleList(
                [
                    _ResidualBlock(2 * c_out, c_in, film, k, g),
                    _ResidualBlock(c_in, c_in, film, k, g),
                    nn.ConvTranspose1d(c_in, c_in, 4, stride=2, padding=1),
                ]
            )
            for c_in, c_out in reversed(levels[1:])
        )
        self.final = nn.Sequential(
            _conv_block(dims[0], dims[0], k, g), nn.Conv1d(dims[0], action_dim, 1)
        )

    def forward(self, cond: Tensor, x: Tensor, k: Tensor) -> Tensor:
        film = torch.cat([self.step_mlp(_step_embedding(k, self.embed_dim)), cond], dim=-1)
        h, skips = x.transpose(1, 2), []
        for block, block2, down in self.down:
            h = block2(block(h, film), film)
            skips.append(h)
            h = down(h)
        for block in self.mid:
            h = block(h, film)
        for block, block2, up in self.up:
            h = up(block2(block(torch.cat([h, skips.pop()], dim=1), film), film))
        return self.final(h).transpose(1, 2)
