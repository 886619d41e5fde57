"""The policy kinds a trial may learn with, each a record of what it can do; every site asks
the record (workers.settings validates against it, workers.sim_cohort fits and decodes by it).

Torch-free, like policies.config, so the driver validates specs without loading torch.
- `flow`: the flow-matching action-chunk MLP (policies.policy): trained, pools every condition
  of its data through one smooth fit.
- `knn`: condition-local retrieval (policies.knn, VINN-like): no training; each action chunk
  is a kernel-weighted average of the demonstrations nearest in condition space, so its
  pooling radius is an explicit bandwidth (docs/mechanisms.md).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PolicyKind:
    name: str
    trains: bool
    """Fitted by an optimiser (the train settings, loss curves, a pretrained base apply)."""
    stage2: bool
    """Has a Stage 2 (the ACA methods': a LoRA residual or full fine-tune of the flow policy;
    for retrieval, the mined and expansion demonstrations join its memory)."""
    pixels: bool
    """Can act from camera frames."""
    bandwidth: bool
    """Has a pooling bandwidth (policy.bandwidth)."""


POLICY_KINDS: dict[str, PolicyKind] = {
    "flow": PolicyKind("flow", trains=True, stage2=True, pixels=True, bandwidth=False),
    "knn": PolicyKind("knn", trains=False, stage2=True, pixels=False, bandwidth=True),
}


def policy_kind(name: str) -> PolicyKind:
    """The record of policy kind `name`."""
    if name not in POLICY_KINDS:
        raise ValueError(
            f"policy.kind: unknown kind {name!r}; use one of {', '.join(POLICY_KINDS)}"
        )
    return POLICY_KINDS[name]
