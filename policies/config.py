"""Frozen configs of the policy, its training stages and the Stage-2 LoRA residual.

Validation only in `__post_init__` (never mutation); build variants with `dataclasses.replace`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Schedule = Literal["stage1", "stage2"]


@dataclass(frozen=True)
class PolicyConfig:
    """Shapes of one flow-matching action-chunk policy (every ensemble member shares them).

    Chunk vocabulary (Diffusion Policy's To/Ta/T, with To = 1):

        step:     t    t+1  ...  t+n_action_steps-1  ...  t+horizon-1
        obs:      o_t                                      (To = 1: the current observation)
        chunk:    a_t  a_t+1 ... a_t+Ta-1            ...  a_t+H-1   (T = H = horizon predicted)
        executed: |---- Ta = n_action_steps -----|              (then a new chunk is predicted)
    """

    obs_dim: int
    """D: width of the low-dimensional observation."""
    action_dim: int = 7
    """A: width of one action (Panda: 6-D end-effector delta + gripper)."""
    horizon: int = 16
    """H: actions per predicted chunk."""
    n_action_steps: int = 8
    """Ta: actions executed from each chunk by `select_action` before it predicts the next."""
    hidden: int = 256
    """Width of the MLP velocity field."""
    depth: int = 3
    """Hidden layers of the velocity field (one input layer plus depth - 1 hidden-to-hidden)."""
    time_dim: int = 32
    """Width of the sinusoidal flow-time embedding."""
    flow_steps: int = 10
    """Euler steps when sampling a chunk."""

    def __post_init__(self) -> None:
        for name in ("obs_dim", "action_dim", "horizon", "hidden", "depth", "flow_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")
        if not 1 <= self.n_action_steps <= self.horizon:
            raise ValueError(
                f"n_action_steps: must be in 1..horizon = {self.horizon}, got {self.n_action_steps}"
            )
        if self.time_dim < 2 or self.time_dim % 2:
            raise ValueError(f"time_dim: must be even and >= 2, got {self.time_dim}")

    @property
    def layer_names(self) -> tuple[str, ...]:
        """Names of the velocity field's linear layers, input to output (LoRA targets)."""
        return ("in", *(f"hidden{i}" for i in range(self.depth - 1)), "out")


@dataclass(frozen=True)
class TrainConfig:
    """One training stage: Adam on the flow-matching loss with the study's schedule shape."""

    steps: int = 4000
    """Optimizer steps (0 returns the initial model)."""
    lr: float = 3e-3
    """Peak learning rate."""
    warmup_steps: int = 100
    """Linear warm-up steps (stage1 only; stage2 has none)."""
    batch_size: int = 64
    """Windows per member per step."""
    schedule: Schedule = "stage1"
    """stage1: linear warm-up then cosine to `final_lr_fraction` of the peak; stage2: cosine only."""
    final_lr_fraction: float = 0.5
    """The cosine decays to this fraction of the peak learning rate at the last step."""

    def __post_init__(self) -> None:
        if self.steps < 0:
            raise ValueError(f"steps: must be >= 0, got {self.steps}")
        if self.lr <= 0:
            raise ValueError(f"lr: must be > 0, got {self.lr}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size: must be >= 1, got {self.batch_size}")
        if not 0 <= self.final_lr_fraction <= 1:
            raise ValueError(f"final_lr_fraction: must be in [0, 1], got {self.final_lr_fraction}")
        if self.schedule not in ("stage1", "stage2"):
            raise ValueError(f"schedule: use 'stage1' or 'stage2', got {self.schedule!r}")
        if not 0 <= self.warmup_steps <= self.steps:
            raise ValueError(
                f"warmup_steps: must be in 0..steps = {self.steps}, got {self.warmup_steps}"
            )
        if self.schedule == "stage2" and self.warmup_steps:
            raise ValueError(
                "warmup_steps: the stage2 schedule has no warm-up; pass warmup_steps=0"
            )


# The study trained a large model 20k + 10k steps at peaks 5e-5 and 2.5e-5. This ~0.3 M-parameter
# model trains from scratch, so it takes a larger peak; Stage 2 keeps the study's ratios (half the
# steps, half the peak). Evidence on a synthetic field shaped like a trial (condition p in [-1, 1]^2,
# 50 demos x 100 steps, noise 0.05): held-out chunk error 0.12 / 0.083 / 0.061 after 2k / 4k / 8k
# steps at lr 1e-3 and 0.087 / 0.073 / 0.061 at 3e-3; at noise 0.2 it sits at the noise floor by 4k.
# 4k steps take about 20-30 s on one shared CPU core.
STAGE1 = TrainConfig()
"""Default Stage-1 run (anchor demonstrations, from scratch)."""
STAGE2 = TrainConfig(steps=2000, lr=1.5e-3, warmup_steps=0, schedule="stage2")
"""Default Stage-2 run (boundary demonstrations, LoRA residual or full fine-tune)."""


@dataclass(frozen=True)
class LoraSpec:
    """Low-rank residual W + scaling * B diag(g(t)) A on the targeted linear layers.

    A layer is targeted when its name (see `PolicyConfig.layer_names`) starts with any entry of
    `targets`; the default adapts every layer of the velocity field (the action head).
    """

    rank: int = 32
    alpha: float = 32.0
    targets: tuple[str, ...] = ("in", "hidden", "out")

    def __post_init__(self) -> None:
        if self.rank < 1:
            raise ValueError(f"rank: must be >= 1, got {self.rank}")
        if self.alpha <= 0:
            raise ValueError(f"alpha: must be > 0, got {self.alpha}")
        if not self.targets:
            raise ValueError("targets: name at least one layer")

    @property
    def scaling(self) -> float:
        return self.alpha / self.rank

    def targeted(self, layer_names: tuple[str, ...]) -> tuple[str, ...]:
        """The layers this spec adapts; raises when it adapts none."""
        chosen = tuple(n for n in layer_names if n.startswith(self.targets))
        if not chosen:
            raise ValueError(f"targets: {self.targets} match no layer of {layer_names}")
        return chosen
