"""Frozen configs of the policy, its training stages and the Stage-2 LoRA residual.

Validation only in `__post_init__` (never mutation); build variants with `dataclasses.replace`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import import_module
from typing import Any, Literal

MatmulPrecision = Literal["tf32", "fp32", "bf16", "auto"]
"""Precision of the velocity field's matmuls: 'fp32' (IEEE), 'tf32' (CUDA tensor cores; a CPU
computes fp32), 'bf16' (autocast to bfloat16 with float32 accumulation, on a CPU or a GPU), or
'auto': the fastest of these that the device computes natively (`policies.model.resolve`)."""

RANGE_FLOOR = {
    "m": 1e-2,
    "rad": 2e-2,
    "m/step": 1e-3,
    "rad/step": 5e-3,
    "cmd": 0.5,
    "1": 5e-2,
}
"""Smallest half-range (per physical unit) a normaliser divides by. A dimension that barely
varies in the demonstrations (the target's fixed position, the TCP's orientation when yaw is not
a condition) would otherwise turn a millimetre at test time into a huge input. Positions and
per-step displacements get their own floors because their real spreads differ a hundredfold
(table positions span decimetres, a 20 Hz step moves at most about a centimetre)."""


@dataclass(frozen=True)
class VisionSpec:
    """The camera part of a policy's observation and the CNN that encodes it.

    The observation a pixel policy takes is the low-dimensional state (`PolicyConfig.obs_dim`)
    followed by `cameras` frames of `size` x `size` RGB pixels, flattened in the order (camera,
    row, column, channel), with raw values 0..255 (what sim.evaluate hands a policy). Each frame
    goes through one small convolutional trunk shared by the cameras (policies.vision); its
    spatial-softmax keypoints of every camera, projected to `features`, join the normalised state
    as the velocity field's condition. `crop`: random crops `crop` pixels smaller in training and
    the centre crop when decoding (Diffusion Policy's augmentation); 0 turns it off.
    """

    cameras: int = 2
    size: int = 64
    channels: int = 32
    """Width of the convolutional trunk."""
    keypoints: int = 32
    """Spatial-softmax keypoints per camera (each an expected (x, y))."""
    features: int = 64
    """Width of the image features the head is conditioned on."""
    crop: int = 0

    def __post_init__(self) -> None:
        for name in ("cameras", "channels", "keypoints", "features"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")
        if not 8 <= self.size <= 256:
            raise ValueError(f"size: must be in 8..256 pixels, got {self.size}")
        if not 0 <= self.crop <= self.size // 4:
            raise ValueError(f"crop: must be in 0..size/4 = {self.size // 4}, got {self.crop}")

    @property
    def pixels(self) -> int:
        """Width of the flattened frames in the observation."""
        return self.cameras * self.size * self.size * 3


@dataclass(frozen=True)
class FourierSpec:
    """Random Fourier features of some state dims (the object's position): a locality knob for
    the MLP. The dims are mapped to unit coordinates by a fixed box (low, high), not by the
    data's own range, so one scale means one spatial frequency in every trial; the features are
    sin and cos of 2 pi u @ W, W (len(dims), features / 2) ~ N(0, scale^2) from FOURIER_SEED,
    the same for every member (Tancik et al. 2020). A larger scale lets the fit vary faster
    across conditions: it pools less of the neighbouring conditions' data."""

    dims: tuple[int, ...]
    """State columns the features read."""
    low: tuple[float, ...]
    high: tuple[float, ...]
    scale: float
    """Std of the frequencies, in cycles per unit coordinate."""
    features: int = 64
    """Width of the features appended to the condition (sin and cos: features / 2 each)."""

    def __post_init__(self) -> None:
        if not self.dims or len(self.low) != len(self.dims) or len(self.high) != len(self.dims):
            raise ValueError(f"dims/low/high: {len(self.dims)} dims need as many low and high")
        if any(h <= lo for lo, h in zip(self.low, self.high, strict=True)):
            raise ValueError(f"high: must exceed low in every dim, got {self.low} .. {self.high}")
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"scale: must be a finite number > 0, got {self.scale}")
        if self.features < 2 or self.features % 2:
            raise ValueError(f"features: must be even and >= 2, got {self.features}")


FOURIER_SEED = 20_261_221
"""The frequencies of every policy's Fourier features come from this seed alone."""


@dataclass(frozen=True)
class DiffusionSpec:
    """Diffusion Policy's denoiser (Chi et al. 2023, policies.diffusion) in place of the flow
    MLP: a conditional 1-D temporal conv U-Net over the chunk, each residual block FiLM-modulated
    by the condition and the diffusion step's embedding, trained to predict the noise (DDPM)
    and sampled by DDIM in `PolicyConfig.flow_steps` steps.

    The published sizes are down_dims (256, 512, 1024) with a 256-wide step embedding; the
    defaults here are a CPU's (`workers.spec.PolicySettings`)."""

    down_dims: tuple[int, ...] = (32, 64)
    """Channels of the U-Net's levels; the chunk is halved in time between consecutive ones."""
    kernel_size: int = 5
    """Temporal kernel of the convolutions."""
    n_groups: int = 8
    """GroupNorm groups of every convolution block."""
    train_steps: int = 100
    """Diffusion steps T of the squared-cosine DDPM schedule the network is trained on."""

    def __post_init__(self) -> None:
        if not 1 <= len(self.down_dims) <= 4:
            raise ValueError(f"down_dims: name 1 to 4 levels, got {len(self.down_dims)}")
        if any(c < self.n_groups or c % self.n_groups for c in self.down_dims):
            raise ValueError(
                f"down_dims: every level must be a multiple of n_groups = {self.n_groups}, "
                f"got {self.down_dims}"
            )
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise ValueError(f"kernel_size: must be odd and >= 1, got {self.kernel_size}")
        if self.n_groups < 1:
            raise ValueError(f"n_groups: must be >= 1, got {self.n_groups}")
        if not 2 <= self.train_steps <= 10_000:
            raise ValueError(f"train_steps: must be in 2..10000, got {self.train_steps}")

    @property
    def step_embed_dim(self) -> int:
        """Width of the diffusion step's embedding: the first level's (256 at the published
        size, as there)."""
        return self.down_dims[0]

    def check(self, cfg: PolicyConfig) -> None:
        """What the U-Net needs of the policy's shapes and decoding."""
        levels = len(self.down_dims)
        if cfg.horizon % 2 ** (levels - 1):
            raise ValueError(
                f"horizon: {levels} U-Net levels halve the chunk {levels - 1} times, so "
                f"horizon must be a multiple of {2 ** (levels - 1)}, got {cfg.horizon}"
            )
        if cfg.flow_steps > self.train_steps:
            raise ValueError(
                f"flow_steps: DDIM takes at most diffusion.train_steps = "
                f"{self.train_steps} steps, got {cfg.flow_steps}"
            )


@dataclass(frozen=True)
class ActSpec:
    """ACT's encoder-decoder transformer (Zhao et al. 2023, policies.act) in place of the flow
    MLP: the condition projected into `obs_tokens` tokens, a transformer encoder over them, and
    a decoder whose H learned queries attend to the encoder's output and regress the chunk
    directly (L1 on normalised actions). With `cvae`, a second encoder over [CLS, the
    condition, the chunk's actions] gives a style latent z of `latent_dim`, trained with
    `kl_weight` times its KL to N(0, I) and zero at inference.

    The published sizes are dim 512, 8 heads, 4 encoder and 7 decoder layers and ff 3200, with
    the CVAE on and a KL weight of 10; the defaults here are a CPU's, the CVAE off (ACT's
    ablation finds it matters for human demonstrations, not for scripted ones)."""

    dim: int = 64
    """Width of every token."""
    heads: int = 4
    """Attention heads (dim must be a multiple)."""
    encoder_layers: int = 2
    """Layers of the observation encoder (and of the CVAE's encoder)."""
    decoder_layers: int = 2
    """Layers of the chunk decoder."""
    ff: int = 256
    """Width of every layer's feed-forward block."""
    obs_tokens: int = 2
    """Tokens the condition vector is projected into."""
    cvae: bool = False
    """The CVAE's style latent (trained with its KL; zero at inference)."""
    latent_dim: int = 32
    """Width of the CVAE's latent z."""
    kl_weight: float = 10.0
    """Weight of the KL term in the loss (with cvae)."""

    def __post_init__(self) -> None:
        for name in ("dim", "heads", "encoder_layers", "decoder_layers", "ff", "obs_tokens"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")
        if self.dim % self.heads:
            raise ValueError(f"dim: must be a multiple of heads = {self.heads}, got {self.dim}")
        if self.latent_dim < 1:
            raise ValueError(f"latent_dim: must be >= 1, got {self.latent_dim}")
        if not (math.isfinite(self.kl_weight) and self.kl_weight >= 0):
            raise ValueError(f"kl_weight: must be a finite number >= 0, got {self.kl_weight}")


@dataclass(frozen=True)
class NetworkSpec:
    """A stacked network other than the flow MLP (policies.stacked.ModuleEnsemble): one
    member's torch module, named by its dotted path "package.module:Class" and imported only
    when a network is built (so this config loads no torch), and its settings `spec`, an
    instance of the class's `Spec` (a frozen dataclass; None for a class without one).

    The class carries what the stacking needs: `Spec`, its `objective` (how it trains and
    decodes: policies.flow_matching.FlowMatching, policies.diffusion.DDPM,
    policies.act.ChunkRegression) and `__init__(cfg, spec)`. A spec with a `check(cfg)` method
    is checked against the policy's config."""

    module: str
    spec: Any = None

    def __post_init__(self) -> None:
        path, _, name = self.module.partition(":")
        if not (path and name.isidentifier() and all(p.isidentifier() for p in path.split("."))):
            raise ValueError(f"module: name it as 'package.module:Class', got {self.module!r}")

    def resolve(self) -> type:
        """The module class (importing its module)."""
        path, _, name = self.module.partition(":")
        return getattr(import_module(path), name)


@dataclass(frozen=True)
class PolicyConfig:
    """Shapes, normalisation and decoding of one flow-matching action-chunk policy (every
    ensemble member shares them).

    Chunk vocabulary (Diffusion Policy's To/Ta/T, with To = 1):

        step:     t    t+1  ...  t+n_action_steps-1  ...  t+horizon-1
        obs:      o_t                                      (To = 1: the current observation)
        chunk:    a_t  a_t+1 ... a_t+Ta-1            ...  a_t+H-1   (T = H = horizon predicted)
        executed: |---- Ta = n_action_steps -----|              (then a new chunk is predicted)

    Normalisation: every observation and action dimension is scaled min-max to [-1, 1] over the
    member's training data (Diffusion Policy's low-dimensional recipe), dividing by no less than
    RANGE_FLOOR of its unit. `held_actions` are dimensions that carry no signal for the task
    (rotation deltas when the object's yaw is not a condition): they are neither learned nor
    sampled, and the policy always outputs their training mean.
    """

    obs_dim: int
    """D: width of the low-dimensional observation (the state; frames come after it, `vision`)."""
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
    noise_scale: float = 0.0
    """Std of the initial noise a chunk is decoded from (0: the flow's deterministic path from
    the mean, the default because it is measured best, bench/README.md; 1: the training
    distribution)."""
    obs_units: tuple[str, ...] = ()
    """Unit of every observation dimension (keys of RANGE_FLOOR); () treats all as '1'."""
    action_units: tuple[str, ...] = ()
    """Unit of every action dimension; () treats all as '1'."""
    held_actions: tuple[int, ...] = ()
    """Action dimensions that are not learned: always their training mean."""
    vision: VisionSpec | None = None
    """Cameras in the observation and their encoder; None: a state policy."""
    fourier: FourierSpec | None = None
    """Random Fourier features appended to the condition; None: none."""
    network: NetworkSpec | None = None
    """Another torch module in place of the flow MLP (hidden, depth and time_dim then unused):
    Diffusion Policy's U-Net (flow_steps then counts DDIM steps), ACT's transformer or any
    other (policies.kinds names each kind's); None: the flow MLP."""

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
        if not self.noise_scale >= 0:
            raise ValueError(f"noise_scale: must be >= 0, got {self.noise_scale}")
        for name, dim in (("obs_units", self.obs_dim), ("action_units", self.action_dim)):
            units = getattr(self, name)
            if units and len(units) != dim:
                raise ValueError(f"{name}: {len(units)} units for {dim} dimensions")
            unknown = sorted(set(units) - set(RANGE_FLOOR))
            if unknown:
                raise ValueError(f"{name}: unknown units {unknown}; use {sorted(RANGE_FLOOR)}")
        if any(not 0 <= i < self.action_dim for i in self.held_actions):
            raise ValueError(f"held_actions: indices must be in 0..{self.action_dim - 1}")
        if len(set(self.held_actions)) == self.action_dim:
            raise ValueError("held_actions: at least one action dimension must be learned")
        if self.fourier and any(not 0 <= i < self.obs_dim for i in self.fourier.dims):
            raise ValueError(f"fourier.dims: indices must be in 0..{self.obs_dim - 1}")
        check = getattr(self.network and self.network.spec, "check", None)
        if check is not None:
            check(self)

    @property
    def input_dim(self) -> int:
        """Width of the observation the policy takes: the state, then the frames if any."""
        return self.obs_dim + (self.vision.pixels if self.vision else 0)

    @property
    def cond_dim(self) -> int:
        """Width of what the velocity field is conditioned on besides the flow time: the
        normalised state, then the image features if any."""
        extra = (self.vision.features if self.vision else 0) + (
            self.fourier.features if self.fourier else 0
        )
        return self.obs_dim + extra

    @property
    def layer_names(self) -> tuple[str, ...]:
        """Names of the velocity field's linear layers, input to output (LoRA targets)."""
        return ("in", *(f"hidden{i}" for i in range(self.depth - 1)), "out")

    def floors(self, which: str) -> tuple[float, ...]:
        """Per-dimension half-range floors of 'obs' or 'action', from the units."""
        dim, units = (
            (self.obs_dim, self.obs_units)
            if which == "obs"
            else (self.action_dim, self.action_units)
        )
        return tuple(RANGE_FLOOR[u] for u in units or ("1",) * dim)


@dataclass(frozen=True)
class TrainConfig:
    """One training stage: AdamW on the flow-matching loss, linear warm-up then a cosine to
    `final_lr_fraction` of the peak, and an exponential moving average of the weights that
    becomes the trained policy."""

    steps: int = 4000
    """Optimizer steps (0 returns the initial model). `steps_for_epochs` sizes it by the data."""
    lr: float = 1e-3
    """Peak learning rate."""
    warmup_steps: int = 100
    """Linear warm-up steps."""
    batch_size: int = 256
    """Windows per member per step."""
    final_lr_fraction: float = 0.0
    """The cosine decays to this fraction of the peak learning rate at the last step."""
    weight_decay: float = 1e-4
    """Decoupled (AdamW) weight decay per unit learning rate."""
    ema_decay: float = 0.999
    """Largest decay of the weights' moving average (0: the last weights are the policy). The
    decay warms up as min(ema_decay, (1 + step) / (10 + step)), so early weights fade fast."""

    def __post_init__(self) -> None:
        if self.steps < 0:
            raise ValueError(f"steps: must be >= 0, got {self.steps}")
        if self.lr <= 0:
            raise ValueError(f"lr: must be > 0, got {self.lr}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size: must be >= 1, got {self.batch_size}")
        if not 0 <= self.final_lr_fraction <= 1:
            raise ValueError(f"final_lr_fraction: must be in [0, 1], got {self.final_lr_fraction}")
        if self.weight_decay < 0:
            raise ValueError(f"weight_decay: must be >= 0, got {self.weight_decay}")
        if not 0 <= self.ema_decay < 1:
            raise ValueError(f"ema_decay: must be in [0, 1), got {self.ema_decay}")
        if not 0 <= self.warmup_steps <= self.steps:
            raise ValueError(
                f"warmup_steps: must be in 0..steps = {self.steps}, got {self.warmup_steps}"
            )


def steps_for_epochs(epochs: float, windows: int, batch_size: int, min_steps: int) -> int:
    """Optimizer steps that show every window `epochs` times on average, and at least
    `min_steps` (a tiny dataset still needs enough steps for the schedule to mean anything)."""
    if epochs < 0 or windows < 1 or batch_size < 1 or min_steps < 0:
        raise ValueError(
            f"epochs/windows/batch_size/min_steps: got {epochs}, {windows}, {batch_size}, "
            f"{min_steps}; need epochs >= 0, windows >= 1, batch_size >= 1, min_steps >= 0"
        )
    return max(min_steps, math.ceil(epochs * windows / batch_size))


STAGE1 = TrainConfig()
"""Default Stage-1 run (anchor demonstrations, from scratch); the worker sizes `steps` by epochs."""
STAGE2 = TrainConfig(steps=1000, lr=5e-4, warmup_steps=0)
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
