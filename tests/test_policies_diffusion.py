"""The diffusion policy kind: its schedule, shapes, decoding, ensemble = one by one, a fit that
learns, checkpoints, device-clean steps, and its spec settings."""

import math
from dataclasses import replace

import pytest
import torch

from orchestrator.engine.sweepfile import expand
from policies import (
    ChunkDataset,
    DiffusionSpec,
    LoraSpec,
    ModuleEnsemble,
    PolicyConfig,
    TrainConfig,
    train,
    train_ensemble,
)
from policies.diffusion import COSINE_OFFSET, ddim_steps, squared_cosine_alpha_bar
from policies.kinds import policy_kind
from tests.test_policies_train import _dataset as toy_dataset
from tests.test_policies_train import assert_identical_member
from workers.cohort import run_cohort
from workers.recipe import policy_config
from workers.spec import TrialSpec

UNET = policy_kind("diffusion").network(down_dims=(8, 16), kernel_size=3, train_steps=50)
CFG = PolicyConfig(
    obs_dim=5, horizon=8, n_action_steps=2, flow_steps=5, noise_scale=1.0, held_actions=(3,),
    network=UNET,
)  # fmt: skip
TC = TrainConfig(steps=40, lr=3e-3, warmup_steps=10, batch_size=16)


@pytest.fixture(autouse=True)
def _seeded():
    """Fake inputs come from torch's global RNG: seed it so every run sees the same ones."""
    torch.manual_seed(0)


def _dataset(n_episodes: int, seed: int, shift: float = 0.0) -> ChunkDataset:
    return toy_dataset(n_episodes, seed, shift, horizon=CFG.horizon)


def test_the_schedule_is_the_squared_cosine_and_ddim_walks_it_to_the_clean_end():
    abar = squared_cosine_alpha_bar(100)

    def f(t):
        return math.cos((t + COSINE_OFFSET) / (1 + COSINE_OFFSET) * math.pi / 2) ** 2

    # Unclipped, the betas' products telescope to f(t) / f(0) (Nichol & Dhariwal 2021, eq. 17).
    for k in (0, 10, 50, 90):
        assert abar[k] == pytest.approx(f((k + 1) / 100) / f(0), rel=1e-9)
    assert all(a > b > 0 for a, b in zip(abar, abar[1:], strict=False)) and abar[-1] < 1e-4
    assert ddim_steps(100, 10) == [(90, 80), *((k, k - 10) for k in range(80, -1, -10))]
    assert ddim_steps(100, 10)[-1] == (0, -10) and ddim_steps(50, 50)[-1] == (0, -1)


def test_shapes_and_decoding_are_deterministic_given_the_generator():
    ens = ModuleEnsemble.initialise(CFG, [0, 1, 2], [_dataset(2, s) for s in range(3)])
    obs = torch.randn(3, 4, 5)
    chunks = ens.predict_action_chunk(obs, seed=3)
    assert chunks.shape == (3, 4, 8, 7)
    sampler = ens.chunk_sampler()
    assert torch.equal(sampler(obs, generator=torch.Generator().manual_seed(3)), chunks)
    assert not torch.equal(ens.predict_action_chunk(obs, seed=4), chunks)
    # Decoded actions stay in the range the member's demonstrations spanned.
    lo = ens.action_norm.centre - ens.action_norm.span
    hi = ens.action_norm.centre + ens.action_norm.span
    assert (chunks >= lo[:, None, None] - 1e-5).all() and (chunks <= hi[:, None, None] + 1e-5).all()
    # A held dimension is always its training mean.
    torch.testing.assert_close(
        chunks[..., 3], ens.action_norm.centre[:, None, None, 3].expand(3, 4, 8)
    )
    with pytest.raises(ValueError, match="obs: expected shape"):
        ens.predict_action_chunk(torch.randn(2, 4, 5))


def test_ensemble_members_match_individual_training_bit_for_bit():
    datasets = [_dataset(2, 0), _dataset(3, 1), _dataset(5, 2, shift=1.0)]
    seeds = [0, 1, 7]
    # Own lengths (the first stops mid draw block), schedules and averaging rates.
    tcs = [replace(TC, steps=25), TC, replace(TC, lr=1e-3, warmup_steps=0, ema_decay=0.99)]
    ens = train_ensemble(CFG, tcs, datasets, seeds)
    assert isinstance(ens.ensemble, ModuleEnsemble)
    assert [len(x) for x in ens.losses] == [25, TC.steps, TC.steps]
    for m in range(3):
        alone = train(CFG, tcs[m], datasets[m], seed=seeds[m])
        assert_identical_member(ens.ensemble, m, alone.policy.ensemble)
        assert ens.losses[m].tolist() == alone.losses
    weights = ens.ensemble.net.final[1].weight
    assert (weights[0] - weights[1]).abs().max() > 0.05  # the members really differ


