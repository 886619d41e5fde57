"""`Ensemble` (M stacked policies) and `FlowPolicy` (one policy with LeRobot's interface).

The velocity field (the action head) maps [normalised obs, time embedding, noisy chunk x_t] to
dx_t/dt of the whole (H, A) chunk; the flow-time convention is stated in `policies.flow_matching`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import get_args

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from core import graphs
from core.graphs import Replayed
from policies.config import FOURIER_SEED, LoraSpec, PolicyConfig
from policies.data import ChunkDataset
from policies.flow_matching import FlowMatching, time_embedding
from policies.model import (
    ActionQueue,
    LoraAdapter,
    Normalizer,
    StackedLinear,
    Trainable,
    check_tensor,
    policy_autocast,
    streams,
    uniform_init_,
)
from policies.vision import VisionEncoder


class Ensemble(nn.Module):
    """M flow-matching policies with shared shapes; member m only ever touches index m. An
    observation's width D is cfg.input_dim: the state, then a pixel policy's frames.

    Also the base of the other stacked networks (policies.networks): a subclass replaces the
    head (`_build_head`, `_init_head`, `network`) and its objective (`objective`: the training
    draw, loss and decoding, policies.flow_matching.FlowMatching here); the condition (state,
    Fourier features, image encoder), the normalisers, decoding, stacking and the training
    loop are shared."""

    def __init__(self, cfg: PolicyConfig, members: int, lora: LoraSpec | None = None) -> None:
        super().__init__()
        if members < 1:
            raise ValueError(f"members: an ensemble needs at least one, got {members}")
        self.cfg, self.size, self.lora = cfg, members, lora
        self._build_head()
        self.encoder = VisionEncoder(members, cfg.vision) if cfg.vision else None
        if cfg.fourier:
            f = cfg.fourier
            gen = torch.Generator().manual_seed(FOURIER_SEED)
            freqs = torch.randn(len(f.dims), f.features // 2, generator=gen) * f.scale
            # Not persistent: a fixed function of the config, so stacked members share it and
            # checkpoints need not carry it.
            self.register_buffer("fourier_freqs", freqs, persistent=False)
            # The feature columns as a device tensor: indexing by a Python list copies the
            # index from the host, which a CUDA graph capture refuses.
            self.register_buffer("fourier_dims", torch.tensor(f.dims), persistent=False)
            self.register_buffer("fourier_low", torch.tensor(f.low), persistent=False)
            self.register_buffer(
                "fourier_span", torch.tensor(f.high) - torch.tensor(f.low), persistent=False
            )
        self.obs_norm = Normalizer(members, cfg.floors("obs"))
        self.action_norm = Normalizer(members, cfg.floors("action"), cfg.held_actions)
        self.reset()

    def _build_head(self) -> None:
        """The velocity field's stacked layers, FiLM generators and LoRA adapters, and the flow
        objective."""
        cfg, members, lora = self.cfg, self.size, self.lora
        self.objective = FlowMatching()
        chunk, cond = cfg.horizon * cfg.action_dim, cfg.cond_dim + cfg.time_dim
        dims = [cond + chunk, *[cfg.hidden] * cfg.depth, chunk]
        targeted = lora.targeted(cfg.layer_names) if lora else ()
        self.layers, self.film = nn.ModuleDict(), nn.ModuleDict()
        for name, d_in, d_out in zip(cfg.layer_names, dims[:-1], dims[1:], strict=True):
            self.layers[name] = StackedLinear(members, d_in, d_out)
            if name in targeted:
                self.layers[name].adapter = LoraAdapter(members, d_in, d_out, cfg.time_dim, lora)
            if name != "out":
                self.film[name] = StackedLinear(members, cond, 2 * d_out)

    def _init_head(self, m: int, gen: torch.Generator) -> None:
        """Member m's head weights, drawn from gen (nn.Linear's default distribution)."""
        for layer in [*self.layers.values(), *self.film.values()]:
            uniform_init_(layer.weight[m], layer.weight.shape[2], gen)
            uniform_init_(layer.bias[m], layer.weight.shape[2], gen)

    @property
    def device(self) -> torch.device:
        return self.obs_norm.centre.device

    @classmethod
    def initialise(
        cls, cfg: PolicyConfig, seeds: Sequence[int], datasets: Sequence[ChunkDataset]
    ) -> Ensemble:
        """Fresh members: weights from each seed, normalisers fitted on each member's dataset."""
        ens = cls(cfg, len(seeds))
        with torch.no_grad():
            for m, (seed, ds) in enumerate(zip(seeds, datasets, strict=True)):
                gen = torch.Generator().manual_seed(streams(seed).weights)
                ens._init_head(m, gen)
                if ens.encoder is not None:
                    ens.encoder.init_member(m, gen)
                ens.obs_norm.fit(m, ds.obs[:, : cfg.obs_dim])
                # Windows start at every step once, so actions[:, 0] are exactly the raw actions.
                ens.action_norm.fit(m, ds.actions[:, 0])
        return ens

    def with_lora(self, lora: LoraSpec, seeds: Sequence[int]) -> Ensemble:
        """A copy with fresh zero-init adapters, so its outputs equal this ensemble's exactly."""
        if self.lora is not None:
            raise ValueError("lora: this ensemble already has adapters")
        if len(seeds) != self.size:
            raise ValueError(f"seeds: {len(seeds)} seeds for {self.size} members")
        out = Ensemble(self.cfg, self.size, lora).to(self.device)
        out.load_state_dict(self.state_dict(), strict=False)  # everything but the adapters
        with torch.no_grad():
            for m, seed in enumerate(seeds):
                gen = torch.Generator().manual_seed(streams(seed).adapters)
                for layer in out.layers.values():
                    if layer.adapter is not None:
                        uniform_init_(layer.adapter.A[m], layer.adapter.A.shape[2], gen)
        return out

    def decoded(self, noise_scale: float | None = None, flow_steps: int | None = None) -> Ensemble:
        """A copy that decodes with another initial noise scale or number of flow steps (the
        same weights: the same policy, sampled otherwise)."""
        changes = {"noise_scale": noise_scale, "flow_steps": flow_steps}
        cfg = replace(self.cfg, **{k: v for k, v in changes.items() if v is not None})
        out = type(self)(cfg, self.size, self.lora).to(self.device)
        out.load_state_dict(self.state_dict())
        return out.requires_grad_(False)

    def set_trainable(self, trainable: Trainable) -> list[Tensor]:
        """Applies the freeze filter ('lora': adapter tensors only; 'lora+encoder': those and
        the image encoder) and returns what trains."""
        if trainable not in get_args(Trainable):
            raise ValueError(f"trainable: use one of {get_args(Trainable)}, got {trainable!r}")
        if trainable != "all" and self.lora is None:
            raise ValueError(f"trainable: {trainable!r} needs adapters; build them with with_lora")
        if trainable == "lora+encoder" and self.encoder is None:
            raise ValueError("trainable: 'lora+encoder' needs an image encoder (cfg.vision)")
        for name, p in self.named_parameters():
            adapted = ".adapter." in name or (
                trainable == "lora+encoder" and name.startswith("encoder.")
            )
            p.requires_grad_(trainable == "all" or adapted)
        return [p for p in self.parameters() if p.requires_grad]

    def draw_time(
        self, shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device
    ) -> Tensor:
        """The objective's training draw `shape` (and any trailing dims it adds) from
        `generator` (None: torch's global RNG), on `device`: flow times here, diffusion steps
        or a CVAE's latent noise for other networks."""
        return self.objective.draw(shape, generator, device)

    def split(self, obs: Tensor) -> tuple[Tensor, Tensor | None]:
        """Raw obs (M, B, cfg.input_dim) -> the state (M, B, obs_dim) and the frames
        (M, B, vision.pixels), None for a state policy."""
        d = self.cfg.obs_dim
        return obs[..., :d], (obs[..., d:] if self.encoder is not None else None)

    def condition(
        self, obs_n: Tensor, pixels: Tensor | None = None, crop_at: Tensor | None = None
    ) -> Tensor:
        """What the velocity field is conditioned on (M, B, cfg.cond_dim): the normalised state
        obs_n (M, B, obs_dim), its Fourier features (cfg.fourier), then the encoded frames
        (policies.vision.VisionEncoder)."""
        parts = [obs_n]
        if self.cfg.fourier:
            raw = self.obs_norm.unnormalize(obs_n).index_select(-1, self.fourier_dims)
            z = 2 * math.pi * ((raw - self.fourier_low) / self.fourier_span) @ self.fourier_freqs
            parts += [torch.sin(z), torch.cos(z)]
        if self.encoder is not None:
            parts.append(self.encoder(pixels, crop_at))
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)

    def network(self, cond: Tensor, x_t: Tensor, t: Tensor) -> Tensor:
        """What the objective trains and decodes through: the velocity field."""
        return self.velocity(cond, x_t, t)

    def velocity(self, obs_n: Tensor, x_t: Tensor, t: Tensor) -> Tensor:
        """Condition obs_n (M, B, cfg.cond_dim) (`condition`), chunk x_t (M, B, H, A), time t
        (M, B) -> (M, B, H, A).

        A residual MLP whose every hidden activation is FiLM-modulated by [obs, emb(t)]: the
        target (x_t - x_0) / t needs a gain on x_t that depends on t, which a product gives
        directly and concatenation alone learns slowly.
        """
        temb = time_embedding(t, self.cfg.time_dim)
        cond = torch.cat([obs_n, temb], dim=-1)
        h = torch.cat([cond, x_t.flatten(2)], dim=-1)
        with policy_autocast(x_t.device):
            for i, name in enumerate(self.cfg.layer_names[:-1]):
                scale, shift = self.film[name](cond, temb).chunk(2, dim=-1)
                y = F.silu(self.layers[name](h, temb)) * (1 + scale) + shift
                h = y if i == 0 else h + y
            v = self.layers["out"](h, temb)
        return v.view(x_t.shape).to(x_t.dtype)

    def normalised_loss(
        self,
        obs_n: Tensor,
        act_n: Tensor,
        t: Tensor,
        noise: Tensor,
        pixels: Tensor | None = None,
        crop_at: Tensor | None = None,
    ) -> Tensor:
        """The objective's loss (M, B, H) per sample and chunk step, on normalised data (the
        state obs_n (M, B, obs_dim), raw frames `pixels` for a pixel policy), at the training
        draw t (`draw_time`)."""
        cond = self.condition(obs_n, pixels, crop_at)
        return self.objective.loss(self, cond, act_n, t, noise)

    def learned_mean(self, x: Tensor) -> Tensor:
        """x (M, B, H, A) -> its mean over the learned (not held) action dims (M, B, H)."""
        keep = self.action_norm.keep_mask(x)
        return (x * keep).sum(dim=-1) / keep.sum(dim=-1)

    def compute_loss(self, obs: Tensor, actions: Tensor, t: Tensor, noise: Tensor) -> Tensor:
        """Raw obs (M, B, cfg.input_dim), actions (M, B, H, A), the training draw t (M, B, ...)
        (`draw_time`), noise (M, B, H, A) -> (M, B, H); frames are centre-cropped (the training
        loop's random crops are its own)."""
        M, H, A = self.size, self.cfg.horizon, self.cfg.action_dim
        check_tensor(obs, "obs", (M, None, self.cfg.input_dim))
        B = obs.shape[1]
        check_tensor(actions, "actions", (M, B, H, A))
        check_tensor(t, "t", (M, B, *t.shape[2:]))
        check_tensor(noise, "noise", (M, B, H, A))
        state, pixels = self.split(obs)
        obs_n, act_n = self.obs_norm.normalize(state), self.action_norm.normalize(actions)
        return self.normalised_loss(obs_n, act_n, t, noise, pixels)

    @torch.no_grad()
    def sample(self, obs: Tensor, noise: Tensor) -> Tensor:
        """Decodes chunks (M, B, H, A) from raw obs (M, B, cfg.input_dim) by the objective,
        starting at noise (M, B, H, A) (already scaled: see PolicyConfig.noise_scale). A pixel
        policy encodes its frames once per chunk, not once per flow step."""
        state, pixels = self.split(obs)
        cond = self.condition(self.obs_norm.normalize(state), pixels)
        return self.action_norm.unnormalize(self.objective.decode(self, cond, noise))

    def predict_action_chunk(
        self, obs: Tensor, seed: int | None = None, generator: torch.Generator | None = None
    ) -> Tensor:
        """obs (M, B, D) -> chunks (M, B, H, A); member m decodes obs[m].

        The noise (B, H, A) is drawn once from `seed` (else `generator`, else torch's global RNG)
        and shared by every member, so member m here matches `member(m)` with the same seed (up
        to the batched matmul's rounding, which may change with M).
        """
        if seed is not None:
            generator = torch.Generator(self.device).manual_seed(seed)
        return self._decode(obs, generator, self.sample)

    def chunk_sampler(self, graph: bool | None = None) -> Callable[..., Tensor]:
        """predict_action_chunk(obs, generator=None) for calls of one obs shape, the flow
        integration (a few hundred small kernels) replayed as a CUDA graph on CUDA
        (core.graphs.Replayed; graph None: core.graphs.CONTROL_GRAPH, as the control step). The
        noise is drawn eagerly from the generator as in predict_action_chunk, so both return
        the same chunks; on CUDA the chunks are overwritten by the next call."""
        replayed = Replayed(
            self.sample, self.device, graphs.CONTROL_GRAPH if graph is None else graph
        )
        return lambda obs, generator=None: self._decode(obs, generator, replayed)

    def _decode(self, obs: Tensor, generator: torch.Generator | None, sample) -> Tensor:
        check_tensor(obs, "obs", (self.size, None, self.cfg.input_dim))
        shape = (obs.shape[1], self.cfg.horizon, self.cfg.action_dim)
        noise = torch.randn(shape, generator=generator, device=self.device) * self.cfg.noise_scale
        return sample(obs.to(self.device), noise.expand(self.size, *shape))

    def select_action(self, obs: Tensor) -> Tensor:
        """obs (M, B, D) -> next action (M, B, A), from the chunk queue (see PolicyConfig)."""
        if self._select_gen is None:
            self._select_gen = torch.Generator(self.device).manual_seed(self._select_seed)
        return self._queue.pop(lambda: self.predict_action_chunk(obs, generator=self._select_gen))

    def reset(self, seed: int = 0) -> None:
        """Empties the action queue and reseeds the noise `select_action` draws."""
        self._queue = ActionQueue(self.cfg.n_action_steps)
        self._select_seed, self._select_gen = seed, None

    def member(self, m: int) -> FlowPolicy:
        """An independent copy of member m as a one-member policy."""
        if not 0 <= m < self.size:
            raise ValueError(f"m: member {m} is out of range 0..{self.size - 1}")
        one = type(self)(self.cfg, 1, self.lora).to(self.device)
        one.load_state_dict({k: v[m : m + 1].clone() for k, v in self.state_dict().items()})
        return FlowPolicy(one)

    @staticmethod
    def stack(policies: Sequence[FlowPolicy | Ensemble]) -> Ensemble:
        """Concatenates policies or ensembles (same config and LoRA spec) along the member axis."""
        parts = [p.ensemble if isinstance(p, FlowPolicy) else p for p in policies]
        if not parts:
            raise ValueError("policies: nothing to stack")
        for i, p in enumerate(parts):
            if type(p) is not type(parts[0]) or p.cfg != parts[0].cfg or p.lora != parts[0].lora:
                raise ValueError(f"policies[{i}]: config or LoRA spec differs from policies[0]")
        first = parts[0]
        out = type(first)(first.cfg, sum(p.size for p in parts), first.lora).to(first.device)
        states = [p.state_dict() for p in parts]
        out.load_state_dict({k: torch.cat([s[k] for s in states]) for k in states[0]})
        return out


