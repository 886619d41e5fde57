"""Checkpoints: one safetensors file holding weights, normalisers, adapters and the configs."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from safetensors import safe_open
from safetensors.torch import load_file, save_file

from policies.config import DiffusionSpec, FourierSpec, LoraSpec, PolicyConfig, VisionSpec
from policies.networks import ensemble_class
from policies.policy import Ensemble, FlowPolicy

FORMAT = "anchorsweep.policies/2"
NESTED = {"vision": VisionSpec, "fourier": FourierSpec, "diffusion": DiffusionSpec}
"""The config's nested specs, rebuilt from their JSON objects."""


def _config(fields: dict) -> PolicyConfig:
    """The PolicyConfig of its JSON fields: JSON has no tuples, and the config's (and its
    nested specs') sequence fields are tuples."""

    def tuples(d: dict) -> dict:
        return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}

    nested = {
        k: None if fields.get(k) is None else spec(**tuples(fields[k]))
        for k, spec in NESTED.items()
    }
    return PolicyConfig(**{**tuples(fields), **nested})


def save_checkpoint(path: str | Path, policy: FlowPolicy | Ensemble) -> None:
    """Writes the state dict (every tensor has a leading member axis) and the configs as metadata."""
    ens = policy.ensemble if isinstance(policy, FlowPolicy) else policy
    meta = {
        "format": FORMAT,
        "kind": "policy" if isinstance(policy, FlowPolicy) else "ensemble",
        "config": json.dumps(asdict(ens.cfg)),
        "lora": json.dumps(None if ens.lora is None else asdict(ens.lora)),
    }
    tensors = {k: v.detach().cpu().contiguous() for k, v in ens.state_dict().items()}
    save_file(tensors, str(path), metadata=meta)


def load_checkpoint(path: str | Path, device: str = "cpu") -> FlowPolicy | Ensemble:
    """Rebuilds what `save_checkpoint` wrote (same type, bit-identical tensors) on `device`."""
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    if meta.get("format") != FORMAT:
        raise ValueError(f"path: {path} is not a {FORMAT} checkpoint")
    cfg = _config(json.loads(meta["config"]))
    lora_fields = json.loads(meta["lora"])
    lora = (
        None
        if lora_fields is None
        else LoraSpec(**{**lora_fields, "targets": tuple(lora_fields["targets"])})
    )
    tensors = load_file(str(path))
    ens = ensemble_class(cfg)(cfg, tensors["obs_norm.centre"].shape[0], lora)
    ens.load_state_dict(tensors)
    ens.requires_grad_(False).to(device)
    return FlowPolicy(ens) if meta["kind"] == "policy" else ens
