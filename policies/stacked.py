"""Any torch module as a stacked ensemble (`ModuleEnsemble`): the network a PolicyConfig's
`network` names (policies.config.NetworkSpec), Diffusion Policy's U-Net and ACT's transformer
among them.

One member's plain module is built from its class, and each of its parameters is replaced by a
stacked (M, ...) one; a forward pass is `torch.func.functional_call` of the module on each
member's slices (`ModuleEnsemble.network` says why not under vmap). Member m's weights are
drawn from its own generator, layer type by layer type as torch initialises them, so M members
train, decode and save as one model through the flow policy's training loop, optimizer and
decoding (policies.training, policies.policy.Ensemble), and a member computes exactly what it
computes alone.

The class says the rest (policies.config.NetworkSpec): `Spec`, its settings; `objective`, how
it trains and decodes (an nn.Module class built with (cfg, spec), with `draw`, `loss` and
`decode` as policies.flow_matching.FlowMatching has them), which fixes what `forward` takes;
and `__init__(cfg, spec)`, from the policy's shapes (cfg.cond_dim, horizon, action_dim).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn.modules.conv import _ConvNd

from policies.config import LoraSpec, PolicyConfig
from policies.model import policy_autocast, uniform_init_
from policies.policy import Ensemble


def no_lora(cfg: PolicyConfig) -> str:
    return (
        f"lora: the stacked {cfg.network.module} takes no LoRA adapters; fine-tune it whole "
        "(trainable='all', a method whose Stage 2 is 'full')"
    )


class ModuleEnsemble(Ensemble):
    """M members of the module cfg.network names, with shared shapes; member m only ever
    touches index m of every stacked tensor. The condition, normalisers, decoding and stacking
    are the flow policy's (policies.policy.Ensemble), the loss and decoding the objective's."""

    def __init__(self, cfg: PolicyConfig, members: int, lora: LoraSpec | None = None) -> None:
        if cfg.network is None:
            raise ValueError("cfg.network: a ModuleEnsemble needs a NetworkSpec")
        if lora is not None:
            raise ValueError(no_lora(cfg))
        super().__init__(cfg, members)

    def _build_head(self) -> None:
        """One member's module whose every parameter is replaced by a stacked (M, ...) one: the
        module only describes the computation (`network` calls it per member); and its
        objective."""
        cfg, cls = self.cfg, self.cfg.network.resolve()
        self.net = cls(cfg, cfg.network.spec)
        self.objective = cls.objective(cfg, cfg.network.spec)
        for module in self.net.modules():
            for name, p in list(module.named_parameters(recurse=False)):
                setattr(module, name, nn.Parameter(torch.zeros(self.size, *p.shape)))

    def _init_head(self, m: int, gen: torch.Generator) -> None:
        """Member m's module as torch initialises each layer type, drawn from gen: norms 1 and
        0; convolutions and linear layers U(-1/sqrt(fan_in), 1/sqrt(fan_in)) (torch's default,
        fan_in the weight's size per output channel); embeddings N(0, 1). A layer of another
        type that holds parameters is refused: its initialisation would be a guess."""
        for name, module in self.net.named_modules():
            if not any(True for _ in module.parameters(recurse=False)):
                continue
            if isinstance(module, (nn.GroupNorm, nn.LayerNorm)):
                module.weight[m].fill_(1.0)
                module.bias[m].zero_()
            elif isinstance(module, (_ConvNd, nn.Linear)):
                fan_in = module.weight[m, 0].numel()
                uniform_init_(module.weight[m], fan_in, gen)
                if module.bias is not None:
                    uniform_init_(module.bias[m], fan_in, gen)
            elif isinstance(module, nn.Embedding):
                module.weight[m].copy_(torch.randn(module.weight.shape[1:], generator=gen))
            else:
                raise ValueError(
                    f"{self.cfg.network.module}: its {name} ({type(module).__name__}) holds "
                    "parameters of its "
                    "own, which a stacked member cannot initialise; build the module from "
                    "Linear, Conv, GroupNorm, LayerNorm and Embedding layers"
                )

    def with_lora(self, lora: LoraSpec, seeds) -> Ensemble:
        raise ValueError(no_lora(self.cfg))

    def network(self, *inputs: Tensor | None) -> Tensor | tuple[Tensor, ...]:
        """Inputs (M, B, ...) (None passes as None) -> the module's output(s) stacked
        (M, B, ...), in the first input's dtype: member m's module (functional_call with its
        slices of the stacked parameters) on row m of every input.

        Members run one after another rather than under torch.vmap: vmap batches a convolution
        over members as one grouped convolution, whose kernels sum in another order than a
        single member's (measured on a CPU: outputs 1e-7 apart, which Adam amplifies where a
        gradient is near zero), so a trial's result would depend on its cohort. Looped, a
        member computes exactly what it computes alone; on CUDA the whole step is one captured
        graph, so the extra launches cost little."""
        params = dict(self.net.named_parameters())
        first = next(x for x in inputs if x is not None)
        with policy_autocast(first.device):
            outs = [
                torch.func.functional_call(
                    self.net,
                    {n: p[m] for n, p in params.items()},
                    tuple(None if x is None else x[m] for x in inputs),
                )
                for m in range(self.size)
            ]
        if isinstance(outs[0], tuple):
            return tuple(torch.stack(o).to(first.dtype) for o in zip(*outs, strict=True))
        return torch.stack(outs).to(first.dtype)
