"""The settings groups of a trial spec (workers.spec.TrialSpec): training, decoding, LoRA,
evaluation, difficulty, the pretrained base, observation, policy and surrogate, each a frozen
pydantic model whose fields carry their bounds and descriptions, and the bounds they share.

Names are checked against their registries when a spec is validated (never a copy made at
import), so a record registered by an extension is accepted like a built-in one. Torch-free.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Annotated, Any, Literal, get_type_hints

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    create_model,
    field_validator,
    model_validator,
)

from core.methods import METHODS
from policies.config import (
    STAGE1,
    STAGE2,
    ActSpec,
    DiffusionSpec,
    LoraSpec,
    MatmulPrecision,
    PolicyConfig,
)
from policies.kinds import POLICY_KINDS, policy_kind
from sim.difficulty import MAX_CALIBRATION_YAW, Difficulty
from sim.tasks import TASKS
from workers.observation_modes import OBSERVATION_MODES, ObservationMode, observation_mode

MAX_N = 100_000
"""The largest count of demonstrations (N, its split, K, k, pretrain.demos): far past any real
collection, and small enough that every count derived from it is an exact float and an array
that fits in memory (a 32-digit N would pass as a Python int and overflow inside a trial)."""
MAX_STEPS = 10_000_000
"""The most optimizer steps of a training stage, its warm-up or its floor."""
MAX_EPOCHS = 100_000
"""The longest training stage in epochs: epochs times windows over the batch is a step count."""
MAX_EPISODES = 100_000
"""The most evaluation episodes per region (the GPU default is 200)."""
MAX_SEED = 2**32 - 1
"""The largest seed: every library seed (numpy, torch, MuJoCo's) takes an unsigned 32-bit one."""
MIN_LR, MAX_LR = 1e-7, 1.0
"""A learning rate's range: below 1e-7 even MAX_STEPS steps move no weight, and above 1 AdamW
diverges at once."""
MIN_RADIUS = 1e-4
"""The tightest tolerance (m) an episode or a demonstration is scored at: a tenth of a
millimetre, well above the simulator's contact resolution (a subnormal one scores nothing)."""
MIN_BANDWIDTH, MAX_BANDWIDTH = 1e-3, 100.0
"""A positive knn bandwidth's range, in unit condition coordinates: below it the kernel's
exp(-d^2 / 2b^2) underflows for every demonstration but the nearest (use 0), above it the
kernel is flat over the unit box (use inf)."""


def _record_name(registry: Mapping[str, Any], what: str) -> Any:
    """A text field that must name a record of `registry`, looked up when a spec is validated,
    so that a record added after import (an extension's) is accepted like the built-in ones."""

    def known(name: str) -> str:
        if name not in registry:
            raise ValueError(f"unknown {what} {name!r}; use one of {', '.join(registry)}")
        return name

    return Annotated[str, AfterValidator(known)]


def task_names(kind: str) -> tuple[str, ...]:
    """The tasks a trial of `kind` may run, read from sim.tasks.TASKS at each call so that a task
    registered after import (an extension's) is accepted like the built-in ones."""
    return ("surrogate",) if kind == "surrogate" else tuple(TASKS)


def mode_names(test: Callable[[ObservationMode], bool]) -> str:
    """The observation modes whose record passes `test`, as a hint lists them."""
    return ", ".join(m.name for m in OBSERVATION_MODES.values() if test(m))


MethodField = _record_name(METHODS, "method")
ModeField = _record_name(OBSERVATION_MODES, "mode")
PolicyKindField = _record_name(POLICY_KINDS, "policy kind")


class Frozen(BaseModel):
    # Finite floats only: NaN and inf pass every bound check (inf >= 0) and a trial would run and
    # record NaN errors; pydantic refuses them in one message before any bound is looked at.
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    @field_validator("*", mode="after")
    @classmethod
    def _no_negative_zero(cls, v: Any) -> Any:
        # -0.0 == 0.0 is the same setting, but it dumps as '-0.0' and would hash to another
        # trial id; a value that is not -0.0 is returned as it is, so no id changes.
        return 0.0 if isinstance(v, float) and v == 0 and math.copysign(1, v) < 0 else v


class TrainSettings(Frozen):
    """Flow-matching policy and its two training stages. Every default but the stage lengths is
    the policies package's own (policies.config: PolicyConfig, STAGE1, STAGE2), read from there.

    Stage lengths are in epochs of the stage's own data (windows seen per window, on average),
    so a larger budget trains as long per demonstration as a small one; `min_steps` keeps a
    tiny dataset's run long enough for its schedule.
    """

    horizon: int = Field(
        PolicyConfig.horizon, ge=1, le=256, description="H: actions per predicted chunk"
    )
    hidden: int = Field(
        PolicyConfig.hidden, ge=8, le=8192, description="width of the MLP velocity field"
    )
    depth: int = Field(
        PolicyConfig.depth, ge=1, le=64, description="hidden layers of the velocity field"
    )
    stage1_epochs: float = Field(
        200, gt=0, le=MAX_EPOCHS, description="Stage-1 length, in epochs of its data"
    )
    stage1_lr: float = Field(
        STAGE1.lr, ge=MIN_LR, le=MAX_LR, description="Stage-1 peak learning rate"
    )
    warmup_steps: int = Field(
        STAGE1.warmup_steps,
        ge=0,
        le=MAX_STEPS,
        description="Stage-1 linear warm-up steps (Stage 2 has none)",
    )
    stage1_steps: int | None = Field(
        None,
        ge=1,
        le=MAX_STEPS,
        description="Stage-1 length in optimizer steps, whatever N (None: epochs)",
    )
    stage2_epochs: float = Field(
        100, gt=0, le=MAX_EPOCHS, description="Stage-2 length, in epochs of its data"
    )
    stage2_steps: int | None = Field(
        None,
        ge=1,
        le=MAX_STEPS,
        description="Stage-2 length in optimizer steps, whatever N (None: epochs)",
    )
    stage2_lr: float = Field(
        STAGE2.lr, ge=MIN_LR, le=MAX_LR, description="Stage-2 peak learning rate"
    )
    stage2_replay: bool = Field(
        True,
        description="Stage 2 also trains on the anchor demonstrations (else on the boundary's alone)",
    )
    min_steps: int = Field(500, ge=1, le=MAX_STEPS, description="fewest optimizer steps of a stage")
    batch_size: int = Field(STAGE1.batch_size, ge=1, le=65_536)
    weight_decay: float = Field(
        STAGE1.weight_decay, ge=0, le=1, description="AdamW decoupled weight decay"
    )
    ema_decay: float = Field(
        STAGE1.ema_decay,
        ge=0,
        le=0.9999,  # closer to 1, the average never leaves its initial weights
        description="largest decay of the weights' moving average (0: none)",
    )
    matmul: MatmulPrecision = Field(
        "fp32",
        description="precision of the policy's matmuls: fp32, tf32 (CUDA), bf16 (training "
        "steps; decoding stays fp32), or auto (tf32 on CUDA, bf16 on a CPU with native bf16, "
        "else fp32)",
    )


class DecodeSettings(Frozen):
    """How an action chunk is sampled, alike in evaluation and in teacher-forced scoring."""

    noise_scale: float = Field(
        PolicyConfig.noise_scale,
        ge=0,
        le=10,
        description="std of the initial noise (0: deterministic; 1: as trained)",
    )
    flow_steps: int = Field(
        PolicyConfig.flow_steps,
        ge=1,
        le=1000,
        description="Euler steps from noise to a chunk (policy kind diffusion: DDIM steps)",
    )


class LoraSettings(Frozen):
    rank: int = Field(LoraSpec.rank, ge=1, le=1024)
    alpha: float = Field(LoraSpec.alpha, ge=1e-3, le=1e4, description="LoRA scale alpha / rank")


class EvalSettings(Frozen):
    episodes_per_region: int | None = Field(
        None,
        ge=1,
        le=MAX_EPISODES,
        description="None: 200 on a GPU, 16 on a CPU (stated in the result)",
    )
    actions_per_chunk: int = Field(
        PolicyConfig.n_action_steps,
        ge=1,
        le=256,
        description="actions executed per predicted chunk",
    )
    temporal_ensemble: float | None = Field(
        None,
        ge=0,
        le=10,
        description="ACT's temporal ensembling with this coefficient k (ACT: 0.01): a chunk is "
        "decoded every control step and the action run is the average of every chunk's "
        "prediction for it, weighted exp(-k i) from the oldest; None: chunks run open loop, "
        "actions_per_chunk at a time",
    )
    gate_tolerance: float = Field(
        0.1,
        ge=0,
        le=1,
        description="credibility gate: training-condition success may trail the expert's by this",
    )
    success_radius: float | None = Field(
        None,
        ge=MIN_RADIUS,
        le=0.2,
        description="xy tolerance (m) an episode is scored at (None: the task's own)",
    )
    heldout_demos: int = Field(
        0,
        ge=0,
        le=256,
        description="demonstrations at new conditions the memorisation index is scored on (0: none)",
    )
    accept_radius: float | None = Field(
        None,
        ge=MIN_RADIUS,
        le=0.2,
        description="xy tolerance (m) a demonstration is accepted at (None: the task's own)",
    )


_ENV_KNOBS = {
    "obs_noise": (float, Field(
        0.0, ge=0, le=0.05,
        description="std (m) of the perceived object position's per-episode offset",
    )),
    "obs_jitter": (float, Field(
        0.0, ge=0, le=0.05,
        description="std (m) of the perceived object position's per-step jitter",
    )),
    "calibration_yaw": (float, Field(
        0.0, ge=-MAX_CALIBRATION_YAW, le=MAX_CALIBRATION_YAW,
        description="yaw (rad) of the arm's position frame against the world: the expert "
        "corrects it by sight, a learner must learn it where the object is (sim.env)",
    )),
}  # fmt: skip
"""The perception and arm knobs, which are no part of a demonstration's record
(workers.recipe.ENV_DIFFICULTY): declared here, once."""

DifficultySettings = create_model(
    "DifficultySettings",
    __base__=Frozen,
    __doc__="""Sources of difficulty beyond the expert's sigma (docs/regimes.md), each off by
    default: the demonstrations' knobs (sim.difficulty.Difficulty's fields, declared there once
    with their bounds and descriptions) and the perception and arm ones (_ENV_KNOBS).

    Every draw is per demonstration or per episode, from that episode's own seed, and never
    depends on its condition: a strategy or an operator is not a function of where the object is.
    """,
    **{
        f.name: (get_type_hints(Difficulty)[f.name], Field(f.default, **f.metadata))
        for f in dataclasses.fields(Difficulty)
    },
    **_ENV_KNOBS,
)


class PretrainSettings(Frozen):
    """A base policy pretrained on a source embodiment (docs/regimes.md): demos 0 trains every
    Stage 1 from scratch. The base is content-hashed, trained once and shared by every trial
    whose task, condition dimension, network, noise, difficulty and these settings match."""

    demos: int = Field(0, ge=0, le=MAX_N, description="diverse source demonstrations (0: no base)")
    epochs: float = Field(
        100, gt=0, le=MAX_EPOCHS, description="pretraining length, in epochs of its data"
    )
    tcp_offset: float = Field(
        0.02, ge=-0.05, le=0.05, description="source TCP calibration offset along x (m)"
    )
    action_gain: float = Field(
        1.0, gt=0.2, le=5, description="source position-action gain (target: 1)"
    )


CAMERAS = ("front", "wrist")
"""The cameras of the Panda scene (sim.model): a fixed view of the table, one on the hand."""


class ObservationSettings(Frozen):
    """What the policy sees (docs/pixels.md): `mode` names a record of
    workers.observation_modes.OBSERVATION_MODES, which fields of the state it keeps and whether
    it renders camera frames; the other settings shape the frames and their encoder."""

    mode: ModeField = "state"
    cameras: tuple[Literal[CAMERAS], ...] = Field(CAMERAS, min_length=1)
    image_size: int = Field(64, ge=8, le=256, description="frame side, pixels")
    crop: int = Field(
        0, ge=0, le=64, description="random crops this many pixels smaller in training (0: none)"
    )
    stage2_encoder: Literal["frozen", "adapted"] = Field(
        "frozen", description="Stage 2 of a pixel policy: the image encoder frozen, or adapted"
    )

    @model_validator(mode="after")
    def _check(self) -> ObservationSettings:
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"cameras: {list(self.cameras)} names a camera twice")
        if self.crop > self.image_size // 4:
            raise ValueError(
                f"crop: {self.crop} exceeds image_size/4 = {self.image_size // 4}; crop less"
            )
        return self

    @property
    def mode_record(self) -> ObservationMode:
        """The record of `mode`: what of the state it keeps, whether it renders."""
        return observation_mode(self.mode)

    @property
    def pixels(self) -> bool:
        return self.mode_record.renders


