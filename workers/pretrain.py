"""The pretrained base of a trial: the post-training setting, where Stage 1 adapts a policy that
was trained on another robot instead of starting from scratch (docs/policies.md: the base).

A base is one flow-matching policy trained on `pretrain.demos` diverse demonstrations (each at
its own condition, uniform over P) collected on the source embodiment (TabletopEnv's tcp_offset
and action_gain) with the trial's expert noise and difficulty, for `pretrain.epochs` epochs of
that data on Stage 1's recipe. Only base_key's fields determine it, so every trial that shares
them fine-tunes the same base: it is trained once, into a disk cache of checkpoints named by the
key (CACHE_ENV, default DEFAULT_CACHE under the working directory), written under a file lock
and renamed into place, so cohorts that miss it at once train it once and never read half a file.
"""

from __future__ import annotations

import fcntl
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from core.workspace import to_world
from policies import (
    Ensemble,
    FlowPolicy,
    PolicyConfig,
    TrainConfig,
    load_checkpoint,
    matmul_precision,
    save_checkpoint,
    train,
)
from sim.dataset import collect
from workers.keys import base_key
from workers.observation import cameras
from workers.recipe import (
    dataset,
    expert_difficulty,
    perception,
    policy_config,
    seed,
    stage_config,
    success_rate,
)
from workers.spec import TrialSpec

CACHE_ENV = "ANCHORSWEEP_BASE_CACHE"
DEFAULT_CACHE = Path(".anchorsweep") / "bases"
"""Relative to the working directory of the process that trains or loads (a Ray worker works
where its cluster was started: the driver's folder for a local cluster)."""


def cache_dir() -> Path:
    return Path(os.environ.get(CACHE_ENV) or DEFAULT_CACHE)


def base_conditions(spec: TrialSpec) -> np.ndarray:
    """(pretrain.demos, d) unit coordinates, uniform over P as the diverse baseline draws its
    own (workers.allocate), from a seed of the base key, so the base's data is its key's."""
    rng = np.random.default_rng(seed(base_key(spec), "conditions"))
    return rng.random((spec.pretrain.demos, spec.d))


def _train_config(spec: TrialSpec, windows: int) -> TrainConfig:
    """Stage 1's TrainConfig, sized by `windows` with pretrain.epochs as its length."""
    train_settings = spec.train.model_copy(
        update={"stage1_epochs": spec.pretrain.epochs, "stage1_steps": None}
    )
    return stage_config(spec.model_copy(update={"train": train_settings}), 1, windows)


def train_base(spec: TrialSpec, device: str) -> tuple[FlowPolicy, dict[str, float]]:
    """Collects the base's demonstrations on the source robot and trains it; returns the policy
    (the EMA weights, normalisers fitted on the source data) and its info: demo_success (the
    source expert's success per attempt), final_loss, windows, steps and seconds."""
    if spec.pretrain.demos < 1:
        raise ValueError("pretrain.demos: a base needs at least one demonstration")
    start, key, p, n = time.perf_counter(), base_key(spec), spec.pretrain, spec.pretrain.demos
    demos = collect(
        spec.task, to_world(base_conditions(spec)), spec.sigma, seed(key, "demos"),
        device=device, difficulty=expert_difficulty(spec), **perception([spec], [n]),
        embodiment={"tcp_offset": p.tcp_offset, "action_gain": p.action_gain},
        **cameras(spec.observation),
    )  # fmt: skip
    cfg = policy_config(spec)
    data = dataset([demos], cfg.horizon, spec.observation)
    tc = _train_config(spec, len(data))
    with matmul_precision(spec.train.matmul, device):
        res = train(cfg, tc, data, seed(key, "train"), device=device)
    info = {
        "demo_success": success_rate(demos.attempts),
        "final_loss": res.losses[-1],
        "windows": float(len(data)),
        "steps": float(tc.steps),
        "seconds": time.perf_counter() - start,
    }
    return res.policy, info


def _write_atomic(path: Path, write: Callable[[Path], object]) -> None:
    """write(temporary path), then a rename over `path`: a reader sees all of it or nothing."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(tmp)
    os.replace(tmp, path)


def cached_base(spec: TrialSpec, device: str) -> tuple[Path, dict[str, float]]:
    """The checkpoint of the spec's base and its info, trained (on `device`) and written first
    when the cache lacks it. The info is written before the checkpoint, whose presence says the
    entry is complete; a process that waited for the lock finds it there and trains nothing."""
    folder, key = cache_dir(), base_key(spec)
    ckpt, meta = folder / f"{key}.safetensors", folder / f"{key}.json"
    if not ckpt.exists():
        folder.mkdir(parents=True, exist_ok=True)
        with open(folder / f"{key}.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            if not ckpt.exists():
                policy, info = train_base(spec, device)
                _write_atomic(meta, lambda path: path.write_text(json.dumps(info)))
                _write_atomic(ckpt, lambda path: save_checkpoint(path, policy))
    return ckpt, json.loads(meta.read_text())


def _configured(policy: FlowPolicy, cfg: PolicyConfig) -> FlowPolicy:
    """The same weights under `cfg`: decoding and the executed chunk steps are no part of the
    key, so a cached base may have been trained for a trial that decodes otherwise."""
    ens = Ensemble(cfg, 1).to(policy.ensemble.device)
    ens.load_state_dict(policy.ensemble.state_dict())
    return FlowPolicy(ens.requires_grad_(False))


def load_or_train_base(spec: TrialSpec, device: str) -> tuple[FlowPolicy, dict[str, float]]:
    """The spec's base on `device` under the spec's policy config, and its info; read from the
    cache, so a base is the same bit for bit whether this call trained it or found it."""
    path, info = cached_base(spec, device)
    return _configured(load_checkpoint(path, device), policy_config(spec)), info
