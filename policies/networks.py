"""The stacked networks a PolicyConfig can describe, and which one it does."""

from __future__ import annotations

from policies.config import PolicyConfig
from policies.diffusion import DiffusionEnsemble
from policies.policy import Ensemble


def ensemble_class(cfg: PolicyConfig) -> type[Ensemble]:
    """The flow MLP (policies.policy.Ensemble), or Diffusion Policy's U-Net where cfg.diffusion
    is set (policies.diffusion.DiffusionEnsemble)."""
    return Ensemble if cfg.diffusion is None else DiffusionEnsemble
