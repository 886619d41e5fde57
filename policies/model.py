"""Building blocks of the stacked policy: layers with a leading member axis M, normalisers,
the LoRA adapter, the action queue and seeding.

Every parameter and normaliser buffer carries the member axis and every linear layer is one
batched matmul over it, so M policies train and sample as one model (docs/architecture.md: batching). A single
`FlowPolicy` is a one-member stack: the single and the ensemble path run the same code, which is
why an ensemble member matches the same policy trained alone.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext
from contextvars import ContextVar
from typing import Literal, NamedTuple, get_args

import numpy as np
import torch
from torch import Tensor, nn

from policies.config import LoraSpec, MatmulPrecision

Trainable = Literal["all", "lora", "lora+encoder"]
"""What a training stage updates: every tensor, the LoRA adapters only, or those and the image
encoder (a pixel policy's Stage 2 with its encoder adapted rather than frozen)."""


def native_bf16() -> bool:
    """Whether this CPU has bfloat16 dot-product instructions (AVX512-BF16 or AMX), where
    oneDNN's bf16 matmuls run at about twice fp32's rate; elsewhere they are emulated."""
    caps = torch.cpu.get_capabilities() if hasattr(torch.cpu, "get_capabilities") else {}
    return bool(caps.get("avx512_bf16") or caps.get("amx_bf16"))


def resolve(precision: MatmulPrecision, device: str | torch.device) -> MatmulPrecision:
    """`precision` as it runs on `device`: 'auto' is 'tf32' on CUDA, 'bf16' on a CPU with
    native bf16 (`native_bf16`) and 'fp32' on any other CPU; 'tf32' on a CPU is 'fp32'."""
    if precision not in get_args(MatmulPrecision):
        raise ValueError(f"precision: use one of {get_args(MatmulPrecision)}, got {precision!r}")
    cuda = torch.device(device).type == "cuda"
    if precision == "auto":
        return "tf32" if cuda else "bf16" if native_bf16() else "fp32"
    return "fp32" if precision == "tf32" and not cuda else precision


_AUTOCAST: ContextVar[bool] = ContextVar("policy_bf16", default=False)
"""Whether the velocity field runs under bf16 autocast (set by `matmul_precision`)."""


@contextmanager
def matmul_precision(
    precision: MatmulPrecision, device: str | torch.device
) -> Iterator[MatmulPrecision]:
    """The policy's matmuls and convolutions inside the block in `precision` (resolved for
    `device`, which the block yields): 'tf32' on CUDA tensor cores (10-bit mantissa, float32
    range and accumulation; what JAX does by default on GPUs), 'fp32' (IEEE, torch's default
    for matmuls) or 'bf16' (`policy_autocast`: only the policy's own layers, never the
    simulator's or the IK's arithmetic). cuDNN's convolutions follow the same setting (torch's
    own default is TF32 for them whatever the matmuls do) and use its deterministic algorithms
    only: the fastest may sum a weight gradient in another order run to run, so the same spec
    would not give the same metrics on the same GPU. The CUDA settings are global to torch, so
    they are restored."""
    resolved = resolve(precision, device)
    tf32 = resolved == "tf32"
    cudnn = torch.backends.cudnn
    # torch >= 2.9 has fp32_precision and refuses reads of the legacy allow_tf32 once the new
    # setting has been used; older torch has only allow_tf32.
    settings = [
        (holder, "fp32_precision", "tf32" if tf32 else "ieee")
        if hasattr(holder, "fp32_precision")
        else (legacy, "allow_tf32", tf32)
        for holder, legacy in (
            (torch.backends.cuda.matmul, torch.backends.cuda.matmul),
            (getattr(cudnn, "conv", cudnn), cudnn),
        )
    ] + [(cudnn, "deterministic", True)]
    before = [getattr(holder, name) for holder, name, _ in settings]
    for holder, name, value in settings:
        setattr(holder, name, value)
    token = _AUTOCAST.set(resolved == "bf16")
    try:
        yield resolved
    finally:
        _AUTOCAST.reset(token)
        for (holder, name, _), value in zip(settings, before):
            setattr(holder, name, value)


def policy_autocast(device: torch.device) -> AbstractContextManager:
    """bf16 autocast of the block where `matmul_precision` asked for bf16 and gradients are on
    (a training step), else a no-op. Decoding stays in fp32: its batches are a few worlds per
    member, where casting the weights costs more than the bf16 matmul saves (bench/README.md).
    The cache is off: a cached cast of a weight would outlive an optimizer step, or a CUDA
    graph's capture."""
    if not (_AUTOCAST.get() and torch.is_grad_enabled()):
        # No autocast object at all: torch refuses to build one for the meta device, on which
        # tests check that a step creates no host tensors.
        return nullcontext()
    return torch.autocast(device.type, dtype=torch.bfloat16, cache_enabled=False)


class Streams(NamedTuple):
    """Independent seeds for what one member's seed drives, so no two draws share a stream."""

    weights: int
    adapters: int
    data: int


def streams(seed: int) -> Streams:
    return Streams(*(int(s) for s in np.random.SeedSequence(seed).generate_state(3)))


def check_tensor(x: Tensor, field: str, shape: Sequence[int | None]) -> None:
    """Raises ValueError naming `field` unless x has `shape` (None: any size) and is finite."""
    ok = x.dim() == len(shape) and all(
        s is None or s == n for s, n in zip(shape, x.shape, strict=True)
    )
    if not ok:
        want = ", ".join("*" if s is None else str(s) for s in shape)
        raise ValueError(f"{field}: expected shape ({want}), got {tuple(x.shape)}")
    if not torch.isfinite(x).all():
        raise ValueError(f"{field}: contains NaN or inf")


def uniform_init_(x: Tensor, fan_in: int, generator: torch.Generator) -> None:
    """nn.Linear's default init U(-1/sqrt(fan_in), 1/sqrt(fan_in)) from a seeded CPU generator
    (on any device: the draw is the same whether x lives on the CPU or a GPU)."""
    bound = fan_in**-0.5
    x.copy_(torch.rand(x.shape, generator=generator) * (2 * bound) - bound)


MAX_Z = 10.0
"""Clip of a normalised observation (data span [-1, 1]): far outside the data (an object knocked
over, say) the network is meaningless anyway, and an unbounded input can overflow it."""


class Normalizer(nn.Module):
    """Per-member, per-dimension min-max scaling to [-1, 1]: x_n = (x - centre) / span.

    Buffers (so they travel in the state_dict): centre and span, the half-range (M, dim), and keep (M, dim),
    0 on held dimensions, which normalise to 0 and unnormalise to their training mean whatever
    the network says. `floor` (dim,) bounds span from below (see policies.config.RANGE_FLOOR).
    """

    def __init__(self, members: int, floor: Sequence[float], held: Sequence[int] = ()) -> None:
        super().__init__()
        dim = len(floor)
        self.register_buffer("centre", torch.zeros(members, dim))
        self.register_buffer("span", torch.ones(members, dim))
        self.register_buffer("keep", torch.ones(members, dim))
        self.floor = torch.tensor(floor, dtype=torch.float32)
        self.held = list(held)

    @torch.no_grad()
    def fit(self, member: int, x: Tensor) -> None:
        """Fits member's statistics on x (N, dim)."""
        lo, hi = x.min(dim=0).values, x.max(dim=0).values
        self.centre[member] = (lo + hi) / 2
        self.span[member] = torch.maximum((hi - lo) / 2, self.floor.to(x.device))
        self.centre[member, self.held] = x.mean(dim=0)[self.held]
        self.keep[member, self.held] = 0.0

    def _view(self, stat: Tensor, x: Tensor) -> Tensor:
        return stat.reshape(stat.shape[0], *([1] * (x.dim() - 2)), stat.shape[1])

    def normalize(self, x: Tensor) -> Tensor:
        """x (M, ..., dim) -> (x - centre) / span member by member, held dims 0, clipped to
        +-MAX_Z."""
        z = (x - self._view(self.centre, x)) / self._view(self.span, x)
        return (z * self._view(self.keep, x)).clamp(-MAX_Z, MAX_Z)

    def unnormalize(self, x: Tensor) -> Tensor:
        v = self._view
        return x * v(self.span, x) * v(self.keep, x) + v(self.centre, x)

    def keep_mask(self, x: Tensor) -> Tensor:
        """keep viewed to broadcast against x (M, ..., dim)."""
        return self._view(self.keep, x)


class LoraAdapter(nn.Module):
    """Time-modulated low-rank residual: scaling * ((x A^T) * g(t)) B^T, per member.

    g(t) = 1 + emb(t) G^T gates each rank component by the flow time, so the residual can act
    differently near noise and near data. B and G start at zero: the residual is exactly zero at
    step 0 and g(t) = 1, so B gets gradients first. Written by hand rather than with PEFT because
    PEFT wraps nn.Linear, while these layers are stacked (M, out, in) matmuls and need the time
    embedding as a second input; the whole adapter is these few lines.
    """

    def __init__(self, members: int, d_in: int, d_out: int, time_dim: int, spec: LoraSpec) -> None:
        super().__init__()
        self.scaling = spec.scaling
        self.A = nn.Parameter(torch.zeros(members, spec.rank, d_in))
        self.B = nn.Parameter(torch.zeros(members, d_out, spec.rank))
        self.G = nn.Parameter(torch.zeros(members, spec.rank, time_dim))

    def forward(self, x: Tensor, temb: Tensor) -> Tensor:
        """x (M, B, in), temb (M, B, E) -> (M, B, out)."""
        gate = 1 + torch.bmm(temb, self.G.transpose(1, 2))
        low = torch.bmm(x, self.A.transpose(1, 2)) * gate
        return self.scaling * torch.bmm(low, self.B.transpose(1, 2))


class StackedLinear(nn.Module):
    """M independent linear layers y[m] = x[m] W[m]^T + b[m] as one batched matmul."""

    def __init__(self, members: int, d_in: int, d_out: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(members, d_out, d_in))
        self.bias = nn.Parameter(torch.zeros(members, d_out))
        self.adapter: LoraAdapter | None = None

    def forward(self, x: Tensor, temb: Tensor) -> Tensor:
        """x (M, B, in), temb (M, B, E) -> (M, B, out)."""
        y = torch.baddbmm(self.bias[:, None, :], x, self.weight.transpose(1, 2))
        return y if self.adapter is None else y + self.adapter(x, temb)


class ActionQueue:
    """Executes the first n actions of each chunk before asking for a new one (LeRobot's queue)."""

    def __init__(self, n_action_steps: int) -> None:
        self.n_action_steps = n_action_steps
        self.actions: deque[Tensor] = deque()

    def pop(self, predict_chunk: Callable[[], Tensor]) -> Tensor:
        """Next action (..., A); predict_chunk() -> (..., H, A) is called when the queue is empty."""
        if not self.actions:
            self.actions.extend(predict_chunk().unbind(dim=-2)[: self.n_action_steps])
        return self.actions.popleft()
