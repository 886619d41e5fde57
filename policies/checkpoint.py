"""Checkpoints: one safetensors file holding weights, normalisers, adapters and the configs."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from safetensors import safe_open
from safetensors.torch import load_file, save_file

from policies.config import FourierSpec, LoraSpec, NetworkSpec, PolicyConfig, VisionSpec
from policies.networks import ensemble_class
from policies.policy import Ensemble, FlowPolicy

FORMAT = "anchorsweep.policies/3"
READS = (FORMAT, "anchorsweep.policies/2")
"""The formats `load_checkpoint` reads: /2 is /3 with a `diffusion` field, null but for a U-Net
(the pretrained bases cached in it are flow policies)."""


def _tuples(d: dict) -> dict:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


def _network(fields: dict) -> NetworkSpec:
    """A NetworkSpec from its JSON object: its Spec is the named class's, built from its fields."""
    net = NetworkSpec(fields["module"])
    spec = fields["spec"]
    return NetworkSpec(net.module, None if spec is None else net.resolve().Spec(**_tuples(spec)))


NESTED = {"vision": VisionSpec, "fourier": FourierSpec}
"""The config's nested specs, rebuilt from their JSON objects (and `network`, by `_network`)."""


def _config(fields: dict) -> PolicyConfig:
    """The PolicyConfig of its JSON fields: JSON has no tuples, and the config's (and its
    nested specs') sequence fields are tuples."""
    if "diffusion" in fields:  # format /2
        if fields["diffusion"] is not None:
            raise ValueError("config: a format /2 U-Net, whose weights had other names; retrain it")
        fields = {k: v for k, v in fields.items() if k != "diffusion"}
    nested = {
        k: None if fields.get(k) is None else spec(**_tuples(fields[k]))
        for k, spec in NESTED.items()
    }
    net = fields.get("network")
    nested["network"] = None if net is None else _network(net)
    return PolicyConfig(**{**_tuples(fields), **nested})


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
    if meta.get("format") not in READS:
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