def test_a_tiny_fit_lowers_the_loss_and_is_deterministic():
    ds = _dataset(3, 0)
    # The loss on one fixed draw of steps and noise, so the comparison is not the draws'.
    gen = torch.Generator().manual_seed(9)
    k = torch.randint(UNET.spec.train_steps, (1, len(ds)), generator=gen)
    noise = torch.randn(1, len(ds), 8, 7, generator=gen)

    def loss(ens: ModuleEnsemble) -> float:
        with torch.no_grad():
            return ens.compute_loss(ds.obs[None], ds.actions[None], k, noise).mean().item()

    a = train(CFG, replace(TC, steps=200), ds, seed=3)
    # Measured 1.18 -> 0.96 (the noise of the least noisy steps is unpredictable: a high floor).
    assert loss(a.policy.ensemble) < 0.9 * loss(ModuleEnsemble.initialise(CFG, [3], [ds]))
    b = train(CFG, replace(TC, steps=200), ds, seed=3)
    assert a.losses == b.losses
    pairs = zip(a.policy.state_dict().values(), b.policy.state_dict().values(), strict=True)
    assert all(torch.equal(p, q) for p, q in pairs)


def test_lora_is_refused_with_the_fix():
    ds = _dataset(2, 0)
    ens = ModuleEnsemble.initialise(CFG, [0], [ds])
    with pytest.raises(ValueError, match="lora: .*fine-tune it whole"):
        train_ensemble(CFG, TC, [ds], [0], init=ens, trainable="lora")
    with pytest.raises(ValueError, match="lora: .*fine-tune it whole"):
        ModuleEnsemble(CFG, 1, LoraSpec())


@pytest.mark.parametrize(
    ("update", "message"),
    [
        (
            {"policy": {"down_dims": [16, 32]}},
            "down_dims: policy kind 'flow' has no such setting; drop it or use kind diffusion",
        ),
        ({"policy": {"kind": "diffusion", "down_dims": [12]}}, "down_dims: each level"),
        ({"policy": {"kind": "diffusion", "down_dims": [0]}}, "greater than or equal to 8"),
        ({"policy": {"kind": "diffusion", "kernel_size": 4}}, "kernel_size: must be odd"),
        ({"policy": {"kind": "diffusion"}, "method": "aca"}, "method: .* no LoRA Stage 2"),
        ({"policy": {"kind": "diffusion"}, "pretrain": {"demos": 10}}, "no pretrained base"),
        (
            {
                "policy": {"kind": "diffusion", "down_dims": [8, 16, 32, 64]},
                "train": {"horizon": 12},
            },
            "train.horizon: 4 levels",
        ),
        (
            {"policy": {"kind": "diffusion", "diffusion_steps": 8}, "decode": {"flow_steps": 10}},
            "decode.flow_steps: DDIM takes at most",
        ),
    ],
)
def test_bad_diffusion_settings_are_refused_naming_the_field(update, message):
    fields = {"task": "stack", "method": "anchor", "N": 20, "K": 4, **update}
    with pytest.raises(ValueError, match=message):
        TrialSpec(**fields)


def test_the_spec_builds_the_unet_and_unset_fields_keep_trial_ids():
    plain = TrialSpec(task="stack", method="anchor", N=20, K=4, policy={"kind": "diffusion"})
    cfg = policy_config(plain)
    assert cfg.network.spec == DiffusionSpec() and cfg.network.spec.down_dims == (32, 64)
    assert cfg.network.module == "policies.diffusion:ConditionalUnet1D"
    sized = plain.model_copy(
        update={"policy": plain.policy.model_copy(update={"down_dims": (32, 64)})}
    )
    assert sized.trial_id == plain.trial_id  # the default, set or not
    wider = TrialSpec(
        task="stack", method="aca_fullft", N=20, K=4,
        policy={"kind": "diffusion", "down_dims": [64, 128], "diffusion_steps": 50},
    )  # fmt: skip
    assert policy_config(wider).network.spec == DiffusionSpec(down_dims=(64, 128), train_steps=50)
    assert wider.flat_params()["policy.down_dims"] == [64, 128]
    assert policy_config(TrialSpec(task="stack", method="anchor", N=20, K=4)).network is None


@pytest.mark.slow
def test_a_debug_sized_diffusion_sweep_expands_and_runs_every_stage(tmp_path):
    """A sweep file naming the kind, through `expand` and a franka_debug-sized cohort of a
    full-fine-tune ACA trial and a diverse one: every stage runs, the gate is reported, and a
    trial's result does not depend on the trial sharing its cohort."""
    path = tmp_path / "diffusion_debug.yaml"
    path.write_text(
        "name: diffusion_debug\nbase: franka_debug\n"
        "set: {N: 10, policy.kind: diffusion, policy.down_dims: [8, 16], eval.episodes_per_region: 2}\n"
        "zip: [{method: [aca_fullft, diverse], K: [2, 0]}]\n"
    )
    specs = expand(path)
    assert [(s.method, s.policy.kind, s.policy.down_dims) for s in specs] == [
        ("aca_fullft", "diffusion", (8, 16)), ("diverse", "diffusion", (8, 16))
    ]  # fmt: skip
    both = run_cohort(specs)
    for r in both:
        m = r.metrics
        assert 0 <= m["S_train"] <= 1 and 0 < m["expert_train"] <= 1
        assert m["under_trained"] == float(m["S_train"] < m["expert_train"] - 0.1)
        assert len(r.curves["stage1_loss"]) > 1
    assert len(both[0].curves["stage2_loss"]) > 1 and both[0].timings["stage2_s"] > 0
    alone = run_cohort(specs[:1])[0]
    assert alone.metrics == both[0].metrics and alone.curves == both[0].curves
