"""Checkpoints: one safetensors file holding weights, normalisers, adapters and the configs."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from safetensors import safe_open
from safetensors.torch import load_file, save_file

from policies.config import LoraSpec, PolicyConfig, VisionSpec
from policies.policy import Ensemble, FlowPolicy

FORMAT = "anchorsweep.policies/2"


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
    fields = json.loads(meta["config"])
    # JSON has no tuples; the config's sequence fields are tuples.
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
    vision = fields.pop("vision", None)
    cfg = PolicyConfig(**fields, vision=None if vision is None else VisionSpec(**vision))
    lora_fields = json.loads(meta["lora"])
    lora = (
        None
        if lora_fields is None
        else LoraSpec(**{**lora_fields, "targets": tuple(lora_fields["targets"])})
    )
    tensors = load_file(str(path))
    ens = Ensemble(cfg, tensors["obs_norm.centre"].shape[0], lora)
    ens.load_state_dict(tensors)
    ens.requires_grad_(False).to(device)
    return FlowPolicy(ens) if meta["kind"] == "policy" else ens
