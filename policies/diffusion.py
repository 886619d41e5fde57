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

Members are stacked: the U-Net below is one member's plain torch module, whose parameters are
replaced by stacked (M, ...) tensors; a forward pass is `torch.func.functional_call` of the
module on each member's slices (`DiffusionEnsemble.denoise` says why not under vmap), so M
members train and sample as one model through the same training loop and optimizer
(policies.training) as the flow policy.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from policies.config import LoraSpec, PolicyConfig
from policies.model import policy_autocast, uniform_init_
from policies.policy import Ensemble

COSINE_OFFSET = 0.008
"""s of the squared-cosine schedule: keeps beta_1 from vanishing (Nichol & Dhariwal 2021)."""
MAX_BETA = 0.999
"""Clip of each beta_k, so the last steps do not end in a singularity (ibid.)."""
NO_LORA = (
    "lora: the diffusion U-Net takes no LoRA adapters; fine-tune it whole (trainable='all', "
    "a method whose Stage 2 is 'full')"
)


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


class ConditionalUnet1D(nn.Module):
    """One member's denoiser: noisy chunk (B, H, A), steps k (B,), condition (B, cond_dim) ->
    predicted noise (B, H, A). The layout of Diffusion Policy's ConditionalUnet1D with FiLM
    scale and bias (cond_predict_scale) and a global condition only."""

    def __init__(self, action_dim: int, cond_dim: int, cfg: PolicyConfig) -> None:
        super().__init__()
        spec = cfg.diffusion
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

    def forward(self, x: Tensor, k: Tensor, cond: Tensor) -> Tensor:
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


class DiffusionEnsemble(Ensemble):
    """M Diffusion Policy members with shared shapes (cfg.diffusion set); member m only ever
    touches index m of every stacked tensor. The condition, normalisers, decoding and stacking
    are the flow policy's (policies.policy.Ensemble)."""

    def __init__(self, cfg: PolicyConfig, members: int, lora: LoraSpec | None = None) -> None:
        if cfg.diffusion is None:
            raise ValueError("cfg.diffusion: a DiffusionEnsemble needs a DiffusionSpec")
        if lora is not None:
            raise ValueError(NO_LORA)
        super().__init__(cfg, members)
        abar = squared_cosine_alpha_bar(cfg.diffusion.train_steps)
        self._alpha_bar = abar  # host floats for the sampler's coefficients
        # Not persistent: a fixed function of the config. On the device, so a captured training
        # step gathers each draw's coefficient with no host copy.
        self.register_buffer("alpha_bar", torch.tensor(abar), persistent=False)

    def _build_head(self) -> None:
        """One member's U-Net whose every parameter is replaced by a stacked (M, ...) one: the
        module only describes the computation (`denoise` calls it per member)."""
        cfg = self.cfg
        self.unet = ConditionalUnet1D(cfg.action_dim, cfg.cond_dim, cfg)
        for module in self.unet.modules():
            for name, p in list(module.named_parameters(recurse=False)):
                setattr(module, name, nn.Parameter(torch.zeros(self.size, *p.shape)))

    def _init_head(self, m: int, gen: torch.Generator) -> None:
        """Member m's U-Net as torch initialises it (GroupNorm: 1 and 0; convolutions and linear
        layers: U(-1/sqrt(fan_in), 1/sqrt(fan_in)), torch's default), drawn from gen."""
        for module in self.unet.modules():
            if isinstance(module, nn.GroupNorm):
                module.weight[m].fill_(1.0)
                module.bias[m].zero_()
            elif isinstance(module, (nn.Conv1d, nn.ConvTranspose1d, nn.Linear)):
                fan_in = module.weight[m, 0].numel()
                uniform_init_(module.weight[m], fan_in, gen)
                uniform_init_(module.bias[m], fan_in, gen)

    def with_lora(self, lora: LoraSpec, seeds) -> Ensemble:
        raise ValueError(NO_LORA)

    def draw_time(
        self, shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device
    ) -> Tensor:
        """Diffusion steps `shape`, uniform in 0..T-1 (int64)."""
        steps = self.cfg.diffusion.train_steps
        return torch.randint(steps, shape, generator=generator, device=device)

    def denoise(self, cond: Tensor, x: Tensor, k: Tensor) -> Tensor:
        """Condition (M, B, cfg.cond_dim), noisy chunks x (M, B, H, A), steps k (M, B) ->
        predicted noise (M, B, H, A): member m's U-Net (functional_call with its slices of
        the stacked parameters) on row m.

        Members run one after another rather than under torch.vmap: vmap batches a convolution
        over members as one grouped convolution, whose kernels sum in another order than a
        single member's (measured on a CPU: outputs 1e-7 apart, which Adam amplifies where a
        gradient is near zero), so a trial's result would depend on its cohort. Looped, a
        member computes exactly what it computes alone; on CUDA the whole step is one captured
        graph, so the extra launches cost little."""
        params = dict(self.unet.named_parameters())
        with policy_autocast(x.device):
            eps = torch.stack(
                [
                    torch.func.functional_call(
                        self.unet, {n: p[m] for n, p in params.items()}, (x[m], k[m], cond[m])
                    )
                    for m in range(self.size)
                ]
            )
        return eps.to(x.dtype)

    def normalised_loss(
        self,
        obs_n: Tensor,
        act_n: Tensor,
        t: Tensor,
        noise: Tensor,
        pixels: Tensor | None = None,
        crop_at: Tensor | None = None,
    ) -> Tensor:
        """DDPM's loss (M, B, H) per sample and chunk step, on normalised data: the mean squared
        error of the predicted noise over the learned action dimensions, at steps t (M, B)."""
        abar = self.alpha_bar[t][..., None, None]
        x_k = abar.sqrt() * act_n + (1 - abar).sqrt() * noise
        cond = self.condition(obs_n, pixels, crop_at)
        return self._mean_square(self.denoise(cond, x_k, t) - noise)

    @torch.no_grad()
    def sample(self, obs: Tensor, noise: Tensor) -> Tensor:
        """Decodes chunks (M, B, H, A) from raw obs (M, B, cfg.input_dim) by DDIM from noise
        (M, B, H, A) (already scaled: PolicyConfig.noise_scale), in cfg.flow_steps updates."""
        state, pixels = self.split(obs)
        cond = self.condition(self.obs_norm.normalize(state), pixels)
        k = torch.empty(obs.shape[:2], dtype=torch.long, device=obs.device)
        x, abar = noise, self._alpha_bar
        for step, prev in ddim_steps(self.cfg.diffusion.train_steps, self.cfg.flow_steps):
            a, a_prev = abar[step], abar[prev] if prev >= 0 else 1.0
            eps = self.denoise(cond, x, k.fill_(step))
            x0 = ((x - math.sqrt(1 - a) * eps) / math.sqrt(a)).clamp(-1.0, 1.0)
            x = math.sqrt(a_prev) * x0 + math.sqrt(1 - a_prev) * eps
        # The last update lands on the clipped x_0, inside the data's range [-1, 1].
        return self.action_norm.unnormalize(x)
