"""Training: one readable loop that updates M stacked members per optimizer step.

`train` is `train_ensemble` with M = 1, so a member of an ensemble and the same policy trained
alone run identical arithmetic on identical random draws; the one-by-one baseline the benchmark
compares against is this same loop called M times.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from core.graphs import CUDA_GRAPH, Replayed
from policies.config import LoraSpec, PolicyConfig, TrainConfig, VisionSpec
from policies.data import ChunkDataset
from policies.flow_matching import sample_time
from policies.model import Trainable, streams
from policies.networks import ensemble_class
from policies.policy import Ensemble, FlowPolicy

DRAW_BLOCK = 32
"""Steps of minibatch indices, times and noise drawn per generator call. Fixed (never derived
from M) so that every member's random stream is the same whatever ensemble it trains in."""


@dataclass(frozen=True)
class TrainResult:
    policy: FlowPolicy
    losses: list[float]
    """Mean flow-matching loss of every step (normalised action units)."""


@dataclass(frozen=True)
class EnsembleTrainResult:
    ensemble: Ensemble
    losses: list[Tensor]
    """Per member m, (tc[m].steps,): the mean flow-matching loss of each of its steps."""


def lr_at(tc: TrainConfig, step: int) -> float:
    """Learning rate of `step`: a linear warm-up, then a cosine from the peak to
    `final_lr_fraction` of it at the last step; 0 from `tc.steps` on (a member whose stage is
    over while longer members of its ensemble train on)."""
    if step >= tc.steps:
        return 0.0
    if step < tc.warmup_steps:
        return tc.lr * (step + 1) / tc.warmup_steps
    span = max(tc.steps - tc.warmup_steps - 1, 1)
    progress = min((step - tc.warmup_steps) / span, 1.0)
    floor = tc.final_lr_fraction * tc.lr
    return floor + (tc.lr - floor) * 0.5 * (1 + math.cos(math.pi * progress))


def ema_weight_at(tc: TrainConfig, step: int) -> float:
    """Weight of step's new weights in the moving average: 1 - min(ema_decay, (1 + step) /
    (10 + step)); 0 from `tc.steps` on, so a finished member's average stays put."""
    if step >= tc.steps:
        return 0.0
    return 1.0 - min(tc.ema_decay, (1 + step) / (10 + step))


class StackedAdamW:
    """AdamW (torch.optim.AdamW's update) over stacked (M, ...) tensors with a learning rate per
    member. AdamW is elementwise, so this equals M independent optimizers; torch's would force
    one learning rate on every member, and members may follow different schedules (a member
    with lr 0 is left exactly as it is). Each member's slices go through torch's fused AdamW
    kernel, one pass over the weights, gradients and moments (where a sequence of elementwise
    ops made some ten: a fifth of a CPU training step)."""

    def __init__(
        self, params: list[Tensor], weight_decay: float, betas=(0.9, 0.999), eps: float = 1e-8
    ) -> None:
        self.weight_decay, self.betas, self.eps = weight_decay, betas, eps
        # The step count lives on the device, so a captured step reads the current count; the
        # fused kernel takes one (float32) count per tensor, here all the same.
        self.t = torch.zeros((), dtype=torch.float32, device=params[0].device)
        self.m = [torch.zeros_like(p) for p in params]
        self.v = [torch.zeros_like(p) for p in params]
        self._steps = [self.t] * len(params)
        # Member i's views of the weights and moments, made once: the kernel updates them in
        # place, so they stay the stacked tensors' slices for the whole run. Taken of detached
        # weights: a view autograd tracks would keep the weight's gradient node alive with the
        # stream it was made on, and a CUDA graph capture of the step then fails in
        # autograd.grad (it would make that stream wait on the capturing one).
        self._members = [
            ([p.detach()[i] for p in params], [m[i] for m in self.m], [v[i] for v in self.v])
            for i in range(params[0].shape[0])
        ]

    @torch.no_grad()
    def step(self, grads: Sequence[Tensor], lr: Tensor) -> None:
        """grads like params; lr (M,)."""
        self.t.add_(1)
        b1, b2 = self.betas
        # The fused kernel reads a gradient as if laid out like its weight; autograd.grad gives
        # a transposed layer's weight gradient transposed, which it would silently misread.
        grads = [g.contiguous() for g in grads]
        for i, (p, m, v) in enumerate(self._members):
            torch._fused_adamw_(
                p,
                [g[i] for g in grads],
                m,
                v,
                [],
                self._steps,
                lr=lr[i],
                beta1=b1,
                beta2=b2,
                weight_decay=self.weight_decay,
                eps=self.eps,
                amsgrad=False,
                maximize=False,
            )


