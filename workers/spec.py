"""TrialSpec and TrialResult: the frozen, validated record of one trial's inputs and outputs.

Names follow docs/architecture.md's terms: N, K, N_A, N_probe, N_bd, k. MLflow forbids '@' in
names, so the success rates S@1, S@2, S@3 are spelled S_1, S_2, S_3 in every machine-readable key.
The module imports policies.config, which loads no torch, so the driver stays torch-free.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import (
    Field,
    model_validator,
)

from core.layouts import LAYOUTS
from core.methods import METHODS, Method, method
from policies.kinds import policy_kind
from workers.settings import (
    MAX_N,
    MAX_SEED,
    DecodeSettings,
    DifficultySettings,
    EvalSettings,
    Frozen,
    LoraSettings,
    MethodField,
    ObservationSettings,
    PolicySettings,
    PretrainSettings,
    SurrogateSettings,
    TrainSettings,
    mode_names,
    task_names,
)

LATER_FIELDS = (
    ("train", "matmul"), ("train", "stage1_steps"), ("train", "stage2_steps"),
    ("eval", "success_radius"), ("eval", "accept_radius"), ("eval", "heldout_demos"),
    ("difficulty", "grasp_offset"), ("difficulty", "place_offset"),
    ("difficulty", "reset_jitter"), ("difficulty", "practice"), ("difficulty", "wrap_yaw"),
    ("policy", "fourier_scale"), ("difficulty", "calibration_yaw"),
    ("policy", "down_dims"), ("policy", "kernel_size"), ("policy", "diffusion_steps"),
    ("policy", "act_dim"), ("policy", "act_heads"), ("policy", "act_encoder_layers"),
    ("policy", "act_decoder_layers"), ("policy", "act_ff"), ("policy", "act_cvae"),
    ("policy", "act_kl_weight"), ("eval", "temporal_ensemble"),
    ("difficulty", None), ("pretrain", None), ("observation", None), ("policy", None),
)  # fmt: skip
"""(settings group, field) of the fields added after trial ids were first issued; field None:
the whole group. Single fields are dropped first, so a group that was set before one of its
fields was added keeps its id."""


def _count(x: Any, least: int = 0) -> bool:
    """Whether x is a whole number a count field takes (least..MAX_N)."""
    return isinstance(x, int) and not isinstance(x, bool) and least <= x <= MAX_N


class TrialSpec(Frozen):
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
                f"frames ({mode_names(lambda m: not m.renders)})"
            )
        if self.policy.fourier_scale and not self.observation.mode_record.sees("object_pos"):
            raise ValueError(
                f"policy.fourier_scale: observation mode {self.observation.mode!r} does not "
                "observe the object's position; use a mode that does "
                f"({mode_names(lambda m: m.sees('object_pos'))}) or fourier_scale 0"
            )
        if self.pretrain.demos and not k.base:
            what = "has no pretrained base" if k.trains else "trains nothing to pretrain"
            raise ValueError(f"pretrain.demos: policy kind {k.name!r} {what}; set it to 0")
        if self.method_record.stage2 == "lora" and not k.lora:
            raise ValueError(
                f"method: policy kind {k.name!r} has no LoRA Stage 2; use aca_fullft (a full "
                "fine-tune), anchor or diverse"
            )
        if k.unet and self.decode.flow_steps > self.policy.diffusion_steps:
            raise ValueError(
                f"decode.flow_steps: DDIM takes at most policy.diffusion_steps = "
                f"{self.policy.diffusion_steps} steps, got {self.decode.flow_steps}"
            )
        levels = len(self.policy.down_dims)
        if k.unet and self.train.horizon % 2 ** (levels - 1):
            raise ValueError(
                f"train.horizon: {levels} levels of policy.down_dims halve the chunk "
                f"{levels - 1} times; use a horizon that is a multiple of {2 ** (levels - 1)}"
            )

    @property
    def trial_id(self) -> str:
        """Stable 12-hex content hash of every field (the MLflow run name). A field added after
        the first release (LATER_FIELDS) enters the hash only when set away from its default,
        so adding an option renames no existing trial and finished ones stay finished."""
        fields = without_later_defaults(self, self.model_dump(mode="json"))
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


def without_later_defaults(
    spec: TrialSpec, fields: dict[str, Any], groups: tuple[str, ...] | None = None
) -> dict[str, Any]:
    """`fields` (a JSON dump of spec, or part of it) less the single LATER_FIELDS (of `groups`,
    default all) that spec leaves at their defaults."""
    for group, key in LATER_FIELDS:
        if key is None or key not in fields.get(group, {}) or group not in (groups or (group,)):
            continue
        # The setting itself, not its JSON (a tuple dumps as a list, unequal to its default).
        settings = getattr(spec, group)
        if type(settings).model_fields[key].default == getattr(settings, key):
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
    demos: dict[str, Any] = field(default_factory=dict)
    """Its demonstrations as the store records them (workers.sim_cohort.describe_demos): their
    digest and profile; empty for a trial that collected none (the surrogate)."""
    checkpoint: bytes = b""
    """Its final policy as a safetensors file (policies.save_checkpoint); empty for a policy
    without weights (knn retrieval, the surrogate)."""

    @property
    def trial_id(self) -> str:
        return self.spec.trial_id
