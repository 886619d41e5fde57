"""Building blocks of the stacked policy: layers with a leading member axis M, normalisers,
the LoRA adapter, the action queue and seeding.

Every parameter and normaliser buffer carries the member axis and every linear layer is one
batched matmul over it, so M policies train and sample as one model (DESIGN §5). A single
`FlowPolicy` is a one-member stack: the single and the ensemble path run the same code, which is
why an ensemble member matches the same policy trained alone.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Literal, NamedTuple, get_args

import numpy as np
import torch
from torch import Tensor, nn

from policies.config import LoraSpec

Trainable = Literal["all", "lora"]
MatmulPrecision = Literal["tf32", "fp32"]


@contextmanager
def matmul_precision(precision: MatmulPrecision) -> Iterator[None]:
    """CUDA float32 matmuls inside the block in `precision`: 'tf32' on tensor cores (10-bit
    mantissa, float32 range and accumulation; what JAX does by default on GPUs) or 'fp32'
    (IEEE, torch's default). The CPU computes in fp32 either way. The setting is global to
    torch, so it is restored."""
    if precision not in get_args(MatmulPrecision):
        raise ValueError(f"precision: use 'tf32' or 'fp32', got {precision!r}")
    matmul = torch.backends.cuda.matmul
    # torch >= 2.9 has fp32_precision and refuses reads of the legacy allow_tf32 once the new
    # setting has been used; older torch has only allow_tf32.
    name, value = (
        ("fp32_precision", "tf32" if precision == "tf32" else "ieee")
        if hasattr(matmul, "fp32_precision")
        else ("allow_tf32", precision == "tf32")
    )
    before = getattr(matmul, name)
    setattr(matmul, name, value)
    try:
        yield
    finally:
        setattr(matmul, name, before)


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


MIN_STD = 1e-2
"""Floor of a fitted std. A dimension that barely varies in the demonstrations (the TCP's
orientation, say) would otherwise turn a small deviation at test time into a huge input; and a
constant one must not get std 1 either: a constant-zero action (no rotation) would then carry
the flow's O(0.1) sampling error at full scale, 0.1 rad per step."""


MAX_Z = 10.0


class Normalizer(nn.Module):
    """Per-member, per-dimension mean and std as buffers, so they travel in the state_dict."""

    def __init__(self, members: int, dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(members, dim))
        self.register_buffer("std", torch.ones(members, dim))

    @torch.no_grad()
    def fit(self, member: int, x: Tensor) -> None:
        """Fits member's statistics on x (N, dim); no std below MIN_STD."""
        self.mean[member] = x.mean(dim=0)
        self.std[member] = x.std(dim=0, unbiased=False).clamp_min(MIN_STD)

    def _view(self, stat: Tensor, x: Tensor) -> Tensor:
        return stat.reshape(stat.shape[0], *([1] * (x.dim() - 2)), stat.shape[1])

    def normalize(self, x: Tensor) -> Tensor:
        """x (M, ..., dim) -> (x - mean) / std, member by member, clipped to +-MAX_Z: far outside
        the data (an object knocked over, say) the network is meaningless anyway, and an
        unbounded input can overflow it."""
        return ((x - self._view(self.mean, x)) / self._view(self.std, x)).clamp(-MAX_Z, MAX_Z)

    def unnormalize(self, x: Tensor) -> Tensor:
        return x * self._view(self.std, x) + self._view(self.mean, x)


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