class _Step:
    """One optimizer step of every member: (idx (M, B), t (M, B), noise (M, B, H, A), lr (M,),
    ema_w (M,), and for a pixel policy with crops crop_at (M, B, cameras, 2)) -> per-member loss
    (M,), then the moving average `ema` of the trained tensors.
    On CUDA the step (some hundred small kernels, bound by their launch cost) is captured in a
    CUDA graph after WARMUP eager steps and replayed from then on."""

    WARMUP = 3

    def __init__(
        self, ens: Ensemble, params: list[Tensor], data: _StackedData, weight_decay: float
    ) -> None:
        self.ens, self.params, self.data = ens, params, data
        self.adam = StackedAdamW(params, weight_decay)
        self.ema = [p.detach().clone() for p in params]
        self.rows = torch.arange(ens.size, device=ens.device)[:, None]
        self._replayed = Replayed(self._eager, ens.device, CUDA_GRAPH, warmup=self.WARMUP)

    def _eager(
        self, idx: Tensor, t: Tensor, noise: Tensor, lr: Tensor, ema_w: Tensor, *crop_at: Tensor
    ) -> Tensor:
        d, rows = self.data, self.rows
        pixels = None if d.pixels is None else d.pixels[rows, idx]
        loss = self.ens.normalised_loss(
            d.obs[rows, idx], d.actions[rows, idx], t, noise, pixels, *crop_at
        )
        per_member = loss.mean(dim=(1, 2))  # (M,)
        grads = torch.autograd.grad(per_member.sum(), self.params)
        self.adam.step(grads, lr)
        with torch.no_grad():
            for e, p in zip(self.ema, self.params, strict=True):
                e.lerp_(p, ema_w.view(-1, *[1] * (p.dim() - 1)))
        return per_member.detach()

    @torch.no_grad()
    def finish(self) -> None:
        """Replaces the trained tensors by their moving averages."""
        for e, p in zip(self.ema, self.params, strict=True):
            p.copy_(e)

    def __call__(self, *inputs: Tensor) -> Tensor:
        return self._replayed(*inputs)


@dataclass(frozen=True)
class _StackedData:
    """Every member's windows, normalised by its own normaliser and zero-padded to the longest;
    a pixel policy's frames kept apart, raw and in uint8 (a quarter of float32's memory)."""

    obs: Tensor  # (M, N_max, obs_dim)
    actions: Tensor  # (M, N_max, H, A)
    sizes: list[int]  # real windows per member
    pixels: Tensor | None  # (M, N_max, vision.pixels) uint8, or None


def _stack_data(ens: Ensemble, datasets: Sequence[ChunkDataset]) -> _StackedData:
    cfg, n_max, dev = ens.cfg, max(len(d) for d in datasets), ens.device
    obs = torch.zeros(ens.size, n_max, cfg.obs_dim, device=dev)
    act = torch.zeros(ens.size, n_max, cfg.horizon, cfg.action_dim, device=dev)
    pixels = (
        None
        if cfg.vision is None
        else torch.zeros(ens.size, n_max, cfg.vision.pixels, device=dev, dtype=torch.uint8)
    )
    for m, ds in enumerate(datasets):
        state, frames = ens.split(ds.obs)
        obs[m, : len(ds)], act[m, : len(ds)] = state.to(dev), ds.actions.to(dev)
        if pixels is not None:
            pixels[m, : len(ds)] = frames.to(dev, torch.uint8)
    with torch.no_grad():
        obs, act = ens.obs_norm.normalize(obs), ens.action_norm.normalize(act)
    return _StackedData(obs, act, [len(d) for d in datasets], pixels)


