"""TrialSpec and TrialResult: the frozen, validated record of one trial's inputs and outputs.

Names follow docs/architecture.md's terms: N, K, N_A, N_probe, N_bd, k. MLflow forbids '@' in
names, so the success rates S@1, S@2, S@3 are spelled S_1, S_2, S_3 in every machine-readable key.
The module imports policies.config, which loads no torch, so the driver stays torch-free.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

from core.layouts import LAYOUTS
from core.methods import METHODS, Method, method
from policies.config import STAGE1, STAGE2, LoraSpec, MatmulPrecision, PolicyConfig
from policies.kinds import POLICY_KINDS, policy_kind
from sim.difficulty import MAX_CALIBRATION_YAW, PLAIN
from sim.tasks import TASKS
from workers.observation_modes import OBSERVATION_MODES, ObservationMode, observation_mode

LATER_FIELDS = (
    ("train", "matmul"), ("train", "stage1_steps"), ("train", "stage2_steps"),
    ("eval", "success_radius"), ("eval", "accept_radius"), ("eval", "heldout_demos"),
    ("difficulty", "grasp_offset"), ("difficulty", "place_offset"),
    ("difficulty", "reset_jitter"), ("difficulty", "practice"), ("difficulty", "wrap_yaw"),
    ("policy", "fourier_scale"), ("difficulty", "calibration_yaw"),
    ("difficulty", None), ("pretrain", None), ("observation", None), ("policy", None),
)  # fmt: skip
"""(settings group, field) of the fields added after trial ids were first issued; field None:
the whole group. Single fields are dropped first, so a group that was set before one of its
fields was added keeps its id."""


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


def _modes(test: Callable[[ObservationMode], bool]) -> str:
    """The observation modes whose record passes `test`, as a hint lists them."""
    return ", ".join(m.name for m in OBSERVATION_MODES.values() if test(m))


MethodField = _record_name(METHODS, "method")
ModeField = _record_name(OBSERVATION_MODES, "mode")
PolicyKindField = _record_name(POLICY_KINDS, "policy kind")


class _Frozen(BaseModel):
    # Finite floats only: NaN and inf pass every bound check (inf >= 0) and a trial would run and
    # record NaN errors; pydantic refuses them in one message before any bound is looked at.
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    @field_validator("*", mode="after")
    @classmethod
    def _no_negative_zero(cls, v: Any) -> Any:
        # -0.0 == 0.0 is the same setting, but it dumps as '-0.0' and would hash to another
        # trial id; a value that is not -0.0 is returned as it is, so no id changes.
        return 0.0 if isinstance(v, float) and v == 0 and math.copysign(1, v) < 0 else v


class TrainSettings(_Frozen):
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


class DecodeSettings(_Frozen):
    """How an action chunk is sampled, alike in evaluation and in teacher-forced scoring."""

    noise_scale: float = Field(
        PolicyConfig.noise_scale,
        ge=0,
        le=10,
        description="std of the initial noise (0: deterministic; 1: as trained)",
    )
    flow_steps: int = Field(
        PolicyConfig.flow_steps, ge=1, le=1000, description="Euler steps from noise to a chunk"
    )


class LoraSettings(_Frozen):
    rank: int = Field(LoraSpec.rank, ge=1, le=1024)
    alpha: float = Field(LoraSpec.alpha, ge=1e-3, le=1e4, description="LoRA scale alpha / rank")


class EvalSettings(_Frozen):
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


class DifficultySettings(_Frozen):
    """Sources of difficulty beyond the expert's sigma (docs/regimes.md), each off by default.

    Every draw is per demonstration or per episode, from that episode's own seed, and never
    depends on its condition: a strategy or an operator is not a function of where the object is.
    """

    modes: int = Field(
        PLAIN.modes,
        ge=1,
        le=4,
        description="strategies the expert picks among, once per demonstration",
    )
    mode_prob: float = Field(
        PLAIN.mode_prob, ge=0, le=1, description="probability of a strategy other than the first"
    )
    mode_separation: float = Field(
        PLAIN.mode_separation,
        ge=0,
        le=0.15,
        description="lateral spread (m) of the strategies' transport routes",
    )
    operator_noise: float = Field(
        PLAIN.operator_noise,
        ge=0,
        le=0.05,
        description="scale (m) of heavy-tailed per-demo free-space offsets",
    )
    operators: int = Field(
        PLAIN.operators,
        ge=1,
        le=16,
        description="operators, each with a style, one drawn per demonstration",
    )
    pause_prob: float = Field(
        PLAIN.pause_prob,
        ge=0,
        le=1,
        description="probability that a demonstration holds still mid-transport",
    )
    grasp_offset: float = Field(
        PLAIN.grasp_offset,
        ge=0,
        le=0.03,
        description="std (m per axis) of the per-demo grasp point offset, never corrected",
    )
    place_offset: float = Field(
        PLAIN.place_offset,
        ge=0,
        le=0.03,
        description="std (m per axis) of the per-demo place point offset, never corrected",
    )
    reset_jitter: float | None = Field(
        PLAIN.reset_jitter,
        ge=0,
        le=0.03,
        description="std (m) of a repeated condition's re-placement (None: 5 mm times sigma)",
    )
    practice: float = Field(
        PLAIN.practice,
        ge=0,
        le=4,
        description="alpha: a demo's noise times (1 + earlier demos at its condition)^-alpha",
    )
    wrap_yaw: float | None = Field(
        PLAIN.wrap_yaw,
        ge=-math.pi / 4,
        le=math.pi / 4,
        description="object yaw (rad) where the grasp turns a quarter (None: the range's edges)",
    )
    obs_noise: float = Field(
        0.0,
        ge=0,
        le=0.05,
        description="std (m) of the perceived object position's per-episode offset",
    )
    obs_jitter: float = Field(
        0.0, ge=0, le=0.05, description="std (m) of the perceived object position's per-step jitter"
    )
    calibration_yaw: float = Field(
        0.0,
        ge=-MAX_CALIBRATION_YAW,
        le=MAX_CALIBRATION_YAW,
        description="yaw (rad) of the arm's position frame against the world: the expert "
        "corrects it by sight, a learner must learn it where the object is (sim.env)",
    )


class PretrainSettings(_Frozen):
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


class ObservationSettings(_Frozen):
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


class PolicySettings(_Frozen):
    """The learner that turns a trial's demonstrations into its policy (policies.kinds): the
    flow-matching MLP, or condition-local retrieval (docs/mechanisms.md)."""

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
        return self


class SurrogateSettings(_Frozen):
    """The analytic surrogate trial (the theory check of docs/architecture.md)."""

    L: float = Field(1.0, ge=1e-3, le=1e3, description="Lipschitz constant of the target f*")
    estimator: Literal["nearest", "kernel"] = "nearest"
    threshold: float = Field(
        0.25, ge=1e-6, le=1e3, description="error below which a point counts as a success"
    )
    n_eval: int = Field(2048, ge=16, le=1_000_000, description="dense evaluation points")


def _count(x: Any, least: int = 0) -> bool:
    """Whether x is a whole number a count field takes (least..MAX_N)."""
    return isinstance(x, int) and not isinstance(x, bool) and least <= x <= MAX_N


class TrialSpec(_Frozen):
    """Every input of one trial. Budget fields left out are filled from N and the method."""

    kind: Literal["sim", "surrogate"] = "sim"
    task: str = "stack"
    method: MethodField = "aca"
    N: int = Field(..., ge=1, le=MAX_N, description="total demonstration budget")
    K: int = Field(..., ge=0, le=MAX_N, description="distinct anchor conditions (0: diverse)")
    layout: str = "center_rect"
    N_A: int = Field(..., ge=0, le=MAX_N)
    N_probe: int = Field(..., ge=0, le=MAX_N)
    N_bd: int = Field(..., ge=0, le=MAX_N)
    k: int = Field(..., ge=0, le=MAX_N, description="mined boundary conditions")
    d: int = Field(2, ge=1, le=3, description="condition dimension (2: x, y; 3 adds yaw)")
    allocation: Literal["uniform", "noise_aware"] = "uniform"
    radius: float = Field(0.1, ge=1e-3, le=1, description="expansion radius, in units of P's side")
    sigma: float = Field(
        0.5, ge=0, le=10, description="expert noise scale (surrogate: noise std; 10 swamps any L)"
    )
    seed: int = Field(0, ge=0, le=MAX_SEED)
    train: TrainSettings = TrainSettings()
    decode: DecodeSettings = DecodeSettings()
    lora: LoraSettings = LoraSettings()
    eval: EvalSettings = EvalSettings()
    difficulty: DifficultySettings = DifficultySettings()
    pretrain: PretrainSettings = PretrainSettings()
    observation: ObservationSettings = ObservationSettings()
    policy: PolicySettings = PolicySettings()
    surrogate: SurrogateSettings = SurrogateSettings()

    @model_validator(mode="before")
    @classmethod
    def _fill_budget(cls, values: Any) -> Any:
        """Derives the split when omitted: Stage-1 methods spend all N on anchors; ACA keeps
        20 % for probes and 10 % for boundary expansion, and mines k = N_probe // 3."""
        if not isinstance(values, dict) or not _count(values.get("N"), least=1):
            return values  # no N, or not a count in range: the field's own check says which
        if not all(_count(values[key]) for key in ("N_A", "N_probe", "N_bd", "k") if key in values):
            # A given part is no count in range: its own check names it (deriving from 10^32
            # probes would blame N_A, and 20 % of a 400-digit N overflows a float).
            return values
        v = dict(values)
        n, name = v["N"], v.get("method", "aca")
        m = METHODS.get(name) if isinstance(name, str) else None
        if m is None:
            return v  # the method field's own check names the known methods
        if not m.anchors:
            v.setdefault("K", 0)
        if not m.has_stage2:
            for key, default in (("N_A", n), ("N_probe", 0), ("N_bd", 0), ("k", 0)):
                v.setdefault(key, default)
            return v
        if "N_A" in v and "N_probe" not in v and "N_bd" not in v:
            rest = n - int(v["N_A"])
            v["N_probe"], v["N_bd"] = rest - rest // 3, rest // 3
        v.setdefault("N_probe", max(1, round(0.2 * n)))
        v.setdefault("N_bd", max(0, round(0.1 * n)))
        v.setdefault("N_A", n - int(v["N_probe"]) - int(v["N_bd"]))
        v.setdefault("k", max(1, int(v["N_probe"]) // 3))
        return v

    @model_validator(mode="after")
    def _check(self) -> TrialSpec:
        tasks = task_names(self.kind)
        if self.task not in tasks:
            raise ValueError(f"task: unknown task {self.task!r}; use one of {', '.join(tasks)}")
        if self.layout not in LAYOUTS:
            raise ValueError(
                f"layout: unknown layout {self.layout!r}; use one of {', '.join(LAYOUTS)}"
            )
        if self.N_A + self.N_probe + self.N_bd != self.N:
            raise ValueError(
                f"N_A + N_probe + N_bd = {self.N_A}+{self.N_probe}+{self.N_bd} must equal N = {self.N}"
            )
        if self.K > self.N_A:
            raise ValueError(f"K: K = {self.K} exceeds N_A = {self.N_A}; use K <= N_A (or K = 0)")
        m = self.method_record
        if not m.anchors and self.K != 0:
            raise ValueError(
                f"K: method {m.name!r} has no anchors; set K = 0 or use method 'anchor'"
            )
        if m.has_stage2:
            if not 1 <= self.k <= self.N_probe:
                raise ValueError(
                    f"k: k = {self.k} must be in 1..N_probe = {self.N_probe} for method {self.method!r}"
                )
            if self.N_A < 1:
                raise ValueError(f"N_A: method {self.method!r} needs N_A >= 1 for Stage 1")
        elif self.N_probe or self.N_bd or self.k:
            raise ValueError(
                f"N_probe/N_bd/k: method {self.method!r} is Stage 1 only; set them to 0 or use 'aca'"
            )
        if self.kind == "sim" and self.d not in (2, 3):
            raise ValueError(
                f"d: sim conditions are (x, y) or (x, y, yaw); d = {self.d} is not 2 or 3"
            )
        self._check_policy_kind()
        return self

    def _check_policy_kind(self) -> None:
        """What the policy kind can do: a kind without training has no pretrained base, one
        without a Stage 2 runs Stage-1 methods only, one without an image encoder sees the
        state."""
        k = policy_kind(self.policy.kind)
        if self.has_stage2 and not k.stage2:
            raise ValueError(
                f"method: policy kind {k.name!r} has no Stage 2; use method diverse or anchor"
            )
        if self.observation.pixels and not k.pixels:
            raise ValueError(
                f"observation.mode: policy kind {k.name!r} reads the state; use a mode without "
                f"frames ({_modes(lambda m: not m.renders)})"
            )
        if self.policy.fourier_scale and not self.observation.mode_record.sees("object_pos"):
            raise ValueError(
                f"policy.fourier_scale: observation mode {self.observation.mode!r} does not "
                "observe the object's position; use a mode that does "
                f"({_modes(lambda m: m.sees('object_pos'))}) or fourier_scale 0"
            )
        if self.pretrain.demos and not k.trains:
            raise ValueError(
                f"pretrain.demos: policy kind {k.name!r} trains nothing to pretrain; set it to 0"
            )

    @property
    def trial_id(self) -> str:
        """Stable 12-hex content hash of every field (the MLflow run name). A field added after
        the first release (LATER_FIELDS) enters the hash only when set away from its default,
        so adding an option renames no existing trial and finished ones stay finished."""
        fields = _without_later_defaults(self, self.model_dump(mode="json"))
        for group, key in LATER_FIELDS:
            settings = getattr(self, group)
            if key is None and settings == type(settings)():
                del fields[group]
        blob = json.dumps(fields, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:12]

    @property
    def data_id(self) -> str:
        """The trial id of this spec seen as the state in fp32 (the observation group at its
        defaults, train.matmul fp32): every random stream of a sim trial derives from it
        (allocation, demonstrations, mining, training seeds, evaluation), so a pixel trial
        learns from the demonstrations its state twin learns from, a bf16 trial from its fp32
        twin's, and each is evaluated at the same conditions. A state fp32 trial's own id."""
        twin = {
            "observation": ObservationSettings(),
            "train": self.train.model_copy(update={"matmul": "fp32"}),
        }
        if self.observation == twin["observation"] and self.train == twin["train"]:
            return self.trial_id
        return self.model_copy(update=twin).trial_id

    @property
    def method_record(self) -> Method:
        return method(self.method)

    @property
    def has_stage2(self) -> bool:
        return self.method_record.has_stage2

    def flat_params(self) -> dict[str, Any]:
        """Every field as one flat mapping, nested settings as 'train.stage1_epochs' etc."""
        return flatten(self.model_dump(mode="json"))


def _without_later_defaults(
    spec: TrialSpec, fields: dict[str, Any], groups: tuple[str, ...] | None = None
) -> dict[str, Any]:
    """`fields` (a JSON dump of spec, or part of it) less the single LATER_FIELDS (of `groups`,
    default all) that spec leaves at their defaults."""
    for group, key in LATER_FIELDS:
        if key is None or key not in fields.get(group, {}) or group not in (groups or (group,)):
            continue
        if type(getattr(spec, group)).model_fields[key].default == fields[group][key]:
            del fields[group][key]
    return fields


def flatten(nested: Mapping[str, Any]) -> dict[str, Any]:
    """Fields as one flat mapping, nested settings as 'train.stage1_epochs' etc."""
    out: dict[str, Any] = {}
    for key, value in nested.items():
        if isinstance(value, Mapping):
            out.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            out[key] = value
    return out


PER_MEMBER_TRAIN = frozenset(
    {
        "stage1_epochs",
        "stage2_epochs",
        "stage1_steps",
        "stage2_steps",
        "stage1_lr",
        "stage2_lr",
        "stage2_replay",
        "warmup_steps",
        "min_steps",
        "ema_decay",
    }
)
"""Training settings each member of a stacked ensemble follows on its own schedule."""


COHORT_SHARED = (
    "train",
    "decode",
    "lora",
    "eval",
    "pretrain",
    "observation",
    "policy",
    "surrogate",
)
"""Settings groups a cohort's trials share whole (less PER_MEMBER_TRAIN and the bandwidth)."""


def cohort_key(spec: TrialSpec) -> tuple:
    """Trials that may share a cohort: same kind, task and condition dimension, and the same
    network shape, batch size, weight decay, matmul precision, decoding, LoRA, evaluation and
    pretraining settings and the same robot (difficulty.calibration_yaw), so that one MuJoCo
    batch and one stacked ensemble can hold them all. Budgets, K, layout, method, noise, the
    other difficulty fields, seed and each stage's length, learning rate and averaging may differ: members train in lockstep, each on its own schedule, and every
    episode carries its own noise and difficulty."""
    shared = spec.model_dump(
        mode="json",
        include={
            **dict.fromkeys(COHORT_SHARED, True),
            "difficulty": {"calibration_yaw"},  # a property of the robot the batch simulates
        },
        exclude={"train": set(PER_MEMBER_TRAIN), "policy": {"bandwidth"}},
    )
    return spec.kind, spec.task, spec.d, json.dumps(shared, sort_keys=True)


BASE_TRAIN = frozenset(
    {
        "horizon",
        "hidden",
        "depth",
        "batch_size",
        "weight_decay",
        "ema_decay",
        "stage1_lr",
        "warmup_steps",
        "min_steps",
        "matmul",
    }
)
"""Training settings that shape a pretrained base's weights (it trains on Stage 1's recipe)."""


def needs_base(spec: TrialSpec) -> bool:
    """Whether the trial's Stage 1 fine-tunes a pretrained base (workers.pretrain)."""
    return spec.kind == "sim" and spec.pretrain.demos > 0


def base_fields(spec: TrialSpec) -> dict[str, Any]:
    """Exactly what determines a trial's pretrained base, as JSON fields: task, condition
    dimension, expert noise, difficulty, the pretrain settings and the training and network
    settings in BASE_TRAIN, and what the policy sees where that is not the state (which keeps
    the keys of state bases as they were). Budgets, K, layout, method, seed, decoding and
    evaluation do not enter, so every trial of a sweep that differs only in those shares one
    base."""
    fields = spec.model_dump(
        mode="json",
        include={
            **dict.fromkeys(("task", "d", "sigma", "difficulty", "pretrain"), True),
            "train": set(BASE_TRAIN),
        },
    )
    # Bases were keyed before the difficulty's offsets, jitter and practice existed.
    fields = _without_later_defaults(spec, fields, groups=("difficulty",))
    if spec.observation.pixels:
        fields["observation"] = spec.observation.model_dump(mode="json")
    return fields


def base_params(spec: TrialSpec) -> dict[str, Any]:
    """base_fields as one flat mapping (the base run's MLflow params)."""
    return flatten(base_fields(spec))


def base_key(spec: TrialSpec) -> str:
    """Stable 12-hex content hash of base_fields: the base's cache entry and MLflow run name.
    Here, beside cohort_key, because the torch-free driver groups trials by it."""
    blob = json.dumps(base_fields(spec), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


@dataclass(frozen=True)
class TrialResult:
    """What a worker returns for one trial; MLflow is an output of it, never its channel.

    metrics: S_1..S_3 and S_mean with Wilson bounds (S_1_lo, S_1_hi, ...).
    curves: per-step training losses (name -> list).
    artifacts: small arrays, e.g. anchors (K, d), probe_points (N_probe, d), deviation (N_probe,).
    """

    spec: TrialSpec
    metrics: dict[str, float]
    device: str
    episodes_per_region: int
    curves: dict[str, list[float]] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    artifacts: dict[str, np.ndarray] = field(default_factory=dict)
    placement: dict[str, Any] = field(default_factory=dict)
    """Where the cohort ran (set by the orchestrator's task): gpu_ids, pid, start, end."""
    matmul: str = ""
    """The precision the policy's matmuls ran in (train.matmul resolved on this device); empty
    for a trial with no network (the surrogate)."""
    graphs: str = ""
    """How its CUDA work ran: 'on' (captured graphs replayed), 'off' (ANCHORSWEEP_CUDA_GRAPH=0),
    'fallback' (its cohort's capture failed and the engine reran it with graphs off); empty
    off CUDA unless it fell back."""

    @property
    def trial_id(self) -> str:
        return self.spec.trial_id
