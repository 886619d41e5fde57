"""Any torch module through one record: a small velocity network defined in this file, named
by a policy kind's record by its dotted path, is accepted by the spec and `anchorsweep expand`,
and trains, decodes, stacks and saves through the built-in networks' machinery, each member as
it would alone."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace

import pytest
import torch
from torch import nn

from orchestrator.cli import main
from policies import (
    ChunkDataset,
    ModuleEnsemble,
    NetworkSpec,
    PolicyConfig,
    TrainConfig,
    load_checkpoint,
    save_checkpoint,
    train,
    train_ensemble,
)
from policies.flow_matching import FlowMatching
from policies.kinds import POLICY_KINDS, PolicyKind
from tests.test_policies_train import _dataset as toy_dataset
from tests.test_policies_train import assert_identical_member
from workers import sim_cohort
from workers.recipe import policy_config
from workers.spec import TrialSpec

PATH = f"{__name__}:TinyVelocity"
"""The class by the name this module was imported under (pytest imports it by its file name)."""


@dataclass(frozen=True)
class TinySpec:
    width: int = 32


class TinyVelocity(nn.Module):
    """A one-hidden-layer velocity field: condition (B, C), x_t (B, H, A), t (B,) -> (B, H, A)."""

    Spec = TinySpec
    objective = FlowMatching

    def __init__(self, cfg: PolicyConfig, spec: TinySpec) -> None:
        super().__init__()
        chunk = cfg.horizon * cfg.action_dim
        self.hidden = nn.Linear(cfg.cond_dim + chunk + 1, spec.width)
        self.out = nn.Linear(spec.width, chunk)

    def forward(self, cond, x_t, t):
        h = torch.cat([cond, x_t.flatten(1), t[:, None]], dim=-1)
        return self.out(torch.tanh(self.hidden(h))).view(x_t.shape)


class Unstackable(TinyVelocity):
    """With a layer type the stacking has no initialisation for."""

    def __init__(self, cfg: PolicyConfig, spec: TinySpec) -> None:
        super().__init__(cfg, spec)
        self.norm = nn.BatchNorm1d(spec.width)


CFG = PolicyConfig(
    obs_dim=5, horizon=8, n_action_steps=2, flow_steps=5, network=NetworkSpec(PATH, TinySpec())
)
TC = TrainConfig(steps=40, lr=3e-3, warmup_steps=10, batch_size=16)


@pytest.fixture
def tiny():
    """The record of kind `tiny`, registered as an extension would, for one test."""
    POLICY_KINDS["tiny"] = PolicyKind(
        "tiny", trains=True, stage2=True, pixels=True, bandwidth=False, lora=False, base=False,
        module=PATH,
    )  # fmt: skip
    yield POLICY_KINDS["tiny"]
    del POLICY_KINDS["tiny"]


def _dataset(n_episodes: int, seed: int) -> ChunkDataset:
    return toy_dataset(n_episodes, seed, horizon=CFG.horizon)


def test_the_record_is_accepted_by_the_spec_and_anchorsweep_expand(tiny, tmp_path, capsys):
    (tmp_path / "tiny.yaml").write_text(
        "name: tiny\nbase: franka_stack_cpu\nset: {method: aca_fullft, policy.kind: tiny}\n"
    )
    assert main(["expand", str(tmp_path / "tiny.yaml"), "--json"]) == 0
    (trial,) = json.loads(capsys.readouterr().out)["trials"]
    spec = TrialSpec(**trial["spec"])
    assert spec.policy.kind == "tiny" and spec.trial_id == trial["trial_id"]
    assert policy_config(spec).network == NetworkSpec(PATH, TinySpec())
    assert sim_cohort.fitting("tiny") is sim_cohort.NETWORK
    with pytest.raises(ValueError, match="policy kind 'tiny' has no LoRA Stage 2"):
        TrialSpec(N=20, K=2, method="aca", policy={"kind": "tiny"})
    with pytest.raises(ValueError, match="down_dims: policy kind 'tiny' has no such setting"):
        TrialSpec(N=20, K=2, method="anchor", policy={"kind": "tiny", "down_dims": [16, 32]})


def test_it_trains_as_an_ensemble_each_member_as_alone_and_the_loss_falls():
    datasets, seeds = [_dataset(2, 0), _dataset(4, 1)], [0, 5]
    tcs = [replace(TC, steps=25), TC]
    ens = train_ensemble(CFG, tcs, datasets, seeds)
    assert isinstance(ens.ensemble.net, TinyVelocity)
    assert ens.ensemble.net.hidden.weight.shape[0] == 2  # stacked: (M, width, in)
    obs = torch.randn(2, 3, 5)
    chunks = ens.ensemble.predict_action_chunk(obs, seed=1)
    assert chunks.shape == (2, 3, 8, 7)
    for m in range(2):
        alone = train(CFG, tcs[m], datasets[m], seed=seeds[m])
        assert_identical_member(ens.ensemble, m, alone.policy.ensemble)
        assert torch.equal(alone.policy.predict_action_chunk(obs[m], seed=1), chunks[m])
    ds = datasets[1]
    gen = torch.Generator().manual_seed(9)
    t, noise = torch.rand(1, len(ds), generator=gen), torch.randn(1, len(ds), 8, 7, generator=gen)

    def loss(e: ModuleEnsemble) -> float:
        with torch.no_grad():
            return e.compute_loss(ds.obs[None], ds.actions[None], t, noise).mean().item()

    fitted = train(CFG, replace(TC, steps=200), ds, seed=5).policy.ensemble
    # Measured 1.36 -> 1.02: a flow loss keeps the noise's unpredictable part (a high floor).
    assert loss(fitted) < 0.85 * loss(ModuleEnsemble.initialise(CFG, [5], [ds]))


def test_checkpoints_rebuild_the_module_from_its_dotted_path(tmp_path):
    res = train(CFG, replace(TC, steps=5, warmup_steps=0), _dataset(2, 0), seed=0)
    save_checkpoint(tmp_path / "p.safetensors", res.policy)
    back = load_checkpoint(tmp_path / "p.safetensors")
    assert back.cfg == CFG and isinstance(back.ensemble.net, TinyVelocity)
    obs = torch.randn(3, 5)
    assert torch.equal(
        back.predict_action_chunk(obs, seed=0), res.policy.predict_action_chunk(obs, seed=0)
    )


def test_a_path_that_is_no_dotted_class_and_a_layer_it_cannot_initialise_are_refused():
    with pytest.raises(ValueError, match="module: name it as 'package.module:Class'"):
        NetworkSpec(PATH.replace(":", "."))
    bad = replace(CFG, network=NetworkSpec(f"{__name__}:Unstackable", TinySpec()))
    with pytest.raises(ValueError, match=r"its norm \(BatchNorm1d\) holds parameters"):
        ModuleEnsemble.initialise(bad, [0], [_dataset(2, 0)])