def _draw(
    gens: list[torch.Generator],
    sizes: list[int],
    steps: int,
    shape: tuple[int, ...],
    vision: VisionSpec | None = None,
    draw_time: Callable[..., Tensor] = sample_time,
) -> list[Tensor]:
    """Per-member draws for `steps` steps, in a fixed order per generator: minibatch indices,
    the objective's draw (`draw_time(shape, generator, device)`, Ensemble.draw_time: flow
    times, diffusion steps, a CVAE's latent noise), noise, then a pixel policy's crop corners.
    Returns idx (S, M, B), t (S, M, B, ...), noise (S, M, B, H, A) and, with crops, crop_at
    (S, M, B, cameras, 2)."""
    B, dev = shape[0], gens[0].device
    crops = vision is not None and vision.crop > 0
    draws = []
    for gen, n in zip(gens, sizes, strict=True):
        member = [
            torch.randint(n, (steps, B), generator=gen, device=dev),
            draw_time((steps, B), gen, dev),
            torch.randn((steps, *shape), generator=gen, device=dev),
        ]
        if crops:
            corner = (steps, B, vision.cameras, 2)
            member.append(torch.randint(vision.crop + 1, corner, generator=gen, device=dev))
        draws.append(member)
    return [torch.stack(x, 1) for x in zip(*draws, strict=True)]


def _check_inputs(
    cfg: PolicyConfig,
    tcs: Sequence[TrainConfig],
    datasets: Sequence[ChunkDataset],
    seeds: Sequence[int],
    init: Ensemble | None,
) -> None:
    if not datasets:
        raise ValueError("datasets: no members; pass one ChunkDataset per member")
    if len(seeds) != len(datasets):
        raise ValueError(f"seeds: {len(seeds)} seeds for {len(datasets)} datasets")
    if len(tcs) != len(datasets):
        raise ValueError(f"tc: {len(tcs)} train configs for {len(datasets)} datasets")
    if any(t.batch_size != tcs[0].batch_size for t in tcs):
        raise ValueError("tc: members train in lockstep, so batch_size must agree")
    if any(t.weight_decay != tcs[0].weight_decay for t in tcs):
        raise ValueError("tc: members share one optimizer, so weight_decay must agree")
    # A dataset's obs width is the policy's whole input: the state, then any frames.
    want = {"obs_dim": "input_dim", "horizon": "horizon", "action_dim": "action_dim"}
    for m, ds in enumerate(datasets):
        for field, name in want.items():
            if getattr(ds, field) != getattr(cfg, name):
                raise ValueError(
                    f"{field}: datasets[{m}] has {getattr(ds, field)}, cfg.{name} is "
                    f"{getattr(cfg, name)}"
                )
    if init is not None and (init.cfg != cfg or init.size != len(datasets)):
        raise ValueError(f"init: needs cfg == the given cfg and {len(datasets)} members")


def _start(
    cfg: PolicyConfig,
    datasets: Sequence[ChunkDataset],
    seeds: Sequence[int],
    init: Ensemble | None,
    trainable: Trainable,
    lora: LoraSpec | None,
) -> Ensemble:
    """The model at step 0: fresh (Stage 1), a LoRA copy of init, or a full copy of init."""
    if trainable in ("lora", "lora+encoder"):
        if init is None:
            raise ValueError(f"init: trainable={trainable!r} adapts a trained ensemble; pass init")
        return init.with_lora(lora or LoraSpec(), seeds)
    if trainable != "all":
        raise ValueError(f"trainable: use 'all', 'lora' or 'lora+encoder', got {trainable!r}")
    if lora is not None:
        raise ValueError("lora: adapters train only with trainable='lora' (fullft takes None)")
    if init is None:
        return ensemble_class(cfg).initialise(cfg, seeds, datasets)
    # A copy, so fine-tuning never writes into the caller's theta_0.
    return Ensemble.stack([init])


