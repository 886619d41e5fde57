"""The stacked networks a PolicyConfig can describe, and which one it does."""

from __future__ import annotations

from policies.config import PolicyConfig
from policies.policy import Ensemble
from policies.stacked import ModuleEnsemble


def ensemble_class(cfg: PolicyConfig) -> type[Ensemble]:
    """The flow MLP (policies.policy.Ensemble), or the torch module cfg.network names stacked
    (policies.stacked.ModuleEnsemble: Diffusion Policy's U-Net, ACT's transformer, any other)."""
    return Ensemble if cfg.network is None else ModuleEnsemble