class FlowPolicy(nn.Module):
    """One policy: a one-member `Ensemble` seen without the member axis.

    forward(batch) -> (loss, metrics), predict_action_chunk, select_action and reset follow
    LeRobot's PreTrainedPolicy; the chunk vocabulary is in `PolicyConfig`'s docstring.
    """

    def __init__(self, ensemble: Ensemble) -> None:
        super().__init__()
        if ensemble.size != 1:
            raise ValueError(f"ensemble: a FlowPolicy holds one member, got {ensemble.size}")
        self.ensemble = ensemble

    @property
    def cfg(self) -> PolicyConfig:
        return self.ensemble.cfg

    @property
    def lora(self) -> LoraSpec | None:
        return self.ensemble.lora

    def compute_loss(self, obs: Tensor, actions: Tensor, t: Tensor, noise: Tensor) -> Tensor:
        """obs (B, D), actions (B, H, A), time (B,), noise (B, H, A) -> loss (B, H)."""
        return self.ensemble.compute_loss(obs[None], actions[None], t[None], noise[None])[0]

    def forward(
        self, batch: dict[str, Tensor], generator: torch.Generator | None = None
    ) -> tuple[Tensor, dict[str, float]]:
        """batch {'obs': (B, D), 'actions': (B, H, A)} -> (mean loss, metrics); draws t and noise."""
        obs, actions = batch["obs"], batch["actions"]
        t = self.ensemble.draw_time(obs.shape[:1], generator, obs.device)
        noise = torch.randn(actions.shape, generator=generator, device=obs.device)
        loss = self.compute_loss(obs, actions, t, noise).mean()
        return loss, {"loss": loss.item()}

    def predict_action_chunk(self, obs: Tensor, seed: int | None = None) -> Tensor:
        """obs (B, D) -> chunk (B, H, A); `seed` fixes the noise (None: torch's global RNG)."""
        check_tensor(obs, "obs", (None, self.cfg.input_dim))
        return self.ensemble.predict_action_chunk(obs[None], seed=seed)[0]

    def select_action(self, obs: Tensor) -> Tensor:
        """obs (B, D) -> next action (B, A); a new chunk every `cfg.n_action_steps` calls."""
        check_tensor(obs, "obs", (None, self.cfg.input_dim))
        return self.ensemble.select_action(obs[None])[0]

    def reset(self, seed: int = 0) -> None:
        self.ensemble.reset(seed)