def train_ensemble(
    cfg: PolicyConfig,
    tc: TrainConfig | Sequence[TrainConfig],
    datasets: Sequence[ChunkDataset],
    seeds: Sequence[int],
    init: Ensemble | None = None,
    trainable: Trainable = "all",
    lora: LoraSpec | None = None,
    device: str | torch.device = "cpu",
) -> EnsembleTrainResult:
    """Trains M members, member m on datasets[m] with seeds[m] (and tc[m] when tc is a list).

    Members train in lockstep for the longest member's steps; a shorter member's learning rate
    and moving-average weight are 0 after its own last step, so it ends exactly where it would
    have ended alone. The returned ensemble holds each member's moving average (EMA) weights.

    Stage 1: init=None. Stage 2: init = the Stage-1 ensemble (kept unchanged, normalisers
    reused) with trainable='lora' (theta_0 frozen, `lora` adapters, default LoraSpec()),
    'lora+encoder' (a pixel policy's image encoder adapted too) or trainable='all' (the fullft
    ablation). One optimizer step updates every member on its own
    minibatch; each member's loss depends on its own parameters only, so the gradient of the
    summed loss is every member's own gradient.
    """
    tcs = [tc] * len(datasets) if isinstance(tc, TrainConfig) else list(tc)
    _check_inputs(cfg, tcs, datasets, seeds, init)
    ens = _start(cfg, datasets, seeds, init, trainable, lora).to(device)
    data = _stack_data(ens, datasets)
    step_fn = _Step(ens, ens.set_trainable(trainable), data, tcs[0].weight_decay)
    steps, B = max(t.steps for t in tcs), tcs[0].batch_size
    lrs = torch.tensor([[lr_at(t, s) for t in tcs] for s in range(steps)], device=ens.device)
    ema_w = torch.tensor(
        [[ema_weight_at(t, s) for t in tcs] for s in range(steps)], device=ens.device
    )
    gens = [torch.Generator(ens.device).manual_seed(streams(s).data) for s in seeds]
    losses = torch.zeros(steps, ens.size, device=ens.device)
    for step in range(steps):
        if step % DRAW_BLOCK == 0:
            # Always a whole block, so a member's draws do not depend on when its ensemble stops.
            shape = (B, cfg.horizon, cfg.action_dim)
            block = _draw(gens, data.sizes, DRAW_BLOCK, shape, cfg.vision, ens.draw_time)
        idx, t, noise, *crop_at = (x[step % DRAW_BLOCK] for x in block)
        # Kept on the device: reading it every step would be a CPU-GPU sync point.
        losses[step] = step_fn(idx, t, noise, lrs[step], ema_w[step], *crop_at)
    step_fn.finish()
    ens.requires_grad_(False)
    return EnsembleTrainResult(ens, [losses[: t.steps, m].cpu() for m, t in enumerate(tcs)])


def train(
    cfg: PolicyConfig,
    tc: TrainConfig,
    dataset: ChunkDataset,
    seed: int = 0,
    init: FlowPolicy | None = None,
    trainable: Trainable = "all",
    lora: LoraSpec | None = None,
    device: str | torch.device = "cpu",
) -> TrainResult:
    """Trains one policy; exactly `train_ensemble` with one member (see its docstring)."""
    stacked = None if init is None else Ensemble.stack([init])
    res = train_ensemble(cfg, tc, [dataset], [seed], stacked, trainable, lora, device)
    return TrainResult(res.ensemble.member(0), res.losses[0].tolist())