class PolicySettings(Frozen):
    """The learner that turns a trial's demonstrations into its policy (policies.kinds): the
    flow-matching MLP, Diffusion Policy's U-Net, ACT's transformer, or condition-local
    retrieval (docs/mechanisms.md). A kind's own settings (its record's `settings`) are refused
    for another kind unless left at their defaults."""

    kind: PolicyKindField = "flow"
    bandwidth: float | Literal["auto", "inf"] = Field(
        "auto",
        description="knn: kernel width in unit condition coordinates (0: the nearest demo; "
        "inf: every demo; auto: leave-one-out on the trial's own demos)",
    )

    fourier_scale: float = Field(
        0.0,
        ge=0,
        le=64,
        description="flow: std (cycles per unit coordinate) of random Fourier features of the "
        "object's position (0: none)",
    )
    down_dims: tuple[Annotated[int, Field(ge=DiffusionSpec.n_groups, le=4096)], ...] = Field(
        DiffusionSpec.down_dims,
        min_length=1,
        max_length=4,
        description="diffusion: channels of the U-Net's levels, each a multiple of 8 (a CPU's "
        "(32, 64) by default; the published size is (256, 512, 1024))",
    )
    kernel_size: int = Field(
        DiffusionSpec.kernel_size, ge=1, le=15, description="diffusion: temporal kernel (odd)"
    )
    diffusion_steps: int = Field(
        DiffusionSpec.train_steps,
        ge=2,
        le=10_000,
        description="diffusion: steps T of the DDPM schedule it trains on (decode.flow_steps "
        "counts the DDIM steps it samples in)",
    )
    act_dim: int = Field(
        ActSpec.dim,
        ge=8,
        le=4096,
        description="act: width of the transformer's tokens, a multiple of act_heads (a CPU's "
        "64 by default; the published size is 512)",
    )
    act_heads: int = Field(
        ActSpec.heads, ge=1, le=64, description="act: attention heads (published: 8)"
    )
    act_encoder_layers: int = Field(
        ActSpec.encoder_layers,
        ge=1,
        le=32,
        description="act: layers of the observation encoder and of the CVAE's (published: 4)",
    )
    act_decoder_layers: int = Field(
        ActSpec.decoder_layers, ge=1, le=32, description="act: layers of the chunk decoder "
        "(published: 7)",
    )  # fmt: skip
    act_ff: int = Field(
        ActSpec.ff,
        ge=8,
        le=16_384,
        description="act: width of the feed-forward blocks (published: 3200)",
    )
    act_cvae: bool = Field(
        ActSpec.cvae,
        description="act: the CVAE's style latent, trained with its KL and zero at inference "
        "(ACT's; off by default: it matters for human demonstrations, not scripted ones)",
    )
    act_kl_weight: float = Field(
        ActSpec.kl_weight,
        ge=0,
        le=1000,
        description="act: weight of the CVAE's KL term (ACT's 10; needs act_cvae)",
    )

    @field_validator("bandwidth", mode="before")
    @classmethod
    def _infinite(cls, v: Any) -> Any:
        # YAML's .inf arrives as a float; it means the same as "inf" (pool every demo).
        return "inf" if isinstance(v, float) and v == float("inf") else v

    @model_validator(mode="after")
    def _check(self) -> PolicySettings:
        b = self.bandwidth
        if isinstance(b, float) and not (b == 0 or MIN_BANDWIDTH <= b <= MAX_BANDWIDTH):
            raise ValueError(
                f"bandwidth: {b} is neither 0 nor in {MIN_BANDWIDTH}..{MAX_BANDWIDTH}; use 0 "
                "(the nearest demo), a width in that range, 'inf' or 'auto'"
            )
        if b != "auto" and not policy_kind(self.kind).bandwidth:
            raise ValueError(
                f"bandwidth: policy kind {self.kind!r} has no bandwidth; drop it or use kind knn"
            )
        if self.fourier_scale and not policy_kind(self.kind).trains:
            raise ValueError(
                f"fourier_scale: policy kind {self.kind!r} has no network to feed; set it to 0"
            )
        self._check_kind_settings()
        g = DiffusionSpec.n_groups
        if any(c % g for c in self.down_dims):
            raise ValueError(
                f"down_dims: each level must be a multiple of {g} (the GroupNorm groups), got "
                f"{list(self.down_dims)}"
            )
        if self.kernel_size % 2 == 0:
            raise ValueError(f"kernel_size: must be odd (a centred kernel), got {self.kernel_size}")
        if self.act_dim % self.act_heads:
            raise ValueError(
                f"act_dim: must be a multiple of act_heads = {self.act_heads}, got {self.act_dim}"
            )
        if self.act_kl_weight != ActSpec.kl_weight and not self.act_cvae:
            raise ValueError(
                "act_kl_weight: weighs the CVAE's KL term, which is off; set act_cvae true or "
                "drop it"
            )
        return self

    def _check_kind_settings(self) -> None:
        """Refuses a kind's own setting (policies.kinds: settings) set for another kind."""
        owners: dict[str, list[str]] = {}
        for record in POLICY_KINDS.values():
            for setting, _ in record.settings:
                owners.setdefault(setting, []).append(record.name)
        defaults = type(self).model_fields
        for name in sorted(owners):
            if self.kind not in owners[name] and getattr(self, name) != defaults[name].default:
                raise ValueError(
                    f"{name}: policy kind {self.kind!r} has no such setting; drop it or use "
                    f"kind {' or '.join(owners[name])}"
                )


class SurrogateSettings(Frozen):
    """The analytic surrogate trial (the theory check of docs/architecture.md)."""

    L: float = Field(1.0, ge=1e-3, le=1e3, description="Lipschitz constant of the target f*")
    estimator: Literal["nearest", "kernel"] = "nearest"
    threshold: float = Field(
        0.25, ge=1e-6, le=1e3, description="error below which a point counts as a success"
    )
    n_eval: int = Field(2048, ge=16, le=1_000_000, description="dense evaluation points")
