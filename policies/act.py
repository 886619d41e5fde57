"""ACT (Zhao et al. 2023, "Action Chunking with Transformers") as a stacked module (policy kind
`act`).

The network is ACT's encoder-decoder transformer over the condition (policies.policy.Ensemble's
condition vector: the normalised state, its Fourier features, the image encoder's features),
projected into `obs_tokens` tokens with learned positions; the decoder's H learned queries
(DETR's) attend to themselves and to the encoder's output, and a linear head reads each query
out as one action of the chunk. Training regresses the normalised chunk directly (L1, ACT's
loss); decoding is one forward pass.

With the CVAE (spec.cvae), ACT's second encoder reads [CLS, the condition, the chunk's actions]
and its CLS output gives the mean and log-variance of a style latent z; z = mu + sigma * eps,
eps from the training loop's own draw (`ChunkRegression.draw`, from the member's generator, so
a step stays deterministic and CUDA-graph capturable), enters the encoder as one more token,
and the loss adds kl_weight times KL(q(z | obs, actions) || N(0, I)). At inference z = 0.

Layers are post-norm (DETR's and ACT's) without dropout, which would draw from torch's global
RNG and make a member's result depend on its cohort; the positions are added once, at the
input, rather than at every layer.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from policies.config import ActSpec, PolicyConfig


class ChunkRegression(nn.Module):
    """ACT's objective for a network `ens.network(cond, actions, eps) -> (chunk, kl)`
    ((M, B, cfg.cond_dim), normalised actions (M, B, H, A) or None, latent noise
    (M, B, latent) or None -> (M, B, H, A), (M, B)): the chunk regressed directly."""

    def __init__(self, cfg: PolicyConfig, spec: ActSpec) -> None:
        super().__init__()
        self.kl_weight = spec.kl_weight
        self.latent = spec.latent_dim if spec.cvae else 0

    def draw(
        self, shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device
    ) -> Tensor:
        """The CVAE's latent noise (*shape, latent_dim) ~ N(0, I); (*shape, 0) without one."""
        return torch.randn((*shape, self.latent), generator=generator, device=device)

    def loss(self, ens, cond: Tensor, act_n: Tensor, t: Tensor, noise: Tensor) -> Tensor:
        """The L1 error (M, B, H) of the chunk over the learned action dimensions, plus
        kl_weight times each sample's KL with the CVAE (the same at each of its H steps, so
        the mean over them is ACT's l1 + kl_weight * kl). t is the latent noise; the loop's
        chunk noise is unused."""
        chunk, kl = ens.network(cond, act_n, t)
        l1 = ens.learned_mean((chunk - act_n).abs())
        return l1 + self.kl_weight * kl[..., None] if self.latent else l1

    def decode(self, ens, cond: Tensor, noise: Tensor) -> Tensor:
        """Normalised chunks (M, B, H, A) in one pass at z = 0, clipped to the data's range; the
        noise is unused (the decoding is deterministic)."""
        chunk, _ = ens.network(cond, None, None)
        return chunk.clamp(-1.0, 1.0)


class _Attention(nn.Module):
    """Multi-head scaled dot-product attention of x (B, L, dim) over source (B, S, dim)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: Tensor, source: Tensor) -> Tensor:
        (B, L, dim), h = x.shape, self.heads
        q = self.q(x).view(B, L, h, -1).transpose(1, 2)
        k, v = self.kv(source).view(B, source.shape[1], 2, h, -1).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(q, k, v)
        return self.out(y.transpose(1, 2).reshape(B, L, dim))


class _Layer(nn.Module):
    """A post-norm transformer layer: self-attention, then (a decoder's) attention over the
    encoder's output, then a ReLU feed-forward block, each a residual followed by LayerNorm."""

    def __init__(self, dim: int, heads: int, ff: int, cross: bool) -> None:
        super().__init__()
        self.attend = _Attention(dim, heads)
        self.norm1 = nn.LayerNorm(dim)
        self.cross = _Attention(dim, heads) if cross else None
        self.norm2 = nn.LayerNorm(dim) if cross else None
        self.ff = nn.Sequential(nn.Linear(dim, ff), nn.ReLU(), nn.Linear(ff, dim))
        self.norm3 = nn.LayerNorm(dim)

    def forward(self, x: Tensor, memory: Tensor | None = None) -> Tensor:
        x = self.norm1(x + self.attend(x, x))
        if self.cross is not None:
            x = self.norm2(x + self.cross(x, memory))
        return self.norm3(x + self.ff(x))


class ActTransformer(nn.Module):
    """One member's ACT: condition (B, cond_dim), normalised actions (B, H, A) or None, latent
    noise (B, latent_dim) or None -> the chunk (B, H, A) and each sample's KL (B,) (zero
    without the CVAE or without actions, where z = 0)."""

    Spec = ActSpec
    objective = ChunkRegression

    def __init__(self, cfg: PolicyConfig, spec: ActSpec) -> None:
        super().__init__()
        d, H, A = spec.dim, cfg.horizon, cfg.action_dim
        self.spec, self.horizon = spec, H
        self.obs = nn.Linear(cfg.cond_dim, spec.obs_tokens * d)
        self.positions = nn.Embedding(spec.obs_tokens + int(spec.cvae), d)
        self.encoder = nn.ModuleList(
            _Layer(d, spec.heads, spec.ff, cross=False) for _ in range(spec.encoder_layers)
        )
        self.queries = nn.Embedding(H, d)
        self.decoder = nn.ModuleList(
            _Layer(d, spec.heads, spec.ff, cross=True) for _ in range(spec.decoder_layers)
        )
        self.norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, A)
        if spec.cvae:
            self.latent_token = nn.Linear(spec.latent_dim, d)
            # The CVAE's encoder over [CLS, the condition, a_1 .. a_H], with its own positions.
            self.cls = nn.Embedding(1, d)
            self.posterior_obs = nn.Linear(cfg.cond_dim, d)
            self.posterior_actions = nn.Linear(A, d)
            self.posterior_positions = nn.Embedding(H + 2, d)
            self.posterior = nn.ModuleList(
                _Layer(d, spec.heads, spec.ff, cross=False) for _ in range(spec.encoder_layers)
            )
            self.latent_stats = nn.Linear(d, 2 * spec.latent_dim)

    def forward(
        self, cond: Tensor, actions: Tensor | None, eps: Tensor | None
    ) -> tuple[Tensor, Tensor]:
        spec, B = self.spec, cond.shape[0]
        tokens = self.obs(cond).view(B, spec.obs_tokens, spec.dim)
        kl = cond.new_zeros(B)
        if spec.cvae:
            z = cond.new_zeros(B, spec.latent_dim)
            if actions is not None:
                post = torch.cat(
                    [
                        self.cls.weight.expand(B, 1, spec.dim),
                        self.posterior_obs(cond)[:, None],
                        self.posterior_actions(actions),
                    ],
                    dim=1,
                )
                post = post + self.posterior_positions.weight
                for layer in self.posterior:
                    post = layer(post)
                mu, logvar = self.latent_stats(post[:, 0]).chunk(2, dim=-1)
                z = mu + (0.5 * logvar).exp() * eps
                kl = -0.5 * (1 + logvar - mu.pow(2) - logvar.exp()).sum(dim=-1)
            tokens = torch.cat([self.latent_token(z)[:, None], tokens], dim=1)
        memory = tokens + self.positions.weight
        for layer in self.encoder:
            memory = layer(memory)
        x = self.queries.weight.expand(B, self.horizon, spec.dim)
        for layer in self.decoder:
            x = layer(x, memory)
        return self.head(self.norm(x)), kl
