"""The policy kinds a trial may learn with, each a record of what it can do; every site asks
the record (workers.settings validates against it, workers.sim_cohort fits and decodes by it).

Torch-free, like policies.config, so the driver validates specs without loading torch.
- `flow`: the flow-matching action-chunk MLP (policies.policy): trained, pools every condition
  of its data through one smooth fit.
- `diffusion`: Diffusion Policy's conditional 1-D conv U-Net denoiser over the action chunk
  (policies.diffusion), DDPM-trained and DDIM-sampled.
- `act`: ACT's encoder-decoder transformer (policies.act), regressing the chunk from learned
  queries (L1), with an optional CVAE latent.
- `knn`: condition-local retrieval (policies.knn, VINN-like): no training; each action chunk
  is a kernel-weighted average of the demonstrations nearest in condition space, so its
  pooling radius is an explicit bandwidth (docs/mechanisms.md).

A kind whose record names a `module` is any torch module stacked as an ensemble
(policies.stacked): the record names the class by its dotted path, resolved only when a network
is built, and which policy settings fill the class's `Spec`; it trains, stacks, decodes, scores
and saves like the flow policy with no other site to touch. `diffusion` and `act` are two.
"""

from __future__ import annotations

from dataclasses import dataclass

from policies.config import NetworkSpec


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
    lora: bool = True
    """Takes the LoRA methods' Stage 2 (aca, aca_random); without it, only methods whose Stage
    2 fine-tunes every weight (aca_fullft) or that have none."""
    base: bool = True
    """Can start from a pretrained base (pretrain.demos > 0, workers.pretrain)."""
    unet: bool = False
    """Denoises with Diffusion Policy's U-Net (its chunk and DDIM checks apply in the spec)."""
    module: str | None = None
    """One member's torch module as "package.module:Class" (policies.config.NetworkSpec), for a
    network stacked generically (policies.stacked); None: the flow MLP, or no network."""
    settings: tuple[tuple[str, str], ...] = ()
    """(policy setting, field of the module's Spec) of each workers.settings.PolicySettings
    field the kind reads; a kind's own settings set for another kind are refused."""

    def network(self, **options) -> NetworkSpec:
        """The NetworkSpec of `module` with its Spec built from `options` (imports the module)."""
        net = NetworkSpec(self.module)
        spec = getattr(net.resolve(), "Spec", None)
        return NetworkSpec(self.module, None if spec is None else spec(**options))


POLICY_KINDS: dict[str, PolicyKind] = {
    "flow": PolicyKind("flow", trains=True, stage2=True, pixels=True, bandwidth=False),
    # No LoRA on a stacked module's layers (its Stage 2 is a full fine-tune) and no base yet:
    # a base is keyed without the policy kind (workers.keys.base_key).
    "diffusion": PolicyKind(
        "diffusion",
        trains=True,
        stage2=True,
        pixels=True,
        bandwidth=False,
        lora=False,
        base=False,
        unet=True,
        module="policies.diffusion:ConditionalUnet1D",
        settings=(
            ("down_dims", "down_dims"),
            ("kernel_size", "kernel_size"),
            ("diffusion_steps", "train_steps"),
        ),
    ),
    "act": PolicyKind(
        "act",
        trains=True,
        stage2=True,
        pixels=True,
        bandwidth=False,
        lora=False,
        base=False,
        module="policies.act:ActTransformer",
        settings=(
            ("act_dim", "dim"),
            ("act_heads", "heads"),
            ("act_encoder_layers", "encoder_layers"),
            ("act_decoder_layers", "decoder_layers"),
            ("act_ff", "ff"),
            ("act_cvae", "cvae"),
            ("act_kl_weight", "kl_weight"),
        ),
    ),
    "knn": PolicyKind("knn", trains=False, stage2=True, pixels=False, bandwidth=True, base=False),
}


def policy_kind(name: str) -> PolicyKind:
    """The record of policy kind `name`."""
    if name not in POLICY_KINDS:
        raise ValueError(
            f"policy.kind: unknown kind {name!r}; use one of {', '.join(POLICY_KINDS)}"
        )
    return POLICY_KINDS[name]
